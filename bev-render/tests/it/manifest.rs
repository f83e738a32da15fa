//! The written scene folder: the manifest's matrices map pixel centres to the same world
//! points as `x0`, `y0`, `gsd`; the grid covers the bounds with the requested overlap;
//! every layer is there and consistent; a failed render leaves the previous output alone.

use crate::common;

use bev_render::{RenderOptions, render_scene};
use common::{mesh, prim, source};
use deocclude::grid::{Bounds, Grid};
use deocclude::manifest::Scene;
use deocclude::raster;
use glam::{DMat4, DVec3, DVec4};

fn tilted() -> deocclude::mesh::Mesh {
    let z = |x: f32, y: f32| 100.0 + 0.2 * x - 0.1 * y;
    let (x0, y0, x1, y1) = (-7.3f32, 2.1f32, 61.9f32, 40.6f32);
    let mut m = mesh(vec![prim(
        vec![
            [x0, y0, z(x0, y0)],
            [x1, y0, z(x1, y0)],
            [x1, y1, z(x1, y1)],
            [x0, y1, z(x0, y1)],
        ],
        vec![[0, 1, 2], [0, 2, 3]],
    )]);
    m.origin = [500_000.0, 4_000_000.0, 0.0];
    m
}

fn opts(bounds: Option<Bounds>) -> RenderOptions {
    RenderOptions {
        gsd: Some(0.37),
        patch_size: 64,
        overlap: 0.25,
        bounds,
        quiet: true,
    }
}

#[test]
fn manifest_matrices_and_grid_round_trip() {
    let m = tilted();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("scene");
    let bounds = Bounds::parse("-5.05,3.3,58.2,39.9").unwrap();
    let (written, _) = render_scene(&m, source("tilted"), &opts(Some(bounds)), &out).unwrap();
    let scene = Scene::open(&out).unwrap();
    let sm = &scene.manifest;
    // serde_json without `float_roundtrip` may read an f64 back one ulp off, so compare
    // what must be exact and leave the floats to the tolerances below.
    assert_eq!(written.patches.len(), sm.patches.len());
    assert_eq!(
        (written.grid.cols, written.grid.rows),
        (sm.grid.cols, sm.grid.rows)
    );
    assert_eq!(sm.origin, [500_000.0, 4_000_000.0, 0.0]);
    assert!((sm.height_min - m_range(&m).0).abs() < 1e-9);
    assert!((sm.height_max - m_range(&m).1).abs() < 1e-9);
    let g = sm.grid;
    assert_eq!(g.step, 48);
    assert!((g.overlap() - 0.25).abs() < 1e-12);
    let (w, h) = g.global_size();
    assert!(w as f64 * g.gsd >= bounds.width() && h as f64 * g.gsd >= bounds.height());
    // Minimal: one patch fewer along an axis would not cover.
    assert!(((g.cols as u64 - 2) * 48 + 64) as f64 * g.gsd < bounds.width());
    assert!(((g.rows as u64 - 2) * 48 + 64) as f64 * g.gsd < bounds.height());
    assert!((g.x0 - bounds.min_x).abs() < 1e-12 && (g.y0 - bounds.max_y).abs() < 1e-12);
    assert_eq!(sm.patches.len(), g.patch_count());
    for (i, p) in sm.patches.iter().enumerate() {
        // Row-major.
        assert_eq!((p.row * g.cols + p.col) as usize, i);
        let nw = g.patch_nw(p.row, p.col);
        assert!((p.x0 - nw.0).abs() < 1e-9 && (p.y0 - nw.1).abs() < 1e-9);
        let view = DMat4::from_cols_array(&p.view);
        let proj = DMat4::from_cols_array(&p.projection);
        let inv = (proj * view).inverse();
        for (c, r) in [(0u32, 0u32), (63, 0), (0, 63), (17, 41), (63, 63)] {
            let x = p.x0 + (c as f64 + 0.5) * g.gsd;
            let y = p.y0 - (r as f64 + 0.5) * g.gsd;
            // Pixel centre → world through the matrices.
            let ndc = DVec4::new(
                (c as f64 + 0.5) / 64.0 * 2.0 - 1.0,
                1.0 - (r as f64 + 0.5) / 64.0 * 2.0,
                0.0,
                1.0,
            );
            let wp = inv * ndc;
            assert!((wp.x / wp.w - x).abs() < 1e-9 && (wp.y / wp.w - y).abs() < 1e-9);
            // And world → pixel, with the surface's depth inside the clip volume.
            for z in [sm.height_min, sm.height_max] {
                let (u, v, d) = Grid::project(&view, &proj, 64, DVec3::new(x, y, z));
                assert!((u - c as f64).abs() < 1e-9 && (v - r as f64).abs() < 1e-9);
                assert!(d > -1.0 && d < 1.0, "depth {d}");
            }
        }
        // Layers: present, right size, consistent with each other.
        let hm = raster::read_exr(&scene.path(&p.files.height).unwrap()).unwrap();
        let cov =
            raster::read_gray8(&scene.path(p.files.coverage.as_deref().unwrap()).unwrap()).unwrap();
        let h16 = raster::read_tiff16(&scene.path(p.files.height16.as_deref().unwrap()).unwrap())
            .unwrap();
        let rgb = raster::read_rgb(&scene.path(&p.files.color).unwrap()).unwrap();
        assert_eq!(
            (hm.width, cov.width(), h16.width(), rgb.width()),
            (64, 64, 64, 64)
        );
        assert_eq!(h16, raster::normalize16(&hm, sm.height_min, sm.height_max));
        for r in 0..64 {
            for c in 0..64 {
                let hv = hm.get(c, r);
                assert_eq!(cov.get_pixel(c, r).0[0] == 255, !hv.is_nan());
                if !hv.is_nan() {
                    let x = (p.x0 + (c as f64 + 0.5) * g.gsd) as f32;
                    let y = (p.y0 - (r as f64 + 0.5) * g.gsd) as f32;
                    assert!((hv - (100.0 + 0.2 * x - 0.1 * y)).abs() < 1e-3);
                    assert_eq!(rgb.get_pixel(c, r).0, [255, 255, 255]);
                } else {
                    assert_eq!(rgb.get_pixel(c, r).0, [0, 0, 0]);
                }
            }
        }
    }
}

fn m_range(m: &deocclude::mesh::Mesh) -> (f64, f64) {
    let (lo, hi) = deocclude::mesh::bounding_box(m).unwrap();
    (lo[2] as f64, hi[2] as f64)
}

#[test]
fn failed_render_leaves_the_previous_output_intact() {
    let m = tilted();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("scene");
    render_scene(&m, source("tilted"), &opts(None), &out).unwrap();
    let before = std::fs::read(out.join("manifest.json")).unwrap();
    let n_before = std::fs::read_dir(out.join("color")).unwrap().count();
    let miss = Bounds::parse("1000,1000,1100,1100").unwrap();
    let e = render_scene(&m, source("tilted"), &opts(Some(miss)), &out).unwrap_err();
    assert!(e.to_string().contains("miss the mesh"), "{e}");
    let mut bad = opts(None);
    bad.overlap = 1.0;
    assert!(render_scene(&m, source("tilted"), &bad, &out).is_err());
    assert_eq!(std::fs::read(out.join("manifest.json")).unwrap(), before);
    assert_eq!(
        std::fs::read_dir(out.join("color")).unwrap().count(),
        n_before
    );
    // Nothing else was left beside it.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    // A successful re-render replaces it whole.
    let mut coarse = opts(None);
    coarse.gsd = Some(2.0);
    render_scene(&m, source("tilted"), &coarse, &out).unwrap();
    let s = Scene::open(&out).unwrap();
    assert_eq!(s.manifest.grid.gsd, 2.0);
    assert_eq!(
        std::fs::read_dir(out.join("color")).unwrap().count(),
        s.manifest.patches.len()
    );
}

#[test]
fn derived_gsd_follows_the_texture() {
    // 512 texels over 128 m: 0.25 m per texel.
    let img = image::RgbaImage::from_pixel(512, 512, image::Rgba([10, 20, 30, 255]));
    let m = common::textured_quad(
        0.0,
        0.0,
        128.0,
        128.0,
        1.0,
        img,
        deocclude::mesh::Wrap::Repeat,
    );
    assert_eq!(
        bev_render::derive_gsd(&m),
        Some((0.25, bev_render::GsdSource::Texture))
    );
    // Without a texture: the vertex spacing of a gridded mesh.
    let mut pos = vec![];
    let mut idx = vec![];
    for j in 0..=10u32 {
        for i in 0..=10u32 {
            pos.push([i as f32 * 0.8, j as f32 * 0.8, 0.0]);
        }
    }
    for j in 0..10u32 {
        for i in 0..10u32 {
            let a = j * 11 + i;
            idx.push([a, a + 1, a + 12]);
            idx.push([a, a + 12, a + 11]);
        }
    }
    let g = mesh(vec![prim(pos, idx)]);
    assert_eq!(
        bev_render::derive_gsd(&g),
        Some((0.8, bev_render::GsdSource::VertexSpacing))
    );
}
