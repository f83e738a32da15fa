//! Truth masks on the patches of a `bev-render` scene: which pixels an ideal segmenter
//! removes (occluder footprints) and which lie in cast shadow, evaluated at pixel
//! centres, as a `truth` stage folder.
//!
//! The bev-render scene frame and the port's scene frame may differ by their origins; a
//! pixel centre is carried through world coordinates (`manifest.origin + p − port.origin`).

use super::{GENERATOR_VERSION, PortModel};
use deocclude::manifest::{InputRef, MANIFEST_FILE, Scene, StageManifest, StagePatch, ToolInfo};
use deocclude::{Result, fsx, raster};
use image::{GrayImage, Luma};
use rayon::prelude::*;
use std::path::Path;

/// Keys of the truth manifest's per-patch files.
pub const OCCLUDERS: &str = "occluders";
pub const SHADOW: &str = deocclude::manifest::keys::SHADOW;

/// What [`write_truth_masks`] wrote.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TruthSummary {
    pub patches: usize,
    pub occluder_pixels: u64,
    pub shadow_pixels: u64,
}

/// The two masks (Gray8, 255 = set) of a `width × height` raster whose pixel `(c, r)` has
/// its centre at port scene-frame `(x0 + (c + 0.5)·gsd, y0 − (r + 0.5)·gsd)`.
pub fn masks_at(
    model: &PortModel,
    x0: f64,
    y0: f64,
    gsd: f64,
    width: u32,
    height: u32,
) -> (GrayImage, GrayImage) {
    let mut occ = GrayImage::new(width, height);
    let mut sh = GrayImage::new(width, height);
    for r in 0..height {
        let y = y0 - (r as f64 + 0.5) * gsd;
        for c in 0..width {
            let x = x0 + (c as f64 + 0.5) * gsd;
            if model.is_occluder(x, y) {
                occ.put_pixel(c, r, Luma([255]));
            } else if model.shadowed(x, y, model.ground_height(x, y)) {
                sh.put_pixel(c, r, Luma([255]));
            }
        }
    }
    (occ, sh)
}

/// The two masks of patch `index` of `scene`, carried through world coordinates.
pub fn patch_masks(model: &PortModel, scene: &Scene, index: usize) -> (GrayImage, GrayImage) {
    let m = &scene.manifest;
    let p = &m.patches[index];
    let dx = m.origin[0] - model.params.origin[0];
    let dy = m.origin[1] - model.params.origin[1];
    masks_at(model, p.x0 + dx, p.y0 + dy, m.grid.gsd, p.width, p.height)
}

/// Writes `out/occluders/<id>.png`, `out/shadow/<id>.png` and `out/manifest.json` (kind
/// `truth`) for every patch of `scene`, all or nothing. `port_json` is recorded as an
/// input when given.
pub fn write_truth_masks(
    model: &PortModel,
    port_json: Option<&Path>,
    scene: &Scene,
    out: &Path,
    quiet: bool,
) -> Result<TruthSummary> {
    let staging = fsx::StagingDir::new(out)?;
    let patches = &scene.manifest.patches;
    let bar = deocclude::progress::bar(patches.len() as u64, "truth masks", quiet);
    let counts = (0..patches.len())
        .into_par_iter()
        .map(|i| -> Result<(u64, u64)> {
            let (occ, sh) = patch_masks(model, scene, i);
            let id = &patches[i].id;
            raster::write_png(&staging.file(&format!("{OCCLUDERS}/{id}.png"))?, &occ)?;
            raster::write_png(&staging.file(&format!("{SHADOW}/{id}.png"))?, &sh)?;
            bar.inc(1);
            let n = |g: &GrayImage| g.as_raw().iter().filter(|&&v| v != 0).count() as u64;
            Ok((n(&occ), n(&sh)))
        })
        .collect::<Result<Vec<_>>>()?;
    bar.finish_and_clear();
    let summary = TruthSummary {
        patches: patches.len(),
        occluder_pixels: counts.iter().map(|c| c.0).sum(),
        shadow_pixels: counts.iter().map(|c| c.1).sum(),
    };
    let mut man = StageManifest::new("truth", ToolInfo::new("gen-scene", GENERATOR_VERSION));
    if let Some(pj) = port_json {
        man.inputs.push(InputRef {
            role: "port".into(),
            path: pj.display().to_string(),
            sha256: fsx::sha256_file(pj)?,
        });
    }
    man.inputs.push(InputRef {
        role: "scene".into(),
        path: scene.dir.display().to_string(),
        sha256: scene.manifest_sha256.clone(),
    });
    man.params = serde_json::json!({
        "preset": model.params.preset.as_str(),
        "seed": model.params.seed,
    });
    man.patches = patches
        .iter()
        .map(|p| StagePatch {
            id: p.id.clone(),
            files: [
                (OCCLUDERS.to_string(), format!("{OCCLUDERS}/{}.png", p.id)),
                (SHADOW.to_string(), format!("{SHADOW}/{}.png", p.id)),
            ]
            .into(),
        })
        .collect();
    let sun = model.sun();
    man.summary = serde_json::json!({
        "sun_azimuth_deg": sun.azimuth_deg,
        "sun_elevation_deg": sun.elevation_deg,
        "sun_convention": "azimuth clockwise from north of the direction to the sun",
        "occluders": model.occluders.len(),
        "occluder_pixels": summary.occluder_pixels,
        "shadow_pixels": summary.shadow_pixels,
        "definitions": {
            "occluders": "255 where the pixel centre lies inside an occluder footprint",
            "shadow": "255 where the pixel centre is outside every footprint and the ray from the clean ground towards the sun passes through an occluder",
        },
    });
    fsx::write_json_atomic(&staging.path().join(MANIFEST_FILE), &man)?;
    staging.commit()?;
    Ok(summary)
}
