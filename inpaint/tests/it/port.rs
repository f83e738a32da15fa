//! The quality pair on the generated port scene: `port.glb` rendered by bev-render, masks
//! = the generator's true occluder footprints dilated, truth = the render of
//! `port-clean.glb` with identical flags. Inside the mask: height RMSE against the clean
//! ground, colour PSNR no more than 1 dB below OpenCV Telea's and texture ratio 0.7-1.4.

use crate::common;

use deocclude::fsx;
use deocclude::manifest::{
    MANIFEST_FILE, Scene, SourceInfo, StageManifest, StagePatch, ToolInfo, keys,
};
use deocclude::mesh::{self, MeshLimits};
use deocclude::{mosaic, raster};
use deocclude_tests::port::{self, PortParams, Preset};
use image::{GrayImage, Luma};
use inpaint::metrics;
use std::path::Path;

fn source_for(path: &Path) -> SourceInfo {
    SourceInfo {
        path: path.file_name().unwrap().to_string_lossy().into_owned(),
        sha256: fsx::sha256_file(path).unwrap(),
        format: "glb".into(),
        up_axis: "y".into(),
    }
}

fn dilate(m: &GrayImage, r: i64) -> GrayImage {
    let (w, h) = (m.width() as i64, m.height() as i64);
    GrayImage::from_fn(m.width(), m.height(), |x, y| {
        for dy in -r..=r {
            for dx in -r..=r {
                let (xx, yy) = (x as i64 + dx, y as i64 + dy);
                if xx >= 0
                    && yy >= 0
                    && xx < w
                    && yy < h
                    && m.get_pixel(xx as u32, yy as u32).0[0] > 0
                {
                    return Luma([255]);
                }
            }
        }
        Luma([0])
    })
}

/// Global mosaic of one colour layer through the owner rule.
fn rgb_mosaic(sc: &Scene, imgs: &[image::RgbImage]) -> (usize, usize, Vec<[u8; 3]>) {
    let g = &sc.manifest.grid;
    let (w, h) = g.global_size();
    let (w, h) = (w as usize, h as usize);
    let v = (0..w * h)
        .map(|p| {
            let (i, x, y) = mosaic::locate(g, (p % w) as i64, (p / w) as i64).unwrap();
            imgs[i].get_pixel(x, y).0
        })
        .collect();
    (w, h, v)
}

#[test]
fn port_scene_quality_pair() {
    let dir = tempfile::tempdir().unwrap();
    let params = PortParams::preset(Preset::Test, 7);
    let port = port::generate(&params).unwrap();
    let mesh_path = dir.path().join("port.glb");
    let clean_path = dir.path().join("port-clean.glb");
    mesh::glb::write(&mesh_path, &port.mesh).unwrap();
    mesh::glb::write(&clean_path, &port.clean_mesh).unwrap();
    let (scene, truth) = (dir.path().join("scene"), dir.path().join("truth"));
    let opts = |bounds| bev_render::RenderOptions {
        gsd: Some(0.1),
        patch_size: 256,
        overlap: 0.5,
        bounds,
        quiet: true,
    };
    let m = mesh::load(&mesh_path, None, &MeshLimits::default()).unwrap();
    bev_render::render_scene(&m, source_for(&mesh_path), &opts(None), &scene).unwrap();
    let sc = Scene::open(&scene).unwrap();
    let c = mesh::load(&clean_path, None, &MeshLimits::default()).unwrap();
    bev_render::render_scene(
        &c,
        source_for(&clean_path),
        &opts(Some(sc.manifest.bounds)),
        &truth,
    )
    .unwrap();
    let tr = Scene::open(&truth).unwrap();
    let masks = dir.path().join("masks");
    let mut mm = StageManifest::new("masks", ToolInfo::new("inpaint-tests", "0"));
    for (i, p) in sc.manifest.patches.iter().enumerate() {
        let (occ, _) = port::truth::patch_masks(&port.model, &sc, i);
        let rel = format!("mask/{}.png", p.id);
        raster::write_png(&masks.join(&rel), &dilate(&occ, 5)).unwrap();
        mm.patches.push(StagePatch {
            id: p.id.clone(),
            files: [(keys::MASK.to_string(), rel)].into(),
        });
    }
    fsx::write_json_atomic(&masks.join(MANIFEST_FILE), &mm).unwrap();
    let out = dir.path().join("inpainted");
    let (ok, err) = common::inpaint(&[
        "--scene",
        scene.to_str().unwrap(),
        "--masks",
        masks.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--truth",
        truth.to_str().unwrap(),
        "--guide-height",
        "--nan-border",
        "ignore",
    ]);
    assert!(ok, "{err}");
    eprintln!("{err}");
    let mj: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap();
    let mean = &mj["mean"];
    let rmse = mean["height_rmse_m"].as_f64().unwrap();
    assert!(rmse < 0.15, "height RMSE {rmse} m");

    // Colour on the global mosaic: ours vs Telea, against the clean render.
    let load = |s: &Scene, dirp: Option<&Path>| -> Vec<image::RgbImage> {
        s.manifest
            .patches
            .iter()
            .map(|p| match dirp {
                Some(d) => raster::read_rgb(&d.join(format!("color/{}.png", p.id))).unwrap(),
                None => raster::read_rgb(&s.path(&p.files.color).unwrap()).unwrap(),
            })
            .collect()
    };
    let (w, h, src) = rgb_mosaic(&sc, &load(&sc, None));
    let (_, _, ours) = rgb_mosaic(&sc, &load(&sc, Some(&out)));
    let (_, _, clean) = rgb_mosaic(&sc, &load(&tr, None));
    let g = &sc.manifest.grid;
    let mimgs: Vec<GrayImage> = sc
        .manifest
        .patches
        .iter()
        .map(|p| raster::read_gray8(&masks.join(format!("mask/{}.png", p.id))).unwrap())
        .collect();
    let mask: Vec<bool> = (0..w * h)
        .map(|p| {
            let (i, x, y) = mosaic::locate(g, (p % w) as i64, (p / w) as i64).unwrap();
            mimgs[i].get_pixel(x, y).0[0] >= 128
        })
        .collect();
    let psnr = metrics::psnr_in(&ours, &clean, &mask);
    let tex = metrics::texture_ratio(w, h, &ours, &clean, &mask);
    eprintln!(
        "port scene: height RMSE {rmse:.5} m, PSNR {psnr:.2} dB, texture ratio {tex:.2}, {} masked px",
        mask.iter().filter(|&&b| b).count()
    );
    let texture_ok = (0.7..=1.4).contains(&tex);
    if common::python_has("cv2") {
        let d = tempfile::tempdir().unwrap();
        let (ip, mp, op) = (d.path().join("i"), d.path().join("m"), d.path().join("o"));
        std::fs::write(&ip, src.iter().flatten().copied().collect::<Vec<u8>>()).unwrap();
        std::fs::write(&mp, mask.iter().map(|&b| b as u8).collect::<Vec<u8>>()).unwrap();
        let st = std::process::Command::new(common::python())
            .arg(common::repo_root().join("bench/peer_inpaint.py"))
            .args(["telea", &w.to_string(), &h.to_string()])
            .args([&ip, &mp, &op])
            .status()
            .unwrap();
        assert!(st.success());
        let t: Vec<[u8; 3]> = std::fs::read(&op)
            .unwrap()
            .chunks(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect();
        let tp = metrics::psnr_in(&t, &clean, &mask);
        let tt = metrics::texture_ratio(w, h, &t, &clean, &mask);
        eprintln!("  OpenCV Telea: PSNR {tp:.2} dB, texture ratio {tt:.2}");
        assert!(psnr >= tp - 1.0, "PSNR {psnr:.2} dB vs Telea {tp:.2} dB");
    } else {
        deocclude::testkit::skip_current(&format!(
            "{} cannot import cv2 (opencv-python-headless), the Telea peer",
            common::python()
        ));
    }
    assert!(texture_ok, "texture ratio {tex:.2}");
}
