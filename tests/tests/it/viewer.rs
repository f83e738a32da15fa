//! The before/after viewer in a real browser: runs `viewer/test/browser-test.mjs`, which
//! serves the page on loopback, opens it in headless Debian Chromium (software WebGL) and
//! checks that both models render, that the cameras are linked and that the wireframe
//! toggle works (see that script for the checks and their thresholds).
//!
//! Needs `node`, `/usr/bin/chromium` (or `$CHROMIUM`) and `viewer/node_modules` (`npm ci
//! --prefix viewer`); when one is missing the test skips through `deocclude::testkit::skip`
//! (a failure under `DEOCCLUDE_REQUIRE_ALL=1`).

use std::path::{Path, PathBuf};
use std::process::Command;

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// Why the browser test cannot run here, if it cannot.
fn missing_prerequisite(root: &Path) -> Option<String> {
    let chromium = std::env::var_os("CHROMIUM")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/usr/bin/chromium"));
    if !chromium.is_file() {
        return Some(format!(
            "no browser at {} (apt-get install -y chromium)",
            chromium.display()
        ));
    }
    let modules = root.join("viewer/node_modules");
    for pkg in ["three", "playwright-core", "pngjs"] {
        if !modules.join(pkg).join("package.json").is_file() {
            return Some(format!(
                "{} has no {pkg} (npm ci --prefix viewer)",
                modules.display()
            ));
        }
    }
    match Command::new("node").arg("--version").output() {
        Ok(o) if o.status.success() => None,
        _ => Some("no node on PATH".into()),
    }
}

/// Runs the browser test with `args`; returns its stdout after checking it passed.
fn run_browser_test(root: &Path, args: &[&str]) -> anyhow::Result<String> {
    let out = Command::new("node")
        .arg(root.join("viewer/test/browser-test.mjs"))
        .args(args)
        .current_dir(root)
        .output()?;
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!("{stdout}{stderr}");
    anyhow::ensure!(
        out.status.success(),
        "browser test failed ({}):\n{stdout}{stderr}",
        out.status
    );
    // The closing line must report real checks, all of them passed.
    let last = stdout.lines().rev().find(|l| !l.trim().is_empty());
    let (passed, failed) = last
        .and_then(|l| {
            let (p, f) = l.split_once(" passed, ")?;
            Some((
                p.trim().parse::<u32>().ok()?,
                f.strip_suffix(" failed")?.parse::<u32>().ok()?,
            ))
        })
        .ok_or_else(|| anyhow::anyhow!("no `N passed, N failed` line in:\n{stdout}"))?;
    anyhow::ensure!(
        failed == 0 && passed >= 10,
        "{passed} passed, {failed} failed"
    );
    Ok(stdout)
}

/// Two generated GLBs (a ground with and without a box): exact triangle counts, both panes
/// drawn, the box visible only in the "before" pane, linked cameras, wireframe toggle.
#[test]
fn viewer_renders_generated_models_in_headless_chromium() -> anyhow::Result<()> {
    let root = repo_root();
    if let Some(why) = missing_prerequisite(&root) {
        deocclude::testkit::skip_current(&why);
        return Ok(());
    }
    let out = run_browser_test(&root, &[])?;
    assert!(
        out.contains("ok - triangle counts") && out.contains("ok - panes differ where the box"),
        "{out}"
    );
    Ok(())
}

/// The real textured Autzen mesh in both panes (texture decoding, a 10⁵-triangle mesh).
#[test]
fn viewer_renders_autzen_mesh() -> anyhow::Result<()> {
    let root = repo_root();
    let glb = root.join("../shared/data/autzen-lot-north/lot-north-textured.glb");
    if !glb.is_file() {
        deocclude::testkit::skip_current(&format!("{} not found", glb.display()));
        return Ok(());
    }
    if let Some(why) = missing_prerequisite(&root) {
        deocclude::testkit::skip_current(&why);
        return Ok(());
    }
    let g = glb.to_str().expect("UTF-8 path");
    let out = run_browser_test(&root, &["--before", g, "--after", g])?;
    assert!(
        out.contains("ok - before pane differs from a blank canvas"),
        "{out}"
    );
    Ok(())
}
