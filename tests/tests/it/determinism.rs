//! Determinism (issue 9): every stage, run twice on the same inputs — once with
//! `--jobs 1`, once with `--jobs 2` — writes byte-identical files. The only exceptions are
//! the run reports beside the GLBs, which carry wall-clock timings and the output path as
//! given (`remesh.json`: `timing.*_s`; `texture-bake.json`: `seconds`, `output`): those
//! fields are removed before comparing, everything else in them must match.

use crate::common;
use common::*;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Every file under `dir` (relative path → bytes).
fn files(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(root: &Path, d: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                out.insert(
                    p.strip_prefix(root).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

/// A run report without the fields that are timings or echo the command line.
fn report_without_volatile(bytes: &[u8]) -> Value {
    let mut v: Value = serde_json::from_slice(bytes).unwrap();
    if let Some(t) = v.get_mut("timing").and_then(|t| t.as_object_mut()) {
        t.retain(|k, _| !k.ends_with("_s"));
    }
    if let Some(o) = v.as_object_mut() {
        o.remove("seconds");
        o.remove("output");
    }
    v
}

fn compare(stage: &str, a: &Path, b: &Path) -> Vec<String> {
    let (fa, fb) = (files(a), files(b));
    let mut diffs = vec![];
    if fa.keys().ne(fb.keys()) {
        diffs.push(format!(
            "{stage}: file lists differ: {:?} vs {:?}",
            fa.keys().collect::<Vec<_>>(),
            fb.keys().collect::<Vec<_>>()
        ));
        return diffs;
    }
    for (k, va) in &fa {
        let vb = &fb[k];
        let name = k.file_name().unwrap().to_string_lossy();
        let same = if name == "remesh.json" || name == "texture-bake.json" {
            report_without_volatile(va) == report_without_volatile(vb)
        } else {
            va == vb
        };
        if !same {
            diffs.push(format!("{stage}: {} differs", k.display()));
        }
    }
    eprintln!(
        "{stage}: {} files identical across --jobs 1 / --jobs 2",
        fa.len()
    );
    diffs
}

#[test]
fn every_stage_is_byte_identical_across_runs_and_job_counts() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    run_ok(
        stage("gen-scene")
            .args(["--preset", "test", "--out"])
            .arg(d.join("input")),
    );
    let mesh = d.join("input/port.glb");
    let mesh_os = mesh.as_os_str().to_owned();
    // Run `j` writes into d/j<j>/…; later stages read run 1's inputs, so each stage is
    // compared on identical inputs.
    let out = |j: u32, s: &str| d.join(format!("j{j}")).join(s);
    let run = |tool: &str, j: u32, args: &[&std::ffi::OsStr]| {
        let mut c = Command::new(bin(tool));
        c.arg("--quiet").args(args).args(["--jobs", &j.to_string()]);
        run_ok(&mut c);
    };
    let o = |p: &Path| p.as_os_str().to_owned();
    let mut diffs = vec![];
    for j in [1, 2] {
        std::fs::create_dir_all(out(j, "glb")).unwrap();
        run(
            "bev-render",
            j,
            &[
                "--mesh".as_ref(),
                o(&mesh).as_ref(),
                "--out".as_ref(),
                o(&out(j, "scene")).as_ref(),
                "--gsd".as_ref(),
                "0.2".as_ref(),
                "--patch-size".as_ref(),
                "64".as_ref(),
            ],
        );
    }
    diffs.extend(compare("bev-render", &out(1, "scene"), &out(2, "scene")));
    let scene = o(&out(1, "scene"));
    for j in [1, 2] {
        run(
            "segment",
            j,
            &[
                "--scene".as_ref(),
                scene.as_ref(),
                "--out".as_ref(),
                o(&out(j, "masks")).as_ref(),
                "--ground-window".as_ref(),
                "12".as_ref(),
            ],
        );
    }
    diffs.extend(compare("segment", &out(1, "masks"), &out(2, "masks")));
    let masks = o(&out(1, "masks"));
    for j in [1, 2] {
        run(
            "inpaint",
            j,
            &[
                "--scene".as_ref(),
                scene.as_ref(),
                "--masks".as_ref(),
                masks.as_ref(),
                "--out".as_ref(),
                o(&out(j, "inpainted")).as_ref(),
                "--step-split".as_ref(),
                "1.5".as_ref(),
            ],
        );
    }
    diffs.extend(compare(
        "inpaint",
        &out(1, "inpainted"),
        &out(2, "inpainted"),
    ));
    let inp = o(&out(1, "inpainted"));
    let io = [
        "--scene".as_ref(),
        scene.as_ref(),
        "--masks".as_ref(),
        masks.as_ref(),
        "--inpainted".as_ref(),
        inp.as_ref(),
    ];
    for j in [1, 2] {
        let r = o(&out(j, "glb").join("remeshed.glb"));
        let args = [
            &[
                "--mesh".as_ref(),
                mesh_os.as_ref(),
                "--out".as_ref(),
                r.as_ref(),
            ][..],
            &io[..],
        ]
        .concat();
        run("remesh", j, &args);
    }
    let remeshed = o(&out(1, "glb").join("remeshed.glb"));
    for j in [1, 2] {
        let b = o(&out(j, "glb").join("baked.glb"));
        let args = [
            &[
                "--mesh".as_ref(),
                remeshed.as_ref(),
                "--out".as_ref(),
                b.as_ref(),
            ][..],
            &io[..],
        ]
        .concat();
        run("texture-bake", j, &args);
    }
    diffs.extend(compare(
        "remesh + texture-bake",
        &out(1, "glb"),
        &out(2, "glb"),
    ));
    assert!(diffs.is_empty(), "{}", diffs.join("\n"));
}
