//! Colour-only (shadow-layer) pixels through the binary: their heights are written
//! unchanged, they are relit, the streamed and the whole-mosaic paths agree byte for byte,
//! and a shadow layer that disagrees with its mask is a one-line error with nothing written.

use crate::common;

use common::{Synthetic, inpaint};
use deocclude::fsx;
use deocclude::manifest::{MANIFEST_FILE, StageManifest, keys};
use deocclude::raster;
use image::{GrayImage, Luma};
use std::path::Path;

fn ground(x: u32, y: u32) -> [u8; 3] {
    let t = ((x * 7 + y * 13) % 23) as u8;
    [110 + t, 100 + t, 80 + t]
}

fn in_shadow(x: u32, y: u32) -> bool {
    (40..90).contains(&x) && (30..70).contains(&y)
}

fn car(x: u32, y: u32) -> bool {
    (40..55).contains(&x) && (30..45).contains(&y)
}

fn shade(c: [u8; 3]) -> [u8; 3] {
    [c[0] / 2, c[1] / 2, (c[2] as f32 * 0.6) as u8]
}

/// A 160 × 120 px scene with a car and its shadow; the mask is the car dilated 2 px and
/// the shadow, the shadow layer the shadow outside the dilated car.
fn write(dir: &Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let color = |x, y| {
        if car(x, y) {
            [200, 30, 30]
        } else if in_shadow(x, y) {
            shade(ground(x, y))
        } else {
            ground(x, y)
        }
    };
    let z = |x: u32, y: u32| if car(x, y) { 1.5 } else { 0.01 * x as f32 };
    let near_car = |x: u32, y: u32| (38..57).contains(&x) && (28..47).contains(&y);
    let mask = |x, y| near_car(x, y) || in_shadow(x, y);
    let s = Synthetic {
        patch: 64,
        overlap: 0.5,
        width: 160,
        height: 120,
        color: &color,
        z: &z,
        mask: &mask,
    };
    let (scene, masks) = s.write(dir);
    let grid = s.grid();
    let mut mm = StageManifest::open(&masks, "masks", None).unwrap();
    for p in &mut mm.patches {
        let (row, col) = (
            p.id[1..4].parse::<u32>().unwrap(),
            p.id[5..8].parse::<u32>().unwrap(),
        );
        let (ox, oy) = grid.patch_origin_px(row, col);
        let n = grid.patch_size;
        let sh = GrayImage::from_fn(n, n, |x, y| {
            let (gx, gy) = (ox as u32 + x, oy as u32 + y);
            Luma([if in_shadow(gx, gy) && !near_car(gx, gy) {
                255
            } else {
                0
            }])
        });
        let rel = format!("shadow/{}.png", p.id);
        raster::write_png(&masks.join(&rel), &sh).unwrap();
        p.files.insert(keys::SHADOW.into(), rel);
    }
    fsx::write_json_atomic(&masks.join(MANIFEST_FILE), &mm).unwrap();
    (scene, masks)
}

fn run(scene: &Path, masks: &Path, out: &Path, extra: &[&str]) -> (bool, String) {
    let mut a = vec![
        "--scene",
        scene.to_str().unwrap(),
        "--masks",
        masks.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ];
    a.extend_from_slice(extra);
    inpaint(&a)
}

#[test]
fn shadow_pixels_keep_their_heights_and_are_relit() {
    let dir = tempfile::tempdir().unwrap();
    let (scene, masks) = write(dir.path());
    let out = dir.path().join("inpainted");
    let (ok, err) = run(&scene, &masks, &out, &[]);
    assert!(ok, "{err}");
    let whole = dir.path().join("whole");
    let (ok, err) = run(&scene, &masks, &whole, &["--whole-mosaic"]);
    assert!(ok, "{err}");
    let mm = StageManifest::open(&masks, "masks", None).unwrap();
    let sc = deocclude::manifest::Scene::open(&scene).unwrap();
    let (mut kept, mut err_sum, mut n_err) = (0usize, 0.0f64, 0usize);
    for p in &sc.manifest.patches {
        let l = deocclude::layers::MaskLayers::read(&mm, &masks, &p.id).unwrap();
        let h0 = raster::read_exr(&sc.path(&p.files.height).unwrap()).unwrap();
        let h1 = raster::read_exr(&out.join(format!("height/{}.exr", p.id))).unwrap();
        let c1 = raster::read_rgb(&out.join(format!("color/{}.png", p.id))).unwrap();
        for f in [
            format!("height/{}.exr", p.id),
            format!("color/{}.png", p.id),
        ] {
            assert_eq!(
                std::fs::read(out.join(&f)).unwrap(),
                std::fs::read(whole.join(&f)).unwrap(),
                "{f}: streamed and whole-mosaic outputs differ"
            );
        }
        let (ox, oy) = sc.manifest.grid.patch_origin_px(p.row, p.col);
        for y in 0..l.height {
            for x in 0..l.width {
                if l.role(x, y) != deocclude::layers::Role::ColourOnly {
                    continue;
                }
                assert_eq!(h0.get(x, y).to_bits(), h1.get(x, y).to_bits());
                kept += 1;
                let want = ground(ox as u32 + x, oy as u32 + y);
                let got = c1.get_pixel(x, y).0;
                for (a, b) in got.iter().zip(&want) {
                    err_sum += (*a as f64 - *b as f64).abs();
                    n_err += 1;
                }
            }
        }
    }
    let mae = err_sum / n_err as f64;
    eprintln!("{kept} shadow-only px kept their height; relit colour MAE {mae:.2} levels");
    assert!(kept > 1000);
    // The ground's own texture, brightened back: a level or two of quantisation error.
    assert!(mae < 3.0, "relit colour MAE {mae:.2}");
}

#[test]
fn a_shadow_layer_that_disagrees_with_the_mask_is_refused() {
    for case in ["size", "outside"] {
        let dir = tempfile::tempdir().unwrap();
        let (scene, masks) = write(dir.path());
        let mm = StageManifest::open(&masks, "masks", None).unwrap();
        let p = &mm.patches[1];
        let path = masks.join(&p.files[keys::SHADOW]);
        let bad = match case {
            "size" => GrayImage::new(10, 10),
            _ => {
                let mut s = raster::read_gray8(&path).unwrap();
                s.put_pixel(0, 0, Luma([255]));
                s
            }
        };
        raster::write_png(&path, &bad).unwrap();
        let out = dir.path().join("inpainted");
        let (ok, err) = run(&scene, &masks, &out, &[]);
        assert!(!ok, "{case}: accepted");
        let line = err.trim();
        assert_eq!(line.lines().count(), 1, "{case}: {err}");
        assert!(line.contains(&path.display().to_string()), "{case}: {err}");
        assert!(!out.exists(), "{case}: something was written");
        // No staging folder left behind either.
        let left: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains("inpainted"))
            .collect();
        assert!(left.is_empty(), "{case}: {left:?}");
    }
}
