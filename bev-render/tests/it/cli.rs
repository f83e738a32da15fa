//! The binary: a good run writes a complete scene; every kind of bad input ends with a
//! one-line error, a non-zero exit, and no trace in (or beside) `--out`.

use crate::common;

use deocclude::manifest::Scene;
use deocclude::mesh::{self, Material, Texture, TextureRef, Wrap};
use std::path::Path;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_bev-render"))
}

const GOOD_OBJ: &str = "v 0 0 1\nv 10 0 1\nv 10 8 2\nv 0 8 2\nf 1 2 3\nf 1 3 4\n";

/// Runs the binary; returns (success, stderr).
fn run(args: &[&str]) -> (bool, String) {
    let out = bin().args(args).output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Asserts a failed run: non-zero, a single `bev-render: error:` line containing
/// `needle`, nothing at `out`, and the folder holding `out` unchanged.
fn assert_fails(args: &[&str], out: &Path, needle: &str) {
    let parent = out.parent().unwrap();
    let before: Vec<_> = std::fs::read_dir(parent)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    let (ok, err) = run(args);
    assert!(!ok, "{args:?} succeeded");
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "{args:?}: stderr {err:?}");
    assert!(lines[0].starts_with("bev-render: error: "), "{err}");
    assert!(err.contains(needle), "{args:?}: {err:?} lacks {needle:?}");
    assert!(!out.exists(), "{args:?} left {}", out.display());
    let after: Vec<_> = std::fs::read_dir(parent)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(before, after, "{args:?} left files beside --out");
}

#[test]
fn good_obj_renders_a_scene() {
    let dir = tempfile::tempdir().unwrap();
    let obj = dir.path().join("quad.obj");
    std::fs::write(&obj, GOOD_OBJ).unwrap();
    let out = dir.path().join("scene");
    let (ok, err) = run(&[
        "--mesh",
        obj.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--gsd",
        "0.25",
        "--patch-size",
        "32",
        "--jobs",
        "2",
    ]);
    assert!(ok, "{err}");
    // The summary line (the progress bar is hidden: stderr is not a terminal).
    assert!(err.contains("patches") && err.contains("Mpx/s"), "{err}");
    let s = Scene::open(&out).unwrap();
    let m = &s.manifest;
    assert_eq!(m.source.format, "obj");
    assert_eq!(m.source.up_axis, "z");
    assert_eq!(m.source.sha256, deocclude::fsx::sha256_file(&obj).unwrap());
    assert_eq!((m.height_min, m.height_max), (1.0, 2.0));
    // 40 × 32 px at 32 px patches with 50 % overlap: 2 × 1 patches.
    assert_eq!((m.grid.cols, m.grid.rows, m.grid.step), (2, 1, 16));
    let hm = deocclude::raster::read_exr(&s.path(&m.patches[0].files.height).unwrap()).unwrap();
    // Pixel (0, 0) centre: x = 0.125, y = 7.875 → on the plane z = 1 + y/8.
    assert!(
        (hm.get(0, 0) - (1.0 + 7.875 / 8.0)).abs() < 1e-5,
        "{}",
        hm.get(0, 0)
    );
    // --quiet: nothing on stderr.
    let (ok, err) = run(&[
        "--mesh",
        obj.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--gsd",
        "0.5",
        "--quiet",
    ]);
    assert!(ok && err.is_empty(), "{err:?}");
}

#[test]
fn help_explains_itself() {
    let out = bin().arg("--help").output().unwrap();
    let s = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success());
    for w in [
        "--mesh",
        "--gsd",
        "--patch-size",
        "--overlap",
        "--bounds",
        "--up",
        "--jobs",
        "Examples:",
    ] {
        assert!(s.contains(w), "help lacks {w}");
    }
}

fn small_textured_mesh() -> mesh::Mesh {
    let mut m = common::textured_quad(
        0.0,
        0.0,
        8.0,
        8.0,
        1.0,
        image::RgbaImage::from_pixel(4, 4, image::Rgba([9, 99, 199, 255])),
        Wrap::Repeat,
    );
    m.materials = vec![Material {
        base_color_texture: Some(TextureRef {
            image: 0,
            tex_coord: 0,
            wrap_s: Wrap::Repeat,
            wrap_t: Wrap::Repeat,
        }),
        ..Default::default()
    }];
    m.images = vec![Texture {
        name: None,
        image: m.images[0].image.clone(),
    }];
    m
}

#[test]
fn bad_inputs_fail_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let out = d.join("scene");
    let o = out.to_str().unwrap();
    let write = |name: &str, bytes: &[u8]| {
        let p = d.join(name);
        std::fs::write(&p, bytes).unwrap();
        p.to_str().unwrap().to_string()
    };

    // A truncated GLB.
    let glb = mesh::glb::to_bytes(&small_textured_mesh()).unwrap();
    let full = write("whole.glb", &glb);
    let cut = write("cut.glb", &glb[..glb.len() / 2]);
    assert_fails(&["--mesh", &cut, "--out", o], &out, "cut.glb");

    // A glTF whose texture file is missing.
    let gltf = r#"{"asset":{"version":"2.0"},
      "buffers":[{"byteLength":36,"uri":"data:application/octet-stream;base64,AAAAAAAAAAAAAAAAAACAPwAAAAAAAAAAAAAAAAAAAAAAAIA/"}],
      "bufferViews":[{"buffer":0,"byteLength":36}],
      "accessors":[{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,0,1]}],
      "images":[{"uri":"missing.png"}],"textures":[{"source":0}],
      "materials":[{"pbrMetallicRoughness":{"baseColorTexture":{"index":0}}}],
      "meshes":[{"primitives":[{"attributes":{"POSITION":0},"material":0}]}],
      "nodes":[{"mesh":0}],"scenes":[{"nodes":[0]}],"scene":0}"#;
    let g = write("notex.gltf", gltf.as_bytes());
    assert_fails(&["--mesh", &g, "--out", o], &out, "missing.png");

    // OBJ with an index out of range, NaN vertices, no faces at all.
    let bad_idx = write("idx.obj", b"v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 9\n");
    assert_fails(&["--mesh", &bad_idx, "--out", o], &out, "idx.obj");
    let nan = write("nan.obj", b"v 0 0 0\nv 1 0 nan\nv 1 1 0\nf 1 2 3\n");
    assert_fails(&["--mesh", &nan, "--out", o], &out, "nan.obj");
    let empty = write("empty.obj", b"v 0 0 0\nv 1 0 0\nv 1 1 0\n");
    assert_fails(&["--mesh", &empty, "--out", o], &out, "empty.obj");
    assert_fails(
        &["--mesh", &write("nothing.obj", b""), "--out", o],
        &out,
        "nothing.obj",
    );
    // A file that does not exist, an unknown format.
    let nope = d.join("nope.glb");
    assert_fails(
        &["--mesh", nope.to_str().unwrap(), "--out", o],
        &out,
        "nope.glb",
    );
    assert_fails(
        &["--mesh", &write("m.stl", b"solid"), "--out", o],
        &out,
        "m.stl",
    );

    // Bad parameters on a good mesh.
    let good = write("good.obj", GOOD_OBJ.as_bytes());
    assert_fails(
        &["--mesh", &good, "--out", o, "--patch-size", "0"],
        &out,
        "patch-size",
    );
    assert_fails(
        &["--mesh", &good, "--out", o, "--bounds", "100,100,200,200"],
        &out,
        "miss the mesh",
    );
    assert_fails(
        &["--mesh", &good, "--out", o, "--bounds", "-1,-1,nan,5"],
        &out,
        "bounds",
    );
    assert_fails(
        &["--mesh", &good, "--out", o, "--overlap", "1"],
        &out,
        "overlap",
    );
    assert_fails(&["--mesh", &good, "--out", o, "--gsd", "-1"], &out, "gsd");
    assert_fails(
        &["--mesh", &good, "--out", o, "--gsd", "0.000001"],
        &out,
        "gsd",
    );
    // --out names a file: refused before any work, the file left alone.
    let file_out = write("taken", b"precious");
    let (ok, err) = run(&["--mesh", &good, "--out", &file_out]);
    assert!(
        !ok && err.lines().count() == 1 && err.contains("not a folder"),
        "{err}"
    );
    assert_eq!(std::fs::read(&file_out).unwrap(), b"precious");

    // The whole GLB renders.
    let (ok, err) = run(&[
        "--mesh",
        &full,
        "--out",
        o,
        "--gsd",
        "0.5",
        "--patch-size",
        "16",
        "--quiet",
    ]);
    assert!(ok, "{err}");
    assert_eq!(Scene::open(&out).unwrap().manifest.source.up_axis, "y");
}

#[test]
fn failed_run_leaves_the_previous_scene_unchanged() {
    let dir = tempfile::tempdir().unwrap();
    let obj = dir.path().join("quad.obj");
    std::fs::write(&obj, GOOD_OBJ).unwrap();
    let out = dir.path().join("scene");
    let (m, o) = (obj.to_str().unwrap(), out.to_str().unwrap());
    let (ok, err) = run(&[
        "--mesh",
        m,
        "--out",
        o,
        "--gsd",
        "0.5",
        "--patch-size",
        "16",
        "--quiet",
    ]);
    assert!(ok, "{err}");
    let manifest = std::fs::read(out.join("manifest.json")).unwrap();
    let cut = dir.path().join("cut.obj");
    std::fs::write(&cut, "v 0 0 0\nv 1 0 0\nf 1 2 3\n").unwrap();
    for args in [
        vec!["--mesh", cut.to_str().unwrap(), "--out", o],
        vec!["--mesh", m, "--out", o, "--bounds", "50,50,60,60"],
    ] {
        let (ok, err) = run(&args);
        assert!(!ok && err.lines().count() == 1, "{err}");
        assert_eq!(std::fs::read(out.join("manifest.json")).unwrap(), manifest);
        assert!(Scene::open(&out).is_ok());
    }
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 3);
}

#[test]
fn like_reproduces_the_grid_of_an_existing_scene() {
    let dir = tempfile::tempdir().unwrap();
    let obj = dir.path().join("quad.obj");
    std::fs::write(&obj, GOOD_OBJ).unwrap();
    // A second mesh on the same frame with a different footprint: default bounds would
    // give another grid, --like gives the first one.
    let obj2 = dir.path().join("small.obj");
    std::fs::write(&obj2, "v 0 0 1\nv 6 1 1\nv 6 5 2\nf 1 2 3\n").unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let (ok, err) = run(&[
        "--mesh",
        &s(&obj),
        "--out",
        &s(&a),
        "--gsd",
        "0.3",
        "--patch-size",
        "24",
        "--overlap",
        "0.25",
        "--bounds",
        "-1.5,-0.7,11.1,9.3",
        "--quiet",
    ]);
    assert!(ok, "{err}");
    let (ok, err) = run(&[
        "--mesh",
        &s(&obj2),
        "--like",
        &s(&a),
        "--out",
        &s(&b),
        "--quiet",
    ]);
    assert!(ok, "{err}");
    let (ma, mb) = (
        Scene::open(&a).unwrap().manifest,
        Scene::open(&b).unwrap().manifest,
    );
    assert_eq!(ma.grid, mb.grid);
    assert_eq!(ma.bounds, mb.bounds);
    assert_eq!(ma.patches.len(), mb.patches.len());
    for (pa, pb) in ma.patches.iter().zip(&mb.patches) {
        assert_eq!(
            (pa.id.as_str(), pa.x0, pa.y0),
            (pb.id.as_str(), pb.x0, pb.y0)
        );
    }
    // Another frame (an OBJ's origin is its floored minimum) is refused, not shifted.
    let obj3 = dir.path().join("moved.obj");
    std::fs::write(&obj3, "v 1 1 1\nv 6 1 1\nv 6 5 2\nf 1 2 3\n").unwrap();
    let c = dir.path().join("c");
    assert_fails(
        &["--mesh", &s(&obj3), "--like", &s(&a), "--out", &s(&c)],
        &c,
        "origin",
    );
    // --like excludes the grid flags it replaces.
    let (ok, _) = run(&[
        "--mesh",
        &s(&obj2),
        "--like",
        &s(&a),
        "--out",
        &s(&b),
        "--gsd",
        "1",
    ]);
    assert!(!ok);
}
