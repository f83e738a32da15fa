//! Inconsistent inputs: a clear error, a non-zero exit and no output at all.

use crate::common;

use deocclude::manifest::{StageManifest, keys};
use deocclude::mesh::{self, MeshLimits};
use image::GrayImage;
use std::process::Command;

fn assert_nothing_written(fx: &common::Fixture) {
    let out = fx.out();
    assert!(!out.exists(), "{} was written", out.display());
    assert!(!out.parent().unwrap().join("remesh.json").exists());
}

fn err(args: &remesh::Args) -> String {
    format!("{:#}", remesh::run_args(args).unwrap_err())
}

#[test]
fn inconsistent_inputs_are_refused_without_output() {
    let fx = common::fixture(3);

    // The clean mesh is not the one the scene was rendered from.
    let mut a = fx.args();
    a.mesh = fx.clean_path.clone();
    let e = err(&a);
    assert!(
        e.contains("not the mesh the scene was rendered from") && e.contains("--force"),
        "{e}"
    );
    assert_nothing_written(&fx);

    // Even with --force, a mesh elsewhere in the world is refused.
    let mut far = mesh::load(&fx.mesh_path, None, &MeshLimits::default()).unwrap();
    far.origin[0] += 5000.0;
    let far_path = fx.dir.path().join("far.glb");
    mesh::glb::write(&far_path, &far).unwrap();
    let mut a = fx.args();
    a.mesh = far_path;
    a.force = true;
    let e = err(&a);
    assert!(e.contains("outside the scene bounds"), "{e}");
    assert_nothing_written(&fx);

    // A merge distance that is not positive.
    for d in [0.0, -1.0, f64::NAN] {
        let mut a = fx.args();
        a.merge_distance = d;
        assert!(err(&a).contains("--merge-distance"), "{d}");
    }
    assert_nothing_written(&fx);

    // A mask of the wrong size.
    let mm = StageManifest::open(&fx.masks, "masks", None).unwrap();
    let id = mm.patches[1].id.clone();
    let mask_path = mm.file(&fx.masks, &id, keys::MASK).unwrap();
    let saved = std::fs::read(&mask_path).unwrap();
    deocclude::raster::write_png(&mask_path, &GrayImage::new(100, 100)).unwrap();
    let e = err(&fx.args());
    assert!(e.contains("100×100") && e.contains(&id), "{e}");
    assert_nothing_written(&fx);
    std::fs::write(&mask_path, saved).unwrap();

    // A missing inpainted height patch.
    let im = StageManifest::open(&fx.inpainted, "inpainted", None).unwrap();
    let hp = im.file(&fx.inpainted, &id, keys::HEIGHT).unwrap();
    let saved = std::fs::read(&hp).unwrap();
    std::fs::remove_file(&hp).unwrap();
    let e = err(&fx.args());
    assert!(e.contains("missing") && e.contains(&id), "{e}");
    assert_nothing_written(&fx);

    // The binary: one error line, exit status 1, nothing written.
    let out = Command::new(env!("CARGO_BIN_EXE_remesh"))
        .args(["--mesh".as_ref(), fx.mesh_path.as_os_str()])
        .args(["--scene".as_ref(), fx.scene.as_os_str()])
        .args(["--masks".as_ref(), fx.masks.as_os_str()])
        .args(["--inpainted".as_ref(), fx.inpainted.as_os_str()])
        .args(["--out".as_ref(), fx.out().as_os_str()])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.starts_with("remesh: error: ") && stderr.contains("missing"),
        "{stderr}"
    );
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    assert!(out.stdout.is_empty());
    assert_nothing_written(&fx);
    std::fs::write(&hp, saved).unwrap();

    // With everything restored it runs; with small atlas pages the crops are cut into
    // chunks over several pages, each within the limit, and the GLB stays valid.
    let mut a = fx.args();
    a.atlas_max = 128;
    let r = remesh::run_args(&a).unwrap();
    assert!(fx.out().is_file());
    let pages = &r.output.atlas_pages;
    assert!(pages.len() > 1, "{pages:?}");
    assert!(
        pages.iter().all(|p| p[0] <= 128 && p[1] <= 128),
        "{pages:?}"
    );
    assert!(r.output.atlas_crops > pages.len());
    // The extras name exactly the atlas primitives (those sampling TEXCOORD_1), each with
    // the original material texture-bake needs to fold it back.
    let m = deocclude::mesh::load(&fx.out(), None, &Default::default()).unwrap();
    let desc = &m.extras.as_ref().unwrap()["deocclude_blend_mask"];
    let listed: Vec<usize> = desc["atlas_primitives"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    let atlas: Vec<usize> = (0..m.primitives.len())
        .filter(|&i| {
            m.primitives[i]
                .material
                .and_then(|k| m.materials[k].base_color_texture.as_ref())
                .is_some_and(|t| t.tex_coord == 1)
        })
        .collect();
    assert!(listed.len() > 1, "{listed:?}");
    assert_eq!(listed, atlas);
    assert_eq!(
        desc["source_materials"].as_array().unwrap().len(),
        listed.len()
    );
    if let Some((ok, text)) = common::validate_gltf(&fx.out()) {
        assert!(ok, "{text}");
    }
}

#[test]
fn help_explains_itself() {
    let out = Command::new(env!("CARGO_BIN_EXE_remesh"))
        .arg("--help")
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for want in [
        "--merge-distance",
        "--inpainted",
        "Examples:",
        "remesh.json",
        "--jobs",
    ] {
        assert!(text.contains(want), "help lacks {want}");
    }
}
