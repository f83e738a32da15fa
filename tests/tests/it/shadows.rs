//! Shadows are colour-only (docs/artefacts.md, `deocclude::layers`): on the generated test
//! port, through segment's shadow layer with default flags, the shadow-only pixels keep
//! their heights bit for bit in `inpainted/` and in the final mesh, and their relit colour
//! matches the clean ground.

use crate::common;
use common::*;
use deocclude::layers::{MaskLayers, Role};
use deocclude::manifest::{Scene, StageManifest, keys};
use deocclude::{mosaic, raster};

#[test]
fn shadows_keep_their_heights_and_are_relit() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    prepare(d, 512);
    segment_in(stage("segment"), d);
    inpaint_in(stage("inpaint"), d);
    mesh_stage(
        "remesh",
        d,
        &d.join("input/port.glb"),
        &d.join("remeshed.glb"),
    );
    run_ok(
        stage("bev-render")
            .arg("--mesh")
            .arg(d.join("remeshed.glb"))
            .arg("--like")
            .arg(d.join("scene"))
            .arg("--out")
            .arg(d.join("after")),
    );
    let sc = Scene::open(&d.join("scene")).unwrap();
    let truth = Scene::open(&d.join("truth")).unwrap();
    let after = Scene::open(&d.join("after")).unwrap();
    let mm = StageManifest::open(&d.join("masks"), "masks", Some(&sc.manifest)).unwrap();
    let im = StageManifest::open(&d.join("inpainted"), "inpainted", Some(&sc.manifest)).unwrap();
    let g = sc.manifest.grid;
    let (gw, gh) = g.global_size();
    let (gw, gh) = (gw as usize, gh as usize);
    let n = g.patch_size;
    // Patches in grid order, as mosaic::locate indexes them.
    let mut ps = sc.manifest.patches.clone();
    ps.sort_by_key(|p| (p.row, p.col));
    let tp = |id: &str, s: &Scene| {
        s.manifest
            .patches
            .iter()
            .find(|q| q.id == id)
            .unwrap()
            .clone()
    };
    let mut layers = vec![];
    let (mut src_c, mut out_c, mut clean_c) = (vec![], vec![], vec![]);
    let (mut scene_h, mut after_h) = (vec![], vec![]);
    let mut colour_px_patch = 0usize;
    for p in &ps {
        let l = MaskLayers::read(&mm, &d.join("masks"), &p.id).unwrap();
        let h0 = raster::read_exr(&sc.path(&p.files.height).unwrap()).unwrap();
        let h1 =
            raster::read_exr(&im.file(&d.join("inpainted"), &p.id, keys::HEIGHT).unwrap()).unwrap();
        // Every colour-only pixel of every patch: height bit-identical in inpainted/.
        for y in 0..n {
            for x in 0..n {
                if l.role(x, y) == Role::ColourOnly {
                    colour_px_patch += 1;
                    assert_eq!(
                        h0.get(x, y).to_bits(),
                        h1.get(x, y).to_bits(),
                        "patch {} pixel ({x}, {y}): a shadow-only height changed",
                        p.id
                    );
                }
            }
        }
        layers.push(l);
        src_c.push(raster::read_rgb(&sc.path(&p.files.color).unwrap()).unwrap());
        out_c.push(
            raster::read_rgb(&im.file(&d.join("inpainted"), &p.id, keys::COLOR).unwrap()).unwrap(),
        );
        let t = tp(&p.id, &truth);
        clean_c.push(raster::read_rgb(&truth.path(&t.files.color).unwrap()).unwrap());
        scene_h.push(h0);
        let a = tp(&p.id, &after);
        after_h.push(raster::read_exr(&after.path(&a.files.height).unwrap()).unwrap());
    }
    assert!(
        colour_px_patch > 1000,
        "only {colour_px_patch} shadow-only px"
    );
    // The global mosaic (owner rule) of every layer.
    let at = |gx: usize, gy: usize| mosaic::locate(&g, gx as i64, gy as i64).unwrap();
    let mut role = vec![Role::Keep; gw * gh];
    let (mut src, mut out, mut clean) = (vec![[0u8; 3]; gw * gh], vec![], vec![]);
    out.resize(gw * gh, [0u8; 3]);
    clean.resize(gw * gh, [0u8; 3]);
    for gy in 0..gh {
        for gx in 0..gw {
            let (i, x, y) = at(gx, gy);
            let k = gy * gw + gx;
            role[k] = layers[i].role(x, y);
            src[k] = src_c[i].get_pixel(x, y).0;
            out[k] = out_c[i].get_pixel(x, y).0;
            clean[k] = clean_c[i].get_pixel(x, y).0;
        }
    }
    if let Some(dbg) = std::env::var_os("SHADOW_DEBUG_DIR") {
        // For eyes: input, relit output, clean truth, and the colour-only layer in red.
        let dbg = std::path::Path::new(&dbg);
        let img = |c: &[[u8; 3]]| {
            image::RgbImage::from_fn(gw as u32, gh as u32, |x, y| {
                image::Rgb(c[y as usize * gw + x as usize])
            })
        };
        std::fs::create_dir_all(dbg).unwrap();
        raster::write_png(&dbg.join("src.png"), &img(&src)).unwrap();
        raster::write_png(&dbg.join("out.png"), &img(&out)).unwrap();
        raster::write_png(&dbg.join("clean.png"), &img(&clean)).unwrap();
        let lay: Vec<[u8; 3]> = (0..gw * gh)
            .map(|k| match role[k] {
                Role::ColourOnly => [255, 0, 0],
                Role::Geometry => [0, 0, 255],
                _ => src[k],
            })
            .collect();
        raster::write_png(&dbg.join("roles.png"), &img(&lay)).unwrap();
    }
    let sel: Vec<bool> = role.iter().map(|&r| r == Role::ColourOnly).collect();
    let count = sel.iter().filter(|&&b| b).count();
    let before = inpaint::metrics::psnr_in(&src, &clean, &sel);
    let psnr = inpaint::metrics::psnr_in(&out, &clean, &sel);
    let tex = inpaint::metrics::texture_ratio(gw, gh, &out, &clean, &sel);
    // The final mesh rendered again: a colour-only pixel keeps its height unless a triangle
    // covering it has a corner in the geometry part (it spans both): such pixels lie within
    // one mesh edge of a geometry pixel. Distance in pixels to the geometry part:
    let geo: Vec<bool> = role.iter().map(|&r| r == Role::Geometry).collect();
    let dist = chebyshev_distance(gw, gh, &geo);
    let (mut same, mut near_changed, mut far_changed) = (0usize, 0usize, 0usize);
    let mut far_max = 0.0f32;
    for k in 0..gw * gh {
        if !sel[k] {
            continue;
        }
        let (i, x, y) = at(k % gw, k / gw);
        let (a, b) = (scene_h[i].get(x, y), after_h[i].get(x, y));
        if a.to_bits() == b.to_bits() {
            same += 1;
        } else if dist[k] as f64 * g.gsd <= 1.0 {
            near_changed += 1;
        } else {
            far_changed += 1;
            far_max = far_max.max((a - b).abs());
        }
    }
    eprintln!(
        "shadow-only: {count} px; colour PSNR {before:.2} → {psnr:.2} dB, texture ratio {tex:.3}; \
         final mesh: {same} heights identical, {near_changed} changed within 1 m of a footprint, \
         {far_changed} farther (max {far_max:.4} m)"
    );
    assert!(psnr >= 22.0, "shadow-only PSNR {psnr:.2} dB");
    assert!((0.8..=1.25).contains(&tex), "texture ratio {tex:.3}");
    assert_eq!(
        far_changed, 0,
        "shadow-only heights changed in the final mesh away from any footprint"
    );
}

/// Chebyshev distance (px) of every pixel to the nearest `set` pixel (two passes).
fn chebyshev_distance(w: usize, h: usize, set: &[bool]) -> Vec<u32> {
    let inf = u32::MAX / 2;
    let mut d: Vec<u32> = set.iter().map(|&b| if b { 0 } else { inf }).collect();
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let mut v = d[i];
            if x > 0 {
                v = v.min(d[i - 1] + 1);
            }
            if y > 0 {
                v = v.min(d[i - w] + 1);
                if x > 0 {
                    v = v.min(d[i - w - 1] + 1);
                }
                if x + 1 < w {
                    v = v.min(d[i - w + 1] + 1);
                }
            }
            d[i] = v;
        }
    }
    for y in (0..h).rev() {
        for x in (0..w).rev() {
            let i = y * w + x;
            let mut v = d[i];
            if x + 1 < w {
                v = v.min(d[i + 1] + 1);
            }
            if y + 1 < h {
                v = v.min(d[i + w] + 1);
                if x + 1 < w {
                    v = v.min(d[i + w + 1] + 1);
                }
                if x > 0 {
                    v = v.min(d[i + w - 1] + 1);
                }
            }
            d[i] = v;
        }
    }
    d
}
