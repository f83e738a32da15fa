//! Truth masks on the patches of a `bev-render` scene: which pixels an ideal segmenter
//! removes (occluder footprints, per object and per class) and which lie in cast shadow,
//! evaluated at pixel centres, as a `truth` stage folder.
//!
//! The bev-render scene frame and the port's scene frame may differ by their origins; a
//! pixel centre is carried through world coordinates (`manifest.origin + p − port.origin`).

use super::{Class, GENERATOR_VERSION, PortModel};
use deocclude::manifest::{InputRef, MANIFEST_FILE, Scene, StageManifest, StagePatch, ToolInfo};
use deocclude::raster::Gray16Image;
use deocclude::{Result, fsx, raster};
use image::{GrayImage, Luma};
use rayon::prelude::*;
use std::path::Path;

/// Keys of the truth manifest's per-patch files.
pub const OCCLUDERS: &str = "occluders";
pub const SHADOW: &str = deocclude::manifest::keys::SHADOW;
/// Gray8 fraction of the pixel in cast shadow (0-255, 4×4 samples where it is partial).
pub const SHADOW_ALPHA: &str = "shadow_alpha";
/// Gray16 occluder id (`port.json`'s `id`, 0 = none) at the pixel centre.
pub const INSTANCES: &str = "instances";

/// Every truth layer of one raster (see [`layers_at`]).
pub struct TruthLayers {
    /// 255 inside any occluder footprint.
    pub occluders: GrayImage,
    /// 255 where the pixel centre is in cast shadow (outside every footprint).
    pub shadow: GrayImage,
    /// The shadow's area fraction of the pixel, 0-255 (0 inside footprints).
    pub shadow_alpha: GrayImage,
    /// Occluder id per pixel, 0 = none.
    pub instances: Gray16Image,
    /// 255 inside a footprint of that class, in [`Class::ALL`] order.
    pub classes: [GrayImage; 3],
}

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
    let l = layers_at(model, x0, y0, gsd, width, height);
    (l.occluders, l.shadow)
}

/// Every truth layer of the raster described at [`masks_at`].
pub fn layers_at(
    model: &PortModel,
    x0: f64,
    y0: f64,
    gsd: f64,
    width: u32,
    height: u32,
) -> TruthLayers {
    let mut l = TruthLayers {
        occluders: GrayImage::new(width, height),
        shadow: GrayImage::new(width, height),
        shadow_alpha: GrayImage::new(width, height),
        instances: Gray16Image::new(width, height),
        classes: std::array::from_fn(|_| GrayImage::new(width, height)),
    };
    let in_shadow = |x: f64, y: f64| model.is_shadow(x, y);
    for r in 0..height {
        let y = y0 - (r as f64 + 0.5) * gsd;
        for c in 0..width {
            let x = x0 + (c as f64 + 0.5) * gsd;
            if let Some(o) = model.occluder_at(x, y) {
                l.occluders.put_pixel(c, r, Luma([255]));
                l.instances.put_pixel(c, r, Luma([o.id.min(65535) as u16]));
                let k = Class::ALL
                    .iter()
                    .position(|&k| k == o.kind.class())
                    .unwrap();
                l.classes[k].put_pixel(c, r, Luma([255]));
                continue;
            }
            let centre = model.shadowed(x, y, model.ground_height(x, y));
            if centre {
                l.shadow.put_pixel(c, r, Luma([255]));
            }
            // The corners agree with the centre almost everywhere: only pixels that a
            // shadow border crosses are sampled 4×4 (a soft alpha of the penumbra-free
            // truth, so a relit boundary is scored against its area fraction).
            let h = 0.5 * gsd;
            let corners = [(-h, -h), (h, -h), (-h, h), (h, h)];
            let alpha = if corners
                .iter()
                .all(|&(dx, dy)| in_shadow(x + dx, y + dy) == centre)
            {
                if centre { 255 } else { 0 }
            } else {
                let mut n = 0u32;
                for j in 0..4 {
                    for i in 0..4 {
                        let sx = x + (i as f64 - 1.5) * 0.25 * gsd;
                        let sy = y + (j as f64 - 1.5) * 0.25 * gsd;
                        n += in_shadow(sx, sy) as u32;
                    }
                }
                ((n * 255 + 8) / 16) as u8
            };
            l.shadow_alpha.put_pixel(c, r, Luma([alpha]));
        }
    }
    l
}

/// The two masks of patch `index` of `scene`, carried through world coordinates.
pub fn patch_masks(model: &PortModel, scene: &Scene, index: usize) -> (GrayImage, GrayImage) {
    let l = patch_layers(model, scene, index);
    (l.occluders, l.shadow)
}

/// Every truth layer of patch `index` of `scene`.
pub fn patch_layers(model: &PortModel, scene: &Scene, index: usize) -> TruthLayers {
    let m = &scene.manifest;
    let p = &m.patches[index];
    let dx = m.origin[0] - model.params.origin[0];
    let dy = m.origin[1] - model.params.origin[1];
    layers_at(model, p.x0 + dx, p.y0 + dy, m.grid.gsd, p.width, p.height)
}

/// The per-patch files of a truth folder: `(key, folder)`; the class masks' keys are the
/// class names.
fn file_keys() -> Vec<&'static str> {
    let mut k = vec![OCCLUDERS, SHADOW, SHADOW_ALPHA, INSTANCES];
    k.extend(Class::ALL.iter().map(|c| c.as_str()));
    k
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
            let l = patch_layers(model, scene, i);
            let id = &patches[i].id;
            let png = |key: &str, img: &GrayImage| {
                raster::write_png(&staging.file(&format!("{key}/{id}.png"))?, img)
            };
            png(OCCLUDERS, &l.occluders)?;
            png(SHADOW, &l.shadow)?;
            png(SHADOW_ALPHA, &l.shadow_alpha)?;
            raster::write_png(
                &staging.file(&format!("{INSTANCES}/{id}.png"))?,
                &l.instances,
            )?;
            for (c, img) in Class::ALL.iter().zip(&l.classes) {
                png(c.as_str(), img)?;
            }
            bar.inc(1);
            let n = |g: &GrayImage| g.as_raw().iter().filter(|&&v| v != 0).count() as u64;
            Ok((n(&l.occluders), n(&l.shadow)))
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
            files: file_keys()
                .into_iter()
                .map(|k| (k.to_string(), format!("{k}/{}.png", p.id)))
                .collect(),
        })
        .collect();
    let sun = model.sun();
    man.summary = serde_json::json!({
        "sun_azimuth_deg": sun.azimuth_deg,
        "sun_elevation_deg": sun.elevation_deg,
        "sun_convention": "azimuth clockwise from north of the direction to the sun",
        "occluders": model.occluders.len(),
        // Occluder id → kind and class, for per-class and per-instance scores.
        "instances": model.occluders.iter().map(|o| serde_json::json!({
            "id": o.id,
            "kind": o.kind.as_str(),
            "class": o.kind.class().as_str(),
        })).collect::<Vec<_>>(),
        "occluder_pixels": summary.occluder_pixels,
        "shadow_pixels": summary.shadow_pixels,
        "definitions": {
            "occluders": "255 where the pixel centre lies inside an occluder footprint",
            "shadow": "255 where the pixel centre is outside every footprint and the ray from the clean ground towards the sun passes through an occluder",
            "shadow_alpha": "the fraction of the pixel (4x4 samples) in such shadow, 0-255; 0 inside footprints",
            "instances": "16-bit occluder id (port.json) at the pixel centre, 0 = none",
            "vehicle": "255 inside the footprint of a car or truck",
            "container": "255 inside the footprint of a container stack",
            "vessel": "255 inside the footprint of a vessel or boat",
        },
    });
    fsx::write_json_atomic(&staging.path().join(MANIFEST_FILE), &man)?;
    staging.commit()?;
    Ok(summary)
}
