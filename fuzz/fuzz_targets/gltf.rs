//! glTF and GLB: any bytes, read both as a `.glb` and as a `.gltf`, give a validated mesh
//! or an error, never a panic, and never an allocation the input does not justify
//! (libFuzzer's malloc limit, 2 GiB by default, reports one as a crash).
#![no_main]

use deocclude::mesh::{MeshLimits, UpAxis, gltf_read};
use libfuzzer_sys::fuzz_target;
use std::path::Path;
use std::sync::LazyLock;

// External URIs resolve inside this empty folder, so the target never reads real files.
static DIR: LazyLock<tempfile::TempDir> = LazyLock::new(|| tempfile::tempdir().unwrap());

fuzz_target!(|data: &[u8]| {
    let limits = MeshLimits::default();
    for name in ["m.glb", "m.gltf"] {
        let path = DIR.path().join(name);
        let _ = gltf_read::load_from_bytes(data, Path::new(&path), UpAxis::Y, &limits);
    }
});
