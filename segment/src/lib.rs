//! `segment`: occluder masks for every patch of a scene (paper, Section IV-B).
//!
//! Pipeline: a backend finds occluders per patch ([`backend::Backend`]: [`height`],
//! [`yolo`] (onnx), [`external`]); every detection is grown to the ground and extended
//! over its cast shadow ([`refine`]), dilated, and the detections of overlapping patches
//! are merged in world space ([`merge`]) before the masks are written ([`output`]). All
//! files go through a staging folder, so a failed run leaves nothing behind.

pub mod backend;
pub mod external;
pub mod footprint;
pub mod ground;
pub mod height;
pub mod merge;
pub mod morph;
pub mod obb;
pub mod objects;
pub mod output;
pub mod refine;
pub mod region;
pub mod sun;
pub mod yolo;

use backend::{Backend, Detection, PatchInput};
use clap::{Parser, ValueEnum};
use deocclude::manifest::{PatchEntry, Scene};
use deocclude::raster::HeightMap;
use deocclude::{Error, Result};
use image::RgbImage;
use merge::Refined;
use rayon::prelude::*;
use refine::{ShadowCtx, ShadowParams, Sun};
use region::Region;
use std::path::{Path, PathBuf};

/// Which detector finds the occluders.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum BackendKind {
    /// Model-free: anything raised and compact above a ground estimate (default).
    Height,
    /// A YOLOv8/YOLO11 instance-segmentation or oriented-box (`*-obb`, DOTA) model
    /// (ONNX, Ultralytics export).
    Onnx,
    /// Masks another tool wrote (`--masks-in`), validated and refined.
    External,
}

const AFTER_HELP: &str = "\
Examples:
  segment --scene out/scene --out out/masks
  segment --scene out/scene --out out/masks --min-height 0.8 --max-area 600 --dilate 0.25m
  segment --scene out/scene --out out/masks --backend onnx --model yolo11x-seg-dota.onnx \\
          --classes 'small vehicle,large vehicle,ship' --min-score 0.3
  segment --scene out/scene --out out/masks --backend external --masks-in my-masks/ --no-shadow

The ONNX Runtime library is read from $ORT_DYLIB_PATH, else from
.ort/onnxruntime/capi/libonnxruntime.so.* in the current folder or above
(pip install --no-deps --target .ort onnxruntime==1.31.1).";

/// Occluder masks for every patch of a bev-render scene: detect (geometry, a YOLO-seg
/// model or external masks), grow each mask to the ground, extend it over its cast shadow,
/// dilate, and merge overlapping patches in world space.
#[derive(Debug, Clone, Parser, serde::Serialize)]
#[command(name = "segment", version, after_help = AFTER_HELP)]
pub struct Args {
    /// Scene folder written by bev-render (holds manifest.json).
    #[arg(long)]
    pub scene: PathBuf,
    /// Output folder for the masks (replaced as a whole on success).
    #[arg(long)]
    pub out: PathBuf,
    /// Detector.
    #[arg(long, value_enum, default_value_t = BackendKind::Height)]
    pub backend: BackendKind,
    /// ONNX model file (backend onnx).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Where the ONNX model runs: ONNX Runtime's CPU or CUDA execution provider (cuda
    /// needs the onnxruntime-gpu wheel and a GPU; without them it is an error).
    #[arg(long, value_enum, default_value_t = deocclude::onnx::Device::Cpu)]
    pub device: deocclude::onnx::Device,
    /// Folder of external masks (backend external): a masks stage folder or <id>.png files.
    #[arg(long)]
    pub masks_in: Option<PathBuf>,
    /// Comma-separated class names (or ids) to keep (backend onnx); default all.
    #[arg(long, value_delimiter = ',')]
    pub classes: Option<Vec<String>>,
    /// Lowest class score kept (backend onnx).
    #[arg(long, default_value_t = 0.25)]
    pub min_score: f32,
    /// IoU at which NMS suppresses a box of the same class (backend onnx).
    #[arg(long, default_value_t = 0.5)]
    pub iou: f32,
    /// Inference window side in patch pixels (backend onnx); default the model input size.
    #[arg(long)]
    pub window: Option<u32>,
    /// Overlap between inference windows, fraction (backend onnx).
    #[arg(long, default_value_t = 0.25)]
    pub window_overlap: f64,
    /// Square dilation kernel side: metres (`0.3m`, the paper's 5×5 px at 6 cm) or
    /// pixels (`5px`, or a bare `5`); 0 switches it off.
    #[arg(long, default_value = "0.3m")]
    pub dilate: String,
    /// Largest window of the ground filter, metres: wider than the largest occluder's
    /// narrow side.
    #[arg(long, default_value_t = 50.0)]
    pub ground_window: f64,
    /// Steepest terrain the ground filter follows (rise over run per window step).
    #[arg(long, default_value_t = 0.3)]
    pub ground_slope: f64,
    /// Classes removed besides vehicle, container, vessel (backend height), e.g.
    /// `--remove trees` or `--remove tree,building`.
    #[arg(long, value_delimiter = ',')]
    pub remove: Vec<String>,
    /// Classes kept although removed by default (backend height), e.g. `--keep vessel`.
    #[arg(long, value_delimiter = ',')]
    pub keep: Vec<String>,
    /// Height above the ground estimate that counts as raised, metres (backend height).
    #[arg(long, default_value_t = 0.5)]
    pub min_height: f64,
    /// Smallest object footprint, square metres (backend height).
    #[arg(long, default_value_t = 1.0)]
    pub min_area: f64,
    /// Largest footprint removed, square metres (backend height).
    #[arg(long, default_value_t = 3000.0)]
    pub max_area: f64,
    /// Objects whose mean excess green (2G−R−B)/(R+G+B) exceeds this are trees
    /// (backend height), e.g. 0.05.
    #[arg(long)]
    pub max_green: Option<f64>,
    /// Grow each mask at most this far (metres) until its border lies on the ground.
    #[arg(long, default_value_t = 1.0)]
    pub grow_max: f64,
    /// Height above the ground estimate that still counts as ground while growing, metres.
    #[arg(long, default_value_t = 0.05)]
    pub grow_tol: f64,
    /// Switch off growing masks to the ground.
    #[arg(long)]
    pub no_grow: bool,
    /// Switch off the shadow extension.
    #[arg(long)]
    pub no_shadow: bool,
    /// Sun position `AZ,EL` in degrees (azimuth clockwise from north); default estimated
    /// from the shadows of all detections.
    #[arg(long)]
    pub sun: Option<String>,
    /// A pixel is shadow if darker than this fraction of the ground around the object.
    #[arg(long, default_value_t = 0.7)]
    pub shadow_dark: f32,
    /// Longest shadow searched, metres.
    #[arg(long, default_value_t = 40.0)]
    pub shadow_max: f64,
    #[command(flatten)]
    #[serde(flatten)]
    pub run: deocclude::cli::Run,
}

/// What a run did, for the summary line and the manifest.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Summary {
    pub patches: usize,
    /// Detections of all patches before merging.
    pub detections: usize,
    /// Objects after merging.
    pub objects: usize,
    pub objects_with_shadow: usize,
    pub sun: Option<Sun>,
    /// `given`, `estimated` or `none`.
    pub sun_source: String,
    /// Removed objects by class.
    pub classes: std::collections::BTreeMap<String, usize>,
    /// Kept objects by class (listed in the detections, never masked).
    pub kept: std::collections::BTreeMap<String, usize>,
    /// Masked fraction of the scene (owner pixels).
    pub masked_fraction: f64,
}

/// Parses a length given in metres (`0.25m`) or pixels (`5px`, or a bare number) into
/// pixels at `gsd`.
pub fn length_px(flag: &str, spec: &str, gsd: f64) -> Result<f64> {
    let s = spec.trim();
    let bad = || {
        Error::invalid(format!(
            "{flag} {spec:?}: expected metres (0.25m) or pixels (5px)"
        ))
    };
    let (num, metres) = if let Some(m) = s.strip_suffix("px") {
        (m, false)
    } else if let Some(m) = s.strip_suffix('m') {
        (m, true)
    } else {
        (s, false)
    };
    let v: f64 = num.trim().parse().map_err(|_| bad())?;
    if !(v.is_finite() && v >= 0.0) {
        return Err(bad());
    }
    Ok(if metres { v / gsd } else { v })
}

/// Parses `--dilate`: a kernel side in metres (`0.3m`) or pixels (`5px`, `5`); returns
/// the radius in pixels.
pub fn dilate_radius(spec: &str, gsd: f64) -> Result<u32> {
    // 0.15 m at 0.1 m/px is 1.4999…: a metre length on a pixel grid is rounded as the
    // decimal it was written as, not one ulp below it.
    let side = (length_px("--dilate", spec, gsd)? + 1e-9).round() as u64;
    if side > 1001 {
        return Err(Error::invalid(format!(
            "--dilate {spec:?}: kernel of {side} px is absurd"
        )));
    }
    // An even side has no centre: round up to the next odd one.
    Ok((side.max(1) as u32) / 2)
}

/// The classes removed: vehicle, container, vessel, plus `--remove`, minus `--keep`.
pub fn removed_classes(a: &Args) -> Result<Vec<objects::Class>> {
    let parse = |list: &[String], flag: &str| -> Result<Vec<objects::Class>> {
        list.iter()
            .filter(|s| !s.trim().is_empty())
            .map(|s| {
                objects::Class::parse(s).ok_or_else(|| {
                    Error::invalid(format!(
                        "{flag} {s:?}: not a class (vehicle, container, vessel, building, tree, terrain)"
                    ))
                })
            })
            .collect()
    };
    let add = parse(&a.remove, "--remove")?;
    let keep = parse(&a.keep, "--keep")?;
    Ok(objects::Class::ALL
        .into_iter()
        .filter(|c| (c.removed_by_default() || add.contains(c)) && !keep.contains(c))
        .collect())
}

/// Checked, resolved parameters of a run.
#[derive(Debug, Clone)]
pub struct Params {
    pub ground: ground::PmfParams,
    pub dilate_radius: u32,
    pub grow_px: u32,
    pub grow_tol: f32,
    pub shadow: Option<ShadowParams>,
    pub sun: Option<Sun>,
}

impl Params {
    pub fn new(a: &Args, gsd: f64) -> Result<Self> {
        let pos = |v: f64, name: &str| -> Result<()> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::invalid(format!(
                    "{name} must be a positive number, got {v}"
                )))
            }
        };
        pos(a.ground_window, "--ground-window")?;
        pos(a.ground_slope, "--ground-slope")?;
        removed_classes(a)?;
        pos(a.min_height, "--min-height")?;
        pos(a.max_area, "--max-area")?;
        pos(a.shadow_max, "--shadow-max")?;
        if !(a.min_area >= 0.0 && a.min_area <= a.max_area) {
            return Err(Error::invalid("--min-area must be in [0, --max-area]"));
        }
        if !(a.grow_max >= 0.0 && a.grow_tol >= 0.0) {
            return Err(Error::invalid("--grow-max and --grow-tol must be ≥ 0"));
        }
        if !(a.min_score >= 0.0 && a.min_score < 1.0 && a.iou > 0.0 && a.iou <= 1.0) {
            return Err(Error::invalid(
                "--min-score must be in [0, 1) and --iou in (0, 1]",
            ));
        }
        if !(0.0..0.95).contains(&a.window_overlap) {
            return Err(Error::invalid("--window-overlap must be in [0, 0.95)"));
        }
        if !(a.shadow_dark > 0.0 && a.shadow_dark < 1.0) {
            return Err(Error::invalid("--shadow-dark must be in (0, 1)"));
        }
        let sun = a
            .sun
            .as_deref()
            .map(Sun::parse)
            .transpose()
            .map_err(Error::invalid)?;
        Ok(Params {
            ground: ground::PmfParams {
                max_window_m: a.ground_window,
                slope: a.ground_slope,
                ..Default::default()
            },
            dilate_radius: dilate_radius(&a.dilate, gsd)?,
            grow_px: if a.no_grow {
                0
            } else {
                (a.grow_max / gsd).round() as u32
            },
            grow_tol: a.grow_tol as f32,
            shadow: (!a.no_shadow).then_some(ShadowParams {
                dark: a.shadow_dark,
                min_elevation_deg: 15.0,
                max_length_m: a.shadow_max,
                tol: a.grow_tol.max(0.1) as f32,
            }),
            sun,
        })
    }
}

/// The rasters of one patch and its ground estimate.
struct Loaded {
    color: RgbImage,
    height: HeightMap,
    ground: HeightMap,
}

fn load(scene: &Scene, p: &PatchEntry, gp: &ground::PmfParams) -> Result<Loaded> {
    let color = scene.read_color(p)?;
    let height = scene.read_height(p)?;
    let (ground, _) = ground::pmf_ground(&height, scene.manifest.grid.gsd, gp);
    Ok(Loaded {
        color,
        height,
        ground,
    })
}

/// Per patch after pass 1: grown detections, sun samples (when the sun is estimated),
/// shadows (when the sun was given).
type FirstPass = (Vec<Grown>, Option<sun::SunSamples>, Option<Vec<Region>>);

/// One detection after grow-to-ground, with its height.
#[derive(Debug, Clone)]
struct Grown {
    det: Detection,
    footprint: Region,
    height_m: f32,
    features: Option<objects::Features>,
    /// False: a kept object (building, tree, terrain): never grown, shadowed or masked.
    remove: bool,
}

/// The pixels of the kept objects of a patch: no mask grows, dilates or casts into them.
fn kept_mask(grown: &[Grown], w: u32, h: u32) -> Vec<bool> {
    let mut m = vec![false; w as usize * h as usize];
    for g in grown.iter().filter(|g| !g.remove) {
        for (x, y) in g.footprint.pixels() {
            m[y as usize * w as usize + x as usize] = true;
        }
    }
    m
}

fn objects_mask(grown: &[Grown], w: u32, h: u32) -> Vec<bool> {
    let mut m = vec![false; w as usize * h as usize];
    for g in grown {
        for (x, y) in g.footprint.pixels() {
            m[y as usize * w as usize + x as usize] = true;
        }
    }
    m
}

fn shadows_for(l: &Loaded, grown: &[Grown], sun: &Sun, sp: &ShadowParams, gsd: f64) -> Vec<Region> {
    let lum = refine::luminance(&l.color);
    let objects = objects_mask(grown, l.height.width, l.height.height);
    let ctx = ShadowCtx {
        lum: &lum,
        height: &l.height,
        ground: &l.ground,
        objects: &objects,
        gsd,
    };
    grown
        .iter()
        .map(|g| {
            if g.remove {
                refine::extend_shadow(&g.footprint, &g.det.region, g.height_m, sun, &ctx, sp)
            } else {
                Region::empty()
            }
        })
        .collect()
}

/// Runs the whole stage on an opened scene and writes `out`; returns the summary.
pub fn segment_scene(
    scene: &Scene,
    args: &Args,
    backend: &dyn Backend,
    quiet: bool,
) -> Result<Summary> {
    let grid = scene.manifest.grid;
    let gsd = grid.gsd;
    let params = Params::new(args, gsd)?;
    let n = scene.manifest.patches.len();
    let passes = if params.shadow.is_some() && params.sun.is_none() {
        3
    } else {
        2
    };
    let pb = deocclude::progress::bar((n * passes) as u64, "patches", quiet);
    // Pass 1: detect and grow; collect shadow evidence when the sun must be estimated.
    let estimate = params.shadow.is_some() && params.sun.is_none();
    let first: Vec<FirstPass> = scene
        .manifest
        .patches
        .par_iter()
        .enumerate()
        .map(|(i, p)| -> Result<_> {
            let l = load(scene, p, &params.ground)?;
            let input = PatchInput {
                id: &p.id,
                index: i,
                gsd,
                color: &l.color,
                height: &l.height,
                ground: &l.ground,
            };
            let found = backend.find(&input)?;
            let (pw, ph) = (l.height.width, l.height.height);
            let mut kept = vec![false; pw as usize * ph as usize];
            for f in found.iter().filter(|f| !f.remove) {
                for (x, y) in f.det.region.pixels() {
                    kept[y as usize * pw as usize + x as usize] = true;
                }
            }
            let grown: Vec<Grown> = found
                .into_iter()
                .map(|f| {
                    let footprint = if f.remove {
                        refine::grow_to_ground(
                            &f.det.region,
                            &l.height,
                            &l.ground,
                            params.grow_tol,
                            params.grow_px,
                            Some(&kept),
                        )
                    } else {
                        f.det.region.clone()
                    };
                    let height_m = refine::object_height(&footprint, &l.height, &l.ground);
                    Grown {
                        det: f.det,
                        footprint,
                        height_m,
                        features: f.features,
                        remove: f.remove,
                    }
                })
                .collect();
            let mut shadows = None;
            let mut samples = None;
            if let Some(sp) = &params.shadow {
                if estimate {
                    let lum = refine::luminance(&l.color);
                    let objects = objects_mask(&grown, l.height.width, l.height.height);
                    let ctx = ShadowCtx {
                        lum: &lum,
                        height: &l.height,
                        ground: &l.ground,
                        objects: &objects,
                        gsd,
                    };
                    let removed: Vec<(&Region, f32)> = grown
                        .iter()
                        .filter(|g| g.remove)
                        .map(|g| (&g.footprint, g.height_m))
                        .collect();
                    samples = Some(sun::samples(&removed, &ctx, sp));
                } else if let Some(sun) = &params.sun {
                    shadows = Some(shadows_for(&l, &grown, sun, sp, gsd));
                }
            }
            pb.inc(1);
            Ok((grown, samples, shadows))
        })
        .collect::<Result<_>>()?;
    let (sun, sun_source) = match (&params.shadow, params.sun) {
        (None, _) => (None, "none"),
        (Some(_), Some(s)) => (Some(s), "given"),
        (Some(sp), None) => {
            let samples: Vec<&sun::SunSamples> =
                first.iter().filter_map(|f| f.1.as_ref()).collect();
            match sun::estimate(&samples, sp) {
                Some(s) => (Some(s), "estimated"),
                None => (None, "none"),
            }
        }
    };
    // Pass 2 (estimated sun only): extend shadows now that the sun is known.
    let shadows: Vec<Vec<Region>> =
        if estimate && let (Some(sun), Some(sp)) = (&sun, &params.shadow) {
            scene
                .manifest
                .patches
                .par_iter()
                .zip(first.par_iter())
                .map(|(p, f)| -> Result<Vec<Region>> {
                    let r = if f.0.is_empty() {
                        vec![]
                    } else {
                        let l = load(scene, p, &params.ground)?;
                        shadows_for(&l, &f.0, sun, sp, gsd)
                    };
                    pb.inc(1);
                    Ok(r)
                })
                .collect::<Result<_>>()?
        } else {
            if estimate {
                pb.inc(n as u64);
            }
            first
                .iter()
                .map(|f| {
                    f.2.clone()
                        .unwrap_or_else(|| vec![Region::empty(); f.0.len()])
                })
                .collect()
        };
    let size = grid.patch_size;
    let refined: Vec<Vec<Refined>> = first
        .iter()
        .zip(&shadows)
        .map(|(f, sh)| {
            let kept =
                f.0.iter()
                    .any(|g| !g.remove)
                    .then(|| kept_mask(&f.0, size, size));
            f.0.iter()
                .zip(sh)
                .map(|(g, s)| {
                    let shadow = Region::from_fn(s.x0, s.y0, s.w, s.h, |x, y| {
                        s.contains(x, y) && !g.det.region.contains(x, y)
                    })
                    .trimmed();
                    // Dilation never reaches into a kept object.
                    let outside_kept = |d: Region| match &kept {
                        Some(k) => Region::from_fn(d.x0, d.y0, d.w, d.h, |x, y| {
                            d.contains(x, y) && !k[y as usize * size as usize + x as usize]
                        })
                        .trimmed(),
                        None => d.trimmed(),
                    };
                    let dilate = |r: &Region| {
                        outside_kept(r.dilate_square(params.dilate_radius, size, size))
                    };
                    let (mask, footprint, shadow) = if g.remove {
                        // The shadow layer reaches one pixel past the detected shadow (its
                        // penumbra edge: relit, or left as it is where already lit); the
                        // rest of the dilation rim is geometry. A whole rim as geometry
                        // crossed the dock walls beside the trucks and inpaint's step
                        // analysis lost them (quality port at 10 cm, a one-pixel rim:
                        // vehicle height RMSE 0.055 -> 0.016 m); a whole rim as
                        // colour-only at 5 cm (three pixels) left dark streaks along the
                        // shadows' edges (pipeline port: occluder texture ratio 0.688).
                        (
                            dilate(&g.footprint.union(&shadow)),
                            dilate(&g.footprint),
                            outside_kept(shadow.dilate_square(
                                params.dilate_radius.min(1),
                                size,
                                size,
                            )),
                        )
                    } else {
                        (g.footprint.clone(), g.footprint.clone(), shadow)
                    };
                    Refined {
                        class: g.det.class.clone(),
                        score: g.det.score,
                        mask,
                        shadow,
                        footprint,
                        height_m: g.height_m,
                        features: g.features,
                        remove: g.remove,
                    }
                })
                .collect()
        })
        .collect();
    let detections = refined.iter().map(|v| v.len()).sum();
    let objects = merge::merge(&grid, &refined);
    let mut classes = std::collections::BTreeMap::new();
    let mut kept = std::collections::BTreeMap::new();
    for o in &objects {
        let m = if o.remove { &mut classes } else { &mut kept };
        *m.entry(o.class.clone()).or_insert(0usize) += 1;
    }
    let summary = Summary {
        patches: n,
        detections,
        objects: objects.iter().filter(|o| o.remove).count(),
        objects_with_shadow: objects.iter().filter(|o| !o.shadow.is_empty()).count(),
        sun,
        sun_source: sun_source.into(),
        classes,
        kept,
        masked_fraction: 0.0,
    };
    output::write(scene, args, &objects, summary, &pb)
}

/// Builds the backend the arguments ask for.
pub fn make_backend(args: &Args, scene: &Scene) -> Result<Box<dyn Backend>> {
    Ok(match args.backend {
        BackendKind::Height => Box::new(height::HeightBackend {
            min_height: args.min_height,
            min_area: args.min_area,
            max_area: args.max_area,
            max_green: args.max_green,
            remove: removed_classes(args)?,
        }),
        BackendKind::Onnx => {
            let model = args
                .model
                .as_deref()
                .ok_or_else(|| Error::invalid("--backend onnx needs --model FILE"))?;
            let mut b = yolo::OnnxBackend::open(
                model,
                args.classes.as_deref(),
                args.min_score,
                args.iou,
                args.window,
                args.window_overlap,
                deocclude::onnx::SessionOptions {
                    intra_threads: args.run.jobs.unwrap_or(0),
                    device: args.device,
                },
            )?;
            b.min_height = args.min_height;
            Box::new(b)
        }
        BackendKind::External => {
            let dir = args
                .masks_in
                .as_deref()
                .ok_or_else(|| Error::invalid("--backend external needs --masks-in DIR"))?;
            Box::new(external::ExternalBackend::open(dir, &scene.manifest)?)
        }
    })
}

/// Runs the stage with parsed arguments.
pub fn run_args(args: &Args) -> anyhow::Result<Summary> {
    let scene = Scene::open(&args.scene)?;
    Params::new(args, scene.manifest.grid.gsd)?;
    if args.window == Some(0) {
        anyhow::bail!("--window must be at least 1 pixel");
    }
    let pool = args.run.pool()?;
    pool.install(|| -> anyhow::Result<Summary> {
        let backend = make_backend(args, &scene)?;
        Ok(segment_scene(
            &scene,
            args,
            backend.as_ref(),
            args.run.quiet,
        )?)
    })
}

/// Entry point of the binary.
pub fn run() -> anyhow::Result<()> {
    let args = Args::parse();
    let s = run_args(&args)?;
    if !args.run.quiet {
        let sun = match &s.sun {
            Some(x) => format!(
                "sun az {:.1}° el {:.1}° ({})",
                x.azimuth_deg, x.elevation_deg, s.sun_source
            ),
            None => "no shadow extension".into(),
        };
        eprintln!(
            "segment: {} patches, {} detections → {} objects ({} with shadow), {:.2} % masked, {sun}; wrote {}",
            s.patches,
            s.detections,
            s.objects,
            s.objects_with_shadow,
            s.masked_fraction * 100.0,
            args.out.display()
        );
    }
    Ok(())
}

/// Absolute-or-relative path as given, for manifests.
pub(crate) fn display_path(p: &Path) -> String {
    p.to_string_lossy().into_owned()
}
