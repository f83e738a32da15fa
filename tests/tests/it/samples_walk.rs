//! The samples walk (issue 20): every converted variant and every mesh tileset we have is
//! read by our reader and its triangles counted against an independent count
//! (`tools/count-triangles.mjs`: gltf-transform with its own Draco and meshopt decoders,
//! walking the same scene graph), file by file. Equal counts everywhere mean no geometry
//! was dropped in silence: a format we cannot read must be an error, never fewer
//! triangles.
//!
//! Walked: the test port plain and as gltf-transform writes it (Draco, meshopt, quantize,
//! WebP) and gltfpack (meshopt + quantization, `-cc`); the port's mesh used by six nodes,
//! and the same as gltf-transform `instance` writes it (`EXT_mesh_gpu_instancing`); the
//! real Autzen lot mesh (`../shared/data`) plain, Draco and meshopt; the test tileset with
//! GLB, b3dm and meshopt-compressed content; the same as implicit quadtree and octree
//! tilesets (counted through 3d-tiles-tools' own implicit traversal). The CesiumGS
//! 3d-tiles-samples tilesets are not walked: no package registry ships them
//! (`docs/3d-tiles.md`). Without gltf-transform, gltfpack or the shared data the test
//! records a skip (`deocclude::testkit::skip`, a failure under `DEOCCLUDE_REQUIRE_ALL=1`).

use crate::common;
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

/// A mesh file's triangle count and world bounding box (the scene frame plus the mesh
/// origin, which a tool may move into the vertices).
fn mesh_file(p: &Path) -> (usize, ([f64; 3], [f64; 3])) {
    let m =
        deocclude::mesh::load(p, None, &MeshLimits::default()).unwrap_or_else(|e| panic!("{e:#}"));
    let (lo, hi) = deocclude::mesh::bounding_box(&m).unwrap();
    let w = |v: [f32; 3]| std::array::from_fn(|k| m.origin[k] + v[k] as f64);
    (m.triangle_count(), (w(lo), w(hi)))
}

/// The largest distance between the corners of two boxes, per axis.
fn box_offset(a: &([f64; 3], [f64; 3]), b: &([f64; 3], [f64; 3])) -> f64 {
    (0..3)
        .map(|k| (a.0[k] - b.0[k]).abs().max((a.1[k] - b.1[k]).abs()))
        .fold(0.0, f64::max)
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

/// `glb` with its first meshed node's mesh used by `copies` more nodes under the same
/// parent, `step` metres apart along X.
fn repeat_mesh(glb: &Path, copies: usize, step: f64) -> Vec<u8> {
    let b = std::fs::read(glb).unwrap();
    let n = u32::from_le_bytes(b[12..16].try_into().unwrap()) as usize;
    let mut j: serde_json::Value = serde_json::from_slice(&b[20..20 + n]).unwrap();
    let nodes = j["nodes"].as_array().unwrap();
    let (mi, mesh) = nodes
        .iter()
        .enumerate()
        .find_map(|(i, n)| n.get("mesh").map(|m| (i, m.clone())))
        .unwrap();
    let parent = nodes.iter().position(|n| {
        n["children"]
            .as_array()
            .is_some_and(|c| c.iter().any(|c| c.as_u64() == Some(mi as u64)))
    });
    for k in 1..=copies {
        let i = j["nodes"].as_array().unwrap().len();
        j["nodes"]
            .as_array_mut()
            .unwrap()
            .push(serde_json::json!({"mesh": mesh, "translation": [step * k as f64, 0.0, 0.0]}));
        let list = match parent {
            Some(p) => &mut j["nodes"][p]["children"],
            None => &mut j["scenes"][0]["nodes"],
        };
        list.as_array_mut().unwrap().push(i.into());
    }
    let mut js = serde_json::to_vec(&j).unwrap();
    js.resize(js.len().next_multiple_of(4), b' ');
    let rest = &b[20 + n..];
    let mut out = Vec::with_capacity(20 + js.len() + rest.len());
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&((20 + js.len() + rest.len()) as u32).to_le_bytes());
    out.extend_from_slice(&(js.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&js);
    out.extend_from_slice(rest);
    out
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
    // Each variant also lies where its source does: its world bounding box within 1/4096
    // of the source's extent (both tools quantize positions to 14 bits), so the triangles
    // that are there are the right ones, not decoder garbage.
    let variants = |src: &Path, stem: &str, walk: &mut Vec<PathBuf>| {
        walk.push(src.to_path_buf());
        let (_, want) = mesh_file(src);
        let tol = (0..3).map(|k| want.1[k] - want.0[k]).fold(0.0, f64::max) / 4096.0;
        let check = |p: &Path| {
            let off = box_offset(&mesh_file(p).1, &want);
            assert!(
                off <= tol,
                "{}: bounding box {off} m off (> {tol} m)",
                p.display()
            );
        };
        for v in ["draco", "meshopt", "quantize", "webp"] {
            let dst = d.join(format!("{stem}-{v}.glb"));
            run_ok(Command::new(&gt).arg(v).arg(src).arg(&dst));
            check(&dst);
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
        check(&dst);
        walk.push(dst);
    };
    variants(&d.join("in/port.glb"), "port", &mut walk);
    // Instancing: the port's mesh used by five more nodes 100 m apart, then the same as
    // gltf-transform `instance` writes it (one node, EXT_mesh_gpu_instancing, 6
    // instances); both must read 6 × the triangles and cover the same 560 m wide box.
    let repeated = d.join("port-repeated.glb");
    std::fs::write(&repeated, repeat_mesh(&d.join("in/port.glb"), 5, 100.0)).unwrap();
    let instanced = d.join("port-instanced.glb");
    run_ok(
        Command::new(&gt)
            .arg("instance")
            .arg(&repeated)
            .arg(&instanced),
    );
    let (tr, br) = mesh_file(&repeated);
    let (ti, bi) = mesh_file(&instanced);
    assert_eq!((tr, ti), (720_000, 720_000));
    // gltf-transform moves the port's placement (5.9e6 m north) into the f32 instance
    // translations, whose step there is 0.5 m.
    let off = box_offset(&br, &bi);
    assert!(off <= 1.0, "instanced box {off} m off the repeated one");
    assert!(br.1[0] - br.0[0] > 559.0, "copies not spread: {br:?}");
    walk.extend([repeated, instanced]);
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
    // Implicit tiling (3D Tiles 1.1): a quadtree with two levels per subtree (17 subtree
    // files) and an octree in one subtree, 4 x 4 leaves; the reference expands them with
    // 3d-tiles-tools' traverser, we with our own subtree reader.
    for (name, scheme, levels) in [("quadtree", "quadtree", "2"), ("octree", "octree", "3")] {
        let dir = d.join(format!("tiles-implicit-{name}"));
        run_ok(
            Command::new(bin("gen-scene"))
                .args(["tileset", "--preset", "test", "--leaves", "4", "--implicit"])
                .args([scheme, "--subtree-levels", levels, "--out"])
                .arg(&dir),
        );
        walk.push(dir.join("tileset.json"));
    }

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
    let expected_files = if lot.is_file() { 19 } else { 13 };
    assert_eq!(walk.len(), expected_files);
    assert!(total > 1_000_000, "{total} triangles walked");
}
