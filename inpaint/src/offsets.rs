//! Dominant patch offsets (He & Sun, ECCV 2012, "Statistics of Patch Offsets for Image
//! Completion"): the few displacements at which the known part of an image repeats.
//!
//! Regular structure (slab joints, bay markings, dashed lane lines, rails) repeats at its
//! period, so matching every known patch to its most similar known patch at least `τ`
//! away and histogramming the displacements gives sharp peaks at the period (and its
//! multiples, and along the lines), while irregular texture spreads out evenly. Copying a
//! hole pixel from `p + offset` for a dominant offset continues the structure exactly where
//! it belongs, which nearest-patch search alone does not: a hole pixel's best match in a
//! blurred estimate can be any slab corner. [`crate::patchmatch`] tries these offsets at
//! every hole patch at every scale (see docs/inpaint.md, "Regular structure").
//!
//! Deterministic for a given seed; no thread-level parallelism inside.

/// Tuning of the statistics.
#[derive(Debug, Clone, Copy)]
pub struct Params {
    /// How many peaks of the offset histogram to keep (the paper's K = 60).
    pub k: usize,
    /// At most this many known patches are matched (a regular subsample of them).
    pub max_samples: usize,
    /// PatchMatch iterations of the known-to-known matching.
    pub iters: usize,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            k: 60,
            max_samples: 8_000,
            iters: 4,
        }
    }
}

/// Minimum offset length (Chebyshev) of a match: the paper's τ = max(w, h) / 15, but never
/// less than a patch, so a patch never matches its own overlapping neighbour.
pub fn min_distance(w: usize, h: usize, patch: usize) -> i64 {
    (w.max(h) / 15).max(patch) as i64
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

/// Sum of squared differences of the `(2r+1)²` windows centred at `a` and `b` (4 channels),
/// stopping once above `bound`.
#[inline]
fn ssd(px: &[[f32; 4]], w: usize, r: usize, a: usize, b: usize, bound: f32) -> f32 {
    let n = 2 * r + 1;
    let (a0, b0) = (a - r * w - r, b - r * w - r);
    let mut sum = 0.0f32;
    for row in 0..n {
        let (ta, tb) = (a0 + row * w, b0 + row * w);
        for (x, y) in px[ta..ta + n].iter().zip(&px[tb..tb + n]) {
            let d = [x[0] - y[0], x[1] - y[1], x[2] - y[2], x[3] - y[3]];
            sum += d[0] * d[0] + d[1] * d[1] + d[2] * d[2] + d[3] * d[3];
        }
        if sum > bound {
            return sum;
        }
    }
    sum
}

/// The `params.k` dominant offsets `(dx, dy)` of the known region of a `w`×`h` image `px`
/// (RGB plus a guide channel, as in [`crate::patchmatch`]), strongest first. `valid[p]`
/// says that the `(2r+1)²` window centred at `p` is inside and fully known. Empty when the
/// known region is too small to have statistics.
pub fn dominant(
    w: usize,
    h: usize,
    px: &[[f32; 4]],
    valid: &[bool],
    r: usize,
    params: &Params,
    seed: u64,
) -> Vec<(i32, i32)> {
    let centres: Vec<usize> = (0..w * h).filter(|&p| valid[p]).collect();
    if centres.len() < 64 {
        return Vec::new();
    }
    let tau = min_distance(w, h, 2 * r + 1);
    // A regular grid subsample of the known centres: deterministic and spread out.
    let stride = ((centres.len() as f64 / params.max_samples as f64)
        .sqrt()
        .ceil() as usize)
        .max(1);
    let samples: Vec<usize> = centres
        .iter()
        .copied()
        .filter(|&p| (p % w).is_multiple_of(stride) && (p / w).is_multiple_of(stride))
        .collect();
    if samples.is_empty() {
        return Vec::new();
    }
    let far = |a: usize, b: usize| {
        let dx = (b % w) as i64 - (a % w) as i64;
        let dy = (b / w) as i64 - (a / w) as i64;
        dx.abs().max(dy.abs()) >= tau
    };
    let ok = |x: i64, y: i64| -> Option<usize> {
        (x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h)
            .then(|| y as usize * w + x as usize)
            .filter(|&p| valid[p])
    };
    let mut rng = Rng(seed | 1);
    // Nearest far match of every sample: PatchMatch on the sample grid (propagation from
    // the previous sample in scan order, which is `stride` pixels away) plus random search.
    let mut nn: Vec<(usize, f32)> = samples
        .iter()
        .map(|&a| {
            let mut b = centres[rng.below(centres.len())];
            for _ in 0..8 {
                if far(a, b) {
                    break;
                }
                b = centres[rng.below(centres.len())];
            }
            let d = if far(a, b) {
                ssd(px, w, r, a, b, f32::INFINITY)
            } else {
                f32::INFINITY
            };
            (b, d)
        })
        .collect();
    let max_r = w.max(h) as i64;
    for it in 0..params.iters {
        let forward = it % 2 == 0;
        let n = samples.len();
        for step in 0..n {
            let k = if forward { step } else { n - 1 - step };
            let a = samples[k];
            let (ax, ay) = ((a % w) as i64, (a / w) as i64);
            let try_b = |nn: &mut Vec<(usize, f32)>, b: Option<usize>| {
                if let Some(b) = b
                    && b != nn[k].0
                    && far(a, b)
                {
                    let d = ssd(px, w, r, a, b, nn[k].1);
                    if d < nn[k].1 {
                        nn[k] = (b, d);
                    }
                }
            };
            // Propagation: the neighbouring sample's offset, applied here.
            let j = if forward {
                k.checked_sub(1)
            } else {
                (k + 1 < n).then_some(k + 1)
            };
            if let Some(j) = j {
                let (b, _) = nn[j];
                let (dx, dy) = (
                    (b % w) as i64 - (samples[j] % w) as i64,
                    (b / w) as i64 - (samples[j] / w) as i64,
                );
                try_b(&mut nn, ok(ax + dx, ay + dy));
            }
            let mut rad = max_r;
            while rad >= 1 {
                let (b, _) = nn[k];
                let span = (2 * rad + 1) as usize;
                let x = (b % w) as i64 - rad + rng.below(span) as i64;
                let y = (b / w) as i64 - rad + rng.below(span) as i64;
                try_b(&mut nn, ok(x, y));
                rad /= 2;
            }
        }
    }
    // Histogram of the offsets, smoothed with a Gaussian (σ = √2, as in the paper).
    let (hw, hh) = (2 * w + 1, 2 * h + 1);
    let mut hist = vec![0.0f32; hw * hh];
    let mut cells: Vec<usize> = Vec::with_capacity(nn.len());
    for (k, &(b, d)) in nn.iter().enumerate() {
        if !d.is_finite() {
            continue;
        }
        let a = samples[k];
        let dx = (b % w) as i64 - (a % w) as i64 + w as i64;
        let dy = (b / w) as i64 - (a / w) as i64 + h as i64;
        hist[dy as usize * hw + dx as usize] += 1.0;
        cells.push(dy as usize * hw + dx as usize);
    }
    let g: Vec<f32> = (-3i32..=3).map(|i| (-(i * i) as f32 / 4.0).exp()).collect();
    // The histogram spans (2w+1)·(2h+1) cells, but only the cells within 3 of a match are
    // non-zero after the smoothing, and a dense pass costs O(crop) for every component, most
    // of which then fail the test. Each touched cell is summed exactly as the dense separable
    // pass sums it (zero terms included), so the values and the peaks are the same bit for
    // bit. A computed cell is positive (a match lies within the kernel), which marks it.
    let mut tmp = vec![0.0f32; hw * hh];
    let mut rows: Vec<usize> = Vec::new();
    for &q in &cells {
        let (cx, y) = (q % hw, q / hw);
        for x in cx.saturating_sub(3)..(cx + 4).min(hw) {
            if tmp[y * hw + x] != 0.0 {
                continue;
            }
            let mut s = 0.0;
            for (i, &gi) in g.iter().enumerate() {
                let xx = x as i64 + i as i64 - 3;
                if xx >= 0 && (xx as usize) < hw {
                    s += gi * hist[y * hw + xx as usize];
                }
            }
            tmp[y * hw + x] = s;
            rows.push(y * hw + x);
        }
    }
    let mut hist = vec![0.0f32; hw * hh];
    let mut support: Vec<usize> = Vec::new();
    for &q in &rows {
        let (x, cy) = (q % hw, q / hw);
        for y in cy.saturating_sub(3)..(cy + 4).min(hh) {
            if hist[y * hw + x] != 0.0 {
                continue;
            }
            let mut s = 0.0;
            for (i, &gi) in g.iter().enumerate() {
                let yy = y as i64 + i as i64 - 3;
                if yy >= 0 && (yy as usize) < hh {
                    s += gi * tmp[yy as usize * hw + x];
                }
            }
            hist[y * hw + x] = s;
            support.push(y * hw + x);
        }
    }
    // Peaks: local maxima over the 8 neighbours (ties broken by position, so the result is
    // unique), strongest first. A peak of less than two matches is noise. Cells outside
    // the support are zero, never a peak.
    let one = g.iter().map(|v| v * v).fold(0.0f32, f32::max);
    let mut peaks: Vec<(f32, usize)> = Vec::new();
    for &c in &support {
        let (x, y) = (c % hw, c / hw);
        let v = hist[c];
        if v < 2.0 * one {
            continue;
        }
        let mut is_max = true;
        'nb: for ny in y.saturating_sub(1)..(y + 2).min(hh) {
            for nx in x.saturating_sub(1)..(x + 2).min(hw) {
                let q = ny * hw + nx;
                let u = hist[q];
                if q != c && (u > v || (u == v && q < c)) {
                    is_max = false;
                    break 'nb;
                }
            }
        }
        if is_max {
            peaks.push((v, c));
        }
    }
    peaks.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    peaks
        .into_iter()
        .take(params.k)
        .map(|(_, q)| ((q % hw) as i32 - w as i32, (q / hw) as i32 - h as i32))
        .collect()
}

/// The pixels within `reach` (Chebyshev) of a `hole` pixel, the hole included.
fn near_hole(w: usize, h: usize, hole: &[bool], reach: usize) -> Vec<bool> {
    let mut rows = vec![false; w * h];
    for y in 0..h {
        let mut last: Option<usize> = None;
        let row = &hole[y * w..(y + 1) * w];
        let mut next = vec![usize::MAX; w];
        let mut n = usize::MAX;
        for x in (0..w).rev() {
            if row[x] {
                n = x;
            }
            next[x] = n;
        }
        for x in 0..w {
            if row[x] {
                last = Some(x);
            }
            let near_left = last.is_some_and(|l| x - l <= reach);
            let near_right = next[x] != usize::MAX && next[x] - x <= reach;
            rows[y * w + x] = near_left || near_right;
        }
    }
    let mut near = vec![false; w * h];
    for x in 0..w {
        let mut last: Option<usize> = None;
        let mut next = vec![usize::MAX; h];
        let mut n = usize::MAX;
        for y in (0..h).rev() {
            if rows[y * w + x] {
                n = y;
            }
            next[y] = n;
        }
        for y in 0..h {
            if rows[y * w + x] {
                last = Some(y);
            }
            near[y * w + x] = last.is_some_and(|l| y - l <= reach)
                || (next[y] != usize::MAX && next[y] - y <= reach);
        }
    }
    near
}

/// The most of the flat fill's error that the dominant offsets may leave unexplained on the
/// known surroundings of a hole ([`explained`]) for the hole to count as regular
/// structure. Measured (docs/inpaint.md, "Regular structure"): generated slab joints and
/// bay markings 0.06-0.17 (the labelling doubles their edge F1); a dashed lane line on the
/// `quality` port 0.07; car-sized holes on real aerial ground (autzen-lot-north) 0.43 and
/// more, where the labelling lost 1.6 dB of PSNR over 16 holes to plain PatchMatch; rows
/// of parked cars on the `quality` port 0.33 and more, where it painted leftovers of the
/// neighbouring cars into the row.
pub const MAX_UNEXPLAINED: f64 = 0.25;

/// Known patches sampled for the first, cheap test ([`explained`] of the statistics of this
/// many samples, against [`PRE_MAX_UNEXPLAINED`]); only a component that passes it gets
/// the full statistics ([`Params::max_samples`]) and the real test.
pub const PRE_SAMPLES: usize = 2_000;

/// The cheap test's bound: looser than [`MAX_UNEXPLAINED`], because fewer samples find
/// fewer and weaker peaks, so the same structure scores higher.
pub const PRE_MAX_UNEXPLAINED: f64 = 0.5;

/// Pixels (Chebyshev) around a hole whose windows [`explained`] scores, in patch radii.
pub const REACH_RADII: usize = 3;

/// How much of the known structure around the hole the `offsets` that can fill it
/// explain. An offset can fill the hole when it lands at least half of the hole's pixels
/// on known ones; then, over the fully known windows (`valid`) within `reach` px
/// (Chebyshev) of the hole, the summed squared error of each window's best copy at one of
/// those offsets, over the summed squared deviation of each window from its own mean (what
/// a flat fill would get wrong). Below 1 the copies predict the surroundings better than a
/// flat fill: the structure repeats at these offsets. Stochastic texture (grass, asphalt
/// grain) scores above 1: a copy of it doubles the variance where the mean halves it. Only
/// the usable offsets count, because a row of parked cars repeats too: its bay period
/// explains the leftovers around it, but lands inside the row (the neighbouring cars are
/// masked), and the offsets that do reach known ground explain nothing there. `None`
/// without such windows or offsets.
#[allow(clippy::too_many_arguments)]
pub fn explained(
    w: usize,
    h: usize,
    px: &[[f32; 4]],
    valid: &[bool],
    hole: &[bool],
    offsets: &[(i32, i32)],
    r: usize,
    reach: usize,
) -> Option<f64> {
    let holes: Vec<usize> = (0..w * h).filter(|&p| hole[p]).collect();
    let usable: Vec<(i32, i32)> = offsets
        .iter()
        .copied()
        .filter(|&(dx, dy)| {
            // Counted until the answer is known: this runs for every offset of every
            // component, most of which fail the test, over holes of up to a vessel's size.
            let (mut lands, mut misses) = (0usize, 0usize);
            for &p in &holes {
                let (x, y) = ((p % w) as i64 + dx as i64, (p / w) as i64 + dy as i64);
                let known = x >= 0
                    && y >= 0
                    && x < w as i64
                    && y < h as i64
                    && !hole[y as usize * w + x as usize];
                if known {
                    lands += 1;
                    if 2 * lands >= holes.len() {
                        return true;
                    }
                } else {
                    misses += 1;
                    if 2 * misses > holes.len() {
                        return false;
                    }
                }
            }
            2 * lands >= holes.len()
        })
        .collect();
    if usable.is_empty() {
        return None;
    }
    let offsets = &usable[..];
    let near = near_hole(w, h, hole, reach);
    let n = 2 * r + 1;
    let (mut num, mut den, mut count) = (0.0f64, 0.0f64, 0usize);
    // Every second window on both axes: the ratio is a sum over a dense ring, and a
    // quarter of its windows estimate it for a quarter of the cost.
    let sampled = |q: usize| (q % w).is_multiple_of(2) && (q / w).is_multiple_of(2);
    for q in (0..w * h).filter(|&q| near[q] && valid[q] && sampled(q)) {
        let (qx, qy) = ((q % w) as i64, (q / w) as i64);
        let mut mean = [0.0f32; 4];
        for yy in 0..n {
            for xx in 0..n {
                let v = px[q - r * w - r + yy * w + xx];
                for k in 0..4 {
                    mean[k] += v[k];
                }
            }
        }
        let mean = mean.map(|v| v / (n * n) as f32);
        let mut flat = 0.0f32;
        for yy in 0..n {
            for xx in 0..n {
                let v = px[q - r * w - r + yy * w + xx];
                for k in 0..4 {
                    flat += (v[k] - mean[k]) * (v[k] - mean[k]);
                }
            }
        }
        let mut best = f32::INFINITY;
        for &(dx, dy) in offsets {
            let (sx, sy) = (qx + dx as i64, qy + dy as i64);
            if sx < 0 || sy < 0 || sx >= w as i64 || sy >= h as i64 {
                continue;
            }
            let s = sy as usize * w + sx as usize;
            if valid[s] {
                best = best.min(ssd(px, w, r, q, s, best));
            }
        }
        if best.is_finite() {
            num += best as f64;
            den += flat as f64;
            count += 1;
        }
    }
    (count > 0 && den > 0.0).then(|| num / den)
}

/// `offsets` (found at a level `shift` octaves finer) at this level: divided by `2^shift`,
/// rounded, duplicates and offsets shorter than a patch dropped, order kept.
pub fn coarsen(offsets: &[(i32, i32)], shift: u32, patch: usize) -> Vec<(i32, i32)> {
    let s = 1i32 << shift;
    let mut out: Vec<(i32, i32)> = Vec::with_capacity(offsets.len());
    for &(dx, dy) in offsets {
        let o = (
            (dx as f32 / s as f32).round() as i32,
            (dy as f32 / s as f32).round() as i32,
        );
        if o.0.unsigned_abs().max(o.1.unsigned_abs()) as usize >= patch.div_ceil(2)
            && !out.contains(&o)
        {
            out.push(o);
        }
    }
    out
}

/// Sweeps of the label smoothing ([`label_fill`]).
const SWEEPS: usize = 4;

/// He & Sun's completion by offset labelling: every hole pixel `p` of `px` takes the colour
/// of `p + o` for one offset `o` of `offsets` landing on a known pixel, chosen so that
/// neighbouring copies agree (a seam is paid only where two copies differ, Kwatra et al.
/// 2003). Known pixels carry the identity offset, so a hole pixel next to the known ring
/// pays for copies that disagree with the ring. The labelling grows from the ring inwards
/// (the ring's pixels take the offset that best reproduces the known pixels around them;
/// each further layer the neighbours' offset with the cheapest seams), then ICM sweeps
/// over each pixel's own and its neighbours' labels: a practical stand-in for the paper's
/// alpha-expansion. What the copies still get wrong on the ring (a per-slab tone) is spread
/// over the hole harmonically, as [`crate::patchmatch`] does. The guide (channel 3) is
/// part of every cost, so copies stay on their surface. With surface `labels` (one per
/// pixel, as [`crate::patchmatch::complete_labelled`]; empty = none) a hole pixel copies
/// only known pixels of its own surface, and a hole spanning two surfaces is left to
/// PatchMatch: the ring correction would spread one surface's tone into the other.
/// Returns false (and leaves `px`) when some hole pixel has no offset landing on a known
/// pixel of its surface.
#[allow(clippy::too_many_arguments)]
pub fn label_fill(
    w: usize,
    h: usize,
    px: &mut [[f32; 4]],
    hole: &[bool],
    labels: &[u8],
    offsets: &[(i32, i32)],
    r: usize,
    tol: f64,
) -> bool {
    const NONE: u16 = u16::MAX;
    use crate::patchmatch::NO_LABEL;
    if offsets.is_empty() || !hole.iter().any(|&b| b) {
        return false;
    }
    if !labels.is_empty() {
        let mut surfaces = (0..w * h)
            .filter(|&p| hole[p] && labels[p] != NO_LABEL)
            .map(|p| labels[p]);
        if let Some(first) = surfaces.next()
            && surfaces.any(|l| l != first)
        {
            return false;
        }
    }
    let same_surface =
        |p: usize, q: usize| labels.is_empty() || labels[p] == NO_LABEL || labels[p] == labels[q];
    let src = |p: usize, o: (i32, i32)| -> Option<usize> {
        let (x, y) = ((p % w) as i64 + o.0 as i64, (p / w) as i64 + o.1 as i64);
        (x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h)
            .then(|| y as usize * w + x as usize)
    };
    let known_src = |p: usize, o: (i32, i32)| src(p, o).filter(|&q| !hole[q] && same_surface(p, q));
    let d2 = |a: &[f32; 4], b: &[f32; 4]| {
        let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2], a[3] - b[3]];
        d[0] * d[0] + d[1] * d[1] + d[2] * d[2] + d[3] * d[3]
    };
    let off = |l: u16| offsets[l as usize];
    let nbrs = |p: usize| {
        let (x, y) = (p % w, p / w);
        [
            (x > 0).then(|| p - 1),
            (x + 1 < w).then(|| p + 1),
            (y > 0).then(|| p - w),
            (y + 1 < h).then(|| p + w),
        ]
    };
    let mut label = vec![NONE; w * h];
    // Colour of pixel x under label l: the copy, or the known value for the identity.
    let colour = |label_l: u16, x: usize| -> Option<[f32; 4]> {
        if label_l == NONE {
            (!hole[x]).then(|| px[x])
        } else {
            known_src(x, off(label_l)).map(|q| px[q])
        }
    };
    // Seam between hole pixel p with label a and neighbour q (label b, NONE when known or
    // not yet labelled): both copies compared at both pixels where both are defined.
    let seam = |label: &[u16], p: usize, q: usize, a: u16| -> Option<f32> {
        let b = label[q];
        if hole[q] && b == NONE {
            return None;
        }
        if a == b {
            return Some(0.0);
        }
        let mut c = 0.0;
        for x in [p, q] {
            match (colour(a, x), colour(b, x)) {
                (Some(u), Some(v)) => c += d2(&u, &v),
                (None, _) if x == q => c += 1e6,
                _ => {}
            }
        }
        Some(c)
    };
    let cost = |label: &[u16], p: usize, a: u16| -> f32 {
        nbrs(p)
            .into_iter()
            .flatten()
            .filter_map(|q| seam(label, p, q, a))
            .sum()
    };
    // Layers of the hole by 4-connected distance from the known ring.
    let mut layer: Vec<usize> = (0..w * h)
        .filter(|&p| hole[p] && nbrs(p).into_iter().flatten().any(|q| !hole[q]))
        .collect();
    let mut seen = hole.iter().map(|&b| !b).collect::<Vec<bool>>();
    for &p in &layer {
        seen[p] = true;
    }
    let mut order: Vec<usize> = Vec::new();
    let ri = r as i64;
    let mut first = true;
    while !layer.is_empty() {
        for &p in &layer {
            let mut cands: Vec<u16> = Vec::with_capacity(4);
            if !first {
                for q in nbrs(p).into_iter().flatten() {
                    let l = label[q];
                    if hole[q] && l != NONE && !cands.contains(&l) && known_src(p, off(l)).is_some()
                    {
                        cands.push(l);
                    }
                }
            }
            let (mut bl, mut bc) = (NONE, f32::INFINITY);
            if cands.is_empty() {
                // The ring (or no usable neighbour): every offset, scored on the known
                // pixels of the window around p that it reproduces.
                let (x, y) = ((p % w) as i64, (p / w) as i64);
                for (li, &o) in offsets.iter().enumerate() {
                    if known_src(p, o).is_none() {
                        continue;
                    }
                    let (mut e, mut n) = (0.0f32, 0usize);
                    for yy in (y - ri).max(0)..=(y + ri).min(h as i64 - 1) {
                        for xx in (x - ri).max(0)..=(x + ri).min(w as i64 - 1) {
                            let q = yy as usize * w + xx as usize;
                            if let (false, Some(s)) = (hole[q], known_src(q, o)) {
                                e += d2(&px[q], &px[s]);
                                n += 1;
                            }
                        }
                    }
                    let c = if n > 0 {
                        e / n as f32 + cost(&label, p, li as u16) * 1e-3
                    } else {
                        cost(&label, p, li as u16)
                    };
                    if c < bc {
                        (bl, bc) = (li as u16, c);
                    }
                }
            } else {
                for &a in &cands {
                    let c = cost(&label, p, a);
                    if c < bc {
                        (bl, bc) = (a, c);
                    }
                }
            }
            if bl == NONE {
                return false;
            }
            label[p] = bl;
        }
        order.extend_from_slice(&layer);
        let mut next = Vec::new();
        for &p in &layer {
            for q in nbrs(p).into_iter().flatten() {
                if !seen[q] {
                    seen[q] = true;
                    next.push(q);
                }
            }
        }
        layer = next;
        first = false;
    }
    for sweep in 0..SWEEPS {
        let mut changed = 0usize;
        for i in 0..order.len() {
            let p = if sweep % 2 == 0 {
                order[i]
            } else {
                order[order.len() - 1 - i]
            };
            let cur = label[p];
            let (mut bl, mut bc) = (cur, cost(&label, p, cur));
            for q in nbrs(p).into_iter().flatten() {
                let a = label[q];
                if !hole[q] || a == cur || a == bl || known_src(p, off(a)).is_none() {
                    continue;
                }
                let c = cost(&label, p, a);
                if c < bc {
                    (bl, bc) = (a, c);
                }
            }
            if bl != cur {
                label[p] = bl;
                changed += 1;
            }
        }
        if changed == 0 {
            break;
        }
    }
    // Copy, then correct what the copies get wrong on the known ring.
    let mut chans: Vec<Vec<f64>> = vec![vec![f64::NAN; w * h]; 3];
    for p in 0..w * h {
        if hole[p] {
            continue;
        }
        let (mut acc, mut n) = ([0.0f64; 3], 0);
        for q in nbrs(p).into_iter().flatten() {
            if hole[q]
                && same_surface(q, p)
                && let Some(s) = src(p, off(label[q]))
            {
                for (c, a) in acc.iter_mut().enumerate() {
                    *a += (px[p][c] - px[s][c]) as f64;
                }
                n += 1;
            }
        }
        if n > 0 {
            for (c, a) in acc.iter().enumerate() {
                chans[c][p] = a / n as f64;
            }
        }
    }
    let copy: Vec<[f32; 4]> = order
        .iter()
        .map(|&p| px[known_src(p, off(label[p])).unwrap_or(p)])
        .collect();
    let corrected = crate::solve::fill_harmonic_channels(w, h, &mut chans, hole, tol).is_ok();
    for (&p, c) in order.iter().zip(&copy) {
        for (k, ch) in chans.iter().enumerate() {
            let d = if corrected { ch[p] as f32 } else { 0.0 };
            px[p][k] = c[k] + d;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    fn valid_all(w: usize, h: usize, r: usize, hole: &[bool]) -> Vec<bool> {
        (0..w * h)
            .map(|p| {
                let (x, y) = (p % w, p / w);
                x >= r
                    && y >= r
                    && x + r < w
                    && y + r < h
                    && (y - r..=y + r).all(|yy| (x - r..=x + r).all(|xx| !hole[yy * w + xx]))
            })
            .collect()
    }

    #[test]
    fn a_grid_of_joints_peaks_at_its_period() {
        // Concrete slabs 23 px wide with 2 px dark joints and a grain that never repeats.
        let (w, h) = (180, 150);
        let mut s = 77u64;
        let px: Vec<[f32; 4]> = (0..w * h)
            .map(|p| {
                let (x, y) = (p % w, p / w);
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let g = ((s >> 33) % 16) as f32;
                let v = if x % 23 < 2 || y % 23 < 2 {
                    80.0
                } else {
                    150.0
                } + g;
                [v, v, v, 0.0]
            })
            .collect();
        let hole: Vec<bool> = (0..w * h)
            .map(|p| (60..110).contains(&(p % w)) && (50..95).contains(&(p / w)))
            .collect();
        let valid = valid_all(w, h, 3, &hole);
        let offs = dominant(w, h, &px, &valid, 3, &Params::default(), 9);
        assert!(!offs.is_empty());
        // Every one of the strongest offsets is a multiple of the period on both axes.
        for &(dx, dy) in offs.iter().take(6) {
            let near = |v: i32| (v.rem_euclid(23)).min(23 - v.rem_euclid(23)) <= 1;
            assert!(near(dx) && near(dy), "offset ({dx}, {dy}) in {offs:?}");
        }
        assert_eq!(offs, dominant(w, h, &px, &valid, 3, &Params::default(), 9));
        // The joints around the hole are what the offsets explain.
        let e = explained(w, h, &px, &valid, &hole, &offs, 3, REACH_RADII * 3).unwrap();
        assert!(e <= MAX_UNEXPLAINED / 2.0, "unexplained {e:.3}");
    }

    /// A hash of `(x, y)` in [0, 1): reproducible grain for the generated grounds.
    fn noise(x: u64, y: u64) -> f32 {
        let mut v = x.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ y.wrapping_mul(0xc2b2_ae3d_27d4_eb4f);
        v ^= v >> 31;
        v = v.wrapping_mul(0xbf58_476d_1ce4_e5b9);
        (v >> 40) as f32 / (1u64 << 24) as f32
    }

    #[test]
    fn stochastic_texture_is_not_regular_structure() {
        // Blotchy ground (value noise at 9 px) with a per-pixel grain: it repeats nowhere,
        // yet its offset histogram still has peaks.
        let (w, h) = (180, 150);
        let hash = |x: i64, y: i64| noise(x as u64, y as u64);
        let px: Vec<[f32; 4]> = (0..w * h)
            .map(|p| {
                let (x, y) = ((p % w) as f32 / 9.0, (p / w) as f32 / 9.0);
                let (x0, y0) = (x.floor(), y.floor());
                let (fx, fy) = (x - x0, y - y0);
                let c = |dx: f32, dy: f32| hash((x0 + dx) as i64, (y0 + dy) as i64 + 1000);
                let blotch = (c(0.0, 0.0) * (1.0 - fx) + c(1.0, 0.0) * fx) * (1.0 - fy)
                    + (c(0.0, 1.0) * (1.0 - fx) + c(1.0, 1.0) * fx) * fy;
                let v = 90.0 + 60.0 * blotch + 12.0 * hash((p % w) as i64, (p / w) as i64);
                [v, v * 0.97, v * 0.9, 0.0]
            })
            .collect();
        let hole: Vec<bool> = (0..w * h)
            .map(|p| (60..110).contains(&(p % w)) && (50..95).contains(&(p / w)))
            .collect();
        let valid = valid_all(w, h, 3, &hole);
        let offs = dominant(w, h, &px, &valid, 3, &Params::default(), 9);
        assert!(!offs.is_empty(), "the histogram of chance has peaks too");
        let e = explained(w, h, &px, &valid, &hole, &offs, 3, REACH_RADII * 3).unwrap();
        assert!(e > 2.0 * MAX_UNEXPLAINED, "unexplained {e:.3}");
    }

    #[test]
    fn a_masked_row_of_parked_cars_is_not_regular_structure() {
        // Bays every 25 px with a car in each; the whole row is one hole but for the cars'
        // 2 px ends, which repeat at the bay period around it. That period lands inside
        // the row, so the offsets that can fill it explain nothing.
        let (w, h) = (240, 150);
        let hash = |x: usize, y: usize| noise(x as u64, y as u64);
        let px: Vec<[f32; 4]> = (0..w * h)
            .map(|p| {
                let (x, y) = (p % w, p / w);
                let in_row = (45..105).contains(&y);
                let v = if in_row && x % 25 == 0 {
                    220.0
                } else if in_row && (50..100).contains(&y) && (4..22).contains(&(x % 25)) {
                    40.0 + 30.0 * ((x / 25) % 3) as f32
                } else {
                    100.0
                } + 16.0 * hash(x, y);
                [v, v, v, 0.0]
            })
            .collect();
        let hole: Vec<bool> = (0..w * h)
            .map(|p| (20..220).contains(&(p % w)) && (52..98).contains(&(p / w)))
            .collect();
        let valid = valid_all(w, h, 3, &hole);
        let offs = dominant(w, h, &px, &valid, 3, &Params::default(), 9);
        assert!(
            offs.iter()
                .any(|&(dx, dy)| dx.abs() % 25 <= 1 && dy.abs() <= 1),
            "the bay period is a dominant offset: {offs:?}"
        );
        let e = explained(w, h, &px, &valid, &hole, &offs, 3, REACH_RADII * 3);
        assert!(e.is_none_or(|e| e > MAX_UNEXPLAINED), "unexplained {e:?}");
    }

    #[test]
    fn coarsen_halves_rounds_and_dedups() {
        assert_eq!(
            coarsen(&[(46, 0), (47, 1), (2, 0), (0, -23)], 1, 7),
            vec![(23, 0), (24, 1), (0, -12)]
        );
    }
}
