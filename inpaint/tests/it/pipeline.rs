//! End-to-end runs of the `inpaint` binary on synthetic scenes: seam-free components,
//! exact harmonic fields, bit-identical pixels outside the mask, and bad input.

use crate::common;

use common::{Synthetic, inpaint};
use deocclude::manifest::{self, Scene, StageManifest};
use deocclude::raster;
use inpaint::fill::{self, Mosaic};

fn texture(x: u32, y: u32) -> [u8; 3] {
    let v = ((x * 7 + y * 13) % 31) as u8;
    [90 + v, 100 + (x % 5) as u8 * 9, 80 + v / 2]
}

fn plane(x: u32, y: u32) -> f32 {
    3.0 + 0.02 * x as f32 - 0.015 * y as f32
}

/// A 96×96 lattice of 64² patches at 50 % overlap (2×2 patches, step 32).
fn scene<'a>(mask: &'a dyn Fn(u32, u32) -> bool, z: &'a dyn Fn(u32, u32) -> f32) -> Synthetic<'a> {
    Synthetic {
        patch: 64,
        overlap: 0.5,
        width: 96,
        height: 96,
        color: &texture,
        z,
        mask,
    }
}

#[test]
fn component_on_a_patch_border_is_identical_in_every_patch() {
    let dir = tempfile::tempdir().unwrap();
    // A blob straddling the border between patch columns (pixels 32..63 overlap) and rows.
    let blob = |x: u32, y: u32| {
        let (dx, dy) = (x as f64 - 60.0, y as f64 - 58.0);
        dx * dx / 120.0 + dy * dy / 60.0 <= 1.0
    };
    let s = scene(&blob, &plane);
    let (sc, mk) = s.write(dir.path());
    let out = dir.path().join("out");
    let (ok, err) = inpaint(&[
        "--scene",
        sc.to_str().unwrap(),
        "--masks",
        mk.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
        "--guide-height",
    ]);
    assert!(ok, "{err}");
    let grid = s.grid();
    let scene = Scene::open(&sc).unwrap();
    let man = StageManifest::open(&out, "inpainted", Some(&scene.manifest)).unwrap();
    // Global pixel -> values seen in every patch that contains it.
    let mut seen: std::collections::HashMap<(u32, u32), ([u8; 3], u32)> = Default::default();
    let mut shared = 0;
    let mut max_err = 0.0f32;
    for p in &scene.manifest.patches {
        let rgb = raster::read_rgb(&man.file(&out, &p.id, "color").unwrap()).unwrap();
        let hm = raster::read_exr(&man.file(&out, &p.id, "height").unwrap()).unwrap();
        let src_rgb = raster::read_rgb(&sc.join(&p.files.color)).unwrap();
        let src_h = raster::read_exr(&sc.join(&p.files.height)).unwrap();
        let (ox, oy) = grid.patch_origin_px(p.row, p.col);
        for y in 0..64 {
            for x in 0..64 {
                let (gx, gy) = (ox as u32 + x, oy as u32 + y);
                let c = rgb.get_pixel(x, y).0;
                let h = hm.get(x, y);
                if blob(gx, gy) {
                    max_err = max_err.max((h - plane(gx, gy)).abs());
                    if let Some((c0, h0)) = seen.insert((gx, gy), (c, h.to_bits())) {
                        assert_eq!((c0, h0), (c, h.to_bits()), "pixel ({gx}, {gy}) differs");
                        shared += 1;
                    }
                } else {
                    assert_eq!(c, src_rgb.get_pixel(x, y).0, "outside the mask changed");
                    assert_eq!(
                        h.to_bits(),
                        src_h.get(x, y).to_bits(),
                        "outside height changed"
                    );
                }
            }
        }
    }
    assert!(shared > 100, "only {shared} masked pixels seen twice");
    // A plane is harmonic: the fill reproduces it.
    assert!(max_err < 1e-4, "plane error {max_err} m");
    let metrics: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(
        metrics["patches"].as_array().unwrap().len(),
        grid.patch_count()
    );
    assert!(metrics["mean"]["color_entropy"].as_f64().unwrap() > 1.0);
}

fn disc_mosaic(w: usize, h: usize, f: impl Fn(f64, f64) -> f64) -> (Mosaic, Vec<f64>) {
    let truth: Vec<f64> = (0..w * h)
        .map(|p| f((p % w) as f64, (p / w) as f64))
        .collect();
    let mask: Vec<bool> = (0..w * h)
        .map(|p| {
            let (x, y) = ((p % w) as f64 - 70.0, (p / w) as f64 - 60.0);
            (x * x / 900.0 + y * y / 400.0 <= 1.0) || (x - 40.0).abs() < 6.0 && y.abs() < 30.0
        })
        .collect();
    let m = Mosaic {
        w,
        h,
        rgb: vec![[100, 100, 100]; w * h],
        height: truth
            .iter()
            .zip(&mask)
            .map(|(&t, &m)| if m { f32::NAN } else { t as f32 })
            .collect(),
        mask,
    };
    (m, truth)
}

#[test]
fn harmonic_reproduces_harmonic_fields_to_a_tenth_of_a_millimetre() {
    // In metres, at heights where f32 matters: a tilted plane and x² − y² (scaled).
    for f in [
        (|x: f64, y: f64| 812.25 + 0.031 * x - 0.047 * y) as fn(f64, f64) -> f64,
        |x, y| 12.0 + ((x - 70.0).powi(2) - (y - 60.0).powi(2)) * 2e-3,
    ] {
        let (mut m, truth) = disc_mosaic(150, 120, f);
        let opts = fill::Options {
            do_color: false,
            ..Default::default()
        };
        fill::inpaint_mosaic(&mut m, &opts).unwrap();
        let mut max_err = 0.0f64;
        for (p, &t) in truth.iter().enumerate() {
            if m.mask[p] {
                max_err = max_err.max((m.height[p] as f64 - t).abs());
            }
        }
        // f32 storage of ~800 m carries 6e-5 m of rounding; the solve adds nothing visible.
        assert!(max_err < 1e-4, "max error {max_err} m");
    }
}

fn base_args<'a>(sc: &'a str, mk: &'a str, out: &'a str) -> Vec<&'a str> {
    vec!["--scene", sc, "--masks", mk, "--out", out, "--quiet"]
}

#[test]
fn bad_input_is_a_clear_error_and_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let blob = |x: u32, y: u32| (x as i64 - 40).pow(2) + (y as i64 - 40).pow(2) < 64;
    let (sc, mk) = scene(&blob, &plane).write(dir.path());
    let (sc, mk) = (
        sc.to_str().unwrap().to_string(),
        mk.to_str().unwrap().to_string(),
    );
    let out = dir.path().join("out");
    let outs = out.to_str().unwrap().to_string();
    let leftovers = || {
        std::fs::read_dir(dir.path())
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().contains("out"))
            .count()
    };

    // Mask of the wrong size.
    let bad = dir.path().join("masks-small");
    std::fs::create_dir_all(&bad).unwrap();
    for e in std::fs::read_dir(&mk).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), bad.join(e.file_name())).unwrap();
    }
    raster::write_png(&bad.join("r000c001.png"), &image::GrayImage::new(32, 64)).unwrap();
    let (ok, err) = inpaint(&base_args(&sc, bad.to_str().unwrap(), &outs));
    assert!(
        !ok && err.contains("r000c001") && err.contains("32×64"),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert_eq!(leftovers(), 0);

    // NaN height on the mask border: an error naming the patch on request, zero-flux by
    // default.
    let nan_ring = |x: u32, y: u32| {
        let d = (x as i64 - 40).pow(2) + (y as i64 - 40).pow(2);
        if (64..100).contains(&d) && x < 40 {
            f32::NAN
        } else {
            plane(x, y)
        }
    };
    let d2 = tempfile::tempdir().unwrap();
    let (sc2, mk2) = scene(&blob, &nan_ring).write(d2.path());
    let a = base_args(sc2.to_str().unwrap(), mk2.to_str().unwrap(), &outs);
    let mut strict = a.clone();
    strict.extend(["--nan-border", "error"]);
    let (ok, err) = inpaint(&strict);
    assert!(
        !ok && err.contains("NaN") && err.contains("patch r00"),
        "{err}"
    );
    assert_eq!(leftovers(), 0);
    let (ok, err) = inpaint(&a);
    assert!(ok, "{err}");
    std::fs::remove_dir_all(&out).unwrap();

    // Everything masked: nothing to fill from.
    let d3 = tempfile::tempdir().unwrap();
    let all = |_: u32, _: u32| true;
    let (sc3, mk3) = scene(&all, &plane).write(d3.path());
    let (ok, err) = inpaint(&base_args(
        sc3.to_str().unwrap(),
        mk3.to_str().unwrap(),
        &outs,
    ));
    assert!(!ok && err.contains("nothing to fill from"), "{err}");
    assert_eq!(leftovers(), 0);

    // A masks manifest of the wrong kind, a model flag without the onnx method.
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(bad.join(manifest::MANIFEST_FILE)).unwrap()).unwrap();
    let mut m2 = m.clone();
    m2["kind"] = "inpainted".into();
    std::fs::write(
        bad.join(manifest::MANIFEST_FILE),
        serde_json::to_vec(&m2).unwrap(),
    )
    .unwrap();
    let (ok, err) = inpaint(&base_args(&sc, bad.to_str().unwrap(), &outs));
    assert!(!ok && err.contains("kind"), "{err}");
    let mut a = base_args(&sc, &mk, &outs);
    a.extend(["--color-model", "x.onnx"]);
    let (ok, err) = inpaint(&a);
    assert!(!ok && err.contains("--color-model"), "{err}");
    assert_eq!(leftovers(), 0);
}

#[test]
fn an_all_masked_patch_is_filled_from_its_neighbours() {
    // Patch r001c001 covers global 32..96; mask 34..94 of it: wholly masked inside, yet the
    // region reaches known pixels in the mosaic (documented fallback: fill in world space).
    let dir = tempfile::tempdir().unwrap();
    let big = |x: u32, y: u32| (30..95).contains(&x) && (30..95).contains(&y);
    let s = Synthetic {
        width: 128,
        height: 128,
        ..scene(&big, &plane)
    };
    let (sc, mk) = s.write(dir.path());
    let out = dir.path().join("out");
    let (ok, err) = inpaint(&base_args(
        sc.to_str().unwrap(),
        mk.to_str().unwrap(),
        out.to_str().unwrap(),
    ));
    assert!(ok, "{err}");
    let hm = raster::read_exr(&out.join("height/r001c001.exr")).unwrap();
    let (x, y) = (30u32, 30u32);
    assert!((hm.get(x, y) - plane(32 + x, 32 + y)).abs() < 1e-3);
}

#[test]
fn no_surface_background_is_no_source_of_color() {
    // Ground (gray noise) on the left, the black no-surface background of a mesh's
    // surroundings on the right, and a hole on the edge between them.
    let (w, h) = (120usize, 80usize);
    let mut rgb = vec![[0u8; 3]; w * h];
    let mut height = vec![f32::NAN; w * h];
    for y in 0..h {
        for x in 0..70 {
            let n = ((x * 7919 + y * 104_729) % 41) as u8;
            rgb[y * w + x] = [110 + n, 112 + n, 108 + n];
            height[y * w + x] = 1.0;
        }
    }
    let mask: Vec<bool> = (0..w * h)
        .map(|p| {
            let (x, y) = ((p % w) as i64, (p / w) as i64);
            (x - 66).pow(2) + (y - 40).pow(2) < 100 && x < 70
        })
        .collect();
    let mut m = fill::Mosaic {
        w,
        h,
        rgb,
        height,
        mask: mask.clone(),
    };
    fill::inpaint_mosaic(&mut m, &fill::Options::default()).unwrap();
    let darkest = (0..w * h)
        .filter(|&p| mask[p])
        .map(|p| m.rgb[p].iter().copied().min().unwrap())
        .min()
        .unwrap();
    assert!(
        darkest >= 100,
        "a filled pixel is {darkest}: copied from the background"
    );
}
