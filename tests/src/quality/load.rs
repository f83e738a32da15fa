//! A run folder's layers as whole-scene rasters: every stage's patches assembled once
//! through the overlap (owner) rule of `deocclude::mosaic`, cropped to the scene bounds.

use crate::port::Class;
use crate::port::truth;
use deocclude::grid::Grid;
use deocclude::manifest::{Scene, StageManifest, keys};
use deocclude::{Error, Result, mosaic, raster};
use std::collections::HashMap;
use std::path::Path;

/// The global pixels inside the scene bounds: `w × h`, row-major from the north-west.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    pub grid: Grid,
    pub w: usize,
    pub h: usize,
}

impl Frame {
    pub fn of(scene: &Scene) -> Frame {
        let m = &scene.manifest;
        let (gw, gh) = m.grid.global_size();
        let w = ((m.bounds.width() / m.grid.gsd).ceil() as u64).clamp(1, gw) as usize;
        let h = ((m.bounds.height() / m.grid.gsd).ceil() as u64).clamp(1, gh) as usize;
        Frame { grid: m.grid, w, h }
    }

    pub fn len(&self) -> usize {
        self.w * self.h
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Builds a global raster from per-patch values: `get(patch, x, y)` is asked for the
    /// pixels each patch owns.
    pub fn assemble<T: Copy + Default>(&self, get: impl Fn(usize, u32, u32) -> T) -> Vec<T> {
        let g = &self.grid;
        let mut out = vec![T::default(); self.len()];
        for row in 0..g.rows {
            for col in 0..g.cols {
                let i = (row * g.cols + col) as usize;
                let (c0, c1, r0, r1) = mosaic::owned_rect(g, row, col);
                let (ox, oy) = g.patch_origin_px(row, col);
                for gr in r0..r1.min(self.h as u64) {
                    for gc in c0..c1.min(self.w as u64) {
                        out[gr as usize * self.w + gc as usize] =
                            get(i, (gc - ox) as u32, (gr - oy) as u32);
                    }
                }
            }
        }
        out
    }
}

/// Colour and (when the stage wrote them) heights of one result, whole-scene.
#[derive(Debug, Clone)]
pub struct Surface {
    pub color: Vec<[u8; 3]>,
    pub height: Option<Vec<f32>>,
}

/// A scene-like folder (bev-render output: `scene/`, `truth/`, `after/`).
pub fn scene_surface(frame: &Frame, scene: &Scene) -> Result<Surface> {
    let mut color = vec![];
    let mut height = vec![];
    for p in &scene.manifest.patches {
        color.push(raster::read_rgb(&scene.path(&p.files.color)?)?);
        height.push(raster::read_exr(&scene.path(&p.files.height)?)?);
    }
    Ok(Surface {
        color: frame.assemble(|i, x, y| color[i].get_pixel(x, y).0),
        height: Some(frame.assemble(|i, x, y| height[i].get(x, y))),
    })
}

/// File `key` of every scene patch of a stage folder, in the scene's patch order.
pub fn stage_files<T>(
    dir: &Path,
    m: &StageManifest,
    scene: &Scene,
    key: &str,
    read: fn(&Path) -> Result<T>,
) -> Result<Vec<T>> {
    scene
        .manifest
        .patches
        .iter()
        .map(|p| read(&m.file(dir, &p.id, key)?))
        .collect()
}

/// An `inpainted` stage folder (ours or an external tool's such as Telea); heights only
/// when every patch has them.
pub fn inpainted_surface(frame: &Frame, scene: &Scene, dir: &Path) -> Result<Surface> {
    let m = StageManifest::open(dir, "inpainted", Some(&scene.manifest))?;
    let color = stage_files(dir, &m, scene, keys::COLOR, raster::read_rgb)?;
    let has_h = m.patches.iter().all(|p| p.files.contains_key(keys::HEIGHT));
    let height = if has_h {
        let h = stage_files(dir, &m, scene, keys::HEIGHT, raster::read_exr)?;
        Some(frame.assemble(|i, x, y| h[i].get(x, y)))
    } else {
        None
    };
    Ok(Surface {
        color: frame.assemble(|i, x, y| color[i].get_pixel(x, y).0),
        height,
    })
}

/// A masks stage folder: the removal mask and, when present, the shadow extension.
pub struct Predicted {
    pub mask: Vec<bool>,
    pub shadow: Option<Vec<bool>>,
}

pub fn predicted_masks(frame: &Frame, scene: &Scene, dir: &Path) -> Result<Predicted> {
    let m = StageManifest::open(dir, "masks", Some(&scene.manifest))?;
    let mask = stage_files(dir, &m, scene, keys::MASK, raster::read_gray8)?;
    let shadow = if m.patches.iter().all(|p| p.files.contains_key(keys::SHADOW)) {
        let s = stage_files(dir, &m, scene, keys::SHADOW, raster::read_gray8)?;
        Some(frame.assemble(|i, x, y| s[i].get_pixel(x, y).0[0] >= 128))
    } else {
        None
    };
    Ok(Predicted {
        mask: frame.assemble(|i, x, y| mask[i].get_pixel(x, y).0[0] >= 128),
        shadow,
    })
}

/// The generator's truth (`gen-scene truth-masks`): instance ids with their classes and
/// the shadow alpha.
pub struct Truth {
    pub instances: Vec<u16>,
    pub shadow_alpha: Vec<u8>,
    /// Occluder id → class.
    pub class_of: HashMap<u16, Class>,
}

impl Truth {
    pub fn class_at(&self, i: usize) -> Option<Class> {
        match self.instances[i] {
            0 => None,
            id => self.class_of.get(&id).copied(),
        }
    }
}

pub fn truth_masks(frame: &Frame, scene: &Scene, dir: &Path) -> Result<Truth> {
    let m = StageManifest::open(dir, "truth", Some(&scene.manifest))?;
    let ctx = dir.join(deocclude::manifest::MANIFEST_FILE);
    if !m.patches.iter().all(|p| {
        p.files.contains_key(truth::INSTANCES) && p.files.contains_key(truth::SHADOW_ALPHA)
    }) {
        return Err(Error::format(
            &ctx,
            "no per-instance truth (instances/, shadow_alpha/): run `gen-scene truth-masks` again",
        ));
    }
    let inst = stage_files(dir, &m, scene, truth::INSTANCES, raster::read_gray16)?;
    let alpha = stage_files(dir, &m, scene, truth::SHADOW_ALPHA, raster::read_gray8)?;
    let mut class_of = HashMap::new();
    for e in m.summary["instances"].as_array().into_iter().flatten() {
        let id = e["id"].as_u64().and_then(|v| u16::try_from(v).ok());
        let class = e["class"].as_str().and_then(Class::parse);
        match (id, class) {
            (Some(id), Some(c)) => {
                class_of.insert(id, c);
            }
            _ => {
                return Err(Error::format(
                    &ctx,
                    format!("summary.instances: bad entry {e}"),
                ));
            }
        }
    }
    Ok(Truth {
        instances: frame.assemble(|i, x, y| inst[i].get_pixel(x, y).0[0]),
        shadow_alpha: frame.assemble(|i, x, y| alpha[i].get_pixel(x, y).0[0]),
        class_of,
    })
}
