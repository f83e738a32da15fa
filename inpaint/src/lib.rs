//! `inpaint`: fills the masked colour and height of every patch of a scene.
//!
//! Reads a scene folder (`bev-render`) and a masks folder (`segment`), fills every masked
//! component once in world space ([`fill`]) so overlapping patches agree exactly, patch by
//! patch in bounded memory ([`stream`]; `--whole-mosaic` is the reference path that holds
//! the scene's whole mosaic), and writes `inpainted/color/<id>.png`, `inpainted/height/<id>.exr` (pixels outside
//! each patch's mask bit-identical to the input), `inpainted/manifest.json` and
//! `inpainted/metrics.json` through a staging folder (all or nothing).
//!
//! Methods: height `harmonic` (default) / `biharmonic` ([`solve`], multigrid) or `onnx`;
//! colour `patchmatch` (default, [`patchmatch`]) or `onnx` ([`onnx_fill`]). Colour-only
//! pixels (the masks' shadow layer, `deocclude::layers`) keep their height and are relit
//! ([`shadows`], [`relight`]) instead of filled.

pub mod fill;
pub mod holes;
pub mod metrics;
pub mod offsets;
pub mod onnx_fill;
pub mod patchmatch;
pub mod relight;
pub mod shadows;
pub mod solve;
pub mod step;
pub mod stream;

use anyhow::{Context, Result, bail};
use clap::{Parser, ValueEnum};
use deocclude::fsx;
use deocclude::inputs::StageDir;
use deocclude::manifest::{self, InputRef, Scene, StageManifest, StagePatch, ToolInfo, keys};
use deocclude::mosaic;
use deocclude::raster::{self, HeightMap};
use fill::{ColorMethod, HeightMethod, Mosaic, NanBorder, Options};
use image::{GrayImage, RgbImage};
use rayon::prelude::*;
use std::path::PathBuf;
use std::sync::Mutex;

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum HeightArg {
    /// Laplace fill (membrane): exact at the boundary, never over- or undershoots.
    Harmonic,
    /// Bi-Laplace fill (thin plate): also continues the boundary slopes.
    Biharmonic,
    /// A LaMa-style ONNX model (--height-model).
    Onnx,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ColorArg {
    /// Multi-scale PatchMatch exemplar completion: copies texture from around the hole.
    Patchmatch,
    /// A LaMa-style ONNX model (--color-model).
    Onnx,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum NanBorderArg {
    /// Refuse to fill a region whose border has pixels without surface (NaN).
    Error,
    /// Leave such pixels out of the boundary (zero-flux) and keep their NaN.
    Ignore,
}

/// A geometry pixel whose fill lies within this of its own measured height (m) keeps the
/// measured one: the fill found the same surface. 2 cm is under the fill's error on flat
/// ground next to a footprint and far under any occluder's height.
pub const KEEP_SURFACE_M: f32 = 0.02;

const EXAMPLES: &str = "\
Examples:
  inpaint --scene scene --masks masks --out inpainted
  inpaint --scene scene --masks masks --out inpainted --height-method biharmonic --guide-height
  inpaint --scene scene --masks masks --out inpainted --truth clean-scene
  inpaint --scene scene --masks masks --out inpainted --max-window-pixels 1048576 --cache-patches 2
  inpaint --scene scene --masks masks --out inpainted \\
          --color-method onnx --color-model big-lama.onnx --height-method onnx --height-model big-lama.onnx

Every masked region (in world space) is filled once, so overlapping patches agree pixel
for pixel; pixels outside a patch's mask are copied bit for bit. The scene is processed
patch by patch: memory follows --max-window-pixels and --cache-patches, not the scene's
area, and the output bytes do not depend on them. A table of metrics goes to
stderr and inpainted/metrics.json (see docs/inpaint.md).";

/// Fill the masked colour and height of a bird's-eye-view scene.
#[derive(Debug, Parser)]
#[command(name = "inpaint", version, after_help = EXAMPLES)]
pub struct Args {
    /// Scene folder written by bev-render (manifest.json, color/, height/).
    #[arg(long, value_name = "DIR")]
    pub scene: PathBuf,
    /// Masks folder written by segment (manifest.json of kind "masks", key "mask").
    #[arg(long, value_name = "DIR")]
    pub masks: PathBuf,
    /// Output folder (replaced whole on success, untouched on failure).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// How colour is filled.
    #[arg(long, value_enum, default_value_t = ColorArg::Patchmatch)]
    pub color_method: ColorArg,
    /// How height is filled.
    #[arg(long, value_enum, default_value_t = HeightArg::Harmonic)]
    pub height_method: HeightArg,
    /// ONNX model for --color-method onnx.
    #[arg(long, value_name = "FILE")]
    pub color_model: Option<PathBuf>,
    /// ONNX model for --height-method onnx.
    #[arg(long, value_name = "FILE")]
    pub height_model: Option<PathBuf>,
    /// Where the ONNX models run: ONNX Runtime's CPU or CUDA execution provider (cuda
    /// needs the onnxruntime-gpu wheel and a GPU; without them it is an error).
    #[arg(long, value_enum, default_value_t = deocclude::onnx::Device::Cpu)]
    pub device: deocclude::onnx::Device,
    /// Guide PatchMatch by the inpainted height, so water fills from water, quay from quay.
    #[arg(long)]
    pub guide_height: bool,
    /// Weight of the height guide: colour levels per metre of height difference.
    #[arg(long, default_value_t = 20.0, value_name = "LEVELS")]
    pub guide_weight: f32,
    /// PatchMatch patch side in pixels (odd, 3-15).
    #[arg(long, default_value_t = 7, value_name = "PX")]
    pub patch_size: usize,
    /// Dominant patch offsets (He & Sun 2012): how many peaks of the offset histogram a
    /// hole's colour may be copied at, so regular structure (slab joints, bay and lane
    /// markings) continues at its period. Used only where those offsets explain the
    /// structure around the hole; 0 is plain PatchMatch everywhere (docs/inpaint.md,
    /// "Regular structure").
    #[arg(long, default_value_t = 60, value_name = "K")]
    pub offsets: usize,
    /// Least height (metres) of a built step: where a masked region's border heights form
    /// two levels this far apart that meet at a sharp wall (a quay, a loading dock, a
    /// building), the hole is cut along the wall and each side filled, height and colour,
    /// from its own surface. Lower steps (curbs) and gradual slopes get one smooth fill.
    /// 0 turns the rule off.
    #[arg(long, default_value_t = step::MIN_STEP_M, value_name = "M")]
    pub step_split: f64,
    /// The shadow relighting's prior (the scene's dominant per-channel log ratio of shadowed
    /// to lit ground, `relight_prior` in the manifest's summary) instead of estimating it
    /// from this scene: the regions of a sharded run share one (docs/scale.md).
    #[arg(long, value_name = "R,G,B", allow_hyphen_values = true)]
    pub relight_prior: Option<String>,
    /// What a height without surface (NaN) next to a masked region means. Real meshes
    /// have holes and ragged edges, so the default fills from the surface that is there.
    #[arg(long, value_enum, default_value_t = NanBorderArg::Ignore)]
    pub nan_border: NanBorderArg,
    /// Clean scene rendered with identical flags: adds RMSE/MAE, PSNR/SSIM and texture ratio.
    #[arg(long, value_name = "DIR")]
    pub truth: Option<PathBuf>,
    /// Work-window budget of the streamed fill: the most global pixels one batch of
    /// masked regions holds as a crop of the mosaic (12 bytes each). The default (2048²)
    /// holds a one-patch 2048² scene in one batch; a region whose context alone is larger
    /// gets a crop of its own (the budget is then exceeded for it).
    #[arg(long, default_value_t = 2048 * 2048, value_name = "PX")]
    pub max_window_pixels: usize,
    /// Most decoded patches (colour + height, 7 bytes per pixel) held at once by the
    /// streamed fill's cache (at least 1); fewer means more re-reading, not other output.
    #[arg(long, default_value_t = 4, value_name = "N")]
    pub cache_patches: usize,
    /// Reference path: build the scene's whole mosaic in memory (~230 bytes per scene
    /// pixel) and fill it, instead of streaming. Same output bytes.
    #[arg(long)]
    pub whole_mosaic: bool,
    #[command(flatten)]
    pub run: deocclude::cli::Run,
}

/// Runs the stage from the command line.
pub fn run() -> Result<()> {
    run_args(&Args::parse()).map(|_| ())
}

/// Runs the stage with `args` on the pool `--jobs` asks for.
pub fn run_args(args: &Args) -> Result<Outcome> {
    let pool = args.run.pool()?;
    pool.install(|| run_with(args))
}

/// One patch's input rasters, read and size-checked.
struct PatchIn {
    rgb: RgbImage,
    height: HeightMap,
    mask: GrayImage,
    /// segment's instance ids, when asked for.
    instances: Option<deocclude::raster::Gray16Image>,
}

/// Reads the colour, height and mask of scene patch `p` (and its instance ids when
/// `instances`), each checked to have the grid's patch size.
fn read_patch(
    scene: &Scene,
    masks: &StageDir,
    p: &manifest::PatchEntry,
    instances: bool,
) -> Result<PatchIn> {
    Ok(PatchIn {
        rgb: scene.read_color(p)?,
        height: scene.read_height(p)?,
        mask: masks.read_gray8(&p.id, keys::MASK)?,
        instances: if instances {
            Some(masks.read_gray16(&p.id, keys::INSTANCES)?)
        } else {
            None
        },
    })
}

/// The owner-rule mosaic of the scene (patches in grid row-major order), and segment's
/// instance ids on the same lattice when the masks folder has them for every patch.
///
/// Built patch by patch: a few patches at a time (one per worker) are read, copy the
/// global pixels they own ([`mosaic::locate`]) and are dropped, so the peak memory is the
/// mosaic (8 bytes per global pixel, 10 with instance ids) plus a few patches, not every
/// patch of the scene at once.
fn build_mosaic(
    scene: &Scene,
    masks: &StageDir,
    quiet: bool,
) -> Result<(Mosaic, Option<Vec<u16>>)> {
    let grid = scene.manifest.grid;
    let n = grid.patch_size as usize;
    let (gw, gh) = grid.global_size();
    let (gw, gh) = (gw as usize, gh as usize);
    let with_instances = masks.all_have(keys::INSTANCES);
    let mut mos = Mosaic {
        w: gw,
        h: gh,
        rgb: vec![[0; 3]; gw * gh],
        height: vec![f32::NAN; gw * gh],
        mask: vec![false; gw * gh],
    };
    let mut ids = with_instances.then(|| vec![0u16; gw * gh]);
    let entries = &scene.manifest.patches;
    let pb = deocclude::progress::bar(entries.len() as u64, "reading", quiet);
    let batch = rayon::current_num_threads().max(1);
    for (b, chunk) in entries.chunks(batch).enumerate() {
        let loaded = chunk
            .par_iter()
            .map(|p| read_patch(scene, masks, p, with_instances))
            .collect::<Result<Vec<_>>>()?;
        for (k, (entry, p)) in chunk.iter().zip(&loaded).enumerate() {
            let i = b * batch + k;
            let (ox, oy) = grid.patch_origin_px(entry.row, entry.col);
            let (ox, oy) = (ox as usize, oy as usize);
            let ids_rows = ids.as_mut().map(|v| v.par_chunks_mut(gw));
            let rows = mos
                .rgb
                .par_chunks_mut(gw)
                .zip(mos.height.par_chunks_mut(gw))
                .zip(mos.mask.par_chunks_mut(gw))
                .enumerate()
                .skip(oy)
                .take(n);
            let copy = |gy: usize,
                        rgb: &mut [[u8; 3]],
                        h: &mut [f32],
                        m: &mut [bool],
                        id: Option<&mut [u16]>| {
                let mut id = id;
                for x in 0..n {
                    let gx = ox + x;
                    let y = gy - oy;
                    if mosaic::locate(&grid, gx as i64, gy as i64) != Some((i, x as u32, y as u32))
                    {
                        continue;
                    }
                    rgb[gx] = p.rgb.get_pixel(x as u32, y as u32).0;
                    h[gx] = p.height.get(x as u32, y as u32);
                    m[gx] = p.mask.get_pixel(x as u32, y as u32).0[0] >= 128;
                    if let (Some(id), Some(inst)) = (id.as_deref_mut(), &p.instances) {
                        id[gx] = inst.get_pixel(x as u32, y as u32).0[0];
                    }
                }
            };
            match ids_rows {
                Some(ir) => rows
                    .zip(ir.skip(oy).take(n))
                    .for_each(|((gy, ((rgb, h), m)), id)| copy(gy, rgb, h, m, Some(id))),
                None => rows.for_each(|(gy, ((rgb, h), m))| copy(gy, rgb, h, m, None)),
            }
            pb.inc(1);
        }
    }
    pb.finish_and_clear();
    Ok((mos, ids))
}

/// What a run did.
pub struct Outcome {
    pub metrics: Vec<metrics::PatchMetrics>,
    pub stats: fill::FillStats,
    /// The streamed fill's counters (`None` with `--whole-mosaic`).
    pub stream: Option<stream::StreamStats>,
}

/// The scene's patches for the streamed fill.
struct SceneSource<'a> {
    scene: &'a Scene,
    masks: &'a StageDir,
    with_instances: bool,
    /// Relit shadow pixels: out of the fill mask, their relit colour the fill's input.
    relit: &'a shadows::Relit,
}

impl stream::Source for SceneSource<'_> {
    fn grid(&self) -> deocclude::grid::Grid {
        self.scene.manifest.grid
    }
    fn masks(&self, i: usize) -> Result<(GrayImage, Option<raster::Gray16Image>)> {
        let id = &self.scene.entry(i)?.id;
        let mut mask = self.masks.read_gray8(id, keys::MASK)?;
        self.relit.unmask(&self.scene.manifest.grid, i, &mut mask);
        let ids = if self.with_instances {
            Some(self.masks.read_gray16(id, keys::INSTANCES)?)
        } else {
            None
        };
        Ok((mask, ids))
    }
    fn layers(&self, i: usize) -> Result<(RgbImage, HeightMap)> {
        let p = self.scene.entry(i)?;
        let mut rgb = self.scene.read_color(p)?;
        self.relit.paste(&self.scene.manifest.grid, i, &mut rgb);
        Ok((rgb, self.scene.read_height(p)?))
    }
}

/// The filled values the write pass pastes into each patch's masked pixels.
enum Fills {
    Mosaic(Mosaic),
    Streamed(stream::Filled),
}

impl Fills {
    fn value(&self, gx: usize, gy: usize) -> ([u8; 3], f32) {
        match self {
            Fills::Mosaic(m) => {
                let g = gy * m.w + gx;
                (m.rgb[g], m.height[g])
            }
            Fills::Streamed(f) => f.value(gx, gy),
        }
    }
}

fn run_with(args: &Args) -> Result<Outcome> {
    let t0 = std::time::Instant::now();
    if args.patch_size.is_multiple_of(2) || !(3..=15).contains(&args.patch_size) {
        bail!(
            "--patch-size must be odd and in 3..15, got {}",
            args.patch_size
        );
    }
    let scene = Scene::open(&args.scene)?;
    let masks = StageDir::open(&args.masks, "masks", &scene)?;
    let grid = scene.manifest.grid;
    // Patches in grid row-major order, as mosaic::locate indexes them.
    let mut ordered = scene.clone();
    ordered.manifest.patches.sort_by_key(|p| (p.row, p.col));
    let load_models = |m: Option<&PathBuf>,
                       flag: &str,
                       needed: bool|
     -> Result<Option<Mutex<onnx_fill::OnnxFiller>>> {
        match (m, needed) {
            (Some(p), true) => Ok(Some(Mutex::new(onnx_fill::OnnxFiller::open(
                p,
                args.device,
            )?))),
            (None, true) => bail!("{flag} is required by the onnx method"),
            (Some(_), false) => bail!("{flag} given but the method is not onnx"),
            (None, false) => Ok(None),
        }
    };
    let color_model = load_models(
        args.color_model.as_ref(),
        "--color-model",
        args.color_method == ColorArg::Onnx,
    )?;
    let height_model = load_models(
        args.height_model.as_ref(),
        "--height-model",
        args.height_method == HeightArg::Onnx,
    )?;
    let truth = match &args.truth {
        Some(dir) => {
            let t = Scene::open(dir).context("--truth")?;
            if t.manifest.grid != grid {
                bail!(
                    "{}: the truth scene's grid differs from the scene's; render it with identical flags",
                    dir.join(manifest::MANIFEST_FILE).display()
                );
            }
            Some(t)
        }
        None => None,
    };
    if args.cache_patches == 0 {
        bail!("--cache-patches must be at least 1");
    }
    let patches = &ordered.manifest.patches;
    let with_instances = masks.all_have(keys::INSTANCES);
    // Shadows first: read (and check) every shadow layer, relight the colour-only pixels.
    let t_relight = std::time::Instant::now();
    let prior = args.relight_prior.as_deref().map(parse_prior).transpose()?;
    let relit = shadows::relight_scene(&ordered, &masks, &relight::Params::default(), prior)?;
    let relight_s = t_relight.elapsed().as_secs_f64();
    let (mut mos, regions) = if args.whole_mosaic {
        let (mut m, r) = build_mosaic(&ordered, &masks, args.run.quiet)?;
        let (gw, _) = grid.global_size();
        for i in 0..ordered.manifest.patches.len() {
            let (ox, oy) = grid.patch_origin_px(i as u32 / grid.cols, i as u32 % grid.cols);
            for (x, y, c) in relit.in_patch(ox, oy, grid.patch_size as u64) {
                let g = (oy as usize + y as usize) * gw as usize + ox as usize + x as usize;
                m.mask[g] = false;
                m.rgb[g] = c;
            }
        }
        (Some(m), r)
    } else {
        (None, None)
    };
    let opts = Options {
        height: match args.height_method {
            HeightArg::Harmonic => HeightMethod::Harmonic,
            HeightArg::Biharmonic => HeightMethod::Biharmonic,
            HeightArg::Onnx => HeightMethod::Onnx,
        },
        color: match args.color_method {
            ColorArg::Patchmatch => ColorMethod::PatchMatch,
            ColorArg::Onnx => ColorMethod::Onnx,
        },
        patchmatch: patchmatch::Params {
            patch: args.patch_size,
            offsets: args.offsets,
            ..Default::default()
        },
        guide_height: args.guide_height.then_some(args.guide_weight),
        nan_border: match args.nan_border {
            NanBorderArg::Error => NanBorder::Error,
            NanBorderArg::Ignore => NanBorder::Ignore,
        },
        step_split: (args.step_split > 0.0).then_some(args.step_split),
        regions: regions.as_deref(),
        height_model: height_model.as_ref(),
        color_model: color_model.as_ref(),
        do_color: true,
        do_height: true,
        progress: Some(deocclude::progress::bar(0, "filling", args.run.quiet)),
        lattice_origin: (
            (grid.x0 / grid.gsd).round() as i64,
            (-grid.y0 / grid.gsd).round() as i64,
        ),
        fill_rect: scene.manifest.core.map(|c| {
            let (gw, gh) = grid.global_size();
            let m = fill::CORE_REACH_M;
            let px = |v: f64, n: u64| (v / grid.gsd).round().clamp(0.0, n as f64) as usize;
            [
                px(c.min_x - m - grid.x0, gw),
                px(grid.y0 - c.max_y - m, gh),
                px(c.max_x + m - grid.x0, gw),
                px(grid.y0 - c.min_y + m, gh),
            ]
        }),
    };
    let (gw, gh) = grid.global_size();
    let locate_err = |e: fill::FillError| {
        let loc = mosaic::locate(&grid, e.gx as i64, e.gy as i64)
            .map(|(i, x, y)| format!("patch {} pixel ({x}, {y})", patches[i].id))
            .unwrap_or_default();
        anyhow::anyhow!("{e} [{loc}]")
    };
    let (fills, stats, sstats) = match mos.take() {
        Some(mut mos) => {
            if !args.run.quiet {
                eprintln!(
                    "inpaint: {} patches, {gw}×{gh} global pixels, {} masked",
                    patches.len(),
                    mos.mask.iter().filter(|&&b| b).count()
                );
            }
            let filled = fill::inpaint_mosaic(&mut mos, &opts);
            if let Some(pb) = &opts.progress {
                pb.finish_and_clear();
            }
            let stats = filled.map_err(locate_err)?;
            (Fills::Mosaic(mos), stats, None)
        }
        None => {
            let src = SceneSource {
                scene: &ordered,
                masks: &masks,
                with_instances,
                relit: &relit,
            };
            let budget = stream::Budget {
                window_px: args.max_window_pixels.max(1),
                cache_patches: args.cache_patches,
            };
            let pb =
                deocclude::progress::bar(patches.len() as u64, "reading masks", args.run.quiet);
            let got = stream::inpaint_streamed(&src, &opts, budget, with_instances, Some(&pb));
            pb.finish_and_clear();
            if let Some(pb) = &opts.progress {
                pb.finish_and_clear();
            }
            let (filled, stats, ss) = got.map_err(|e| match e {
                stream::StreamError::Read(e) => e,
                stream::StreamError::Fill(e) => locate_err(e),
            })?;
            if !args.run.quiet {
                eprintln!(
                    "inpaint: {} patches, {gw}×{gh} global pixels, {} masked; streamed in {} \
                     height and {} colour batches (largest crop {} px, {} over the budget), \
                     {} patch reads, {} cache hits, at most {} patches held",
                    patches.len(),
                    filled.masked(),
                    ss.height_batches,
                    ss.color_batches,
                    ss.largest_crop_px,
                    ss.over_budget,
                    ss.decodes,
                    ss.cache_hits,
                    ss.max_held
                );
            }
            (Fills::Streamed(filled), stats, Some(ss))
        }
    };

    let staging = fsx::StagingDir::new(&args.out)?;
    let pb = deocclude::progress::bar(patches.len() as u64, "writing", args.run.quiet);
    let (lo, hi) = (scene.manifest.height_min, scene.manifest.height_max);
    // Each output patch is its input read again with only the masked pixels replaced
    // by the fill: no patch is held longer than it takes to write it.
    let written: Vec<(StagePatch, metrics::PatchMetrics)> = patches
        .par_iter()
        .map(|entry| -> Result<(StagePatch, metrics::PatchMetrics)> {
            let p = read_patch(&ordered, &masks, entry, false)?;
            let layers = masks.read_mask_layers(&entry.id)?;
            let (ox, oy) = grid.patch_origin_px(entry.row, entry.col);
            let n = grid.patch_size as usize;
            let mut rgb = p.rgb.clone();
            let mut hm = p.height.clone();
            let mut mask = vec![false; n * n];
            for y in 0..n {
                for x in 0..n {
                    if p.mask.get_pixel(x as u32, y as u32).0[0] < 128 {
                        continue;
                    }
                    mask[y * n + x] = true;
                    let (gx, gy) = (ox as usize + x, oy as usize + y);
                    if layers.role(x as u32, y as u32) == deocclude::layers::Role::ColourOnly {
                        // Colour only: relit, or filled where relighting fell back; the
                        // height stays the input's, bit for bit.
                        let c = match relit.get(gx as u64, gy as u64) {
                            Some(c) => c,
                            None => fills.value(gx, gy).0,
                        };
                        rgb.put_pixel(x as u32, y as u32, image::Rgb(c));
                        continue;
                    }
                    let (c, h) = fills.value(gx, gy);
                    rgb.put_pixel(x as u32, y as u32, image::Rgb(c));
                    // Where the fill lands on the pixel's own surface (the ground in a
                    // footprint's dilation rim), the measured height stays, bit for bit:
                    // it is the better estimate of the same surface, and remesh then has
                    // nothing to move there.
                    let h0 = hm.get(x as u32, y as u32);
                    if !(h0.is_finite() && (h - h0).abs() <= KEEP_SURFACE_M) {
                        hm.set(x as u32, y as u32, h);
                    }
                }
            }
            let crel = format!("color/{}.png", entry.id);
            let hrel = format!("height/{}.exr", entry.id);
            raster::write_png(&staging.file(&crel)?, &rgb)?;
            raster::write_exr(&staging.file(&hrel)?, &hm)?;
            let truth_px = match &truth {
                Some(t) => {
                    let te = &t.manifest.patches[t
                        .manifest
                        .patch_index(entry.row, entry.col)
                        .context("truth scene lacks a patch")?];
                    let trgb = raster::read_rgb(&t.path(&te.files.color)?)?;
                    let th = raster::read_exr(&t.path(&te.files.height)?)?;
                    if trgb.dimensions() != (n as u32, n as u32)
                        || (th.width, th.height) != (n as u32, n as u32)
                    {
                        bail!("truth patch {} has a different size", te.id);
                    }
                    Some((trgb, th.data))
                }
                None => None,
            };
            // The images' own buffers, viewed as pixels: no copies per patch in flight.
            let (src, out) = (pixels(&p.rgb), pixels(&rgb));
            let m = metrics::patch_metrics(
                &entry.id,
                &metrics::PatchData {
                    w: n,
                    h: n,
                    src_rgb: src,
                    out_rgb: out,
                    src_h: &p.height.data,
                    out_h: &hm.data,
                    mask: &mask,
                    truth: truth_px.as_ref().map(|(a, b)| (pixels(a), b.as_slice())),
                    lo,
                    hi,
                },
            );
            pb.inc(1);
            Ok((
                StagePatch {
                    id: entry.id.clone(),
                    files: [
                        (keys::COLOR.to_string(), crel),
                        (keys::HEIGHT.to_string(), hrel),
                    ]
                    .into(),
                },
                m,
            ))
        })
        .collect::<Result<Vec<_>>>()?;
    pb.finish_and_clear();
    let (entries, pm): (Vec<_>, Vec<_>) = written.into_iter().unzip();
    let summary = summarize(&pm);
    let metrics_json = serde_json::json!({ "patches": pm, "mean": summary });
    fsx::write_json_atomic(&staging.file("metrics.json")?, &metrics_json)?;
    let mut man = StageManifest::new(
        "inpainted",
        ToolInfo::new("inpaint", env!("CARGO_PKG_VERSION")),
    );
    man.inputs = vec![
        InputRef {
            role: "scene".into(),
            path: args.scene.display().to_string(),
            sha256: scene.manifest_sha256.clone(),
        },
        InputRef {
            role: "masks".into(),
            path: args.masks.display().to_string(),
            sha256: masks.sha256.clone(),
        },
    ];
    man.params = serde_json::json!({
        "color_method": format!("{:?}", args.color_method).to_lowercase(),
        "height_method": format!("{:?}", args.height_method).to_lowercase(),
        "color_model": args.color_model.as_ref().map(|p| p.display().to_string()),
        "height_model": args.height_model.as_ref().map(|p| p.display().to_string()),
        "guide_height": args.guide_height.then_some(args.guide_weight),
        "patch_size": args.patch_size,
        "offsets": args.offsets,
        "nan_border": format!("{:?}", args.nan_border).to_lowercase(),
        "step_split": args.step_split,
    });
    man.patches = entries;
    man.summary = serde_json::json!({
        "components": stats.components,
        "components_outside_core": stats.components_outside_core,
        "filled_pixels": stats.pixels,
        "colour_only_pixels": relit.colour_only,
        "relit_pixels": relit.len(),
        "relight_fallback_pixels": relit.fallback,
        "relight_prior": relit.prior,
        "mean": summary,
    });
    fsx::write_json_atomic(&staging.file(manifest::MANIFEST_FILE)?, &man)?;
    staging.commit()?;
    if !args.run.quiet {
        print_table(&pm, &summary);
        if relit.colour_only > 0 {
            let (mut g, mut pen, mut w) = ([0.0f64; 3], 0.0f64, 0.0f64);
            for (gain, p, px) in &relit.gains {
                for (a, b) in g.iter_mut().zip(gain) {
                    *a += *b as f64 * *px as f64;
                }
                pen += *p as f64 * *px as f64;
                w += *px as f64;
            }
            let w = w.max(1.0);
            eprintln!(
                "inpaint: shadows: {} colour-only px, {} relit ({} surfaces, mean gain {:.2}/{:.2}/{:.2}, \
                 penumbra {:.1} px), {} left to the fill, heights kept; {relight_s:.2} s",
                relit.colour_only,
                relit.len(),
                relit.gains.len(),
                g[0] / w,
                g[1] / w,
                g[2] / w,
                pen / w,
                relit.fallback
            );
        }
    }
    eprintln!(
        "inpaint: {} patches, {} components, {} pixels filled ({}/{}) in {:.1} s -> {}",
        pm.len(),
        stats.components,
        stats.pixels,
        format!("{:?}", args.height_method).to_lowercase(),
        format!("{:?}", args.color_method).to_lowercase(),
        t0.elapsed().as_secs_f64(),
        args.out.display()
    );
    Ok(Outcome {
        metrics: pm,
        stats,
        stream: sstats,
    })
}

fn pixels(img: &RgbImage) -> &[[u8; 3]] {
    img.as_raw().as_chunks::<3>().0
}

/// Means over the patches that have masked pixels (all patches if none has).
pub fn summarize(pm: &[metrics::PatchMetrics]) -> serde_json::Value {
    let sel: Vec<&metrics::PatchMetrics> = {
        let s: Vec<_> = pm.iter().filter(|m| m.masked_pixels > 0).collect();
        if s.is_empty() { pm.iter().collect() } else { s }
    };
    let mean = |f: &dyn Fn(&metrics::PatchMetrics) -> Option<f64>| -> Option<f64> {
        let v: Vec<f64> = sel
            .iter()
            .filter_map(|m| f(m))
            .filter(|x| x.is_finite())
            .collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    };
    serde_json::json!({
        "patches": sel.len(),
        "masked_pixels": pm.iter().map(|m| m.masked_pixels).sum::<usize>(),
        "color_entropy_source": mean(&|m| Some(m.color_entropy_source)),
        "color_entropy": mean(&|m| Some(m.color_entropy)),
        "color_emd": mean(&|m| Some(m.color_emd)),
        "height_entropy_source": mean(&|m| Some(m.height_entropy_source)),
        "height_entropy": mean(&|m| Some(m.height_entropy)),
        "height_emd_m": mean(&|m| Some(m.height_emd_m)),
        "height_rmse_m": mean(&|m| m.truth.as_ref().map(|t| t.height_rmse_m)),
        "height_mae_m": mean(&|m| m.truth.as_ref().map(|t| t.height_mae_m)),
        "color_psnr_db": mean(&|m| m.truth.as_ref().map(|t| t.color_psnr_db)),
        "color_ssim": mean(&|m| m.truth.as_ref().map(|t| t.color_ssim)),
        "texture_ratio": mean(&|m| m.truth.as_ref().map(|t| t.texture_ratio)),
    })
}

fn print_table(pm: &[metrics::PatchMetrics], mean: &serde_json::Value) {
    let with_truth = pm.iter().any(|m| m.truth.is_some());
    let mut head = format!(
        "{:<10} {:>9} {:>12} {:>8} {:>12} {:>9}",
        "patch", "masked", "H color", "EMD col", "H height", "EMD h m"
    );
    if with_truth {
        head += &format!(
            " {:>8} {:>8} {:>8} {:>6} {:>6}",
            "RMSE m", "MAE m", "PSNR", "SSIM", "tex"
        );
    }
    eprintln!("{head}");
    let f = |v: f64| {
        if v.is_finite() {
            format!("{v:.3}")
        } else {
            "-".into()
        }
    };
    for m in pm {
        let mut line = format!(
            "{:<10} {:>9} {:>5.2}→{:<5.2} {:>8.2} {:>5.2}→{:<5.2} {:>9.4}",
            m.id,
            m.masked_pixels,
            m.color_entropy_source,
            m.color_entropy,
            m.color_emd,
            m.height_entropy_source,
            m.height_entropy,
            m.height_emd_m
        );
        if let Some(t) = &m.truth {
            line += &format!(
                " {:>8} {:>8} {:>8} {:>6} {:>6}",
                f(t.height_rmse_m),
                f(t.height_mae_m),
                format!("{:.2}", t.color_psnr_db),
                f(t.color_ssim),
                f(t.texture_ratio)
            );
        }
        eprintln!("{line}");
    }
    let g = |k: &str| mean[k].as_f64().unwrap_or(f64::NAN);
    let mut line = format!(
        "{:<10} {:>9} {:>5.2}→{:<5.2} {:>8.2} {:>5.2}→{:<5.2} {:>9.4}",
        "mean",
        mean["masked_pixels"].as_u64().unwrap_or(0),
        g("color_entropy_source"),
        g("color_entropy"),
        g("color_emd"),
        g("height_entropy_source"),
        g("height_entropy"),
        g("height_emd_m")
    );
    if with_truth {
        line += &format!(
            " {:>8} {:>8} {:>8.2} {:>6} {:>6}",
            f(g("height_rmse_m")),
            f(g("height_mae_m")),
            g("color_psnr_db"),
            f(g("color_ssim")),
            f(g("texture_ratio"))
        );
    }
    eprintln!("{line}");
}

/// Parses `--relight-prior R,G,B`: three finite log ratios.
fn parse_prior(s: &str) -> Result<[f32; 3]> {
    let v: Vec<f32> = s
        .split(',')
        .map(|t| t.trim().parse::<f32>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| anyhow::anyhow!("--relight-prior {s:?}: expected three numbers R,G,B"))?;
    match v[..] {
        [r, g, b] if v.iter().all(|x| x.is_finite()) => Ok([r, g, b]),
        _ => bail!("--relight-prior {s:?}: expected three finite numbers R,G,B"),
    }
}
