//! The ground estimate: a progressive morphological filter (Zhang et al., 2003) that
//! follows terrain.
//!
//! One opening with a window wider than the largest occluder (the previous estimate) cuts
//! every berm, embankment and mound narrower than the window down to the foot of its
//! slopes, so its trees and its top read as occluders and fillers dig the terrain away
//! (autzen-trim: see docs/segment.md). The progressive filter opens the surface with
//! windows growing from 0.5 m to the largest one, each opening applied to the result of
//! the previous one, and flags a pixel as *not ground* when one step lowers it by more
//! than a threshold that grows with the step: `dh = dh0 + slope · Δwindow`, capped at
//! `dh_max`. An object with steep sides (a car, a container, a wall) vanishes within one
//! step once the window exceeds its width, by its whole height; a slope of gradient `s`
//! only loses `s · Δwindow / 2` per step, so terrain up to about `2 · slope` steep stays
//! ground however high it rises. The ground is then the surface itself on the ground
//! pixels (moved away from flagged pixels by the drape ramp's width, so a mesh's skirt
//! around an object is not taken for ground) and a smooth interpolation (push-pull over
//! a pyramid) under the flagged ones, clamped between the last opening and the surface.

use crate::morph;
use deocclude::raster::HeightMap;

/// Parameters of the progressive morphological filter.
#[derive(Debug, Clone, Copy)]
pub struct PmfParams {
    /// Largest window side, metres: wider than the largest occluder's narrow side.
    pub max_window_m: f64,
    /// Terrain slope (rise over run) the thresholds allow per window step.
    pub slope: f64,
    /// Threshold of the first step, metres.
    pub dh0: f64,
    /// Largest threshold, metres: anything standing higher above its surroundings than
    /// this, with steep sides, is not ground whatever its width.
    pub dh_max: f64,
    /// Ground samples are kept this far from flagged pixels, metres (the drape ramp).
    pub ramp_m: f64,
}

impl Default for PmfParams {
    fn default() -> Self {
        PmfParams {
            max_window_m: 50.0,
            slope: 0.3,
            dh0: 0.3,
            dh_max: 2.5,
            ramp_m: 0.5,
        }
    }
}

/// Window radii in pixels: 0.25 m, then growing by half each step up to the largest.
fn radii(gsd: f64, max_window_m: f64) -> Vec<usize> {
    let rmax = (max_window_m / gsd / 2.0).round().max(1.0) as usize;
    let mut out: Vec<usize> = vec![];
    let mut r_m = 0.25f64;
    loop {
        let r = ((r_m / gsd).round() as usize).clamp(1, rmax);
        if out.last() != Some(&r) {
            out.push(r);
        }
        if r >= rmax {
            break;
        }
        r_m *= 1.5;
    }
    out
}

/// The ground estimate of a height patch (NaN where the patch has no surface), and the
/// pixels the filter flagged as standing on it (objects, not terrain).
pub fn pmf_ground(hm: &HeightMap, gsd: f64, p: &PmfParams) -> (HeightMap, Vec<bool>) {
    let (w, h) = (hm.width as usize, hm.height as usize);
    let mut flagged = vec![false; w * h];
    let mut surf = hm.clone();
    let mut prev_side = 1usize;
    // The surface before the previous step, and its window side.
    let mut before: Option<(HeightMap, usize)> = None;
    for r in radii(gsd, p.max_window_m) {
        let opened = morph::opening(&surf, r);
        let side = 2 * r + 1;
        let thr = |from: usize| (p.dh0 + p.slope * (side - from) as f64 * gsd).min(p.dh_max) as f32;
        let dh = thr(prev_side);
        for ((f, &s), &o) in flagged.iter_mut().zip(&surf.data).zip(&opened.data) {
            if s - o > dh {
                *f = true;
            }
        }
        // The last two steps taken as one: an object whose height falls off in steps (a
        // car's bonnet, 0.92 m high, in front of its cabin) loses it over several steps,
        // each drop under that step's threshold (0.36-0.6 m), so it stayed a ground sample
        // and the interpolated ground climbed onto it (tests/tiles.rs: a 0.7-0.9 m strip
        // left in the cleaned tileset). Terrain's loss grows with the window, not with
        // the number of steps, so one threshold over both is the same slope allowance.
        if let Some((b, from)) = &before {
            let dh2 = thr(*from);
            for ((f, &s), &o) in flagged.iter_mut().zip(&b.data).zip(&opened.data) {
                if s - o > dh2 {
                    *f = true;
                }
            }
        }
        before = Some((std::mem::replace(&mut surf, opened), prev_side));
        prev_side = side;
    }
    // Keep ground samples off the drape ramp around flagged pixels.
    let ramp = (p.ramp_m / gsd).round() as usize;
    let mut excl: Vec<f32> = flagged.iter().map(|&f| f as u8 as f32).collect();
    if ramp > 0 {
        morph::max_filter(&mut excl, w, h, ramp);
    }
    let samples: Vec<f32> = hm
        .data
        .iter()
        .zip(&excl)
        .map(|(&z, &e)| if e > 0.0 { f32::NAN } else { z })
        .collect();
    let filled = push_pull(&samples, w, h);
    let mut ground = HeightMap::new(hm.width, hm.height, f32::NAN);
    for i in 0..w * h {
        let z = hm.data[i];
        if z.is_nan() {
            continue;
        }
        let lo = surf.data[i];
        let mut g = if samples[i].is_nan() { filled[i] } else { z };
        if g.is_nan() {
            g = lo;
        }
        if lo.is_finite() {
            g = g.max(lo);
        }
        ground.data[i] = g.min(z);
    }
    (ground, flagged)
}

/// Fills the NaN pixels of `v` by push-pull interpolation: a pyramid of weighted 2×2
/// means (pull), then from the coarsest level down each missing pixel takes the bilinear
/// interpolation of the level above (push). Smooth, exact at the samples, O(n).
pub fn push_pull(v: &[f32], w: usize, h: usize) -> Vec<f32> {
    // Level 0 values and weights.
    let mut levels: Vec<(Vec<f32>, Vec<f32>, usize, usize)> = vec![];
    let (vals, wts): (Vec<f32>, Vec<f32>) = v
        .iter()
        .map(|&x| if x.is_nan() { (0.0, 0.0) } else { (x, 1.0) })
        .unzip();
    levels.push((vals, wts, w, h));
    while {
        let (_, _, lw, lh) = levels.last().expect("level 0");
        *lw > 1 || *lh > 1
    } {
        let (pv, pw, lw, lh) = levels.last().expect("level");
        let (nw, nh) = (lw.div_ceil(2), lh.div_ceil(2));
        let mut nv = vec![0.0f32; nw * nh];
        let mut nwt = vec![0.0f32; nw * nh];
        for y in 0..*lh {
            for x in 0..*lw {
                let i = y * lw + x;
                let j = (y / 2) * nw + x / 2;
                nv[j] += pv[i] * pw[i];
                nwt[j] += pw[i];
            }
        }
        for (a, b) in nv.iter_mut().zip(nwt.iter_mut()) {
            if *b > 0.0 {
                *a /= *b;
                *b = b.min(1.0);
            }
        }
        levels.push((nv, nwt, nw, nh));
    }
    // Push: from the top down, blend each level with the interpolation of the one above.
    for l in (0..levels.len() - 1).rev() {
        let (upper, lower) = levels.split_at_mut(l + 1);
        let (uv, uw, uwid, uhei) = {
            let u = &lower[0];
            (&u.0, &u.1, u.2, u.3)
        };
        let cur = &mut upper[l];
        let (lw, lh) = (cur.2, cur.3);
        for y in 0..lh {
            for x in 0..lw {
                let i = y * lw + x;
                let wt = cur.1[i];
                if wt >= 1.0 {
                    continue;
                }
                // Pixel centre in the coarser level's pixel coordinates.
                let fx = ((x as f32 + 0.5) / 2.0 - 0.5).clamp(0.0, (uwid - 1) as f32);
                let fy = ((y as f32 + 0.5) / 2.0 - 0.5).clamp(0.0, (uhei - 1) as f32);
                let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
                let (x1, y1) = ((x0 + 1).min(uwid - 1), (y0 + 1).min(uhei - 1));
                let (tx, ty) = (fx - x0 as f32, fy - y0 as f32);
                let mut s = 0.0f32;
                let mut sw = 0.0f32;
                for (xx, yy, k) in [
                    (x0, y0, (1.0 - tx) * (1.0 - ty)),
                    (x1, y0, tx * (1.0 - ty)),
                    (x0, y1, (1.0 - tx) * ty),
                    (x1, y1, tx * ty),
                ] {
                    let j = yy * uwid + xx;
                    if uw[j] > 0.0 && k > 0.0 {
                        s += uv[j] * k;
                        sw += k;
                    }
                }
                if sw > 0.0 {
                    let up = s / sw;
                    cur.0[i] = wt * cur.0[i] + (1.0 - wt) * up;
                    cur.1[i] = 1.0;
                }
            }
        }
    }
    let (vals, wts, _, _) = levels.swap_remove(0);
    vals.into_iter()
        .zip(wts)
        .map(|(a, b)| if b > 0.0 { a } else { f32::NAN })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plane(w: u32, h: u32, f: impl Fn(f64, f64) -> f64) -> HeightMap {
        let mut m = HeightMap::new(w, h, 0.0);
        for y in 0..h {
            for x in 0..w {
                m.data[(y * w + x) as usize] = f(x as f64, y as f64) as f32;
            }
        }
        m
    }

    #[test]
    fn berm_is_ground_and_a_car_on_it_is_not() {
        // 0.25 m pixels, 200² px: a berm 3 m high, 10 m wide at the top, 30 % slopes,
        // with a car (4.5 × 1.8 m, 1.5 m) on the flat ground beside it.
        let gsd = 0.25;
        let berm = |x: f64| {
            let d = ((x * gsd - 25.0).abs() - 5.0).max(0.0);
            (3.0 - 0.3 * d).max(0.0)
        };
        let car = |x: f64, y: f64| {
            let (xm, ym) = (x * gsd, y * gsd);
            ((4.0..5.8).contains(&xm) && (20.0..24.5).contains(&ym)) as u8 as f64 * 1.5
        };
        let hm = plane(200, 200, |x, y| berm(x) + car(x, y));
        let (g, flagged) = pmf_ground(&hm, gsd, &PmfParams::default());
        let mut worst: f32 = 0.0;
        for y in 0..200u32 {
            for x in 0..200u32 {
                let i = (y * 200 + x) as usize;
                let truth = berm(x as f64) as f32;
                worst = worst.max((g.data[i] - truth).abs());
            }
        }
        assert!(worst < 0.05, "ground off the berm by {worst} m");
        // The car's centre is flagged, the berm's top is not.
        assert!(flagged[(22.0 / gsd) as usize * 200 + (4.9 / gsd) as usize]);
        assert!(!flagged[100 * 200 + 100]);
    }

    #[test]
    fn push_pull_is_exact_on_samples_and_fills_holes() {
        let (w, h) = (37, 21);
        let mut v: Vec<f32> = (0..w * h).map(|i| (i % w) as f32 * 0.1).collect();
        for y in 5..15 {
            for x in 10..25 {
                v[y * w + x] = f32::NAN;
            }
        }
        let f = push_pull(&v, w, h);
        for i in 0..w * h {
            if !v[i].is_nan() {
                assert_eq!(f[i], v[i]);
            }
            assert!(f[i].is_finite());
        }
        // A hole in a ramp comes back near the ramp.
        let e = (f[10 * w + 17] - 1.7).abs();
        assert!(e < 0.3, "{e}");
    }
}
