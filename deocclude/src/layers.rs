//! What a masked pixel asks for: new geometry and colour, or colour only.
//!
//! A masks folder has one required layer, `mask` (≥ 128 = remove), and may have a second,
//! `shadow` (≥ 128 = colour-only). A pixel that is in both is **colour-only**: the ground
//! is there, only darkened by a cast shadow, so its height is kept (inpaint writes it
//! unchanged, remesh never moves a vertex there) and only its colour is redone (relit by
//! inpaint, recoloured by remesh's atlas and by texture-bake). A masked pixel outside the
//! shadow layer is **geometry**: height and colour are both filled. Without a `shadow`
//! key every masked pixel is geometry, so a plain 0/255 mask from any tool keeps working.
//!
//! The shadow layer must lie inside the mask: a shadow pixel outside it would be a
//! colour-only pixel that no stage recolours, so it is refused (as is a layer of another
//! size) with the file's path. The writer decides what is a footprint: our `segment`
//! leaves every pixel within its dilation of an occluder's footprint out of the layer, so
//! the footprint wins where a shadow and an occluder overlap. This module is the one
//! place that reads the two layers; inpaint, remesh and texture-bake all call it.

use crate::manifest::{StageManifest, keys};
use crate::{Error, Result, raster};
use image::GrayImage;
use std::path::Path;

/// The role of one pixel of a patch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// Not masked: kept as it is.
    Keep,
    /// In the mask and the shadow layer: colour is redone, height kept.
    ColourOnly,
    /// In the mask only: colour and height are filled.
    Geometry,
}

/// A patch's mask split into its roles (one byte per pixel, [`Role`] as 0/1/2).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MaskLayers {
    pub width: u32,
    pub height: u32,
    roles: Vec<u8>,
}

const KEEP: u8 = 0;
const COLOUR: u8 = 1;
const GEOMETRY: u8 = 2;

impl MaskLayers {
    /// Combines a mask with an optional shadow layer read from `shadow_path`; the layer
    /// must have the mask's size and lie inside it.
    pub fn new(mask: &GrayImage, shadow: Option<(&GrayImage, &Path)>) -> Result<Self> {
        let (w, h) = mask.dimensions();
        if let Some((s, path)) = shadow
            && s.dimensions() != (w, h)
        {
            return Err(Error::format(
                path,
                format!(
                    "shadow layer is {}×{}, its mask is {w}×{h}",
                    s.width(),
                    s.height()
                ),
            ));
        }
        let mut roles = Vec::with_capacity(w as usize * h as usize);
        let mut outside = 0usize;
        let mut first = None;
        for (i, m) in mask.as_raw().iter().enumerate() {
            let sh = shadow.is_some_and(|(s, _)| s.as_raw()[i] >= 128);
            let r = match (*m >= 128, sh) {
                (false, false) => KEEP,
                (false, true) => {
                    outside += 1;
                    first.get_or_insert(i);
                    KEEP
                }
                (true, true) => COLOUR,
                (true, false) => GEOMETRY,
            };
            roles.push(r);
        }
        if let (Some((_, path)), Some(i)) = (shadow, first) {
            return Err(Error::format(
                path,
                format!(
                    "{outside} shadow-layer pixels lie outside the mask (first at ({}, {})); \
                     the shadow layer must be a part of the mask",
                    i % w as usize,
                    i / w as usize
                ),
            ));
        }
        Ok(MaskLayers {
            width: w,
            height: h,
            roles,
        })
    }

    /// Reads patch `id`'s mask and, when the manifest lists one, its shadow layer.
    pub fn read(masks: &StageManifest, dir: &Path, id: &str) -> Result<Self> {
        let mpath = masks.file(dir, id, keys::MASK)?;
        let mask = raster::read_gray8(&mpath)?;
        let has_shadow = masks
            .patch(id)
            .is_some_and(|p| p.files.contains_key(keys::SHADOW));
        if !has_shadow {
            return Self::new(&mask, None);
        }
        let spath = masks.file(dir, id, keys::SHADOW)?;
        let shadow = raster::read_gray8(&spath)?;
        Self::new(&mask, Some((&shadow, &spath)))
    }

    #[inline]
    pub fn role(&self, x: u32, y: u32) -> Role {
        match self.roles[y as usize * self.width as usize + x as usize] {
            KEEP => Role::Keep,
            COLOUR => Role::ColourOnly,
            _ => Role::Geometry,
        }
    }

    /// In the mask (either role).
    #[inline]
    pub fn masked(&self, x: u32, y: u32) -> bool {
        self.roles[y as usize * self.width as usize + x as usize] != KEEP
    }

    /// Row-major roles as 0 = keep, 1 = colour-only, 2 = geometry.
    pub fn raw(&self) -> &[u8] {
        &self.roles
    }

    /// Number of colour-only pixels.
    pub fn colour_only_pixels(&self) -> usize {
        self.roles.iter().filter(|&&r| r == COLOUR).count()
    }

    /// The whole mask (both roles) as a 0/255 image: what is recoloured.
    pub fn mask_image(&self) -> GrayImage {
        self.image(|r| r != KEEP)
    }

    /// The geometry mask as a 0/255 image: what gets new heights.
    pub fn geometry_image(&self) -> GrayImage {
        self.image(|r| r == GEOMETRY)
    }

    /// The geometry pixels whose height `after` (the inpainted patch) does not equal
    /// `before` (the scene's) bit for bit, as a 0/255 image: where vertices move.
    ///
    /// A geometry pixel whose fill landed on its own measured surface keeps that height
    /// (inpaint's keep-surface rule), so it needs no new geometry: moving the vertices
    /// there to a resampled height would change the mesh where nothing changed (a dilation
    /// rim in a shadow). It is still recoloured: it stays in [`Self::mask_image`].
    pub fn moved_geometry_image(
        &self,
        before: &raster::HeightMap,
        after: &raster::HeightMap,
    ) -> GrayImage {
        let sized = |m: &raster::HeightMap| (m.width, m.height) == (self.width, self.height);
        if !(sized(before) && sized(after)) {
            return self.geometry_image();
        }
        let data = self
            .roles
            .iter()
            .zip(before.data.iter().zip(&after.data))
            .map(|(&r, (b, a))| {
                if r == GEOMETRY && b.to_bits() != a.to_bits() {
                    255
                } else {
                    0
                }
            })
            .collect();
        GrayImage::from_raw(self.width, self.height, data).expect("sized")
    }

    /// Whether any pixel is geometry.
    pub fn has_geometry(&self) -> bool {
        self.roles.contains(&GEOMETRY)
    }

    fn image(&self, f: impl Fn(u8) -> bool) -> GrayImage {
        let data = self
            .roles
            .iter()
            .map(|&r| if f(r) { 255 } else { 0 })
            .collect();
        GrayImage::from_raw(self.width, self.height, data).expect("sized")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Luma;

    #[test]
    fn roles_of_mask_and_shadow() {
        let mut m = GrayImage::new(4, 1);
        let mut s = GrayImage::new(4, 1);
        m.put_pixel(1, 0, Luma([255]));
        m.put_pixel(2, 0, Luma([200]));
        s.put_pixel(2, 0, Luma([255]));
        let p = Path::new("s.png");
        let l = MaskLayers::new(&m, Some((&s, p))).unwrap();
        let roles: Vec<Role> = (0..4).map(|x| l.role(x, 0)).collect();
        assert_eq!(
            roles,
            [Role::Keep, Role::Geometry, Role::ColourOnly, Role::Keep]
        );
        assert_eq!(l.colour_only_pixels(), 1);
        assert_eq!(l.geometry_image().as_raw(), &[0, 255, 0, 0]);
        assert_eq!(l.mask_image().as_raw(), &[0, 255, 255, 0]);
        // No shadow layer: all of the mask is geometry.
        let plain = MaskLayers::new(&m, None).unwrap();
        assert_eq!(plain.role(2, 0), Role::Geometry);
    }

    #[test]
    fn shadow_outside_the_mask_or_of_another_size_is_refused() {
        let m = GrayImage::new(4, 2);
        let mut s = GrayImage::new(4, 2);
        s.put_pixel(3, 1, Luma([255]));
        let e = MaskLayers::new(&m, Some((&s, Path::new("sh/r0.png"))))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("sh/r0.png: 1 shadow-layer pixels"), "{e}");
        assert!(e.contains("(3, 1)") && !e.contains('\n'), "{e}");
        let s = GrayImage::new(3, 2);
        let e = MaskLayers::new(&m, Some((&s, Path::new("sh/r0.png"))))
            .unwrap_err()
            .to_string();
        assert!(e.contains("shadow layer is 3×2, its mask is 4×2"), "{e}");
    }
}
