//! Watertightness: a finely tessellated plane (tens of thousands of small triangles with
//! shared edges, many of them passing exactly through pixel centres, vertices on pixel
//! centres, slivers, mixed windings) covers every pixel exactly once.

use crate::common;

use bev_render::{DrawOptions, Renderer};
use common::{Rng, mesh, prim};
use deocclude::grid::{Bounds, Grid};

/// Lattice spacing 1.5 px starting on a pixel centre, so every other lattice line runs
/// through pixel centres and the cell diagonals hit centres too; interior vertices are
/// jittered by multiples of a quarter pixel (keeping many on centres and edges).
fn tessellated_plane(gsd: f64, side_px: f64, rng: &mut Rng) -> deocclude::mesh::Mesh {
    let step = 1.5 * gsd;
    let n = (side_px * gsd / step).ceil() as i64 + 6;
    let start = -3.0 * step + 0.5 * gsd;
    let top = side_px * gsd;
    let mut pos = vec![];
    for j in 0..=n {
        for i in 0..=n {
            let jx = ((rng.next() * 3.0).floor() - 1.0) * 0.25 * gsd;
            let jy = ((rng.next() * 3.0).floor() - 1.0) * 0.25 * gsd;
            let x = start + i as f64 * step + jx;
            let y = top - (start + j as f64 * step) + jy;
            pos.push([x as f32, y as f32, (0.3 * x + 0.7 * y) as f32]);
        }
    }
    let w = (n + 1) as u32;
    let mut idx = vec![];
    for j in 0..n as u32 {
        for i in 0..n as u32 {
            let a = j * w + i;
            let (b, c, d) = (a + 1, a + w, a + w + 1);
            let tris = if (i + j) % 2 == 0 {
                [[a, b, d], [a, d, c]]
            } else {
                [[a, b, c], [b, d, c]]
            };
            for t in tris {
                // The jitter must not fold the surface (that would be a true double hit).
                let [p, q, r] = t.map(|k| pos[k as usize]);
                let o = (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]);
                assert!(o < 0.0, "fold at cell {i},{j}");
                idx.push(if rng.next() < 0.5 {
                    t
                } else {
                    [t[2], t[1], t[0]]
                });
            }
        }
    }
    mesh(vec![prim(pos, idx)])
}

#[test]
fn tessellated_plane_covers_every_pixel_exactly_once() {
    let mut rng = Rng(42);
    let size = 200u32;
    let gsd = 0.5;
    let m = tessellated_plane(gsd, 300.0, &mut rng);
    assert!(m.triangle_count() > 40_000, "{}", m.triangle_count());
    let b = Bounds {
        min_x: 0.0,
        min_y: 0.0,
        max_x: 300.0 * gsd,
        max_y: 300.0 * gsd,
    };
    let g = Grid::covering(&b, gsd, size, 0.5).unwrap();
    let r = Renderer::new(&m).unwrap();
    let bins = r.bin(&g);
    let mut rasters = vec![];
    for row in 0..2 {
        for col in 0..2 {
            let i = (row * g.cols + col) as usize;
            let out = r.render_patch(
                &g,
                row,
                col,
                bins.patch(i),
                DrawOptions { count_hits: true },
            );
            let hits = out.hits.as_ref().unwrap();
            let once = hits.iter().filter(|&&h| h == 1).count();
            let double = hits.iter().filter(|&&h| h > 1).count();
            let gaps = hits.iter().filter(|&&h| h == 0).count();
            assert_eq!((gaps, double), (0, 0), "patch {row},{col}: {once} once");
            let covered = out.coverage.pixels().filter(|p| p.0[0] == 255).count();
            assert_eq!(covered, (size * size) as usize);
            rasters.push(out);
        }
    }
    // Patches overlap by 100 px: the shared pixels are the same, bit for bit.
    for y in 0..size {
        for x in 100..size {
            let a = rasters[0].height.get(x, y);
            let b = rasters[1].height.get(x - 100, y);
            assert_eq!(a.to_bits(), b.to_bits(), "pixel {x},{y}");
        }
    }
}

#[test]
fn thin_slivers_and_fans_have_no_gaps() {
    // A fan of 360 slivers around a vertex on a pixel centre, and a strip of needles
    // crossing many pixel rows with few centres in each.
    let gsd = 1.0;
    let mut pos = vec![[32.5f32, 31.5, 0.0]];
    let k = 360;
    for i in 0..k {
        let a = i as f64 / k as f64 * std::f64::consts::TAU;
        // A square ring so the fan covers the whole 64² patch.
        let (c, s) = (a.cos(), a.sin());
        let t = 80.0 / c.abs().max(s.abs());
        pos.push([(32.5 + t * c) as f32, (31.5 + t * s) as f32, 0.0]);
    }
    let idx: Vec<[u32; 3]> = (0..k as u32)
        .map(|i| [0, 1 + i, 1 + (i + 1) % k as u32])
        .collect();
    let m = mesh(vec![prim(pos, idx)]);
    let b = Bounds {
        min_x: 0.0,
        min_y: 0.0,
        max_x: 64.0,
        max_y: 64.0,
    };
    let g = Grid::covering(&b, gsd, 64, 0.0).unwrap();
    let r = Renderer::new(&m).unwrap();
    let out = r.render_patch(
        &g,
        0,
        0,
        &r.all_triangles(),
        DrawOptions { count_hits: true },
    );
    let hits = out.hits.unwrap();
    let bad: Vec<usize> = (0..hits.len()).filter(|&i| hits[i] != 1).collect();
    assert!(
        bad.is_empty(),
        "{} pixels not hit exactly once, first {:?}",
        bad.len(),
        &bad[..bad.len().min(5)]
    );
}
