//! The binary: outputs and manifest of a good run, external masks carried on, and bad
//! input refused with one clear line, a non-zero exit and nothing half-written.

use crate::common;

use common::{BoxObj, Synth, gray_bits};
use deocclude::grid::Bounds;
use deocclude::manifest::{Scene, StageManifest, keys};
use deocclude::raster;
use image::{GrayImage, Luma};
use std::path::Path;
use std::process::{Command, Output};

fn segment(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_segment"))
        .args(args)
        .output()
        .unwrap()
}

fn scene(dir: &Path) -> std::path::PathBuf {
    let s = Synth {
        boxes: vec![BoxObj::car(4.0, 6.4, true), BoxObj::car(9.0, 3.0, false)],
        sun: (135.0, 35.0),
        ramp: 0.2,
        shadow_factor: 0.5,
    };
    let p = dir.join("scene");
    s.write_scene(
        &p,
        Bounds {
            min_x: 0.0,
            min_y: 0.0,
            max_x: 19.2,
            max_y: 12.8,
        },
        0.1,
        128,
        0.5,
    );
    p
}

fn assert_clean_failure(o: &Output, needle: &str) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "succeeded: {err}");
    assert!(
        err.starts_with("segment: error: ") && err.trim_end().lines().count() == 1,
        "{err}"
    );
    assert!(err.contains(needle), "{needle:?} not in {err}");
}

/// No entry of `dir` but the ones listed (no staging leftovers, no partial output).
fn assert_only(dir: &Path, names: &[&str]) {
    let mut got: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    got.sort();
    let mut want: Vec<String> = names.iter().map(|s| s.to_string()).collect();
    want.sort();
    assert_eq!(got, want);
}

#[test]
fn good_run_writes_every_layer_and_the_manifest() {
    let dir = tempfile::tempdir().unwrap();
    let sc = scene(dir.path());
    let out = dir.path().join("masks");
    let o = segment(&[
        "--scene",
        sc.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--ground-window",
        "8",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("2 objects") && err.contains("sun az"), "{err}");
    assert!(o.stdout.is_empty());
    let scene = Scene::open(&sc).unwrap();
    let m = StageManifest::open(&out, "masks", Some(&scene.manifest)).unwrap();
    assert_eq!(m.inputs[0].sha256, scene.manifest_sha256);
    assert_eq!(m.params["backend"], "height");
    for p in &scene.manifest.patches {
        let mask = raster::read_gray8(&m.file(&out, &p.id, keys::MASK).unwrap()).unwrap();
        let inst = raster::read_gray16(&m.file(&out, &p.id, keys::INSTANCES).unwrap()).unwrap();
        let shadow = raster::read_gray8(&m.file(&out, &p.id, keys::SHADOW).unwrap()).unwrap();
        let ov = raster::read_rgb(&m.file(&out, &p.id, keys::OVERLAY).unwrap()).unwrap();
        assert_eq!(ov.dimensions(), (128, 128));
        // The mask is exactly the union of the instances and contains the shadow layer.
        for ((a, b), c) in mask.pixels().zip(inst.pixels()).zip(shadow.pixels()) {
            assert_eq!(a.0[0] == 255, b.0[0] > 0);
            assert!(c.0[0] == 0 || a.0[0] == 255);
        }
        let det: Vec<serde_json::Value> =
            deocclude::fsx::read_json(&m.file(&out, &p.id, keys::DETECTIONS).unwrap()).unwrap();
        for d in &det {
            for k in ["id", "class", "score", "box", "area_px"] {
                assert!(d.get(k).is_some(), "{k} missing in {d}");
            }
        }
    }
    assert_only(dir.path(), &["scene", "masks"]);
    let help = segment(&["--help"]);
    let h = String::from_utf8_lossy(&help.stdout);
    assert!(
        h.contains("Examples:") && h.contains("--ground-window") && h.contains("--sun"),
        "{h}"
    );
}

#[test]
fn external_masks_are_carried_on_and_checked() {
    let dir = tempfile::tempdir().unwrap();
    let sc = scene(dir.path());
    let scene = Scene::open(&sc).unwrap();
    let ext = dir.path().join("ext");
    std::fs::create_dir(&ext).unwrap();
    // One square per patch at the same world place: consistent across patches.
    for p in &scene.manifest.patches {
        let (ox, _) = scene.manifest.grid.patch_origin_px(p.row, p.col);
        let img = GrayImage::from_fn(128, 128, |x, y| {
            let gx = x as i64 + ox as i64;
            Luma([if (100..120).contains(&gx) && (30..50).contains(&y) {
                255
            } else {
                0
            }])
        });
        raster::write_png(&ext.join(format!("{}.png", p.id)), &img).unwrap();
    }
    let out = dir.path().join("masks");
    let common = [
        "--scene",
        sc.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--backend",
        "external",
        "--masks-in",
        ext.to_str().unwrap(),
    ];
    let mut a = common.to_vec();
    a.extend(["--no-grow", "--no-shadow", "--dilate", "1"]);
    let o = segment(&a);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for p in &scene.manifest.patches {
        let a = gray_bits(&raster::read_gray8(&ext.join(format!("{}.png", p.id))).unwrap());
        let b = gray_bits(&raster::read_gray8(&out.join(format!("{}.png", p.id))).unwrap());
        assert_eq!(a, b, "patch {}", p.id);
    }
    // A mask of the wrong size: refused, the previous output is left untouched.
    raster::write_png(&ext.join("r000c001.png"), &GrayImage::new(100, 128)).unwrap();
    let before = std::fs::read(out.join("manifest.json")).unwrap();
    let o = segment(&common);
    assert_clean_failure(&o, "r000c001.png");
    assert!(String::from_utf8_lossy(&o.stderr).contains("100×128"));
    assert_eq!(std::fs::read(out.join("manifest.json")).unwrap(), before);
    // A colour image where a gray mask belongs.
    raster::write_png(&ext.join("r000c001.png"), &image::RgbImage::new(128, 128)).unwrap();
    assert_clean_failure(&segment(&common), "gray");
    std::fs::remove_file(ext.join("r000c001.png")).unwrap();
    assert_clean_failure(&segment(&common), "missing");
    assert_only(dir.path(), &["scene", "masks", "ext"]);
}

#[test]
fn bad_input_is_refused_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let out = dir.path().join("masks");
    let o = segment(&[
        "--scene",
        empty.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_clean_failure(&o, "no scene manifest");
    let sc = scene(dir.path());
    let s = sc.to_str().unwrap();
    let o = out.to_str().unwrap();
    // Not an ONNX model (or, without the runtime, a clear word about the runtime).
    let junk = dir.path().join("junk.onnx");
    std::fs::write(&junk, b"GIF89a not a model").unwrap();
    let r = segment(&[
        "--scene",
        s,
        "--out",
        o,
        "--backend",
        "onnx",
        "--model",
        junk.to_str().unwrap(),
    ]);
    assert_clean_failure(&r, "ONNX");
    let r = segment(&[
        "--scene",
        s,
        "--out",
        o,
        "--backend",
        "onnx",
        "--model",
        "/nonexistent/m.onnx",
    ]);
    assert_clean_failure(&r, "m.onnx");
    assert_clean_failure(
        &segment(&["--scene", s, "--out", o, "--backend", "onnx"]),
        "--model",
    );
    assert_clean_failure(
        &segment(&["--scene", s, "--out", o, "--dilate", "3x"]),
        "--dilate",
    );
    assert_clean_failure(
        &segment(&["--scene", s, "--out", o, "--sun", "400"]),
        "--sun",
    );
    assert_clean_failure(
        &segment(&[
            "--scene",
            s,
            "--out",
            o,
            "--min-area",
            "50",
            "--max-area",
            "10",
        ]),
        "--min-area",
    );
    // A damaged height patch fails the run before anything is written.
    std::fs::write(sc.join("height/r000c001.exr"), b"broken").unwrap();
    assert_clean_failure(&segment(&["--scene", s, "--out", o]), "r000c001.exr");
    assert_only(dir.path(), &["scene", "empty", "junk.onnx"]);
}
