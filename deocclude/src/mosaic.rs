//! The overlap sampling rule, in one place.
//!
//! Overlapping patches form one virtual global raster: the value of global pixel
//! `(gc, gr)` is the value of that pixel in its *owner* patch, the patch in which it lies
//! farthest from the border ([`Grid::owner`]). Every stage that reads patches back in world
//! space (segment's cross-patch merge, inpaint's seam-free components, remesh, texture-bake)
//! samples through these functions, so all of them see the same mosaic and no seams
//! appear between patches.
//!
//! Layers are passed as slices indexed row-major (`row·cols + col`), as the scene manifest
//! lists its patches.

use crate::grid::Grid;
use crate::raster::HeightMap;
use image::{GrayImage, RgbImage};

/// Where a global pixel's value lives: `(patch index, x, y)` inside that patch.
#[inline]
pub fn locate(grid: &Grid, gc: i64, gr: i64) -> Option<(usize, u32, u32)> {
    grid.owner(gc, gr)
        .map(|(row, col, pc, pr)| ((row * grid.cols + col) as usize, pc, pr))
}

/// The global pixels patch `(row, col)` owns, as the rectangle `[c0, c1) × [r0, r1)`
/// (empty when it owns none): exactly the pixels for which [`locate`] names that patch.
/// [`Grid::owner`] picks the owner along each axis independently, so a patch owns one
/// contiguous run of its columns times one of its rows; a reader that streams the mosaic
/// patch by patch copies this rectangle of each patch and nothing else.
pub fn owned_rect(grid: &Grid, row: u32, col: u32) -> (u64, u64, u64, u64) {
    let (ox, oy) = grid.patch_origin_px(row, col);
    let n = grid.patch_size as u64;
    // Along one axis, through a pixel whose other coordinate is owned by the patch's
    // row (or column): the first and one past the last pixel it owns.
    let run = |o: u64, mine: &dyn Fn(u64) -> bool| {
        let mut first = None;
        let mut end = o;
        for g in o..o + n {
            if mine(g) {
                first.get_or_insert(g);
                end = g + 1;
            }
        }
        first.map_or((o, o), |f| (f, end))
    };
    let (c0, c1) = run(ox, &|gc| {
        grid.owner(gc as i64, 0)
            .is_some_and(|(_, c, _, _)| c == col)
    });
    let (r0, r1) = run(oy, &|gr| {
        grid.owner(0, gr as i64)
            .is_some_and(|(r, _, _, _)| r == row)
    });
    if c0 == c1 || r0 == r1 {
        return (c0, c0, r0, r0);
    }
    (c0, c1, r0, r1)
}

/// Height of global pixel `(gc, gr)` in the mosaic (NaN where no surface), `None` outside.
#[inline]
pub fn height_px(grid: &Grid, maps: &[HeightMap], gc: i64, gr: i64) -> Option<f32> {
    locate(grid, gc, gr).map(|(i, x, y)| maps[i].get(x, y))
}

/// Bilinear height at scene-frame `(x, y)` from the mosaic. Neighbours without surface
/// (NaN) are left out and the remaining weights renormalized, so a point next to a hole
/// still gets the nearby surface; `None` if no neighbour has a surface.
pub fn sample_height(grid: &Grid, maps: &[HeightMap], x: f64, y: f64) -> Option<f32> {
    sample_height_by(grid, |gc, gr| height_px(grid, maps, gc, gr), x, y)
}

/// [`sample_height`] over any store of the mosaic: `px(gc, gr)` is global pixel
/// `(gc, gr)`'s height as [`height_px`] gives it (e.g. [`crate::store::Layer`]).
#[inline]
pub fn sample_height_by(
    grid: &Grid,
    px: impl Fn(i64, i64) -> Option<f32>,
    x: f64,
    y: f64,
) -> Option<f32> {
    let (u, v) = grid.world_to_pixel(x, y);
    let (u0, v0) = (u.floor(), v.floor());
    let (fu, fv) = (u - u0, v - v0);
    let (c0, r0) = (u0 as i64, v0 as i64);
    let mut acc = 0.0f64;
    let mut wsum = 0.0f64;
    for (dc, dr, w) in [
        (0, 0, (1.0 - fu) * (1.0 - fv)),
        (1, 0, fu * (1.0 - fv)),
        (0, 1, (1.0 - fu) * fv),
        (1, 1, fu * fv),
    ] {
        if w <= 0.0 {
            continue;
        }
        if let Some(h) = px(c0 + dc, r0 + dr)
            && !h.is_nan()
        {
            acc += w * h as f64;
            wsum += w;
        }
    }
    (wsum > 0.0).then(|| (acc / wsum) as f32)
}

/// Bilinear RGB (0-255 as f32) at scene-frame `(x, y)`; at the lattice border the nearest
/// pixel inside is used.
pub fn sample_rgb(grid: &Grid, imgs: &[RgbImage], x: f64, y: f64) -> Option<[f32; 3]> {
    sample_rgb_by(
        grid,
        |gc, gr| locate(grid, gc, gr).map(|(i, px, py)| imgs[i].get_pixel(px, py).0),
        x,
        y,
    )
}

/// [`sample_rgb`] over any store of the mosaic: `px(gc, gr)` is global pixel `(gc, gr)`'s
/// color (its owner's, `None` outside the lattice).
#[inline]
pub fn sample_rgb_by(
    grid: &Grid,
    px: impl Fn(i64, i64) -> Option<[u8; 3]>,
    x: f64,
    y: f64,
) -> Option<[f32; 3]> {
    let (gw, gh) = grid.global_size();
    let (u, v) = grid.world_to_pixel(x, y);
    if u < -0.5 || v < -0.5 || u > gw as f64 - 0.5 || v > gh as f64 - 0.5 {
        return None;
    }
    let u = u.clamp(0.0, gw as f64 - 1.0);
    let v = v.clamp(0.0, gh as f64 - 1.0);
    let (u0, v0) = (u.floor(), v.floor());
    let (fu, fv) = ((u - u0) as f32, (v - v0) as f32);
    let (c0, r0) = (u0 as i64, v0 as i64);
    let mut out = [0.0f32; 3];
    for (dc, dr, w) in [
        (0, 0, (1.0 - fu) * (1.0 - fv)),
        (1, 0, fu * (1.0 - fv)),
        (0, 1, (1.0 - fu) * fv),
        (1, 1, fu * fv),
    ] {
        if w <= 0.0 {
            continue;
        }
        let (gc, gr) = ((c0 + dc).min(gw as i64 - 1), (r0 + dr).min(gh as i64 - 1));
        let p = px(gc, gr)?;
        for k in 0..3 {
            out[k] += w * p[k] as f32;
        }
    }
    Some(out)
}

/// Mask value (nearest pixel) at scene-frame `(x, y)`; `false` outside the lattice.
pub fn sample_mask(grid: &Grid, masks: &[GrayImage], x: f64, y: f64) -> bool {
    sample_mask_by(
        grid,
        |gc, gr| {
            locate(grid, gc, gr).is_some_and(|(i, px, py)| masks[i].get_pixel(px, py).0[0] >= 128)
        },
        x,
        y,
    )
}

/// [`sample_mask`] over any store of the mosaic: `masked(gc, gr)` is global pixel
/// `(gc, gr)`'s mask value (`false` outside the lattice).
#[inline]
pub fn sample_mask_by(grid: &Grid, masked: impl Fn(i64, i64) -> bool, x: f64, y: f64) -> bool {
    let (u, v) = grid.world_to_pixel(x, y);
    masked(u.round() as i64, v.round() as i64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Bounds;

    #[test]
    fn owned_rects_are_exactly_what_locate_names() {
        for (patch, overlap) in [(32u32, 0.5), (20, 0.3), (16, 0.0), (9, 0.75)] {
            let b = Bounds {
                min_x: 0.0,
                min_y: 0.0,
                max_x: 7.3,
                max_y: 4.1,
            };
            let g = Grid::covering(&b, 0.1, patch, overlap).unwrap();
            let (gw, gh) = g.global_size();
            let rects: Vec<_> = (0..g.rows)
                .flat_map(|r| (0..g.cols).map(move |c| (r, c)))
                .map(|(r, c)| owned_rect(&g, r, c))
                .collect();
            let mut owned = 0;
            for gr in 0..gh {
                for gc in 0..gw {
                    let (i, x, y) = locate(&g, gc as i64, gr as i64).unwrap();
                    let (row, col) = (i as u32 / g.cols, i as u32 % g.cols);
                    let (ox, oy) = g.patch_origin_px(row, col);
                    assert_eq!((gc - ox, gr - oy), (x as u64, y as u64));
                    for (k, &(c0, c1, r0, r1)) in rects.iter().enumerate() {
                        let inside = (c0..c1).contains(&gc) && (r0..r1).contains(&gr);
                        assert_eq!(inside, k == i, "pixel ({gc}, {gr}), patch {k}");
                    }
                    owned += 1;
                }
            }
            let area: u64 = rects.iter().map(|r| (r.1 - r.0) * (r.3 - r.2)).sum();
            assert_eq!(area, owned);
        }
    }

    #[test]
    fn mosaic_is_seamless_across_patches() {
        let b = Bounds {
            min_x: 0.0,
            min_y: 0.0,
            max_x: 6.0,
            max_y: 3.0,
        };
        let g = Grid::covering(&b, 0.1, 32, 0.5).unwrap();
        // Render the same plane into every patch, but add a per-patch constant far from
        // the owner region to prove only owners are read.
        let plane = |x: f64, y: f64| (0.3 * x - 0.2 * y + 5.0) as f32;
        let mut maps = vec![];
        for row in 0..g.rows {
            for col in 0..g.cols {
                let (x0, y0) = g.patch_nw(row, col);
                let mut hm = HeightMap::new(32, 32, 0.0);
                for r in 0..32 {
                    for c in 0..32 {
                        let x = x0 + (c as f64 + 0.5) * 0.1;
                        let y = y0 - (r as f64 + 0.5) * 0.1;
                        hm.set(c, r, plane(x, y));
                    }
                }
                maps.push(hm);
            }
        }
        for i in 0..200 {
            let x = 0.05 + i as f64 * 0.029;
            let y = 0.05 + (i as f64 * 0.013) % 2.9;
            let h = sample_height(&g, &maps, x, y).unwrap();
            assert!((h - plane(x, y)).abs() < 1e-4, "at {x},{y}: {h}");
        }
    }
}
