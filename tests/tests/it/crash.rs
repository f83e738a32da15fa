//! Crash safety (issue 9): every stage is SIGKILLed at random moments while it writes
//! its output over the previous complete one; after each kill the output must be either
//! absent or complete and valid (every file its manifest names reads back), nothing but
//! the artefacts may be visible beside it, and a re-run must complete. Hidden leftovers
//! (`.name.partial-*` staging folders and `.name.tmp-*` files of the killed process) are
//! counted and printed: they are not artefacts, and the next run of the stage removes them.

use crate::common;
use common::*;
use deocclude::manifest::{Scene, StageManifest};
use deocclude::{mesh, raster};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

/// Kills per stage (5 stages).
const KILLS: usize = 13;

/// xorshift64*: reproducible kill times without a dependency.
struct Rng(u64);
impl Rng {
    fn unit(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Reads every raster a stage folder's manifest names.
fn check_stage_dir(dir: &Path, kind: &str, scene: &Scene) -> Result<(), String> {
    let m = StageManifest::open(dir, kind, Some(&scene.manifest)).map_err(|e| e.to_string())?;
    for p in &m.patches {
        for (key, rel) in &p.files {
            let f = dir.join(rel);
            let r = match key.as_str() {
                "color" | "overlay" => raster::read_rgb(&f).map(|_| ()),
                "height" => raster::read_exr(&f).map(|_| ()),
                "instances" => raster::read_gray16(&f).map(|_| ()),
                "mask" | "shadow" => raster::read_gray8(&f).map(|_| ()),
                _ => std::fs::read(&f)
                    .map(|_| ())
                    .map_err(|e| deocclude::Error::io(&f, e)),
            };
            r.map_err(|e| e.to_string())?;
        }
    }
    Ok(())
}

fn check_scene(dir: &Path) -> Result<(), String> {
    let s = Scene::open(dir).map_err(|e| e.to_string())?;
    for p in &s.manifest.patches {
        let f = |rel: &str| s.path(rel).map_err(|e| e.to_string());
        raster::read_rgb(&f(&p.files.color)?).map_err(|e| e.to_string())?;
        raster::read_exr(&f(&p.files.height)?).map_err(|e| e.to_string())?;
        // bev-render writes the optional rasters too: a crash must not leave one torn.
        let h16 = p.files.height16.as_deref().ok_or("no height16")?;
        let cov = p.files.coverage.as_deref().ok_or("no coverage")?;
        raster::read_tiff16(&f(h16)?).map_err(|e| e.to_string())?;
        raster::read_gray8(&f(cov)?).map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// A GLB output and its JSON report beside it (`remesh.json` / `texture-bake.json`).
fn check_glb(glb: &Path, report: &Path) -> Result<(), String> {
    mesh::load(glb, None, &Default::default()).map_err(|e| e.to_string())?;
    if report.exists() {
        let b = std::fs::read(report).map_err(|e| e.to_string())?;
        serde_json::from_slice::<serde_json::Value>(&b)
            .map_err(|e| format!("{}: {e}", report.display()))?;
    }
    Ok(())
}

struct StageCase {
    name: &'static str,
    cmd: Box<dyn Fn() -> Command>,
    /// Checks the output; `Ok(false)` = absent.
    check: Box<dyn Fn() -> Result<bool, String>>,
    /// Removes the output (and its report) before a first run.
    remove: Box<dyn Fn()>,
    /// Names allowed to be visible in the output's folder.
    visible: Vec<&'static str>,
}

/// Entries of `dir`: (visible names, hidden names).
fn entries(dir: &Path) -> (Vec<String>, Vec<String>) {
    let mut v = vec![];
    let mut h = vec![];
    for e in std::fs::read_dir(dir).unwrap() {
        let n = e.unwrap().file_name().to_string_lossy().into_owned();
        if n.starts_with('.') {
            h.push(n);
        } else {
            v.push(n);
        }
    }
    v.sort();
    (v, h)
}

#[test]
fn random_sigkills_leave_complete_or_absent_artefacts() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().to_path_buf();
    run_ok(
        stage("gen-scene")
            .args(["--preset", "test", "--out"])
            .arg(d.join("input")),
    );
    let p = |s: &str| -> PathBuf { d.join(s) };
    let cmd = |tool: &'static str, args: Vec<PathBuf>, extra: &'static [&'static str]| {
        move || {
            let mut c = Command::new(bin(tool));
            c.arg("--quiet").args(&args).args(extra);
            c
        }
    };
    let a = |v: &[(&str, &Path)]| -> Vec<PathBuf> {
        v.iter()
            .flat_map(|(k, p)| [PathBuf::from(k), p.to_path_buf()])
            .collect()
    };
    let (mesh_in, scene, masks, inp) = (
        p("input/port.glb"),
        p("run/scene"),
        p("run/masks"),
        p("run/inpainted"),
    );
    let (remeshed, baked) = (p("run/remeshed.glb"), p("run/baked.glb"));
    std::fs::create_dir_all(p("run")).unwrap();
    let io = [
        ("--scene", scene.as_path()),
        ("--masks", masks.as_path()),
        ("--inpainted", inp.as_path()),
    ];
    let sc = scene.clone();
    let scene_of = move || Scene::open(&sc).map_err(|e| e.to_string());
    let (s1, s2, m1, i1) = (scene.clone(), scene_of.clone(), masks.clone(), inp.clone());
    let s3 = scene_of.clone();
    let (r1, b1) = (remeshed.clone(), baked.clone());
    let rm = |paths: &[&Path]| -> Box<dyn Fn()> {
        let paths: Vec<PathBuf> = paths.iter().map(|p| p.to_path_buf()).collect();
        Box::new(move || {
            for p in &paths {
                let _ = std::fs::remove_dir_all(p).or_else(|_| std::fs::remove_file(p));
            }
        })
    };
    let cases = vec![
        StageCase {
            name: "bev-render",
            cmd: Box::new(cmd(
                "bev-render",
                a(&[("--mesh", &mesh_in), ("--out", &scene)]),
                &["--gsd", "0.2", "--patch-size", "64"],
            )),
            check: Box::new(move || {
                if !s1.exists() {
                    return Ok(false);
                }
                check_scene(&s1).map(|_| true)
            }),
            remove: rm(&[&scene]),
            visible: vec!["scene"],
        },
        StageCase {
            name: "segment",
            cmd: Box::new(cmd(
                "segment",
                a(&[("--scene", &scene), ("--out", &masks)]),
                &["--ground-window", "12"],
            )),
            check: Box::new(move || {
                if !m1.exists() {
                    return Ok(false);
                }
                check_stage_dir(&m1, "masks", &s2()?).map(|_| true)
            }),
            remove: rm(&[&masks]),
            visible: vec!["masks", "scene"],
        },
        StageCase {
            name: "inpaint",
            cmd: Box::new(cmd(
                "inpaint",
                a(&[("--scene", &scene), ("--masks", &masks), ("--out", &inp)]),
                &[],
            )),
            check: Box::new(move || {
                if !i1.exists() {
                    return Ok(false);
                }
                check_stage_dir(&i1, "inpainted", &s3()?).map(|_| true)
            }),
            remove: rm(&[&inp]),
            visible: vec!["inpainted", "masks", "scene"],
        },
        StageCase {
            name: "remesh",
            cmd: Box::new(cmd(
                "remesh",
                [a(&[("--mesh", &mesh_in), ("--out", &remeshed)]), a(&io)].concat(),
                &[],
            )),
            check: Box::new(move || {
                if !r1.exists() {
                    return Ok(false);
                }
                check_glb(&r1, &r1.with_file_name("remesh.json")).map(|_| true)
            }),
            remove: rm(&[&remeshed, &p("run/remesh.json")]),
            visible: vec!["inpainted", "masks", "remesh.json", "remeshed.glb", "scene"],
        },
        StageCase {
            name: "texture-bake",
            cmd: Box::new(cmd(
                "texture-bake",
                [a(&[("--mesh", &remeshed), ("--out", &baked)]), a(&io)].concat(),
                &[],
            )),
            check: Box::new(move || {
                if !b1.exists() {
                    return Ok(false);
                }
                check_glb(&b1, &b1.with_file_name("texture-bake.json")).map(|_| true)
            }),
            remove: rm(&[&baked, &p("run/texture-bake.json")]),
            visible: vec![
                "baked.glb",
                "inpainted",
                "masks",
                "remesh.json",
                "remeshed.glb",
                "scene",
                "texture-bake.json",
            ],
        },
    ];
    let seed = std::env::var("DEOCCLUDE_CRASH_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0x9e37_79b9_7f4a_7c15u64);
    let mut rng = Rng(seed);
    let mut failures = vec![];
    let mut total_kills = 0;
    let run_dir = p("run");
    for c in &cases {
        // A full run first: its duration scales the kill times, and every later kill
        // hits a re-run over a complete previous output.
        let t0 = Instant::now();
        run_ok(&mut (c.cmd)());
        // The kill times are fractions of a run's duration, which the machine's load (other
        // tests of this binary run beside this one) can stretch: a run that finished before
        // its kill shrinks the scale to the time it was given.
        let mut full = t0.elapsed();
        let (mut kills, mut present, mut absent, mut finished) = (0, 0, 0, 0);
        let mut hidden_max = 0;
        for k in 0..KILLS {
            // Every third kill hits a first run (no previous output to fall back on).
            if k % 3 == 2 {
                (c.remove)();
            }
            let at = full.mul_f64(rng.unit());
            let mut child = (c.cmd)().spawn().unwrap();
            std::thread::sleep(at);
            if child.try_wait().unwrap().is_none() {
                child.kill().unwrap(); // SIGKILL
                kills += 1;
            } else {
                finished += 1;
                full = full.min(at);
            }
            child.wait().unwrap();
            match (c.check)() {
                Ok(true) => present += 1,
                Ok(false) => absent += 1,
                Err(e) => failures.push(format!("{} killed at {at:?}: {e}", c.name)),
            }
            let (vis, hid) = entries(&run_dir);
            if vis.iter().any(|v| !c.visible.contains(&v.as_str())) {
                failures.push(format!(
                    "{} killed at {at:?}: visible {vis:?}, want {:?}",
                    c.name, c.visible
                ));
            }
            hidden_max = hidden_max.max(hid.len());
            // Back to a complete previous output for the next kills.
            if k % 3 == 2 {
                run_ok(&mut (c.cmd)());
            }
        }
        // The re-run completes and leaves a valid output.
        run_ok(&mut (c.cmd)());
        if let Err(e) = (c.check)() {
            failures.push(format!("{} re-run: {e}", c.name));
        }
        let (_, hid) = entries(&run_dir);
        eprintln!(
            "{}: kill-time scale {full:?}; {kills} SIGKILLs landed ({finished} runs finished first): \
             output complete {present}×, absent {absent}×; hidden leftovers at most {hidden_max}, \
             {} after the re-run",
            c.name,
            hid.len()
        );
        total_kills += kills;
        // Leftovers of killed runs are invisible; remove them so the next stage's count is
        // its own.
        for h in hid {
            let h = run_dir.join(h);
            let _ = std::fs::remove_dir_all(&h).or_else(|_| std::fs::remove_file(&h));
        }
    }
    eprintln!(
        "{total_kills} SIGKILLs in total, {} failures",
        failures.len()
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    assert!(
        total_kills >= 50,
        "only {total_kills} kills landed: the stages finish too fast for the kill times"
    );
}
