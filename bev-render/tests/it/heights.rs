//! Heights are exact: a scene of planar facets (a tilted, irregularly triangulated ground
//! plane with pyramids standing on it) renders, at every covered pixel, the analytic
//! surface at the pixel centre within 1 mm; overlapping patches agree bit for bit.

use crate::common;

use bev_render::{RenderOptions, render_scene};
use common::{Rng, mesh, prim, source};
use deocclude::grid::Bounds;
use deocclude::manifest::Scene;
use deocclude::raster;

fn ground(x: f64, y: f64) -> f64 {
    2.0 + 0.1 * x - 0.05 * y
}

struct Facets {
    mesh: deocclude::mesh::Mesh,
    /// Pyramid faces as f64 triangles (the mesh's own f32 vertices).
    faces: Vec<[[f64; 3]; 3]>,
}

fn facets() -> Facets {
    let mut rng = Rng(7);
    // Ground: 16 × 12 cells of 2 m over [0, 32] × [0, 24], interior vertices jittered.
    let (nx, ny) = (16u32, 12u32);
    let mut pos = vec![];
    for j in 0..=ny {
        for i in 0..=nx {
            let mut x = 2.0 * i as f64;
            let mut y = 2.0 * j as f64;
            if i > 0 && i < nx {
                x += (rng.next() - 0.5) * 1.4;
            }
            if j > 0 && j < ny {
                y += (rng.next() - 0.5) * 1.4;
            }
            pos.push([x as f32, y as f32, ground(x, y) as f32]);
        }
    }
    let mut idx = vec![];
    for j in 0..ny {
        for i in 0..nx {
            let a = j * (nx + 1) + i;
            let (b, c, d) = (a + 1, a + nx + 1, a + nx + 2);
            let (t1, t2) = if rng.next() < 0.5 {
                ([a, b, d], [a, d, c])
            } else {
                ([a, b, c], [b, d, c])
            };
            // Both windings: seen from above, either is a front face.
            for t in [t1, t2] {
                idx.push(if rng.next() < 0.5 {
                    t
                } else {
                    [t[0], t[2], t[1]]
                });
            }
        }
    }
    let mut prims = vec![prim(pos, idx)];
    let mut faces = vec![];
    for (cx, cy, half, rise) in [
        (8.0, 8.0, 3.0, 4.0),
        (20.3, 14.7, 2.6, 6.5),
        (27.1, 5.2, 3.3, 1.5),
    ] {
        let corners = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)].map(|(sx, sy)| {
            let (x, y) = (cx + sx * half, cy + sy * half);
            [x as f32, y as f32, ground(x, y) as f32]
        });
        let apex = [cx as f32, cy as f32, (ground(cx, cy) + rise) as f32];
        let mut p = corners.to_vec();
        p.push(apex);
        let mut t = vec![];
        for k in 0..4u32 {
            let tri = [4, k, (k + 1) % 4];
            t.push(if k % 2 == 0 {
                tri
            } else {
                [tri[0], tri[2], tri[1]]
            });
            faces.push(
                [apex, corners[k as usize], corners[(k as usize + 1) % 4]]
                    .map(|v| v.map(|c| c as f64)),
            );
        }
        prims.push(prim(p, t));
    }
    Facets {
        mesh: mesh(prims),
        faces,
    }
}

/// The analytic surface: the highest of the ground plane and the pyramid face planes
/// whose footprint contains the point.
fn analytic(f: &Facets, x: f64, y: f64) -> f64 {
    let mut h = ground(x, y);
    for [a, b, c] in &f.faces {
        let det = (b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1]);
        let l1 = ((x - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (y - a[1])) / det;
        let l2 = ((b[0] - a[0]) * (y - a[1]) - (x - a[0]) * (b[1] - a[1])) / det;
        if l1 >= -1e-9 && l2 >= -1e-9 && l1 + l2 <= 1.0 + 1e-9 {
            h = h.max(a[2] + l1 * (b[2] - a[2]) + l2 * (c[2] - a[2]));
        }
    }
    h
}

#[test]
fn planar_facets_render_the_analytic_surface_within_a_millimetre() {
    let f = facets();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("scene");
    let opts = RenderOptions {
        gsd: Some(0.1),
        patch_size: 256,
        overlap: 0.5,
        bounds: Some(Bounds {
            min_x: 0.0,
            min_y: 0.0,
            max_x: 32.0,
            max_y: 24.0,
        }),
        quiet: true,
    };
    render_scene(&f.mesh, source("facets"), &opts, &out).unwrap();
    let scene = Scene::open(&out).unwrap();
    let m = &scene.manifest;
    assert_eq!((m.grid.cols, m.grid.rows), (2, 1));
    let mut maps = vec![];
    let (mut covered, mut worst) = (0usize, 0f64);
    for p in &m.patches {
        let hm = raster::read_exr(&scene.path(&p.files.height).unwrap()).unwrap();
        for r in 0..hm.height {
            for c in 0..hm.width {
                let x = p.x0 + (c as f64 + 0.5) * m.grid.gsd;
                let y = p.y0 - (r as f64 + 0.5) * m.grid.gsd;
                let inside = x > 0.0 && x < 32.0 && y > 0.0 && y < 24.0;
                let h = hm.get(c, r);
                // Every pixel centre over the surface is covered, none outside it.
                assert_eq!(
                    !h.is_nan(),
                    inside,
                    "patch {} pixel {c},{r} ({x}, {y})",
                    p.id
                );
                if inside {
                    let err = (h as f64 - analytic(&f, x, y)).abs();
                    worst = worst.max(err);
                    assert!(
                        err < 1e-3,
                        "patch {} pixel {c},{r}: {h} vs {}",
                        p.id,
                        analytic(&f, x, y)
                    );
                    covered += 1;
                }
            }
        }
        maps.push(hm);
    }
    eprintln!(
        "{covered} covered pixels, worst height error {:.2e} m",
        worst
    );
    assert!(covered > 2 * 320 * 240 - 256 * 240);
    // The overlap (global columns 128..256) is drawn by both patches: identically.
    for r in 0..240 {
        for gc in 128..256u32 {
            let a = maps[0].get(gc, r);
            let b = maps[1].get(gc - 128, r);
            assert!(
                a.to_bits() == b.to_bits(),
                "overlap pixel {gc},{r}: {a} vs {b}"
            );
        }
    }
}
