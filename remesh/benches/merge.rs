//! Vertex merge on ≥ 1 M vertices, side by side with Open3D's
//! `TriangleMesh.merge_close_vertices` (bench/peer_merge.py) on the same vertices and
//! distance. Open3D merges all vertices, so here every vertex counts as changed.
//!
//! The vertices are a flattened photogrammetry-like surface: a jittered 0.5 m grid (grid
//! neighbours may come closer than the merge distance, so clusters chain) plus, for one
//! grid point in four, a second vertex up to 0.3 m away (an occluder wall flattened onto
//! the ground). `cargo bench -p remesh`; `DEOCCLUDE_PYTHON` names the interpreter.

use remesh::merge;
use std::io::Write;
use std::process::Command;
use std::time::Instant;

const DISTANCE: f64 = 0.4;

fn lcg(seed: &mut u64) -> f32 {
    *seed = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (*seed >> 40) as f32 / (1u64 << 24) as f32
}

fn vertices(side: usize) -> Vec<[f32; 3]> {
    let mut seed = 42;
    let mut v = Vec::with_capacity(side * side * 5 / 4);
    for r in 0..side {
        for c in 0..side {
            let x = c as f32 * 0.5 + (lcg(&mut seed) - 0.5) * 0.25;
            let y = r as f32 * 0.5 + (lcg(&mut seed) - 0.5) * 0.25;
            let z = 2.0 + 0.3 * ((x * 0.05).sin() + (y * 0.07).cos()) + lcg(&mut seed) * 0.02;
            v.push([x, y, z]);
            if lcg(&mut seed) < 0.25 {
                let a = lcg(&mut seed) * std::f32::consts::TAU;
                let d = lcg(&mut seed) * 0.3;
                v.push([x + d * a.cos(), y + d * a.sin(), z + 0.01]);
            }
        }
    }
    v
}

fn time_best<T>(runs: usize, mut f: impl FnMut() -> T) -> (f64, T) {
    let mut best = f64::INFINITY;
    let mut last = None;
    for _ in 0..runs {
        let t = Instant::now();
        let r = f();
        best = best.min(t.elapsed().as_secs_f64());
        last = Some(r);
    }
    (best, last.unwrap())
}

fn main() {
    let pts = vertices(1000);
    let n = pts.len();
    println!("merge: {n} vertices, distance {DISTANCE} m");
    let threads = rayon::current_num_threads();
    let (t_par, c) = time_best(5, || merge::cluster_all(&pts, DISTANCE).unwrap());
    let pool1 = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let (t_one, c1) = time_best(3, || {
        pool1.install(|| merge::cluster_all(&pts, DISTANCE).unwrap())
    });
    assert_eq!(c.clusters, c1.clusters, "thread count changed the result");
    println!(
        "remesh merge:  {:.3} s on {threads} thread(s), {:.3} s on 1 thread; {} merged \
         ({} clusters, {} pairs, {} components)",
        t_par,
        t_one,
        c.merged_count(),
        c.clusters.len(),
        c.pairs,
        c.components
    );

    let dir = tempfile::tempdir().unwrap();
    let vpath = dir.path().join("vertices.f32");
    {
        let mut f = std::io::BufWriter::new(std::fs::File::create(&vpath).unwrap());
        for p in &pts {
            for k in p {
                f.write_all(&k.to_le_bytes()).unwrap();
            }
        }
    }
    let python = std::env::var("DEOCCLUDE_PYTHON").unwrap_or_else(|_| "python3".into());
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../bench/peer_merge.py");
    let out = Command::new(&python)
        .arg(script)
        .arg(&vpath)
        .arg(DISTANCE.to_string())
        .arg("--repeat=3")
        .output();
    let out = match out {
        Ok(o) => o,
        Err(e) => {
            println!("open3d: skipped ({python} cannot run: {e})");
            return;
        }
    };
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout.lines().last().unwrap_or("");
    let j: serde_json::Value = match serde_json::from_str(line) {
        Ok(j) => j,
        Err(_) => {
            println!(
                "open3d: skipped (peer_merge.py failed: {})",
                String::from_utf8_lossy(&out.stderr).trim()
            );
            return;
        }
    };
    if let Some(why) = j.get("skipped") {
        println!(
            "open3d: skipped ({})",
            why.as_str().unwrap_or("unavailable")
        );
        return;
    }
    let t_o3d = j["seconds"].as_f64().unwrap_or(f64::NAN);
    let merged_o3d = j["merged"].as_u64().unwrap_or(0) as usize;
    println!(
        "open3d {}:   {:.3} s (1 thread, KD-tree); {} merged",
        j["version"].as_str().unwrap_or("?"),
        t_o3d,
        merged_o3d
    );
    println!(
        "same merged count: {}",
        if merged_o3d == c.merged_count() {
            "yes".to_string()
        } else {
            format!("NO ({} vs {})", c.merged_count(), merged_o3d)
        }
    );
    println!(
        "ratio open3d / remesh: {:.1}× ({threads} threads), {:.1}× (1 thread); target ≥ 3×",
        t_o3d / t_par,
        t_o3d / t_one
    );
}
