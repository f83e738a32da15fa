//! The command line end to end on files: report, output GLB, validator, bad input.

use crate::common;

use clap::Parser;
use common::*;
use deocclude::mesh::{self, MeshLimits};
use std::path::{Path, PathBuf};
use texture_bake::cli::{Cli, REPORT_FILE, run_with};

fn cli(mesh: &Path, folders: &(PathBuf, PathBuf, PathBuf), out: &Path) -> Cli {
    Cli::parse_from([
        "texture-bake".as_ref(),
        "--mesh".as_ref(),
        mesh.as_os_str(),
        "--scene".as_ref(),
        folders.0.as_os_str(),
        "--masks".as_ref(),
        folders.1.as_os_str(),
        "--inpainted".as_ref(),
        folders.2.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
        "--quiet".as_ref(),
        "--jobs".as_ref(),
        "2".as_ref(),
    ])
}

#[test]
fn bakes_a_glb_with_report_and_passes_the_validator() {
    let dir = tempfile::tempdir().unwrap();
    let (dirty, _) = mesh(true);
    let (clean, _) = mesh(false);
    let folders = write_folders(dir.path(), &dirty, &clean);
    let input = dir.path().join("dirty.glb");
    mesh::glb::write(&input, &dirty).unwrap();
    let out_dir = dir.path().join("out");
    let out = out_dir.join("baked.glb");
    run_with(cli(&input, &folders, &out)).unwrap();
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out_dir.join(REPORT_FILE)).unwrap()).unwrap();
    for k in [
        "texels_baked",
        "triangles_baked",
        "cross_chart_found",
        "cross_chart_fixed",
        "seconds",
    ] {
        assert!(report.get(k).is_some(), "report lacks {k}: {report}");
    }
    assert!(report["texels_baked"].as_u64().unwrap() > 4000);
    let input_mesh = mesh::load(&input, None, &MeshLimits::default()).unwrap();
    let baked = mesh::load(&out, None, &MeshLimits::default()).unwrap();
    assert_eq!(baked.origin, input_mesh.origin);
    assert_eq!(baked.primitives.len(), input_mesh.primitives.len());
    for (a, b) in baked.primitives.iter().zip(&input_mesh.primitives) {
        assert_eq!(a.positions, b.positions);
        assert_eq!(a.indices, b.indices);
        assert!(a.uv0.is_some() && a.uv1.is_none());
    }
    assert_ne!(baked.images[0].image, input_mesh.images[0].image);
    if let Some(errors) = validator_errors(&out) {
        assert_eq!(errors, 0, "the glTF validator reports errors");
    }
}

/// Runs on a broken input and checks: error mentioning `want`, no GLB, no report.
fn refuses(dir: &Path, input: &Path, want: &str) {
    let (dirty, _) = mesh(true);
    let (clean, _) = mesh(false);
    let folders = write_folders(&dir.join("f"), &dirty, &clean);
    let out = dir.join("out/baked.glb");
    let e = run_with(cli(input, &folders, &out)).unwrap_err();
    let msg = format!("{e:#}");
    assert!(msg.contains(want), "{msg}");
    assert!(!out.exists() && !dir.join("out").join(REPORT_FILE).exists());
    let leftovers = std::fs::read_dir(dir.join("out")).map_or(0, |d| d.count());
    assert_eq!(leftovers, 0);
}

#[test]
fn bad_meshes_are_refused_without_output() {
    let dir = tempfile::tempdir().unwrap();
    // No UVs.
    let (mut m, _) = mesh(true);
    m.primitives[0].uv0 = None;
    m.materials[0].base_color_texture = None;
    m.images.clear();
    let p = dir.path().join("no-uv.glb");
    mesh::glb::write(&p, &m).unwrap();
    refuses(&dir.path().join("a"), &p, "no texture coordinates");
    // UVs but no texture.
    let (mut m, _) = mesh(true);
    m.materials[0].base_color_texture = None;
    m.images.clear();
    let p = dir.path().join("no-texture.glb");
    mesh::glb::write(&p, &m).unwrap();
    refuses(&dir.path().join("b"), &p, "no base color texture");
    // A texture that cannot be decoded: garble the embedded PNG after its signature.
    let (m, _) = mesh(true);
    let mut bytes = mesh::glb::to_bytes(&m).unwrap();
    let sig = [0x89u8, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];
    let at = bytes
        .windows(8)
        .position(|w| w == sig)
        .expect("embedded PNG");
    for b in &mut bytes[at + 16..at + 64] {
        *b ^= 0x5a;
    }
    let p = dir.path().join("bad-texture.glb");
    std::fs::write(&p, &bytes).unwrap();
    refuses(&dir.path().join("c"), &p, "bad-texture.glb");
}

#[test]
fn bad_parameters_and_folders_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (dirty, _) = mesh(true);
    let (clean, _) = mesh(false);
    let folders = write_folders(dir.path(), &dirty, &clean);
    let input = dir.path().join("dirty.glb");
    mesh::glb::write(&input, &dirty).unwrap();
    let out = dir.path().join("o/x.glb");
    let mut c = cli(&input, &folders, &out);
    c.feather = f64::NAN;
    assert!(format!("{:#}", run_with(c).unwrap_err()).contains("--feather"));
    let c = cli(&input, &folders, &dir.path().join("o/x.gltf"));
    assert!(format!("{:#}", run_with(c).unwrap_err()).contains(".glb"));
    // Masks given where the inpainted folder is expected.
    let swapped = (folders.0.clone(), folders.2.clone(), folders.1.clone());
    let e = format!("{:#}", run_with(cli(&input, &swapped, &out)).unwrap_err());
    assert!(e.contains("kind"), "{e}");
    // A mask patch of the wrong size.
    let first = std::fs::read_dir(&folders.1)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "png"))
        .unwrap();
    deocclude::raster::write_png(&first, &image::GrayImage::new(8, 8)).unwrap();
    let e = format!("{:#}", run_with(cli(&input, &folders, &out)).unwrap_err());
    assert!(e.contains("8×8"), "{e}");
    assert!(!out.exists());
}
