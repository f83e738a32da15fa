//! Writing `masks/`: per patch the mask, instances, shadow layer, detections and an
//! overlay, then `manifest.json` — all into a staging folder swapped in at the end.

use crate::merge::{Object, objects_in_patch};
use crate::{Args, Summary, display_path};
use deocclude::fsx::{self, StagingDir};
use deocclude::manifest::{
    InputRef, MANIFEST_FILE, Scene, StageManifest, StagePatch, ToolInfo, keys,
};
use deocclude::raster::{self, Gray16Image};
use deocclude::{Error, Result};
use image::{GrayImage, Luma, Rgb};
use indicatif::ProgressBar;
use rayon::prelude::*;
use std::collections::BTreeMap;

/// One entry of `detections/<id>.json`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct DetectionRecord {
    /// Instance id in `instances/<id>.png`, the same in every patch.
    pub id: u32,
    pub class: String,
    pub score: f32,
    /// `[x0, y0, x1, y1]` (exclusive) of the object's mask inside this patch, pixels.
    #[serde(rename = "box")]
    pub bbox: [i32; 4],
    /// Mask pixels of the object inside this patch (after grow, shadow and dilation).
    pub area_px: usize,
    /// Shadow-layer pixels of the object inside this patch.
    pub shadow_px: usize,
    /// Object height above the ground estimate, metres.
    pub height_m: f32,
    /// Patch whose detection was kept for this object.
    pub source: String,
    /// `remove` (painted into the mask) or `keep` (a building, tree or terrain: listed
    /// with its features, never masked).
    pub decision: String,
    /// What the height backend measured (absent for other backends); `center_px` is in
    /// the source patch's pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub features: Option<crate::objects::Features>,
}

/// Outline colour of a class in the overlay (docs/segment.md has the legend).
fn class_color(class: &str) -> [u8; 3] {
    match class {
        "vehicle" => [255, 230, 0],
        "container" => [255, 140, 0],
        "vessel" => [255, 0, 255],
        "building" => [0, 160, 255],
        "tree" => [0, 200, 0],
        "terrain" => [160, 110, 60],
        _ => [255, 255, 255],
    }
}

pub(crate) fn write(
    scene: &Scene,
    args: &Args,
    objects: &[Object],
    mut summary: Summary,
    pb: &ProgressBar,
) -> Result<Summary> {
    let grid = scene.manifest.grid;
    if objects.len() > u16::MAX as usize {
        return Err(Error::invalid(format!(
            "{} objects do not fit 16-bit instance ids",
            objects.len()
        )));
    }
    let staging = StagingDir::new(&args.out)?;
    let size = grid.patch_size;
    let owned_masked: Vec<(u64, u64)> = scene
        .manifest
        .patches
        .par_iter()
        .enumerate()
        .map(|(pi, p)| -> Result<(u64, u64)> {
            let (ox, oy) = grid.patch_origin_px(p.row, p.col);
            let (ox, oy) = (ox as i32, oy as i32);
            let mut mask = GrayImage::new(size, size);
            let mut inst = Gray16Image::new(size, size);
            let mut shadow = GrayImage::new(size, size);
            // Every removed object's dilated footprint: these pixels get new geometry even
            // where another object's shadow covers them (the footprint wins).
            let mut footprint = GrayImage::new(size, size);
            // Every object's id for the overlay, kept ones included.
            let mut all = Gray16Image::new(size, size);
            let mut cls: BTreeMap<u32, (&str, bool)> = BTreeMap::new();
            let mut records = vec![];
            let pi_idx = scene.manifest.patch_index(p.row, p.col).unwrap_or(pi);
            for oi in objects_in_patch(&grid, objects, pi_idx) {
                let o = &objects[oi];
                let (mut area, mut sh) = (0usize, 0usize);
                let mut b = [i32::MAX, i32::MAX, i32::MIN, i32::MIN];
                for (gx, gy) in o.mask.pixels() {
                    let (x, y) = (gx - ox, gy - oy);
                    if x < 0 || y < 0 || x >= size as i32 || y >= size as i32 {
                        continue;
                    }
                    if o.remove {
                        mask.put_pixel(x as u32, y as u32, Luma([255]));
                        inst.put_pixel(x as u32, y as u32, Luma([o.id as u16]));
                    }
                    if o.remove || all.get_pixel(x as u32, y as u32).0[0] == 0 {
                        all.put_pixel(x as u32, y as u32, Luma([o.id as u16]));
                    }
                    area += 1;
                    b = [b[0].min(x), b[1].min(y), b[2].max(x + 1), b[3].max(y + 1)];
                }
                for (gx, gy) in o.shadow.pixels() {
                    let (x, y) = (gx - ox, gy - oy);
                    if x < 0 || y < 0 || x >= size as i32 || y >= size as i32 {
                        continue;
                    }
                    shadow.put_pixel(x as u32, y as u32, Luma([255]));
                    sh += 1;
                }
                for (gx, gy) in o.footprint.pixels().filter(|_| o.remove) {
                    let (x, y) = (gx - ox, gy - oy);
                    if x >= 0 && y >= 0 && x < size as i32 && y < size as i32 {
                        footprint.put_pixel(x as u32, y as u32, Luma([255]));
                    }
                }
                if area == 0 {
                    continue;
                }
                let src = &scene.manifest.patches[o.source.min(scene.manifest.patches.len() - 1)];
                records.push(DetectionRecord {
                    id: o.id,
                    class: o.class.clone(),
                    score: o.score,
                    bbox: b,
                    area_px: area,
                    shadow_px: sh,
                    height_m: o.height_m,
                    source: src.id.clone(),
                    decision: if o.remove { "remove" } else { "keep" }.into(),
                    features: o.features,
                });
                cls.insert(o.id, (o.class.as_str(), o.remove));
            }
            // The shadow layer is the colour-only part of the mask (docs/artefacts.md,
            // deocclude::layers): the shadows outside every dilated footprint. A grown rim
            // that lies in shadow, or a car in a container's shadow, stays geometry.
            for (s, f) in shadow.iter_mut().zip(footprint.as_raw()) {
                if *f > 0 {
                    *s = 0;
                }
            }
            let color = raster::read_rgb(&scene.path(&p.files.color)?)?;
            let mut overlay = color.clone();
            // Fill colour by decision (red = removed, green = kept; shadows blue), outline
            // colour by class.
            for (x, y, px) in overlay.enumerate_pixels_mut() {
                let id = all.get_pixel(x, y).0[0];
                if id == 0 {
                    continue;
                }
                let (class, remove) = cls.get(&(id as u32)).copied().unwrap_or(("", true));
                let is_shadow = remove && shadow.get_pixel(x, y).0[0] > 0;
                let edge = [(-1i32, 0i32), (1, 0), (0, -1), (0, 1)]
                    .iter()
                    .any(|(dx, dy)| {
                        let (nx, ny) = (x as i32 + dx, y as i32 + dy);
                        nx < 0
                            || ny < 0
                            || nx >= size as i32
                            || ny >= size as i32
                            || all.get_pixel(nx as u32, ny as u32).0[0] != id
                    });
                let (c, a) = if edge {
                    (class_color(class), 1.0)
                } else if is_shadow {
                    ([40, 80, 255], 0.45)
                } else if remove {
                    ([255, 40, 40], 0.45)
                } else {
                    ([40, 255, 90], 0.25)
                };
                let o = px.0;
                *px = Rgb(std::array::from_fn(|k| {
                    (o[k] as f32 * (1.0 - a) + c[k] as f32 * a).round() as u8
                }));
            }
            raster::write_png(&staging.file(&format!("{}.png", p.id))?, &mask)?;
            raster::write_png(&staging.file(&format!("instances/{}.png", p.id))?, &inst)?;
            raster::write_png(&staging.file(&format!("shadow/{}.png", p.id))?, &shadow)?;
            raster::write_png(&staging.file(&format!("overlay/{}.png", p.id))?, &overlay)?;
            fsx::write_json_atomic(
                &staging.file(&format!("detections/{}.json", p.id))?,
                &records,
            )?;
            // Masked pixels this patch owns, for the scene-wide masked fraction.
            let (mut owned, mut masked) = (0u64, 0u64);
            for y in 0..size {
                for x in 0..size {
                    if let Some((o, _, _)) = deocclude::mosaic::locate(
                        &grid,
                        (ox + x as i32) as i64,
                        (oy + y as i32) as i64,
                    ) && o == pi_idx
                    {
                        owned += 1;
                        masked += (mask.get_pixel(x, y).0[0] > 0) as u64;
                    }
                }
            }
            pb.inc(1);
            Ok((owned, masked))
        })
        .collect::<Result<_>>()?;
    let (owned, masked) = owned_masked
        .iter()
        .fold((0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    summary.masked_fraction = masked as f64 / owned.max(1) as f64;
    let mut m = StageManifest::new("masks", ToolInfo::new("segment", env!("CARGO_PKG_VERSION")));
    m.inputs.push(InputRef {
        role: "scene".into(),
        path: display_path(&args.scene),
        sha256: scene.manifest_sha256.clone(),
    });
    let mut params = serde_json::to_value(args).map_err(|e| Error::invalid(e.to_string()))?;
    if let Some(o) = params.as_object_mut() {
        for k in ["scene", "out", "quiet", "jobs"] {
            o.remove(k);
        }
    }
    m.params = params;
    for p in &scene.manifest.patches {
        let files: BTreeMap<String, String> = [
            (keys::MASK, format!("{}.png", p.id)),
            (keys::INSTANCES, format!("instances/{}.png", p.id)),
            (keys::DETECTIONS, format!("detections/{}.json", p.id)),
            (keys::SHADOW, format!("shadow/{}.png", p.id)),
            (keys::OVERLAY, format!("overlay/{}.png", p.id)),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        m.patches.push(StagePatch {
            id: p.id.clone(),
            files,
        });
    }
    m.summary = serde_json::to_value(&summary).map_err(|e| Error::invalid(e.to_string()))?;
    fsx::write_json_atomic(&staging.path().join(MANIFEST_FILE), &m)?;
    staging.commit()?;
    pb.finish_and_clear();
    Ok(summary)
}
