//! `cargo bench -p bev-render`: a textured heightfield of 2 M triangles with a 4096²
//! texture rendered into 16 patches of 2048² through the same code path as the command
//! line (`render_scene`: plan, bin, rasterize, encode all four layers, commit). Prints
//! triangles/s, Mpx/s of finished output and peak memory (VmHWM).
//!
//! `BEV_BENCH_SMALL=1` runs a quick variant (125 k triangles, 1024² texture, 16 patches of
//! 512²).

use bev_render::{DrawOptions, RenderOptions, Renderer, plan, render_scene};
use deocclude::manifest::SourceInfo;
use deocclude::mesh::{Material, Mesh, Primitive, Texture, TextureRef, Wrap};
use image::RgbaImage;
use std::time::Instant;

fn hash(x: u32, y: u32) -> u32 {
    let mut h = x.wrapping_mul(0x9E37_79B1) ^ y.wrapping_mul(0x85EB_CA77);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2C1B_3C6D);
    h ^ (h >> 12)
}

/// A photo-like texture: smooth colour fields, edges, and a little per-texel noise.
fn texture(n: u32) -> RgbaImage {
    RgbaImage::from_fn(n, n, |x, y| {
        let (fx, fy) = (x as f32 / n as f32, y as f32 / n as f32);
        let block = ((x / 37) ^ (y / 53)) & 7;
        let noise = (hash(x, y) & 15) as f32;
        let r = 90.0 + 60.0 * (fx * 9.0).sin() + 8.0 * block as f32 + noise;
        let g = 100.0 + 50.0 * (fy * 7.0).cos() + noise;
        let b = 80.0 + 40.0 * ((fx + fy) * 13.0).sin() + 4.0 * block as f32 + noise;
        image::Rgba([r as u8, g as u8, b as u8, 255])
    })
}

/// `cells × cells` heightfield over `side` metres, two triangles per cell.
fn heightfield(cells: u32, side: f32, tex: u32) -> Mesh {
    let n = cells + 1;
    let mut positions = Vec::with_capacity((n * n) as usize);
    let mut uv0 = Vec::with_capacity((n * n) as usize);
    for j in 0..n {
        for i in 0..n {
            let (u, v) = (i as f32 / cells as f32, j as f32 / cells as f32);
            let (x, y) = (u * side, (1.0 - v) * side);
            let z = 10.0
                + 3.0 * (x * 0.05).sin() * (y * 0.03).cos()
                + ((hash(i / 7, j / 5) & 3) as f32) * 0.8;
            positions.push([x, y, z]);
            uv0.push([u, v]);
        }
    }
    let mut indices = Vec::with_capacity((2 * cells * cells) as usize);
    for j in 0..cells {
        for i in 0..cells {
            let a = j * n + i;
            let (b, c, d) = (a + 1, a + n, a + n + 1);
            indices.push([a, c, b]);
            indices.push([b, c, d]);
        }
    }
    Mesh {
        primitives: vec![Primitive {
            positions,
            uv0: Some(uv0),
            indices,
            material: Some(0),
            ..Default::default()
        }],
        materials: vec![Material {
            base_color_texture: Some(TextureRef {
                image: 0,
                tex_coord: 0,
                wrap_s: Wrap::ClampToEdge,
                wrap_t: Wrap::ClampToEdge,
            }),
            ..Default::default()
        }],
        images: vec![Texture {
            name: None,
            image: texture(tex),
        }],
        ..Default::default()
    }
}

fn vm_hwm_mb() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// CPU seconds this process has used (user + system), from /proc/self/stat.
fn cpu_s() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the parenthesised command name; utime and stime are the 12th and 13th.
    let rest = s.rsplit_once(')').map(|r| r.1).unwrap_or("");
    let f: Vec<f64> = rest
        .split_whitespace()
        .map(|x| x.parse().unwrap_or(0.0))
        .collect();
    (f.get(11).unwrap_or(&0.0) + f.get(12).unwrap_or(&0.0)) / 100.0
}

fn main() {
    let small = std::env::var_os("BEV_BENCH_SMALL").is_some_and(|v| v != "0");
    // Both variants: 4×4 patches at 50 % overlap cover 2.5 patch sides.
    let (cells, tex, patch) = if small {
        (250, 1024, 512)
    } else {
        (1000, 4096, 2048)
    };
    let gsd = 0.1;
    let side = (2.5 * patch as f64 * gsd) as f32;
    let t = Instant::now();
    let mesh = heightfield(cells, side, tex);
    eprintln!(
        "bench: built a {cells}×{cells} heightfield ({} triangles, texture {tex}²) in {:.2} s",
        mesh.triangle_count(),
        t.elapsed().as_secs_f64()
    );
    let opts = RenderOptions {
        gsd: Some(gsd),
        patch_size: patch,
        overlap: 0.5,
        bounds: None,
        quiet: true,
    };
    let threads = rayon::current_num_threads();

    // Rasterizing alone (no encoding), for the split of the time.
    let p = plan(&mesh, &opts).expect("plan");
    let t = Instant::now();
    let r = Renderer::new(&mesh).expect("renderer");
    let t_setup = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let bins = r.bin(&p.grid);
    let t_bin = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let c = cpu_s();
    let covered: u64 = {
        use rayon::prelude::*;
        (0..p.grid.patch_count())
            .into_par_iter()
            .map(|i| {
                let (row, col) = (i as u32 / p.grid.cols, i as u32 % p.grid.cols);
                let out = r.render_patch(&p.grid, row, col, bins.patch(i), DrawOptions::default());
                out.coverage.pixels().filter(|p| p.0[0] == 255).count() as u64
            })
            .sum()
    };
    let t_raster = t.elapsed().as_secs_f64();
    let c_raster = cpu_s() - c;
    let px = p.grid.patch_count() as u64 * (patch as u64).pow(2);
    eprintln!(
        "bench: mip pyramid {:.3} s, binning {:.3} s ({} refs), rasterizing {} patches {:.3} s \
         = {:.1} Mpx/s, {:.2} M binned tri/s ({:.1} % covered; {:.2} CPU s = {:.1} Mpx per \
         CPU s)",
        t_setup,
        t_bin,
        bins.total_refs(),
        p.grid.patch_count(),
        t_raster,
        px as f64 / 1e6 / t_raster,
        bins.total_refs() as f64 / 1e6 / t_raster,
        100.0 * covered as f64 / px as f64,
        c_raster,
        px as f64 / 1e6 / c_raster
    );
    drop(bins);
    drop(r);

    // The whole stage as the command line runs it.
    let dir = tempfile::tempdir_in(
        std::env::var("BEV_BENCH_DIR")
            .unwrap_or_else(|_| std::env::temp_dir().to_string_lossy().into_owned()),
    )
    .expect("temp dir");
    let out = dir.path().join("scene");
    let source = SourceInfo {
        path: "bench-heightfield".into(),
        sha256: String::new(),
        format: "memory".into(),
        up_axis: "z".into(),
    };
    let t = Instant::now();
    let c = cpu_s();
    let (m, stats) = render_scene(&mesh, source, &opts, &out).expect("render");
    let secs = t.elapsed().as_secs_f64();
    let cpu = cpu_s() - c;
    println!(
        "bev-render bench{}: {} triangles → {} patches of {patch}² ({} Mpx) on {threads} threads \
         in {secs:.2} s: {:.1} Mpx/s finished output (render + encode 4 layers), {:.2} M \
         triangles/s, {:.0} MB written, peak memory {:.0} MB; {cpu:.2} CPU s = {:.1} Mpx per \
         CPU s (machine load average {})",
        if small { " (small)" } else { "" },
        stats.triangles,
        m.patches.len(),
        px / 1_000_000,
        px as f64 / 1e6 / secs,
        stats.triangles as f64 / 1e6 / secs,
        stats.bytes_written as f64 / 1e6,
        vm_hwm_mb().unwrap_or(f64::NAN),
        px as f64 / 1e6 / cpu,
        std::fs::read_to_string("/proc/loadavg")
            .map(|l| l.split_whitespace().next().unwrap_or("?").to_string())
            .unwrap_or_default()
    );
}
