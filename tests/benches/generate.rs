//! Generation speed of the procedural port: `cargo bench -p deocclude-tests`.
//!
//! Prints, per preset, the time to lay out, drape, paint and build both meshes in memory
//! and the time to write the two GLBs and port.json. `DEOCCLUDE_BENCH_PRESETS=test,demo,bench`
//! chooses the presets (default: test,demo).

use deocclude_tests::port::{self, PortParams, Preset};
use std::time::Instant;

fn main() {
    let which = std::env::var("DEOCCLUDE_BENCH_PRESETS").unwrap_or_else(|_| "test,demo".into());
    for name in which.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let preset = match name {
            "test" => Preset::Test,
            "demo" => Preset::Demo,
            "bench" => Preset::Bench,
            other => {
                eprintln!("generate bench: unknown preset {other:?}, skipped");
                continue;
            }
        };
        let params = PortParams::preset(preset, 1);
        let t0 = Instant::now();
        let scene = port::generate(&params).expect("generate");
        let t_gen = t0.elapsed().as_secs_f64();
        let dir = tempfile::tempdir().expect("tempdir");
        let t1 = Instant::now();
        scene.write(dir.path()).expect("write");
        let t_write = t1.elapsed().as_secs_f64();
        let texels: u64 = scene
            .atlas
            .pages
            .iter()
            .map(|p| p[0] as u64 * p[1] as u64)
            .sum();
        let tris = scene.mesh.triangle_count();
        println!(
            "gen-scene {name}: {:.0}×{:.0} m, {tris} triangles, {:.1} Mtexel atlas ×2: generate {t_gen:.2} s \
             ({:.1} Mtexel/s painted, both textures), write {t_write:.2} s",
            params.extent()[0],
            params.extent()[1],
            texels as f64 / 1e6,
            2.0 * texels as f64 / 1e6 / t_gen,
        );
    }
}
