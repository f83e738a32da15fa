//! The bad-input matrix of issue 9, through the real binaries: every reader × every kind of
//! damage (truncated, zero-length, wrong magic, absurd dimensions, NaN/Inf, wrong channel
//! counts, paths that escape their folder) must end with exit code 1, exactly one stderr
//! line `<tool>: error: …` naming the culprit, no panic, no output (not even a hidden
//! staging folder), and a small peak memory (a forged header must not make a stage
//! allocate what it claims). TIFF height16 rasters have no reader in any stage, so they
//! are checked through the library. Every case prints one `| reader | damage | message |`
//! row: docs/reliability.md's table is those rows.

use crate::common;
use common::*;
use deocclude::mesh::{self, Material, Mesh, Primitive, Texture, TextureRef, Wrap};
use deocclude::raster::{self, HeightMap};
use image::{GrayImage, Luma, Rgb, RgbImage, RgbaImage};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// Peak resident memory any refusal may take (KiB). A stage that starts to honour a
/// forged 100000² header or 4 GiB buffer goes far past it.
const MAX_REFUSAL_RSS_KB: u64 = 200 * 1024;

// ---------------------------------------------------------------------------------------
// The valid inputs every case damages one thing of.

/// A 20×20 m textured ground with a 4×4 m box 3 m tall in the middle.
fn base_mesh() -> Mesh {
    let mut positions = vec![];
    let mut uv0 = vec![];
    let mut indices = vec![];
    let n = 11u32;
    for j in 0..n {
        for i in 0..n {
            let (x, y) = (i as f32 * 2.0, j as f32 * 2.0);
            positions.push([x, y, 0.0]);
            uv0.push([x / 20.0, 1.0 - y / 20.0]);
        }
    }
    for j in 0..n - 1 {
        for i in 0..n - 1 {
            let a = j * n + i;
            let (b, c, d) = (a + 1, a + n + 1, a + n);
            indices.push([a, b, c]);
            indices.push([a, c, d]);
        }
    }
    let k = positions.len() as u32;
    for (x, y) in [(8.0, 8.0), (12.0, 8.0), (12.0, 12.0), (8.0, 12.0)] {
        positions.push([x, y, 3.0]);
        uv0.push([x / 20.0, 1.0 - y / 20.0]);
    }
    indices.push([k, k + 1, k + 2]);
    indices.push([k, k + 2, k + 3]);
    let tex = RgbaImage::from_fn(8, 8, |x, y| {
        let v = if (x + y) % 2 == 0 { 200 } else { 90 };
        image::Rgba([v, v, 120, 255])
    });
    Mesh {
        origin: [0.0; 3],
        primitives: vec![Primitive {
            positions,
            uv0: Some(uv0),
            indices,
            material: Some(0),
            ..Default::default()
        }],
        materials: vec![Material {
            base_color_texture: Some(TextureRef {
                image: 0,
                tex_coord: 0,
                wrap_s: Wrap::Repeat,
                wrap_t: Wrap::Repeat,
            }),
            ..Default::default()
        }],
        images: vec![Texture {
            name: None,
            image: tex,
        }],
        extras: None,
    }
}

/// The same mesh as OBJ text (Z up), with `mtllib m.mtl` / `usemtl a`.
fn obj_text(m: &Mesh) -> String {
    let p = &m.primitives[0];
    let mut s = String::from("mtllib m.mtl\n");
    for v in &p.positions {
        s += &format!("v {} {} {}\n", v[0], v[1], v[2]);
    }
    for t in p.uv0.as_ref().unwrap() {
        s += &format!("vt {} {}\n", t[0], 1.0 - t[1]);
    }
    s += "usemtl a\n";
    for f in &p.indices {
        let [a, b, c] = f.map(|i| i + 1);
        s += &format!("f {a}/{a} {b}/{b} {c}/{c}\n");
    }
    s
}

/// The same mesh as a textured ASCII PLY (OpenMVS style: per-face `texcoord`, the image
/// named in `comment TextureFile t.png`).
fn ply_text(m: &Mesh) -> String {
    let p = &m.primitives[0];
    let uv = p.uv0.as_ref().unwrap();
    let mut s = format!(
        "ply\nformat ascii 1.0\ncomment TextureFile t.png\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\nelement face {}\n\
         property list uchar int vertex_indices\nproperty list uchar float texcoord\nend_header\n",
        p.positions.len(),
        p.indices.len()
    );
    for v in &p.positions {
        s += &format!("{} {} {}\n", v[0], v[1], v[2]);
    }
    for f in &p.indices {
        let t: Vec<String> = f
            .iter()
            .map(|&i| format!("{} {}", uv[i as usize][0], 1.0 - uv[i as usize][1]))
            .collect();
        s += &format!("3 {} {} {} 6 {}\n", f[0], f[1], f[2], t.join(" "));
    }
    s
}

/// `base/`: mesh.glb, mesh.gltf + mesh.bin, mesh.obj + m.mtl + t.png, mesh.ply, scene/, masks/,
/// inpainted/, and model.onnx when Python has `onnx`. Built once per test binary.
fn base() -> &'static Path {
    static BASE: OnceLock<PathBuf> = OnceLock::new();
    BASE.get_or_init(|| {
        let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join("bad_input_base");
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        let m = base_mesh();
        mesh::glb::write(&d.join("mesh.glb"), &m).unwrap();
        let (mut j, bin) = glb_split(&std::fs::read(d.join("mesh.glb")).unwrap());
        j["buffers"][0]["uri"] = json!("mesh.bin");
        std::fs::write(d.join("mesh.bin"), &bin).unwrap();
        std::fs::write(d.join("mesh.gltf"), j.to_string()).unwrap();
        std::fs::write(d.join("mesh.obj"), obj_text(&m)).unwrap();
        std::fs::write(d.join("mesh.ply"), ply_text(&m)).unwrap();
        std::fs::write(d.join("m.mtl"), "newmtl a\nKd 1 1 1\nmap_Kd t.png\n").unwrap();
        let t = RgbImage::from_fn(8, 8, |x, y| Rgb([(x * 30) as u8, (y * 30) as u8, 99]));
        raster::write_png(&d.join("t.png"), &t).unwrap();
        run_ok(
            stage("bev-render")
                .arg("--mesh")
                .arg(d.join("mesh.glb"))
                .arg("--out")
                .arg(d.join("scene"))
                .args(["--gsd", "0.5", "--patch-size", "32"]),
        );
        let mut seg = stage("segment");
        seg.args(["--ground-window", "12"]);
        segment_in(seg, &d);
        inpaint_in(stage("inpaint"), &d);
        if let Some(e) = make_onnx(&d.join("model.onnx"), &[1, 3, 64, 64]) {
            // onnx_models() reports it as its reason to skip.
            std::fs::write(d.join("model.why"), &e).unwrap();
        }
        d
    })
}

/// Builds a YOLO-seg-shaped ONNX model with input `shape` (outputs are constants).
fn make_onnx(out: &Path, shape: &[i64]) -> Option<String> {
    const SCRIPT: &str = r#"
import sys, json
import numpy as np
import onnx
from onnx import helper, TensorProto, numpy_helper
out, shape = sys.argv[1], json.loads(sys.argv[2])
nodes = [
    helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0),
    helper.make_node("Mul", ["m", "zero"], ["z"]),
    helper.make_node("Add", ["c0", "z"], ["output0"]),
    helper.make_node("Add", ["c1", "z"], ["output1"]),
]
inits = [numpy_helper.from_array(np.zeros((1, 37, 1), np.float32), "c0"),
         numpy_helper.from_array(np.full((1, 32, 16, 16), -10.0, np.float32), "c1"),
         numpy_helper.from_array(np.zeros((), np.float32), "zero")]
g = helper.make_graph(nodes, "yolo-seg-const",
    [helper.make_tensor_value_info("images", TensorProto.FLOAT, shape)],
    [helper.make_tensor_value_info("output0", TensorProto.FLOAT, ["b", "r", "n"]),
     helper.make_tensor_value_info("output1", TensorProto.FLOAT, ["b", "k", "h", "w"])], inits)
m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
m.ir_version = 8
helper.set_model_props(m, {"names": "{0: 'car'}", "task": "segment"})
onnx.save(m, out)
"#;
    if !deocclude::onnx::available() {
        return Some("ONNX Runtime is not available".into());
    }
    let o = Command::new(python())
        .arg("-c")
        .arg(SCRIPT)
        .arg(out)
        .arg(serde_json::to_string(shape).unwrap())
        .output();
    let o = match o {
        Ok(o) => o,
        Err(e) => return Some(format!("cannot run {}: {e}", python())),
    };
    (!o.status.success()).then(|| {
        format!(
            "{} could not build it: {}",
            python(),
            String::from_utf8_lossy(&o.stderr)
                .lines()
                .last()
                .unwrap_or("")
        )
    })
}

// ---------------------------------------------------------------------------------------
// Byte surgery.

fn glb_split(b: &[u8]) -> (Value, Vec<u8>) {
    let u32_at = |i: usize| u32::from_le_bytes(b[i..i + 4].try_into().unwrap()) as usize;
    let jlen = u32_at(12);
    let json: Value = serde_json::from_slice(&b[20..20 + jlen]).unwrap();
    let bstart = 20 + jlen;
    let bin = if bstart + 8 <= b.len() {
        let blen = u32_at(bstart);
        b[bstart + 8..bstart + 8 + blen].to_vec()
    } else {
        vec![]
    };
    (json, bin)
}

fn glb_join(json: &Value, bin: &[u8]) -> Vec<u8> {
    let mut j = json.to_string().into_bytes();
    while !j.len().is_multiple_of(4) {
        j.push(b' ');
    }
    let mut bin = bin.to_vec();
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let total = 12 + 8 + j.len() + if bin.is_empty() { 0 } else { 8 + bin.len() };
    let mut out = b"glTF".to_vec();
    out.extend(2u32.to_le_bytes());
    out.extend((total as u32).to_le_bytes());
    out.extend((j.len() as u32).to_le_bytes());
    out.extend(b"JSON");
    out.extend(j);
    if !bin.is_empty() {
        out.extend((bin.len() as u32).to_le_bytes());
        out.extend(b"BIN\0");
        out.extend(bin);
    }
    out
}

fn crc32(data: &[u8]) -> u32 {
    let mut c = 0xffff_ffffu32;
    for &b in data {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xedb8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// A PNG whose IHDR claims `w`×`h` RGB8 pixels, with an empty IDAT.
fn png_header(w: u32, h: u32) -> Vec<u8> {
    let mut png = vec![0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];
    let mut ihdr = b"IHDR".to_vec();
    ihdr.extend(w.to_be_bytes());
    ihdr.extend(h.to_be_bytes());
    ihdr.extend([8, 2, 0, 0, 0]);
    png.extend(13u32.to_be_bytes());
    png.extend(&ihdr);
    png.extend(crc32(&ihdr).to_be_bytes());
    for chunk in [&b"IDAT"[..], &b"IEND"[..]] {
        png.extend(0u32.to_be_bytes());
        png.extend(chunk);
        png.extend(crc32(chunk).to_be_bytes());
    }
    png
}

/// An EXR's bytes with its dataWindow (and displayWindow) set to `w`×`h`.
fn exr_with_size(bytes: &[u8], w: i32, h: i32) -> Vec<u8> {
    let mut b = bytes.to_vec();
    for name in [&b"dataWindow\0box2i\0"[..], &b"displayWindow\0box2i\0"[..]] {
        let at = b
            .windows(name.len())
            .position(|x| x == name)
            .expect("EXR attribute")
            + name.len()
            + 4;
        for (k, v) in [0, 0, w - 1, h - 1].into_iter().enumerate() {
            b[at + 4 * k..at + 4 * k + 4].copy_from_slice(&v.to_le_bytes());
        }
    }
    b
}

/// A TIFF's bytes with ImageWidth/ImageLength set to `v` (little-endian TIFFs only).
fn tiff_with_size(bytes: &[u8], v: u16) -> Vec<u8> {
    let mut b = bytes.to_vec();
    assert_eq!(&b[..4], b"II*\0");
    let ifd = u32::from_le_bytes(b[4..8].try_into().unwrap()) as usize;
    let n = u16::from_le_bytes(b[ifd..ifd + 2].try_into().unwrap()) as usize;
    for e in 0..n {
        let at = ifd + 2 + 12 * e;
        let tag = u16::from_le_bytes(b[at..at + 2].try_into().unwrap());
        if tag == 256 || tag == 257 {
            b[at + 8..at + 12].copy_from_slice(&[0; 4]);
            b[at + 8..at + 10].copy_from_slice(&v.to_le_bytes());
        }
    }
    b
}

fn half(p: &Path) {
    let b = std::fs::read(p).unwrap();
    std::fs::write(p, &b[..b.len() / 2]).unwrap();
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let t = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &t);
        } else {
            std::fs::copy(e.path(), t).unwrap();
        }
    }
}

fn edit_json(p: &Path, f: impl FnOnce(&mut Value)) {
    let mut v: Value = serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(p, serde_json::to_vec_pretty(&v).unwrap()).unwrap();
}

fn symlink(target: &Path, link: &Path) {
    let _ = std::fs::remove_file(link);
    std::os::unix::fs::symlink(target, link).unwrap();
}

// ---------------------------------------------------------------------------------------
// Running a case.

/// One row of the matrix: the refusal it produced, or why it is wrong.
struct Outcome {
    reader: &'static str,
    damage: String,
    result: Result<String, String>,
}

/// Marks a case that is deliberately read (see the row's note), not refused.
const ACCEPTED: &str = "<accepted>";

/// Runs `tool` with `args` (its output path is `out`) and checks it refused cleanly, or,
/// when `expect` is `[ACCEPTED, note]`, that it succeeded and wrote a valid output.
fn refusal(
    tool: &str,
    args: &[&std::ffi::OsStr],
    out: &Path,
    expect: &[&str],
) -> Result<String, String> {
    if expect.first() == Some(&ACCEPTED) {
        let o = Command::new(bin(tool))
            .arg("--quiet")
            .args(args)
            .output()
            .map_err(|e| format!("cannot run {tool}: {e}"))?;
        if !o.status.success() {
            return Err(format!(
                "meant to be accepted, failed: {}",
                String::from_utf8_lossy(&o.stderr)
            ));
        }
        let valid = match tool {
            "bev-render" => deocclude::manifest::Scene::open(out).map(|_| ()),
            _ => deocclude::manifest::StageManifest::open(out, "masks", None).map(|_| ()),
        };
        valid.map_err(|e| format!("accepted but wrote an invalid output: {e}"))?;
        return Ok(format!("accepted: {}", expect.get(1).unwrap_or(&"")));
    }
    let rss = out.with_extension("rss");
    let mut c = if Path::new("/usr/bin/time").is_file() {
        let mut c = Command::new("/usr/bin/time");
        c.args(["-f", "%M", "-o"]).arg(&rss).arg(bin(tool));
        c
    } else {
        Command::new(bin(tool))
    };
    c.arg("--quiet").args(args);
    let o = c.output().map_err(|e| format!("cannot run {tool}: {e}"))?;
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
    if o.status.code() != Some(1) {
        return Err(format!("exit status {} (want 1); stderr: {err}", o.status));
    }
    if err.contains("panicked") || err.contains("RUST_BACKTRACE") {
        return Err(format!("panic: {err}"));
    }
    let prefix = format!("{tool}: error: ");
    if lines.len() != 1 || !lines[0].starts_with(&prefix) {
        return Err(format!("want one line `{prefix}…`, got: {err}"));
    }
    for e in expect {
        if !lines[0].contains(e) {
            return Err(format!("message lacks {e:?}: {}", lines[0]));
        }
    }
    if out.exists() {
        return Err(format!("{} was written", out.display()));
    }
    let name = out.file_name().unwrap().to_string_lossy().into_owned();
    let parent = out.parent().unwrap();
    if let Some(left) = std::fs::read_dir(parent)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .find(|n| n.starts_with(&format!(".{name}.")))
    {
        return Err(format!("left {left} behind"));
    }
    if let Ok(kb) = std::fs::read_to_string(&rss) {
        let kb: u64 = kb.trim().lines().last().unwrap_or("0").parse().unwrap_or(0);
        if kb > MAX_REFUSAL_RSS_KB {
            return Err(format!("peak memory {kb} KiB for a refusal"));
        }
    }
    let msg = lines[0][prefix.len()..].to_string();
    // Temp paths make the table unreadable: keep the file name only.
    Ok(msg.replace(&format!("{}/", parent.display()), ""))
}

/// Prints the rows and fails with every wrong one.
fn report(rows: Vec<Outcome>) {
    let mut bad = vec![];
    for r in &rows {
        match &r.result {
            Ok(m) => eprintln!(
                "| {} | {} | {} |",
                r.reader,
                r.damage,
                m.replace('|', "\\|")
            ),
            Err(e) => {
                eprintln!("| {} | {} | WRONG: {e} |", r.reader, r.damage);
                bad.push(format!("{} / {}: {e}", r.reader, r.damage));
            }
        }
    }
    assert!(
        bad.is_empty(),
        "{} bad cases:\n{}",
        bad.len(),
        bad.join("\n")
    );
}

fn os<S: AsRef<std::ffi::OsStr> + ?Sized>(s: &S) -> &std::ffi::OsStr {
    s.as_ref()
}

/// A fresh case folder holding a copy of the base `dirs`.
fn case(tmp: &Path, n: usize, dirs: &[&str]) -> PathBuf {
    let d = tmp.join(format!("case{n:02}"));
    std::fs::create_dir_all(&d).unwrap();
    for x in dirs {
        let from = base().join(x);
        if from.is_dir() {
            copy_dir(&from, &d.join(x));
        } else {
            std::fs::copy(&from, d.join(x)).unwrap();
        }
    }
    d
}

/// segment on `d/scene` (writing `d/out`).
fn run_segment(d: &Path, expect: &[&str]) -> Result<String, String> {
    let (s, o) = (d.join("scene"), d.join("out"));
    refusal(
        "segment",
        &[
            os("--scene"),
            os(&s),
            os("--out"),
            os(&o),
            os("--ground-window"),
            os("12"),
        ],
        &o,
        expect,
    )
}

/// inpaint on `d/scene` + `d/masks` (writing `d/out`).
fn run_inpaint(d: &Path, expect: &[&str]) -> Result<String, String> {
    let (s, m, o) = (d.join("scene"), d.join("masks"), d.join("out"));
    refusal(
        "inpaint",
        &[
            os("--scene"),
            os(&s),
            os("--masks"),
            os(&m),
            os("--out"),
            os(&o),
        ],
        &o,
        expect,
    )
}

/// bev-render on `d/<mesh>` (writing `d/out`).
fn run_bev(d: &Path, mesh: &str, expect: &[&str]) -> Result<String, String> {
    let (m, o) = (d.join(mesh), d.join("out"));
    refusal(
        "bev-render",
        &[
            os("--mesh"),
            os(&m),
            os("--out"),
            os(&o),
            os("--gsd"),
            os("0.5"),
            os("--patch-size"),
            os("32"),
        ],
        &o,
        expect,
    )
}

// ---------------------------------------------------------------------------------------
// The matrix.

type Damage = (&'static str, Box<dyn Fn(&Path)>);

#[test]
fn scene_manifest() {
    let tmp = tempfile::tempdir().unwrap();
    let m = |d: &Path| d.join("scene/manifest.json");
    let outside = tmp.path().join("outside.png");
    std::fs::copy(base().join("scene/color/r000c000.png"), &outside).unwrap();
    let list: Vec<Damage> = vec![
        ("truncated", Box::new(move |d| half(&m(d)))),
        (
            "zero-length",
            Box::new(move |d| std::fs::write(m(d), b"").unwrap()),
        ),
        (
            "wrong magic (a PNG)",
            Box::new(move |d| std::fs::write(m(d), png_header(4, 4)).unwrap()),
        ),
        (
            "absurd patch_size (100000)",
            Box::new(move |d| {
                edit_json(&m(d), |v| {
                    v["grid"]["patch_size"] = json!(100_000);
                    for p in v["patches"].as_array_mut().unwrap() {
                        p["width"] = json!(100_000);
                        p["height"] = json!(100_000);
                    }
                })
            }),
        ),
        (
            "absurd grid (65536×65536 patches)",
            Box::new(move |d| {
                edit_json(&m(d), |v| {
                    v["grid"]["rows"] = json!(65536);
                    v["grid"]["cols"] = json!(65536);
                })
            }),
        ),
        (
            "Inf gsd (1e999)",
            Box::new(move |d| {
                let s = std::fs::read_to_string(m(d)).unwrap();
                let s = s.replacen("\"gsd\": 0.5", "\"gsd\": 1e999", 1);
                std::fs::write(m(d), s).unwrap()
            }),
        ),
        (
            "NaN literal",
            Box::new(move |d| {
                let s = std::fs::read_to_string(m(d)).unwrap();
                std::fs::write(m(d), s.replacen("\"gsd\": 0.5", "\"gsd\": NaN", 1)).unwrap()
            }),
        ),
        (
            "negative gsd",
            Box::new(move |d| edit_json(&m(d), |v| v["grid"]["gsd"] = json!(-0.5))),
        ),
        (
            "height_min > height_max",
            Box::new(move |d| {
                edit_json(&m(d), |v| {
                    v["height_min"] = json!(10.0);
                    v["height_max"] = json!(-10.0);
                })
            }),
        ),
        (
            "wrong count (view matrix of 15 numbers)",
            Box::new(move |d| {
                edit_json(&m(d), |v| {
                    v["patches"][0]["view"].as_array_mut().unwrap().pop();
                })
            }),
        ),
        (
            "patch missing from the list",
            Box::new(move |d| {
                edit_json(&m(d), |v| {
                    v["patches"].as_array_mut().unwrap().pop();
                })
            }),
        ),
        (
            "absolute path /etc/passwd",
            Box::new(move |d| {
                edit_json(&m(d), |v| {
                    v["patches"][0]["files"]["color"] = json!("/etc/passwd")
                })
            }),
        ),
        (
            "`..` path",
            Box::new(move |d| {
                edit_json(&m(d), |v| {
                    v["patches"][0]["files"]["color"] = json!("../outside.png")
                })
            }),
        ),
        (
            "file symlinked outside",
            Box::new(move |d| symlink(&outside, &d.join("scene/color/r000c000.png"))),
        ),
        (
            "folder symlinked outside",
            Box::new(move |d| {
                let c = d.join("scene/color");
                std::fs::rename(&c, d.join("color-moved")).unwrap();
                symlink(&d.join("color-moved"), &c);
            }),
        ),
        (
            "other contract version (2)",
            Box::new(move |d| edit_json(&m(d), |v| v["version"] = json!(2))),
        ),
    ];
    let expect: &[&[&str]] = &[
        &["manifest.json"],
        &["manifest.json"],
        &["manifest.json"],
        &["manifest.json", "patch_size"],
        &["manifest.json"],
        &["manifest.json"],
        &["manifest.json"],
        &["manifest.json", "gsd"],
        &["manifest.json", "height_min"],
        &["manifest.json"],
        &["manifest.json", "patches"],
        &["/etc/passwd", "absolute"],
        &["..", "escapes"],
        &["symlink"],
        &["symlink"],
        &["version"],
    ];
    let mut rows = vec![];
    for (n, ((what, f), exp)) in list.iter().zip(expect).enumerate() {
        let d = case(tmp.path(), n, &["scene"]);
        f(&d);
        rows.push(Outcome {
            reader: "scene manifest (segment)",
            damage: what.to_string(),
            result: run_segment(&d, exp),
        });
    }
    report(rows);
}

#[test]
fn stage_manifest() {
    let tmp = tempfile::tempdir().unwrap();
    let m = |d: &Path| d.join("masks/manifest.json");
    let outside = tmp.path().join("outside.png");
    std::fs::copy(
        base()
            .join("masks")
            .join(first_file(&base().join("masks"), "mask")),
        &outside,
    )
    .unwrap();
    let mask_rel = first_file(&base().join("masks"), "mask");
    let mask_rel2 = mask_rel.clone();
    let list: Vec<Damage> = vec![
        ("truncated", Box::new(move |d| half(&m(d)))),
        (
            "zero-length",
            Box::new(move |d| std::fs::write(m(d), b"").unwrap()),
        ),
        (
            "wrong magic (a PNG)",
            Box::new(move |d| std::fs::write(m(d), png_header(4, 4)).unwrap()),
        ),
        (
            "Inf version (1e999)",
            Box::new(move |d| {
                let s = std::fs::read_to_string(m(d)).unwrap();
                std::fs::write(m(d), s.replacen("\"version\": 1", "\"version\": 1e999", 1)).unwrap()
            }),
        ),
        (
            "wrong kind",
            Box::new(move |d| edit_json(&m(d), |v| v["kind"] = json!("inpainted"))),
        ),
        (
            "a scene patch missing",
            Box::new(move |d| {
                edit_json(&m(d), |v| {
                    v["patches"].as_array_mut().unwrap().pop();
                })
            }),
        ),
        (
            "patch id `../x`",
            Box::new(move |d| edit_json(&m(d), |v| v["patches"][0]["id"] = json!("../x"))),
        ),
        (
            "absolute path /etc/passwd",
            Box::new(move |d| {
                edit_json(&m(d), |v| {
                    v["patches"][0]["files"]["mask"] = json!("/etc/passwd")
                })
            }),
        ),
        (
            "`..` path",
            Box::new(move |d| {
                edit_json(&m(d), |v| {
                    v["patches"][0]["files"]["mask"] = json!("../outside.png")
                })
            }),
        ),
        (
            "file symlinked outside",
            Box::new(move |d| symlink(&outside, &d.join("masks").join(&mask_rel))),
        ),
        (
            "file missing",
            Box::new(move |d| std::fs::remove_file(d.join("masks").join(&mask_rel2)).unwrap()),
        ),
    ];
    let expect: &[&[&str]] = &[
        &["manifest.json"],
        &["manifest.json"],
        &["manifest.json"],
        &["manifest.json"],
        &["manifest.json", "kind"],
        &["manifest.json"],
        &["manifest.json", "../x"],
        &["/etc/passwd", "absolute"],
        &["..", "escapes"],
        &["symlink"],
        &[".png"],
    ];
    let mut rows = vec![];
    for (n, ((what, f), exp)) in list.iter().zip(expect).enumerate() {
        let d = case(tmp.path(), n, &["scene", "masks"]);
        f(&d);
        rows.push(Outcome {
            reader: "stage manifest (inpaint --masks)",
            damage: what.to_string(),
            result: run_inpaint(&d, exp),
        });
    }
    report(rows);
}

/// The relative path of patch 0's `key` file in a stage folder.
fn first_file(dir: &Path, key: &str) -> String {
    let v: Value =
        serde_json::from_slice(&std::fs::read(dir.join("manifest.json")).unwrap()).unwrap();
    v["patches"][0]["files"][key].as_str().unwrap().to_string()
}

/// Accessor index of attribute `attr` ("POSITION", …) of primitive 0.
fn attr_accessor(j: &Value, attr: &str) -> usize {
    j["meshes"][0]["primitives"][0]["attributes"][attr]
        .as_u64()
        .unwrap() as usize
}

fn edit_glb(p: &Path, f: impl FnOnce(&mut Value, &mut Vec<u8>)) {
    let (mut j, mut bin) = glb_split(&std::fs::read(p).unwrap());
    f(&mut j, &mut bin);
    std::fs::write(p, glb_join(&j, &bin)).unwrap();
}

/// Sets the first POSITION x to `v` in a GLB.
fn glb_position(p: &Path, v: f32) {
    edit_glb(p, |j, bin| {
        let a = attr_accessor(j, "POSITION");
        let view = j["accessors"][a]["bufferView"].as_u64().unwrap() as usize;
        let off = j["bufferViews"][view]["byteOffset"].as_u64().unwrap_or(0) as usize
            + j["accessors"][a]["byteOffset"].as_u64().unwrap_or(0) as usize;
        bin[off..off + 4].copy_from_slice(&v.to_le_bytes());
    })
}

#[test]
fn gltf_and_glb() {
    let tmp = tempfile::tempdir().unwrap();
    let g = |d: &Path| d.join("mesh.glb");
    let t = |d: &Path| d.join("mesh.gltf");
    let outside = tmp.path().join("outside.bin");
    std::fs::copy(base().join("mesh.bin"), &outside).unwrap();
    let outside_abs = outside.display().to_string();
    let outside_link = outside.clone();
    let huge_png = png_header(100_000, 100_000);
    #[allow(clippy::type_complexity)]
    let list: Vec<(&str, &str, Box<dyn Fn(&Path)>, &[&str])> = vec![
        (
            "GLB truncated",
            "mesh.glb",
            Box::new(move |d| half(&g(d))),
            &["mesh.glb", "truncated"],
        ),
        (
            "GLB zero-length",
            "mesh.glb",
            Box::new(move |d| std::fs::write(g(d), b"").unwrap()),
            &["mesh.glb", "empty"],
        ),
        (
            "GLB wrong magic",
            "mesh.glb",
            Box::new(move |d| std::fs::write(g(d), png_header(4, 4)).unwrap()),
            &["mesh.glb", "magic"],
        ),
        (
            "glTF JSON truncated",
            "mesh.gltf",
            Box::new(move |d| half(&t(d))),
            &["mesh.gltf", "JSON"],
        ),
        (
            "GLB buffer claims 4 GiB",
            "mesh.glb",
            Box::new(move |d| {
                edit_glb(&g(d), |j, _| {
                    j["buffers"][0]["byteLength"] = json!(4u64 << 30)
                })
            }),
            &["mesh.glb", "byteLength"],
        ),
        (
            "GLB buffer claims 5 GiB",
            "mesh.glb",
            Box::new(move |d| {
                edit_glb(&g(d), |j, _| {
                    j["buffers"][0]["byteLength"] = json!(5u64 << 30)
                })
            }),
            &["mesh.glb", "limit"],
        ),
        (
            "accessor claims 300M VEC3 (3.6 GB)",
            "mesh.glb",
            Box::new(move |d| {
                edit_glb(&g(d), |j, _| {
                    let a = attr_accessor(j, "POSITION");
                    j["accessors"][a]["count"] = json!(300_000_000u64);
                })
            }),
            &["mesh.glb"],
        ),
        (
            "accessor claims 2^30 VEC3 (12 GiB)",
            "mesh.glb",
            Box::new(move |d| {
                edit_glb(&g(d), |j, _| {
                    let a = attr_accessor(j, "POSITION");
                    j["accessors"][a]["count"] = json!(1u64 << 30);
                })
            }),
            &["mesh.glb", "limit"],
        ),
        (
            "embedded texture PNG claims 100000²",
            "mesh.glb",
            Box::new(move |d| {
                edit_glb(&g(d), |j, bin| {
                    let v = j["images"][0]["bufferView"].as_u64().unwrap() as usize;
                    let off = bin.len().next_multiple_of(4);
                    bin.resize(off, 0);
                    bin.extend(&huge_png);
                    j["bufferViews"][v]["byteOffset"] = json!(off);
                    j["bufferViews"][v]["byteLength"] = json!(huge_png.len());
                    j["buffers"][0]["byteLength"] = json!(bin.len());
                })
            }),
            &["image 0", "limit"],
        ),
        (
            "NaN vertex position",
            "mesh.glb",
            Box::new(move |d| glb_position(&g(d), f32::NAN)),
            &["mesh.glb", "non-finite"],
        ),
        (
            "Inf vertex position",
            "mesh.glb",
            Box::new(move |d| glb_position(&g(d), f32::INFINITY)),
            &["mesh.glb", "non-finite"],
        ),
        (
            "wrong channel count (POSITION as VEC2)",
            "mesh.glb",
            Box::new(move |d| {
                edit_glb(&g(d), |j, _| {
                    let a = attr_accessor(j, "POSITION");
                    j["accessors"][a]["type"] = json!("VEC2");
                })
            }),
            &["mesh.glb"],
        ),
        (
            "wrong channel count (TEXCOORD_0 as VEC3)",
            "mesh.glb",
            Box::new(move |d| {
                edit_glb(&g(d), |j, _| {
                    let a = attr_accessor(j, "TEXCOORD_0");
                    j["accessors"][a]["type"] = json!("VEC3");
                })
            }),
            &["mesh.glb"],
        ),
        (
            "index out of range",
            "mesh.glb",
            Box::new(move |d| {
                edit_glb(&g(d), |j, bin| {
                    let a = j["meshes"][0]["primitives"][0]["indices"].as_u64().unwrap() as usize;
                    let view = j["accessors"][a]["bufferView"].as_u64().unwrap() as usize;
                    let off = j["bufferViews"][view]["byteOffset"].as_u64().unwrap_or(0) as usize;
                    bin[off..off + 4].copy_from_slice(&u32::MAX.to_le_bytes());
                })
            }),
            &["mesh.glb", "out of range"],
        ),
        (
            "buffer URI absolute",
            "mesh.gltf",
            Box::new(move |d| edit_json(&t(d), |v| v["buffers"][0]["uri"] = json!(outside_abs))),
            &["mesh.gltf", "absolute"],
        ),
        (
            "buffer URI `..`",
            "mesh.gltf",
            Box::new(move |d| {
                edit_json(&t(d), |v| v["buffers"][0]["uri"] = json!("../outside.bin"))
            }),
            &["mesh.gltf", ".."],
        ),
        (
            "buffer URI `%2e%2e/` (escaped `..`)",
            "mesh.gltf",
            Box::new(move |d| {
                edit_json(&t(d), |v| {
                    v["buffers"][0]["uri"] = json!("%2e%2e/outside.bin")
                })
            }),
            &["mesh.gltf", ".."],
        ),
        (
            "buffer URI file:///etc/passwd",
            "mesh.gltf",
            Box::new(move |d| {
                edit_json(&t(d), |v| {
                    v["buffers"][0]["uri"] = json!("file:///etc/passwd")
                })
            }),
            &["mesh.gltf", "file:"],
        ),
        (
            "buffer file symlinked outside",
            "mesh.gltf",
            Box::new(move |d| symlink(&outside_link, &d.join("mesh.bin"))),
            &["mesh.gltf", "symlink"],
        ),
        (
            "image URI `..`",
            "mesh.gltf",
            Box::new(move |d| {
                edit_json(&t(d), |v| {
                    let img = &mut v["images"][0];
                    img.as_object_mut().unwrap().remove("bufferView");
                    img.as_object_mut().unwrap().remove("mimeType");
                    img["uri"] = json!("../t.png");
                })
            }),
            &["mesh.gltf", ".."],
        ),
        (
            "buffer file missing",
            "mesh.gltf",
            Box::new(move |d| std::fs::remove_file(d.join("mesh.bin")).unwrap()),
            &["mesh.gltf", "mesh.bin"],
        ),
    ];
    let mut rows = vec![];
    for (n, (what, file, f, exp)) in list.iter().enumerate() {
        let d = case(tmp.path(), n, &["mesh.glb", "mesh.gltf", "mesh.bin"]);
        f(&d);
        rows.push(Outcome {
            reader: "glTF/GLB (bev-render --mesh)",
            damage: what.to_string(),
            result: run_bev(&d, file, exp),
        });
    }
    report(rows);
}

#[test]
fn obj_and_mtl() {
    let tmp = tempfile::tempdir().unwrap();
    let o = |d: &Path| d.join("mesh.obj");
    let outside = tmp.path().join("outside.mtl");
    std::fs::copy(base().join("m.mtl"), &outside).unwrap();
    let outside_abs = outside.display().to_string();
    let outside_link = outside.clone();
    let edit = |d: &Path, f: &dyn Fn(String) -> String| {
        let s = std::fs::read_to_string(o(d)).unwrap();
        std::fs::write(o(d), f(s)).unwrap();
    };
    #[allow(clippy::type_complexity)]
    let list: Vec<(&str, Box<dyn Fn(&Path)>, &[&str])> = vec![
        (
            "truncated inside the vertex list",
            Box::new(move |d| {
                let s = std::fs::read_to_string(o(d)).unwrap();
                std::fs::write(o(d), &s[..s.find("vt ").unwrap() / 2]).unwrap()
            }),
            &["mesh.obj"],
        ),
        (
            "truncated inside a face line",
            Box::new(move |d| {
                let s = std::fs::read_to_string(o(d)).unwrap();
                let f = s.rfind("\nf ").unwrap();
                std::fs::write(o(d), format!("{}\nf 1/1 2/", &s[..f])).unwrap()
            }),
            &[
                ACCEPTED,
                "a cut text OBJ is a shorter OBJ; the faces before the cut are read, the two-vertex stub is dropped",
            ],
        ),
        (
            "zero-length",
            Box::new(move |d| std::fs::write(o(d), b"").unwrap()),
            &["mesh.obj"],
        ),
        (
            "wrong magic (binary: a GLB)",
            Box::new(move |d| {
                std::fs::copy(base().join("mesh.glb"), o(d))
                    .map(|_| ())
                    .unwrap()
            }),
            &["mesh.obj"],
        ),
        (
            "absurd index (f 1 2 4294967295)",
            Box::new(move |d| edit(d, &|s| s + "f 1 2 4294967295\n")),
            &["mesh.obj"],
        ),
        (
            "absurd index (f 1 2 99999999999999999999)",
            Box::new(move |d| edit(d, &|s| s + "f 1 2 99999999999999999999\n")),
            &["mesh.obj"],
        ),
        (
            "NaN vertex",
            Box::new(move |d| edit(d, &|s| s.replacen("v 0 0 0", "v nan 0 0", 1))),
            &["mesh.obj"],
        ),
        (
            "Inf vertex",
            Box::new(move |d| edit(d, &|s| s.replacen("v 0 0 0", "v inf 0 0", 1))),
            &["mesh.obj"],
        ),
        (
            "1e999 vertex",
            Box::new(move |d| edit(d, &|s| s.replacen("v 0 0 0", "v 1e999 0 0", 1))),
            &["mesh.obj"],
        ),
        (
            "wrong channel count (v with 2 coordinates)",
            Box::new(move |d| edit(d, &|s| s.replacen("v 0 0 0", "v 0 0", 1))),
            &["mesh.obj"],
        ),
        (
            "mtllib absolute",
            Box::new(move |d| {
                let a = outside_abs.clone();
                edit(d, &move |s| {
                    s.replacen("mtllib m.mtl", &format!("mtllib {a}"), 1)
                })
            }),
            &["mesh.obj", "absolute"],
        ),
        (
            "mtllib `..`",
            Box::new(move |d| {
                edit(d, &|s| {
                    s.replacen("mtllib m.mtl", "mtllib ../outside.mtl", 1)
                })
            }),
            &["mesh.obj", ".."],
        ),
        (
            "mtllib symlinked outside",
            Box::new(move |d| symlink(&outside_link, &d.join("m.mtl"))),
            &["mesh.obj", "symlink"],
        ),
        (
            "mtllib missing",
            Box::new(move |d| std::fs::remove_file(d.join("m.mtl")).unwrap()),
            &["mesh.obj", "m.mtl"],
        ),
        (
            "MTL `Kd` with 2 values (fuzz crash: tobj panicked)",
            Box::new(move |d| std::fs::write(d.join("m.mtl"), "newmtl a\nKd 1 1\n").unwrap()),
            &["m.mtl", "Kd needs three numbers"],
        ),
        (
            "map_Kd `..`",
            Box::new(move |d| {
                std::fs::write(d.join("m.mtl"), "newmtl a\nmap_Kd ../t.png\n").unwrap()
            }),
            &["..", "escapes"],
        ),
        (
            "map_Kd absolute",
            Box::new(move |d| {
                std::fs::write(d.join("m.mtl"), "newmtl a\nmap_Kd /etc/passwd\n").unwrap()
            }),
            &["/etc/passwd", "absolute"],
        ),
        (
            "texture PNG claims 100000²",
            Box::new(move |d| {
                std::fs::write(d.join("t.png"), png_header(100_000, 100_000)).unwrap()
            }),
            &["t.png", "limit"],
        ),
        (
            "texture truncated",
            Box::new(move |d| half(&d.join("t.png"))),
            &["t.png"],
        ),
    ];
    let mut rows = vec![];
    for (n, (what, f, exp)) in list.iter().enumerate() {
        let d = case(tmp.path(), n, &["mesh.obj", "m.mtl", "t.png"]);
        f(&d);
        rows.push(Outcome {
            reader: "OBJ/MTL (bev-render --mesh)",
            damage: what.to_string(),
            result: run_bev(&d, "mesh.obj", exp),
        });
    }
    report(rows);
}

#[test]
fn png_rasters() {
    let tmp = tempfile::tempdir().unwrap();
    let color = first_file(&base().join("scene"), "color");
    let mask = first_file(&base().join("masks"), "mask");
    let color = move |d: &Path| d.join("scene").join(&color);
    let mask = move |d: &Path| d.join("masks").join(&mask);
    let (c1, c2, c3, c4, c5, c6) = (
        color.clone(),
        color.clone(),
        color.clone(),
        color.clone(),
        color.clone(),
        color,
    );
    let (m1, m2, m3) = (mask.clone(), mask.clone(), mask);
    // (what, damage, run inpaint (mask) rather than segment (color), expected)
    #[allow(clippy::type_complexity)]
    let list: Vec<(&str, Box<dyn Fn(&Path)>, bool, &[&str])> = vec![
        (
            "color truncated",
            Box::new(move |d| half(&c1(d))),
            false,
            &[".png"],
        ),
        (
            "color zero-length",
            Box::new(move |d| std::fs::write(c2(d), b"").unwrap()),
            false,
            &[".png"],
        ),
        (
            "color wrong magic (an EXR)",
            Box::new(move |d| {
                let h = first_file(&d.join("scene"), "height");
                std::fs::copy(d.join("scene").join(h), c3(d))
                    .map(|_| ())
                    .unwrap()
            }),
            false,
            &[".png"],
        ),
        (
            "color header claims 100000²",
            Box::new(move |d| std::fs::write(c4(d), png_header(100_000, 100_000)).unwrap()),
            false,
            &[".png", "limit"],
        ),
        (
            "color of the wrong size (16²)",
            Box::new(move |d| raster::write_png(&c5(d), &RgbImage::new(16, 16)).unwrap()),
            false,
            &["r000c000", ".png", "16×16", "32×32"],
        ),
        (
            "color with 16-bit gray channels",
            Box::new(move |d| {
                raster::write_png(&c6(d), &raster::Gray16Image::new(32, 32)).unwrap()
            }),
            false,
            &[
                ACCEPTED,
                "documented: color is converted to RGB8 (gray expanded, alpha dropped)",
            ],
        ),
        (
            "mask truncated",
            Box::new(move |d| half(&m1(d))),
            true,
            &[".png"],
        ),
        (
            "mask with 3 channels (RGB)",
            Box::new(move |d| raster::write_png(&m2(d), &RgbImage::new(32, 32)).unwrap()),
            true,
            &[".png", "gray"],
        ),
        (
            "mask of the wrong size (16²)",
            Box::new(move |d| {
                raster::write_png(&m3(d), &GrayImage::from_pixel(16, 16, Luma([255]))).unwrap()
            }),
            true,
            &[".png"],
        ),
    ];
    let mut rows = vec![];
    for (n, (what, f, inp, exp)) in list.iter().enumerate() {
        let d = case(tmp.path(), n, &["scene", "masks"]);
        f(&d);
        let (reader, result) = if *inp {
            ("PNG (inpaint: mask)", run_inpaint(&d, exp))
        } else {
            ("PNG (segment: color)", run_segment(&d, exp))
        };
        rows.push(Outcome {
            reader,
            damage: what.to_string(),
            result,
        });
    }
    report(rows);
}

fn write_exr_channels(path: &Path, names: &[&str], w: usize, h: usize) {
    use exr::prelude::*;
    let chans: Vec<AnyChannel<FlatSamples>> = names
        .iter()
        .map(|n| AnyChannel::new(*n, FlatSamples::F32(vec![1.0; w * h])))
        .collect();
    let layer = Layer::new(
        (w, h),
        LayerAttributes::named("x"),
        Encoding::UNCOMPRESSED,
        AnyChannels::sort(SmallVec::from_vec(chans)),
    );
    Image::from_layer(layer).write().to_file(path).unwrap();
}

#[test]
fn exr_rasters() {
    let tmp = tempfile::tempdir().unwrap();
    let rel = first_file(&base().join("scene"), "height");
    let hp = move |d: &Path| d.join("scene").join(&rel);
    let h: Vec<_> = (0..9).map(|_| hp.clone()).collect();
    let with_inf = |v: f32| {
        let mut hm = HeightMap::new(32, 32, 0.5);
        for i in 0..32 * 32 {
            if i % 7 == 0 {
                hm.data[i] = v;
            }
        }
        hm
    };
    let (inf, ninf) = (with_inf(f32::INFINITY), with_inf(f32::NEG_INFINITY));
    #[allow(clippy::type_complexity)]
    let list: Vec<(&str, Box<dyn Fn(&Path)>, &[&str])> = vec![
        (
            "truncated",
            Box::new({
                let h = h[0].clone();
                move |d| half(&h(d))
            }),
            &[".exr"],
        ),
        (
            "zero-length",
            Box::new({
                let h = h[1].clone();
                move |d| std::fs::write(h(d), b"").unwrap()
            }),
            &[".exr"],
        ),
        (
            "wrong magic (a PNG)",
            Box::new({
                let h = h[2].clone();
                move |d| std::fs::write(h(d), png_header(32, 32)).unwrap()
            }),
            &[".exr"],
        ),
        (
            "header claims 100000²",
            Box::new({
                let h = h[3].clone();
                move |d| {
                    let b = std::fs::read(h(d)).unwrap();
                    std::fs::write(h(d), exr_with_size(&b, 100_000, 100_000)).unwrap()
                }
            }),
            &[".exr", "limit"],
        ),
        (
            "+Inf heights",
            Box::new({
                let h = h[4].clone();
                move |d| raster::write_exr(&h(d), &inf).unwrap()
            }),
            &[".exr", "infinite"],
        ),
        (
            "−Inf heights",
            Box::new({
                let h = h[5].clone();
                move |d| raster::write_exr(&h(d), &ninf).unwrap()
            }),
            &[".exr", "infinite"],
        ),
        (
            "wrong channel count (A, B)",
            Box::new({
                let h = h[6].clone();
                move |d| write_exr_channels(&h(d), &["A", "B"], 32, 32)
            }),
            &[".exr", "channel"],
        ),
        (
            "wrong size (16²)",
            Box::new({
                let h = h[7].clone();
                move |d| raster::write_exr(&h(d), &HeightMap::new(16, 16, 1.0)).unwrap()
            }),
            &[".exr"],
        ),
        (
            "file missing",
            Box::new({
                let h = h[8].clone();
                move |d| std::fs::remove_file(h(d)).unwrap()
            }),
            &[".exr"],
        ),
    ];
    let mut rows = vec![];
    for (n, (what, f, exp)) in list.iter().enumerate() {
        let d = case(tmp.path(), n, &["scene"]);
        f(&d);
        rows.push(Outcome {
            reader: "EXR (segment: height)",
            damage: what.to_string(),
            result: run_segment(&d, exp),
        });
    }
    report(rows);
}

/// No stage reads height16 TIFFs (they are for people and external tools), so the TIFF
/// reader is checked through the library: every case must be an `Err` naming the file.
#[test]
fn tiff_rasters_through_the_library() {
    use tiff::encoder::{TiffEncoder, colortype};
    let tmp = tempfile::tempdir().unwrap();
    let good = tmp.path().join("good.tif");
    raster::write_tiff16(&good, &raster::Gray16Image::new(32, 32)).unwrap();
    let good_bytes = std::fs::read(&good).unwrap();
    type Enc<'a> = TiffEncoder<&'a mut std::io::Cursor<Vec<u8>>>;
    let encode = |f: &dyn Fn(&mut Enc)| {
        let mut c = std::io::Cursor::new(vec![]);
        let mut e = TiffEncoder::new(&mut c).unwrap();
        f(&mut e);
        c.into_inner()
    };
    let rgb16 = encode(&|e| {
        e.write_image::<colortype::RGB16>(32, 32, &[0u16; 32 * 32 * 3])
            .unwrap()
    });
    let gray8 = encode(&|e| {
        e.write_image::<colortype::Gray8>(32, 32, &[0u8; 32 * 32])
            .unwrap()
    });
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("truncated", good_bytes[..good_bytes.len() / 2].to_vec(), ""),
        ("zero-length", vec![], ""),
        ("wrong magic (a PNG)", png_header(32, 32), ""),
        (
            "header claims 65535²",
            tiff_with_size(&good_bytes, 65535),
            "",
        ),
        ("wrong channel count (RGB16)", rgb16, "single-channel"),
        ("wrong sample type (Gray8)", gray8, "single-channel"),
    ];
    let mut rows = vec![];
    for (what, bytes, want) in cases {
        let p = tmp.path().join("h.tif");
        std::fs::write(&p, &bytes).unwrap();
        let result = match std::panic::catch_unwind(|| raster::read_tiff16(&p)) {
            Err(_) => Err("panic".to_string()),
            Ok(Ok(_)) => Err("accepted".to_string()),
            Ok(Err(e)) => {
                let m = e.to_string();
                if m.contains("h.tif") && m.contains(want) && !m.contains('\n') {
                    Ok(m.replace(&format!("{}/", tmp.path().display()), ""))
                } else {
                    Err(format!("unclear: {m}"))
                }
            }
        };
        rows.push(Outcome {
            reader: "TIFF (library read_tiff16)",
            damage: what.to_string(),
            result,
        });
    }
    report(rows);
}

#[test]
fn onnx_models() {
    let model = base().join("model.onnx");
    if !model.is_file() {
        let why = std::fs::read_to_string(base().join("model.why")).unwrap_or_default();
        deocclude::testkit::skip_current(&format!("no ONNX model: {}", why.trim()));
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    // The valid model is accepted: the refusals below are about the damage.
    let ok = tmp.path().join("ok");
    run_ok(
        stage("segment")
            .arg("--scene")
            .arg(base().join("scene"))
            .arg("--out")
            .arg(&ok)
            .args(["--backend", "onnx", "--model"])
            .arg(&model),
    );
    let bytes = std::fs::read(&model).unwrap();
    let huge = tmp.path().join("huge.onnx");
    let four = tmp.path().join("four.onnx");
    let built = make_onnx(&huge, &[1, 3, 102_400, 102_400]).is_none()
        && make_onnx(&four, &[1, 4, 64, 64]).is_none();
    assert!(built, "could build the base model but not its variants");
    let cases: Vec<(&str, Vec<u8>, &[&str])> = vec![
        ("truncated", bytes[..bytes.len() / 2].to_vec(), &["m.onnx"]),
        ("zero-length", vec![], &["m.onnx", "empty"]),
        ("wrong magic (a PNG)", png_header(4, 4), &["m.onnx"]),
        (
            "absurd input (1×3×102400×102400)",
            std::fs::read(&huge).unwrap(),
            &["m.onnx", "limit"],
        ),
        (
            "wrong channel count (1×4×64×64 input)",
            std::fs::read(&four).unwrap(),
            &["m.onnx"],
        ),
    ];
    let mut rows = vec![];
    for (n, (what, b, exp)) in cases.into_iter().enumerate() {
        let d = tmp.path().join(format!("case{n}"));
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("m.onnx"), b).unwrap();
        let (s, o, m) = (base().join("scene"), d.join("out"), d.join("m.onnx"));
        let result = refusal(
            "segment",
            &[
                os("--scene"),
                os(&s),
                os("--out"),
                os(&o),
                os("--backend"),
                os("onnx"),
                os("--model"),
                os(&m),
            ],
            &o,
            exp,
        );
        rows.push(Outcome {
            reader: "ONNX (segment --model)",
            damage: what.to_string(),
            result,
        });
    }
    report(rows);
}

#[test]
fn ply() {
    let tmp = tempfile::tempdir().unwrap();
    let y = |d: &Path| d.join("mesh.ply");
    let edit = move |d: &Path, f: &dyn Fn(String) -> String| {
        let s = std::fs::read_to_string(y(d)).unwrap();
        std::fs::write(y(d), f(s)).unwrap();
    };
    // Replaces the header line that starts like `new` (`element vertex 4000000000`: the
    // line `element vertex N`) with `new`.
    fn header_line(s: String, new: &str) -> String {
        let key = new.rsplit_once(' ').unwrap().0;
        let old = s.lines().find(|l| l.starts_with(key)).unwrap().to_string();
        s.replacen(&old, new, 1)
    }
    let outside = tmp.path().join("outside.png");
    std::fs::copy(base().join("t.png"), &outside).unwrap();
    let outside_abs = outside.display().to_string();
    let outside_link = outside.clone();
    #[allow(clippy::type_complexity)]
    let list: Vec<(&str, Box<dyn Fn(&Path)>, &[&str])> = vec![
        (
            "truncated (inside the faces)",
            Box::new(move |d| half(&y(d))),
            &["mesh.ply"],
        ),
        (
            "zero-length",
            Box::new(move |d| std::fs::write(y(d), b"").unwrap()),
            &["mesh.ply"],
        ),
        (
            "wrong magic (a GLB)",
            Box::new(move |d| {
                std::fs::copy(base().join("mesh.glb"), y(d))
                    .map(|_| ())
                    .unwrap()
            }),
            &["mesh.ply"],
        ),
        (
            "absurd vertex count (4000000000)",
            Box::new(move |d| edit(d, &|s| header_line(s, "element vertex 4000000000"))),
            &["mesh.ply"],
        ),
        (
            "absurd face count (300000000)",
            Box::new(move |d| edit(d, &|s| header_line(s, "element face 300000000"))),
            &["mesh.ply"],
        ),
        (
            "NaN vertex",
            Box::new(move |d| edit(d, &|s| s.replacen("\n0 0 0\n", "\nnan 0 0\n", 1))),
            &["mesh.ply"],
        ),
        (
            "Inf vertex",
            Box::new(move |d| edit(d, &|s| s.replacen("\n0 0 0\n", "\ninf 0 0\n", 1))),
            &["mesh.ply"],
        ),
        (
            "wrong channel count (no z property)",
            Box::new(move |d| edit(d, &|s| s.replacen("property float z\n", "", 1))),
            &["mesh.ply"],
        ),
        (
            "index out of range",
            Box::new(move |d| edit(d, &|s| s.replacen("\n3 0 1 12 ", "\n3 0 1 4000000 ", 1))),
            &["mesh.ply"],
        ),
        (
            "TextureFile `..`",
            Box::new(move |d| {
                edit(d, &|s| {
                    s.replacen("TextureFile t.png", "TextureFile ../outside.png", 1)
                })
            }),
            &["mesh.ply", ".."],
        ),
        (
            "TextureFile absolute",
            Box::new(move |d| {
                let a = outside_abs.clone();
                edit(d, &move |s| {
                    s.replacen("TextureFile t.png", &format!("TextureFile {a}"), 1)
                })
            }),
            &["mesh.ply", "absolute"],
        ),
        (
            "TextureFile symlinked outside",
            Box::new(move |d| symlink(&outside_link, &d.join("t.png"))),
            &["mesh.ply", "symlink"],
        ),
        (
            "texture PNG claims 100000²",
            Box::new(move |d| {
                std::fs::write(d.join("t.png"), png_header(100_000, 100_000)).unwrap()
            }),
            &["t.png", "limit"],
        ),
    ];
    let mut rows = vec![];
    for (n, (what, f, exp)) in list.iter().enumerate() {
        let d = case(tmp.path(), n, &["mesh.ply", "t.png"]);
        f(&d);
        rows.push(Outcome {
            reader: "PLY (bev-render --mesh)",
            damage: what.to_string(),
            result: run_bev(&d, "mesh.ply", exp),
        });
    }
    report(rows);
}
