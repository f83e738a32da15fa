//! The Makefile: a whole run, then a second `make` that has nothing to do, and touching
//! the masks re-runs only inpaint and later stages. Also the pipeline with both example
//! external tools swapped in.

use crate::common;
use common::*;
use std::process::Command;

fn make(d: &std::path::Path, extra: &[&str]) -> Command {
    let mut c = Command::new("make");
    c.current_dir(root())
        .arg("--no-print-directory")
        .arg("all")
        .arg(format!("MESH={}", d.join("input/port.glb").display()))
        .arg(format!("OUT={}", d.join("run").display()))
        // The binaries of this test build, not a release build.
        .arg("CARGO=true")
        .arg(format!("BEV_RENDER={}", bin("bev-render").display()))
        .arg(format!("SEGMENT={}", bin("segment").display()))
        .arg(format!("INPAINT={}", bin("inpaint").display()))
        .arg(format!("REMESH={}", bin("remesh").display()))
        .arg(format!("TEXTURE_BAKE={}", bin("texture-bake").display()))
        .arg(format!("REPORT={}", bin("report").display()))
        .arg("PATCH_SIZE=256")
        .arg("QUIET=1")
        .args(extra);
    c
}

#[test]
fn make_redoes_only_what_changed() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    run_ok(
        stage("gen-scene")
            .args(["--preset", "test", "--out"])
            .arg(d.join("input")),
    );
    run_ok(&mut make(d, &[]));
    let run = d.join("run");
    for f in [
        "scene/manifest.json",
        "masks/manifest.json",
        "inpainted/manifest.json",
        "remeshed.glb",
        "baked.glb",
        "report/index.html",
    ] {
        assert!(run.join(f).is_file(), "{f} missing after make all");
    }
    // Up to date: a second make runs no stage (only the phony cargo step and messages).
    let stages = [
        "bev-render",
        "segment",
        "inpaint",
        "remesh",
        "texture-bake",
        "report",
    ];
    let planned = |extra: &[&str]| -> Vec<&'static str> {
        let out = run_ok(&mut make(d, extra));
        let plan = String::from_utf8_lossy(&out.stdout).into_owned();
        stages
            .iter()
            .copied()
            .filter(|t| plan.contains(&bin(t).display().to_string()))
            .collect()
    };
    assert_eq!(
        planned(&["-n"]),
        Vec::<&str>::new(),
        "a second make would redo work"
    );
    // Touch the masks: inpaint and later run again, bev-render and segment do not.
    let t = std::fs::File::options()
        .append(true)
        .open(run.join("masks/manifest.json"))
        .unwrap();
    t.set_modified(std::time::SystemTime::now() + std::time::Duration::from_secs(2))
        .unwrap();
    assert_eq!(
        planned(&["-n"]),
        vec!["bev-render", "inpaint", "remesh", "texture-bake", "report"],
        "only inpaint and later (bev-render renders the cleaned mesh for the report)"
    );
}

#[test]
fn pipeline_runs_with_the_external_example_tools() {
    if !python_or_skip(&["numpy", "cv2"], "the example tools") {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    prepare(d, 512);
    let py = python();
    let ex = root().join("examples");
    let stages = Stages {
        // Masks "drawn by hand": the truth footprints, grown over the one-cell ramp.
        segment: vec![
            py.clone(),
            ex.join("drawn_masks_segment.py").display().to_string(),
            "--drawn".into(),
            d.join("truth-masks/occluders").display().to_string(),
            "--dilate".into(),
            "6".into(),
        ],
        inpaint: vec![py, ex.join("opencv_inpaint.py").display().to_string()],
    };
    let s = pipeline(d, &stages);
    eprintln!("scores: {s:#}");
    let h_before = num(&s, "regions.occluders.results.before.height_rmse_m");
    let h_inp = num(&s, "regions.occluders.results.ours.height_rmse_m");
    let h_final = num(&s, "regions.occluders.results.final_mesh.height_rmse_m");
    assert!(
        h_inp < 0.12 * h_before,
        "external inpainter: height RMSE {h_inp} m vs {h_before} m"
    );
    assert!(
        h_final <= h_inp + 0.05,
        "final mesh {h_final} m vs inpainted {h_inp} m"
    );
    let (p_before, p_inp) = (
        num(&s, "regions.occluders.results.before.color_psnr_db"),
        num(&s, "regions.occluders.results.ours.color_psnr_db"),
    );
    assert!(
        p_inp > p_before + 3.0,
        "PSNR {p_inp} dB vs {p_before} dB before"
    );
    for glb in ["remeshed.glb", "baked.glb"] {
        if let Some(r) = validate_gltf(&d.join(glb)) {
            assert_eq!(r["numErrors"], 0, "{glb}: {r:#}");
        }
    }
}
