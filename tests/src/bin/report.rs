//! `report`: pictures and a metrics page for a finished pipeline run, for people to look
//! at (the paper's Figs. 2-4): a before/after BEV collage, a height-change heat map over
//! the color, mask overlays, a wireframe before/after of the largest masked region, and
//! `index.html` with the stages' metrics. With the demo's ground truth (`truth/`,
//! `truth-masks/`) it also scores the run against the clean surface, and against an
//! OpenCV Telea run when `telea/` holds one.

use anyhow::{Context, Result, bail};
use clap::Parser;
use deocclude::fsx;
use deocclude::grid::Grid;
use deocclude::manifest::{Scene, StageManifest, keys};
use deocclude::mesh;
use deocclude::mosaic;
use deocclude::raster::{self, HeightMap};
use image::{GrayImage, Rgb, RgbImage};
use serde_json::{Value, json};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Write OUT/report/: pictures and index.html for a finished pipeline run.
#[derive(Parser, Debug)]
#[command(
    version,
    after_help = "Examples:\n  report --run out/demo --mesh out/demo/input/port.glb\n  \
                  report --run out/m --mesh map.glb --max-width 1600"
)]
struct Args {
    /// The pipeline's output folder (holds scene/, masks/, inpainted/, remeshed.glb, ...).
    #[arg(long)]
    run: PathBuf,
    /// The original mesh, for the wireframe before/after.
    #[arg(long)]
    mesh: Option<PathBuf>,
    /// A scene rendered from the cleaned mesh with the same grid (for "after" pictures of
    /// the final mesh); default RUN/after when present.
    #[arg(long)]
    after_scene: Option<PathBuf>,
    /// Largest width of the whole-scene pictures in pixels.
    #[arg(long, default_value_t = 1800)]
    max_width: u32,
}

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("report: error: {e:#}");
        std::process::exit(1);
    }
}

/// All patches of one scene-like folder, loaded.
struct Layers {
    color: Vec<RgbImage>,
    height: Vec<HeightMap>,
}

fn load_scene_layers(scene: &Scene) -> Result<Layers> {
    let mut color = vec![];
    let mut height = vec![];
    for p in &scene.manifest.patches {
        color.push(raster::read_rgb(&scene.path(&p.files.color)?)?);
        height.push(raster::read_exr(&scene.path(&p.files.height)?)?);
    }
    Ok(Layers { color, height })
}

/// File `key` of every scene patch in a stage folder, in the scene's patch order, read
/// with `read` (one of the `raster::read_*` functions).
fn load_stage<T>(
    dir: &Path,
    m: &StageManifest,
    scene: &Scene,
    key: &str,
    read: fn(&Path) -> deocclude::Result<T>,
) -> Result<Vec<T>> {
    scene
        .manifest
        .patches
        .iter()
        .map(|p| Ok(read(&m.file(dir, &p.id, key)?)?))
        .collect()
}

/// The global pixels inside the scene bounds, each visited once (owner values only).
struct Lattice {
    grid: Grid,
    w: u32,
    h: u32,
}

impl Lattice {
    fn new(scene: &Scene) -> Self {
        let m = &scene.manifest;
        let (gw, gh) = m.grid.global_size();
        let w = ((m.bounds.width() / m.grid.gsd).ceil() as u64).clamp(1, gw) as u32;
        let h = ((m.bounds.height() / m.grid.gsd).ceil() as u64).clamp(1, gh) as u32;
        Lattice { grid: m.grid, w, h }
    }
    fn at(&self, gc: u32, gr: u32) -> (usize, u32, u32) {
        mosaic::locate(&self.grid, gc as i64, gr as i64).expect("inside the lattice")
    }
    /// Downsampling factor for pictures no wider than `max_w`.
    fn factor(&self, max_w: u32) -> u32 {
        self.w.div_ceil(max_w.max(1)).max(1)
    }
}

fn picture(l: &Lattice, f: u32, mut px: impl FnMut(u32, u32) -> [u8; 3]) -> RgbImage {
    let (w, h) = (l.w / f, l.h / f);
    RgbImage::from_fn(w.max(1), h.max(1), |x, y| {
        Rgb(px(x * f + f / 2, y * f + f / 2))
    })
}

fn rgb_at(l: &Lattice, imgs: &[RgbImage], gc: u32, gr: u32) -> [u8; 3] {
    let (i, x, y) = l.at(gc, gr);
    imgs[i].get_pixel(x, y).0
}

fn gray_at(l: &Lattice, imgs: &[GrayImage], gc: u32, gr: u32) -> bool {
    let (i, x, y) = l.at(gc, gr);
    imgs[i].get_pixel(x, y).0[0] >= 128
}

fn h_at(l: &Lattice, maps: &[HeightMap], gc: u32, gr: u32) -> f32 {
    let (i, x, y) = l.at(gc, gr);
    maps[i].get(x, y)
}

fn blend(a: [u8; 3], b: [u8; 3], t: f32) -> [u8; 3] {
    let mut o = [0u8; 3];
    for k in 0..3 {
        o[k] = (a[k] as f32 * (1.0 - t) + b[k] as f32 * t)
            .round()
            .clamp(0.0, 255.0) as u8;
    }
    o
}

/// A perceptually ordered blue→yellow→red ramp for the heat map.
fn heat(t: f32) -> [u8; 3] {
    let stops = [
        [48.0, 18.0, 59.0],
        [40.0, 140.0, 240.0],
        [60.0, 230.0, 120.0],
        [250.0, 220.0, 40.0],
        [200.0, 30.0, 20.0],
    ];
    let t = t.clamp(0.0, 1.0) * (stops.len() - 1) as f32;
    let i = (t.floor() as usize).min(stops.len() - 2);
    let f = t - i as f32;
    let mut o = [0u8; 3];
    for k in 0..3 {
        o[k] = (stops[i][k] * (1.0 - f) + stops[i + 1][k] * f) as u8;
    }
    o
}

fn hstack(a: &RgbImage, b: &RgbImage, gap: u32) -> RgbImage {
    let w = a.width() + gap + b.width();
    let h = a.height().max(b.height());
    let mut out = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    image::imageops::overlay(&mut out, a, 0, 0);
    image::imageops::overlay(&mut out, b, (a.width() + gap) as i64, 0);
    out
}

/// Bounding box (global pixels) of the largest 8-connected masked component.
fn largest_component(l: &Lattice, masks: &[GrayImage]) -> Option<(u32, u32, u32, u32)> {
    let (w, h) = (l.w as usize, l.h as usize);
    let mut set = vec![false; w * h];
    for gr in 0..l.h {
        for gc in 0..l.w {
            set[gr as usize * w + gc as usize] = gray_at(l, masks, gc, gr);
        }
    }
    let mut seen = vec![false; w * h];
    let mut best: Option<(usize, (u32, u32, u32, u32))> = None;
    let mut stack = vec![];
    for start in 0..w * h {
        if !set[start] || seen[start] {
            continue;
        }
        seen[start] = true;
        stack.push(start);
        let (mut n, mut bb) = (0usize, (u32::MAX, u32::MAX, 0u32, 0u32));
        while let Some(i) = stack.pop() {
            n += 1;
            let (x, y) = ((i % w) as u32, (i / w) as u32);
            bb = (bb.0.min(x), bb.1.min(y), bb.2.max(x), bb.3.max(y));
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                    if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                        continue;
                    }
                    let j = ny as usize * w + nx as usize;
                    if set[j] && !seen[j] {
                        seen[j] = true;
                        stack.push(j);
                    }
                }
            }
        }
        if best.is_none_or(|(bn, _)| n > bn) {
            best = Some((n, bb));
        }
    }
    best.map(|(_, bb)| bb)
}

/// Top-down wireframe of `mesh` over `base`, for the global pixel window `win`
/// (x0, y0, x1, y1), scaled by `zoom`.
fn wireframe(
    l: &Lattice,
    m: &mesh::Mesh,
    base: &RgbImage,
    win: (u32, u32, u32, u32),
    zoom: u32,
) -> RgbImage {
    let mut img = image::imageops::resize(
        base,
        base.width() * zoom,
        base.height() * zoom,
        image::imageops::FilterType::Nearest,
    );
    let g = &l.grid;
    let to_px = |p: [f32; 3]| {
        let (u, v) = g.world_to_pixel(p[0] as f64, p[1] as f64);
        (
            ((u - win.0 as f64 + 0.5) * zoom as f64),
            ((v - win.1 as f64 + 0.5) * zoom as f64),
        )
    };
    let (w, h) = (img.width() as f64, img.height() as f64);
    for prim in &m.primitives {
        for t in &prim.indices {
            for e in 0..3 {
                let a = to_px(prim.positions[t[e] as usize]);
                let b = to_px(prim.positions[t[(e + 1) % 3] as usize]);
                let outside =
                    |p: (f64, f64)| p.0 < -1.0 || p.1 < -1.0 || p.0 > w + 1.0 || p.1 > h + 1.0;
                if outside(a) && outside(b) {
                    continue;
                }
                let steps =
                    ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).clamp(1, 4096);
                for s in 0..=steps {
                    let t = s as f64 / steps as f64;
                    let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
                    if x >= 0.0 && y >= 0.0 && x < w && y < h {
                        img.put_pixel(x as u32, y as u32, Rgb([255, 255, 255]));
                    }
                }
            }
        }
    }
    img
}

/// Scores of an inpainted result against the clean truth inside a region.
#[derive(Default)]
struct Score {
    n: u64,
    /// Whether heights were scored (an external color-only result has none).
    heights: bool,
    h_se: f64,
    c_se: f64,
    grad_out: f64,
    grad_truth: f64,
}

impl Score {
    fn json(&self) -> Value {
        if self.n == 0 {
            return json!(null);
        }
        let n = self.n as f64;
        let mse = self.c_se / (n * 3.0);
        let mut v = json!({
            "pixels": self.n,
            "color_psnr_db": if mse > 0.0 { 10.0 * (255.0f64 * 255.0 / mse).log10() } else { 99.0 },
            "texture_ratio": if self.grad_truth > 0.0 { self.grad_out / self.grad_truth } else { 0.0 },
        });
        if self.heights {
            v["height_rmse_m"] = json!((self.h_se / n).sqrt());
        }
        v
    }
}

fn gray(p: [u8; 3]) -> f64 {
    0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64
}

fn sobel(l: &Lattice, imgs: &[RgbImage], gc: u32, gr: u32) -> f64 {
    if gc == 0 || gr == 0 || gc + 1 >= l.w || gr + 1 >= l.h {
        return 0.0;
    }
    let g = |dx: i32, dy: i32| {
        gray(rgb_at(
            l,
            imgs,
            (gc as i32 + dx) as u32,
            (gr as i32 + dy) as u32,
        ))
    };
    let sx = g(1, -1) + 2.0 * g(1, 0) + g(1, 1) - g(-1, -1) - 2.0 * g(-1, 0) - g(-1, 1);
    let sy = g(-1, 1) + 2.0 * g(0, 1) + g(1, 1) - g(-1, -1) - 2.0 * g(0, -1) - g(1, -1);
    (sx * sx + sy * sy).sqrt()
}

fn score(
    l: &Lattice,
    region: &dyn Fn(u32, u32) -> bool,
    color: &[RgbImage],
    height: Option<&[HeightMap]>,
    truth: &Layers,
) -> Score {
    let mut s = Score {
        heights: height.is_some(),
        ..Score::default()
    };
    for gr in 0..l.h {
        for gc in 0..l.w {
            if !region(gc, gr) {
                continue;
            }
            let th = h_at(l, &truth.height, gc, gr);
            if th.is_nan() {
                continue;
            }
            s.n += 1;
            if let Some(hm) = height {
                let h = h_at(l, hm, gc, gr);
                let d = if h.is_nan() { 10.0 } else { (h - th) as f64 };
                s.h_se += d * d;
            }
            let (a, b) = (rgb_at(l, color, gc, gr), rgb_at(l, &truth.color, gc, gr));
            for k in 0..3 {
                let d = a[k] as f64 - b[k] as f64;
                s.c_se += d * d;
            }
            s.grad_out += sobel(l, color, gc, gr);
            s.grad_truth += sobel(l, &truth.color, gc, gr);
        }
    }
    s
}

fn read_json_opt(p: &Path) -> Option<Value> {
    std::fs::read(p)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
}

fn html_table(title: &str, v: &Value) -> String {
    let mut rows = String::new();
    fn walk(prefix: &str, v: &Value, rows: &mut String) {
        match v {
            Value::Object(m) => {
                for (k, x) in m {
                    let p = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    walk(&p, x, rows);
                }
            }
            Value::Array(a) if a.len() > 12 => {
                let _ = writeln!(
                    rows,
                    "<tr><td>{prefix}</td><td>[{} entries]</td></tr>",
                    a.len()
                );
            }
            Value::Array(a) => {
                for (i, x) in a.iter().enumerate() {
                    walk(&format!("{prefix}[{i}]"), x, rows);
                }
            }
            Value::Number(n) => {
                let s = n
                    .as_f64()
                    .filter(|f| f.fract() != 0.0)
                    .map(|f| format!("{f:.4}"))
                    .unwrap_or_else(|| n.to_string());
                let _ = writeln!(rows, "<tr><td>{prefix}</td><td>{s}</td></tr>");
            }
            other => {
                let s = other.to_string().replace('<', "&lt;");
                let _ = writeln!(rows, "<tr><td>{prefix}</td><td>{s}</td></tr>");
            }
        }
    }
    walk("", v, &mut rows);
    format!("<h2>{title}</h2>\n<table>\n{rows}</table>\n")
}

fn run(args: Args) -> Result<()> {
    let run = &args.run;
    let scene = Scene::open(&run.join("scene")).context("reading the scene")?;
    let masks_dir = run.join("masks");
    let inp_dir = run.join("inpainted");
    let masks_m = StageManifest::open(&masks_dir, "masks", Some(&scene.manifest))?;
    let inp_m = StageManifest::open(&inp_dir, "inpainted", Some(&scene.manifest))?;
    let before = load_scene_layers(&scene)?;
    let masks = load_stage(&masks_dir, &masks_m, &scene, keys::MASK, raster::read_gray8)?;
    let shadow = if masks_m
        .patches
        .iter()
        .all(|p| p.files.contains_key(keys::SHADOW))
    {
        Some(load_stage(
            &masks_dir,
            &masks_m,
            &scene,
            keys::SHADOW,
            raster::read_gray8,
        )?)
    } else {
        None
    };
    let inp_color = load_stage(&inp_dir, &inp_m, &scene, keys::COLOR, raster::read_rgb)?;
    let inp_height = load_stage(&inp_dir, &inp_m, &scene, keys::HEIGHT, raster::read_exr)?;
    let l = Lattice::new(&scene);
    let f = l.factor(args.max_width);

    let st = fsx::StagingDir::new(&run.join("report"))?;
    let mut figures: Vec<(String, String)> = vec![];
    let mut save = |name: &str, caption: &str, img: &RgbImage| -> Result<()> {
        raster::write_png(&st.file(name)?, img)?;
        figures.push((name.to_string(), caption.to_string()));
        Ok(())
    };

    // Fig. 2: before / after BEV.
    let pic_before = picture(&l, f, |x, y| rgb_at(&l, &before.color, x, y));
    let after_scene_dir = args
        .after_scene
        .clone()
        .unwrap_or_else(|| run.join("after"));
    let after = if after_scene_dir.join("manifest.json").is_file() {
        let s = Scene::open(&after_scene_dir)?;
        if s.manifest.grid != scene.manifest.grid {
            bail!(
                "{}: its grid differs from the scene's",
                after_scene_dir.display()
            );
        }
        Some(load_scene_layers(&s)?)
    } else {
        None
    };
    let after_color = after
        .as_ref()
        .map(|a| &a.color[..])
        .unwrap_or(&inp_color[..]);
    let pic_after = picture(&l, f, |x, y| rgb_at(&l, after_color, x, y));
    save(
        "collage.png",
        if after.is_some() {
            "Before (left) and after (right): BEV of the original mesh and of the cleaned mesh."
        } else {
            "Before (left) and after (right): BEV of the original and the inpainted patches."
        },
        &hstack(&pic_before, &pic_after, 8),
    )?;

    // Fig. 3: height change over the color.
    let mut max_dh = 0.0f32;
    for gr in (0..l.h).step_by(f as usize) {
        for gc in (0..l.w).step_by(f as usize) {
            let (a, b) = (
                h_at(&l, &before.height, gc, gr),
                h_at(&l, &inp_height, gc, gr),
            );
            if a.is_finite() && b.is_finite() {
                max_dh = max_dh.max((a - b).abs());
            }
        }
    }
    let heat_pic = picture(&l, f, |x, y| {
        let c = rgb_at(&l, &before.color, x, y);
        let g = gray(c) as u8;
        let base = [g / 2, g / 2, g / 2];
        let (a, b) = (h_at(&l, &before.height, x, y), h_at(&l, &inp_height, x, y));
        if gray_at(&l, &masks, x, y) && a.is_finite() && b.is_finite() {
            blend(base, heat((a - b).abs() / max_dh.max(1e-3)), 0.85)
        } else {
            base
        }
    });
    save(
        "height-change.png",
        &format!("Height removed by inpainting inside the masks (blue 0 m → red {max_dh:.2} m)."),
        &heat_pic,
    )?;

    // Mask overlay: red = mask, orange = shadow extension.
    let overlay = picture(&l, f, |x, y| {
        let c = rgb_at(&l, &before.color, x, y);
        if shadow.as_ref().is_some_and(|s| gray_at(&l, s, x, y)) {
            blend(c, [255, 160, 0], 0.5)
        } else if gray_at(&l, &masks, x, y) {
            blend(c, [255, 0, 0], 0.5)
        } else {
            c
        }
    });
    save(
        "masks.png",
        "Masks over the color: red = occluders, orange = their shadows.",
        &overlay,
    )?;

    // Fig. 4: wireframe before / after of the largest masked region.
    let remeshed = run.join("remeshed.glb");
    if let (Some(mesh_path), true, Some(bb)) = (
        &args.mesh,
        remeshed.is_file(),
        largest_component(&l, &masks),
    ) {
        // At most 8 m of the region around its centre, so the mesh cells stay visible.
        let half = ((8.0 / l.grid.gsd) as u32 / 2).clamp(16, 200);
        let (cx, cy) = ((bb.0 + bb.2) / 2, (bb.1 + bb.3) / 2);
        let win = (
            cx.saturating_sub(half),
            cy.saturating_sub(half),
            (cx + half).min(l.w - 1),
            (cy + half).min(l.h - 1),
        );
        let (ww, wh) = (win.2 - win.0 + 1, win.3 - win.1 + 1);
        let zoom = (900 / ww.max(wh)).clamp(1, 8);
        let crop = |imgs: &[RgbImage]| {
            RgbImage::from_fn(ww, wh, |x, y| Rgb(rgb_at(&l, imgs, win.0 + x, win.1 + y)))
        };
        let limits = mesh::MeshLimits::default();
        let m0 = mesh::load(mesh_path, None, &limits)?;
        let m1 = mesh::load(&remeshed, None, &limits)?;
        let a = wireframe(&l, &m0, &crop(&before.color), win, zoom);
        let b = wireframe(&l, &m1, &crop(after_color), win, zoom);
        save(
            "wireframe.png",
            "Wireframe at the centre of the largest masked region: original mesh (left), remeshed (right).",
            &hstack(&a, &b, 8),
        )?;
    }

    // Scores against the demo's ground truth.
    let mut scores = serde_json::Map::new();
    let truth_dir = run.join("truth");
    let tm_dir = run.join("truth-masks");
    if truth_dir.join("manifest.json").is_file() && tm_dir.join("manifest.json").is_file() {
        let ts = Scene::open(&truth_dir)?;
        if ts.manifest.grid != scene.manifest.grid {
            bail!("{}: its grid differs from the scene's", truth_dir.display());
        }
        let truth = load_scene_layers(&ts)?;
        let tm = StageManifest::open(&tm_dir, "truth", Some(&scene.manifest))?;
        let occ = load_stage(&tm_dir, &tm, &scene, "occluders", raster::read_gray8)?;
        let shd = load_stage(&tm_dir, &tm, &scene, "shadow", raster::read_gray8)?;
        let in_occ = |x: u32, y: u32| gray_at(&l, &occ, x, y);
        let in_occ_shd = |x: u32, y: u32| gray_at(&l, &occ, x, y) || gray_at(&l, &shd, x, y);
        let mut add = |name: &str, color: &[RgbImage], height: Option<&[HeightMap]>| {
            scores.insert(
                name.to_string(),
                json!({
                    "occluders": score(&l, &in_occ, color, height, &truth).json(),
                    "occluders_and_shadows": score(&l, &in_occ_shd, color, height, &truth).json(),
                }),
            );
        };
        add("before", &before.color, Some(&before.height));
        add("inpainted", &inp_color, Some(&inp_height));
        if let Some(a) = &after {
            add("final_mesh", &a.color, Some(&a.height));
        }
        let telea_dir = run.join("telea");
        if telea_dir.join("manifest.json").is_file() {
            let tl = StageManifest::open(&telea_dir, "inpainted", Some(&scene.manifest))?;
            let c = load_stage(&telea_dir, &tl, &scene, keys::COLOR, raster::read_rgb)?;
            add("opencv_telea", &c, None);
        }
    }
    let scores = Value::Object(scores);

    let mut html = String::from(
        "<!doctype html>\n<meta charset=\"utf-8\">\n<title>deocclude report</title>\n<style>\
         body{font-family:sans-serif;max-width:1900px;margin:1em auto;padding:0 1em}\
         img{max-width:100%;border:1px solid #ccc}table{border-collapse:collapse;margin-bottom:1em}\
         td{border:1px solid #ddd;padding:2px 8px;font-size:13px}</style>\n<h1>deocclude report</h1>\n",
    );
    let _ = writeln!(html, "<p>Run folder: <code>{}</code></p>", run.display());
    for (name, caption) in &figures {
        let _ = writeln!(
            html,
            "<figure><img src=\"{name}\"><figcaption>{caption}</figcaption></figure>"
        );
    }
    if !scores.as_object().is_some_and(|m| m.is_empty()) {
        html += &html_table("Against the ground truth", &scores);
    }
    for (title, file) in [
        ("inpaint", inp_dir.join("metrics.json")),
        ("remesh", run.join("remesh.json")),
        ("texture-bake", run.join("texture-bake.json")),
    ] {
        if let Some(v) = read_json_opt(&file) {
            html += &html_table(title, &v);
        }
    }
    fsx::write_bytes_atomic(&st.file("index.html")?, html.as_bytes())?;
    fsx::write_json_atomic(&st.file("scores.json")?, &scores)?;
    let out = st.commit()?;
    eprintln!(
        "report: {} pictures and index.html in {}",
        figures.len(),
        out.display()
    );
    if !scores.as_object().is_some_and(|m| m.is_empty()) {
        println!("{}", serde_json::to_string_pretty(&scores)?);
    }
    Ok(())
}
