//! remesh on the generated port scene: geometry against the clean truth, untouched
//! vertices bit for bit, no new holes, fewer triangles under the mask, a valid GLB, and
//! a render of the output that shows the truth heights and the inpainted colors.

use crate::common;

use deocclude::manifest::{Scene, StageManifest, keys};
use deocclude::mesh::{self, MeshLimits};
use deocclude::mosaic;
use deocclude::raster;
use remesh::topology::edge_stats;
use std::collections::HashSet;

type Key = ([u32; 3], [u32; 2], [u32; 3]);

fn key(p: [f32; 3], uv: Option<[f32; 2]>, n: Option<[f32; 3]>) -> Key {
    (
        p.map(f32::to_bits),
        uv.unwrap_or([0.0; 2]).map(f32::to_bits),
        n.unwrap_or([0.0; 3]).map(f32::to_bits),
    )
}

#[test]
fn port_scene_remesh_meets_the_truth() {
    let fx = common::fixture(7);
    let report = remesh::run_args(&fx.args()).unwrap();
    let out_path = fx.out();
    assert!(out_path.parent().unwrap().join("remesh.json").is_file());
    let input = mesh::load(&fx.mesh_path, None, &MeshLimits::default()).unwrap();
    let out = mesh::load(&out_path, None, &MeshLimits::default()).unwrap();
    assert_eq!(out.origin, input.origin);
    let inputs = remesh::Inputs::load(&fx.scene, &fx.masks, &fx.inpainted).unwrap();
    let s = inputs.sampler(input.origin);
    let g = &report.geometry;
    eprintln!(
        "moved {} points, merged {}, refused hole/nm/flip/shape {}/{}/{}/{}, triangles {} -> {}",
        g.points_moved,
        g.points_merged,
        g.refused_hole,
        g.refused_non_manifold,
        g.refused_flip,
        g.refused_shape,
        input.triangle_count(),
        out.triangle_count()
    );
    assert!(g.points_moved > 1000, "{g:?}");

    // 1. Vertices outside the mask: unchanged bit for bit (position, UV, normal).
    let have: HashSet<Key> = out
        .primitives
        .iter()
        .flat_map(|p| {
            (0..p.positions.len()).map(move |i| {
                key(
                    p.positions[i],
                    p.uv0.as_ref().map(|u| u[i]),
                    p.normals.as_ref().map(|n| n[i]),
                )
            })
        })
        .collect();
    let mut outside = 0;
    for p in &input.primitives {
        let used: HashSet<u32> = p.indices.iter().flatten().copied().collect();
        for &i in &used {
            let v = p.positions[i as usize];
            if s.in_mask(v[0] as f64, v[1] as f64) {
                continue;
            }
            outside += 1;
            let k = key(
                v,
                p.uv0.as_ref().map(|u| u[i as usize]),
                p.normals.as_ref().map(|n| n[i as usize]),
            );
            assert!(have.contains(&k), "outside vertex {i} at {v:?} changed");
        }
    }
    assert!(outside > 10_000);

    // 2. Changed vertices lie on the clean truth surface.
    let mut worst = 0.0f64;
    let mut worst_dz = 0.0f64;
    let mut changed = 0;
    for p in &out.primitives {
        for v in &p.positions {
            if !s.in_mask(v[0] as f64, v[1] as f64) {
                continue;
            }
            changed += 1;
            let q = [v[0] as f64, v[1] as f64, v[2] as f64];
            let d = common::dist_to_clean(&fx.port, q, 0.3);
            let dz = (fx.port.clean_height(q[0], q[1]).unwrap() - q[2]).abs();
            worst = worst.max(d);
            worst_dz = worst_dz.max(dz);
        }
    }
    eprintln!(
        "{changed} vertices in the mask: max distance to the truth surface {worst:.2e} m \
         (max vertical difference {worst_dz:.2e} m)"
    );
    assert!(changed > 1000);
    assert!(
        worst <= 0.10,
        "a changed vertex is {worst} m off the truth surface"
    );

    // 3. No new holes, no flips.
    let (e0, e1) = (edge_stats(&input), edge_stats(&out));
    eprintln!("boundary edges {} -> {}", e0.boundary, e1.boundary);
    assert_eq!(e0.boundary, e1.boundary);
    assert_eq!(e0.non_manifold, e1.non_manifold);
    assert_eq!(g.flipped_triangles, 0);

    // 4. Fewer triangles where the mask is.
    let (t0, t1) = (
        remesh::triangles_in_mask(&input, &s),
        remesh::triangles_in_mask(&out, &s),
    );
    eprintln!("triangles touching the mask {t0} -> {t1}");
    assert!(t1 < t0);
    assert_eq!(
        (
            report.triangles_in_mask_before,
            report.triangles_in_mask_after
        ),
        (t0, t1)
    );

    // 5. Khronos glTF Validator.
    if let Some((ok, text)) = common::validate_gltf(&out_path) {
        assert!(ok, "validator reported errors: {text}");
        eprintln!("glTF validator: {}", text.trim());
    }

    // 6. Render the output: heights match the truth and colors the inpainted patches.
    let render_dir = fx.dir.path().join("render-out");
    let bounds = inputs.scene.manifest.bounds;
    common::render(&out, &out_path, Some(bounds), &render_dir);
    let rs = Scene::open(&render_dir).unwrap();
    let tr = Scene::open(&fx.truth).unwrap();
    assert_eq!(rs.manifest.grid, inputs.scene.manifest.grid);
    let grid = rs.manifest.grid;
    let inp = StageManifest::open(&fx.inpainted, "inpainted", None).unwrap();
    let (mut n, mut se, mut worst_d, mut worst_v, mut within) =
        (0u64, 0.0f64, 0.0f64, 0.0f64, 0u64);
    for (i, p) in rs.manifest.patches.iter().enumerate() {
        let h = raster::read_exr(&rs.path(&p.files.height).unwrap()).unwrap();
        let c = raster::read_rgb(&rs.path(&p.files.color).unwrap()).unwrap();
        let th = raster::read_exr(&tr.path(&tr.manifest.patches[i].files.height).unwrap()).unwrap();
        let ic = raster::read_rgb(&inp.file(&fx.inpainted, &p.id, keys::COLOR).unwrap()).unwrap();
        let (oc, or) = grid.patch_origin_px(p.row, p.col);
        for y in 0..grid.patch_size {
            for x in 0..grid.patch_size {
                let (gc, gr) = (oc as i64 + x as i64, or as i64 + y as i64);
                if mosaic::locate(&grid, gc, gr).map(|l| l.0) != Some(i) || !s.mask_px(gc, gr) {
                    continue;
                }
                let (wx, wy) = grid.pixel_center(gc as f64, gr as f64);
                let z = h.get(x, y) as f64;
                assert!(z.is_finite(), "no surface at masked pixel {gc},{gr}");
                let d = common::dist_to_clean(&fx.port, [wx, wy, z], 0.3);
                let dv = (z - th.get(x, y) as f64).abs();
                worst_d = worst_d.max(d);
                worst_v = worst_v.max(dv);
                within += (dv <= 0.10) as u64;
                let (a, b) = (c.get_pixel(x, y).0, ic.get_pixel(x, y).0);
                for k in 0..3 {
                    se += (a[k] as f64 - b[k] as f64).powi(2);
                }
                n += 1;
            }
        }
    }
    let psnr = 10.0 * (255.0f64.powi(2) / (se / (3 * n) as f64)).log10();
    eprintln!(
        "render of the output, {n} masked pixels: max distance to the truth surface {worst_d:.2e} m, \
         vertical difference to the truth render ≤ 0.10 m at {:.2} % (max {worst_v:.2e} m), \
         color PSNR vs inpainted {psnr:.1} dB",
        100.0 * within as f64 / n as f64
    );
    assert!(n > 10_000);
    assert!(
        worst_d <= 0.10,
        "rendered surface {worst_d} m off the truth"
    );
    assert!(psnr >= 30.0, "PSNR {psnr}");

    // 7. Deterministic: the same inputs give the same bytes (with another thread count).
    let mut again = fx.args();
    again.out = fx.dir.path().join("again").join("remeshed.glb");
    again.run.jobs = Some(1);
    remesh::run_args(&again).unwrap();
    assert!(std::fs::read(&again.out).unwrap() == std::fs::read(&out_path).unwrap());
    let json: serde_json::Value = serde_json::from_slice(
        &std::fs::read(out_path.parent().unwrap().join("remesh.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(json["geometry"]["points_merged"], g.points_merged);
    assert!(
        json["output"]["atlas_pages"]
            .as_array()
            .is_some_and(|p| !p.is_empty())
    );
}
