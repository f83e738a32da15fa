//! Plumbing of the LaMa-style ONNX backend with tiny models made here by Python's `onnx`:
//! crop, resize, value ranges (0..1 in, 0..255 or 0..1 out), paste-back only inside the
//! mask, height normalisation, and a model with unexpected inputs refused cleanly.

mod common;

use common::{Synthetic, inpaint};
use deocclude::manifest::Scene;
use deocclude::raster;
use std::path::Path;

const MAKE_MODELS: &str = r#"
import sys, onnx
from onnx import helper as h, TensorProto as T
d = sys.argv[1]
f = lambda n, v: h.make_tensor(n, T.FLOAT, [], [v])
# big-lama shape: image [1,3,512,512] + mask [1,1,512,512] -> output 0..255
# output = 255 * (image * (1 - mask) + 0.25 * mask)
g = h.make_graph([
    h.make_node("Sub", ["one", "mask"], ["inv"]),
    h.make_node("Mul", ["image", "inv"], ["keep"]),
    h.make_node("Mul", ["mask", "q"], ["fillv"]),
    h.make_node("Add", ["keep", "fillv"], ["s"]),
    h.make_node("Mul", ["s", "k255"], ["output"]),
], "lama", [h.make_tensor_value_info("image", T.FLOAT, [1, 3, 512, 512]),
            h.make_tensor_value_info("mask", T.FLOAT, [1, 1, 512, 512])],
   [h.make_tensor_value_info("output", T.FLOAT, [1, 3, 512, 512])],
   [f("one", 1.0), f("q", 0.25), f("k255", 255.0)])
onnx.save(h.make_model(g, opset_imports=[h.make_opsetid("", 17)], ir_version=8), f"{d}/lama.onnx")
# stacked: input [1,4,H,W] -> rgb + 0.75 * mask, 0..1
g = h.make_graph([
    h.make_node("Slice", ["input", "s0", "e3", "ax"], ["rgb"]),
    h.make_node("Slice", ["input", "e3", "e4", "ax"], ["m"]),
    h.make_node("Mul", ["m", "q"], ["mq"]),
    h.make_node("Add", ["rgb", "mq"], ["output"]),
], "stacked", [h.make_tensor_value_info("input", T.FLOAT, [1, 4, "H", "W"])],
   [h.make_tensor_value_info("output", T.FLOAT, [1, 3, "H", "W"])],
   [h.make_tensor("s0", T.INT64, [1], [0]), h.make_tensor("e3", T.INT64, [1], [3]),
    h.make_tensor("e4", T.INT64, [1], [4]), h.make_tensor("ax", T.INT64, [1], [1]),
    f("q", 0.75)])
onnx.save(h.make_model(g, opset_imports=[h.make_opsetid("", 17)], ir_version=8), f"{d}/stacked.onnx")
# unexpected: one input [1,2,64,64]
g = h.make_graph([h.make_node("Identity", ["x"], ["y"])], "bad",
   [h.make_tensor_value_info("x", T.FLOAT, [1, 2, 64, 64])],
   [h.make_tensor_value_info("y", T.FLOAT, [1, 2, 64, 64])])
onnx.save(h.make_model(g, opset_imports=[h.make_opsetid("", 17)], ir_version=8), f"{d}/bad.onnx")
"#;

fn models(dir: &Path) -> bool {
    if !deocclude::onnx::available() {
        eprintln!("skipping: ONNX Runtime not found (see docs: ORT_DYLIB_PATH or .ort/)");
        return false;
    }
    if !common::python_has("onnx") {
        eprintln!("skipping: Python `onnx` is not installed");
        return false;
    }
    let st = std::process::Command::new(common::python())
        .args(["-c", MAKE_MODELS, dir.to_str().unwrap()])
        .status()
        .unwrap();
    assert!(st.success(), "model generation failed");
    true
}

fn texture(x: u32, y: u32) -> [u8; 3] {
    [(40 + (x * 3) % 150) as u8, (60 + (y * 5) % 120) as u8, 200]
}

fn z(x: u32, y: u32) -> f32 {
    10.0 + 0.05 * x as f32 + 0.02 * y as f32
}

fn hole(x: u32, y: u32) -> bool {
    (x as i64 - 50).pow(2) + (y as i64 - 44).pow(2) <= 100
}

#[test]
fn lama_shaped_models_are_cropped_resized_and_pasted_inside_the_mask_only() {
    let dir = tempfile::tempdir().unwrap();
    if !models(dir.path()) {
        return;
    }
    let s = Synthetic {
        patch: 64,
        overlap: 0.5,
        width: 96,
        height: 96,
        color: &texture,
        z: &z,
        mask: &hole,
    };
    let (sc, mk) = s.write(dir.path());
    let out = dir.path().join("out");
    let lama = dir.path().join("lama.onnx");
    let stacked = dir.path().join("stacked.onnx");
    let (ok, err) = inpaint(&[
        "--scene",
        sc.to_str().unwrap(),
        "--masks",
        mk.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
        "--color-method",
        "onnx",
        "--color-model",
        lama.to_str().unwrap(),
        "--height-method",
        "onnx",
        "--height-model",
        stacked.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let grid = s.grid();
    let scene = Scene::open(&sc).unwrap();
    // The height model returns 0.75 inside the mask: lo + 0.75·(hi − lo) of the crop's
    // known heights. The colour model returns 0.25·255 inside the mask.
    let (mut inner, mut lo, mut hi) = (0, f32::INFINITY, f32::NEG_INFINITY);
    let mut heights = vec![];
    for p in &scene.manifest.patches {
        let rgb = raster::read_rgb(&out.join(format!("color/{}.png", p.id))).unwrap();
        let hm = raster::read_exr(&out.join(format!("height/{}.exr", p.id))).unwrap();
        let (ox, oy) = grid.patch_origin_px(p.row, p.col);
        for y in 0..64u32 {
            for x in 0..64u32 {
                let (gx, gy) = (ox as u32 + x, oy as u32 + y);
                let c = rgb.get_pixel(x, y).0;
                if !hole(gx, gy) {
                    assert_eq!(
                        c,
                        texture(gx, gy),
                        "outside the mask changed at ({gx}, {gy})"
                    );
                    assert_eq!(hm.get(x, y).to_bits(), z(gx, gy).to_bits());
                    continue;
                }
                // Pixels well inside: the model's value, not the input's (0..255 scaling).
                let interior = (gx as i64 - 50).pow(2) + (gy as i64 - 44).pow(2) <= 49;
                if interior {
                    for v in c {
                        assert!((v as i32 - 64).abs() <= 1, "colour {c:?} at ({gx}, {gy})");
                    }
                    heights.push(hm.get(x, y));
                    inner += 1;
                }
                lo = lo.min(hm.get(x, y));
                hi = hi.max(hm.get(x, y));
            }
        }
    }
    assert!(inner > 100);
    // Context window: hole bbox 40..=60 × 34..=54 (side 21), margin clamp(21, 16, 128).
    let (x0, x1, y0, y1) = (40 - 21, 61 + 21, 34 - 21, 55 + 21);
    let mut klo = f32::INFINITY;
    let mut khi = f32::NEG_INFINITY;
    for gy in y0..y1.min(96) {
        for gx in x0..x1.min(96) {
            if !hole(gx, gy) {
                klo = klo.min(z(gx, gy));
                khi = khi.max(z(gx, gy));
            }
        }
    }
    let want = klo + 0.75 * (khi - klo);
    for h in heights {
        assert!((h - want).abs() < 0.05, "height {h}, expected {want}");
    }
    assert!(lo >= klo - 1e-3 && hi <= khi + 1e-3);
}

#[test]
fn a_model_with_unexpected_inputs_is_refused_before_anything_is_written() {
    let dir = tempfile::tempdir().unwrap();
    if !models(dir.path()) {
        return;
    }
    let s = Synthetic {
        patch: 64,
        overlap: 0.5,
        width: 64,
        height: 64,
        color: &texture,
        z: &z,
        mask: &hole,
    };
    let (sc, mk) = s.write(dir.path());
    let out = dir.path().join("out");
    let bad = dir.path().join("bad.onnx");
    let (ok, err) = inpaint(&[
        "--scene",
        sc.to_str().unwrap(),
        "--masks",
        mk.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
        "--color-method",
        "onnx",
        "--color-model",
        bad.to_str().unwrap(),
    ]);
    assert!(
        !ok && err.contains("unexpected model inputs") && err.contains("[1, 2, 64, 64]"),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(!out.exists());
    // An empty file is not a model either.
    std::fs::write(&bad, b"").unwrap();
    let (ok, err) = inpaint(&[
        "--scene",
        sc.to_str().unwrap(),
        "--masks",
        mk.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
        "--height-method",
        "onnx",
        "--height-model",
        bad.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("bad.onnx"), "{err}");
    assert!(!out.exists());
}
