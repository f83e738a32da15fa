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
use deocclude::error::Result;
use deocclude::inputs::StageDir;
use deocclude::manifest::{Scene, keys};
use deocclude::store::{self, ColorLayer, MaskStore};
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
    let mm = StageDir::open(masks, "masks", &sc)?;
    let im = StageDir::open(inpainted, "inpainted", &sc)?;
    let g = sc.manifest.grid;
    let ids: Vec<String> = sc.entries()?.iter().map(|e| e.id.clone()).collect();
    // Every file is checked up front, so a missing one fails before any work.
    let id_refs: Vec<&str> = ids.iter().map(String::as_str).collect();
    mm.check_present(&id_refs, &[keys::MASK])?;
    im.check_present(&id_refs, &[keys::COLOR])?;
    // The whole mask is recoloured, its colour-only (shadow) part as well: read through
    // the one reader of the two layers, which refuses a shadow layer that disagrees.
    let mask = MaskStore::build(&g, |i| Ok(mm.read_mask_layers(&ids[i])?.mask_image()))?;
    let reach = mask.reach();
    let field = MaskField::from_store(mask, feather);
    let colors = ColorLayer::new(&g, {
        let im = im.clone();
        move |i| Ok(store::rgb_values(&im.read_rgb(&ids[i], keys::COLOR)?))
    });
    colors.ensure(&reach)?;
    let color_patches_read = colors.patches_read();
    Ok(Inputs {
        bev: Bev {
            origin: sc.manifest.origin,
            mask: field,
            colors,
            core: sc.manifest.core,
        },
        scene_sha256: sc.manifest_sha256.clone(),
        masks_sha256: mm.sha256,
        inpainted_sha256: im.sha256,
        color_patches_read,
    })
}
