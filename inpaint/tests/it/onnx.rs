//! Plumbing of the LaMa-style ONNX backend with tiny models made here by Python's `onnx`:
//! crop, resize, value ranges (0..1 in, 0..255 or 0..1 out), paste-back only inside the
//! mask, height normalisation, and a model with unexpected inputs refused cleanly; and,
//! with models whose output is computed from their input, the input itself (RGB order,
//! 0..1, the hole zeroed, a binary mask with 1 = fill, heights normalised to 0..1).

use crate::common;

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
# probes: out = mask * (mid + 1000 * leak) + (1 - mask) * 0.25, where mid is the middle of
# each channel's range over the known pixels (mask 0) and leak = sum(input * mask), which
# is 0 when the hole is zeroed; probe_lama has big-lama's inputs and scales by 255.
c = lambda n, v: h.make_tensor(n, T.FLOAT, [], [v])
def probe(x, m):
    n = h.make_node
    return [n("Sub", ["one", m], ["known"]), n("Mul", [x, "known"], ["xk"]),
            n("Sub", ["xk", m], ["hin"]), n("ReduceMax", ["hin"], ["hi"], axes=[2, 3], keepdims=1),
            n("Mul", [m, "two"], ["m2"]), n("Add", ["xk", "m2"], ["lin"]),
            n("ReduceMin", ["lin"], ["lo"], axes=[2, 3], keepdims=1),
            n("Add", ["hi", "lo"], ["hl"]), n("Mul", ["hl", "half"], ["mid"]),
            n("Mul", [x, m], ["xm"]), n("ReduceSum", ["xm"], ["leak"], keepdims=1),
            n("Mul", ["leak", "k1000"], ["lk"]), n("Add", ["mid", "lk"], ["inner"]),
            n("Mul", [m, "inner"], ["a"]), n("Mul", ["known", "quarter"], ["b"]),
            n("Add", ["a", "b"], ["p"])]
consts = [c("one", 1.0), c("two", 2.0), c("half", 0.5), c("k1000", 1000.0), c("quarter", 0.25)]
g = h.make_graph(probe("image", "mask") + [h.make_node("Mul", ["p", "k255"], ["output"])],
   "probe_lama", [h.make_tensor_value_info("image", T.FLOAT, [1, 3, 512, 512]),
                  h.make_tensor_value_info("mask", T.FLOAT, [1, 1, 512, 512])],
   [h.make_tensor_value_info("output", T.FLOAT, [1, 3, 512, 512])], consts + [c("k255", 255.0)])
onnx.save(h.make_model(g, opset_imports=[h.make_opsetid("", 17)], ir_version=8), f"{d}/probe_lama.onnx")
g = h.make_graph([
    h.make_node("Slice", ["input", "s0", "e3", "ax"], ["rgb"]),
    h.make_node("Slice", ["input", "e3", "e4", "ax"], ["m"]),
] + probe("rgb", "m") + [h.make_node("Identity", ["p"], ["output"])],
   "probe_stacked", [h.make_tensor_value_info("input", T.FLOAT, [1, 4, "H", "W"])],
   [h.make_tensor_value_info("output", T.FLOAT, [1, 3, "H", "W"])],
   consts + [h.make_tensor("s0", T.INT64, [1], [0]), h.make_tensor("e3", T.INT64, [1], [3]),
             h.make_tensor("e4", T.INT64, [1], [4]), h.make_tensor("ax", T.INT64, [1], [1])])
onnx.save(h.make_model(g, opset_imports=[h.make_opsetid("", 17)], ir_version=8), f"{d}/probe_stacked.onnx")
# unexpected: one input [1,2,64,64]
g = h.make_graph([h.make_node("Identity", ["x"], ["y"])], "bad",
   [h.make_tensor_value_info("x", T.FLOAT, [1, 2, 64, 64])],
   [h.make_tensor_value_info("y", T.FLOAT, [1, 2, 64, 64])])
onnx.save(h.make_model(g, opset_imports=[h.make_opsetid("", 17)], ir_version=8), f"{d}/bad.onnx")
"#;

/// Builds the test models into `dir`; `false` (the test skipped) when ONNX Runtime or
/// Python `onnx` is missing.
fn models(dir: &Path) -> bool {
    if let Err(e) = deocclude::onnx::environment() {
        deocclude::testkit::skip_current(&format!("ONNX Runtime not available: {e}"));
        return false;
    }
    if !common::python_has("onnx") {
        deocclude::testkit::skip_current(&format!(
            "{} cannot import onnx (make setup installs it into .venv)",
            common::python()
        ));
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

/// The keep-surface rule's tolerance (m).
const KEEP_M: f32 = inpaint::KEEP_SURFACE_M;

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
                    heights.push((hm.get(x, y), z(gx, gy)));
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
    // A fill within 2 cm of the pixel's measured height keeps the measured height, bit for
    // bit (docs/artefacts.md); every other pixel gets the model's value.
    for (h, z0) in heights {
        if h.to_bits() == z0.to_bits() {
            assert!((z0 - want).abs() < 0.05 + KEEP_M, "kept {z0}, fill {want}");
        } else {
            assert!((h - want).abs() < 0.05, "height {h}, expected {want}");
            assert!(
                (h - z0).abs() > KEEP_M,
                "fill {h} within 2 cm of {z0} not kept"
            );
        }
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

/// The model input of both LaMa layouts, read back through the probe models (see
/// `MAKE_MODELS`), whose output inside the hole is the middle of each input channel's range
/// over the known pixels, pushed far off by any non-zero input under the mask, and 0.25
/// wherever the mask is 0:
/// - colour: the fill equals the ground colour (200, 100, 30) only if channel 0 is red,
///   values are 0..1 (and big-lama's 0..255 output is scaled back), the hole is zeroed and
///   the mask is 1 on the hole and binary;
/// - height: the fill equals the middle of the crop's known heights only if heights are
///   normalised to 0..1 by the crop's known range and replicated to the three channels.
///
/// Mutations of `inpaint/src/onnx_fill.rs` this must catch (edit, run
/// `cargo test -p inpaint --test it onnx::the_model_input`, restore): `m.rgb[p][k] as f32 /
/// 255.0` → `m.rgb[p][k] as f32` (fill 255) or `m.rgb[p][2 - k]` (BGR), `*= 1.0 - msk[i]`
/// removed (hole not zeroed), the mask thresholded to 0 on the hole (fill 64), and the raw
/// height instead of `(v - lo) / range` (fill clamped to the crop's maximum).
#[test]
fn the_model_input_is_rgb_in_0_1_with_a_zeroed_hole_and_normalised_heights() {
    let dir = tempfile::tempdir().unwrap();
    if !models(dir.path()) {
        return;
    }
    const GROUND: [u8; 3] = [200, 100, 30];
    let s = Synthetic {
        patch: 64,
        overlap: 0.5,
        width: 96,
        height: 96,
        color: &|_, _| GROUND,
        z: &z,
        mask: &hole,
    };
    let (sc, mk) = s.write(dir.path());
    let grid = s.grid();
    let scene = Scene::open(&sc).unwrap();
    // The context window of the one hole (see the test above): its known heights' range.
    let (mut klo, mut khi) = (f32::INFINITY, f32::NEG_INFINITY);
    for gy in 13..76 {
        for gx in 19..82 {
            if !hole(gx, gy) {
                klo = klo.min(z(gx, gy));
                khi = khi.max(z(gx, gy));
            }
        }
    }
    let mid = (klo + khi) / 2.0;
    for (color_model, height_model) in [
        ("probe_lama", "probe_stacked"),
        ("probe_stacked", "probe_lama"),
    ] {
        let out = dir.path().join(format!("out-{color_model}"));
        let cm = dir.path().join(format!("{color_model}.onnx"));
        let hm = dir.path().join(format!("{height_model}.onnx"));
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
            cm.to_str().unwrap(),
            "--height-method",
            "onnx",
            "--height-model",
            hm.to_str().unwrap(),
        ]);
        assert!(ok, "{err}");
        let (mut inner, mut kept) = (0, 0);
        for p in &scene.manifest.patches {
            let rgb = raster::read_rgb(&out.join(format!("color/{}.png", p.id))).unwrap();
            let hmap = raster::read_exr(&out.join(format!("height/{}.exr", p.id))).unwrap();
            let (ox, oy) = grid.patch_origin_px(p.row, p.col);
            for y in 0..64u32 {
                for x in 0..64u32 {
                    let (gx, gy) = (ox as u32 + x, oy as u32 + y);
                    // Well inside the hole, where the resized model output is not blended
                    // with its value outside the mask.
                    if (gx as i64 - 50).pow(2) + (gy as i64 - 44).pow(2) > 49 {
                        continue;
                    }
                    inner += 1;
                    let c = rgb.get_pixel(x, y).0;
                    assert_eq!(c, GROUND, "{color_model}: colour at ({gx}, {gy})");
                    // Where the model's fill lands within 2 cm of the pixel's measured
                    // height, the measured height stays, bit for bit; elsewhere the fill.
                    // The fill is `mid` to 1e-4, so within that of the 2 cm either holds.
                    let (h, z0) = (hmap.get(x, y), z(gx, gy));
                    let d = (mid - z0).abs();
                    let is_fill = (h - mid).abs() < 1e-4;
                    let is_kept = h.to_bits() == z0.to_bits();
                    if d < KEEP_M - 1e-4 {
                        kept += 1;
                        assert!(is_kept, "{height_model}: {h} at ({gx}, {gy}), kept {z0}");
                    } else {
                        assert!(
                            is_fill || (is_kept && d <= KEEP_M + 1e-4),
                            "{height_model}: height {h} at ({gx}, {gy}), expected {mid} \
                             (known heights {klo}..{khi})"
                        );
                    }
                }
            }
        }
        assert!(inner > 100, "{inner}");
        // The ramp crosses the fill's height inside the hole: the rule is exercised.
        assert!(kept > 0, "{height_model}: no pixel within 2 cm of the fill");
    }
}
