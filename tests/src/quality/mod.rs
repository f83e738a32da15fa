//! Per-class quality of a finished run against the generator's truth, in one place for
//! `report`, the tests and `docs/quality.md`: `evaluate(run)` reads the run folder and
//! returns [`Quality`] (also written as `RUN/quality.json`).
//!
//! Definitions (`shared/notes/quality-metrics.md`), all on the north-up truth grid:
//! - regions: the footprints of each class (vehicle = cars and trucks, container, vessel)
//!   from the generator's object polygons (pixel centre inside), all footprints together
//!   (`occluders`), and the shadow-only pixels (`shadows`: truth shadow alpha ≥ 0.5,
//!   outside every footprint dilated 3×3, and showing the clean ground in the input: its
//!   height within [`GROUND_SEEN_M`] of the clean one);
//! - height RMSE (m) inside the region, a missing height counting as a 10 m error;
//! - colour PSNR (dB, RGB, peak 255) against the clean render;
//! - texture ratio: mean Sobel magnitude of the luma (0.299 R + 0.587 G + 0.114 B) inside
//!   the region eroded by 2 px, result over truth (1 = as much texture; a flat fill 0);
//! - edge F1: OpenCV Canny ([`canny`]) of result and truth, both restricted to the region
//!   eroded by 3 px; precision = result edges within 2 px of a truth edge, recall = truth
//!   edges within 2 px of a result edge;
//! - per vessel ([`vessel`]): the wrong-surface fraction and the quay-edge error;
//! - shadow-only pixels: the fraction whose height differs from the input by one bit or
//!   more, and by more than [`HEIGHT_CHANGED_TOL_M`].
//!
//! Results scored: `before` (the input scene), `ours` (`inpainted/`), `final_mesh` (the
//! baked mesh rendered again, `after/`), `telea` (`telea/`, OpenCV's Telea colour with
//! harmonic heights, from `examples/opencv_inpaint.py`).

pub mod canny;
pub mod load;
pub mod morph;
pub mod table;
pub mod vessel;

use crate::port::Class;
use deocclude::manifest::Scene;
use deocclude::{Error, Result};
use load::{Frame, Surface};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// File name of the figures in the run folder.
pub const QUALITY_FILE: &str = "quality.json";
/// The results scored, in table order (those present in the run).
pub const METHODS: [&str; 4] = ["before", "ours", "final_mesh", "telea"];
/// Region names in table order.
pub const REGIONS: [&str; 5] = ["occluders", "shadows", "vehicle", "container", "vessel"];
/// Height error counted for a pixel without a surface.
const MISSING_HEIGHT_M: f64 = 10.0;

/// The figures of one result inside one region; `None` where they do not apply.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Figures {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub height_rmse_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub height_max_m: Option<f64>,
    pub color_psnr_db: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub texture_ratio: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub edge_f1: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub edge_precision: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub edge_recall: Option<f64>,
    /// Vessels: hull pixels coloured nearer the other surface's mean than their own's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wrong_surface_frac: Option<f64>,
    /// Vessels: mean and largest distance (px) from the hidden quay edge to the result's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub quay_edge_mean_px: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub quay_edge_max_px: Option<f64>,
    /// Vessels: largest distance (px) from a result's edge pixel under a hull to the truth's
    /// (a tongue or staircase the other direction misses).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub quay_edge_spurious_max_px: Option<f64>,
    /// Shadow-only pixels: fraction whose height is not bit-identical to the input's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub heights_changed_frac: Option<f64>,
    /// Shadow-only pixels: fraction whose height moved by more than
    /// [`HEIGHT_CHANGED_TOL_M`] (the final mesh is a new triangulation: a triangle with a
    /// moved corner re-interpolates a kept pixel by micrometres).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heights_moved_frac: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub height_change_max_m: Option<f64>,
}

/// One region: its size and every result's figures.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Region {
    pub pixels: u64,
    pub instances: usize,
    /// Pixels of truth edges inside the region eroded by 3 px (what edge F1 recalls).
    pub truth_edge_pixels: u64,
    /// Vessels: truth quay-edge pixels hidden under the hulls.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hidden_quay_edge_px: Option<u64>,
    pub results: BTreeMap<String, Figures>,
}

/// One object's own figures (for the worst-instance crops).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Instance {
    pub id: u16,
    pub class: Class,
    pub pixels: u64,
    /// `[c0, r0, c1, r1]` global pixels, inclusive.
    pub bbox_px: [usize; 4],
    /// Vessels: truth quay-edge pixels hidden under this hull.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hidden_quay_edge_px: Option<u64>,
    pub results: BTreeMap<String, Figures>,
}

/// The segmentation against the truth masks.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MaskScores {
    /// IoU of the removal mask less its shadow extension with the truth footprints.
    pub occluder_iou: f64,
    pub occluder_precision: f64,
    pub occluder_recall: f64,
    /// IoU of the shadow extension with the truth shadow (alpha ≥ 0.5), when written.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shadow_iou: Option<f64>,
    /// Per class, the fraction of its footprint pixels the removal mask covers.
    pub class_recall: BTreeMap<String, f64>,
}

/// Everything [`evaluate`] measures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Quality {
    pub gsd_m: f64,
    /// The results present, in table order.
    pub methods: Vec<String>,
    pub regions: BTreeMap<String, Region>,
    pub masks: Option<MaskScores>,
    pub instances: Vec<Instance>,
    /// Per class, the id of its worst instance: the largest height RMSE of ours when any
    /// exceeds 5 cm, else the lowest colour PSNR of ours.
    pub worst: BTreeMap<String, u16>,
}

impl Quality {
    /// `regions[region].results[method]`.
    pub fn get(&self, region: &str, method: &str) -> Option<&Figures> {
        self.regions.get(region)?.results.get(method)
    }
}

/// One result with its edges, for scoring.
pub(crate) struct Scored<'a> {
    pub name: &'static str,
    pub surface: &'a Surface,
    pub edges: Vec<u8>,
    pub luma_grad: Vec<f32>,
}

/// The shared inputs of every region's figures.
pub(crate) struct Ctx<'a> {
    pub frame: Frame,
    pub gsd: f64,
    pub truth: &'a Surface,
    pub truth_edges: Vec<u8>,
    pub truth_grad: Vec<f32>,
    pub before: &'a Surface,
}

/// Reads the run folder (`scene/`, `truth/`, `truth-masks/`, `inpainted/`, and `masks/`,
/// `after/`, `telea/` when present) and measures it.
pub fn evaluate(run: &Path) -> Result<Quality> {
    let scene = Scene::open(&run.join("scene"))?;
    let frame = Frame::of(&scene);
    let open_like = |name: &str| -> Result<Option<Scene>> {
        let d = run.join(name);
        if !d.join("manifest.json").is_file() {
            return Ok(None);
        }
        let s = Scene::open(&d)?;
        if s.manifest.grid != scene.manifest.grid {
            return Err(Error::format(
                d.join("manifest.json"),
                "its grid differs from the scene's",
            ));
        }
        Ok(Some(s))
    };
    let truth_scene = open_like("truth")?
        .ok_or_else(|| Error::invalid(format!("{}: no truth/ scene", run.display())))?;
    let truth = load::scene_surface(&frame, &truth_scene)?;
    let tm = load::truth_masks(&frame, &scene, &run.join("truth-masks"))?;
    let before = load::scene_surface(&frame, &scene)?;
    let mut results: Vec<(&'static str, Surface)> = vec![];
    if run.join("inpainted/manifest.json").is_file() {
        results.push((
            "ours",
            load::inpainted_surface(&frame, &scene, &run.join("inpainted"))?,
        ));
    }
    if let Some(a) = open_like("after")? {
        results.push(("final_mesh", load::scene_surface(&frame, &a)?));
    }
    if run.join("telea/manifest.json").is_file() {
        results.push((
            "telea",
            load::inpainted_surface(&frame, &scene, &run.join("telea"))?,
        ));
    }
    let predicted = if run.join("masks/manifest.json").is_file() {
        Some(load::predicted_masks(&frame, &scene, &run.join("masks"))?)
    } else {
        None
    };
    Ok(measure(
        frame,
        scene.manifest.grid.gsd,
        &truth,
        &before,
        &results,
        &tm,
        predicted.as_ref(),
    ))
}

/// [`evaluate`], then writes `RUN/quality.json`.
pub fn evaluate_and_write(run: &Path) -> Result<Quality> {
    let q = evaluate(run)?;
    deocclude::fsx::write_json_atomic(&run.join(QUALITY_FILE), &q)?;
    Ok(q)
}

fn luma(p: [u8; 3]) -> f32 {
    0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32
}

/// Sobel magnitude of the luma, 0 on the image border.
fn luma_gradient(frame: &Frame, color: &[[u8; 3]]) -> Vec<f32> {
    let (w, h) = (frame.w, frame.h);
    let l: Vec<f32> = color.iter().map(|&p| luma(p)).collect();
    let mut g = vec![0f32; w * h];
    for y in 1..h.saturating_sub(1) {
        for x in 1..w - 1 {
            let v = |dx: isize, dy: isize| {
                l[(y as isize + dy) as usize * w + (x as isize + dx) as usize]
            };
            let sx = v(1, -1) + 2.0 * v(1, 0) + v(1, 1) - v(-1, -1) - 2.0 * v(-1, 0) - v(-1, 1);
            let sy = v(-1, 1) + 2.0 * v(0, 1) + v(1, 1) - v(-1, -1) - 2.0 * v(0, -1) - v(1, -1);
            g[y * w + x] = (sx * sx + sy * sy).sqrt();
        }
    }
    g
}

fn edges_of(frame: &Frame, color: &[[u8; 3]]) -> Vec<u8> {
    let gray = canny::Gray {
        w: frame.w,
        h: frame.h,
        data: color.iter().map(|&p| canny::cv_gray(p)).collect(),
    };
    canny::edges(&gray)
}

/// PSNR of a squared-error sum over `n` RGB pixels.
pub fn psnr(se: f64, n: u64) -> f64 {
    if n == 0 {
        return f64::NAN;
    }
    let mse = se / (3.0 * n as f64);
    if mse <= 0.0 {
        99.0
    } else {
        10.0 * (255.0f64 * 255.0 / mse).log10()
    }
}

/// Colour PSNR and height RMSE / worst error of `r` against the truth over `pixels`
/// (global indices; those without a truth surface are left out). A result pixel without a
/// surface counts as [`MISSING_HEIGHT_M`].
pub(crate) fn errors(ctx: &Ctx, r: &Scored, pixels: impl Iterator<Item = usize>) -> Figures {
    let (mut n, mut c_se, mut h_se, mut h_max) = (0u64, 0f64, 0f64, 0f64);
    let th = ctx.truth.height.as_ref().expect("the truth is a scene");
    for i in pixels.filter(|&i| !th[i].is_nan()) {
        n += 1;
        let (a, b) = (r.surface.color[i], ctx.truth.color[i]);
        for k in 0..3 {
            let d = a[k] as f64 - b[k] as f64;
            c_se += d * d;
        }
        if let Some(hm) = &r.surface.height {
            let d = if hm[i].is_nan() {
                MISSING_HEIGHT_M
            } else {
                (hm[i] - th[i]).abs() as f64
            };
            h_se += d * d;
            h_max = h_max.max(d);
        }
    }
    let mut f = Figures {
        color_psnr_db: psnr(c_se, n),
        ..Figures::default()
    };
    if r.surface.height.is_some() && n > 0 {
        f.height_rmse_m = Some((h_se / n as f64).sqrt());
        f.height_max_m = Some(h_max);
    }
    f
}

/// Colour, height, texture and edge figures of `r` inside `region` (global mask).
pub(crate) fn figures(ctx: &Ctx, r: &Scored, region: &[bool]) -> Figures {
    let (w, h) = (ctx.frame.w, ctx.frame.h);
    let inside = region
        .iter()
        .enumerate()
        .filter(|(_, v)| **v)
        .map(|(i, _)| i);
    let mut f = errors(ctx, r, inside);
    // Texture inside the region eroded by 2 px.
    let inner2 = morph::erode(region, w, h, 2);
    let (mut go, mut gt) = (0f64, 0f64);
    for i in (0..w * h).filter(|&i| inner2[i]) {
        go += r.luma_grad[i] as f64;
        gt += ctx.truth_grad[i] as f64;
    }
    if gt > 0.0 {
        f.texture_ratio = Some(go / gt);
    }
    // Edges inside the region eroded by 3 px.
    if let Some((p, rc, f1)) = edge_scores(w, h, &r.edges, &ctx.truth_edges, region) {
        f.edge_precision = Some(p);
        f.edge_recall = Some(rc);
        f.edge_f1 = Some(f1);
    }
    f
}

/// Precision, recall and F1 of the edge maps `ours` and `truth` (1 = edge, as
/// [`canny::edges`]) inside `region` eroded by 3 px, with the 2 px (Euclidean) tolerance of
/// the definition; `None` when the truth has no edge there.
pub fn edge_scores(
    w: usize,
    h: usize,
    ours: &[u8],
    truth: &[u8],
    region: &[bool],
) -> Option<(f64, f64, f64)> {
    let inner3 = morph::erode(region, w, h, 3);
    let ours: Vec<bool> = (0..w * h).map(|i| inner3[i] && ours[i] == 1).collect();
    let truth: Vec<bool> = (0..w * h).map(|i| inner3[i] && truth[i] == 1).collect();
    let (no, nt) = (count(&ours), count(&truth));
    if nt == 0 {
        return None;
    }
    let near_truth = morph::dilate_disc(&truth, w, h, 2);
    let near_ours = morph::dilate_disc(&ours, w, h, 2);
    let tp_p = (0..w * h).filter(|&i| ours[i] && near_truth[i]).count() as f64;
    let tp_r = (0..w * h).filter(|&i| truth[i] && near_ours[i]).count() as f64;
    let p = if no > 0 { tp_p / no as f64 } else { 0.0 };
    let rc = tp_r / nt as f64;
    let f1 = if p + rc > 0.0 {
        2.0 * p * rc / (p + rc)
    } else {
        0.0
    };
    Some((p, rc, f1))
}

/// [`edge_scores`] of two RGB images: OpenCV's Canny of each, inside `region` eroded by
/// 3 px.
pub fn edge_f1(
    w: usize,
    h: usize,
    ours: &[[u8; 3]],
    truth: &[[u8; 3]],
    region: &[bool],
) -> Option<(f64, f64, f64)> {
    let edges = |c: &[[u8; 3]]| {
        canny::edges(&canny::Gray {
            w,
            h,
            data: c.iter().map(|&p| canny::cv_gray(p)).collect(),
        })
    };
    edge_scores(w, h, &edges(ours), &edges(truth), region)
}

/// A shadow pixel whose input height is this far from the clean one does not show the
/// ground: it is the occluder's own rendering past its footprint polygon (a 2.5D mesh's
/// wall triangles span one grid cell), so removing it is right and it is not shadow-only.
pub const GROUND_SEEN_M: f32 = 0.02;

/// A shadow-only height changed by more than this (m) counts as moved.
pub const HEIGHT_CHANGED_TOL_M: f32 = 0.001;

fn count(m: &[bool]) -> u64 {
    m.iter().filter(|&&v| v).count() as u64
}

/// Shadow-only figures: colour as [`figures`], plus how many heights changed.
fn shadow_figures(ctx: &Ctx, r: &Scored, region: &[bool]) -> Figures {
    let mut f = figures(ctx, r, region);
    // Texture inside a thin shadow is often all border; the 2-px erosion is kept (the
    // definition), so a sliver may have no texture figure.
    if let (Some(hm), Some(hb)) = (&r.surface.height, &ctx.before.height) {
        let (mut n, mut changed, mut moved, mut dmax) = (0u64, 0u64, 0u64, 0f64);
        for i in (0..region.len()).filter(|&i| region[i]) {
            n += 1;
            if hm[i].to_bits() != hb[i].to_bits() {
                changed += 1;
                let d = (hm[i] - hb[i]).abs();
                // A surface gained or lost is a move too.
                if d.is_nan() || d > HEIGHT_CHANGED_TOL_M {
                    moved += 1;
                }
                if hm[i].is_finite() && hb[i].is_finite() {
                    dmax = dmax.max(d as f64);
                }
            }
        }
        if n > 0 {
            f.heights_changed_frac = Some(changed as f64 / n as f64);
            f.heights_moved_frac = Some(moved as f64 / n as f64);
            f.height_change_max_m = Some(dmax);
        }
    }
    f
}

fn measure(
    frame: Frame,
    gsd: f64,
    truth: &Surface,
    before: &Surface,
    results: &[(&'static str, Surface)],
    tm: &load::Truth,
    predicted: Option<&load::Predicted>,
) -> Quality {
    use rayon::prelude::*;
    let (w, h) = (frame.w, frame.h);
    let mut scored: Vec<Scored> = std::iter::once(("before", before))
        .chain(results.iter().map(|(n, s)| (*n, s)))
        .collect::<Vec<_>>()
        .into_par_iter()
        .map(|(name, surface)| Scored {
            name,
            surface,
            edges: edges_of(&frame, &surface.color),
            luma_grad: luma_gradient(&frame, &surface.color),
        })
        .collect();
    scored.sort_by_key(|s| METHODS.iter().position(|m| *m == s.name));
    let ctx = Ctx {
        frame,
        gsd,
        truth,
        truth_edges: edges_of(&frame, &truth.color),
        truth_grad: luma_gradient(&frame, &truth.color),
        before,
    };
    let occ: Vec<bool> = tm.instances.iter().map(|&v| v != 0).collect();
    let near_occ = morph::dilate(&occ, w, h, 1);
    let ground_seen = |i: usize| match (&before.height, &truth.height) {
        (Some(b), Some(t)) => (b[i] - t[i]).abs() <= GROUND_SEEN_M,
        _ => true,
    };
    let shadows: Vec<bool> = (0..w * h)
        .map(|i| tm.shadow_alpha[i] >= 128 && !near_occ[i] && ground_seen(i))
        .collect();
    let mut regions = BTreeMap::new();
    let mut region_masks: Vec<(&str, Vec<bool>)> = vec![("occluders", occ.clone())];
    for c in Class::ALL {
        let m: Vec<bool> = (0..w * h).map(|i| tm.class_at(i) == Some(c)).collect();
        region_masks.push((c.as_str(), m));
    }
    for (name, m) in &region_masks {
        let inner3 = morph::erode(m, w, h, 3);
        let te = (0..w * h)
            .filter(|&i| inner3[i] && ctx.truth_edges[i] == 1)
            .count() as u64;
        let ids: std::collections::HashSet<u16> = (0..w * h)
            .filter(|&i| m[i])
            .map(|i| tm.instances[i])
            .collect();
        let results = scored
            .par_iter()
            .map(|r| (r.name.to_string(), figures(&ctx, r, m)))
            .collect();
        regions.insert(
            name.to_string(),
            Region {
                pixels: count(m),
                instances: ids.len(),
                truth_edge_pixels: te,
                hidden_quay_edge_px: None,
                results,
            },
        );
    }
    regions.insert(
        "shadows".to_string(),
        Region {
            pixels: count(&shadows),
            instances: 0,
            truth_edge_pixels: (0..w * h)
                .filter(|&i| shadows[i] && ctx.truth_edges[i] == 1)
                .count() as u64,
            hidden_quay_edge_px: None,
            results: scored
                .par_iter()
                .map(|r| (r.name.to_string(), shadow_figures(&ctx, r, &shadows)))
                .collect(),
        },
    );

    // Per instance: the bounding boxes first, then each object's figures on its window.
    let mut boxes: BTreeMap<u16, ([usize; 4], u64)> = BTreeMap::new();
    for y in 0..h {
        for x in 0..w {
            let id = tm.instances[y * w + x];
            if id == 0 {
                continue;
            }
            let e = boxes.entry(id).or_insert(([x, y, x, y], 0));
            e.0 = [e.0[0].min(x), e.0[1].min(y), e.0[2].max(x), e.0[3].max(y)];
            e.1 += 1;
        }
    }
    // The split reads the clean truth (no occluder, no shadow), so only other occluders'
    // footprints are kept out of a hull's ring. Blocking shadows too (as before) left a
    // flush-berthed hull, whose shadow lies on the quay beside it, with no quay in its
    // ring: it was never scored on its edge or its surfaces.
    let blocked = morph::dilate(&occ, w, h, 5);
    let mut instances: Vec<Instance> = boxes
        .par_iter()
        .filter_map(|(&id, &(bb, n))| {
            let class = *tm.class_of.get(&id)?;
            let split = (class == Class::Vessel)
                .then(|| vessel::split(&ctx, tm, &blocked, id, bb))
                .flatten();
            let results = scored
                .iter()
                .map(|r| {
                    let mut f = vessel::instance_figures(&ctx, r, tm, id, bb);
                    if let Some(s) = &split {
                        vessel::surface_figures(&ctx, r, tm, s, id, bb, &mut f);
                    }
                    (r.name.to_string(), f)
                })
                .collect();
            let hidden = split
                .as_ref()
                .map(|s| vessel::hidden_edge_px(&ctx, tm, s, id));
            Some(Instance {
                id,
                class,
                pixels: n,
                bbox_px: bb,
                hidden_quay_edge_px: hidden,
                results,
            })
        })
        .collect();
    instances.sort_by_key(|i| i.id);

    // Vessels: the wrong-surface fraction and the quay-edge error over all hulls.
    if let Some(reg) = regions.get_mut(Class::Vessel.as_str()) {
        let hulls: Vec<&Instance> = instances
            .iter()
            .filter(|i| i.class == Class::Vessel)
            .collect();
        let hidden: u64 = hulls.iter().filter_map(|i| i.hidden_quay_edge_px).sum();
        reg.hidden_quay_edge_px = Some(hidden);
        for (name, f) in reg.results.iter_mut() {
            vessel::aggregate(&hulls, name, f);
        }
    }

    let mut worst = BTreeMap::new();
    for c in Class::ALL {
        let of: Vec<&Instance> = instances.iter().filter(|i| i.class == c).collect();
        let rmse = |i: &Instance| {
            i.results
                .get("ours")
                .and_then(|f| f.height_rmse_m)
                .unwrap_or(0.0)
        };
        let psnr = |i: &Instance| i.results.get("ours").map_or(99.0, |f| f.color_psnr_db);
        let pick = if of.iter().any(|i| rmse(i) > 0.05) {
            of.iter()
                .max_by(|a, b| rmse(a).total_cmp(&rmse(b)))
                .map(|i| i.id)
        } else {
            of.iter()
                .min_by(|a, b| psnr(a).total_cmp(&psnr(b)))
                .map(|i| i.id)
        };
        if let Some(id) = pick {
            worst.insert(c.as_str().to_string(), id);
        }
    }

    let masks = predicted.map(|p| {
        let (mut tp, mut fp, mut fneg) = (0u64, 0u64, 0u64);
        let mut per = BTreeMap::new();
        // The removal mask holds the shadow extension too: the occluder part is the rest.
        let removed = |i: usize| p.mask[i] && !p.shadow.as_ref().is_some_and(|s| s[i]);
        for (i, &o) in occ.iter().enumerate() {
            match (removed(i), o) {
                (true, true) => tp += 1,
                (true, false) => fp += 1,
                (false, true) => fneg += 1,
                _ => {}
            }
        }
        for c in Class::ALL {
            let (mut hit, mut all) = (0u64, 0u64);
            for i in 0..w * h {
                if tm.class_at(i) == Some(c) {
                    all += 1;
                    hit += p.mask[i] as u64;
                }
            }
            if all > 0 {
                per.insert(c.as_str().to_string(), hit as f64 / all as f64);
            }
        }
        let ratio = |a: u64, b: u64| if b == 0 { 0.0 } else { a as f64 / b as f64 };
        let shadow_iou = p.shadow.as_ref().map(|s| {
            let truth: Vec<bool> = tm.shadow_alpha.iter().map(|&a| a >= 128).collect();
            let inter = (0..w * h).filter(|&i| s[i] && truth[i]).count() as u64;
            let union = (0..w * h).filter(|&i| s[i] || truth[i]).count() as u64;
            ratio(inter, union)
        });
        MaskScores {
            occluder_iou: ratio(tp, tp + fp + fneg),
            occluder_precision: ratio(tp, tp + fp),
            occluder_recall: ratio(tp, tp + fneg),
            shadow_iou,
            class_recall: per,
        }
    });
    Quality {
        gsd_m: gsd,
        methods: scored.iter().map(|s| s.name.to_string()).collect(),
        regions,
        masks,
        instances,
        worst,
    }
}
