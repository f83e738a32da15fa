//! Texels baked per second on a 4096² atlas (`cargo bench -p texture-bake`).
//!
//! A 100 m × 100 m ground of 256² cells (131 072 triangles) mapped onto one 4096² texture
//! in four charts (quadrants, three of them rotated), a BEV lattice of 4096² pixels
//! (16 patches of 1024², no overlap) entirely masked: every texel is baked. Timed: the
//! whole in-memory bake (mask test, chart analysis, UV rasterization, BEV sampling,
//! blending, gutters), not file I/O. Runs once with all cores and once with one thread.

use deocclude::grid::{Bounds, Grid};
use deocclude::mesh::{Material, Mesh, Primitive, Texture, TextureRef, Wrap};
use image::{GrayImage, Luma, Rgb, RgbImage, Rgba, RgbaImage};
use std::time::Instant;
use texture_bake::maskfield::MaskField;
use texture_bake::{Bev, Params, bake};

const SIDE: f64 = 100.0;
const CELLS: usize = 256;
const TEX: u32 = 4096;

/// UV of world `(x, y)`: quadrant charts, rotated by 0/90/180/270° inside their quadrant.
fn uv(x: f64, y: f64, q: usize) -> [f32; 2] {
    let h = SIDE / 2.0;
    let (lx, ly) = ((x % h) / h, (y % h) / h);
    let (lx, ly) = if x >= h && lx == 0.0 {
        (1.0, ly)
    } else {
        (lx, ly)
    };
    let (lx, ly) = if y >= h && ly == 0.0 {
        (lx, 1.0)
    } else {
        (lx, ly)
    };
    let (a, b) = match q {
        0 => (lx, 1.0 - ly),
        1 => (ly, lx),
        2 => (1.0 - lx, ly),
        _ => (1.0 - ly, 1.0 - lx),
    };
    let (ox, oy) = ((q % 2) as f64 * 0.5, (q / 2) as f64 * 0.5);
    [(ox + a * 0.5) as f32, (oy + b * 0.5) as f32]
}

fn mesh() -> Mesh {
    let step = SIDE / CELLS as f64;
    let mut positions = vec![];
    let mut uvs = vec![];
    let mut indices = vec![];
    let half = CELLS / 2;
    for q in 0..4 {
        let (c0, r0) = ((q % 2) * half, (q / 2) * half);
        let base = positions.len() as u32;
        for r in 0..=half {
            for c in 0..=half {
                let (x, y) = ((c0 + c) as f64 * step, (r0 + r) as f64 * step);
                positions.push([x as f32, y as f32, (0.01 * x) as f32]);
                uvs.push(uv(x, y, q));
            }
        }
        let id = |c: usize, r: usize| base + (r * (half + 1) + c) as u32;
        for r in 0..half {
            for c in 0..half {
                indices.push([id(c, r), id(c + 1, r), id(c + 1, r + 1)]);
                indices.push([id(c, r), id(c + 1, r + 1), id(c, r + 1)]);
            }
        }
    }
    Mesh {
        origin: [0.0; 3],
        primitives: vec![Primitive {
            positions,
            uv0: Some(uvs),
            indices,
            material: Some(0),
            ..Default::default()
        }],
        materials: vec![Material {
            base_color_texture: Some(TextureRef {
                image: 0,
                tex_coord: 0,
                wrap_s: Wrap::Repeat,
                wrap_t: Wrap::Repeat,
            }),
            ..Default::default()
        }],
        images: vec![Texture {
            name: None,
            image: RgbaImage::from_pixel(TEX, TEX, Rgba([90, 90, 90, 255])),
        }],
        extras: None,
    }
}

fn main() {
    let b = Bounds {
        min_x: 0.0,
        min_y: 0.0,
        max_x: SIDE,
        max_y: SIDE,
    };
    let grid = Grid::covering(&b, SIDE / 4096.0, 1024, 0.0).unwrap();
    let masks: Vec<GrayImage> = (0..grid.patch_count())
        .map(|_| GrayImage::from_pixel(1024, 1024, Luma([255])))
        .collect();
    let colors: Vec<RgbImage> = (0..grid.patch_count())
        .map(|i| {
            RgbImage::from_fn(1024, 1024, |x, y| {
                Rgb([(x % 251) as u8, (y % 241) as u8, i as u8])
            })
        })
        .collect();
    let t = Instant::now();
    let bev = Bev::from_patches([0.0; 3], MaskField::new(&grid, &masks, 2.0), colors).unwrap();
    eprintln!(
        "mask field and colors of {} px: {:.2} s",
        bev.mask.masked_pixels(),
        t.elapsed().as_secs_f64()
    );
    let m = mesh();
    let threads = rayon::current_num_threads();
    for jobs in [threads, 1] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(jobs)
            .build()
            .unwrap();
        let mut best = f64::INFINITY;
        let mut texels = 0;
        for _ in 0..3 {
            let t = Instant::now();
            let (_, stats) = pool.install(|| bake(&m, &bev, &Params::default())).unwrap();
            best = best.min(t.elapsed().as_secs_f64());
            texels = stats.texels_baked;
        }
        println!(
            "texture-bake: {texels} texels of a {TEX}² atlas baked in {best:.3} s with {jobs} thread(s): {:.1} Mtexels/s",
            texels as f64 / best / 1e6
        );
    }
}
