//! Reading the BEV inputs: scene manifest, masks and inpainted color patches.
//!
//! Masks are read patch by patch (in parallel) and folded into the global mask's bits at
//! once ([`MaskStore`]), so only one patch's mask is held per thread. Inpainted color is
//! kept only for the blocks of global pixels the bake can sample: every sample is taken
//! where the mask weight is positive (nearest pixel masked), and its bilinear neighbours
//! lie within one pixel of that one ([`MaskStore::reach`]). Those blocks are read patch by
//! patch too, from the patches that own them.

use crate::bake::Bev;
use crate::maskfield::MaskField;
use deocclude::error::{Error, Result};
use deocclude::layers::MaskLayers;
use deocclude::manifest::{Scene, StageManifest, keys};
use deocclude::raster;
use deocclude::store::{self, ColorLayer, MaskStore};
use std::path::{Path, PathBuf};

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
    let check = move |path: &Path, w: u32, h: u32| -> Result<()> {
        if (w, h) != (ps, ps) {
            return Err(Error::format(
                path,
                format!("{w}×{h} pixels, the scene's patches are {ps}×{ps}"),
            ));
        }
        Ok(())
    };
    // Patch i of the grid (row-major) → its id, mask and color files.
    let files: Vec<(String, PathBuf, PathBuf)> = (0..g.patch_count())
        .map(|i| {
            let (row, col) = (i as u32 / g.cols, i as u32 % g.cols);
            let e = m
                .patch_index(row, col)
                .map(|k| &m.patches[k])
                .ok_or_else(|| Error::invalid(format!("scene has no patch at ({row}, {col})")))?;
            Ok((
                e.id.clone(),
                mm.file(masks, &e.id, keys::MASK)?,
                im.file(inpainted, &e.id, keys::COLOR)?,
            ))
        })
        .collect::<Result<_>>()?;
    // The whole mask is recoloured, its colour-only (shadow) part as well: read through
    // the one reader of the two layers, which refuses a shadow layer that disagrees.
    let mask = MaskStore::build(&g, |i| {
        let (id, path) = (&files[i].0, &files[i].1);
        let layers = MaskLayers::read(&mm, masks, id)?;
        check(path, layers.width, layers.height)?;
        Ok(layers.mask_image())
    })?;
    let reach = mask.reach();
    let field = MaskField::from_store(mask, feather);
    let cfiles: Vec<PathBuf> = files.into_iter().map(|f| f.2).collect();
    let colors = ColorLayer::new(&g, move |i| {
        let path = &cfiles[i];
        let img = raster::read_rgb(path)?;
        check(path, img.width(), img.height())?;
        Ok(store::rgb_values(&img))
    });
    colors.ensure(&reach)?;
    let color_patches_read = colors.patches_read();
    Ok(Inputs {
        bev: Bev {
            origin: m.origin,
            mask: field,
            colors,
        },
        scene_sha256: sc.manifest_sha256.clone(),
        masks_sha256: deocclude::fsx::sha256_file(&masks.join(deocclude::manifest::MANIFEST_FILE))?,
        inpainted_sha256: deocclude::fsx::sha256_file(
            &inpainted.join(deocclude::manifest::MANIFEST_FILE),
        )?,
        color_patches_read,
    })
}
