//! Real data: the Autzen parking-lot mesh (a 2.5D photogrammetry-like mesh draped over
//! parked cars). With the pixel lattice placed so that the mesh's vertex grid falls on
//! pixel centres, the rendered height at each such pixel equals the vertex's height.

use bev_render::{RenderOptions, render_scene};
use deocclude::grid::Bounds;
use deocclude::manifest::{Scene, SourceInfo};
use deocclude::mesh::{self, MeshLimits};
use deocclude::raster;
use std::path::Path;

const GLB: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/autzen-lot-north/lot-north-textured.glb"
);

#[test]
fn autzen_heights_at_vertices_are_exact() {
    let path = Path::new(GLB);
    if !path.is_file() {
        deocclude::testkit::skip_current(&format!("{GLB} is not there"));
        return;
    }
    let m = mesh::load(path, None, &MeshLimits::default()).unwrap();
    let (lo, hi) = mesh::bounding_box(&m).unwrap();
    // The vertex grid's spacing, from the number of distinct x positions.
    let p = &m.primitives[0];
    let mut xs: Vec<f32> = p.positions.iter().map(|v| v[0]).collect();
    xs.sort_by(f32::total_cmp);
    xs.dedup_by(|a, b| (*a - *b).abs() < 1e-3);
    let spacing = (hi[0] - lo[0]) as f64 / (xs.len() - 1) as f64;
    assert!((spacing - 0.9144).abs() < 1e-3, "spacing {spacing}");
    // Two pixels per vertex spacing, a pixel centre on the north-west vertex.
    let gsd = spacing / 2.0;
    let bounds = Bounds {
        min_x: lo[0] as f64 - gsd / 2.0,
        min_y: lo[1] as f64 - gsd / 2.0,
        max_x: hi[0] as f64 + gsd / 2.0,
        max_y: hi[1] as f64 + gsd / 2.0,
    };
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("scene");
    let source = SourceInfo {
        path: GLB.into(),
        sha256: deocclude::fsx::sha256_file(path).unwrap(),
        format: "glb".into(),
        up_axis: "y".into(),
    };
    let opts = RenderOptions {
        gsd: Some(gsd),
        patch_size: 1024,
        overlap: 0.5,
        bounds: Some(bounds),
        quiet: true,
    };
    render_scene(&m, source, &opts, &out).unwrap();
    let scene = Scene::open(&out).unwrap();
    let sm = &scene.manifest;
    assert_eq!(sm.patches.len(), 1);
    let hm = raster::read_exr(&scene.path(&sm.patches[0].files.height).unwrap()).unwrap();
    let g = sm.grid;
    let (mut checked, mut edge_missed, mut worst) = (0usize, 0usize, 0f64);
    for v in &p.positions {
        let (u, w) = g.world_to_pixel(v[0] as f64, v[1] as f64);
        let (c, r) = (u.round(), w.round());
        let (cx, cy) = g.pixel_center(c, r);
        // f32 vertex positions sit within ~2e-5 m of the lattice.
        if (cx - v[0] as f64).hypot(cy - v[1] as f64) > 5e-5 {
            continue;
        }
        let h = hm.get(c as u32, r as u32);
        let on_border = v[0] == lo[0] || v[0] == hi[0] || v[1] == lo[1] || v[1] == hi[1];
        if h.is_nan() {
            // The fill rule may give a centre exactly on the mesh's outer edge to nobody.
            assert!(on_border, "interior vertex {v:?} not covered");
            edge_missed += 1;
            continue;
        }
        let err = (h as f64 - v[2] as f64).abs();
        worst = worst.max(err);
        assert!(err < 1e-3, "vertex {v:?}: rendered {h}");
        checked += 1;
    }
    eprintln!(
        "{checked} of {} vertices checked ({edge_missed} on the outer edge not covered), worst {worst:.2e} m",
        p.positions.len()
    );
    assert!(checked as f64 > 0.95 * p.positions.len() as f64);
}
