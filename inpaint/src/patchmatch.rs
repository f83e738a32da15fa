//! Exemplar-based color completion: multi-scale PatchMatch (Barnes et al. 2009) inside the
//! coarse-to-fine expectation-maximisation of Wexler et al. 2007.
//!
//! At every pyramid level each patch that overlaps the hole is matched to a fully known
//! source patch of the same window (PatchMatch: propagation of good offsets along scan
//! lines plus random search at halving radii), then every hole pixel becomes the
//! similarity-weighted mean of the source pixels that the overlapping matches put on it
//! (the EM "vote"). Matches are upsampled to the next finer level. Because the result is
//! assembled from copied source pixels, texture (lane markings, asphalt grain, ripples)
//! survives, where diffusion methods smear it.
//!
//! An optional guide channel (the already inpainted height, in colour units) is part of
//! the patch distance but never synthesised: hole patches then match sources at the
//! same height, so water is filled from water and quay from quay.
//!
//! Optional surface labels ([`complete_labelled`]; one per pixel, [`NO_LABEL`] = none)
//! are hard constraints: a hole patch centred on surface `L` matches only sources centred
//! on `L`, and a hole pixel of surface `L` takes only copies of source pixels of `L`
//! (votes and the offset correction keep to their surface). Water under a hull is copied
//! from water, the quay beside it from quay, and the edge between them is where the
//! labels put it, not where a patch happened to reach.
//!
//! Everything is deterministic for a given seed.

use crate::offsets;
use crate::solve;

/// Relative residual of the colour solves (start and offset correction): colour levels
/// are 0..255 and rounded to integers, so 1e-6 is far below a level.
const COLOR_TOL: f64 = 1e-6;

/// Tuning of the completion.
#[derive(Debug, Clone, Copy)]
pub struct Params {
    /// Patch side in pixels (odd).
    pub patch: usize,
    /// EM iterations at the coarsest level; finer levels use fewer, down to `em_fine`.
    pub em_coarse: usize,
    pub em_fine: usize,
    /// PatchMatch iterations per EM iteration.
    pub pm_iters: usize,
    pub seed: u64,
    /// End with best-match votes instead of the weighted mean (keeps texture).
    pub sharpen: bool,
    /// Rounds of matching + best-match vote at the finest level: matches found on the
    /// blurred EM estimate favour flat sources; each round matches against the sharper
    /// copy and picks more textured ones (measured in docs/inpaint.md).
    pub sharp_iters: usize,
    /// Dominant patch offsets tried at every hole patch at every scale ([`offsets`]): how
    /// many (the paper's K); 0 is plain PatchMatch.
    pub offsets: usize,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            patch: 7,
            em_coarse: 6,
            em_fine: 1,
            pm_iters: 1,
            seed: 0x5eed,
            sharpen: true,
            sharp_iters: 5,
            offsets: offsets::Params::default().k,
        }
    }
}

/// Why a completion failed.
#[derive(Debug, Clone, PartialEq)]
pub enum CompleteError {
    /// No fully known patch inside the context window.
    NoSource,
    Init(solve::SolveError),
}

impl std::fmt::Display for CompleteError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CompleteError::NoSource => write!(
                f,
                "no fully known patch in the context window around the hole: nothing to copy from"
            ),
            CompleteError::Init(e) => write!(f, "initial fill: {e}"),
        }
    }
}

impl std::error::Error for CompleteError {}

/// The label of a pixel on no surface: it constrains nothing.
pub const NO_LABEL: u8 = u8::MAX;

/// One pyramid level: 4 floats per pixel (RGB in 0..255 and the guide, 0 without one).
#[derive(Clone)]
struct Level {
    w: usize,
    h: usize,
    px: Vec<[f32; 4]>,
    hole: Vec<bool>,
    /// Surface labels per pixel; empty without labels.
    label: Vec<u8>,
}

impl Level {
    /// Whether a copy of source pixel `s` may land on pixel `q`.
    #[inline]
    fn same_surface(&self, q: usize, s: usize) -> bool {
        self.label.is_empty() || self.label[q] == NO_LABEL || self.label[q] == self.label[s]
    }
}

impl Level {
    fn downsample(&self) -> Level {
        let (w, h) = (self.w.div_ceil(2), self.h.div_ceil(2));
        let mut px = vec![[0.0f32; 4]; w * h];
        let mut hole = vec![false; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut acc = [0.0f32; 4];
                let mut all = [0.0f32; 4];
                let (mut n, mut nall, mut any_hole) = (0.0f32, 0.0f32, false);
                for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    let (fx, fy) = (2 * x + dx, 2 * y + dy);
                    if fx >= self.w || fy >= self.h {
                        continue;
                    }
                    let p = fy * self.w + fx;
                    let v = self.px[p];
                    for k in 0..4 {
                        all[k] += v[k];
                    }
                    nall += 1.0;
                    if self.hole[p] {
                        any_hole = true;
                    } else {
                        for k in 0..4 {
                            acc[k] += v[k];
                        }
                        n += 1.0;
                    }
                }
                let q = y * w + x;
                hole[q] = any_hole;
                let mut out = if n > 0.0 {
                    acc.map(|v| v / n)
                } else {
                    all.map(|v| v / nall)
                };
                // The guide is known everywhere: always the plain mean.
                out[3] = all[3] / nall;
                px[q] = out;
            }
        }
        let label = if self.label.is_empty() {
            vec![]
        } else {
            self.downsample_labels(w, h)
        };
        Level {
            w,
            h,
            px,
            hole,
            label,
        }
    }

    /// Coarse labels: the most common of the (up to) four children's, ties to the lower.
    fn downsample_labels(&self, w: usize, h: usize) -> Vec<u8> {
        let mut out = vec![NO_LABEL; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut kids = [NO_LABEL; 4];
                let mut n = 0;
                for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    let (fx, fy) = (2 * x + dx, 2 * y + dy);
                    if fx < self.w && fy < self.h {
                        kids[n] = self.label[fy * self.w + fx];
                        n += 1;
                    }
                }
                let kids = &mut kids[..n];
                kids.sort_unstable();
                let (mut best, mut best_n, mut k) = (kids[0], 0, 0);
                while k < kids.len() {
                    let run = kids[k..].iter().take_while(|&&v| v == kids[k]).count();
                    if run > best_n {
                        (best, best_n) = (kids[k], run);
                    }
                    k += run;
                }
                out[y * w + x] = best;
            }
        }
        out
    }
}

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        // xorshift64*
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: usize) -> usize {
        ((self.next() >> 11) % n as u64) as usize
    }
}

/// Matching state of one level.
struct Field<'a> {
    lv: &'a Level,
    r: usize,
    /// Valid source centres (window fully known and inside).
    valid: Vec<bool>,
    sources: Vec<u32>,
    /// Target centres in scan order, their pixel → target map, and their matches.
    targets: Vec<(u32, u32)>,
    tmap: Vec<u32>,
    nnf: Vec<(u32, u32)>,
    dist: Vec<f32>,
    /// With labels: each target's required source label ([`NO_LABEL`] = any) and the
    /// sources of each label.
    tlabel: Vec<u8>,
    by_label: Vec<Vec<u32>>,
    /// Dominant offsets of the known region at this level ([`offsets`]), tried at every
    /// target in every PatchMatch iteration.
    offsets: Vec<(i32, i32)>,
}

impl<'a> Field<'a> {
    fn new(lv: &'a Level, r: usize) -> Field<'a> {
        let (w, h) = (lv.w, lv.h);
        // Integral image of hole counts for O(1) window queries.
        let mut ii = vec![0u32; (w + 1) * (h + 1)];
        for y in 0..h {
            let mut row = 0u32;
            for x in 0..w {
                row += lv.hole[y * w + x] as u32;
                ii[(y + 1) * (w + 1) + x + 1] = ii[y * (w + 1) + x + 1] + row;
            }
        }
        let count = |x: usize, y: usize| -> u32 {
            let (x0, y0, x1, y1) = (x - r, y - r, x + r + 1, y + r + 1);
            ii[y1 * (w + 1) + x1] + ii[y0 * (w + 1) + x0]
                - ii[y0 * (w + 1) + x1]
                - ii[y1 * (w + 1) + x0]
        };
        let mut valid = vec![false; w * h];
        let mut sources = Vec::new();
        let mut targets = Vec::new();
        let mut tmap = vec![u32::MAX; w * h];
        if w > 2 * r && h > 2 * r {
            for y in r..h - r {
                for x in r..w - r {
                    if count(x, y) == 0 {
                        valid[y * w + x] = true;
                        sources.push((y * w + x) as u32);
                    } else {
                        tmap[y * w + x] = targets.len() as u32;
                        targets.push((x as u32, y as u32));
                    }
                }
            }
        }
        let n = targets.len();
        let (mut tlabel, mut by_label) = (vec![NO_LABEL; n], vec![]);
        if !lv.label.is_empty() {
            by_label = vec![Vec::new(); NO_LABEL as usize];
            for &s in &sources {
                let l = lv.label[s as usize];
                if l != NO_LABEL {
                    by_label[l as usize].push(s);
                }
            }
            // A surface with no source at this level constrains nothing here.
            for (t, &(x, y)) in tlabel.iter_mut().zip(&targets) {
                let l = lv.label[y as usize * w + x as usize];
                if l != NO_LABEL && !by_label[l as usize].is_empty() {
                    *t = l;
                }
            }
        }
        Field {
            lv,
            r,
            valid,
            sources,
            targets,
            tmap,
            nnf: vec![(0, 0); n],
            dist: vec![f32::INFINITY; n],
            tlabel,
            by_label,
            offsets: Vec::new(),
        }
    }

    /// Whether source centre `(x, y)` is valid for target `k`: fully known and, with
    /// labels, on the target's surface.
    #[inline]
    fn allowed(&self, k: usize, x: i64, y: i64) -> bool {
        self.is_valid(x, y)
            && (self.tlabel[k] == NO_LABEL
                || self.lv.label[y as usize * self.lv.w + x as usize] == self.tlabel[k])
    }

    /// Sum of squared differences of the windows at `t` and `s`, stopping once above `bound`.
    #[inline]
    fn distance(&self, px: &[[f32; 4]], t: (u32, u32), s: (u32, u32), bound: f32) -> f32 {
        let w = self.lv.w;
        let r = self.r as isize;
        let mut sum = 0.0f32;
        for dy in -r..=r {
            let tr = ((t.1 as isize + dy) as usize) * w + t.0 as usize - self.r;
            let sr = ((s.1 as isize + dy) as usize) * w + s.0 as usize - self.r;
            let n = 2 * self.r + 1;
            for (a, b) in px[tr..tr + n].iter().zip(&px[sr..sr + n]) {
                let d0 = a[0] - b[0];
                let d1 = a[1] - b[1];
                let d2 = a[2] - b[2];
                let d3 = a[3] - b[3];
                sum += d0 * d0 + d1 * d1 + d2 * d2 + d3 * d3;
            }
            if sum > bound {
                return sum;
            }
        }
        sum
    }

    fn random_source(&self, k: usize, rng: &mut Rng) -> (u32, u32) {
        let list = match self.tlabel[k] {
            NO_LABEL => &self.sources,
            l => &self.by_label[l as usize],
        };
        let p = list[rng.below(list.len())] as usize;
        ((p % self.lv.w) as u32, (p / self.lv.w) as u32)
    }

    fn is_valid(&self, x: i64, y: i64) -> bool {
        x >= 0
            && y >= 0
            && (x as usize) < self.lv.w
            && (y as usize) < self.lv.h
            && self.valid[y as usize * self.lv.w + x as usize]
    }

    fn refresh(&mut self, px: &[[f32; 4]]) {
        for k in 0..self.targets.len() {
            self.dist[k] = self.distance(px, self.targets[k], self.nnf[k], f32::INFINITY);
        }
    }

    #[inline]
    fn try_candidate(&mut self, px: &[[f32; 4]], k: usize, x: i64, y: i64) {
        if !self.allowed(k, x, y) {
            return;
        }
        let s = (x as u32, y as u32);
        if s == self.nnf[k] {
            return;
        }
        let d = self.distance(px, self.targets[k], s, self.dist[k]);
        if d < self.dist[k] {
            self.dist[k] = d;
            self.nnf[k] = s;
        }
    }

    /// PatchMatch: alternating-direction propagation and random search.
    fn patchmatch(&mut self, px: &[[f32; 4]], iters: usize, rng: &mut Rng) {
        let w = self.lv.w;
        let max_r = self.lv.w.max(self.lv.h) as i64;
        // Taken for the loop (try_candidate borrows the field mutably), put back after.
        let offsets = std::mem::take(&mut self.offsets);
        for it in 0..iters {
            let forward = it % 2 == 0;
            let n = self.targets.len();
            for step in 0..n {
                let k = if forward { step } else { n - 1 - step };
                let (tx, ty) = self.targets[k];
                let sgn: i64 = if forward { 1 } else { -1 };
                for (nx, ny) in [(tx as i64 - sgn, ty as i64), (tx as i64, ty as i64 - sgn)] {
                    if nx < 0 || ny < 0 || nx as usize >= w || ny as usize >= self.lv.h {
                        continue;
                    }
                    let j = self.tmap[ny as usize * w + nx as usize];
                    if j == u32::MAX {
                        continue;
                    }
                    let (sx, sy) = self.nnf[j as usize];
                    self.try_candidate(
                        px,
                        k,
                        sx as i64 + (tx as i64 - nx),
                        sy as i64 + (ty as i64 - ny),
                    );
                }
                // Regular structure: copy from one of the periods the known region repeats at.
                for &(dx, dy) in &offsets {
                    self.try_candidate(px, k, tx as i64 + dx as i64, ty as i64 + dy as i64);
                }
                let mut rad = max_r;
                while rad >= 1 {
                    let (sx, sy) = self.nnf[k];
                    let span = (2 * rad + 1) as usize;
                    let x = sx as i64 - rad + rng.below(span) as i64;
                    let y = sy as i64 - rad + rng.below(span) as i64;
                    self.try_candidate(px, k, x, y);
                    rad /= 2;
                }
            }
        }
        self.offsets = offsets;
    }

    /// The EM vote: every hole pixel becomes the similarity-weighted mean of what the
    /// overlapping matches copy onto it.
    fn vote(&self, px: &mut [[f32; 4]], sharp: bool) {
        if self.targets.is_empty() {
            return;
        }
        if sharp {
            self.vote_best(px, false);
            return;
        }
        let w = self.lv.w;
        let r = self.r as isize;
        let n_px = ((2 * self.r + 1) * (2 * self.r + 1)) as f32;
        // Weight scale: the 75th percentile of the per-pixel match distance (Wexler).
        let mut ds: Vec<f32> = self.dist.iter().map(|d| d / n_px).collect();
        let q = ds.len() * 3 / 4;
        let (_, s2, _) = ds.select_nth_unstable_by(q, |a, b| a.total_cmp(b));
        let sigma2 = s2.max(1.0);
        let mut acc = vec![[0.0f32; 4]; px.len()];
        for (k, &(tx, ty)) in self.targets.iter().enumerate() {
            let (sx, sy) = self.nnf[k];
            let wgt = (-(self.dist[k] / n_px) / (2.0 * sigma2)).exp().max(1e-6);
            for dy in -r..=r {
                for dx in -r..=r {
                    let q = ((ty as isize + dy) as usize) * w + (tx as isize + dx) as usize;
                    if !self.lv.hole[q] {
                        continue;
                    }
                    let s = ((sy as isize + dy) as usize) * w + (sx as isize + dx) as usize;
                    if !self.lv.same_surface(q, s) {
                        continue;
                    }
                    let v = px[s];
                    let a = &mut acc[q];
                    a[0] += wgt * v[0];
                    a[1] += wgt * v[1];
                    a[2] += wgt * v[2];
                    a[3] += wgt;
                }
            }
        }
        for (p, a) in acc.iter().enumerate() {
            if a[3] > 0.0 {
                px[p][0] = a[0] / a[3];
                px[p][1] = a[1] / a[3];
                px[p][2] = a[2] / a[3];
            }
        }
    }
}

impl Field<'_> {
    /// The final vote: each hole pixel takes the value that its best-matching overlapping
    /// patch copies onto it. Averaging many slightly misaligned copies is what blurs EM
    /// completions; a single copy keeps the source's grain.
    fn vote_best(&self, px: &mut [[f32; 4]], correct: bool) {
        let w = self.lv.w;
        let r = self.r as isize;
        // For hole pixels and the known ring around the hole: best distance, copied value.
        let ring: Vec<bool> = (0..px.len())
            .map(|p| {
                let (x, y) = (p % w, p / w);
                !self.lv.hole[p]
                    && ((x > 0 && self.lv.hole[p - 1])
                        || (x + 1 < w && self.lv.hole[p + 1])
                        || (y > 0 && self.lv.hole[p - w])
                        || (y + 1 < self.lv.h && self.lv.hole[p + w]))
            })
            .collect();
        let mut best = vec![(f32::INFINITY, [0.0f32; 3]); px.len()];
        for (k, &(tx, ty)) in self.targets.iter().enumerate() {
            let (sx, sy) = self.nnf[k];
            let d = self.dist[k];
            for dy in -r..=r {
                for dx in -r..=r {
                    let q = ((ty as isize + dy) as usize) * w + (tx as isize + dx) as usize;
                    if !(self.lv.hole[q] || ring[q]) || best[q].0 <= d {
                        continue;
                    }
                    let s = ((sy as isize + dy) as usize) * w + (sx as isize + dx) as usize;
                    if !self.lv.same_surface(q, s) {
                        continue;
                    }
                    best[q] = (d, [px[s][0], px[s][1], px[s][2]]);
                }
            }
        }
        // Poisson-style correction: what the copies get wrong on the known ring, spread
        // harmonically over the hole, removes colour offsets between copy and
        // surroundings without touching the copied detail.
        let mut correction = vec![[0.0f32; 3]; px.len()];
        if correct && !self.lv.label.is_empty() {
            self.correct_by_surface(px, &ring, &best, &mut correction);
        } else if correct {
            let mut chans: Vec<Vec<f64>> = (0..3)
                .map(|c| {
                    (0..px.len())
                        .map(|p| {
                            if ring[p] && best[p].0.is_finite() {
                                (px[p][c] - best[p].1[c]) as f64
                            } else {
                                f64::NAN
                            }
                        })
                        .collect()
                })
                .collect();
            if solve::fill_harmonic_channels(w, self.lv.h, &mut chans, &self.lv.hole, COLOR_TOL)
                .is_ok()
            {
                for (c, v) in chans.iter().enumerate() {
                    for (p, x) in v.iter().enumerate() {
                        if self.lv.hole[p] {
                            correction[p][c] = *x as f32;
                        }
                    }
                }
            }
        }
        for (p, (d, v)) in best.iter().enumerate() {
            if self.lv.hole[p] && d.is_finite() {
                for c in 0..3 {
                    px[p][c] = v[c] + correction[p][c];
                }
            }
        }
    }
}

impl Field<'_> {
    /// The Poisson-style offset correction of [`Field::vote_best`], one surface at a
    /// time: a surface's hole pixels are corrected from its own ring pixels only (zero
    /// flux towards the other surfaces), so the quay's offset does not tint the water.
    fn correct_by_surface(
        &self,
        px: &[[f32; 4]],
        ring: &[bool],
        best: &[(f32, [f32; 3])],
        correction: &mut [[f32; 3]],
    ) {
        let lab = &self.lv.label;
        let mut seen = [false; 256];
        for (p, &hp) in self.lv.hole.iter().enumerate() {
            if hp {
                seen[lab[p] as usize] = true;
            }
        }
        for l in (0..256).filter(|&l| seen[l]).map(|l| l as u8) {
            let unknown: Vec<bool> = (0..px.len())
                .map(|p| self.lv.hole[p] && lab[p] == l)
                .collect();
            let mut chans: Vec<Vec<f64>> = (0..3)
                .map(|c| {
                    (0..px.len())
                        .map(|p| {
                            if ring[p] && lab[p] == l && best[p].0.is_finite() {
                                (px[p][c] - best[p].1[c]) as f64
                            } else {
                                f64::NAN
                            }
                        })
                        .collect()
                })
                .collect();
            if solve::fill_harmonic_channels(self.lv.w, self.lv.h, &mut chans, &unknown, COLOR_TOL)
                .is_ok()
            {
                for (c, v) in chans.iter().enumerate() {
                    for (p, x) in v.iter().enumerate() {
                        if unknown[p] && x.is_finite() {
                            correction[p][c] = *x as f32;
                        }
                    }
                }
            }
        }
    }
}

/// Completes the `hole` pixels of an interleaved RGB image (`3·w·h` values in 0..255)
/// in place. `guide` (one value per pixel, in colour units, known everywhere) steers the
/// matching without being synthesised.
pub fn complete(
    w: usize,
    h: usize,
    rgb: &mut [f32],
    hole: &[bool],
    guide: Option<&[f32]>,
    params: &Params,
) -> Result<(), CompleteError> {
    complete_labelled(w, h, rgb, hole, guide, None, params)
}

/// [`complete`] with surface `labels` (one per pixel): sources and copies keep to the
/// surface of the pixel they fill (see the module doc).
pub fn complete_labelled(
    w: usize,
    h: usize,
    rgb: &mut [f32],
    hole: &[bool],
    guide: Option<&[f32]>,
    labels: Option<&[u8]>,
    params: &Params,
) -> Result<(), CompleteError> {
    assert_eq!(rgb.len(), 3 * w * h);
    assert_eq!(hole.len(), w * h);
    assert!(labels.is_none_or(|l| l.len() == w * h));
    if !hole.iter().any(|&b| b) {
        return Ok(());
    }
    let r = params.patch / 2;
    let px: Vec<[f32; 4]> = (0..w * h)
        .map(|p| {
            [
                rgb[3 * p],
                rgb[3 * p + 1],
                rgb[3 * p + 2],
                guide.map_or(0.0, |g| g[p]),
            ]
        })
        .collect();
    let fine = Level {
        w,
        h,
        px,
        hole: hole.to_vec(),
        label: labels.map_or_else(Vec::new, <[u8]>::to_vec),
    };
    // Coarsen while the hole is wider than a few patches and sources remain.
    let mut levels = vec![fine];
    loop {
        let last = levels.last().unwrap();
        let (x0, y0, x1, y1) = bbox(last);
        let side = (x1 - x0).max(y1 - y0) + 1;
        if side <= 2 * params.patch || last.w.min(last.h) < 8 * params.patch {
            break;
        }
        let next = last.downsample();
        let f = Field::new(&next, r);
        if f.sources.len() < 4 * f.targets.len().max(16) / 16 || f.sources.len() < 32 {
            break;
        }
        levels.push(next);
    }
    let dominant = if params.offsets > 0 {
        let op = offsets::Params {
            k: params.offsets,
            ..Default::default()
        };
        let valid = Field::new(&levels[0], r).valid;
        // Only where the structure around the hole repeats at these offsets: on stochastic
        // texture (grass, worn asphalt) the peaks are chance, copies at them double the
        // texture's variance, and plain PatchMatch does better (docs/inpaint.md). Most
        // components fail that test, so it is tried first on the statistics of a small
        // sample, which cost a fraction of the full ones (offsets::PRE_SAMPLES).
        let reach = offsets::REACH_RADII * r;
        let score = |max_samples: usize| {
            let op = offsets::Params { max_samples, ..op };
            let found = offsets::dominant(w, h, &levels[0].px, &valid, r, &op, params.seed);
            let e = offsets::explained(w, h, &levels[0].px, &valid, hole, &found, r, reach);
            (found, e)
        };
        let (pre_found, pre) = score(offsets::PRE_SAMPLES.min(op.max_samples));
        let known = valid.iter().filter(|&&v| v).count();
        let (found, e) = if !pre.is_some_and(|e| e <= offsets::PRE_MAX_UNEXPLAINED) {
            (Vec::new(), None)
        } else if known <= offsets::PRE_SAMPLES {
            // Every known patch was a sample already: these are the full statistics.
            (pre_found, pre)
        } else {
            score(op.max_samples)
        };
        if e.is_some_and(|e| e <= offsets::MAX_UNEXPLAINED) {
            found
        } else {
            Vec::new()
        }
    } else {
        Vec::new()
    };
    // Regular structure first (offsets.rs): when every hole pixel has a dominant offset
    // landing on a known pixel, the offset labelling is the completion (it copies known
    // pixels only, so no PatchMatch estimate is needed); otherwise PatchMatch below, with
    // the dominant offsets as candidates.
    if !dominant.is_empty() {
        let mut px = levels[0].px.clone();
        if offsets::label_fill(
            w,
            h,
            &mut px,
            hole,
            &levels[0].label,
            &dominant,
            r,
            COLOR_TOL,
        ) {
            for (p, v) in px.iter().enumerate() {
                if hole[p] {
                    rgb[3 * p..3 * p + 3].copy_from_slice(&v[..3]);
                }
            }
            return Ok(());
        }
    }
    let mut rng = Rng(params.seed | 1);
    let coarsest = levels.len() - 1;
    init_smooth(levels.last_mut().unwrap())?;
    let mut prev: Option<Coarser> = None;
    for l in (0..=coarsest).rev() {
        if l < coarsest {
            // Initialise the hole from the coarser result (nearest upsampling).
            let (cw, ch, cpx) = {
                let c = &levels[l + 1];
                (c.w, c.h, c.px.clone())
            };
            let lv = &mut levels[l];
            for y in 0..lv.h {
                for x in 0..lv.w {
                    let p = y * lv.w + x;
                    if lv.hole[p] {
                        let c = cpx[(y / 2).min(ch - 1) * cw + (x / 2).min(cw - 1)];
                        lv.px[p][0] = c[0];
                        lv.px[p][1] = c[1];
                        lv.px[p][2] = c[2];
                    }
                }
            }
        }
        let lv_snapshot = levels[l].clone();
        let mut px = lv_snapshot.px.clone();
        let mut field = Field::new(&lv_snapshot, r);
        if field.sources.is_empty() {
            return Err(CompleteError::NoSource);
        }
        field.offsets = offsets::coarsen(&dominant, l as u32, params.patch);
        // Matches: upsampled from the coarser level where possible, random otherwise.
        for k in 0..field.targets.len() {
            let (tx, ty) = field.targets[k];
            let mut s = None;
            if let Some((cw, ctmap, cnnf)) = &prev {
                let (cx, cy) = (tx as usize / 2, ty as usize / 2);
                if let Some(&j) = ctmap.get(cy * cw + cx)
                    && j != u32::MAX
                    && (cx < *cw)
                {
                    let (sx, sy) = cnnf[j as usize];
                    let x = 2 * sx as i64 + (tx % 2) as i64;
                    let y = 2 * sy as i64 + (ty % 2) as i64;
                    if field.allowed(k, x, y) {
                        s = Some((x as u32, y as u32));
                    }
                }
            }
            field.nnf[k] = s.unwrap_or_else(|| field.random_source(k, &mut rng));
        }
        if prev.is_some() {
            // Wexler's initialisation: copy fine source pixels through the upsampled
            // matches, so the level starts with texture instead of a blurred coarse image.
            field.refresh(&px);
            field.vote(&mut px, false);
        }
        let em = if coarsest == 0 {
            params.em_coarse
        } else {
            let t = l as f64 / coarsest as f64;
            (params.em_fine as f64 + t * (params.em_coarse as f64 - params.em_fine as f64)).round()
                as usize
        };
        for it in 0..em.max(1) {
            field.refresh(&px);
            let iters = if it == 0 && l == coarsest {
                params.pm_iters + 3
            } else {
                params.pm_iters
            };
            field.patchmatch(&px, iters, &mut rng);
            field.vote(&mut px, false);
        }
        if l == 0 && params.sharpen {
            // Every round corrects the offsets: matching against an uncorrected copy
            // loses more than the correction costs (measured).
            for _ in 0..params.sharp_iters.max(1) {
                field.refresh(&px);
                field.patchmatch(&px, params.pm_iters, &mut rng);
                if !field.targets.is_empty() {
                    field.vote_best(&mut px, true);
                }
            }
        }
        levels[l].px = px;
        prev = Some((lv_snapshot.w, field.tmap.clone(), field.nnf.clone()));
    }
    for (p, v) in levels[0].px.iter().enumerate() {
        if hole[p] {
            rgb[3 * p] = v[0];
            rgb[3 * p + 1] = v[1];
            rgb[3 * p + 2] = v[2];
        }
    }
    Ok(())
}

/// A coarser level's width, target map and matches, for upsampling.
type Coarser = (usize, Vec<u32>, Vec<(u32, u32)>);

fn bbox(lv: &Level) -> (usize, usize, usize, usize) {
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
    for (p, &b) in lv.hole.iter().enumerate() {
        if b {
            let (x, y) = (p % lv.w, p / lv.w);
            x0 = x0.min(x);
            y0 = y0.min(y);
            x1 = x1.max(x);
            y1 = y1.max(y);
        }
    }
    (x0, y0, x1, y1)
}

/// Smooth (harmonic) start for the coarsest level, per channel.
fn init_smooth(lv: &mut Level) -> Result<(), CompleteError> {
    let mut chans: Vec<Vec<f64>> = (0..3)
        .map(|c| lv.px.iter().map(|p| p[c] as f64).collect())
        .collect();
    solve::fill_harmonic_channels(lv.w, lv.h, &mut chans, &lv.hole, COLOR_TOL)
        .map_err(CompleteError::Init)?;
    for (c, v) in chans.iter().enumerate() {
        for (p, x) in lv.px.iter_mut().zip(v) {
            p[c] = *x as f32;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn psnr_in(a: &[f32], b: &[f32], hole: &[bool]) -> f64 {
        let mut se = 0.0;
        let mut n = 0;
        for (p, &m) in hole.iter().enumerate() {
            if m {
                for c in 0..3 {
                    let d = (a[3 * p + c].round().clamp(0.0, 255.0) - b[3 * p + c]) as f64;
                    se += d * d;
                }
                n += 3;
            }
        }
        10.0 * (255.0f64 * 255.0 / (se / n as f64).max(1e-10)).log10()
    }

    fn run(pattern: impl Fn(usize, usize) -> [f32; 3], hole_at: (usize, usize, usize)) -> f64 {
        let (w, h) = (160, 140);
        let truth: Vec<f32> = (0..w * h).flat_map(|p| pattern(p % w, p / w)).collect();
        let (cx, cy, rad) = hole_at;
        let hole: Vec<bool> = (0..w * h)
            .map(|p| {
                let (x, y) = ((p % w) as i64 - cx as i64, (p / w) as i64 - cy as i64);
                x * x + y * y <= (rad * rad) as i64
            })
            .collect();
        let mut img = truth.clone();
        for (p, &m) in hole.iter().enumerate() {
            if m {
                img[3 * p..3 * p + 3].copy_from_slice(&[0.0, 255.0, 0.0]);
            }
        }
        complete(w, h, &mut img, &hole, None, &Params::default()).unwrap();
        psnr_in(&img, &truth, &hole)
    }

    #[test]
    fn stripes_are_continued_through_a_hole() {
        let stripes = |x: usize, y: usize| {
            if (x + 2 * y) % 12 < 5 {
                [200.0, 190.0, 60.0]
            } else {
                [40.0, 50.0, 70.0]
            }
        };
        let p = run(stripes, (80, 70, 22));
        eprintln!("stripes PSNR {p:.1} dB");
        assert!(p >= 25.0, "stripes PSNR {p:.1} dB");
    }

    #[test]
    fn checkerboard_is_continued_through_a_hole() {
        let check = |x: usize, y: usize| {
            if (x / 8 + y / 8).is_multiple_of(2) {
                [230.0, 230.0, 230.0]
            } else {
                [20.0, 30.0, 120.0]
            }
        };
        let p = run(check, (75, 66, 20));
        eprintln!("checkerboard PSNR {p:.1} dB");
        assert!(p >= 25.0, "checkerboard PSNR {p:.1} dB");
    }
}
