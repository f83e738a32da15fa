//! The samples walk (issue 20): every converted variant and every mesh tileset we have is
//! read by our reader and its triangles counted against an independent count
//! (`tools/count-triangles.mjs`: gltf-transform with its own Draco and meshopt decoders,
//! walking the same scene graph), file by file. Equal counts everywhere mean no geometry
//! was dropped in silence: a format we cannot read must be an error, never fewer
//! triangles.
//!
//! Walked: the test port plain and as gltf-transform writes it (Draco, meshopt, quantize,
//! WebP) and gltfpack (meshopt + quantization, `-cc`); the real Autzen lot mesh
//! (`../shared/data`) plain, Draco and meshopt; the test tileset with GLB, b3dm and
//! meshopt-compressed content. Without gltf-transform, gltfpack or the shared data the
//! test records a skip (`deocclude::testkit::skip`, a failure under
//! `DEOCCLUDE_REQUIRE_ALL=1`).

mod common;
use common::*;
use deocclude::mesh::MeshLimits;
use deocclude::tiles::Tileset;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The reference count: total triangles drawn and, per file, its own count.
fn reference(p: &Path) -> (usize, serde_json::Map<String, serde_json::Value>) {
    let out = run_ok(
        Command::new("node")
            .arg(root().join("tools/count-triangles.mjs"))
            .arg(p),
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    (
        v["triangles"].as_u64().unwrap() as usize,
        v["files"].as_object().unwrap().clone(),
    )
}

/// Our count: a mesh file through `mesh::load`, a tileset content by content (every
/// level, as `Tileset::load_content` reads it for remesh and texture-bake).
fn ours(p: &Path) -> (usize, usize) {
    if p.extension().is_some_and(|e| e == "json") {
        return ours_tileset(p);
    }
    let (tris, _) = mesh_file(p);
    (tris, 1)
}

/// A mesh file's triangle count and bounding box.
fn mesh_file(p: &Path) -> (usize, ([f32; 3], [f32; 3])) {
    let m =
        deocclude::mesh::load(p, None, &MeshLimits::default()).unwrap_or_else(|e| panic!("{e:#}"));
    (
        m.triangle_count(),
        deocclude::mesh::bounding_box(&m).unwrap(),
    )
}

fn ours_tileset(p: &Path) -> (usize, usize) {
    let lim = MeshLimits::default();
    let ts = Tileset::open(p).unwrap_or_else(|e| panic!("{e:#}"));
    let contents = ts.contents();
    let tris = contents
        .iter()
        .map(|&c| {
            ts.load_content(c, None, &lim)
                .unwrap_or_else(|e| panic!("{e:#}"))
                .triangle_count()
        })
        .sum();
    (tris, contents.len())
}

#[test]
fn every_variant_and_tileset_reads_every_triangle() {
    let gt = root().join("tools/node_modules/.bin/gltf-transform");
    let gp = root().join("tools/node_modules/.bin/gltfpack");
    if !gt.is_file() || !gp.is_file() {
        deocclude::testkit::skip_current(
            "samples walk: tools/node_modules has no gltf-transform or gltfpack (make setup)",
        );
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    run_ok(
        Command::new(bin("gen-scene"))
            .args(["--preset", "test", "--out"])
            .arg(d.join("in")),
    );
    let mut walk: Vec<PathBuf> = vec![];
    let variants = |src: &Path, stem: &str, walk: &mut Vec<PathBuf>| {
        walk.push(src.to_path_buf());
        for v in ["draco", "meshopt", "quantize", "webp"] {
            let dst = d.join(format!("{stem}-{v}.glb"));
            run_ok(Command::new(&gt).arg(v).arg(src).arg(&dst));
            walk.push(dst);
        }
        let dst = d.join(format!("{stem}-gltfpack.glb"));
        run_ok(
            Command::new(&gp)
                .arg("-i")
                .arg(src)
                .arg("-o")
                .arg(&dst)
                .arg("-cc"),
        );
        walk.push(dst);
    };
    variants(&d.join("in/port.glb"), "port", &mut walk);
    let lot = root().join("../shared/data/autzen-lot-north/lot-north-textured.glb");
    if lot.is_file() {
        variants(&lot, "lot", &mut walk);
    } else {
        deocclude::testkit::skip_current(&format!("samples walk: {} missing", lot.display()));
    }
    for (name, extra) in [("tiles-glb", None), ("tiles-b3dm", Some("--b3dm"))] {
        run_ok(
            Command::new(bin("gen-scene"))
                .args(["tileset", "--preset", "test", "--out"])
                .arg(d.join(name))
                .args(extra),
        );
        walk.push(d.join(name).join("tileset.json"));
    }
    // The GLB tileset again with every content meshopt-compressed by gltf-transform.
    run_ok(
        Command::new(bin("gen-scene"))
            .args(["tileset", "--preset", "test", "--out"])
            .arg(d.join("tiles-meshopt")),
    );
    for e in std::fs::read_dir(d.join("tiles-meshopt/content")).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|e| e == "glb") {
            run_ok(Command::new(&gt).arg("meshopt").arg(&p).arg(&p));
        }
    }
    walk.push(d.join("tiles-meshopt/tileset.json"));

    let mut total = 0;
    let mut report = vec![];
    for p in &walk {
        let (want, files) = reference(p);
        let (got, contents) = ours(p);
        let meshes = files.values().filter(|v| v.as_u64() != Some(0)).count();
        report.push(format!(
            "{}: {got} triangles in {contents} file(s), reference {want}",
            p.strip_prefix(d).unwrap_or(p).display()
        ));
        assert_eq!(
            got,
            want,
            "{} reads {got} triangles, the file draws {want} ({files:?})",
            p.display()
        );
        assert_eq!(contents, meshes, "{}: mesh contents read", p.display());
        assert!(want > 1000, "{}: only {want} triangles", p.display());
        total += got;
    }
    eprintln!("{}", report.join("\n"));
    let expected_files = if lot.is_file() { 15 } else { 9 };
    assert_eq!(walk.len(), expected_files);
    assert!(total > 1_000_000, "{total} triangles walked");
}
