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

/// The relative path of patch 0's `key` file in a stage folder.
fn first_file(dir: &Path, key: &str) -> String {
    let v: Value =
        serde_json::from_slice(&std::fs::read(dir.join("manifest.json")).unwrap()).unwrap();
    v["patches"][0]["files"][key].as_str().unwrap().to_string()
}

mod manifests;
mod meshes;
mod rasters;
mod subtrees;
