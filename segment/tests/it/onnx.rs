//! Decoding of YOLO-seg outputs through ONNX Runtime, on tiny models built with Python's
//! `onnx` whose outputs are known constants: the exact instances, classes and masks must
//! come out, across window borders (cross-window NMS) and through letterbox padding and
//! scaling; and, with a model whose outputs are statistics of the tensor it received, the
//! input preparation itself (window placement, resize, letterbox 114, RGB order, /255).
//! When ONNX Runtime or Python `onnx` is missing the tests skip through
//! `deocclude::testkit::skip` (a failure under `DEOCCLUDE_REQUIRE_ALL=1`).

use crate::common;

use common::{Synth, args};
use deocclude::grid::Bounds;
use deocclude::raster;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

const MAKE_MODEL: &str = r#"
import sys, json
import numpy as np
import onnx
from onnx import helper, TensorProto, numpy_helper
out, spec = sys.argv[1], json.loads(sys.argv[2])
S, nc, nm = spec["size"], spec["nc"], 32
rows = spec.get("rows", 4 + nc + nm)
dets = spec["dets"]
o0 = np.zeros((1, rows, len(dets)), np.float32)
for j, (cx, cy, w, h, c, s, k) in enumerate(dets):
    o0[0, 0:4, j] = [cx, cy, w, h]
    o0[0, 4 + c, j] = s
    o0[0, 4 + nc + k, j] = 1.0
pr = np.full((1, nm, S // 4, S // 4), -10.0, np.float32)
for k, (x0, y0, x1, y1) in enumerate(spec["protos"]):
    pr[0, k, y0:y1, x0:x1] = 10.0
nodes = [
    helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0),
    helper.make_node("Mul", ["m", "zero"], ["z"]),
    helper.make_node("Add", ["c0", "z"], ["output0"]),
    helper.make_node("Add", ["c1", "z"], ["output1"]),
]
inits = [numpy_helper.from_array(o0, "c0"), numpy_helper.from_array(pr, "c1"),
         numpy_helper.from_array(np.zeros((), np.float32), "zero")]
g = helper.make_graph(nodes, "yolo-seg-const",
    [helper.make_tensor_value_info("images", TensorProto.FLOAT,
        [1, 3, "h", "w"] if spec.get("dynamic") else [1, 3, S, S])],
    [helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(o0.shape)),
     helper.make_tensor_value_info("output1", TensorProto.FLOAT, list(pr.shape))], inits)
m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
m.ir_version = 8
helper.set_model_props(m, {"names": "{0: 'car', 1: 'ship'}", "task": "segment", "imgsz": f"[{spec.get('imgsz', S)}, {spec.get('imgsz', S)}]"})
onnx.save(m, out)
"#;

/// Builds a model from a JSON spec with `script`; `None` (the test skipped) when Python
/// `onnx` is unavailable.
fn build_model(script: &str, dir: &Path, name: &str, spec: serde_json::Value) -> Option<PathBuf> {
    let py = std::env::var("DEOCCLUDE_PYTHON").unwrap_or_else(|_| "python3".into());
    let has_onnx = Command::new(&py)
        .args(["-c", "import onnx, numpy"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_onnx {
        deocclude::testkit::skip_current(&format!(
            "{py} cannot import onnx and numpy (make setup installs them into .venv)"
        ));
        return None;
    }
    let out = dir.join(name);
    let o = Command::new(py)
        .arg("-c")
        .arg(script)
        .arg(&out)
        .arg(spec.to_string())
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "model build failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    Some(out)
}

fn make_model(dir: &Path, name: &str, spec: serde_json::Value) -> Option<PathBuf> {
    build_model(MAKE_MODEL, dir, name, spec)
}

/// Whether ONNX Runtime loads; the test is skipped when it does not.
fn ready() -> bool {
    if let Err(e) = deocclude::onnx::environment() {
        deocclude::testkit::skip_current(&format!("ONNX Runtime not available: {e}"));
        return false;
    }
    true
}

/// Input-pixel detections: A car 0.9, B car 0.8, C ship 0.7 (touches the window's right
/// edge), D car 0.2 (below --min-score), E ship 0.6 (an 8 px corner box).
fn spec() -> serde_json::Value {
    serde_json::json!({
        "size": 64, "nc": 2,
        "dets": [
            [16, 16, 16, 16, 0, 0.9, 0],
            [48, 16, 16, 16, 0, 0.8, 1],
            [58, 32, 12, 16, 1, 0.7, 2],
            [32, 32, 10, 10, 0, 0.2, 1],
            [4, 4, 8, 8, 1, 0.6, 3],
        ],
        // Proto rectangles (cells of 4 input px), reaching past the boxes on the axis they
        // do not test so that no rounded bilinear corner falls inside a box: A's mask ends
        // at x = 20 input px (its box [8,24)² cuts the rest), B's spans y in [12, 20);
        // C and E cover their boxes.
        "protos": [[1, 0, 5, 16], [0, 3, 16, 5], [11, 5, 16, 11], [0, 0, 3, 3]],
    })
}

/// (class, score, [x0, y0, x1, y1]) of every instance, read back from the outputs, with the
/// instance mask checked to be exactly that rectangle.
fn read_instances(out: &Path, id: &str) -> BTreeSet<(String, u32, [i32; 4])> {
    let det: Vec<serde_json::Value> =
        deocclude::fsx::read_json(&out.join(format!("detections/{id}.json"))).unwrap();
    let inst = raster::read_gray16(&out.join(format!("instances/{id}.png"))).unwrap();
    let mut set = BTreeSet::new();
    for d in &det {
        let b: Vec<i32> = d["box"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_i64().unwrap() as i32)
            .collect();
        let k = d["id"].as_u64().unwrap() as u16;
        let area = d["area_px"].as_u64().unwrap() as i32;
        assert_eq!(
            area,
            (b[2] - b[0]) * (b[3] - b[1]),
            "instance {k} is not a rectangle: {d}"
        );
        for (x, y, p) in inst.enumerate_pixels() {
            let inside = (b[0]..b[2]).contains(&(x as i32)) && (b[1]..b[3]).contains(&(y as i32));
            assert_eq!(p.0[0] == k, inside, "instance {k} at {x},{y}");
        }
        let score = (d["score"].as_f64().unwrap() * 100.0).round() as u32;
        set.insert((
            d["class"].as_str().unwrap().to_string(),
            score,
            [b[0], b[1], b[2], b[3]],
        ));
    }
    assert_eq!(set.len(), det.len());
    set
}

fn scene(dir: &Path, patch: u32) -> PathBuf {
    let s = Synth {
        boxes: vec![],
        sun: (135.0, 35.0),
        ramp: 0.2,
        shadow_factor: 0.5,
    };
    let p = dir.join(format!("scene{patch}"));
    let side = patch as f64 * 0.1;
    s.write_scene(
        &p,
        Bounds {
            min_x: 0.0,
            min_y: 0.0,
            max_x: side,
            max_y: side,
        },
        0.1,
        patch,
        0.0,
    );
    p
}

const RAW: [&str; 5] = ["--no-grow", "--no-shadow", "--dilate", "1", "--backend"];

#[test]
fn sliced_windows_and_cross_window_nms_decode_exactly() {
    if !ready() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let Some(model) = make_model(dir.path(), "m.onnx", spec()) else {
        return;
    };
    let sc = scene(dir.path(), 128);
    let out = dir.path().join("masks");
    let mut a: Vec<&str> = RAW.to_vec();
    let m = model.display().to_string();
    a.extend([
        "onnx",
        "--model",
        &m,
        "--window",
        "64",
        "--window-overlap",
        "0.5",
    ]);
    let sum = segment::run_args(&args(&sc, &out, &a)).unwrap();
    // Windows start at 0, 32 and 64 on both axes.
    let mut want = BTreeSet::new();
    for wy in [0, 32, 64] {
        for wx in [0, 32, 64] {
            want.insert(("car".to_string(), 90, [wx + 8, wy + 8, wx + 20, wy + 24]));
            // B of window wx lands exactly on A of window wx + 32: suppressed there.
            if wx == 64 {
                want.insert(("car".to_string(), 80, [wx + 40, wy + 12, wx + 56, wy + 20]));
            }
            want.insert(("ship".to_string(), 70, [wx + 52, wy + 24, wx + 64, wy + 40]));
            want.insert(("ship".to_string(), 60, [wx, wy, wx + 8, wy + 8]));
        }
    }
    let got = read_instances(&out, "r000c000");
    assert_eq!(got, want);
    assert_eq!(sum.objects, want.len());
    assert_eq!(sum.classes["car"], 12);
}

#[test]
fn letterbox_padding_and_scaling_are_undone() {
    if !ready() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let Some(model) = make_model(dir.path(), "m.onnx", spec()) else {
        return;
    };
    let m = model.display().to_string();
    // A 48² patch in a 64² input: 8 px of padding on every side, gain 1.
    let sc = scene(dir.path(), 48);
    let out = dir.path().join("pad");
    let mut a: Vec<&str> = RAW.to_vec();
    a.extend(["onnx", "--model", &m]);
    segment::run_args(&args(&sc, &out, &a)).unwrap();
    let want: BTreeSet<_> = [
        ("car".to_string(), 90, [0, 0, 12, 16]),
        ("car".to_string(), 80, [32, 4, 48, 12]),
        // C's box runs into the right padding: clipped to the image.
        ("ship".to_string(), 70, [44, 16, 48, 32]),
        // E lies entirely in the padding: gone.
    ]
    .into_iter()
    .collect();
    assert_eq!(read_instances(&out, "r000c000"), want);

    // --classes keeps only ships.
    let out2 = dir.path().join("ships");
    let mut a2 = a.clone();
    a2.extend(["--classes", "ship"]);
    segment::run_args(&args(&sc, &out2, &a2)).unwrap();
    let want2: BTreeSet<_> = [("ship".to_string(), 70, [44, 16, 48, 32])]
        .into_iter()
        .collect();
    assert_eq!(read_instances(&out2, "r000c000"), want2);
    let mut a3 = a.clone();
    a3.extend(["--classes", "plane"]);
    let e = segment::run_args(&args(&sc, &dir.path().join("x"), &a3))
        .unwrap_err()
        .to_string();
    assert!(e.contains("plane") && e.contains("car, ship"), "{e}");

    // A 128² patch in one 128-px window scaled into the 64² input (gain 0.5): A's box
    // [8,24)² becomes [16,48)², its mask edge at x = 20 moves to 40; B's y-range
    // [12, 20) becomes [24, 40).
    let sc = scene(dir.path(), 128);
    let out = dir.path().join("scaled");
    let mut a: Vec<&str> = RAW.to_vec();
    a.extend(["onnx", "--model", &m, "--window", "128"]);
    segment::run_args(&args(&sc, &out, &a)).unwrap();
    let want: BTreeSet<_> = [
        ("car".to_string(), 90, [16, 16, 40, 48]),
        ("car".to_string(), 80, [80, 24, 112, 40]),
        ("ship".to_string(), 70, [104, 48, 128, 80]),
        ("ship".to_string(), 60, [0, 0, 16, 16]),
    ]
    .into_iter()
    .collect();
    assert_eq!(read_instances(&out, "r000c000"), want);
}

#[test]
fn a_dynamic_input_with_a_huge_imgsz_is_refused() {
    if !ready() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let mut s = spec();
    s["dynamic"] = serde_json::json!(true);
    // 3 × 409600² f32 would be 2 TB: without the bound segment aborts in the allocator.
    s["imgsz"] = serde_json::json!(409600);
    let Some(model) = make_model(dir.path(), "huge.onnx", s) else {
        return;
    };
    let sc = scene(dir.path(), 48);
    let out = dir.path().join("masks");
    let o = Command::new(env!("CARGO_BIN_EXE_segment"))
        .args([
            "--scene",
            sc.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .args(["--backend", "onnx", "--model"])
        .arg(&model)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.starts_with("segment: error:")
            && err.contains("above the limit")
            && err.lines().count() == 1,
        "{err}"
    );
    assert!(!out.exists());
}

#[test]
fn models_without_yolo_seg_shapes_are_refused() {
    if !ready() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let mut s = spec();
    s["rows"] = serde_json::json!(10);
    let Some(model) = make_model(dir.path(), "bad.onnx", s) else {
        return;
    };
    let sc = scene(dir.path(), 48);
    let out = dir.path().join("masks");
    let o = Command::new(env!("CARGO_BIN_EXE_segment"))
        .args([
            "--scene",
            sc.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--backend",
            "onnx",
            "--model",
        ])
        .arg(&model)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.starts_with("segment: error:") && err.contains("YOLO-seg") && err.lines().count() == 1,
        "{err}"
    );
    assert!(!out.exists());
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        2,
        "something half-written"
    );
}

/// A YOLO-seg-shaped model that reports what it was given: anchor j's class score is the
/// mean of the input tensor over region j = `[channel, y0, y1, x0, x1)` (input pixels), and
/// every anchor's box is the same 2×2 px square at the input's centre, so each window
/// yields one candidate per region whose score is that statistic.
const PROBE_MODEL: &str = r#"
import sys, json
import numpy as np
import onnx
from onnx import helper as h, TensorProto as T, numpy_helper as nh
out, spec = sys.argv[1], json.loads(sys.argv[2])
S, regions = spec["size"], spec["regions"]
n = len(regions)
nodes, inits, means = [], [nh.from_array(np.array([1, 2, 3], np.int64), "axes")], []
for j, (c, y0, y1, x0, x1) in enumerate(regions):
    inits += [nh.from_array(np.array([c, y0, x0], np.int64), f"st{j}"),
              nh.from_array(np.array([c + 1, y1, x1], np.int64), f"en{j}")]
    nodes += [h.make_node("Slice", ["images", f"st{j}", f"en{j}", "axes"], [f"r{j}"]),
              h.make_node("ReduceMean", [f"r{j}"], [f"m{j}"], keepdims=1)]
    means.append(f"m{j}")
boxes = np.tile(np.array([S / 2, S / 2, 2, 2], np.float32).reshape(1, 4, 1), (1, 1, n))
inits += [nh.from_array(np.array([1, 1, n], np.int64), "shape"),
          nh.from_array(boxes, "boxes"),
          nh.from_array(np.zeros((1, 1, n), np.float32), "coef"),
          nh.from_array(np.full((1, 1, S // 4, S // 4), -10.0, np.float32), "protos")]
nodes += [h.make_node("Concat", means, ["cat"], axis=3),
          h.make_node("Reshape", ["cat", "shape"], ["scores"]),
          h.make_node("Concat", ["boxes", "scores", "coef"], ["output0"], axis=1),
          h.make_node("Identity", ["protos"], ["output1"])]
g = h.make_graph(nodes, "yolo-seg-probe",
    [h.make_tensor_value_info("images", T.FLOAT, [1, 3, S, S])],
    [h.make_tensor_value_info("output0", T.FLOAT, [1, 6, n]),
     h.make_tensor_value_info("output1", T.FLOAT, [1, 1, S // 4, S // 4])], inits)
m = h.make_model(g, opset_imports=[h.make_opsetid("", 17)])
m.ir_version = 8
h.set_model_props(m, {"names": "{0: 'probe'}", "task": "segment"})
onnx.save(m, out)
"#;

/// One input-pixel probe: the value the model should have received at input pixel
/// (`x`, `y`) of `channel`, in 0..1.
struct Probe {
    channel: usize,
    x: usize,
    y: usize,
    want: f32,
}

/// The statistic of every probe as the model saw it, per window (row-major window order).
fn probe_windows(
    dir: &Path,
    name: &str,
    img: &image::RgbImage,
    window: u32,
    probes: &[Probe],
) -> Option<Vec<Vec<f32>>> {
    let regions: Vec<[usize; 5]> = probes
        .iter()
        .map(|p| [p.channel, p.y, p.y + 1, p.x, p.x + 1])
        .collect();
    let spec = serde_json::json!({ "size": 64, "regions": regions });
    let model = build_model(PROBE_MODEL, dir, name, spec)?;
    // Nothing is dropped: every score passes, no two candidates suppress each other
    // (IoU never reaches 1.5), and central boxes are never cut by a window edge.
    let b = segment::yolo::OnnxBackend::open(
        &model,
        None,
        -1.0,
        1.5,
        Some(window),
        0.5,
        deocclude::onnx::SessionOptions {
            intra_threads: 1,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(b.size, 64);
    let mut per_window: std::collections::BTreeMap<usize, Vec<(usize, f32)>> = Default::default();
    for c in b.candidates(img).unwrap() {
        per_window
            .entry(c.order.0)
            .or_default()
            .push((c.order.1, c.score));
    }
    Some(
        per_window
            .into_values()
            .map(|mut v| {
                v.sort_by_key(|&(j, _)| j);
                assert_eq!(v.len(), probes.len());
                v.into_iter().map(|(_, s)| s).collect()
            })
            .collect(),
    )
}

fn assert_probes(got: &[f32], probes: &[Probe], what: &str) {
    for (g, p) in got.iter().zip(probes) {
        assert!(
            (g - p.want).abs() < 1e-6,
            "{what}: input channel {} at ({}, {}) is {g} ({}/255), expected {} ({}/255)",
            p.channel,
            p.x,
            p.y,
            g * 255.0,
            p.want,
            p.want * 255.0
        );
    }
}

/// The input preparation of the YOLO-seg backend, read back through a model whose outputs
/// are the input values it received (`PROBE_MODEL`):
/// - window placement: a 112² patch with 64-px windows overlapping by half gives windows at
///   0, 32 and 48 (the last flush with the edge) on each axis, and each window's input
///   pixel (i, j) is patch pixel (x0 + i, y0 + j);
/// - RGB order and the /255 scaling: channel 0 holds red, in 0..1;
/// - letterbox: a 48² patch sits centred in the 64² input, the 8-px border holds 114/255;
/// - resize: a 128-px window into the 64² input samples the patch at 2i + 0.5 (pixel
///   centres aligned, bilinear), a 32-px window at i/2 − 0.25 (clamped at the edge).
///
/// Each step was checked to be caught by mutating `Letterbox::input` in
/// `segment/src/yolo.rs` by hand and running this test: the padding value 114 → 0 fails
/// the letterbox probes, `rgb[k] / 255.0` → `rgb[k]` fails every probe, and reading
/// channel `2 - k` (BGR) fails the colour probes.
#[test]
fn the_model_input_is_placed_letterboxed_resized_rgb_and_scaled() {
    if !ready() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    // Red = x, green = y, blue a constant that tells the channels apart: every input pixel
    // says which patch pixel it came from.
    let coords = |n: u32| image::RgbImage::from_fn(n, n, |x, y| image::Rgb([x as u8, y as u8, 7]));
    let px = |v: f32| v / 255.0;

    // Window placement and channel order, gain 1.
    let probes = |x0: usize, y0: usize| -> Vec<Probe> {
        let mut v = vec![];
        for (x, y) in [(0, 0), (63, 0), (0, 63), (63, 63), (17, 41)] {
            v.push(Probe {
                channel: 0,
                x,
                y,
                want: px((x0 + x) as f32),
            });
            v.push(Probe {
                channel: 1,
                x,
                y,
                want: px((y0 + y) as f32),
            });
            v.push(Probe {
                channel: 2,
                x,
                y,
                want: px(7.0),
            });
        }
        v
    };
    let starts = [0usize, 32, 48];
    let all: Vec<Probe> = probes(0, 0);
    let Some(got) = probe_windows(dir.path(), "place.onnx", &coords(112), 64, &all) else {
        return;
    };
    assert_eq!(got.len(), 9, "3 × 3 windows");
    for (k, g) in got.iter().enumerate() {
        let (y0, x0) = (starts[k / 3], starts[k % 3]);
        assert_probes(g, &probes(x0, y0), &format!("window {k} at ({x0}, {y0})"));
    }

    // Letterbox: 48² content at (8, 8) of the 64² input, 114 around it.
    let pad = px(114.0);
    let mut lb = vec![];
    for c in 0..3 {
        for (x, y) in [(0, 0), (7, 30), (56, 30), (30, 63), (63, 63)] {
            lb.push(Probe {
                channel: c,
                x,
                y,
                want: pad,
            });
        }
    }
    for (x, y) in [(8, 8), (55, 55), (20, 50)] {
        lb.push(Probe {
            channel: 0,
            x,
            y,
            want: px((x - 8) as f32),
        });
        lb.push(Probe {
            channel: 1,
            x,
            y,
            want: px((y - 8) as f32),
        });
        lb.push(Probe {
            channel: 2,
            x,
            y,
            want: px(7.0),
        });
    }
    let got = probe_windows(dir.path(), "pad.onnx", &coords(48), 64, &lb).unwrap();
    assert_eq!(got.len(), 1);
    assert_probes(&got[0], &lb, "letterboxed 48² patch");

    // Downscaled: one 128-px window, gain 0.5: input pixel i samples patch 2i + 0.5.
    let mut down = vec![];
    for (x, y) in [(0, 0), (10, 20), (63, 31), (63, 63)] {
        down.push(Probe {
            channel: 0,
            x,
            y,
            want: px(2.0 * x as f32 + 0.5),
        });
        down.push(Probe {
            channel: 1,
            x,
            y,
            want: px(2.0 * y as f32 + 0.5),
        });
    }
    let got = probe_windows(dir.path(), "down.onnx", &coords(128), 128, &down).unwrap();
    assert_eq!(got.len(), 1);
    assert_probes(&got[0], &down, "128-px window in a 64² input");

    // Upscaled: one 32-px window, gain 2: input pixel i samples patch i/2 − 0.25, clamped
    // to [0, 31].
    let src = |i: usize| (i as f32 / 2.0 - 0.25).clamp(0.0, 31.0);
    let mut up = vec![];
    for (x, y) in [(0, 0), (11, 5), (62, 63), (40, 1)] {
        up.push(Probe {
            channel: 0,
            x,
            y,
            want: px(src(x)),
        });
        up.push(Probe {
            channel: 1,
            x,
            y,
            want: px(src(y)),
        });
    }
    let got = probe_windows(dir.path(), "up.onnx", &coords(32), 32, &up).unwrap();
    assert_eq!(got.len(), 1);
    assert_probes(&got[0], &up, "32-px window in a 64² input");
}

/// An oriented-box model (Ultralytics YOLO-OBB layout, `output0` `[1, 4+nc+1, N]`, the
/// angle in the last row) with constant outputs.
const MAKE_OBB_MODEL: &str = r#"
import sys, json
import numpy as np
import onnx
from onnx import helper, TensorProto, numpy_helper
out, spec = sys.argv[1], json.loads(sys.argv[2])
S, nc = spec["size"], spec["nc"]
dets = spec["dets"]
o0 = np.zeros((1, 4 + nc + 1, len(dets)), np.float32)
for j, (cx, cy, w, h, c, s, a) in enumerate(dets):
    o0[0, 0:4, j] = [cx, cy, w, h]
    o0[0, 4 + c, j] = s
    o0[0, 4 + nc, j] = a
nodes = [
    helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0),
    helper.make_node("Mul", ["m", "zero"], ["z"]),
    helper.make_node("Add", ["c0", "z"], ["output0"]),
]
inits = [numpy_helper.from_array(o0, "c0"),
         numpy_helper.from_array(np.zeros((), np.float32), "zero")]
g = helper.make_graph(nodes, "yolo-obb-const",
    [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, S, S])],
    [helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(o0.shape))], inits)
m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
m.ir_version = 8
helper.set_model_props(m, {"names": "{0: 'small vehicle', 1: 'ship'}", "task": "obb", "imgsz": f"[{S}, {S}]"})
onnx.save(m, out)
"#;

/// Oriented boxes decode exactly: the angle from the last row, rotated NMS (probiou) drops
/// a duplicate, and each box becomes the raised pixels inside it (the whole box over flat
/// ground).
#[test]
fn oriented_boxes_decode_exactly_and_keep_the_raised_pixels_inside() {
    if !ready() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    // Input pixels = patch pixels (a 64² patch in a 64² input, gain 1, no padding).
    // A: small vehicle 0.9 over flat ground, 24 × 10 px turned 0.5 rad; its class score
    // sits in row 4, so a decoder reading the angle there turns it 0.9 rad instead.
    // A': a duplicate of A (0.6), half a pixel and 0.02 rad off: suppressed (probiou 0.97).
    // B: ship 0.8, 14 × 12 px turned 0.3 rad round an 8 × 8 px box 1 m high: the box.
    // C: small vehicle 0.2, below --min-score.
    let spec = serde_json::json!({
        "size": 64, "nc": 2,
        "dets": [
            [20.0, 20.0, 24.0, 10.0, 0, 0.9, 0.5],
            [20.5, 20.0, 24.0, 10.0, 0, 0.6, 0.52],
            [44.0, 40.0, 14.0, 12.0, 1, 0.8, 0.3],
            [10.0, 50.0, 8.0, 8.0, 0, 0.2, 0.0],
        ],
    });
    let Some(model) = build_model(MAKE_OBB_MODEL, dir.path(), "obb.onnx", spec) else {
        return;
    };
    let s = Synth {
        boxes: vec![common::BoxObj {
            x0: 4.0,
            y0: 2.0,
            x1: 4.8,
            y1: 2.8,
            h: 1.0,
        }],
        sun: (135.0, 35.0),
        ramp: 0.01,
        shadow_factor: 0.5,
    };
    let sc = dir.path().join("scene");
    s.write_scene(
        &sc,
        Bounds {
            min_x: 0.0,
            min_y: 0.0,
            max_x: 6.4,
            max_y: 6.4,
        },
        0.1,
        64,
        0.0,
    );
    let out = dir.path().join("masks");
    let m = model.display().to_string();
    let mut a: Vec<&str> = RAW.to_vec();
    a.extend(["onnx", "--model", &m]);
    let sum = segment::run_args(&args(&sc, &out, &a)).unwrap();
    let det: Vec<serde_json::Value> =
        deocclude::fsx::read_json(&out.join("detections/r000c000.json")).unwrap();
    let inst = raster::read_gray16(&out.join("instances/r000c000.png")).unwrap();
    let inside = |cx: f64, cy: f64, w: f64, h: f64, t: f64, x: u32, y: u32| {
        let (dx, dy) = (x as f64 + 0.5 - cx, y as f64 + 0.5 - cy);
        let (u, v) = (dx * t.cos() + dy * t.sin(), -dx * t.sin() + dy * t.cos());
        u.abs() <= w / 2.0 && v.abs() <= h / 2.0
    };
    let want_a = |x: u32, y: u32| inside(20.0, 20.0, 24.0, 10.0, 0.5, x, y);
    let want_b = |x: u32, y: u32| (40..48).contains(&x) && (36..44).contains(&y);
    let got: Vec<(String, u32)> = det
        .iter()
        .map(|d| {
            (
                d["class"].as_str().unwrap().to_string(),
                (d["score"].as_f64().unwrap() * 100.0).round() as u32,
            )
        })
        .collect();
    assert_eq!(
        got,
        vec![("small vehicle".to_string(), 90), ("ship".to_string(), 80)],
        "{det:?}"
    );
    for (d, want) in det
        .iter()
        .zip([&want_a as &dyn Fn(u32, u32) -> bool, &want_b])
    {
        let k = d["id"].as_u64().unwrap() as u16;
        let n = inst
            .enumerate_pixels()
            .filter(|(x, y, p)| {
                assert_eq!(p.0[0] == k, want(*x, *y), "instance {k} at {x},{y}");
                p.0[0] == k
            })
            .count();
        assert_eq!(d["area_px"].as_u64().unwrap() as usize, n);
    }
    assert_eq!(sum.objects, 2);
}
