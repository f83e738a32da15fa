//! The generated port scene (deocclude-tests), rendered by bev-render: the height
//! backend against the truth occluders, grow-to-ground against the clean surface, and the
//! shadow layer against the truth cast shadows.

use crate::common;

use bev_render::RenderOptions;
use common::{ShadowFigures, args, gray_bits};
use deocclude::fsx;
use deocclude::manifest::{Scene, SourceInfo};
use deocclude::mesh::{self, MeshLimits};
use deocclude::raster;
use deocclude_tests::port::{self, PortParams, Preset, truth};
use std::path::Path;

const GSD: f64 = 0.1;

fn src(p: &Path) -> SourceInfo {
    SourceInfo {
        path: p.display().to_string(),
        sha256: fsx::sha256_file(p).unwrap(),
        format: "glb".into(),
        up_axis: "y".into(),
    }
}

/// Global pixel → `(patch, local index)` of its owner, for every owner pixel of a patch.
fn owned(scene: &Scene, pi: usize) -> Vec<usize> {
    let g = scene.manifest.grid;
    let p = &scene.manifest.patches[pi];
    let (ox, oy) = g.patch_origin_px(p.row, p.col);
    let s = g.patch_size as usize;
    (0..s * s)
        .filter(|&k| {
            deocclude::mosaic::locate(
                &g,
                (ox as usize + k % s) as i64,
                (oy as usize + k / s) as i64,
            )
            .is_some_and(|o| o.0 == pi)
        })
        .collect()
}

fn harmonic_fill(h: &mut [f64], w: usize, mask: &[bool]) {
    let idx: Vec<usize> = (0..h.len()).filter(|&i| mask[i]).collect();
    let hh = h.len() / w;
    for _ in 0..3000 {
        let mut change: f64 = 0.0;
        for &i in &idx {
            let (x, y) = (i % w, i / w);
            let (mut s, mut n) = (0.0, 0.0);
            for (dx, dy) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
                let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                if nx >= 0 && ny >= 0 && (nx as usize) < w && (ny as usize) < hh {
                    s += h[ny as usize * w + nx as usize];
                    n += 1.0;
                }
            }
            let v = h[i] + 1.85 * (s / n - h[i]);
            change = change.max((v - h[i]).abs());
            h[i] = v;
        }
        if change < 1e-6 {
            break;
        }
    }
}

#[test]
fn port_scene_height_backend_grow_and_shadows() {
    let dir = tempfile::tempdir().unwrap();
    let ps = port::generate(&PortParams::preset(Preset::Test, 3)).unwrap();
    let glb = dir.path().join("port.glb");
    mesh::glb::write(&glb, &ps.mesh).unwrap();
    let clean_glb = dir.path().join("port-clean.glb");
    mesh::glb::write(&clean_glb, &ps.clean_mesh).unwrap();
    let opts = RenderOptions {
        gsd: Some(GSD),
        patch_size: 256,
        overlap: 0.5,
        bounds: None,
        quiet: true,
    };
    let sc = dir.path().join("scene");
    let occluded = mesh::load(&glb, None, &MeshLimits::default()).unwrap();
    bev_render::render_scene(&occluded, src(&glb), &opts, &sc).unwrap();
    let clean_sc = dir.path().join("clean");
    let clean = mesh::load(&clean_glb, None, &MeshLimits::default()).unwrap();
    bev_render::render_scene(&clean, src(&clean_glb), &opts, &clean_sc).unwrap();
    let scene = Scene::open(&sc).unwrap();
    let clean_scene = Scene::open(&clean_sc).unwrap();
    let n = scene.manifest.patches.len();
    let truths: Vec<_> = (0..n)
        .map(|i| truth::patch_masks(&ps.model, &scene, i))
        .collect();
    let owners: Vec<Vec<usize>> = (0..n).map(|i| owned(&scene, i)).collect();
    let kinds: Vec<&str> = ps.model.occluders.iter().map(|o| o.kind.as_str()).collect();
    eprintln!("port: {} patches, occluders {kinds:?}", n);

    // 1. Footprints of the height backend alone, with the default 50 m ground window: twice
    // the 25.6 m patch, wider than the 28.5 m quay strip (the quay must still be ground).
    let out = dir.path().join("raw");
    let s = segment::run_args(&args(
        &sc,
        &out,
        &["--no-grow", "--no-shadow", "--dilate", "1"],
    ))
    .unwrap();
    let (mut inter, mut uni) = (0usize, 0usize);
    for pi in 0..n {
        let p = &scene.manifest.patches[pi];
        let got = gray_bits(&raster::read_gray8(&out.join(format!("{}.png", p.id))).unwrap());
        let occ = gray_bits(&truths[pi].0);
        for &k in &owners[pi] {
            inter += (got[k] && occ[k]) as usize;
            uni += (got[k] || occ[k]) as usize;
        }
        // No detection on bare quay or water: every instance lies mostly on an occluder.
        let det: Vec<serde_json::Value> =
            fsx::read_json(&out.join(format!("detections/{}.json", p.id))).unwrap();
        let inst = raster::read_gray16(&out.join(format!("instances/{}.png", p.id))).unwrap();
        // Kept objects (buildings, trees, terrain) are listed but never masked.
        for d in det.into_iter().filter(|d| d["decision"] != "keep") {
            let id = d["id"].as_u64().unwrap() as u16;
            let (mut on, mut all) = (0, 0);
            for (k, px) in inst.as_raw().iter().enumerate() {
                if *px == id {
                    all += 1;
                    on += occ[k] as usize;
                }
            }
            assert!(
                on * 2 > all,
                "patch {}: detection {d} is not on an occluder ({on}/{all})",
                p.id
            );
        }
    }
    let iou = inter as f64 / uni as f64;
    eprintln!(
        "height backend: {} objects for {} occluders, footprint IoU {iou:.3}",
        s.objects,
        ps.model.occluders.len()
    );
    assert!(iou >= 0.85, "IoU {iou}");

    // 2. Grown masks: border on the clean ground, harmonic fill close to it.
    let out = dir.path().join("grown");
    segment::run_args(&args(&sc, &out, &["--no-shadow"])).unwrap();
    let (mut worst, mut se, mut cnt) = (f64::MIN, 0.0, 0usize);
    for pi in 0..n {
        let p = &scene.manifest.patches[pi];
        let mask = gray_bits(&raster::read_gray8(&out.join(format!("{}.png", p.id))).unwrap());
        let hm = raster::read_exr(&scene.path(&p.files.height).unwrap()).unwrap();
        let cl = raster::read_exr(
            &clean_scene
                .path(&clean_scene.manifest.patches[pi].files.height)
                .unwrap(),
        )
        .unwrap();
        let occ = gray_bits(&truths[pi].0);
        let w = hm.width as i64;
        for &k in &owners[pi] {
            let (x, y) = (k as i64 % w, k as i64 / w);
            if mask[k] {
                continue;
            }
            let border = [(-1, 0), (1, 0), (0, -1), (0, 1)].iter().any(|(dx, dy)| {
                let (nx, ny) = (x + dx, y + dy);
                (0..w).contains(&nx) && (0..w).contains(&ny) && mask[(ny * w + nx) as usize]
            });
            if border {
                let e = (hm.data[k] - cl.data[k]) as f64;
                if e > 0.05 {
                    eprintln!(
                        "  border pixel {} ({x}, {y}) {e:.3} m above clean; height {} ground {}",
                        p.id, hm.data[k], cl.data[k]
                    );
                }
                worst = worst.max(e);
            }
        }
        let mut h: Vec<f64> = hm.data.iter().map(|&v| v as f64).collect();
        harmonic_fill(&mut h, w as usize, &mask);
        for &k in &owners[pi] {
            if occ[k] {
                se += (h[k] - cl.data[k] as f64).powi(2);
                cnt += 1;
            }
        }
    }
    let rmse = (se / cnt as f64).sqrt();
    eprintln!(
        "grown masks: worst border pixel {worst:.3} m above the clean surface, harmonic fill RMSE {rmse:.4} m in the footprints"
    );
    assert!(worst <= 0.05, "border {worst}");
    assert!(rmse <= 0.05, "RMSE {rmse}");

    // 3. Shadows: sun azimuth, coverage and false area of the shadow layer.
    let out = dir.path().join("shadow");
    let s = segment::run_args(&args(&sc, &out, &[])).unwrap();
    let sun = s.sun.expect("sun estimated");
    let truth_sun = ps.model.sun();
    let d = (sun.azimuth_deg - truth_sun.azimuth_deg + 540.0) % 360.0 - 180.0;
    let rim = segment::dilate_radius("0.3m", scene.manifest.grid.gsd).unwrap();
    let mut f = ShadowFigures::default();
    for pi in 0..n {
        let p = &scene.manifest.patches[pi];
        let got =
            gray_bits(&raster::read_gray8(&out.join(format!("shadow/{}.png", p.id))).unwrap());
        let mask = gray_bits(&raster::read_gray8(&out.join(format!("{}.png", p.id))).unwrap());
        let occ = gray_bits(&truths[pi].0);
        let sh = gray_bits(&truths[pi].1);
        if let Some(dbg) = std::env::var_os("SEGMENT_DEBUG_DIR") {
            let mut img = raster::read_rgb(&scene.path(&p.files.color).unwrap()).unwrap();
            for (k, px) in img.pixels_mut().enumerate() {
                match (sh[k], got[k]) {
                    (true, true) => px.0 = [0, 255, 0],
                    (true, false) => px.0 = [255, 0, 0],
                    (false, true) => px.0 = [0, 0, 255],
                    _ => {}
                }
            }
            raster::write_png(&Path::new(&dbg).join(format!("{}.png", p.id)), &img).unwrap();
        }
        let w = scene.manifest.grid.patch_size as usize;
        f.add(owners[pi].iter().copied(), w, rim, &got, &mask, &occ, &sh);
    }
    eprintln!(
        "shadows: sun az {:.1}° el {:.1}° (truth {:.1}°, {:.1}°: azimuth error {d:.1}°), {f}",
        sun.azimuth_deg, sun.elevation_deg, truth_sun.azimuth_deg, truth_sun.elevation_deg
    );
    // Measured 0.0° with the shadow-matching estimate (1.7° with the darkness pull).
    assert!(d.abs() <= 3.0, "azimuth error {d}");
    // 0.807 before the search stepped over shadowed painted lines (0.878 with it).
    f.check(0.9, 0.9);
}
