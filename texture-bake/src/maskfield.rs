//! The removal mask as one global field over the BEV lattice, and the blend weight.
//!
//! Masks come per patch; through the contract's overlap rule they form one global mask,
//! held as a bit per pixel of the blocks that hold a masked pixel
//! ([`deocclude::store::MaskStore`]), so a scene costs ~1 bit per pixel of its masked
//! blocks and nothing elsewhere.
//!
//! Support and weight. A texel takes part in the blend exactly where
//! [`deocclude::mosaic::sample_mask`] would say "masked" at its position (nearest global pixel), so
//! texels outside the mask stay bit for bit. Inside, the weight ramps with the Euclidean
//! distance `d` (BEV pixels) from the pixel centre to the nearest unmasked pixel centre:
//! `w = min(1, d / feather)`; `feather ≤ 1` gives a hard mask (`d ≥ 1` inside). The ramp is
//! the feather: the inpainted color fades in over the mask's first `feather` pixels rather
//! than starting with a step at its border. The distance is only needed below `feather`,
//! so it is computed block by block on the block plus a halo of `ceil(feather)` pixels
//! (an unmasked pixel nearer than `feather` lies inside it; a farther one gives 1 either
//! way), and weights are kept only for blocks where one is below 1.
//!
//! [`MaskField::touches`] is the conservative triangle test: a triangle is baked when its
//! footprint (XY) meets the closed square of any masked pixel, whichever part of it does.

use deocclude::grid::Grid;
use deocclude::store::{BLOCK, MaskStore};
use image::GrayImage;
use rayon::prelude::*;

const B: i64 = BLOCK as i64;

/// The global mask with blend weights.
#[derive(Debug, Clone)]
pub struct MaskField {
    mask: MaskStore,
    /// Per block: index into `ramp`, or `u32::MAX` where every masked pixel weighs 1.
    ramp_of: Vec<u32>,
    /// Weights of a block's pixels (`BLOCK²`, row by row), 0 where unmasked.
    ramp: Vec<Box<[f32]>>,
}

impl MaskField {
    /// Builds the field from the per-patch masks (row-major, as the scene lists patches;
    /// value ≥ 128 = masked, as [`deocclude::mosaic::sample_mask`] reads them).
    pub fn new(grid: &Grid, masks: &[GrayImage], feather: f64) -> Self {
        Self::from_store(MaskStore::from_masks(grid, masks), feather)
    }

    /// Builds the field from a list of masked global pixels.
    pub fn from_pixels(grid: &Grid, owned: &[(i64, i64)], feather: f64) -> Self {
        Self::from_store(MaskStore::from_pixels(grid, owned), feather)
    }

    /// Builds the field (its weights) over a folded mask.
    pub fn from_store(mask: MaskStore, feather: f64) -> Self {
        let blocks = *mask.blocks();
        let mut ramp_of = vec![u32::MAX; blocks.count()];
        let mut ramp = vec![];
        if feather > 1.0 {
            let halo = feather.ceil() as i64;
            let ramps: Vec<(usize, Box<[f32]>)> = (0..blocks.count())
                .into_par_iter()
                .filter(|&b| mask.block_masked(b))
                .filter_map(|b| block_ramp(&mask, b, halo, feather).map(|r| (b, r)))
                .collect();
            for (b, r) in ramps {
                ramp_of[b] = ramp.len() as u32;
                ramp.push(r);
            }
        }
        MaskField {
            mask,
            ramp_of,
            ramp,
        }
    }

    pub fn grid(&self) -> &Grid {
        self.mask.grid()
    }

    /// The folded mask.
    pub fn mask(&self) -> &MaskStore {
        &self.mask
    }

    /// Number of masked global pixels.
    pub fn masked_pixels(&self) -> u64 {
        self.mask.masked_pixels()
    }

    pub fn is_empty(&self) -> bool {
        self.mask.masked_pixels() == 0
    }

    /// Bytes held: mask bits and the kept weights.
    pub fn bytes(&self) -> usize {
        self.mask.bytes() + self.ramp_of.len() * 4 + self.ramp.len() * (B * B) as usize * 4
    }

    /// Blocks whose weights are kept (a masked pixel below weight 1).
    pub fn ramp_blocks(&self) -> usize {
        self.ramp.len()
    }

    /// Blend weight at scene-frame `(x, y)` (0 outside the mask).
    #[inline]
    pub fn weight(&self, x: f64, y: f64) -> f32 {
        let (u, v) = self.grid().world_to_pixel(x, y);
        // The same rounding as `mosaic::sample_mask`.
        let (gc, gr) = (u.round() as i64, v.round() as i64);
        if !self.mask.get(gc, gr) {
            return 0.0;
        }
        let b = (gr / B) as usize * self.mask.blocks().cols as usize + (gc / B) as usize;
        match self.ramp_of[b] {
            u32::MAX => 1.0,
            k => self.ramp[k as usize][((gr % B) * B + gc % B) as usize],
        }
    }

    /// Whether a triangle given by scene-frame XY corners meets the closed square of any
    /// masked pixel (conservative: any part of the triangle, not just its vertices).
    pub fn touches(&self, xy: [[f64; 2]; 3]) -> bool {
        if self.is_empty() {
            return false;
        }
        let g = self.grid();
        let p: [[f64; 2]; 3] = xy.map(|q| {
            let (u, v) = g.world_to_pixel(q[0], q[1]);
            [u, v]
        });
        let lo = |k: usize| p[0][k].min(p[1][k]).min(p[2][k]);
        let hi = |k: usize| p[0][k].max(p[1][k]).max(p[2][k]);
        // Pixel squares [g − 0.5, g + 0.5] meeting the bounding box.
        const EPS: f64 = 1e-6;
        let blocks = self.mask.blocks();
        let c0 = ((lo(0) - 0.5 - EPS).ceil() as i64).max(0);
        let c1 = ((hi(0) + 0.5 + EPS).floor() as i64).min(blocks.width - 1);
        let r0 = ((lo(1) - 0.5 - EPS).ceil() as i64).max(0);
        let r1 = ((hi(1) + 0.5 + EPS).floor() as i64).min(blocks.height - 1);
        if c0 > c1 || r0 > r1 {
            return false;
        }
        for br in r0 / B..=r1 / B {
            for bc in c0 / B..=c1 / B {
                if !self
                    .mask
                    .block_masked((br * blocks.cols as i64 + bc) as usize)
                {
                    continue;
                }
                for gr in (br * B).max(r0)..=((br + 1) * B - 1).min(r1) {
                    for gc in (bc * B).max(c0)..=((bc + 1) * B - 1).min(c1) {
                        if self.mask.get(gc, gr)
                            && tri_meets_square(&p, gc as f64, gr as f64, 0.5 + EPS)
                        {
                            return true;
                        }
                    }
                }
            }
        }
        false
    }
}

/// The weights of block `b` from the distance transform of the block grown by `halo`
/// pixels (outside the lattice counts as unmasked, as it is); `None` when every masked
/// pixel of the block weighs 1.
fn block_ramp(mask: &MaskStore, b: usize, halo: i64, feather: f64) -> Option<Box<[f32]>> {
    let (c0, c1, r0, r1) = mask.blocks().rect(b);
    let (wc0, wr0) = (c0 - halo, r0 - halo);
    let w = (c1 - c0 + 2 * halo) as usize;
    let h = (r1 - r0 + 2 * halo) as usize;
    let mut inside = vec![false; w * h];
    for (i, m) in inside.iter_mut().enumerate() {
        *m = mask.get(wc0 + (i % w) as i64, wr0 + (i / w) as i64);
    }
    let d2 = edt_squared(&inside, w, h);
    let mut out = vec![0f32; (B * B) as usize].into_boxed_slice();
    let mut below = false;
    for gr in r0..r1 {
        for gc in c0..c1 {
            let i = (gr - wr0) as usize * w + (gc - wc0) as usize;
            if !inside[i] {
                continue;
            }
            let wgt = ((d2[i] as f64).sqrt() / feather).min(1.0) as f32;
            below |= wgt < 1.0;
            out[((gr % B) * B + gc % B) as usize] = wgt;
        }
    }
    below.then_some(out)
}

/// Separating-axis test of a (possibly degenerate) triangle against the square of half
/// side `h` centred at `(cx, cy)`.
fn tri_meets_square(p: &[[f64; 2]; 3], cx: f64, cy: f64, h: f64) -> bool {
    for (k, c) in [cx, cy].into_iter().enumerate() {
        let lo = p[0][k].min(p[1][k]).min(p[2][k]);
        let hi = p[0][k].max(p[1][k]).max(p[2][k]);
        if lo > c + h || hi < c - h {
            return false;
        }
    }
    for i in 0..3 {
        let a = p[i];
        let b = p[(i + 1) % 3];
        let n = [a[1] - b[1], b[0] - a[0]];
        if n[0] == 0.0 && n[1] == 0.0 {
            continue;
        }
        let proj = |q: [f64; 2]| n[0] * q[0] + n[1] * q[1];
        let t = [proj(p[0]), proj(p[1]), proj(p[2])];
        let (tl, th) = (t[0].min(t[1]).min(t[2]), t[0].max(t[1]).max(t[2]));
        let sc = proj([cx, cy]);
        let sr = h * (n[0].abs() + n[1].abs());
        if tl > sc + sr || th < sc - sr {
            return false;
        }
    }
    true
}

/// Squared Euclidean distance (pixels) from every pixel to the nearest `false` pixel
/// (Felzenszwalb & Huttenlocher's separable transform; 0 on `false` pixels).
fn edt_squared(inside: &[bool], w: usize, h: usize) -> Vec<f32> {
    const INF: f64 = 1e20;
    let mut g = vec![0f64; w * h];
    for (gi, &m) in g.iter_mut().zip(inside) {
        *gi = if m { INF } else { 0.0 };
    }
    let mut f = vec![0f64; w.max(h)];
    let mut d = vec![0f64; w.max(h)];
    let mut v = vec![0usize; w.max(h)];
    let mut z = vec![0f64; w.max(h) + 1];
    for x in 0..w {
        for y in 0..h {
            f[y] = g[y * w + x];
        }
        dt1d(&f[..h], &mut d[..h], &mut v, &mut z);
        for y in 0..h {
            g[y * w + x] = d[y];
        }
    }
    for y in 0..h {
        f[..w].copy_from_slice(&g[y * w..(y + 1) * w]);
        dt1d(&f[..w], &mut d[..w], &mut v, &mut z);
        g[y * w..(y + 1) * w].copy_from_slice(&d[..w]);
    }
    g.into_iter().map(|x| x as f32).collect()
}

fn dt1d(f: &[f64], d: &mut [f64], v: &mut [usize], z: &mut [f64]) {
    let n = f.len();
    let mut k = 0usize;
    v[0] = 0;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    for q in 1..n {
        loop {
            let p = v[k];
            let s = ((f[q] + (q * q) as f64) - (f[p] + (p * p) as f64)) / (2.0 * (q - p) as f64);
            if s <= z[k] && k > 0 {
                k -= 1;
                continue;
            }
            if s <= z[k] {
                // k == 0 and the new parabola dominates from −∞.
                v[0] = q;
                z[0] = f64::NEG_INFINITY;
                z[1] = f64::INFINITY;
                break;
            }
            k += 1;
            v[k] = q;
            z[k] = s;
            z[k + 1] = f64::INFINITY;
            break;
        }
    }
    k = 0;
    for (q, dq) in d.iter_mut().enumerate().take(n) {
        while z[k + 1] < q as f64 {
            k += 1;
        }
        let p = v[k];
        let dx = q as f64 - p as f64;
        *dq = dx * dx + f[p];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use deocclude::grid::Bounds;
    use deocclude::mosaic;

    fn grid() -> Grid {
        let b = Bounds {
            min_x: 0.0,
            min_y: 0.0,
            max_x: 10.0,
            max_y: 10.0,
        };
        Grid::covering(&b, 0.1, 64, 0.5).unwrap()
    }

    #[test]
    fn edt_matches_brute_force() {
        let (w, h) = (23, 17);
        let inside: Vec<bool> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as i64, (i / w) as i64);
                (x - 11).pow(2) + (y - 8).pow(2) < 40 || (x > 3 && x < 6 && y > 2 && y < 14)
            })
            .collect();
        let d = edt_squared(&inside, w, h);
        for y in 0..h {
            for x in 0..w {
                let mut best = f64::INFINITY;
                for yy in 0..h {
                    for xx in 0..w {
                        if !inside[yy * w + xx] {
                            let dd = ((x as i64 - xx as i64).pow(2) + (y as i64 - yy as i64).pow(2))
                                as f64;
                            best = best.min(dd);
                        }
                    }
                }
                assert_eq!(d[y * w + x] as f64, best, "at {x},{y}");
            }
        }
    }

    #[test]
    fn weight_ramps_inside_and_is_zero_outside() {
        let g = grid();
        let mut px = vec![];
        for r in 40..60 {
            for c in 40..60 {
                px.push((c, r));
            }
        }
        let f = MaskField::from_pixels(&g, &px, 4.0);
        let at = |c: f64, r: f64| {
            let (x, y) = g.pixel_center(c, r);
            f.weight(x, y)
        };
        assert_eq!(at(39.0, 50.0), 0.0);
        assert_eq!(at(39.4, 50.0), 0.0);
        assert_eq!(at(40.0, 50.0), 0.25);
        assert_eq!(at(41.0, 50.0), 0.5);
        assert_eq!(at(50.0, 50.0), 1.0);
        // Agrees with the contract's mask sampling everywhere.
        let masks: Vec<GrayImage> = (0..g.patch_count())
            .map(|i| {
                let (row, col) = (i as u32 / g.cols, i as u32 % g.cols);
                let (pc, pr) = g.patch_origin_px(row, col);
                GrayImage::from_fn(64, 64, |x, y| {
                    let (c, r) = (pc as i64 + x as i64, pr as i64 + y as i64);
                    image::Luma([if (40..60).contains(&c) && (40..60).contains(&r) {
                        255
                    } else {
                        0
                    }])
                })
            })
            .collect();
        let f2 = MaskField::new(&g, &masks, 4.0);
        assert_eq!(f2.masked_pixels(), 400);
        for i in 0..500 {
            let x = 3.0 + (i as f64 * 0.0137) % 4.0;
            let y = 3.0 + (i as f64 * 0.0291) % 4.0;
            assert_eq!(
                f2.weight(x, y) > 0.0,
                mosaic::sample_mask(&g, &masks, x, y),
                "{x},{y}"
            );
        }
    }

    #[test]
    fn touches_is_conservative_for_thin_and_large_triangles() {
        let g = grid();
        let f = MaskField::from_pixels(&g, &[(50, 50)], 1.0);
        let (cx, cy) = g.pixel_center(50.0, 50.0);
        // A large triangle whose vertices are all far outside but whose interior covers it.
        assert!(f.touches([[cx - 5.0, cy - 5.0], [cx + 5.0, cy - 5.0], [cx, cy + 5.0]]));
        // A sliver passing through the pixel.
        assert!(f.touches([[cx - 3.0, cy], [cx + 3.0, cy + 0.001], [cx + 3.0, cy]]));
        // A vertical wall (degenerate in XY) crossing the pixel.
        assert!(f.touches([[cx - 1.0, cy], [cx + 1.0, cy], [cx + 1.0, cy]]));
        // Nearby but outside (pixel half side is 0.05 m).
        assert!(!f.touches([[cx + 0.06, cy], [cx + 1.0, cy], [cx + 0.5, cy + 1.0]]));
        assert!(!f.touches([
            [cx + 0.2, cy + 0.2],
            [cx + 1.0, cy + 0.05],
            [cx + 0.05, cy + 1.0]
        ]));
    }

    /// The weight by its definition: distance to the nearest unmasked pixel (outside the
    /// lattice counts as unmasked), over `feather`, capped at 1.
    fn brute_weight(masked: &dyn Fn(i64, i64) -> bool, c: i64, r: i64, feather: f64) -> f32 {
        if !masked(c, r) {
            return 0.0;
        }
        if feather <= 1.0 {
            return 1.0;
        }
        let reach = feather.ceil() as i64 + 1;
        let mut best = f64::INFINITY;
        for dr in -reach..=reach {
            for dc in -reach..=reach {
                if !masked(c + dc, r + dr) {
                    best = best.min((dc * dc + dr * dr) as f64);
                }
            }
        }
        ((best as f32 as f64).sqrt() / feather).min(1.0) as f32
    }

    #[test]
    fn block_weights_are_the_distance_ramp_bit_for_bit_and_kept_only_on_the_ramp() {
        let b = Bounds {
            min_x: 0.0,
            min_y: 0.0,
            max_x: 25.0,
            max_y: 22.0,
        };
        let g = Grid::covering(&b, 0.1, 64, 0.5).unwrap();
        let (gw, gh) = g.global_size();
        // A large square (interior blocks all at weight 1), a ring, specks, and mask on
        // the lattice border.
        let m = |c: i64, r: i64| {
            c >= 0
                && r >= 0
                && c < gw as i64
                && r < gh as i64
                && ((10..150).contains(&c) && (20..170).contains(&r)
                    || ((c - 170).pow(2) + (r - 60).pow(2)) % 300 < 120
                    || (c * 7 + r * 3) % 101 == 0
                    || c < 3)
        };
        let px: Vec<(i64, i64)> = (0..gh as i64)
            .flat_map(|r| (0..gw as i64).map(move |c| (c, r)))
            .filter(|&(c, r)| m(c, r))
            .collect();
        for feather in [0.5, 1.0, 2.0, 2.5, 7.3] {
            let f = MaskField::from_pixels(&g, &px, feather);
            for gr in -1..gh as i64 + 1 {
                for gc in -1..gw as i64 + 1 {
                    let (x, y) = g.pixel_center(gc as f64, gr as f64);
                    let want = brute_weight(&m, gc, gr, feather);
                    assert_eq!(
                        f.weight(x, y).to_bits(),
                        want.to_bits(),
                        "feather {feather} at ({gc}, {gr})"
                    );
                }
            }
            let masked = f.mask().masked_blocks();
            if feather <= 1.0 {
                assert_eq!(f.ramp_blocks(), 0);
            } else {
                // The square's interior blocks keep no weights.
                assert!(f.ramp_blocks() < masked, "{} of {masked}", f.ramp_blocks());
                assert!(f.ramp_blocks() > 0);
            }
        }
    }
}
