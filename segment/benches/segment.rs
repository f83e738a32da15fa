//! `cargo bench -p segment`: time per 2048² patch of the height backend (ground opening
//! with a 50 m window at 5 cm/px, nDSM threshold, components, half-height footprints) on
//! one core, and of the cross-patch merge, on a synthetic car park.
//! `SEGMENT_BENCH_REPS=1 SEGMENT_BENCH_NO_MERGE=1` runs each height step once and skips the
//! merge (for instruction counts under `valgrind --tool=callgrind`).

use deocclude::grid::{Bounds, Grid};
use deocclude::raster::HeightMap;
use image::RgbImage;
use segment::backend::{Backend, PatchInput};
use segment::merge::{Refined, merge};
use segment::region::Region;
use std::time::Instant;

const N: u32 = 2048;
const GSD: f64 = 0.05;

/// Sloped ground with a grid of 4.5 × 1.8 × 1.5 m cars (about 400 in the patch).
fn patch(seed: u32) -> HeightMap {
    let mut hm = HeightMap::new(N, N, 0.0);
    for y in 0..N {
        for x in 0..N {
            let (wx, wy) = (x as f64 * GSD, y as f64 * GSD);
            let mut z = 5.0 + 0.01 * wx - 0.004 * wy;
            let (cx, cy) = ((wx + seed as f64) % 6.0, wy % 4.0);
            if (0.5..5.0).contains(&cx) && (1.0..2.8).contains(&cy) {
                z += 1.5;
            }
            hm.set(x, y, z as f32);
        }
    }
    hm
}

fn time<T>(what: &str, reps: usize, mut f: impl FnMut() -> T) -> f64 {
    let reps = std::env::var("SEGMENT_BENCH_REPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(reps);
    let mut best = f64::MAX;
    for _ in 0..reps {
        let t = Instant::now();
        std::hint::black_box(f());
        best = best.min(t.elapsed().as_secs_f64());
    }
    println!("{what}: {:.3} s (best of {reps})", best);
    best
}

fn main() {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    pool.install(|| {
        let hm = patch(0);
        let color = RgbImage::new(N, N);
        let r = (50.0 / GSD / 2.0) as usize;
        let backend = segment::height::HeightBackend {
            min_height: 0.5,
            min_area: 2.0,
            max_area: 3000.0,
            max_green: None,
            remove: segment::objects::Class::ALL.into_iter().filter(|c| c.removed_by_default()).collect(),
        };
        let t_open = time("height backend: ground opening (50 m window), 2048² patch, 1 core", 3, || {
            segment::morph::opening(&hm, r)
        });
        let ground = segment::morph::opening(&hm, r);
        let input = PatchInput { id: "r000c000", index: 0, gsd: GSD, color: &color, height: &hm, ground: &ground };
        let mut n = 0;
        let t_det = time("height backend: nDSM + components + footprints, 2048² patch, 1 core", 3, || {
            let d = backend.detect(&input).unwrap();
            n = d.len();
            d
        });
        println!("height backend: total {:.3} s per 2048² patch on one core ({n} cars; target ≤ 0.25 s)", t_open + t_det);
        if std::env::var_os("SEGMENT_BENCH_NO_MERGE").is_some() {
            return;
        }

        // Merge: a 3 × 3 grid of 2048² patches at 50 % overlap, each with its cars.
        let bounds = Bounds { min_x: 0.0, min_y: 0.0, max_x: 204.8, max_y: 204.8 };
        let grid = Grid::covering(&bounds, GSD, N, 0.5).unwrap();
        let mut per_patch: Vec<Vec<Refined>> = vec![];
        for row in 0..grid.rows {
            for col in 0..grid.cols {
                let (ox, oy) = grid.patch_origin_px(row, col);
                let mut v = vec![];
                // Cars every 6 × 4 m in global coordinates, cut by the patch window.
                let (x0, y0) = (ox as i64, oy as i64);
                for gy in (0..(grid.global_size().1 as i64)).step_by(80) {
                    for gx in (0..(grid.global_size().0 as i64)).step_by(120) {
                        let (bx, by) = (gx + 10 - x0, gy + 20 - y0);
                        let (bx0, by0) = (bx.max(0), by.max(0));
                        let (bx1, by1) = ((bx + 90).min(N as i64), (by + 36).min(N as i64));
                        if bx1 <= bx0 || by1 <= by0 {
                            continue;
                        }
                        let m = Region::from_fn(bx0 as i32, by0 as i32, (bx1 - bx0) as u32, (by1 - by0) as u32, |_, _| true);
                        v.push(Refined { class: "raised".into(), score: 1.0, footprint: m.clone(), mask: m, shadow: Region::empty(), height_m: 1.5, features: None, remove: true });
                    }
                }
                per_patch.push(v);
            }
        }
        let dets: usize = per_patch.iter().map(|v| v.len()).sum();
        let mut objects = 0;
        let t = time("merge: 3×3 patches of 2048², 50 % overlap", 3, || {
            let o = merge(&grid, &per_patch);
            objects = o.len();
            o
        });
        println!(
            "merge: {:.3} s per 2048² patch ({dets} detections → {objects} objects over {} patches)",
            t / grid.patch_count() as f64,
            grid.patch_count()
        );
    });
}
