//! Scene and stage manifests: any bytes as `manifest.json` give a manifest that passed
//! validation or an error, never a panic.
#![no_main]

use deocclude::manifest::{MANIFEST_FILE, Scene, StageManifest};
use libfuzzer_sys::fuzz_target;
use std::sync::LazyLock;

static DIR: LazyLock<tempfile::TempDir> = LazyLock::new(|| tempfile::tempdir().unwrap());

fuzz_target!(|data: &[u8]| {
    let dir = DIR.path();
    std::fs::write(dir.join(MANIFEST_FILE), data).unwrap();
    let scene = Scene::open(dir).ok();
    for kind in ["masks", "inpainted"] {
        let _ = StageManifest::open(dir, kind, scene.as_ref().map(|s| &s.manifest));
    }
    if let Some(s) = scene {
        // What later stages do with a valid scene: locate patches and their files.
        for p in &s.manifest.patches {
            let _ = s.manifest.patch_index(p.row, p.col);
            let _ = s.path(&p.files.color);
        }
        let g = &s.manifest.grid;
        let _ = g.global_size();
        let _ = g.owner(0, 0);
    }
});
