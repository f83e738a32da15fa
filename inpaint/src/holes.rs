//! What a hole is: the mosaic a fill reads, its 8-connected masked components (labelled
//! from row runs, split by instance ids), and the windows and crops the fills work on.
//!
//! One labelling for both drivers and for segment: [`deocclude::labels`]'s run labelling,
//! which [`crate::fill::inpaint_mosaic`] runs on the whole mask ([`components_by`]) and
//! [`crate::stream`] on the runs it gathers patch by patch, so the same holes are filled
//! either way. It sits below
//! `fill`, `stream` and `onnx_fill`, which all speak in these types.

use deocclude::labels::{Comps, Runs, mask_runs, run_components};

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
    // The streamed path's run labelling (deocclude::labels): one implementation of the
    // component rule for both paths, and a scan of runs instead of a per-pixel flood.
    let runs = mask_runs(mask, w, h, regions);
    let comps = run_components(&runs, w, h, regions.is_some());
    (0..comps.len())
        .map(|k| component(&comps, k, &runs, w))
        .collect()
}

/// Component `k` of `comps` in the form the fills take (global pixel indices, its box).
pub(crate) fn component(comps: &Comps, k: usize, runs: &Runs, gw: usize) -> Component {
    let [x0, y0, x1, y1] = comps.bbox[k].map(|v| v as usize);
    Component {
        pixels: comps.pixels(k, runs, gw),
        x0,
        y0,
        x1,
        y1,
    }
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
