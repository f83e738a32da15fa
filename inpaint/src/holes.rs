//! What a hole is: the mosaic a fill reads, its 8-connected masked components (labelled
//! from row runs, split by instance ids), and the windows and crops the fills work on.
//!
//! One labelling for both drivers: [`crate::fill::inpaint_mosaic`] runs it on the whole
//! mask ([`components_by`]), [`crate::stream`] on the runs it gathers patch by patch
//! ([`Runs`], [`run_components`]), so the same holes are filled either way. It sits below
//! `fill`, `stream` and `onnx_fill`, which all speak in these types.

use deocclude::labels::UnionFind;

/// A global raster: colour, height and the fill mask, row-major.
#[derive(Debug, Clone)]
pub struct Mosaic {
    pub w: usize,
    pub h: usize,
    pub rgb: Vec<[u8; 3]>,
    pub height: Vec<f32>,
    pub mask: Vec<bool>,
}

/// One 8-connected masked component.
#[derive(Debug, Clone)]
pub struct Component {
    /// Global pixel indices (`y·w + x`), in scan order.
    pub pixels: Vec<usize>,
    pub x0: usize,
    pub y0: usize,
    pub x1: usize,
    pub y1: usize,
}

impl Component {
    pub(crate) fn first(&self, w: usize) -> (usize, usize) {
        (self.pixels[0] % w, self.pixels[0] / w)
    }
    pub(crate) fn side(&self) -> usize {
        (self.x1 - self.x0).max(self.y1 - self.y0) + 1
    }
}

/// 8-connected components of `mask`, ordered by their first pixel.
pub fn components(w: usize, h: usize, mask: &[bool]) -> Vec<Component> {
    components_by(w, h, mask, None)
}

/// Like [`components`], but with `regions` (one id per pixel, e.g. segment's instance
/// ids) a component is split where the ids differ: touching occluders — a car on the
/// quay edge and the vessel berthed below it — are filled as separate regions, each from
/// its own surroundings, the other one left out. A component is kept whole when one of
/// its parts would touch no unmasked pixel (enclosed by the others: nothing to fill from).
pub fn components_by(w: usize, h: usize, mask: &[bool], regions: Option<&[u16]>) -> Vec<Component> {
    // The streamed path's run labelling ([`run_components`]): one implementation of the
    // component rule for both paths, and a scan of runs instead of a per-pixel flood.
    let mut list = Vec::new();
    for (y, row) in mask.chunks_exact(w).take(h).enumerate() {
        let mut x = 0;
        while let Some(x0) = next_masked(row, x) {
            let id = regions.map_or(0, |r| r[y * w + x0]);
            let mut x1 = x0 + 1;
            while x1 < w && row[x1] && regions.is_none_or(|r| r[y * w + x1] == id) {
                x1 += 1;
            }
            list.push(Run {
                y: y as u32,
                x0: x0 as u32,
                x1: x1 as u32,
                id,
            });
            x = x1;
        }
    }
    let runs = Runs::new(list, h, regions.is_none());
    let comps = run_components(&runs, w, h, regions.is_some());
    (0..comps.len())
        .map(|k| comps.component(k, &runs, w))
        .collect()
}

/// The first masked pixel of `row` at or after `from`. Most of a mask is unmasked: those
/// stretches are skipped 32 pixels at a time by an OR over the block, which compiles to
/// a few vector instructions (a byte-by-byte search was 2.7 % of a biharmonic bench call,
/// run before the workers start).
fn next_masked(row: &[bool], from: usize) -> Option<usize> {
    let mut x = from;
    while let Some(block) = row.get(x..x + 32) {
        if block.iter().fold(false, |a, &b| a | b) {
            break;
        }
        x += 32;
    }
    row[x..].iter().position(|&m| m).map(|s| x + s)
}

/// A window of the mosaic: `[x0, x1) × [y0, y1)`.
#[derive(Debug, Clone, Copy)]
pub struct Window {
    pub x0: usize,
    pub y0: usize,
    pub x1: usize,
    pub y1: usize,
}

impl Window {
    pub(crate) fn around(c: &Component, margin: usize, w: usize, h: usize) -> Window {
        Window {
            x0: c.x0.saturating_sub(margin),
            y0: c.y0.saturating_sub(margin),
            x1: (c.x1 + 1 + margin).min(w),
            y1: (c.y1 + 1 + margin).min(h),
        }
    }
    pub fn w(&self) -> usize {
        self.x1 - self.x0
    }
    pub fn h(&self) -> usize {
        self.y1 - self.y0
    }
    /// Crop index of global index `p` (which must lie inside).
    pub(crate) fn local(&self, p: usize, gw: usize) -> usize {
        (p / gw - self.y0) * self.w() + (p % gw - self.x0)
    }
    /// Global `(x, y)` of crop index `i`.
    pub(crate) fn xy(&self, i: usize) -> (usize, usize) {
        (self.x0 + i % self.w(), self.y0 + i / self.w())
    }
    pub fn area(&self) -> usize {
        self.w() * self.h()
    }
    /// The smallest window holding both.
    pub fn union(&self, o: &Window) -> Window {
        Window {
            x0: self.x0.min(o.x0),
            y0: self.y0.min(o.y0),
            x1: self.x1.max(o.x1),
            y1: self.y1.max(o.y1),
        }
    }
    pub fn contains(&self, o: &Window) -> bool {
        o.x0 >= self.x0 && o.y0 >= self.y0 && o.x1 <= self.x1 && o.y1 <= self.y1
    }
}

/// A rectangle of a `gw × gh` global mosaic held in memory: `m` holds the global pixels
/// `[x0, x0 + m.w) × [y0, y0 + m.h)`. The fills read the mosaic only through a crop, so
/// the same code fills on the whole mosaic ([`Crop::whole`]) and on a window of it that
/// the streamed driver ([`crate::stream`]) assembled from a few patches; a fill that sees
/// the same pixels in its window gives the same result either way.
#[derive(Debug, Clone, Copy)]
pub struct Crop<'a> {
    pub m: &'a Mosaic,
    pub x0: usize,
    pub y0: usize,
    pub gw: usize,
    pub gh: usize,
}

impl<'a> Crop<'a> {
    pub fn whole(m: &'a Mosaic) -> Self {
        Crop {
            m,
            x0: 0,
            y0: 0,
            gw: m.w,
            gh: m.h,
        }
    }
    /// The window this crop covers.
    pub fn window(&self) -> Window {
        Window {
            x0: self.x0,
            y0: self.y0,
            x1: self.x0 + self.m.w,
            y1: self.y0 + self.m.h,
        }
    }
    /// Index into `m` of global pixel `(x, y)` (which must lie inside).
    #[inline]
    pub(crate) fn at(&self, x: usize, y: usize) -> usize {
        (y - self.y0) * self.m.w + (x - self.x0)
    }
    /// `win` of this crop as a mosaic of its own and `c` moved into it, for the fills
    /// that index a [`Mosaic`] directly (the ONNX ones). The whole mosaic is used as is.
    pub(crate) fn localized(
        &self,
        c: &Component,
        win: &Window,
    ) -> (std::borrow::Cow<'a, Mosaic>, Component, Window) {
        if self.x0 == 0 && self.y0 == 0 && self.m.w == self.gw && self.m.h == self.gh {
            return (std::borrow::Cow::Borrowed(self.m), c.clone(), *win);
        }
        let (w, h) = (win.w(), win.h());
        let mut m = Mosaic {
            w,
            h,
            rgb: Vec::with_capacity(w * h),
            height: Vec::with_capacity(w * h),
            mask: Vec::with_capacity(w * h),
        };
        for y in win.y0..win.y1 {
            let r = self.at(win.x0, y)..self.at(win.x0, y) + w;
            m.rgb.extend_from_slice(&self.m.rgb[r.clone()]);
            m.height.extend_from_slice(&self.m.height[r.clone()]);
            m.mask.extend_from_slice(&self.m.mask[r]);
        }
        let pixels = c
            .pixels
            .iter()
            .map(|&p| (p / self.gw - win.y0) * w + (p % self.gw - win.x0))
            .collect();
        let lc = Component {
            pixels,
            x0: c.x0 - win.x0,
            y0: c.y0 - win.y0,
            x1: c.x1 - win.x0,
            y1: c.y1 - win.y0,
        };
        let lw = Window {
            x0: 0,
            y0: 0,
            x1: w,
            y1: h,
        };
        (std::borrow::Cow::Owned(m), lc, lw)
    }
}

/// One run of masked pixels of the global mask: row `y`, columns `[x0, x1)`, one
/// instance id.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) struct Run {
    pub(crate) y: u32,
    pub(crate) x0: u32,
    pub(crate) x1: u32,
    pub(crate) id: u16,
}

/// The owner-rule global mask as runs, sorted in scan order, indexed by row.
pub(crate) struct Runs {
    pub(crate) runs: Vec<Run>,
    pub(crate) row_start: Vec<usize>,
}

impl Runs {
    pub(crate) fn new(mut runs: Vec<Run>, gh: usize, merge_ids: bool) -> Runs {
        runs.sort_unstable();
        let mut out: Vec<Run> = Vec::with_capacity(runs.len());
        for r in runs {
            match out.last_mut() {
                Some(l) if l.y == r.y && l.x1 >= r.x0 && (merge_ids || l.id == r.id) => {
                    l.x1 = l.x1.max(r.x1)
                }
                _ => out.push(r),
            }
        }
        let mut row_start = vec![0; gh + 1];
        for r in &out {
            row_start[r.y as usize + 1] += 1;
        }
        for y in 0..gh {
            row_start[y + 1] += row_start[y];
        }
        Runs {
            runs: out,
            row_start,
        }
    }
    pub(crate) fn row(&self, y: usize) -> &[Run] {
        &self.runs[self.row_start[y]..self.row_start[y + 1]]
    }
    /// Index of the first run of row `y` ending after column `x`.
    pub(crate) fn first_after(&self, y: usize, x: u32) -> usize {
        let row = self.row(y);
        self.row_start[y] + row.partition_point(|r| r.x1 <= x)
    }
    /// The run holding `(x, y)`.
    pub(crate) fn find(&self, x: u32, y: usize) -> Option<usize> {
        let k = self.first_after(y, x);
        (k < self.row_start[y + 1] && self.runs[k].x0 <= x).then_some(k)
    }
    /// Whether some pixel of row `y` in `[x0, x1)` is not masked.
    pub(crate) fn gap_in(&self, y: usize, x0: u32, x1: u32) -> bool {
        let mut pos = x0;
        for r in &self.runs[self.first_after(y, x0)..self.row_start[y + 1]] {
            if r.x0 > pos {
                return true;
            }
            pos = r.x1;
            if pos >= x1 {
                return false;
            }
        }
        pos < x1
    }
}

/// The components: each a list of runs (CSR), with its bounding box.
pub(crate) struct Comps {
    /// Component of every run, and the run's offset in its component's pixel order.
    pub(crate) run_comp: Vec<u32>,
    pub(crate) run_off: Vec<u32>,
    pub(crate) start: Vec<usize>,
    pub(crate) runs: Vec<u32>,
    pub(crate) bbox: Vec<[u32; 4]>,
}

impl Comps {
    pub(crate) fn len(&self) -> usize {
        self.bbox.len()
    }
    pub(crate) fn runs_of(&self, k: usize) -> &[u32] {
        &self.runs[self.start[k]..self.start[k + 1]]
    }
    /// Component `k` in the form the fills take (global pixel indices).
    pub(crate) fn component(&self, k: usize, runs: &Runs, gw: usize) -> Component {
        let mut pixels = Vec::new();
        for &r in self.runs_of(k) {
            let r = runs.runs[r as usize];
            let row = r.y as usize * gw;
            pixels.extend((r.x0 as usize..r.x1 as usize).map(|x| row + x));
        }
        let [x0, y0, x1, y1] = self.bbox[k].map(|v| v as usize);
        Component {
            pixels,
            x0,
            y0,
            x1,
            y1,
        }
    }
}

/// 8-connected components of the runs, split by instance id as
/// [`components_by`] splits them when `regions`, ordered by their first pixel.
pub(crate) fn run_components(runs: &Runs, gw: usize, gh: usize, regions: bool) -> Comps {
    let rs = &runs.runs;
    let n = rs.len();
    let mut plain = UnionFind::new(n);
    let mut parts = UnionFind::new(n);
    for y in 0..gh {
        let (a0, a1) = (runs.row_start[y], runs.row_start[y + 1]);
        for a in a0..a1 {
            // Touching runs of one row (different ids, or they would be one run).
            if a + 1 < a1 && rs[a].x1 == rs[a + 1].x0 {
                plain.union(a as u32, a as u32 + 1);
                if rs[a].id == rs[a + 1].id {
                    parts.union(a as u32, a as u32 + 1);
                }
            }
            if y + 1 >= gh {
                continue;
            }
            // Runs of the next row 8-adjacent to this one.
            let below_end = runs.row_start[y + 2];
            let from = runs.first_after(y + 1, rs[a].x0.saturating_sub(1));
            for b in from..below_end {
                if rs[b].x0 > rs[a].x1 {
                    break;
                }
                plain.union(a as u32, b as u32);
                if rs[a].id == rs[b].id {
                    parts.union(a as u32, b as u32);
                }
            }
        }
    }
    // A part is filled on its own only if every part of its plain component touches an
    // unmasked pixel (4-adjacent, inside the lattice).
    let key: Vec<u32> = if regions {
        let touches = |r: &Run| {
            let y = r.y as usize;
            (r.x0 > 0 && runs.find(r.x0 - 1, y).is_none())
                || ((r.x1 as usize) < gw && runs.find(r.x1, y).is_none())
                || (y > 0 && runs.gap_in(y - 1, r.x0, r.x1))
                || (y + 1 < gh && runs.gap_in(y + 1, r.x0, r.x1))
        };
        let mut part_ground = vec![false; n];
        for (k, r) in rs.iter().enumerate() {
            if touches(r) {
                let p = parts.find(k as u32);
                part_ground[p as usize] = true;
            }
        }
        let mut split_ok = vec![true; n];
        for (k, &ground) in part_ground.iter().enumerate() {
            if parts.find(k as u32) == k as u32 && !ground {
                let q = plain.find(k as u32);
                split_ok[q as usize] = false;
            }
        }
        (0..n as u32)
            .map(|k| {
                let q = plain.find(k);
                if split_ok[q as usize] {
                    parts.find(k)
                } else {
                    q
                }
            })
            .collect()
    } else {
        (0..n as u32).map(|k| plain.find(k)).collect()
    };
    // Numbered by first pixel: runs are in scan order and a root is its set's first run.
    let mut id_of = vec![u32::MAX; n];
    let mut run_comp = vec![0u32; n];
    let mut count = 0u32;
    for k in 0..n {
        let root = key[k] as usize;
        if id_of[root] == u32::MAX {
            id_of[root] = count;
            count += 1;
        }
        run_comp[k] = id_of[root];
    }
    drop(key);
    let nc = count as usize;
    let mut start = vec![0usize; nc + 1];
    for &c in &run_comp {
        start[c as usize + 1] += 1;
    }
    for c in 0..nc {
        start[c + 1] += start[c];
    }
    let mut fill_at = start.clone();
    let mut list = vec![0u32; n];
    let mut run_off = vec![0u32; n];
    let mut pix = vec![0u32; nc];
    let mut bbox = vec![[u32::MAX, u32::MAX, 0, 0]; nc];
    for (k, r) in rs.iter().enumerate() {
        let c = run_comp[k] as usize;
        list[fill_at[c]] = k as u32;
        fill_at[c] += 1;
        run_off[k] = pix[c];
        pix[c] += r.x1 - r.x0;
        let b = &mut bbox[c];
        b[0] = b[0].min(r.x0);
        b[1] = b[1].min(r.y);
        b[2] = b[2].max(r.x1 - 1);
        b[3] = b[3].max(r.y);
    }
    Comps {
        run_comp,
        run_off,
        start,
        runs: list,
        bbox,
    }
}

#[cfg(test)]
mod component_tests {
    //! The run labelling against the per-pixel flood it replaced (commit 89f2273), kept
    //! here as the reference: same components, same order, same pixels.
    use super::{Component, components_by};

    fn reference(w: usize, h: usize, mask: &[bool], regions: Option<&[u16]>) -> Vec<Component> {
        let plain = ref_flood(w, h, mask, |_, _| true);
        let Some(r) = regions else {
            return plain;
        };
        let parts = ref_flood(w, h, mask, |a, b| r[a] == r[b]);
        let mut owner = vec![usize::MAX; w * h];
        for (k, c) in plain.iter().enumerate() {
            for &p in &c.pixels {
                owner[p] = k;
            }
        }
        let touches_ground = |c: &Component| {
            c.pixels.iter().any(|&p| {
                let (x, y) = (p % w, p / w);
                [
                    (x.wrapping_sub(1), y),
                    (x + 1, y),
                    (x, y.wrapping_sub(1)),
                    (x, y + 1),
                ]
                .iter()
                .any(|&(nx, ny)| nx < w && ny < h && !mask[ny * w + nx])
            })
        };
        let mut split_ok = vec![true; plain.len()];
        for c in &parts {
            if !touches_ground(c) {
                split_ok[owner[c.pixels[0]]] = false;
            }
        }
        let mut out: Vec<Component> = parts
            .into_iter()
            .filter(|c| split_ok[owner[c.pixels[0]]])
            .collect();
        out.extend(
            plain
                .into_iter()
                .enumerate()
                .filter(|(k, _)| !split_ok[*k])
                .map(|(_, c)| c),
        );
        out.sort_by_key(|c| c.pixels[0]);
        out
    }

    fn ref_flood(
        w: usize,
        h: usize,
        mask: &[bool],
        same: impl Fn(usize, usize) -> bool,
    ) -> Vec<Component> {
        let mut seen = vec![false; w * h];
        let mut out = Vec::new();
        let mut stack = Vec::new();
        for start in 0..w * h {
            if !mask[start] || seen[start] {
                continue;
            }
            seen[start] = true;
            stack.push(start);
            let mut px = Vec::new();
            while let Some(p) = stack.pop() {
                px.push(p);
                let (x, y) = (p % w, p / w);
                for dy in -1i64..=1 {
                    for dx in -1i64..=1 {
                        let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                        if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                            continue;
                        }
                        let q = ny as usize * w + nx as usize;
                        if mask[q] && !seen[q] && same(p, q) {
                            seen[q] = true;
                            stack.push(q);
                        }
                    }
                }
            }
            px.sort_unstable();
            let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
            for &p in &px {
                x0 = x0.min(p % w);
                x1 = x1.max(p % w);
                y0 = y0.min(p / w);
                y1 = y1.max(p / w);
            }
            out.push(Component {
                pixels: px,
                x0,
                y0,
                x1,
                y1,
            });
        }
        out
    }

    fn hash(x: usize, y: usize, s: u64) -> u64 {
        let mut h = (x as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
            ^ (y as u64).wrapping_mul(0xc2b2_ae3d_27d4_eb4f)
            ^ s;
        h ^= h >> 29;
        h = h.wrapping_mul(0xbf58_476d_1ce4_e5b9);
        h ^ (h >> 32)
    }

    #[test]
    fn run_labelling_equals_the_pixel_flood() {
        let (w, h) = (97, 61);
        let mut compared = 0;
        for seed in 0..12u64 {
            // Blobs (density rising with the seed) and instance ids in vertical bands, so
            // regions split components, some parts are enclosed and some touch the edge.
            let mask: Vec<bool> = (0..w * h)
                .map(|p| {
                    let (x, y) = (p % w, p / w);
                    let blob =
                        ((x / 7 + y / 5) % 3 == 0) || hash(x / 3, y / 3, seed) % 10 < seed % 8;
                    blob && !hash(x, y, seed + 99).is_multiple_of(13)
                })
                .collect();
            let ids: Vec<u16> = (0..w * h)
                .map(|p| {
                    let (x, y) = (p % w, p / w);
                    if (20..30).contains(&x) && (20..30).contains(&y) {
                        7
                    } else {
                        (x / 11) as u16
                    }
                })
                .collect();
            for regions in [None, Some(&ids[..])] {
                let got = components_by(w, h, &mask, regions);
                let want = reference(w, h, &mask, regions);
                assert_eq!(
                    got.len(),
                    want.len(),
                    "seed {seed}, regions {}",
                    regions.is_some()
                );
                for (a, b) in got.iter().zip(&want) {
                    assert_eq!(a.pixels, b.pixels, "seed {seed}");
                    assert_eq!((a.x0, a.y0, a.x1, a.y1), (b.x0, b.y0, b.x1, b.y1));
                }
                compared += got.len();
            }
        }
        assert!(compared > 200, "{compared} components compared");
    }
}
