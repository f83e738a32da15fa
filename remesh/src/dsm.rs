//! `remesh --dsm`: the geometry stage for a scene rendered from a GeoTIFF DSM. A DSM's
//! geometry *is* its raster, so "writing the inpainted heights back into the geometry" is
//! writing them into the DSM's own pixels: inside the mask the inpainted height (converted
//! back to the DSM's unit and sample type), outside it the input DSM's samples copied bit
//! for bit (the file is read again; nothing outside the mask goes through a conversion).
//! The output carries the input's georeferencing tags verbatim (transform, CRS GeoKeys,
//! nodata), so GDAL and QGIS open it in place.
//!
//! The DSM pixel → scene mapping comes from the scene manifest's `georef`; when the scene
//! grid is the DSM's lattice (bev-render's default) the mask and the height are read from
//! the pixel itself (owner rule), otherwise they are sampled at the DSM pixel's centre.

use crate::inputs::Inputs;
use anyhow::{Context, Result, bail};
use deocclude::fsx;
use deocclude::geotiff::{self, GeoTiff};
use rayon::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What a DSM remesh did (also `<out>.json` beside the output GeoTIFF).
#[derive(Debug, Clone, Serialize)]
pub struct DsmReport {
    pub tool: String,
    pub version: String,
    pub inputs: Vec<crate::InputInfo>,
    pub output: String,
    pub width: u32,
    pub height: u32,
    pub sample_type: String,
    /// Unit of the DSM's values (the output's too).
    pub z_unit: String,
    /// DSM pixels inside the mask.
    pub pixels_masked: u64,
    /// Of those, pixels whose sample changed.
    pub pixels_changed: u64,
    /// Masked pixels kept because the inpainted height there is NaN (no surface).
    pub pixels_masked_kept: u64,
    /// Pixels outside the mask whose sample differs from the input: 0 by construction,
    /// counted to prove it.
    pub pixels_changed_outside_mask: u64,
    /// Height change over the changed pixels, metres: mean (signed) and largest |Δ|.
    pub mean_change_m: f64,
    pub max_abs_change_m: f64,
    pub seconds: f64,
}

/// The DSM side of the stage, called by [`crate::run_args`] when `--dsm` is given.
pub fn run(
    dsm_path: &Path,
    scene: &Path,
    masks: &Path,
    inpainted: &Path,
    out: &Path,
    force: bool,
    quiet: bool,
) -> Result<DsmReport> {
    let t0 = Instant::now();
    if !deocclude::geotiff::is_tiff_path(out) {
        bail!(
            "{}: the output of --dsm must be a .tif GeoTIFF",
            out.display()
        );
    }
    let inputs = Inputs::load(scene, masks, inpainted)?;
    let m = &inputs.scene.manifest;
    let Some(gref) = m.georef.as_ref() else {
        bail!(
            "{}: the scene was not rendered from a GeoTIFF DSM (its manifest has no georef); \
             run bev-render --dsm",
            scene.display()
        );
    };
    let sha = fsx::sha256_file(dsm_path)?;
    if !force && !m.source.sha256.eq_ignore_ascii_case(&sha) {
        bail!(
            "{}: not the DSM the scene was rendered from (sha256 {}…, the scene records {}… for {}); \
             pass --force to use it anyway",
            dsm_path.display(),
            &sha[..12.min(sha.len())],
            &m.source.sha256[..12.min(m.source.sha256.len())],
            m.source.path
        );
    }
    let dsm: GeoTiff = geotiff::read(dsm_path)?;
    let geo = dsm.geo.clone().with_context(|| {
        format!(
            "{}: the DSM has no georeferencing now, but the scene has a georef",
            dsm_path.display()
        )
    });
    // A DSM rendered with --gsd and no georeferencing has a synthetic transform in the
    // georef; a georeferenced one must match it exactly.
    let transform = match &geo {
        Ok(g) => g.transform,
        Err(_) => gref.transform,
    };
    if transform != gref.transform
        || (dsm.width, dsm.height) != (gref.width, gref.height)
        || dsm.bands != 1
    {
        bail!(
            "{}: {}×{} pixels with transform {:?}, the scene's DSM was {}×{} with {:?}",
            dsm_path.display(),
            dsm.width,
            dsm.height,
            transform,
            gref.width,
            gref.height,
            gref.transform
        );
    }
    let grid = *inputs.grid();
    let rs = &inputs.rasters;
    let origin = m.origin;
    let (w, h) = (dsm.width as usize, dsm.height as usize);
    let zm = gref.z_unit_m;
    let t = transform;
    // Per pixel: None = outside the mask, Some(None) = masked without a height,
    // Some(Some(v)) = the new sample value in DSM units.
    let new: Vec<Option<Option<f64>>> = (0..w * h)
        .into_par_iter()
        .map(|i| {
            let (c, r) = ((i % w) as f64, (i / w) as f64);
            let cx = t[0] + (c + 0.5) * t[1];
            let cy = t[3] + (r + 0.5) * t[5];
            let (x, y) = gref.crs_to_scene(origin, cx, cy);
            let (u, v) = grid.world_to_pixel(x, y);
            let (gc, gr) = (u.round(), v.round());
            let on_lattice = (u - gc).abs() < 1e-6 && (v - gr).abs() < 1e-6;
            let (masked, height) = if on_lattice {
                let (gc, gr) = (gc as i64, gr as i64);
                // Only the geometry part: colour-only (shadow) samples stay bit for bit.
                let masked = rs.geometry.get(gc, gr);
                (
                    masked,
                    masked.then(|| rs.heights.height_px(gc, gr)).flatten(),
                )
            } else {
                let masked = rs.geometry.sample(x, y);
                (
                    masked,
                    masked.then(|| rs.heights.sample_height(x, y)).flatten(),
                )
            };
            if !masked {
                return None;
            }
            Some(height.filter(|h| !h.is_nan()).map(|h| h as f64 / zm))
        })
        .collect();
    rs.check_complete()?;
    let mut samples = dsm.samples.clone();
    let (mut masked, mut kept) = (0u64, 0u64);
    for (i, n) in new.iter().enumerate() {
        match n {
            None => {}
            Some(None) => {
                masked += 1;
                kept += 1;
            }
            Some(Some(v)) => {
                masked += 1;
                samples.set(i, *v);
            }
        }
    }
    let (mut changed, mut outside, mut sum, mut maxd) = (0u64, 0u64, 0.0f64, 0.0f64);
    for (i, n) in new.iter().enumerate() {
        if samples.same_bits(&dsm.samples, i) {
            continue;
        }
        if n.is_none() {
            outside += 1;
            continue;
        }
        changed += 1;
        let (a, b) = (dsm.samples.get(i), samples.get(i));
        if !(a.is_nan() || dsm.is_nodata(a)) {
            let d = (b - a) * zm;
            sum += d;
            maxd = maxd.max(d.abs());
        }
    }
    anyhow::ensure!(
        outside == 0,
        "internal error: {outside} pixels outside the mask changed"
    );
    geotiff::write_like(out, &dsm, &samples)?;
    let report = DsmReport {
        tool: "remesh".into(),
        version: env!("CARGO_PKG_VERSION").into(),
        inputs: vec![
            crate::InputInfo {
                role: "dsm".into(),
                path: dsm_path.display().to_string(),
                sha256: sha,
            },
            crate::InputInfo {
                role: "scene".into(),
                path: scene.display().to_string(),
                sha256: inputs.scene.manifest_sha256.clone(),
            },
            crate::InputInfo {
                role: "masks".into(),
                path: masks.display().to_string(),
                sha256: inputs.masks_sha256.clone(),
            },
            crate::InputInfo {
                role: "inpainted".into(),
                path: inpainted.display().to_string(),
                sha256: inputs.inpainted_sha256.clone(),
            },
        ],
        output: out.display().to_string(),
        width: dsm.width,
        height: dsm.height,
        sample_type: dsm.samples.type_name().into(),
        z_unit: gref.z_unit.as_str().into(),
        pixels_masked: masked,
        pixels_changed: changed,
        pixels_masked_kept: kept,
        pixels_changed_outside_mask: outside,
        mean_change_m: if changed > 0 {
            sum / changed as f64
        } else {
            0.0
        },
        max_abs_change_m: maxd,
        seconds: t0.elapsed().as_secs_f64(),
    };
    let json = report_path(out);
    if let Err(e) = fsx::write_json_atomic(&json, &report) {
        let _ = std::fs::remove_file(out);
        return Err(e.into());
    }
    if !quiet {
        eprintln!(
            "remesh: DSM {}×{} {}: {} pixels masked, {} changed (mean {:+.3} m, max |Δ| {:.3} m), \
             {} kept (no inpainted height), outside the mask copied bit for bit, {:.2} s → {}",
            report.width,
            report.height,
            report.sample_type,
            masked,
            changed,
            report.mean_change_m,
            maxd,
            kept,
            report.seconds,
            out.display()
        );
    }
    Ok(report)
}

/// `<out>.json` beside the output GeoTIFF.
pub fn report_path(out: &Path) -> PathBuf {
    out.with_extension("json")
}
