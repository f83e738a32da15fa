//! A vertex-colored PLY (no texture, as COLMAP's meshers write) through the whole
//! pipeline: bev-render → segment → inpaint → remesh → texture-bake. The colors must
//! survive as `COLOR_0`: identical outside the mask, the inpainted ground color inside,
//! valid glTF, and the occluder gone from a new render.

use crate::common;
use common::*;
use deocclude::manifest::{Scene, StageManifest, keys};
use deocclude::mesh::{self, Mesh, MeshLimits, Primitive, ply_write};
use deocclude::{mosaic, raster};
use std::collections::HashMap;
use std::path::Path;

/// Ground color (sRGB bytes) at local `(x, y)` metres: a smooth gradient.
fn ground_srgb(x: f32, y: f32) -> [f32; 3] {
    [90.0 + 2.0 * x, 140.0 + 1.5 * y, 70.0 + x - 0.5 * y]
}

fn srgb_to_linear(c: f32) -> f32 {
    let c = (c / 255.0).clamp(0.0, 1.0);
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

fn linear_to_srgb(l: f32) -> f32 {
    let l = l.clamp(0.0, 1.0);
    255.0
        * if l <= 0.0031308 {
            l * 12.92
        } else {
            1.055 * l.powf(1.0 / 2.4) - 0.055
        }
}

fn rgba(c: [f32; 3]) -> [f32; 4] {
    [
        srgb_to_linear(c[0]),
        srgb_to_linear(c[1]),
        srgb_to_linear(c[2]),
        1.0,
    ]
}

const SIDE: f32 = 30.0;
const GROUND_Z: f32 = 5.0;
/// The box: x 13.25..17.25, y 14.25..16.25, 1.6 m tall, red.
const BOX: [f32; 4] = [13.25, 14.25, 17.25, 16.25];
const BOX_H: f32 = 1.6;

/// A 30 m colored ground plane (0.5 m cells) with a red box standing on it, in UTM.
fn scene_mesh() -> Mesh {
    let mut ground = Primitive::default();
    let mut colors = vec![];
    let n = (SIDE / 0.5) as u32;
    for j in 0..=n {
        for i in 0..=n {
            let (x, y) = (i as f32 * 0.5, j as f32 * 0.5);
            ground.positions.push([x, y, GROUND_Z]);
            colors.push(rgba(ground_srgb(x, y)));
        }
    }
    for j in 0..n {
        for i in 0..n {
            let a = j * (n + 1) + i;
            ground.indices.push([a, a + 1, a + n + 2]);
            ground.indices.push([a, a + n + 2, a + n + 1]);
        }
    }
    ground.colors = Some(colors);

    let mut bx = Primitive::default();
    let mut colors = vec![];
    let top = GROUND_Z + BOX_H;
    let red = rgba([200.0, 30.0, 30.0]);
    let dark = rgba([150.0, 20.0, 20.0]);
    // Top: a 0.5 m grid, so many vertices lie inside the mask.
    let (nx, ny) = (
        ((BOX[2] - BOX[0]) / 0.5) as u32,
        ((BOX[3] - BOX[1]) / 0.5) as u32,
    );
    for j in 0..=ny {
        for i in 0..=nx {
            bx.positions
                .push([BOX[0] + i as f32 * 0.5, BOX[1] + j as f32 * 0.5, top]);
            colors.push(red);
        }
    }
    for j in 0..ny {
        for i in 0..nx {
            let a = j * (nx + 1) + i;
            bx.indices.push([a, a + 1, a + nx + 2]);
            bx.indices.push([a, a + nx + 2, a + nx + 1]);
        }
    }
    // Walls along the outline (counter-clockwise from above: outward normals).
    let c = [
        [BOX[0], BOX[1]],
        [BOX[2], BOX[1]],
        [BOX[2], BOX[3]],
        [BOX[0], BOX[3]],
    ];
    for k in 0..4 {
        let (p, q) = (c[k], c[(k + 1) % 4]);
        let b = bx.positions.len() as u32;
        bx.positions.extend([
            [p[0], p[1], GROUND_Z],
            [q[0], q[1], GROUND_Z],
            [q[0], q[1], top],
            [p[0], p[1], top],
        ]);
        colors.extend([dark; 4]);
        bx.indices.push([b, b + 1, b + 2]);
        bx.indices.push([b, b + 2, b + 3]);
    }
    bx.colors = Some(colors);
    Mesh {
        origin: [600_000.0, 5_000_000.0, 0.0],
        primitives: vec![ground, bx],
        ..Default::default()
    }
}

fn srgb8(c: [f32; 4]) -> [f32; 3] {
    [
        linear_to_srgb(c[0]),
        linear_to_srgb(c[1]),
        linear_to_srgb(c[2]),
    ]
}

/// Red pixels (the box top) in a scene folder's color patches.
fn red_pixels(scene: &Path) -> usize {
    let sc = Scene::open(scene).unwrap();
    sc.manifest
        .patches
        .iter()
        .map(|p| {
            let img = raster::read_rgb(&sc.path(&p.files.color).unwrap()).unwrap();
            img.pixels()
                .filter(|px| px.0[0] > 120 && px.0[1] < 60 && px.0[2] < 60)
                .count()
        })
        .sum()
}

#[test]
fn vertex_colored_ply_keeps_its_colors_through_the_pipeline() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let src = scene_mesh();
    let ply = d.join("meshed-poisson.ply");
    std::fs::write(
        &ply,
        ply_write::to_bytes(&src, ply_write::PlyEncoding::BinaryLittleEndian),
    )
    .unwrap();
    // What the pipeline reads (one primitive: PLY has one vertex list).
    let input = mesh::load(&ply, None, &MeshLimits::default()).unwrap();
    assert_eq!(input.origin, src.origin);

    run_ok(
        stage("bev-render")
            .arg("--mesh")
            .arg(&ply)
            .arg("--out")
            .arg(d.join("scene"))
            .args(["--gsd", "0.1", "--patch-size", "256"]),
    );
    let before_red = red_pixels(&d.join("scene"));
    assert!(
        before_red > 500,
        "bev-render shows the vertex colors: {before_red} red pixels"
    );
    let mut seg = stage("segment");
    seg.args(["--ground-window", "12", "--no-shadow"]);
    segment_in(seg, d);
    inpaint_in(stage("inpaint"), d);
    mesh_stage("remesh", d, &ply, &d.join("remeshed.glb"));
    mesh_stage(
        "texture-bake",
        d,
        &d.join("remeshed.glb"),
        &d.join("baked.glb"),
    );
    // texture-bake straight on the PLY (no remesh) must also accept the texture-less mesh.
    mesh_stage(
        "texture-bake",
        d,
        &ply,
        &d.join("baked-ply").join("baked.glb"),
    );

    // Masks and inpainted colors as mosaics, for lookups at vertex positions.
    let sc = Scene::open(&d.join("scene")).unwrap();
    let g = sc.manifest.grid;
    let mm = StageManifest::open(&d.join("masks"), "masks", Some(&sc.manifest)).unwrap();
    let im = StageManifest::open(&d.join("inpainted"), "inpainted", Some(&sc.manifest)).unwrap();
    let masks: Vec<_> = sc
        .manifest
        .patches
        .iter()
        .map(|p| {
            raster::read_gray8(&mm.file(&d.join("masks"), &p.id, keys::MASK).unwrap()).unwrap()
        })
        .collect();
    let inpainted: Vec<_> = sc
        .manifest
        .patches
        .iter()
        .map(|p| {
            raster::read_rgb(&im.file(&d.join("inpainted"), &p.id, keys::COLOR).unwrap()).unwrap()
        })
        .collect();

    let by_pos: HashMap<[u32; 3], [f32; 4]> = input.primitives[0]
        .positions
        .iter()
        .zip(input.primitives[0].colors.as_ref().unwrap())
        .map(|(p, &c)| (p.map(f32::to_bits), c))
        .collect();

    let remeshed = mesh::load(&d.join("remeshed.glb"), None, &MeshLimits::default()).unwrap();
    let baked = mesh::load(&d.join("baked.glb"), None, &MeshLimits::default()).unwrap();
    for (name, m) in [("remeshed", &remeshed), ("baked", &baked)] {
        let off = [
            m.origin[0] - sc.manifest.origin[0],
            m.origin[1] - sc.manifest.origin[1],
        ];
        assert!(
            m.images.is_empty(),
            "{name}: no atlas for a vertex-colored mesh"
        );
        let (mut outside, mut inside) = (0usize, 0usize);
        let mut worst_vs_inpainted = 0f32;
        let mut sum_vs_truth = 0f64;
        let mut worst_vs_truth = 0f32;
        for p in &m.primitives {
            let cs = p
                .colors
                .as_ref()
                .unwrap_or_else(|| panic!("{name}: COLOR_0 lost"));
            for (v, &c) in p.positions.iter().zip(cs) {
                let (x, y) = (v[0] as f64 + off[0], v[1] as f64 + off[1]);
                if mosaic::sample_mask(&g, &masks, x, y) {
                    inside += 1;
                    let want = mosaic::sample_rgb(&g, &inpainted, x, y).unwrap();
                    let got = srgb8(c);
                    let truth = ground_srgb(v[0], v[1]);
                    for k in 0..3 {
                        worst_vs_inpainted = worst_vs_inpainted.max((got[k] - want[k]).abs());
                        let e = (got[k] - truth[k]).abs();
                        worst_vs_truth = worst_vs_truth.max(e);
                        sum_vs_truth += e as f64;
                    }
                } else {
                    // Outside the mask: the input vertex, bit for bit, with its color.
                    let orig = by_pos
                        .get(&v.map(f32::to_bits))
                        .unwrap_or_else(|| panic!("{name}: vertex {v:?} outside the mask moved"));
                    assert_eq!(
                        c.map(f32::to_bits),
                        orig.map(f32::to_bits),
                        "{name}: color of {v:?} changed outside the mask"
                    );
                    outside += 1;
                }
            }
        }
        let mean_vs_truth = sum_vs_truth / (3 * inside.max(1)) as f64;
        eprintln!(
            "{name}: {outside} vertices outside the mask with identical colors, {inside} inside: \
             |color − inpainted BEV| ≤ {worst_vs_inpainted:.2}/255, |color − true ground| mean \
             {mean_vs_truth:.2}/255, max {worst_vs_truth:.2}/255"
        );
        assert!(outside > 3000, "{name}: {outside} vertices outside");
        assert!(inside > 40, "{name}: {inside} vertices inside the mask");
        assert!(
            worst_vs_inpainted <= 0.6,
            "{name}: vertex colors inside the mask differ from the inpainted color by {worst_vs_inpainted}"
        );
        assert!(
            mean_vs_truth < 4.0 && worst_vs_truth < 12.0,
            "{name}: inpainted vertex colors vs the true ground: mean {mean_vs_truth}, max {worst_vs_truth}"
        );
        if let Some(r) = validate_gltf(&d.join(format!("{name}.glb"))) {
            eprintln!(
                "{name}.glb: glTF validator {} errors, {} warnings",
                r["numErrors"], r["numWarnings"]
            );
            assert_eq!(r["numErrors"], 0, "{name}: {r:#}");
        }
    }
    let baked_ply = mesh::load(
        &d.join("baked-ply").join("baked.glb"),
        None,
        &MeshLimits::default(),
    )
    .unwrap();
    assert!(baked_ply.primitives.iter().all(|p| p.colors.is_some()));
    let json = |f: &Path| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(f).unwrap()).unwrap()
    };
    let rj = json(&d.join("remesh.json"));
    let bj = json(&d.join("baked-ply").join("texture-bake.json"));
    eprintln!(
        "remesh.json: {} vertex colors inpainted; texture-bake on the PLY: {}",
        rj["output"]["vertices_recolored"], bj["vertices_recolored"]
    );
    assert_eq!(rj["output"]["vertex_color_primitives"], 1);
    assert_eq!(rj["output"]["atlas_crops"], 0);
    assert_eq!(bj["vertex_color_primitives"], 1);
    assert!(bj["vertices_recolored"].as_u64().unwrap() > 40);

    // A new render of the result: the red box is gone.
    run_ok(
        stage("bev-render")
            .arg("--mesh")
            .arg(d.join("baked.glb"))
            .arg("--like")
            .arg(d.join("scene"))
            .arg("--out")
            .arg(d.join("after")),
    );
    let after_red = red_pixels(&d.join("after"));
    eprintln!("red pixels: {before_red} before, {after_red} after");
    assert_eq!(after_red, 0, "the box still shows");
}
