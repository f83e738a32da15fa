//! Sharded equals whole (issue 17): a generated port cut into 4 regions with the halo of
//! `docs/scale.md`, each region run through the five stages on its own, gives in its core
//! the heights, masks and colours of one run over the whole map, and the regions' meshes
//! assembled (`texture-bake --assemble`) give the whole run's mesh.

use crate::common::*;
use deocclude::grid::Grid;
use deocclude::manifest::{Scene, StageManifest};
use deocclude::mesh::{Mesh, MeshLimits};
use deocclude::mosaic;
use deocclude::regions::Plan;
use std::path::Path;

/// A stage's rasters folded into owner-rule mosaics over a scene's whole lattice.
struct Mosaic {
    grid: Grid,
    w: usize,
    scene_rgb: Vec<[u8; 3]>,
    scene_h: Vec<f32>,
    mask: Vec<bool>,
    shadow: Vec<bool>,
    rgb: Vec<[u8; 3]>,
    h: Vec<f32>,
}

fn load(d: &Path) -> Mosaic {
    let scene = Scene::open(&d.join("scene")).unwrap();
    let sm = &scene.manifest;
    let masks = StageManifest::open(&d.join("masks"), "masks", Some(sm)).unwrap();
    let inp = StageManifest::open(&d.join("inpainted"), "inpainted", Some(sm)).unwrap();
    let g = sm.grid;
    let (w, h) = g.global_size();
    let (w, h) = (w as usize, h as usize);
    let mut m = Mosaic {
        grid: g,
        w,
        scene_rgb: vec![[0; 3]; w * h],
        scene_h: vec![f32::NAN; w * h],
        mask: vec![false; w * h],
        shadow: vec![false; w * h],
        rgb: vec![[0; 3]; w * h],
        h: vec![f32::NAN; w * h],
    };
    for p in &sm.patches {
        let rd =
            |dir: &str, m: &StageManifest, key: &str| m.file(&d.join(dir), &p.id, key).unwrap();
        let s_rgb = deocclude::raster::read_rgb(&scene.path(&p.files.color).unwrap()).unwrap();
        let s_h = deocclude::raster::read_exr(&scene.path(&p.files.height).unwrap()).unwrap();
        let mask = deocclude::raster::read_gray8(&rd("masks", &masks, "mask")).unwrap();
        let shadow = masks
            .patch(&p.id)
            .unwrap()
            .files
            .get("shadow")
            .map(|_| deocclude::raster::read_gray8(&rd("masks", &masks, "shadow")).unwrap());
        let i_rgb = deocclude::raster::read_rgb(&rd("inpainted", &inp, "color")).unwrap();
        let i_h = deocclude::raster::read_exr(&rd("inpainted", &inp, "height")).unwrap();
        let (c0, c1, r0, r1) = mosaic::owned_rect(&g, p.row, p.col);
        let (ox, oy) = g.patch_origin_px(p.row, p.col);
        for gr in r0..r1 {
            for gc in c0..c1 {
                let (x, y) = ((gc - ox) as u32, (gr - oy) as u32);
                let i = gr as usize * w + gc as usize;
                m.scene_rgb[i] = s_rgb.get_pixel(x, y).0;
                m.scene_h[i] = s_h.get(x, y);
                m.mask[i] = mask.get_pixel(x, y).0[0] >= 128;
                m.shadow[i] = shadow
                    .as_ref()
                    .is_some_and(|s| s.get_pixel(x, y).0[0] >= 128);
                m.rgb[i] = i_rgb.get_pixel(x, y).0;
                m.h[i] = i_h.get(x, y);
            }
        }
    }
    m
}

/// Largest side (metres) of an 8-connected component of the mask, along x and along y.
fn largest_component_m(m: &Mosaic) -> (f64, f64) {
    let h = m.mask.len() / m.w;
    let mut seen = vec![false; m.mask.len()];
    let (mut bx, mut by) = (0usize, 0usize);
    for start in 0..m.mask.len() {
        if !m.mask[start] || seen[start] {
            continue;
        }
        seen[start] = true;
        let mut stack = vec![start];
        let (mut x0, mut x1, mut y0, mut y1) = (usize::MAX, 0, usize::MAX, 0);
        while let Some(i) = stack.pop() {
            let (x, y) = (i % m.w, i / m.w);
            (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                    if nx < 0 || ny < 0 || nx >= m.w as i64 || ny >= h as i64 {
                        continue;
                    }
                    let j = ny as usize * m.w + nx as usize;
                    if m.mask[j] && !seen[j] {
                        seen[j] = true;
                        stack.push(j);
                    }
                }
            }
        }
        bx = bx.max(x1 - x0 + 1);
        by = by.max(y1 - y0 + 1);
    }
    (bx as f64 * m.grid.gsd, by as f64 * m.grid.gsd)
}

/// The grid flags of every render: the whole map, the plan and each region.
const SCENE: [&str; 4] = ["--patch-size", "256", "--gsd", "0.1"];

/// segment and inpaint on `d/scene`, with the map-wide parameters when given (`--sun`,
/// `--relight-prior`), else estimating them.
fn segment_inpaint(d: &Path, mapwide: Option<(&str, &str)>) {
    let mut seg = stage("segment");
    seg.arg("--scene")
        .arg(d.join("scene"))
        .arg("--out")
        .arg(d.join("masks"));
    let mut inp = stage("inpaint");
    if let Some((sun, prior)) = mapwide {
        seg.args(["--sun", sun]);
        inp.args(["--relight-prior", prior]);
    }
    run_ok(&mut seg);
    inpaint_in(inp, d);
}

/// remesh and texture-bake on `d`'s rasters: `d/remeshed.glb`, `d/baked.glb`.
fn remesh_bake(d: &Path, mesh: &Path) {
    mesh_stage("remesh", d, mesh, &d.join("remeshed.glb"));
    mesh_stage(
        "texture-bake",
        d,
        &d.join("remeshed.glb"),
        &d.join("baked.glb"),
    );
}

fn load_glb(p: &Path) -> Mesh {
    deocclude::mesh::load(p, None, &MeshLimits::default()).unwrap()
}

/// A mesh's triangles keyed by their corners' XY bits (rotated to start at the smallest,
/// so the winding is kept), each with its corners' heights: the merge moves vertices onto
/// other vertices and elevation replacement changes only heights, so XY identifies a
/// triangle of the whole run's output in the assembled one.
fn triangles_by_xy(m: &Mesh) -> std::collections::HashMap<[u32; 6], Vec<[f32; 3]>> {
    let mut out: std::collections::HashMap<[u32; 6], Vec<[f32; 3]>> = Default::default();
    for p in &m.primitives {
        for t in &p.indices {
            let c = t.map(|v| p.positions[v as usize]);
            let xy = c.map(|q| (q[0].to_bits(), q[1].to_bits()));
            let k = (0..3).min_by_key(|&k| xy[k]).unwrap();
            let r = [k, (k + 1) % 3, (k + 2) % 3];
            let key = [
                xy[r[0]].0, xy[r[0]].1, xy[r[1]].0, xy[r[1]].1, xy[r[2]].0, xy[r[2]].1,
            ];
            out.entry(key)
                .or_default()
                .push([c[r[0]][2], c[r[1]][2], c[r[2]][2]]);
        }
    }
    for v in out.values_mut() {
        v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    }
    out
}

#[test]
fn sharded_regions_equal_the_whole_run() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    // 60 × 120 m at 0.1 m/px in 25.6 m patches, cut into 4 × 1 regions. Along the shore
    // (x) rows of parked cars joined by their shadows make masked areas ~55 m long, so the
    // halo spans this map's width; across it (y) they are ~22 m deep, so the halo leaves
    // part of the map out of every region. A quarter of the pixels of the default 0.05 m.
    run_ok(
        stage("gen-scene")
            .args(["--preset", "test", "--size", "60x120", "--out"])
            .arg(t.join("input")),
    );
    let mesh = t.join("input/port.glb");
    let whole = t.join("whole");
    run_ok(
        stage("bev-render")
            .arg("--mesh")
            .arg(&mesh)
            .arg("--out")
            .arg(whole.join("scene"))
            .args(SCENE),
    );
    // The sun and the shadow relighting's prior are one per map: estimated once (here by
    // the whole run) and given to every region, as workflow/Snakefile does with its probe
    // region's.
    segment_inpaint(&whole, None);
    remesh_bake(&whole, &mesh);
    let summary = |f: &str| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(whole.join(f)).unwrap()).unwrap()
    };
    let mm = summary("masks/manifest.json");
    let sun = format!(
        "{:?},{:?}",
        num(&mm, "summary.sun.azimuth_deg"),
        num(&mm, "summary.sun.elevation_deg")
    );
    let im = summary("inpainted/manifest.json");
    let prior = im["summary"]["relight_prior"]
        .as_array()
        .expect("the whole run estimated a relight prior")
        .iter()
        .map(|v| format!("{:?}", v.as_f64().unwrap() as f32))
        .collect::<Vec<_>>()
        .join(",");
    let w = load(&whole);
    let (lx, ly) = largest_component_m(&w);
    eprintln!("largest mask component {lx:.2} × {ly:.2} m");

    let plan_dir = t.join("plan");
    run_ok(
        stage("bev-render")
            .arg("--mesh")
            .arg(&mesh)
            .arg("--out")
            .arg(&plan_dir)
            .args(SCENE)
            .args(["--regions", "4x1"])
            .args(["--largest-component", &format!("{lx},{ly}")]),
    );
    let plan: Plan = deocclude::fsx::read_json(&plan_dir.join("regions.json")).unwrap();
    assert_eq!(plan.grid, w.grid, "the plan's grid is the whole run's");
    assert_eq!(plan.regions.len(), 4);

    let g = w.grid;
    let (mut max_dh, mut max_dh_scene) = (0f32, 0f32);
    let (mut mask_diff, mut shadow_diff, mut scene_rgb_diff) = (0usize, 0usize, 0usize);
    let (mut rgb_diff, mut masked_core) = (0usize, 0usize);
    let mut crossing = 0usize;
    for r in &plan.regions {
        let d = t.join(&r.id);
        run_ok(
            stage("bev-render")
                .arg("--mesh")
                .arg(&mesh)
                .arg("--out")
                .arg(d.join("scene"))
                .args(SCENE)
                .args(["--overlap", "0.5"])
                .args(["--bounds", &r.bounds.to_arg(), "--core", &r.core.to_arg()]),
        );
        segment_inpaint(&d, Some((&sun, &prior)));
        remesh_bake(&d, &mesh);
        let m = load(&d);
        let sc = Scene::open(&d.join("scene")).unwrap();
        assert_eq!(
            sc.manifest.core,
            Some(r.core),
            "{}: core in the manifest",
            r.id
        );
        let (dc, dr) = g.patch_origin_px(r.rows.start, r.cols.start);
        let [c0, r0, c1, r1] = r.core_px;
        for gr in r0..r1 {
            for gc in c0..c1 {
                let i = gr as usize * w.w + gc as usize;
                let j = (gr - dr) as usize * m.w + (gc - dc) as usize;
                let dh = |a: f32, b: f32| {
                    if a.is_nan() && b.is_nan() {
                        0.0
                    } else if a.is_nan() || b.is_nan() {
                        f32::INFINITY
                    } else {
                        (a - b).abs()
                    }
                };
                max_dh_scene = max_dh_scene.max(dh(w.scene_h[i], m.scene_h[j]));
                max_dh = max_dh.max(dh(w.h[i], m.h[j]));
                scene_rgb_diff += (w.scene_rgb[i] != m.scene_rgb[j]) as usize;
                mask_diff += (w.mask[i] != m.mask[j]) as usize;
                shadow_diff += (w.shadow[i] != m.shadow[j]) as usize;
                rgb_diff += (w.rgb[i] != m.rgb[j]) as usize;
                masked_core += w.mask[i] as usize;
                // A masked pixel on the core's west or north edge whose neighbour across
                // the edge is masked: an object crossing into another region's core.
                if w.mask[i]
                    && ((gc == c0 && gc > 0 && w.mask[i - 1])
                        || (gr == r0 && gr > 0 && w.mask[i - w.w]))
                {
                    crossing += 1;
                }
            }
        }
    }
    eprintln!(
        "sharded vs whole over every core: scene height {max_dh_scene} m, scene colour \
         {scene_rgb_diff} px, mask {mask_diff} px, shadow {shadow_diff} px, inpainted height \
         {max_dh} m, inpainted colour {rgb_diff} px of {masked_core} masked; {crossing} masked \
         px on core edges"
    );

    // The regions' meshes assembled against the whole run's.
    let assembled = t.join("assembled.glb");
    run_ok(
        stage("texture-bake")
            .arg("--mesh")
            .arg(&mesh)
            .arg("--out")
            .arg(&assembled)
            .arg("--assemble")
            .args(plan.regions.iter().map(|r| t.join(&r.id))),
    );
    let (a, wm, input) = (
        load_glb(&assembled),
        load_glb(&whole.join("baked.glb")),
        load_glb(&mesh),
    );
    let (ta, tw) = (triangles_by_xy(&a), triangles_by_xy(&wm));
    let (mut tri_missing, mut max_dz) = (0usize, 0f32);
    for (k, zw) in &tw {
        match ta.get(k) {
            Some(za) if za.len() == zw.len() => {
                for (p, q) in za.iter().zip(zw) {
                    for c in 0..3 {
                        max_dz = max_dz.max((p[c] - q[c]).abs());
                    }
                }
            }
            Some(za) => tri_missing += za.len().abs_diff(zw.len()),
            None => tri_missing += zw.len(),
        }
    }
    assert_eq!(a.images.len(), wm.images.len());
    let (mut texel_diff, mut texel_changed) = (0usize, 0usize);
    for ((ia, iw), ii) in a.images.iter().zip(&wm.images).zip(&input.images) {
        for ((pa, pw), pi) in ia
            .image
            .pixels()
            .zip(iw.image.pixels())
            .zip(ii.image.pixels())
        {
            texel_diff += (pa != pw) as usize;
            texel_changed += (pw != pi) as usize;
        }
    }
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(t.join("assemble.json")).unwrap()).unwrap();
    eprintln!(
        "assembled vs whole: {} vs {} triangles, {tri_missing} whole-run triangles missing, \
         heights {max_dz} m, {texel_diff} texels differ of {texel_changed} the whole run \
         changed ({} seam texels counted by the assembly)",
        a.triangle_count(),
        wm.triangle_count(),
        report["seam_texels"]
    );

    // Three of the four regions leave part of the map out (their halo is cut; the third
    // region's halo reaches both ends), so the test checks that the halo is enough, not
    // only that identical inputs give identical outputs.
    let cut = plan
        .regions
        .iter()
        .filter(|r| r.rows.end - r.rows.start < w.grid.rows)
        .count();
    assert!(cut >= 3, "{cut} regions cut: {plan:?}");
    assert!(
        crossing > 100,
        "objects should cross region edges: {crossing} px"
    );
    assert_eq!(max_dh_scene, 0.0, "bev-render heights");
    assert_eq!(scene_rgb_diff, 0, "bev-render colours");
    assert_eq!(mask_diff, 0, "masks identical");
    assert_eq!(shadow_diff, 0, "shadow layers identical");
    assert!(max_dh <= 0.001, "inpainted heights within 1 mm: {max_dh} m");
    assert_eq!(
        rgb_diff, 0,
        "inpainted colours identical: {rgb_diff} seam pixels"
    );
    assert!(
        texel_changed > 10_000,
        "the bake changed {texel_changed} texels"
    );
    assert_eq!(a.triangle_count(), wm.triangle_count(), "triangle count");
    assert_eq!(
        tri_missing, 0,
        "every whole-run triangle in the assembled mesh"
    );
    assert!(max_dz <= 0.001, "assembled heights within 1 mm: {max_dz} m");
    // Seam texels: a texture chart that spans a core edge is baked by two regions, each
    // with only its own triangles, so the texels along the edge and the gutters there can
    // differ; the assembly counts the texels two regions changed differently, and those
    // bound what differs from the whole run (2,723 of 1.32 M, 0.2 %, on 2026-12-22).
    let seams = report["seam_texels"].as_u64().unwrap() as usize;
    assert!(
        texel_diff <= seams && texel_diff * 200 <= texel_changed,
        "assembled texels: {texel_diff} differ from the whole run's, {seams} seam texels \
         counted, {texel_changed} changed"
    );
}
