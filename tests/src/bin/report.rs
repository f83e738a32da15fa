//! `report`: pictures and a metrics page for a finished pipeline run, for people to look
//! at (the paper's Figs. 2-4): a before/after BEV collage, a height-change heat map over
//! the color, mask overlays, a wireframe before/after of the largest masked region, and
//! `index.html` with the stages' metrics. With the demo's ground truth (`truth/`,
//! `truth-masks/`) it also scores the run per class against the clean surface
//! (`deocclude_tests::quality`, written to `RUN/quality.json` and printed on stdout), beside
//! an OpenCV Telea run when `telea/` holds one, with crops of the worst object per class.

use anyhow::{Context, Result, bail};
use clap::Parser;
use deocclude::fsx;
use deocclude::grid::Grid;
use deocclude::manifest::{Scene, StageManifest, keys};
use deocclude::mesh;
use deocclude::mosaic;
use deocclude::raster::{self, HeightMap};
use deocclude_tests::quality;
use image::{GrayImage, Rgb, RgbImage};
use serde_json::Value;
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
    /// Print the per-class table as Markdown instead of quality.json on stdout.
    #[arg(long)]
    markdown: bool,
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

fn gray(p: [u8; 3]) -> f64 {
    0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64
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

/// CSS gradient of [`heat`]'s stops, for the colour bars.
const HEAT_CSS: &str = "linear-gradient(to right,rgb(48,18,59),rgb(40,140,240),\
                        rgb(60,230,120),rgb(250,220,40),rgb(200,30,20))";

/// A colour bar under a false-colour picture: the ramp from `lo` to `hi` (with units).
fn heat_bar(lo: &str, hi: &str, what: &str) -> String {
    format!(
        "<div class=\"bar\"><span>{lo}</span><div class=\"ramp\" style=\"background:{HEAT_CSS}\"></div>\
         <span>{hi}</span> <em>{what}</em></div>"
    )
}

/// A key of flat colours (for the categorical pictures).
fn legend(items: &[([u8; 3], &str)]) -> String {
    let mut s = String::from("<div class=\"bar\">");
    for (c, label) in items {
        let _ = write!(
            s,
            "<span class=\"sw\" style=\"background:rgb({},{},{})\"></span>{label} ",
            c[0], c[1], c[2]
        );
    }
    s + "</div>"
}

/// The panels of one crop, side by side, each `zoom`× with a white gap.
fn crop_strip(
    l: &Lattice,
    win: (u32, u32, u32, u32),
    zoom: u32,
    panels: &[&dyn Fn(u32, u32) -> [u8; 3]],
) -> RgbImage {
    let (ww, wh) = (win.2 - win.0 + 1, win.3 - win.1 + 1);
    let gap = 6;
    let n = panels.len() as u32;
    // Long objects (a hull) in two columns, compact ones in one row.
    let cols = if ww >= 2 * wh { 2.min(n) } else { n };
    let rows = n.div_ceil(cols);
    let (pw, ph) = (ww * zoom, wh * zoom);
    let mut out = RgbImage::from_pixel(
        cols * pw + (cols - 1) * gap,
        rows * ph + (rows - 1) * gap,
        Rgb([255; 3]),
    );
    for (k, p) in panels.iter().enumerate() {
        let x0 = (k as u32 % cols) * (pw + gap);
        let y0 = (k as u32 / cols) * (ph + gap);
        for y in 0..ph {
            for x in 0..pw {
                let (gc, gr) = (win.0 + x / zoom, win.1 + y / zoom);
                if gc < l.w && gr < l.h {
                    out.put_pixel(x0 + x, y0 + y, Rgb(p(gc, gr)));
                }
            }
        }
    }
    out
}

const CSS: &str = "body{font-family:sans-serif;max-width:1900px;margin:1em auto;padding:0 1em}\
    img{max-width:100%;border:1px solid #ccc}table{border-collapse:collapse;margin-bottom:1em}\
    td,th{border:1px solid #ddd;padding:2px 8px;font-size:13px}th.rg{text-align:left;background:#f4f4f4}\
    td.ours{background:#eef6ff}table.q td{text-align:right}table.q td:first-of-type{text-align:left}\
    .bar{display:flex;align-items:center;gap:6px;font-size:13px;margin:2px 0 4px}\
    .ramp{width:320px;height:14px;border:1px solid #999}\
    .sw{display:inline-block;width:14px;height:14px;border:1px solid #999;margin-left:8px}\
    figure{margin:1em 0}figcaption{font-size:14px}dt{font-weight:bold}";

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
    let open_like = |dir: &Path| -> Result<Option<Layers>> {
        if !dir.join("manifest.json").is_file() {
            return Ok(None);
        }
        let s = Scene::open(dir)?;
        if s.manifest.grid != scene.manifest.grid {
            bail!("{}: its grid differs from the scene's", dir.display());
        }
        Ok(Some(load_scene_layers(&s)?))
    };
    let after = open_like(
        &args
            .after_scene
            .clone()
            .unwrap_or_else(|| run.join("after")),
    )?;
    let truth = open_like(&run.join("truth"))?;
    let telea_dir = run.join("telea");
    let telea = if telea_dir.join("manifest.json").is_file() {
        let tl = StageManifest::open(&telea_dir, "inpainted", Some(&scene.manifest))?;
        Some(load_stage(
            &telea_dir,
            &tl,
            &scene,
            keys::COLOR,
            raster::read_rgb,
        )?)
    } else {
        None
    };
    // The per-class figures: only with the generator's truth.
    let quality = if truth.is_some() && run.join("truth-masks/manifest.json").is_file() {
        Some(quality::evaluate_and_write(run).context("scoring against the truth")?)
    } else {
        None
    };

    let st = fsx::StagingDir::new(&run.join("report"))?;
    // (file, caption, colour key under it)
    let mut figures: Vec<(String, String, String)> = vec![];
    let mut save = |name: &str, caption: &str, key: String, img: &RgbImage| -> Result<()> {
        raster::write_png(&st.file(name)?, img)?;
        figures.push((name.to_string(), caption.to_string(), key));
        Ok(())
    };

    // Fig. 2: before / after BEV.
    let pic_before = picture(&l, f, |x, y| rgb_at(&l, &before.color, x, y));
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
        String::new(),
        &hstack(&pic_before, &pic_after, 8),
    )?;
    if let Some(tc) = &telea {
        let ours = picture(&l, f, |x, y| rgb_at(&l, &inp_color, x, y));
        let tp = picture(&l, f, |x, y| rgb_at(&l, tc, x, y));
        save(
            "telea.png",
            "Ours (left, inpainted/) beside OpenCV Telea (right, telea/), same masks.",
            String::new(),
            &hstack(&ours, &tp, 8),
        )?;
    }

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
    let dim = |c: [u8; 3]| {
        let g = gray(c) as u8 / 2;
        [g, g, g]
    };
    let heat_pic = picture(&l, f, |x, y| {
        let base = dim(rgb_at(&l, &before.color, x, y));
        let (a, b) = (h_at(&l, &before.height, x, y), h_at(&l, &inp_height, x, y));
        if gray_at(&l, &masks, x, y) && a.is_finite() && b.is_finite() {
            blend(base, heat((a - b).abs() / max_dh.max(1e-3)), 0.85)
        } else {
            base
        }
    });
    save(
        "height-change.png",
        "Height removed by inpainting inside the masks, |before − inpainted|, over the dimmed colour.",
        heat_bar("0 m", &format!("{max_dh:.2} m"), "height change"),
        &heat_pic,
    )?;
    if let Some(t) = &truth {
        const FULL: f32 = 1.0;
        let err_pic = picture(&l, f, |x, y| {
            let base = dim(rgb_at(&l, &before.color, x, y));
            let (a, b) = (h_at(&l, &inp_height, x, y), h_at(&l, &t.height, x, y));
            let d = if a.is_finite() && b.is_finite() {
                (a - b).abs()
            } else {
                FULL
            };
            if gray_at(&l, &masks, x, y) || d > 0.02 {
                blend(base, heat(d / FULL), 0.85)
            } else {
                base
            }
        });
        save(
            "height-error.png",
            "Height error of the inpainted surface against the clean truth, |inpainted − truth|, \
             inside the masks and wherever it exceeds 2 cm.",
            heat_bar("0 m", &format!("≥ {FULL:.1} m"), "height error"),
            &err_pic,
        )?;
    }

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
        "The masks segment wrote, over the colour.",
        legend(&[
            ([255, 64, 64], "occluder mask"),
            ([255, 180, 64], "shadow extension"),
        ]),
        &overlay,
    )?;
    let tm_dir = run.join("truth-masks");
    if let (Some(q), true) = (&quality, tm_dir.join("manifest.json").is_file()) {
        let tm = StageManifest::open(&tm_dir, "truth", Some(&scene.manifest))?;
        let occ = load_stage(&tm_dir, &tm, &scene, "occluders", raster::read_gray8)?;
        let vs = picture(&l, f, |x, y| {
            let c = dim(rgb_at(&l, &before.color, x, y));
            match (gray_at(&l, &masks, x, y), gray_at(&l, &occ, x, y)) {
                (true, true) => blend(c, [40, 200, 60], 0.7),
                (true, false) => blend(c, [240, 40, 40], 0.7),
                (false, true) => blend(c, [40, 90, 255], 0.7),
                _ => c,
            }
        });
        let iou = q.masks.as_ref().map_or(String::new(), |m| {
            format!(
                " Occluder IoU {:.3} (precision {:.3}, recall {:.3}){}.",
                m.occluder_iou,
                m.occluder_precision,
                m.occluder_recall,
                m.shadow_iou
                    .map_or(String::new(), |v| format!("; shadow IoU {v:.3}"))
            )
        });
        save(
            "masks-vs-truth.png",
            &format!("The occluder mask against the generator's true footprints.{iou}"),
            legend(&[
                ([40, 200, 60], "both"),
                ([240, 40, 40], "masked, not an occluder"),
                ([40, 90, 255], "occluder missed"),
            ]),
            &vs,
        )?;
    }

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
        let m0 = deocclude::inputs::load_mesh(mesh_path, None, &limits)?;
        let m1 = mesh::load(&remeshed, None, &limits)?;
        let a = wireframe(&l, &m0, &crop(&before.color), win, zoom);
        let b = wireframe(&l, &m1, &crop(after_color), win, zoom);
        save(
            "wireframe.png",
            "Wireframe at the centre of the largest masked region: original mesh (left), remeshed (right).",
            String::new(),
            &hstack(&a, &b, 8),
        )?;
    }

    // The worst object of each class, cropped: before | ours | final mesh | Telea | truth.
    let mut crops: Vec<(String, String, String)> = vec![];
    if let (Some(q), Some(t)) = (&quality, &truth) {
        for (class, id) in &q.worst {
            let Some(inst) = q.instances.iter().find(|i| i.id == *id) else {
                continue;
            };
            let m = (1.5 / l.grid.gsd) as u32;
            let bb = inst.bbox_px.map(|v| v as u32);
            let win = (
                bb[0].saturating_sub(m),
                bb[1].saturating_sub(m),
                (bb[2] + m).min(l.w - 1),
                (bb[3] + m).min(l.h - 1),
            );
            let (ww, wh) = (win.2 - win.0 + 1, win.3 - win.1 + 1);
            let cols = if ww >= 2 * wh { 2 } else { 6 };
            let zoom = (1700 / (cols * ww).max(1)).min(420 / wh.max(1)).clamp(1, 6);
            let b_ = |x: u32, y: u32| rgb_at(&l, &before.color, x, y);
            let o_ = |x: u32, y: u32| rgb_at(&l, &inp_color, x, y);
            let a_ = |x: u32, y: u32| rgb_at(&l, after_color, x, y);
            let t_ = |x: u32, y: u32| rgb_at(&l, &t.color, x, y);
            let tl_ = |x: u32, y: u32| telea.as_ref().map_or([255; 3], |tc| rgb_at(&l, tc, x, y));
            let e_ = |x: u32, y: u32| {
                let (a, b) = (h_at(&l, &inp_height, x, y), h_at(&l, &t.height, x, y));
                let d = if a.is_finite() && b.is_finite() {
                    (a - b).abs()
                } else {
                    1.0
                };
                heat(d)
            };
            let mut panels: Vec<&dyn Fn(u32, u32) -> [u8; 3]> = vec![&b_, &o_, &a_];
            let mut names = vec!["before", "ours (inpainted)", "ours (final mesh)"];
            if telea.is_some() {
                panels.push(&tl_);
                names.push("Telea");
            }
            panels.push(&t_);
            names.push("truth");
            panels.push(&e_);
            names.push("|height error| of ours (0 → 1 m)");
            let img = crop_strip(&l, win, zoom, &panels);
            let name = format!("worst-{class}.png");
            raster::write_png(&st.file(&name)?, &img)?;
            let fo = inst.results.get("ours");
            let desc = fo.map_or(String::new(), |f| {
                let mut s = format!(
                    "height RMSE {:.3} m, colour PSNR {:.1} dB",
                    f.height_rmse_m.unwrap_or(f64::NAN),
                    f.color_psnr_db
                );
                if let Some(w) = f.wrong_surface_frac {
                    let _ = write!(s, ", wrong surface {:.1} %", 100.0 * w);
                }
                if let Some(e) = f.quay_edge_max_px {
                    let _ = write!(s, ", hidden quay edge off by up to {e:.1} px");
                }
                s
            });
            crops.push((
                name,
                format!(
                    "Worst {class} (object {id}, {} px): {desc}. Panels, left to right and \
                     top to bottom: {}.",
                    inst.pixels,
                    names.join(" | ")
                ),
                heat_bar("0 m", "1 m", "height error (last panel)"),
            ));
        }
    }

    let mut html = format!(
        "<!doctype html>\n<meta charset=\"utf-8\">\n<title>deocclude report</title>\n<style>{CSS}</style>\n\
         <h1>deocclude report</h1>\n<p>Run folder: <code>{}</code>. Look at it in 3D: \
         <code>make view BEFORE={} AFTER={}</code> (the viewer prints the URL to open).</p>\n",
        run.display(),
        args.mesh
            .as_ref()
            .map_or("MESH.glb".into(), |m| m.display().to_string()),
        run.join("baked.glb").display()
    );
    if let Some(q) = &quality {
        let _ = write!(
            html,
            "<h2>Against the ground truth</h2>\n<p>Per class, inside the generator's true \
             footprints (shadow-only: in the true shadow, outside every footprint). \
             Figures in <code>{}</code>; blue columns are ours.</p>\n{}",
            run.join(quality::QUALITY_FILE).display(),
            quality::table::html(q)
        );
        if let Some(m) = &q.masks {
            let _ = writeln!(
                html,
                "<p><b>Masks against the truth:</b> {}.</p>",
                quality::table::masks_sentence(m)
            );
        }
        html += "<dl><dt>texture ratio</dt><dd>The mean Sobel gradient of the luma inside the \
                 region (eroded 2 px), ours over the clean truth's: 1 is as much texture as the \
                 truth, a blurred fill scores near 0.</dd>\
                 <dt>edge F1</dt><dd>How well OpenCV Canny edges of the fill (markings, joints, \
                 outlines) land within 2 px of the truth's, inside the footprints eroded 3 px: \
                 1 is every edge in place, a blur or invented texture scores near 0.</dd>\
                 <dt>wrong surface</dt><dd>Hull pixels coloured nearer the other surface (quay \
                 or water) than the one truly under them.</dd></dl>\n";
    }
    for (name, caption, key) in figures.iter().chain(&crops) {
        let _ = writeln!(
            html,
            "<figure><img src=\"{name}\">{key}<figcaption>{caption}</figcaption></figure>"
        );
    }
    for (title, file) in [
        ("inpaint", inp_dir.join("metrics.json")),
        ("remesh", run.join("remesh.json")),
        ("texture-bake", run.join("texture-bake.json")),
    ] {
        if let Some(v) = read_json_opt(&file) {
            let _ = writeln!(
                html,
                "<details><summary>{title}: every figure the stage wrote</summary>{}</details>",
                html_table(title, &v)
            );
        }
    }
    fsx::write_bytes_atomic(&st.file("index.html")?, html.as_bytes())?;
    let out = st.commit()?;
    eprintln!(
        "report: {} pictures and index.html in {}",
        figures.len() + crops.len(),
        out.display()
    );
    if let Some(q) = &quality {
        if args.markdown {
            print!("{}", quality::table::markdown(q));
        } else {
            println!("{}", serde_json::to_string_pretty(q)?);
        }
    }
    Ok(())
}
