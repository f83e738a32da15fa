//! A small synthetic scene with known truth, for the bake tests: a 16 m × 16 m ground of
//! 1 m cells (gently sloped), textured through an atlas of two charts (the east one
//! rotated by 90°) on a magenta background. The "dirty" texture carries a red disc (the
//! occluder) that spans the chart seam; the "clean" texture does not. The scene is
//! rendered with `bev-render`; the mask is the disc dilated by two pixels; the inpainted
//! color is the rendering of the clean mesh.

#![allow(dead_code)]

use bev_render::{DrawOptions, RenderOptions, Renderer};
use deocclude::grid::{Bounds, Grid};
use deocclude::manifest::{self, MANIFEST_FILE, SourceInfo, StageManifest, StagePatch, ToolInfo};
use deocclude::mesh::{Material, Mesh, Primitive, Texture, TextureRef, Wrap};
use image::{GrayImage, Luma, RgbImage, Rgba, RgbaImage};
use std::collections::HashMap;
use std::path::Path;

pub const N: usize = 16;
pub const HALF: usize = 8;
pub const TPM: f64 = 16.0;
pub const TEX: u32 = 512;
pub const GSD: f64 = 0.1;
pub const PATCH: u32 = 64;
pub const DISC: ([f64; 2], f64) = ([8.3, 7.6], 2.2);
pub const BACKGROUND: [u8; 4] = [255, 0, 255, 255];
pub const ORIGIN: [f64; 3] = [512_000.0, 5_400_000.0, 0.0];

/// Chart `c`'s texel position of world point `(x, y)` (scene frame).
pub fn chart_texel(c: usize, x: f64, y: f64) -> [f64; 2] {
    if c == 0 {
        [4.0 + x * TPM, 4.0 + (N as f64 - y) * TPM]
    } else {
        [140.0 + y * TPM, 4.0 + (x - HALF as f64) * TPM + 0.0]
    }
}

/// Inverse of [`chart_texel`].
pub fn chart_world(c: usize, tx: f64, ty: f64) -> [f64; 2] {
    if c == 0 {
        [(tx - 4.0) / TPM, N as f64 - (ty - 4.0) / TPM]
    } else {
        [(ty - 4.0) / TPM + HALF as f64, (tx - 140.0) / TPM]
    }
}

/// Which chart's slot (with one texel of border) holds texel `(i, j)`.
pub fn chart_slot(i: u32, j: u32) -> Option<usize> {
    let (x, y) = (i as f64 + 0.5, j as f64 + 0.5);
    if (3.0..=4.0 + HALF as f64 * TPM + 1.0).contains(&x)
        && (3.0..=4.0 + N as f64 * TPM + 1.0).contains(&y)
    {
        Some(0)
    } else if (139.0..=140.0 + N as f64 * TPM + 1.0).contains(&x)
        && (3.0..=4.0 + HALF as f64 * TPM + 1.0).contains(&y)
    {
        Some(1)
    } else {
        None
    }
}

pub fn clean_color(x: f64, y: f64) -> [u8; 3] {
    let a = (0.5 + 0.5 * (x * 0.7).sin() * (y * 0.5).cos()) * 180.0 + 40.0;
    let b = (0.5 + 0.5 * (x * 0.3 + y * 0.4).sin()) * 160.0 + 60.0;
    [a as u8, b as u8, 90]
}

pub fn in_disc(x: f64, y: f64, grow: f64) -> bool {
    let ([cx, cy], r) = DISC;
    (x - cx).powi(2) + (y - cy).powi(2) <= (r + grow).powi(2)
}

/// The atlas: every texel of a chart slot gets the color of its world point.
pub fn texture(dirty: bool) -> RgbaImage {
    RgbaImage::from_fn(TEX, TEX, |i, j| match chart_slot(i, j) {
        None => Rgba(BACKGROUND),
        Some(c) => {
            let [x, y] = chart_world(c, i as f64 + 0.5, j as f64 + 0.5);
            if dirty && in_disc(x, y, 0.0) {
                Rgba([220, 30, 30, 255])
            } else {
                let [r, g, b] = clean_color(x, y);
                Rgba([r, g, b, 255])
            }
        }
    })
}

pub fn ground_z(x: f64, y: f64) -> f32 {
    (0.05 * x + 0.02 * y) as f32
}

/// The mesh: one primitive, seam vertices duplicated per chart. Returns it and the seam
/// pairs `(chart A copy, chart B copy)` by row.
pub fn mesh(dirty: bool) -> (Mesh, Vec<(u32, u32)>) {
    let mut pos = vec![];
    let mut uv = vec![];
    let mut ids = HashMap::new();
    for chart in 0..2 {
        let cols = if chart == 0 { 0..=HALF } else { HALF..=N };
        for c in cols {
            for r in 0..=N {
                let (x, y) = (c as f64, r as f64);
                let t = chart_texel(chart, x, y);
                ids.insert((chart, c, r), pos.len() as u32);
                pos.push([x as f32, y as f32, ground_z(x, y)]);
                uv.push([(t[0] / TEX as f64) as f32, (t[1] / TEX as f64) as f32]);
            }
        }
    }
    let mut tris = vec![];
    for c in 0..N {
        let chart = if c < HALF { 0 } else { 1 };
        for r in 0..N {
            let v = |dc: usize, dr: usize| ids[&(chart, c + dc, r + dr)];
            tris.push([v(0, 0), v(1, 0), v(1, 1)]);
            tris.push([v(0, 0), v(1, 1), v(0, 1)]);
        }
    }
    let seam = (0..=N)
        .map(|r| (ids[&(0, HALF, r)], ids[&(1, HALF, r)]))
        .collect();
    let mesh = Mesh {
        origin: ORIGIN,
        primitives: vec![Primitive {
            positions: pos,
            uv0: Some(uv),
            indices: tris,
            material: Some(0),
            ..Default::default()
        }],
        materials: vec![Material {
            name: Some("ground".into()),
            base_color_texture: Some(TextureRef {
                image: 0,
                tex_coord: 0,
                wrap_s: Wrap::Repeat,
                wrap_t: Wrap::Repeat,
            }),
            ..Default::default()
        }],
        images: vec![Texture {
            name: Some("atlas".into()),
            image: texture(dirty),
        }],
        extras: None,
    };
    (mesh, seam)
}

/// What remesh's vertex merge does at a seam: chart B's triangles use chart A's copies of
/// the seam vertices inside `grow` m of the disc. Returns the number of triangles changed.
pub fn merge_seam(mesh: &mut Mesh, seam: &[(u32, u32)], grow: f64) -> usize {
    let p = &mut mesh.primitives[0];
    let remap: HashMap<u32, u32> = seam
        .iter()
        .filter(|&&(a, _)| {
            let q = p.positions[a as usize];
            in_disc(q[0] as f64, q[1] as f64, grow)
        })
        .map(|&(a, b)| (b, a))
        .collect();
    let mut n = 0;
    for t in &mut p.indices {
        let nt = t.map(|i| *remap.get(&i).unwrap_or(&i));
        if nt != *t {
            n += 1;
            *t = nt;
        }
    }
    n
}

pub fn grid() -> Grid {
    let b = Bounds {
        min_x: 0.0,
        min_y: 0.0,
        max_x: N as f64,
        max_y: N as f64,
    };
    Grid::covering(&b, GSD, PATCH, 0.5).unwrap()
}

/// Renders every patch of `grid` (row-major).
pub fn render(mesh: &Mesh, grid: &Grid) -> Vec<RgbImage> {
    let r = Renderer::new(mesh).unwrap();
    let bins = r.bin(grid);
    (0..grid.patch_count())
        .map(|i| {
            let (row, col) = (i as u32 / grid.cols, i as u32 % grid.cols);
            r.render_patch(grid, row, col, bins.patch(i), DrawOptions::default())
                .color
        })
        .collect()
}

/// Mask patches: the disc dilated by two pixels.
pub fn masks(grid: &Grid) -> Vec<GrayImage> {
    (0..grid.patch_count())
        .map(|i| {
            let (row, col) = (i as u32 / grid.cols, i as u32 % grid.cols);
            let (x0, y0) = grid.patch_nw(row, col);
            GrayImage::from_fn(grid.patch_size, grid.patch_size, |c, r| {
                let x = x0 + (c as f64 + 0.5) * grid.gsd;
                let y = y0 - (r as f64 + 0.5) * grid.gsd;
                Luma([if in_disc(x, y, 2.0 * GSD) { 255 } else { 0 }])
            })
        })
        .collect()
}

/// Owned global pixels and their mosaic values, for comparisons.
pub fn mosaic_pixels(grid: &Grid, imgs: &[RgbImage]) -> HashMap<(i64, i64), [u8; 3]> {
    let mut out = HashMap::new();
    let (w, h) = grid.global_size();
    for gr in 0..h as i64 {
        for gc in 0..w as i64 {
            let (i, x, y) = deocclude::mosaic::locate(grid, gc, gr).unwrap();
            out.insert((gc, gr), imgs[i].get_pixel(x, y).0);
        }
    }
    out
}

pub fn psnr(a: &[[u8; 3]], b: &[[u8; 3]]) -> f64 {
    let mut se = 0.0;
    for (p, q) in a.iter().zip(b) {
        for k in 0..3 {
            se += (p[k] as f64 - q[k] as f64).powi(2);
        }
    }
    let mse = se / (a.len() * 3) as f64;
    10.0 * (255.0f64 * 255.0 / mse.max(1e-12)).log10()
}

/// Writes the scene (bev-render), masks and inpainted folders for `dirty`/`clean` under
/// `dir`; returns their paths.
pub fn write_folders(
    dir: &Path,
    dirty: &Mesh,
    clean: &Mesh,
) -> (std::path::PathBuf, std::path::PathBuf, std::path::PathBuf) {
    let scene = dir.join("scene");
    let opts = RenderOptions {
        gsd: Some(GSD),
        patch_size: PATCH,
        overlap: 0.5,
        bounds: Some(Bounds {
            min_x: 0.0,
            min_y: 0.0,
            max_x: N as f64,
            max_y: N as f64,
        }),
        quiet: true,
    };
    let src = SourceInfo {
        path: "dirty.glb".into(),
        sha256: "0".repeat(64),
        format: "glb".into(),
        up_axis: "y".into(),
    };
    let (m, _) = bev_render::render_scene(dirty, src.clone(), &opts, &scene).unwrap();
    let clean_scene = dir.join("clean-scene");
    bev_render::render_scene(clean, src, &opts, &clean_scene).unwrap();
    let g = m.grid;
    let masks_dir = dir.join("masks");
    let inp_dir = dir.join("inpainted");
    let mut mm = StageManifest::new("masks", ToolInfo::new("test", "0"));
    let mut im = StageManifest::new("inpainted", ToolInfo::new("test", "0"));
    let ms = masks(&g);
    for p in &m.patches {
        let i = (p.row * g.cols + p.col) as usize;
        let rel = format!("{}.png", p.id);
        deocclude::raster::write_png(&masks_dir.join(&rel), &ms[i]).unwrap();
        mm.patches.push(StagePatch {
            id: p.id.clone(),
            files: [(manifest::keys::MASK.to_string(), rel.clone())].into(),
        });
        let color = deocclude::raster::read_rgb(&clean_scene.join(&p.files.color)).unwrap();
        let crel = format!("color/{}.png", p.id);
        deocclude::raster::write_png(&inp_dir.join(&crel), &color).unwrap();
        im.patches.push(StagePatch {
            id: p.id.clone(),
            files: [(manifest::keys::COLOR.to_string(), crel)].into(),
        });
    }
    deocclude::fsx::write_json_atomic(&masks_dir.join(MANIFEST_FILE), &mm).unwrap();
    deocclude::fsx::write_json_atomic(&inp_dir.join(MANIFEST_FILE), &im).unwrap();
    (scene, masks_dir, inp_dir)
}

/// Runs the Khronos validator on `path`: `Some(errors)`, or `None` (the test skipped, see
/// `deocclude::testkit`) when node or the validator is missing.
pub fn validator_errors(path: &Path) -> Option<u64> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let script = root.join("tools/validate-gltf.mjs");
    let out = match std::process::Command::new("node")
        .arg(&script)
        .arg(path)
        .output()
    {
        Ok(o) => o,
        Err(e) => {
            deocclude::testkit::skip_current(&format!("glTF validator: cannot run node: {e}"));
            return None;
        }
    };
    if out.status.code() == Some(2) {
        deocclude::testkit::skip_current(&format!(
            "glTF validator: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        ));
        return None;
    }
    let s = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value = serde_json::from_str(s.trim()).unwrap_or_else(|e| {
        panic!(
            "validator output is not JSON ({e}): {s} {}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    let errors = v
        .get("numErrors")
        .or_else(|| v.get("errors"))
        .and_then(|e| e.as_u64())
        .unwrap_or_else(|| panic!("no error count in {v}"));
    if errors > 0 {
        eprintln!("validator: {v}");
    }
    Some(errors)
}
