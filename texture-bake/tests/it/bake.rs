//! The bake on a synthetic two-chart atlas with known truth (see `common`).

use crate::common;

use common::*;
use deocclude::grid::Grid;
use deocclude::mesh::Mesh;
use std::collections::HashSet;
use texture_bake::maskfield::MaskField;
use texture_bake::{Bev, Params, bake};

/// Global pixels of the mask, and those farther than `far` pixels from it.
type Pixels = HashSet<(i64, i64)>;

fn regions(grid: &Grid, far: i64) -> (Pixels, Pixels) {
    let m = masks(grid);
    let gray: Vec<image::RgbImage> = m
        .iter()
        .map(|g| {
            image::RgbImage::from_fn(g.width(), g.height(), |x, y| {
                let v = g.get_pixel(x, y).0[0];
                image::Rgb([v, v, v])
            })
        })
        .collect();
    let all = mosaic_pixels(grid, &gray);
    let inside: HashSet<(i64, i64)> = all
        .iter()
        .filter(|(_, v)| v[0] == 255)
        .map(|(k, _)| *k)
        .collect();
    let outside = all
        .keys()
        .filter(|&&(c, r)| {
            !(-far..=far).any(|dr| (-far..=far).any(|dc| inside.contains(&(c + dc, r + dr))))
        })
        .copied()
        .collect();
    (inside, outside)
}

fn values(
    px: &std::collections::HashMap<(i64, i64), [u8; 3]>,
    keys: &HashSet<(i64, i64)>,
) -> Vec<[u8; 3]> {
    let mut k: Vec<_> = keys.iter().copied().collect();
    k.sort_unstable();
    k.iter().map(|k| px[k]).collect()
}

fn bev(grid: &Grid, clean: &Mesh) -> Bev {
    Bev::from_patches(
        ORIGIN,
        MaskField::new(grid, &masks(grid), 2.0),
        render(clean, grid),
    )
    .unwrap()
}

#[test]
fn baked_render_matches_inpainted_inside_and_original_outside() {
    let (dirty, _) = mesh(true);
    let (clean, _) = mesh(false);
    let g = grid();
    let b = bev(&g, &clean);
    let (baked, stats) = bake(&dirty, &b, &Params::default()).unwrap();
    let before = mosaic_pixels(&g, &render(&dirty, &g));
    let inp = mosaic_pixels(&g, &render(&clean, &g));
    let after = mosaic_pixels(&g, &render(&baked, &g));
    let (inside, outside) = regions(&g, 4);
    assert!(inside.len() > 1500 && outside.len() > 15000);
    let p_before = psnr(&values(&before, &inside), &values(&inp, &inside));
    let p_after = psnr(&values(&after, &inside), &values(&inp, &inside));
    eprintln!("inside the mask: PSNR {p_before:.1} dB before, {p_after:.1} dB after; {stats:?}");
    assert!(
        p_before < 15.0,
        "the occluder should show before: {p_before}"
    );
    assert!(p_after >= 30.0, "PSNR {p_after} dB");
    let differ = outside.iter().filter(|k| after[k] != before[k]).count();
    assert_eq!(differ, 0, "{differ} pixels outside the mask changed");
    // Geometry and UVs untouched; one UV set.
    assert_eq!(baked.primitives[0].positions, dirty.primitives[0].positions);
    assert_eq!(baked.primitives[0].indices, dirty.primitives[0].indices);
    assert_eq!(baked.primitives[0].uv0, dirty.primitives[0].uv0);
    assert!(baked.primitives.iter().all(|p| p.uv1.is_none()));
    assert_eq!(stats.cross_chart_found, 0);
    assert!(stats.triangles_baked > 20 && stats.triangles_baked < 100);
    assert!(stats.texels_baked > 4000);
}

#[test]
fn texels_outside_the_mask_stay_and_gutters_hold_chart_colors() {
    let (dirty, _) = mesh(true);
    let (clean, _) = mesh(false);
    let g = grid();
    let b = bev(&g, &clean);
    let gutter = 4;
    let (baked, stats) = bake(
        &dirty,
        &b,
        &Params {
            gutter,
            quiet: true,
        },
    )
    .unwrap();
    let (t0, t1) = (&dirty.images[0].image, &baked.images[0].image);
    // Chart interiors (texel centres inside a chart's UV rectangle).
    let covered = |i: u32, j: u32| {
        let (x, y) = (i as f64 + 0.5, j as f64 + 0.5);
        (4.0..=132.0).contains(&x) && (4.0..=260.0).contains(&y)
            || (140.0..=396.0).contains(&x) && (4.0..=132.0).contains(&y)
    };
    let chart_of = |i: u32, _j: u32| if (i as f64) < 136.0 { 0 } else { 1 };
    let mut baked_texels = HashSet::new();
    for j in 0..TEX {
        for i in 0..TEX {
            if !covered(i, j) {
                continue;
            }
            let [x, y] = chart_world(chart_of(i, j), i as f64 + 0.5, j as f64 + 0.5);
            // The mask is the disc grown by 2 px; a texel takes part when its nearest
            // pixel is masked (≤ half a pixel diagonal farther).
            let may = in_disc(x, y, 2.0 * GSD + 0.75 * GSD);
            if t0.get_pixel(i, j) != t1.get_pixel(i, j) {
                assert!(
                    may,
                    "texel {i},{j} (world {x:.2},{y:.2}) outside the mask changed"
                );
                baked_texels.insert((i, j));
            }
        }
    }
    assert!(baked_texels.len() as u64 <= stats.texels_baked && baked_texels.len() > 4000);
    // Gutter texels: uncovered, within `gutter` rings of a baked texel.
    let mut checked = 0;
    for j in 0..TEX {
        for i in 0..TEX {
            if covered(i, j) {
                continue;
            }
            let near = |r: i64| {
                (-r..=r).any(|dj| {
                    (-r..=r).any(|di| {
                        baked_texels.contains(&((i as i64 + di) as u32, (j as i64 + dj) as u32))
                    })
                })
            };
            if !near(gutter as i64) {
                continue;
            }
            let p = t1.get_pixel(i, j).0;
            assert_ne!(p, BACKGROUND, "gutter texel {i},{j} is background");
            // Close to the nearest chart texel's (baked) color.
            let mut best = u32::MAX;
            for r in 1..=gutter as i64 + 1 {
                for dj in -r..=r {
                    for di in -r..=r {
                        let (a, b) = (i as i64 + di, j as i64 + dj);
                        if a < 0 || b < 0 || a >= TEX as i64 || b >= TEX as i64 {
                            continue;
                        }
                        if covered(a as u32, b as u32) {
                            let q = t1.get_pixel(a as u32, b as u32).0;
                            let d = (0..3)
                                .map(|k| (p[k] as i32 - q[k] as i32).unsigned_abs())
                                .max()
                                .unwrap();
                            best = best.min(d);
                        }
                    }
                }
                if best != u32::MAX {
                    break;
                }
            }
            assert!(
                best <= 24,
                "gutter texel {i},{j} = {p:?} is no chart color (off by {best})"
            );
            checked += 1;
        }
    }
    assert!(checked > 50, "only {checked} gutter texels");
    assert!(stats.gutter_texels >= checked as u64);
}

#[test]
fn cross_chart_triangles_from_a_merge_are_repaired() {
    let (mut dirty, seam) = mesh(true);
    let (unmerged, _) = mesh(true);
    let n = merge_seam(&mut dirty, &seam, 0.5);
    assert!(n > 4);
    let (clean, _) = mesh(false);
    let g = grid();
    let b = bev(&g, &clean);
    let inp = mosaic_pixels(&g, &render(&clean, &g));
    let (inside, _) = regions(&g, 4);
    let merged_render = mosaic_pixels(&g, &render(&dirty, &g));
    let (baked, stats) = bake(&dirty, &b, &Params::default()).unwrap();
    eprintln!("{n} triangles merged: {stats:?}");
    assert_eq!(stats.cross_chart_found + stats.cross_chart_outside_mask, n);
    assert!(stats.cross_chart_found > 0);
    assert_eq!(stats.cross_chart_fixed, stats.cross_chart_found);
    // Same geometry: every triangle's corners at the same positions.
    let (p0, p1) = (&dirty.primitives[0], &baked.primitives[0]);
    assert_eq!(p0.indices.len(), p1.indices.len());
    for (a, b) in p0.indices.iter().zip(&p1.indices) {
        for k in 0..3 {
            assert_eq!(p0.positions[a[k] as usize], p1.positions[b[k] as usize]);
        }
    }
    let after = mosaic_pixels(&g, &render(&baked, &g));
    let p_merged = psnr(&values(&merged_render, &inside), &values(&inp, &inside));
    let p_after = psnr(&values(&after, &inside), &values(&inp, &inside));
    eprintln!("inside the mask: PSNR {p_merged:.1} dB merged, {p_after:.1} dB baked");
    assert!(p_after >= 30.0, "{p_after}");
    // The repaired UVs are chart B's original UVs.
    let uv_truth = unmerged.primitives[0].uv0.as_ref().unwrap();
    let uv = p1.uv0.as_ref().unwrap();
    let mut exact = 0;
    for (ti, (a, b)) in unmerged.primitives[0]
        .indices
        .iter()
        .zip(&p1.indices)
        .enumerate()
    {
        if p0.indices[ti] == *a {
            continue;
        }
        let same = (0..3).all(|k| {
            let (q, w) = (uv[b[k] as usize], uv_truth[a[k] as usize]);
            (q[0] - w[0]).abs() < 1e-5 && (q[1] - w[1]).abs() < 1e-5
        });
        exact += same as usize;
    }
    assert!(
        exact + 1 >= stats.cross_chart_fixed,
        "{exact} restored exactly"
    );
}

#[test]
fn base_color_factor_is_compensated_in_linear_light() {
    // A renderer multiplies texture × baseColorFactor: the baked texels are divided by
    // it, so the rendering still shows the inpainted color.
    let (mut dirty, _) = mesh(true);
    dirty.materials[0].base_color_factor = [0.8, 0.9, 0.85, 1.0];
    let (clean, _) = mesh(false);
    let g = grid();
    let b = bev(&g, &clean);
    let (baked, _) = bake(&dirty, &b, &Params::default()).unwrap();
    let inp = mosaic_pixels(&g, &render(&clean, &g));
    let after = mosaic_pixels(&g, &render(&baked, &g));
    let (inside, _) = regions(&g, 4);
    let p = psnr(&values(&after, &inside), &values(&inp, &inside));
    // The division matters: the same texels shown without the factor are far off.
    let mut plain = baked.clone();
    plain.materials[0].base_color_factor = [1.0; 4];
    let p_plain = psnr(
        &values(&mosaic_pixels(&g, &render(&plain, &g)), &inside),
        &values(&inp, &inside),
    );
    eprintln!("factor compensated: {p:.1} dB; texels shown without the factor: {p_plain:.1} dB");
    assert!(p >= 30.0 && p - p_plain > 10.0, "{p} {p_plain}");
}

#[test]
fn bev_holds_the_mask_reach_only_and_bakes_as_the_whole_mosaic() {
    use deocclude::store::{BLOCK, BlockSet, Blocks};
    let (dirty, _) = mesh(true);
    let (clean, _) = mesh(false);
    let g = grid();
    let b = bev(&g, &clean);
    // Color held: exactly the blocks within one pixel of a masked pixel (brute force).
    let (inside, _) = regions(&g, 0);
    let mut reach = BlockSet::new(&g);
    for &(c, r) in &inside {
        reach.insert_rect(c - 1, r - 1, c + 1, r + 1);
    }
    assert_eq!(b.mask.masked_pixels(), inside.len() as u64);
    let blocks = Blocks::of(&g);
    for k in 0..blocks.count() {
        assert_eq!(b.colors.is_held(k), reach.contains(k), "block {k}");
    }
    assert!(reach.len() < blocks.count(), "the mask reaches every block");
    assert_eq!(b.colors.bytes(), reach.len() * (BLOCK * BLOCK) as usize * 3);
    let (baked, stats) = bake(&dirty, &b, &Params::default()).unwrap();
    assert!(stats.texels_baked > 1000, "{stats:?}");
    assert_eq!(b.colors.misses(), 0);
    // Every color block loaded: the same bytes.
    let all = bev(&g, &clean);
    all.colors.ensure_all().unwrap();
    assert_eq!(all.colors.blocks_held(), blocks.count());
    let (baked_all, _) = bake(&dirty, &all, &Params::default()).unwrap();
    let (x, y) = (
        deocclude::mesh::glb::to_bytes(&baked).unwrap(),
        deocclude::mesh::glb::to_bytes(&baked_all).unwrap(),
    );
    assert!(x == y, "bakes differ");
    eprintln!(
        "{} of {} color blocks held, {} weight blocks, {} bytes held",
        reach.len(),
        blocks.count(),
        b.mask.ramp_blocks(),
        b.bytes()
    );
}
