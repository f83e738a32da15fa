//! Compressed glTF on output (issue 20, `docs/3d-tiles.md`): `--compress` on remesh and
//! texture-bake, on the test port and on a tileset that came in compressed.
//!
//! - `--compress meshopt` writes `EXT_meshopt_compression` (required), 0 validator errors,
//!   and reads back through our reader to the plain output's mesh bit for bit (the codec is
//!   lossless), so the BEV render is the plain output's byte for byte.
//! - The default (`auto`) writes what came in: plain in, plain out; meshopt in, meshopt
//!   out; Draco in (gltf-transform), meshopt out with a one-line warning. `--compress
//!   none` writes plain glTF from a compressed input; `--compress draco` is a one-line
//!   error.
//! - A tileset whose contents gltf-transform compressed with meshopt goes through the
//!   pipeline and comes out meshopt-compressed, tile by tile, passes the 3D Tiles and glTF
//!   checks and, where Chromium is installed, loads in CesiumJS.

use crate::common;
use common::*;
use deocclude::mesh::compress::Compression;
use deocclude::mesh::{self, Mesh, MeshLimits};
use std::path::{Path, PathBuf};
use std::process::Command;

fn load(p: &Path) -> Mesh {
    mesh::load(p, None, &MeshLimits::default()).unwrap_or_else(|e| panic!("{e}"))
}

/// The extensions a GLB requires.
fn required(p: &Path) -> Vec<String> {
    let j = deocclude::mesh::compress::gltf_json(p).expect("a GLB");
    j["extensionsRequired"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|v| v.as_str().unwrap().to_string())
        .collect()
}

fn assert_valid(p: &Path) {
    if let Some(r) = validate_gltf(p) {
        assert_eq!(r["numErrors"], 0, "{}: {r:#}", p.display());
        assert_eq!(r["numWarnings"], 0, "{}: {r:#}", p.display());
    }
}

fn gltf_transform() -> Option<PathBuf> {
    let p = root().join("tools/node_modules/.bin/gltf-transform");
    if p.is_file() {
        Some(p)
    } else {
        deocclude::testkit::skip_current(
            "tools/node_modules has no @gltf-transform/cli (make setup installs it)",
        );
        None
    }
}

/// Every height raster of two renders is the same bytes.
fn same_render(a: &Path, b: &Path) {
    let mut n = 0;
    for e in std::fs::read_dir(a.join("height")).unwrap() {
        let e = e.unwrap();
        let other = b.join("height").join(e.file_name());
        assert!(
            std::fs::read(e.path()).unwrap() == std::fs::read(&other).unwrap(),
            "{} differs from {}",
            other.display(),
            e.path().display()
        );
        n += 1;
    }
    assert!(n > 0);
}

#[test]
fn remesh_and_texture_bake_write_meshopt_that_reads_back_the_same() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    run_ok(
        stage("gen-scene")
            .args(["--preset", "test", "--out"])
            .arg(d.join("input")),
    );
    let port = d.join("input/port.glb");
    run_ok(
        stage("bev-render")
            .arg("--mesh")
            .arg(&port)
            .arg("--out")
            .arg(d.join("scene"))
            .args(["--gsd", "0.1", "--patch-size", "256"]),
    );
    segment_in(stage("segment"), d);
    let mut inp = stage("inpaint");
    inp.args(["--step-split", "1.5"]);
    inpaint_in(inp, d);

    // Plain in, plain out by default.
    let plain = d.join("plain/remeshed.glb");
    mesh_stage("remesh", d, &port, &plain);
    assert_eq!(Compression::of_file(&plain), Compression::None);
    // --compress meshopt, without --quiet: one summary line on stderr.
    let packed = d.join("meshopt/remeshed.glb");
    let mut c = Command::new(bin("remesh"));
    c.arg("--mesh")
        .arg(&port)
        .arg("--out")
        .arg(&packed)
        .arg("--scene")
        .arg(d.join("scene"))
        .arg("--masks")
        .arg(d.join("masks"))
        .arg("--inpainted")
        .arg(d.join("inpainted"))
        .args(["--compress", "meshopt"]);
    let out = run_ok(&mut c);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "not one line: {err}");
    assert!(
        err.starts_with("remesh: ") && err.contains("(meshopt)"),
        "{err}"
    );
    assert_eq!(required(&packed), ["EXT_meshopt_compression"]);
    assert_valid(&packed);
    let (a, b) = (load(&plain), load(&packed));
    assert!(a == b, "the meshopt GLB reads back differently");
    let (sa, sb) = (
        std::fs::metadata(&plain).unwrap().len(),
        std::fs::metadata(&packed).unwrap().len(),
    );
    eprintln!(
        "remesh: plain {sa} B, meshopt {sb} B ({:.0} %), {} triangles",
        100.0 * sb as f64 / sa as f64,
        a.triangle_count()
    );
    assert!(sb < sa, "meshopt {sb} B is not smaller than plain {sa} B");

    // texture-bake: meshopt in, meshopt out by default; the same mesh as from the plain GLB.
    let baked_plain = d.join("plain/baked.glb");
    mesh_stage("texture-bake", d, &plain, &baked_plain);
    let baked = d.join("meshopt/baked.glb");
    mesh_stage("texture-bake", d, &packed, &baked);
    assert_eq!(Compression::of_file(&baked_plain), Compression::None);
    assert_eq!(required(&baked), ["EXT_meshopt_compression"]);
    assert_valid(&baked);
    assert!(
        load(&baked) == load(&baked_plain),
        "baked meshopt GLB differs"
    );
    let (ba, bb) = (
        std::fs::metadata(&baked_plain).unwrap().len(),
        std::fs::metadata(&baked).unwrap().len(),
    );
    eprintln!(
        "texture-bake: plain {ba} B, meshopt {bb} B ({:.0} %)",
        100.0 * bb as f64 / ba as f64
    );
    assert!(bb < ba, "meshopt {bb} B is not smaller than plain {ba} B");
    // --compress none from a compressed input: plain.
    let unpacked = d.join("none/baked.glb");
    let mut c = mesh_stage_cmd("texture-bake", d, &packed, &unpacked);
    run_ok(c.args(["--compress", "none"]));
    assert_eq!(Compression::of_file(&unpacked), Compression::None);
    assert_eq!(
        std::fs::read(&unpacked).unwrap(),
        std::fs::read(&baked_plain).unwrap()
    );
    // The BEV of the compressed output is the plain output's.
    for (glb, dir) in [(&baked_plain, "after-plain"), (&baked, "after-meshopt")] {
        run_ok(
            stage("bev-render")
                .arg("--mesh")
                .arg(glb)
                .arg("--like")
                .arg(d.join("scene"))
                .arg("--out")
                .arg(d.join(dir)),
        );
    }
    same_render(&d.join("after-plain"), &d.join("after-meshopt"));

    // --compress draco: refused in one line before anything is written.
    for name in ["remesh", "texture-bake"] {
        let o = d.join(format!("draco/{name}.glb"));
        let mut c = mesh_stage_cmd(name, d, &port, &o);
        let r = c.args(["--compress", "draco"]).output().unwrap();
        let err = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(1), "{err}");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(
            err.contains("--compress draco") && err.contains("not written"),
            "{err}"
        );
        assert!(!o.exists() && !d.join("draco").exists());
    }

    // Draco in (gltf-transform): meshopt out under auto, with a one-line warning.
    let Some(gt) = gltf_transform() else {
        return;
    };
    let draco = d.join("port-draco.glb");
    run_ok(Command::new(&gt).arg("draco").arg(&baked_plain).arg(&draco));
    assert_eq!(Compression::of_file(&draco), Compression::Draco);
    let rebaked = d.join("from-draco/baked.glb");
    let mut c = Command::new(bin("texture-bake"));
    c.arg("--mesh")
        .arg(&draco)
        .arg("--out")
        .arg(&rebaked)
        .arg("--scene")
        .arg(d.join("scene"))
        .arg("--masks")
        .arg(d.join("masks"))
        .arg("--inpainted")
        .arg(d.join("inpainted"));
    let out = run_ok(&mut c);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.lines()
            .any(|l| l.starts_with("warning: ") && l.contains("port-draco.glb")),
        "{err}"
    );
    assert_eq!(required(&rebaked), ["EXT_meshopt_compression"]);
    assert_valid(&rebaked);
    assert_eq!(
        load(&rebaked).triangle_count(),
        load(&draco).triangle_count()
    );
}

#[test]
fn a_meshopt_tileset_goes_out_meshopt_compressed() {
    let Some(gt) = gltf_transform() else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    run_ok(
        Command::new(bin("gen-scene"))
            .args(["tileset", "--preset", "test", "--out"])
            .arg(d.join("tiles")),
    );
    // Every content compressed by gltf-transform (quantized, meshopt), in place.
    let mut contents = vec![];
    for e in std::fs::read_dir(d.join("tiles/content")).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|e| e == "glb") {
            run_ok(Command::new(&gt).arg("meshopt").arg(&p).arg(&p));
            assert_eq!(Compression::of_file(&p), Compression::Meshopt);
            contents.push(p.file_name().unwrap().to_owned());
        }
    }
    assert_eq!(contents.len(), 5);
    run_ok(
        stage("bev-render")
            .arg("--mesh")
            .arg(d.join("tiles/tileset.json"))
            .arg("--out")
            .arg(d.join("scene"))
            .args(["--gsd", "0.1", "--patch-size", "256"]),
    );
    let mut seg = stage("segment");
    seg.args(["--ground-window", "12"]);
    segment_in(seg, d);
    let mut inp = stage("inpaint");
    inp.args(["--step-split", "1.5"]);
    inpaint_in(inp, d);
    mesh_stage(
        "remesh",
        d,
        &d.join("tiles/tileset.json"),
        &d.join("remeshed-tiles"),
    );
    mesh_stage(
        "texture-bake",
        d,
        &d.join("remeshed-tiles/tileset.json"),
        &d.join("baked-tiles"),
    );
    for stage_dir in ["remeshed-tiles", "baked-tiles"] {
        for c in &contents {
            let p = d.join(stage_dir).join("content").join(c);
            assert_eq!(required(&p), ["EXT_meshopt_compression"], "{}", p.display());
            assert!(load(&p).triangle_count() > 1000, "{}", p.display());
        }
    }
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("baked-tiles/texture-bake.json")).unwrap())
            .unwrap();
    assert_eq!(report["written"]["meshopt_contents"], 5, "{report:#}");

    // The same tileset with --compress none is plain, and shows the same BEV.
    let mut c = mesh_stage_cmd(
        "texture-bake",
        d,
        &d.join("remeshed-tiles/tileset.json"),
        &d.join("baked-plain"),
    );
    run_ok(c.args(["--compress", "none"]));
    let size = |dir: &str| -> u64 {
        contents
            .iter()
            .map(|c| {
                std::fs::metadata(d.join(dir).join("content").join(c))
                    .unwrap()
                    .len()
            })
            .sum()
    };
    let (plain, packed, input) = (size("baked-plain"), size("baked-tiles"), size("tiles"));
    eprintln!(
        "tileset contents: gltf-transform meshopt in {input} B, baked plain {plain} B, \
         baked meshopt {packed} B ({:.0} %)",
        100.0 * packed as f64 / plain as f64
    );
    assert!(
        packed < plain,
        "meshopt {packed} B is not smaller than plain {plain} B"
    );
    for c in &contents {
        let p = d.join("baked-plain/content").join(c);
        assert_eq!(Compression::of_file(&p), Compression::None);
        let q = d.join("baked-tiles/content").join(c);
        assert!(
            load(&p) == load(&q),
            "{} reads back differently",
            q.display()
        );
    }

    // 3D Tiles and glTF checks on every content.
    let checker = root().join("tools/validate-tileset.mjs");
    if root().join("tools/node_modules/3d-tiles-tools").is_dir() {
        let out = Command::new("node")
            .arg(&checker)
            .arg(d.join("baked-tiles/tileset.json"))
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{text}");
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(v["numErrors"], 0, "{v:#}");
        assert_eq!(v["contents"], 5, "{v:#}");
    } else {
        deocclude::testkit::skip_current("3D Tiles check: tools/node_modules/3d-tiles-tools");
    }

    // CesiumJS in headless Chromium shows the compressed tileset.
    let shot = d.join("cesium.png");
    if cesium_view(&d.join("baked-tiles/tileset.json"), &shot).is_none() {
        return;
    }
    if let Ok(keep) = std::env::var("DEOCCLUDE_KEEP_SHOT") {
        std::fs::copy(&shot, keep).unwrap();
    }
}
