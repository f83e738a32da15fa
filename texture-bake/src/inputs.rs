//! Reading the BEV inputs: scene manifest, masks and inpainted color patches.
//!
//! Masks are read patch by patch (in parallel) and reduced to the global mask window at
//! once, so only one patch's mask is held per thread. Inpainted color is read only for
//! the patches the bake can sample: those owning masked pixels and their grid
//! neighbours (a bilinear sample one pixel away from an owned pixel is owned by the same
//! patch or by a neighbour, since ownership changes by at most one patch per pixel).

use crate::bake::Bev;
use crate::maskfield::MaskField;
use deocclude::error::{Error, Result};
use deocclude::manifest::{Scene, StageManifest, keys};
use deocclude::mosaic;
use deocclude::raster;
use image::RgbImage;
use rayon::prelude::*;
use std::collections::BTreeSet;
use std::path::Path;

/// The opened inputs plus what the report records about them.
#[derive(Debug)]
pub struct Inputs {
    pub bev: Bev,
    pub scene_sha256: String,
    pub masks_sha256: String,
    pub inpainted_sha256: String,
    /// Inpainted color patches read.
    pub color_patches_read: usize,
}

/// Opens `scene`, `masks` (kind `masks`, key `mask`) and `inpainted` (kind `inpainted`,
/// key `color`).
pub fn open(scene: &Path, masks: &Path, inpainted: &Path, feather: f64) -> Result<Inputs> {
    let sc = Scene::open(scene)?;
    let m = &sc.manifest;
    let mm = StageManifest::open(masks, "masks", Some(m))?;
    let im = StageManifest::open(inpainted, "inpainted", Some(m))?;
    let g = m.grid;
    let ps = g.patch_size;
    let check = |path: &Path, w: u32, h: u32| -> Result<()> {
        if (w, h) != (ps, ps) {
            return Err(Error::format(
                path,
                format!("{w}×{h} pixels, the scene's patches are {ps}×{ps}"),
            ));
        }
        Ok(())
    };
    // Patch i of the grid (row-major) → the manifest's entry.
    let entries: Vec<&deocclude::manifest::PatchEntry> = (0..g.patch_count())
        .map(|i| {
            let (row, col) = (i as u32 / g.cols, i as u32 % g.cols);
            m.patch_index(row, col)
                .map(|k| &m.patches[k])
                .ok_or_else(|| Error::invalid(format!("scene has no patch at ({row}, {col})")))
        })
        .collect::<Result<_>>()?;
    let owned: Vec<Vec<(i64, i64)>> = entries
        .par_iter()
        .enumerate()
        .map(|(i, e)| -> Result<Vec<(i64, i64)>> {
            let path = mm.file(masks, &e.id, keys::MASK)?;
            let mask = raster::read_gray8(&path)?;
            check(&path, mask.width(), mask.height())?;
            let (pc, pr) = g.patch_origin_px(e.row, e.col);
            let mut v = vec![];
            for (x, y, p) in mask.enumerate_pixels() {
                if p.0[0] >= 128 {
                    let (gc, gr) = (pc as i64 + x as i64, pr as i64 + y as i64);
                    if mosaic::locate(&g, gc, gr).is_some_and(|(k, _, _)| k == i) {
                        v.push((gc, gr));
                    }
                }
            }
            Ok(v)
        })
        .collect::<Result<_>>()?;
    let mut need: BTreeSet<usize> = BTreeSet::new();
    for (i, v) in owned.iter().enumerate() {
        if v.is_empty() {
            continue;
        }
        let (row, col) = ((i as u32 / g.cols) as i64, (i as u32 % g.cols) as i64);
        for dr in -1..=1 {
            for dc in -1..=1 {
                let (r, c) = (row + dr, col + dc);
                if r >= 0 && c >= 0 && r < g.rows as i64 && c < g.cols as i64 {
                    need.insert((r * g.cols as i64 + c) as usize);
                }
            }
        }
    }
    let pixels: Vec<(i64, i64)> = owned.into_iter().flatten().collect();
    let mask = MaskField::from_pixels(&g, &pixels, feather);
    let colors: Vec<RgbImage> = entries
        .par_iter()
        .enumerate()
        .map(|(i, e)| -> Result<RgbImage> {
            if !need.contains(&i) {
                return Ok(RgbImage::new(0, 0));
            }
            let path = im.file(inpainted, &e.id, keys::COLOR)?;
            let img = raster::read_rgb(&path)?;
            check(&path, img.width(), img.height())?;
            Ok(img)
        })
        .collect::<Result<_>>()?;
    Ok(Inputs {
        bev: Bev {
            origin: m.origin,
            mask,
            colors,
        },
        scene_sha256: sc.manifest_sha256.clone(),
        masks_sha256: deocclude::fsx::sha256_file(&masks.join(deocclude::manifest::MANIFEST_FILE))?,
        inpainted_sha256: deocclude::fsx::sha256_file(
            &inpainted.join(deocclude::manifest::MANIFEST_FILE),
        )?,
        color_patches_read: need.len(),
    })
}
