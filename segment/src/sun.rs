//! Sun estimate by shadow matching: the sun whose shadows, cast from the measured heights
//! of the removed objects, best cover the dark ground around them.
//!
//! A pull of the dark pixels around each object (the former estimate) leans towards the
//! open side of every object whose shadow falls on a neighbour: packed containers, rows of
//! cars. Casting shadows from the heights and asking where they land does not: a shadow
//! predicted onto a neighbour scores nothing (only visible ground is scored), one predicted
//! onto lit ground costs, one onto dark ground gains.
//!
//! Per patch ([`samples`]), on a working grid of about [`CELL_M`] (the estimate needs no
//! finer detail, and the search costs the cube of the resolution), each cell holds the
//! height of the removed objects' columns in it (the casters) and, for visible ground near
//! an object, a score `d − max(½, d̄)`: `d` is the fraction of its pixels darker than
//! `dark` × the object's reference ground luma (the 80th percentile around it, as the
//! shadow extension's), `d̄` the mean of `d` over the ground within [`LOCAL_M`]. A cell covered
//! by a predicted shadow adds its score: where shadows fall a cell is more likely dark
//! than lit (½), and ground that is dark all round (water round a hull) says nothing.
//!
//! For every candidate shadow azimuth every caster column sweeps its shadow ray and each
//! ground cell keeps the steepest `z / distance` that reaches it, the tangent of the
//! highest sun that still shades it; one histogram over elevation then gives the score of
//! every elevation at once ([`estimate`]). The best (azimuth, elevation) wins: 6° steps,
//! then 1° and 0.5° round the best.

use crate::refine::{ShadowCtx, ShadowParams, Sun};
use crate::region::Region;
use rayon::prelude::*;

/// Side of the working grid's cells, metres (a patch finer than this is block-reduced).
pub const CELL_M: f64 = 0.2;
/// Half side of the window over which a cell's darkness is compared, metres: longer than
/// most shadows, shorter than a basin of water.
const LOCAL_M: f64 = 5.0;
/// Highest sun elevation searched, degrees.
const MAX_ELEVATION_DEG: f64 = 85.0;
/// Elevation bins of the score histogram, degrees.
const EL_STEP_DEG: f64 = 0.5;

/// One patch on the working grid: caster heights and ground scores.
#[derive(Debug, Clone, Default)]
pub struct SunSamples {
    w: usize,
    h: usize,
    /// Cell side, metres.
    cell_m: f64,
    /// Height above the ground of the removed objects' columns (0: none), metres.
    caster: Vec<f32>,
    /// Surface height (DSM) of each cell: the top of a caster, the mean of the ground.
    /// A shadow reaches a cell when the caster's top stands above it by the sun's rise
    /// over the distance: a hull's shadow on water reaches farther than onto the quay.
    z: Vec<f32>,
    /// Score of a cell a predicted shadow covers (0: not visible ground near an object).
    score: Vec<f32>,
}

impl SunSamples {
    fn has_casters(&self) -> bool {
        self.caster.iter().any(|&z| z > 0.0)
    }
}

/// The samples of one patch: `removed` are the removed objects' grown footprints with
/// their heights; `ctx.objects` marks every object, removed or kept (never ground).
pub fn samples(removed: &[(&Region, f32)], ctx: &ShadowCtx<'_>, p: &ShadowParams) -> SunSamples {
    let (w, h) = (ctx.height.width as usize, ctx.height.height as usize);
    let f = ((CELL_M / ctx.gsd).floor() as usize).max(1);
    let (cw, ch) = (w.div_ceil(f), h.div_ceil(f));
    let mut out = SunSamples {
        w: cw,
        h: ch,
        cell_m: ctx.gsd * f as f64,
        caster: vec![0.0; cw * ch],
        z: vec![f32::NEG_INFINITY; cw * ch],
        score: vec![0.0; cw * ch],
    };
    if removed.is_empty() {
        return out;
    }
    let tan_min = p.min_elevation_deg.to_radians().tan();
    // Per pixel: the reference luma (the largest of the objects whose reach covers it),
    // NaN where no object reaches.
    let mut refl = vec![f32::NAN; w * h];
    for &(r, z) in removed {
        if z <= p.tol || r.is_empty() {
            continue;
        }
        for (x, y) in r.pixels() {
            let c = (y as usize / f) * cw + x as usize / f;
            let v = ndsm(ctx, x, y);
            if v.is_finite() {
                out.caster[c] = out.caster[c].max(v.max(0.0));
                out.z[c] = out.z[c].max(ctx.height.data[y as usize * w + x as usize]);
            }
        }
        let reach = ((z as f64 / tan_min).min(p.max_length_m) / ctx.gsd).ceil() as u32;
        let bx = r.padded(reach.max(3), w as u32, h as u32);
        let mut lum = vec![];
        for j in 0..bx.h as i32 {
            for i in 0..bx.w as i32 {
                let (x, y) = (bx.x0 + i, bx.y0 + j);
                if ground(ctx, x, y, p.tol) {
                    lum.push(ctx.lum[y as usize * w + x as usize]);
                }
            }
        }
        if lum.len() < 16 {
            continue;
        }
        // Around dense objects most of the ground is in shadow: the unshadowed level is a
        // high percentile, not the median.
        let k = (lum.len() - 1) * 4 / 5;
        let (_, kth, _) = lum.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
        let reference = *kth;
        for j in 0..bx.h as i32 {
            for i in 0..bx.w as i32 {
                let k = (bx.y0 + j) as usize * w + (bx.x0 + i) as usize;
                if refl[k].is_nan() || refl[k] < reference {
                    refl[k] = reference;
                }
            }
        }
    }
    // Block-reduce: a cell is scored when most of its pixels are visible ground some
    // object reaches; its darkness is the fraction of them that are dark.
    let mut sum = vec![0f32; cw * ch];
    let mut n = vec![0u32; cw * ch];
    let mut zsum = vec![0f64; cw * ch];
    for y in 0..h {
        for x in 0..w {
            let k = y * w + x;
            if refl[k].is_nan() || !ground(ctx, x as i32, y as i32, p.tol) {
                continue;
            }
            if !ctx.height.data[k].is_finite() {
                continue;
            }
            let c = (y / f) * cw + x / f;
            sum[c] += (ctx.lum[k] < p.dark * refl[k]) as u32 as f32;
            zsum[c] += ctx.height.data[k] as f64;
            n[c] += 1;
        }
    }
    let scored: Vec<bool> = (0..cw * ch)
        .map(|c| n[c] as usize * 2 > f * f && out.caster[c] <= 0.0)
        .collect();
    let dark: Vec<f32> = (0..cw * ch)
        .map(|c| if scored[c] { sum[c] / n[c] as f32 } else { 0.0 })
        .collect();
    // The darkness of the ground around each cell: a cell says "shadow" only as far as it
    // is darker than that (and than ½), so ground that is dark all round (water) says
    // nothing.
    let r = (LOCAL_M / out.cell_m).round() as usize;
    let local = box_mean(&dark, &scored, cw, ch, r);
    for c in 0..cw * ch {
        if scored[c] {
            out.z[c] = (zsum[c] / n[c] as f64) as f32;
            let wt = ((0.9 - local[c]) / 0.3).clamp(0.0, 1.0);
            out.score[c] = (dark[c] - 0.5) * wt;
        }
    }
    out
}

/// Mean of `v` over the `sel` cells of the (2r+1)² window round each cell (integral
/// images); 0 where none.
fn box_mean(v: &[f32], sel: &[bool], w: usize, h: usize, r: usize) -> Vec<f32> {
    let mut sv = vec![0f64; (w + 1) * (h + 1)];
    let mut sn = vec![0f64; (w + 1) * (h + 1)];
    for y in 0..h {
        for x in 0..w {
            let k = y * w + x;
            let (a, b) = if sel[k] {
                (v[k] as f64, 1.0)
            } else {
                (0.0, 0.0)
            };
            let i = (y + 1) * (w + 1) + x + 1;
            sv[i] = a + sv[i - 1] + sv[i - w - 1] - sv[i - w - 2];
            sn[i] = b + sn[i - 1] + sn[i - w - 1] - sn[i - w - 2];
        }
    }
    let mut out = vec![0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let (x0, y0) = (x.saturating_sub(r), y.saturating_sub(r));
            let (x1, y1) = ((x + r + 1).min(w), (y + r + 1).min(h));
            let at = |s: &[f64], xx: usize, yy: usize| s[yy * (w + 1) + xx];
            let rect = |s: &[f64]| at(s, x1, y1) - at(s, x0, y1) - at(s, x1, y0) + at(s, x0, y0);
            let n = rect(&sn);
            if n > 0.0 {
                out[y * w + x] = (rect(&sv) / n) as f32;
            }
        }
    }
    out
}

fn ndsm(ctx: &ShadowCtx<'_>, x: i32, y: i32) -> f32 {
    let i = y as usize * ctx.height.width as usize + x as usize;
    ctx.height.data[i] - ctx.ground.data[i]
}

fn ground(ctx: &ShadowCtx<'_>, x: i32, y: i32, tol: f32) -> bool {
    let i = y as usize * ctx.height.width as usize + x as usize;
    let v = ndsm(ctx, x, y);
    !ctx.objects[i] && (v <= tol || v.is_nan())
}

/// Number of elevation bins, from `min_el` to [`MAX_ELEVATION_DEG`].
fn bins(min_el: f64) -> usize {
    ((MAX_ELEVATION_DEG - min_el) / EL_STEP_DEG).floor() as usize + 1
}

/// Score of every elevation bin (bin `k`: `min_el + k × EL_STEP_DEG`) for shadows falling
/// towards shadow azimuth `az_shadow_deg` (from north, clockwise) in one patch.
fn patch_scores(s: &SunSamples, az_shadow_deg: f64, p: &ShadowParams) -> Vec<f64> {
    let min_el = p.min_elevation_deg;
    let nb = bins(min_el);
    let mut hist = vec![0f64; nb];
    let a = az_shadow_deg.to_radians();
    // Shadow direction in cell axes (x east, y south).
    let (dx, dy) = (a.sin(), -a.cos());
    let tan_min = min_el.to_radians().tan();
    let max_t = (p.max_length_m / s.cell_m).ceil() as usize;
    let mut best = vec![0f32; s.w * s.h];
    let mut touched = vec![];
    for cy in 0..s.h {
        for cx in 0..s.w {
            let (z, top) = (s.caster[cy * s.w + cx], s.z[cy * s.w + cx]);
            if z <= p.tol {
                continue;
            }
            // A column right behind a taller one (one cell towards the shadow) casts
            // nothing beyond that one's shadow: only silhouettes sweep.
            let (nx, ny) = ((cx as f64 + dx).round(), (cy as f64 + dy).round());
            if nx >= 0.0
                && ny >= 0.0
                && nx < s.w as f64
                && ny < s.h as f64
                && s.caster[ny as usize * s.w + nx as usize] > 0.0
                && s.z[ny as usize * s.w + nx as usize] >= top
            {
                continue;
            }
            // Ground a little below the caster's own (water beside a quay) still takes
            // its shadow.
            let reach = (((z + 1.0) as f64 / tan_min / s.cell_m).ceil() as usize).min(max_t);
            for t in 1..=reach {
                let qx = (cx as f64 + dx * t as f64).round();
                let qy = (cy as f64 + dy * t as f64).round();
                if qx < 0.0 || qy < 0.0 || qx >= s.w as f64 || qy >= s.h as f64 {
                    break;
                }
                let q = qy as usize * s.w + qx as usize;
                if s.score[q] == 0.0 {
                    continue;
                }
                let tan = (top - s.z[q]) / (t as f64 * s.cell_m) as f32;
                if tan <= 0.0 {
                    continue;
                }
                if best[q] == 0.0 {
                    touched.push(q);
                }
                best[q] = best[q].max(tan);
            }
        }
    }
    for q in touched {
        // Shaded for every elevation below atan(best): bins 0..=k.
        let el = (best[q] as f64).atan().to_degrees();
        if el < min_el {
            continue;
        }
        let k = (((el - min_el) / EL_STEP_DEG).floor() as usize).min(nb - 1);
        hist[k] += s.score[q] as f64;
    }
    // Suffix sums: the score of bin k counts every cell shaded at that elevation.
    for k in (0..nb - 1).rev() {
        hist[k] += hist[k + 1];
    }
    hist
}

/// Best elevation and its score for one shadow azimuth over all patches.
fn best_for(all: &[&SunSamples], az_shadow_deg: f64, p: &ShadowParams) -> (f64, f64) {
    let nb = bins(p.min_elevation_deg);
    let total = all
        .par_iter()
        .filter(|s| s.has_casters())
        .map(|s| patch_scores(s, az_shadow_deg, p))
        .reduce(
            || vec![0f64; nb],
            |mut a, b| {
                a.iter_mut().zip(&b).for_each(|(x, y)| *x += y);
                a
            },
        );
    let (k, score) = total
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1).then(b.0.cmp(&a.0)))
        .map(|(k, &v)| (k, v))
        .unwrap_or((0, 0.0));
    (p.min_elevation_deg + k as f64 * EL_STEP_DEG, score)
}

/// The sun that best explains the dark ground round the removed objects of every patch;
/// None when nothing casts or no shadow scores.
pub fn estimate(all: &[&SunSamples], p: &ShadowParams) -> Option<Sun> {
    if !all.iter().any(|s| s.has_casters()) {
        return None;
    }
    let search = |azs: &mut dyn Iterator<Item = f64>| {
        azs.map(|a| {
            let (el, s) = best_for(all, a, p);
            (a, el, s)
        })
        .max_by(|x, y| x.2.total_cmp(&y.2))
    };
    let (a0, _, _) = search(&mut (0..60).map(|k| k as f64 * 6.0))?;
    let (a1, _, _) = search(&mut (-3..=3).map(|k| a0 + k as f64))?;
    let (a, el, s) = search(&mut [a1 - 0.5, a1, a1 + 0.5].into_iter())?;
    if s <= 0.0 {
        return None;
    }
    Some(Sun {
        // The sun stands opposite its shadows.
        azimuth_deg: (a + 180.0).rem_euclid(360.0),
        elevation_deg: el,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use deocclude::raster::HeightMap;

    /// A 2 m box on speckled lit ground with its true shadow painted dark: the estimate
    /// finds the sun it was painted with.
    #[test]
    fn painted_shadow_gives_its_sun() {
        let (w, h, gsd) = (200u32, 200u32, 0.1);
        let truth = Sun {
            azimuth_deg: 135.0,
            elevation_deg: 35.0,
        };
        let (sx, sy) = truth.shadow_dir();
        let zbox = 2.0f32;
        let inside = |x: i32, y: i32| (90..110).contains(&x) && (95..105).contains(&y);
        let len = zbox as f64 / truth.elevation_deg.to_radians().tan() / gsd;
        // In shadow: some box pixel lies within `len` towards the sun.
        let shaded = |x: i32, y: i32| {
            (1..=len.floor() as i32).any(|t| {
                let bx = (x as f64 - sx * t as f64).round() as i32;
                let by = (y as f64 - sy * t as f64).round() as i32;
                inside(bx, by)
            })
        };
        let mut height = HeightMap::new(w, h, 0.0);
        let ground = HeightMap::new(w, h, 0.0);
        let mut lum = vec![0f32; (w * h) as usize];
        let mut objects = vec![false; (w * h) as usize];
        let mut r = Region::new(0, 0, w, h);
        for y in 0..h as i32 {
            for x in 0..w as i32 {
                let k = (y as u32 * w + x as u32) as usize;
                if inside(x, y) {
                    height.data[k] = zbox;
                    objects[k] = true;
                    r.set(x, y, true);
                }
                // Speckled ground so no single threshold is exact.
                let noise = ((x * 7 + y * 13) % 11) as f32;
                lum[k] = if shaded(x, y) { 60.0 } else { 150.0 } + noise;
            }
        }
        let r = r.trimmed();
        let ctx = ShadowCtx {
            lum: &lum,
            height: &height,
            ground: &ground,
            objects: &objects,
            gsd,
        };
        let p = ShadowParams {
            dark: 0.7,
            min_elevation_deg: 15.0,
            max_length_m: 40.0,
            tol: 0.1,
        };
        let s = samples(&[(&r, zbox)], &ctx, &p);
        let e = estimate(&[&s], &p).unwrap();
        let da = (e.azimuth_deg - truth.azimuth_deg + 180.0).rem_euclid(360.0) - 180.0;
        assert!(da.abs() <= 2.0, "azimuth {e:?}");
        assert!(
            (e.elevation_deg - truth.elevation_deg).abs() <= 3.0,
            "elevation {e:?}"
        );
    }
}
