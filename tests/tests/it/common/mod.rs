//! Shared plumbing of the end-to-end tests: where the stage binaries are, running them,
//! and running the whole pipeline on a generated port.
#![allow(dead_code)]

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The workspace root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// Folder of the binaries cargo built for this test run (`target/<profile>`).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    exe.parent().unwrap().parent().unwrap().to_path_buf()
}

/// Path of a stage binary; the stage crates' binaries are built by `make test`
/// (`cargo build --workspace --bins`) before `cargo test` runs.
pub fn bin(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.is_file(),
        "{} is missing: build the stage binaries first (`cargo build --workspace --bins`; `make test` does it)",
        p.display()
    );
    p
}

/// Python interpreter of the test environment (`make setup` makes .venv).
pub fn python() -> String {
    std::env::var("DEOCCLUDE_PYTHON").unwrap_or_else(|_| {
        let venv = root().join(".venv/bin/python");
        if venv.is_file() {
            venv.display().to_string()
        } else {
            "python3".into()
        }
    })
}

/// Whether `python` imports every module in `mods`; when not, the test is skipped (see
/// [`deocclude::testkit`]) with `why` and the missing modules.
pub fn python_or_skip(mods: &[&str], why: &str) -> bool {
    if python_has(mods) {
        return true;
    }
    deocclude::testkit::skip_current(&format!(
        "{} cannot import {} ({why}; make setup installs them into .venv)",
        python(),
        mods.join(", ")
    ));
    false
}

/// True when `python` can import every module in `mods`.
pub fn python_has(mods: &[&str]) -> bool {
    let code = mods
        .iter()
        .map(|m| format!("import {m}"))
        .collect::<Vec<_>>()
        .join("; ");
    Command::new(python())
        .args(["-c", &code])
        .env("OPENCV_IO_ENABLE_OPENEXR", "1")
        .output()
        .is_ok_and(|o| o.status.success())
}

/// Runs a command, panicking with its stderr when it fails.
pub fn run_ok(cmd: &mut Command) -> Output {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("cannot run {cmd:?}: {e}"));
    assert!(
        out.status.success(),
        "{cmd:?} failed ({}):\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

pub fn stage(name: &str) -> Command {
    let mut c = Command::new(bin(name));
    c.arg("--quiet");
    c
}

/// `cmd --scene d/scene --out d/masks`: segment on a rendered folder.
pub fn segment_in(mut cmd: Command, d: &Path) -> Output {
    run_ok(
        cmd.arg("--scene")
            .arg(d.join("scene"))
            .arg("--out")
            .arg(d.join("masks")),
    )
}

/// `cmd --scene d/scene --masks d/masks --out d/inpainted`: inpaint after segment.
pub fn inpaint_in(mut cmd: Command, d: &Path) -> Output {
    run_ok(
        cmd.arg("--scene")
            .arg(d.join("scene"))
            .arg("--masks")
            .arg(d.join("masks"))
            .arg("--out")
            .arg(d.join("inpainted")),
    )
}

/// remesh or texture-bake (`name`) on `mesh` into `out`, reading d's scene, masks and
/// inpainted folders: the command, for adding flags.
pub fn mesh_stage_cmd(name: &str, d: &Path, mesh: &Path, out: &Path) -> Command {
    let mut c = stage(name);
    c.arg("--mesh")
        .arg(mesh)
        .arg("--out")
        .arg(out)
        .arg("--scene")
        .arg(d.join("scene"))
        .arg("--masks")
        .arg(d.join("masks"))
        .arg("--inpainted")
        .arg(d.join("inpainted"));
    c
}

/// Runs [`mesh_stage_cmd`].
pub fn mesh_stage(name: &str, d: &Path, mesh: &Path, out: &Path) -> Output {
    run_ok(&mut mesh_stage_cmd(name, d, mesh, out))
}

/// The stage commands the pipeline runs; each may be swapped for an external tool.
pub struct Stages {
    pub segment: Vec<String>,
    pub inpaint: Vec<String>,
}

impl Default for Stages {
    fn default() -> Self {
        Stages {
            segment: vec![bin("segment").display().to_string(), "--quiet".into()],
            inpaint: vec![
                bin("inpaint").display().to_string(),
                "--quiet".into(),
                "--step-split".into(),
                "1.5".into(),
            ],
        }
    }
}

fn cmd(argv: &[String]) -> Command {
    let mut c = Command::new(&argv[0]);
    c.args(&argv[1..]);
    c
}

/// Generates the test port into `d/input` and its truth, renders it with `patch` px
/// patches, and returns the scene folder.
pub fn prepare(d: &Path, patch: u32) -> PathBuf {
    prepare_preset(d, "test", patch, None)
}

/// [`prepare`] with another generator preset (`gen-scene --preset`) and, when given, another
/// ground sampling distance (`bev-render --gsd`, metres).
pub fn prepare_preset(d: &Path, preset: &str, patch: u32, gsd: Option<f64>) -> PathBuf {
    run_ok(
        stage("gen-scene")
            .args(["--preset", preset, "--out"])
            .arg(d.join("input")),
    );
    run_ok(
        stage("bev-render")
            .arg("--mesh")
            .arg(d.join("input/port.glb"))
            .arg("--out")
            .arg(d.join("scene"))
            .args(["--patch-size", &patch.to_string()])
            .args(
                gsd.map(|g| ["--gsd".to_string(), g.to_string()])
                    .into_iter()
                    .flatten(),
            ),
    );
    run_ok(
        stage("bev-render")
            .arg("--mesh")
            .arg(d.join("input/port-clean.glb"))
            .arg("--like")
            .arg(d.join("scene"))
            .arg("--out")
            .arg(d.join("truth")),
    );
    run_ok(
        Command::new(bin("gen-scene"))
            .args(["truth-masks", "--quiet"])
            .arg("--port")
            .arg(d.join("input/port.json"))
            .arg("--scene")
            .arg(d.join("scene"))
            .arg("--out")
            .arg(d.join("truth-masks")),
    );
    d.join("scene")
}

/// Runs segment → inpaint → remesh → texture-bake on a prepared folder, renders the baked
/// mesh on the same grid into `d/after`, and writes the report; returns its per-class
/// figures (`quality.json`, see `deocclude_tests::quality`).
pub fn pipeline(d: &Path, stages: &Stages) -> serde_json::Value {
    segment_in(cmd(&stages.segment), d);
    inpaint_in(cmd(&stages.inpaint), d);
    mesh_stage(
        "remesh",
        d,
        &d.join("input/port.glb"),
        &d.join("remeshed.glb"),
    );
    mesh_stage(
        "texture-bake",
        d,
        &d.join("remeshed.glb"),
        &d.join("baked.glb"),
    );
    run_ok(
        stage("bev-render")
            .arg("--mesh")
            .arg(d.join("baked.glb"))
            .arg("--like")
            .arg(d.join("scene"))
            .arg("--out")
            .arg(d.join("after")),
    );
    let out = run_ok(
        Command::new(bin("report"))
            .arg("--run")
            .arg(d)
            .arg("--mesh")
            .arg(d.join("input/port.glb")),
    );
    serde_json::from_slice(&out.stdout).expect("report prints its scores as JSON")
}

/// Runs the Khronos glTF Validator (tools/validate-gltf.mjs) on a GLB; `None` (the test
/// skipped, see [`deocclude::testkit`]) when node or the validator package is not
/// installed (`make setup` installs it).
pub fn validate_gltf(glb: &Path) -> Option<serde_json::Value> {
    let script = root().join("tools/validate-gltf.mjs");
    if !root().join("tools/node_modules/gltf-validator").is_dir() {
        deocclude::testkit::skip_current(
            "glTF validation: tools/node_modules/gltf-validator missing (make setup)",
        );
        return None;
    }
    let out = match Command::new("node")
        .arg(&script)
        .arg(glb)
        .env("GLTF_VALIDATOR_DIR", root().join("tools"))
        .output()
    {
        Ok(o) => o,
        Err(e) => {
            deocclude::testkit::skip_current(&format!("glTF validation: cannot run node: {e}"));
            return None;
        }
    };
    let report: serde_json::Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|_| panic!("validator output: {}", String::from_utf8_lossy(&out.stdout)));
    Some(report)
}

/// Reads a number out of the report's figures, e.g.
/// `num(&s, "regions.occluders.results.final_mesh.height_rmse_m")`.
pub fn num(v: &serde_json::Value, path: &str) -> f64 {
    let mut x = v;
    for k in path.split('.') {
        x = &x[k];
    }
    x.as_f64()
        .unwrap_or_else(|| panic!("{path} missing in {v:#}"))
}

/// Loads `tileset` in CesiumJS in headless Chromium (`viewer/test/cesium-test.mjs`, at least
/// five tiles, a screenshot to `shot`) and asserts every tile loaded; the script's output.
/// `None` (a recorded skip) where Chromium, CesiumJS or playwright are not installed.
pub fn cesium_view(tileset: &Path, shot: &Path) -> Option<String> {
    let chromium = std::env::var_os("CHROMIUM")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/usr/bin/chromium"));
    let have = chromium.is_file()
        && root()
            .join("tools/node_modules/cesium/Build/Cesium/Cesium.js")
            .is_file()
        && root().join("viewer/node_modules/playwright-core").is_dir();
    if !have {
        deocclude::testkit::skip_current(&format!(
            "CesiumJS check: needs {}, tools/node_modules/cesium and viewer/node_modules \
             (apt-get install chromium; make setup)",
            chromium.display()
        ));
        return None;
    }
    let out = Command::new("node")
        .arg(root().join("viewer/test/cesium-test.mjs"))
        .arg("--tileset")
        .arg(tileset)
        .args(["--min-tiles", "5", "--screenshot"])
        .arg(shot)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    eprintln!("{stdout}{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{stdout}");
    assert!(
        stdout.contains("4 passed, 0 failed") || stdout.contains("5 passed, 0 failed"),
        "{stdout}"
    );
    Some(stdout)
}

/// A GLB's JSON and binary chunk (empty without one); for byte surgery in tests.
pub fn glb_split(b: &[u8]) -> (Value, Vec<u8>) {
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

/// A GLB of `json` and `bin` (padded to 4 bytes; no BIN chunk when empty).
pub fn glb_join(json: &Value, bin: &[u8]) -> Vec<u8> {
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
