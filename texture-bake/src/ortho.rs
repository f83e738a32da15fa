//! `texture-bake --ortho`: the texture stage for a scene rendered from a GeoTIFF DSM and
//! orthophoto. The orthophoto is the DSM's texture, so the bake writes the inpainted BEV
//! color into the orthophoto's own pixels, in its own georeferencing (it may have another
//! resolution and extent than the DSM): every ortho pixel whose centre falls in the mask
//! takes the inpainted color (bilinear, through the overlap rule) blended with the same
//! feathered weight as the mesh bake ([`crate::maskfield`]); every other pixel is copied
//! bit for bit. A fourth band (alpha or near-infrared) is copied unchanged. The output has
//! the input's georeferencing tags verbatim, so GDAL and QGIS open it in place.

use crate::inputs;
use anyhow::{Context, Result, bail};
use deocclude::geotiff::{self, Samples};
use deocclude::manifest::Scene;
use rayon::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What an ortho bake did (also `<out>.json` beside the output GeoTIFF).
#[derive(Debug, Clone, Serialize)]
pub struct OrthoReport {
    pub tool: String,
    pub version: String,
    pub ortho: String,
    pub output: String,
    pub width: u32,
    pub height: u32,
    pub bands: u16,
    pub feather: f64,
    /// Ortho pixels whose centre is inside the mask.
    pub pixels_masked: u64,
    /// Of those, pixels whose value changed.
    pub pixels_changed: u64,
    /// Mean absolute change of the changed pixels' color bands (8-bit scale).
    pub mean_abs_change: f64,
    pub seconds: f64,
}

/// Bakes the inpainted color of `scene`/`masks`/`inpainted` into the orthophoto `ortho`
/// and writes it to `out` (.tif) with `<out>.json`. Uses the current rayon pool.
pub fn run(
    ortho: &Path,
    scene: &Path,
    masks: &Path,
    inpainted: &Path,
    out: &Path,
    feather: f64,
    quiet: bool,
) -> Result<OrthoReport> {
    let t0 = Instant::now();
    if !deocclude::geotiff::is_tiff_path(out) {
        bail!(
            "{}: the output of --ortho must be a .tif GeoTIFF",
            out.display()
        );
    }
    let sc = Scene::open(scene)?;
    let Some(gref) = sc.manifest.georef.clone() else {
        bail!(
            "{}: the scene was not rendered from a GeoTIFF DSM (its manifest has no georef); \
             run bev-render --dsm --ortho",
            scene.display()
        );
    };
    let origin = sc.manifest.origin;
    let inp = inputs::open(scene, masks, inpainted, feather).map_err(|e| anyhow::anyhow!("{e}"))?;
    let img = geotiff::read(ortho)?;
    let geo = img.geo.clone().with_context(|| {
        format!(
            "{}: the orthophoto has no georeferencing: it cannot be placed on the scene",
            ortho.display()
        )
    })?;
    if let (Some(a), Some(b)) = (geo.epsg, gref.epsg)
        && a != b
    {
        bail!(
            "{}: CRS EPSG:{a} differs from the DSM's EPSG:{b}",
            ortho.display()
        );
    }
    let scale = match (&img.samples, img.bands) {
        (Samples::U8(_), 1 | 3 | 4) => 1.0,
        (Samples::U16(_), 1 | 3 | 4) => 257.0,
        (s, b) => bail!(
            "{}: {b} band(s) of {}: an orthophoto is 8- or 16-bit gray, RGB or RGB + one band",
            ortho.display(),
            s.type_name()
        ),
    };
    let unit_m = geo.xy_unit.map(|u| u.metres()).unwrap_or(gref.xy_unit_m);
    let bev = &inp.bev;
    let (w, b) = (img.width as usize, img.bands as usize);
    let color_bands = if b == 1 { 1 } else { 3 };
    // Per masked pixel: its index and new color-band values.
    let updates: Vec<(usize, [f64; 3])> = (0..img.pixels())
        .into_par_iter()
        .filter_map(|i| {
            if bev.mask.is_empty() {
                return None;
            }
            let (cx, cy) = geo.center((i % w) as f64, (i / w) as f64);
            let (x, y) = (cx * unit_m - origin[0], cy * unit_m - origin[1]);
            let wgt = bev.mask.weight(x, y) as f64;
            if wgt <= 0.0 {
                return None;
            }
            let rgb = bev.colors.sample_rgb(x, y)?;
            let target: [f64; 3] = if color_bands == 1 {
                let l = 0.299 * rgb[0] as f64 + 0.587 * rgb[1] as f64 + 0.114 * rgb[2] as f64;
                [l, 0.0, 0.0]
            } else {
                [rgb[0] as f64, rgb[1] as f64, rgb[2] as f64]
            };
            let mut v = [0.0; 3];
            for k in 0..color_bands {
                let old = img.samples.get(i * b + k);
                v[k] = old * (1.0 - wgt) + target[k] * scale * wgt;
            }
            Some((i, v))
        })
        .collect();
    bev.check_complete().map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut samples = img.samples.clone();
    for (i, v) in &updates {
        for (k, x) in v.iter().enumerate().take(color_bands) {
            samples.set(i * b + k, *x);
        }
    }
    let (mut changed, mut sum, mut n) = (0u64, 0.0f64, 0u64);
    for (i, _) in &updates {
        let mut any = false;
        for k in 0..color_bands {
            let j = i * b + k;
            let d = (samples.get(j) - img.samples.get(j)).abs() / scale;
            if d > 0.0 {
                any = true;
            }
            sum += d;
            n += 1;
        }
        changed += any as u64;
    }
    geotiff::write_like(out, &img, &samples)?;
    let report = OrthoReport {
        tool: "texture-bake".into(),
        version: env!("CARGO_PKG_VERSION").into(),
        ortho: ortho.display().to_string(),
        output: out.display().to_string(),
        width: img.width,
        height: img.height,
        bands: img.bands,
        feather,
        pixels_masked: updates.len() as u64,
        pixels_changed: changed,
        mean_abs_change: if n > 0 { sum / n as f64 } else { 0.0 },
        seconds: t0.elapsed().as_secs_f64(),
    };
    let json = report_path(out);
    if let Err(e) = deocclude::fsx::write_json_atomic(&json, &report) {
        let _ = std::fs::remove_file(out);
        return Err(anyhow::anyhow!("{e}"));
    }
    if !quiet {
        eprintln!(
            "texture-bake: ortho {}×{} ({} band(s)): {} pixels in the mask, {} changed (mean |Δ| \
             {:.1}), outside the mask copied bit for bit, {:.2} s → {}",
            img.width,
            img.height,
            img.bands,
            report.pixels_masked,
            changed,
            report.mean_abs_change,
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
