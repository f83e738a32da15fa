//! `cargo bench -p inpaint`: side by side on the same 2048² patch and mask,
//! - harmonic (and biharmonic) height fill vs GDAL FillNodata (rasterio), RMSE against the
//!   known terrain;
//! - PatchMatch colour vs PyPatchMatch (7×7) and OpenCV Telea, PSNR and texture ratio
//!   against the photo.
//!
//! Peers run through `bench/peer_inpaint.py` with `$DEOCCLUDE_PYTHON` (default python3); a
//! missing peer is skipped with a message. Set `INPAINT_BENCH_SIZE` for another size.

use inpaint::fill::{self, HeightMethod, Mosaic};
use inpaint::metrics;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Runs a peer mode; returns (seconds, output bytes) or prints why it was skipped.
fn peer(
    mode: &str,
    extra: &[&str],
    w: usize,
    h: usize,
    input: &[u8],
    mask: &[bool],
) -> Option<(f64, Vec<u8>)> {
    let py = std::env::var("DEOCCLUDE_PYTHON").unwrap_or_else(|_| "python3".into());
    let dir = tempfile::tempdir().ok()?;
    let (ip, mp, op) = (
        dir.path().join("in"),
        dir.path().join("mask"),
        dir.path().join("out"),
    );
    std::fs::write(&ip, input).ok()?;
    std::fs::write(&mp, mask.iter().map(|&b| b as u8).collect::<Vec<u8>>()).ok()?;
    // INPAINT_BENCH_KEEP=DIR keeps the peer's inputs (e.g. to count its instructions
    // under callgrind on a loaded machine).
    if let Ok(keep) = std::env::var("INPAINT_BENCH_KEEP") {
        let keep = Path::new(&keep);
        std::fs::create_dir_all(keep).ok()?;
        std::fs::copy(&ip, keep.join(format!("{mode}.in"))).ok()?;
        std::fs::copy(&mp, keep.join(format!("{mode}.mask"))).ok()?;
    }
    let out = match Command::new(&py)
        .arg(repo().join("bench/peer_inpaint.py"))
        .args([mode, &w.to_string(), &h.to_string()])
        .args([&ip, &mp, &op])
        .args(extra)
        .output()
    {
        Ok(o) => o,
        Err(e) => {
            println!("  {mode}: skipped ({py} not runnable: {e})");
            return None;
        }
    };
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line: serde_json::Value =
        match serde_json::from_str(stdout.trim().lines().last().unwrap_or("")) {
            Ok(v) => v,
            Err(_) => {
                println!(
                    "  {mode}: skipped (failed: {})",
                    String::from_utf8_lossy(&out.stderr).trim()
                );
                return None;
            }
        };
    if let Some(why) = line["skipped"].as_str() {
        println!("  {mode}: skipped ({why})");
        return None;
    }
    Some((line["seconds"].as_f64()?, std::fs::read(&op).ok()?))
}

/// Car- and vessel-sized rectangles covering about 5 % of the patch.
fn holes(n: usize) -> Vec<bool> {
    let mut mask = vec![false; n * n];
    let mut seed = 7u64;
    let mut covered = 0;
    let mut k = 0;
    while covered < n * n / 20 {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let (hw, hh) = if k % 25 == 24 {
            (300, 100)
        } else if seed >> 63 == 0 {
            (75, 30)
        } else {
            (30, 75)
        };
        k += 1;
        let x0 = 16 + (seed >> 33) as usize % (n - 32 - hw);
        let y0 = 16 + (seed >> 13) as usize % (n - 32 - hh);
        for y in y0..y0 + hh {
            for x in x0..x0 + hw {
                if !mask[y * n + x] {
                    mask[y * n + x] = true;
                    covered += 1;
                }
            }
        }
    }
    mask
}

fn terrain(x: usize, y: usize) -> f32 {
    let (x, y) = (x as f32, y as f32);
    5.0 + 2.0 * (x / 150.0).sin() * (y / 200.0).cos()
        + 0.5 * (x / 37.0 + y / 53.0).sin()
        + 0.002 * x
}

/// Real aerial texture (NAIP, mirrored to size) when the shared data is there.
fn photo(n: usize) -> Vec<[u8; 3]> {
    let p = repo().join("../shared/data/autzen-lot-north/ortho-naip-1ft.tif");
    let src = std::fs::File::open(&p).ok().and_then(|f| {
        let mut d = tiff::decoder::Decoder::new(std::io::BufReader::new(f)).ok()?;
        let (w, h) = d.dimensions().ok()?;
        match d.read_image().ok()? {
            tiff::decoder::DecodingResult::U8(v) => {
                let c = v.len() / (w as usize * h as usize);
                Some((w as usize, h as usize, c, v))
            }
            _ => None,
        }
    });
    match src {
        Some((w, h, c, v)) => {
            // Upsampled to the patch width (bilinear) and continued downwards by mirror
            // images only: a periodic tiling would contain exact translated copies of every
            // hole, which a whole-image search (PyPatchMatch) finds and a context-window
            // search cannot, and no real map has.
            println!(
                "colour: NAIP ortho of autzen-lot-north, upsampled to {n} wide, mirrored to {n}²"
            );
            let s = w as f64 / n as f64;
            let rows = ((h as f64 / s).floor() as usize).max(1);
            let px = |x: f64, y: f64, k: usize| -> f32 {
                let x = x.clamp(0.0, (w - 1) as f64);
                let y = y.clamp(0.0, (h - 1) as f64);
                let (x0, y0) = (x.floor() as usize, y.floor() as usize);
                let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
                let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
                let g = |xx: usize, yy: usize| v[(yy * w + xx) * c + k] as f32;
                (g(x0, y0) * (1.0 - fx) + g(x1, y0) * fx) * (1.0 - fy)
                    + (g(x0, y1) * (1.0 - fx) + g(x1, y1) * fx) * fy
            };
            (0..n * n)
                .map(|p| {
                    let (x, y) = (p % n, p / n);
                    let band = y / rows;
                    let r = y % rows;
                    // Bands alternate flipped vertically, odd pairs also flipped horizontally.
                    let ry = if band % 2 == 1 { rows - 1 - r } else { r };
                    let rx = if (band / 2) % 2 == 1 { n - 1 - x } else { x };
                    let (sx, sy) = ((rx as f64 + 0.5) * s - 0.5, (ry as f64 + 0.5) * s - 0.5);
                    [0, 1, 2].map(|k| px(sx, sy, k).round().clamp(0.0, 255.0) as u8)
                })
                .collect()
        }
        None => {
            println!("colour: synthetic texture ({} missing)", p.display());
            (0..n * n)
                .map(|p| {
                    let (x, y) = (p % n, p / n);
                    let v = ((x * 7 + y * 13) % 31) as u8;
                    [90 + v, 100 + ((x / 9 + y / 5) % 7) as u8 * 9, 80 + v / 2]
                })
                .collect()
        }
    }
}

fn main() {
    let n: usize = std::env::var("INPAINT_BENCH_SIZE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2048);
    let mask = holes(n);
    let masked = mask.iter().filter(|&&b| b).count();
    println!(
        "inpaint bench: {n}² patch, {masked} masked pixels ({:.1} %), {} threads",
        100.0 * masked as f64 / (n * n) as f64,
        rayon::current_num_threads()
    );

    let only = std::env::var("INPAINT_BENCH_ONLY").unwrap_or_default();
    if only != "color" {
        bench_height(n, &mask);
    }
    if only != "height" {
        bench_color(n, &mask);
    }
}

fn bench_height(n: usize, mask: &[bool]) {
    let truth: Vec<f32> = (0..n * n).map(|p| terrain(p % n, p / n)).collect();
    let input: Vec<f32> = truth
        .iter()
        .zip(mask)
        .map(|(&t, &m)| if m { t + 2.0 } else { t })
        .collect();
    let rmse = |h: &[f32]| {
        let (mut s, mut c) = (0.0f64, 0usize);
        for p in 0..n * n {
            if mask[p] {
                let d = (h[p] - truth[p]) as f64;
                s += d * d;
                c += 1;
            }
        }
        (s / c as f64).sqrt()
    };
    // The machine may be shared: every timing is the best of `repeat` runs, ours and the
    // peer's alike.
    let repeat: usize = std::env::var("INPAINT_BENCH_REPEAT")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3)
        .max(1);
    let threads = rayon::current_num_threads();
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let mut ours_h = Vec::new();
    let sel = std::env::var("INPAINT_BENCH_HEIGHT").unwrap_or_default();
    for method in [HeightMethod::Harmonic, HeightMethod::Biharmonic] {
        let name = format!("{method:?}").to_lowercase();
        if !sel.is_empty() && !sel.split(',').any(|m| m == name) {
            continue;
        }
        let opts = fill::Options {
            height: method,
            do_color: false,
            ..Default::default()
        };
        let run = || {
            let mut m = Mosaic {
                w: n,
                h: n,
                rgb: vec![[0; 3]; n * n],
                height: input.clone(),
                mask: mask.to_vec(),
            };
            let t = Instant::now();
            let st = fill::inpaint_mosaic(&mut m, &opts).unwrap();
            (t.elapsed().as_secs_f64(), st, m.height)
        };
        let best = |runs: Vec<(f64, fill::FillStats, Vec<f32>)>| {
            runs.into_iter().min_by(|a, b| a.0.total_cmp(&b.0)).unwrap()
        };
        let (dt, st, height) = best((0..repeat).map(|_| run()).collect());
        let (dt1, _, height1) = one.install(|| best((0..repeat).map(|_| run()).collect()));
        let same = height
            .iter()
            .zip(&height1)
            .all(|(a, b)| a.to_bits() == b.to_bits());
        let e = rmse(&height);
        println!(
            "  {method:?}: {dt:.3} s with {threads} threads, {dt1:.3} s with 1 (best of {repeat}), \
             RMSE {e:.4} m ({} components, max {} CG iterations; {threads}- and 1-thread \
             outputs {})",
            st.components,
            st.solver_iterations_max,
            if same { "bit-identical" } else { "DIFFER" }
        );
        ours_h.push((method, dt, dt1, e));
    }
    let bytes: Vec<u8> = input.iter().flat_map(|v| v.to_le_bytes()).collect();
    let rep = repeat.to_string();
    if let Some((dt, out)) = peer("fillnodata", &["--repeat", &rep], n, n, &bytes, mask) {
        let h: Vec<f32> = out
            .chunks(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        let r = rmse(&h);
        println!("  GDAL FillNodata (1 thread): {dt:.3} s (best of {repeat}), RMSE {r:.4} m");
        for (method, t, t1, e) in &ours_h {
            let verdict = |t: f64| {
                if dt / t >= 2.0 && *e < r {
                    "met"
                } else {
                    "not met"
                }
            };
            println!(
                "  => {}{} is {:.2}× GDAL's speed with {threads} threads ({:.2}× with 1) at \
                 {:.2}× its RMSE; target ≥ 2× faster at lower RMSE: {} with {threads} \
                 threads, {} with 1",
                format!("{method:?}").to_lowercase(),
                if *method == HeightMethod::default() {
                    " (default)"
                } else {
                    ""
                },
                dt / t,
                dt / t1,
                e / r,
                verdict(*t),
                verdict(*t1),
            );
        }
    }
}

fn bench_color(n: usize, mask: &[bool]) {
    let photo = photo(n);
    let mut m = Mosaic {
        w: n,
        h: n,
        rgb: photo.clone(),
        height: vec![0.0; n * n],
        mask: mask.to_vec(),
    };
    for (p, &b) in mask.iter().enumerate() {
        if b {
            m.rgb[p] = [255, 0, 255];
        }
    }
    let masked_rgb: Vec<u8> = m.rgb.iter().flatten().copied().collect();
    let opts = fill::Options {
        do_height: false,
        ..Default::default()
    };
    let t = Instant::now();
    fill::inpaint_mosaic(&mut m, &opts).unwrap();
    let ours_dt = t.elapsed().as_secs_f64();
    let score = |img: &[[u8; 3]]| {
        (
            metrics::psnr_in(img, &photo, mask),
            metrics::texture_ratio(n, n, img, &photo, mask),
        )
    };
    let (op, ot) = score(&m.rgb);
    println!("  PatchMatch (ours, 7×7): {ours_dt:.2} s, PSNR {op:.2} dB, texture ratio {ot:.3}");
    for (mode, name) in [
        ("telea", "OpenCV Telea"),
        ("patchmatch", "PyPatchMatch 7×7"),
    ] {
        if let Some((dt, out)) = peer(mode, &[], n, n, &masked_rgb, mask) {
            let img: Vec<[u8; 3]> = out.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
            let (p, t) = score(&img);
            println!("  {name}: {dt:.2} s, PSNR {p:.2} dB, texture ratio {t:.3}");
            let speed = if dt >= ours_dt {
                format!("{:.1}× faster than {name}", dt / ours_dt)
            } else {
                format!("{:.1}× slower than {name}", ours_dt / dt)
            };
            println!(
                "  => ours is {speed}, PSNR {:+.2} dB, texture ratio {ot:.3} vs {t:.3}",
                op - p
            );
        }
    }
}
