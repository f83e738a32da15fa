//! Reads a mesh file (any format `mesh::load` reads) a few times and prints the median wall
//! time of one read and the process's peak resident memory: the decode figures of
//! `docs/3d-tiles.md`, beside `bench/gltf_transform_read.mjs` on the same file.
//!
//! `cargo run --release -p deocclude --example read_mesh -- FILE [RUNS]`

use deocclude::mesh::MeshLimits;
use std::path::PathBuf;
use std::time::Instant;

fn peak_rss_mib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let path = PathBuf::from(args.next().ok_or("usage: read_mesh FILE [RUNS]")?);
    let runs: usize = args.next().map_or(Ok(5), |r| r.parse())?;
    let mut times = Vec::with_capacity(runs);
    let mut tris = 0;
    for _ in 0..runs {
        let t = Instant::now();
        let m = deocclude::inputs::load_mesh(&path, None, &MeshLimits::default())?;
        times.push(t.elapsed().as_secs_f64());
        tris = m.triangle_count();
    }
    times.sort_by(f64::total_cmp);
    println!(
        "{{\"file\": {:?}, \"triangles\": {tris}, \"median_ms\": {:.1}, \"peak_rss_mib\": {:.1}}}",
        path.display().to_string(),
        times[runs / 2] * 1e3,
        peak_rss_mib()
    );
    Ok(())
}
