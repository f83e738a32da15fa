//! The rasters remesh reads: the scene (grid and cameras), the merged masks and the
//! inpainted color and height patches, checked against each other before anything is
//! computed, and the sampler that looks them up in world space through the contract's
//! overlap rule ([`deocclude::mosaic`]).

use deocclude::grid::Grid;
use deocclude::manifest::{MANIFEST_FILE, Scene, StageManifest, keys};
use deocclude::mosaic;
use deocclude::raster::{self, HeightMap};
use deocclude::{Error, Result, fsx};
use image::{GrayImage, RgbImage};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// Everything remesh reads besides the mesh, in the scene's patch order.
#[derive(Debug, Clone)]
pub struct Inputs {
    pub scene: Scene,
    pub masks: Vec<GrayImage>,
    pub heights: Vec<HeightMap>,
    pub colors: Vec<RgbImage>,
    pub masks_dir: PathBuf,
    pub inpainted_dir: PathBuf,
    pub masks_sha256: String,
    pub inpainted_sha256: String,
}

fn check_size(path: &Path, w: u32, h: u32, want: u32) -> Result<()> {
    if w != want || h != want {
        return Err(Error::format(
            path,
            format!("is {w}×{h} pixels, the scene's patches are {want}×{want}"),
        ));
    }
    Ok(())
}

impl Inputs {
    /// Opens and checks the three folders: manifests of the right kind naming exactly the
    /// scene's patches, every file present and of the patch size.
    pub fn load(scene_dir: &Path, masks_dir: &Path, inpainted_dir: &Path) -> Result<Self> {
        let scene = Scene::open(scene_dir)?;
        let sm = &scene.manifest;
        let masks_m = StageManifest::open(masks_dir, "masks", Some(sm))?;
        let inp_m = StageManifest::open(inpainted_dir, "inpainted", Some(sm))?;
        let size = sm.grid.patch_size;
        let ids: Vec<&str> = (0..sm.grid.rows)
            .flat_map(|r| (0..sm.grid.cols).map(move |c| (r, c)))
            .map(|(r, c)| {
                sm.patch_index(r, c)
                    .map(|i| sm.patches[i].id.as_str())
                    .ok_or_else(|| {
                        Error::format(
                            scene_dir.join(MANIFEST_FILE),
                            format!("no patch at row {r}, column {c}"),
                        )
                    })
            })
            .collect::<Result<_>>()?;
        let loaded: Vec<(GrayImage, HeightMap, RgbImage)> = ids
            .par_iter()
            .map(|id| -> Result<_> {
                let mp = masks_m.file(masks_dir, id, keys::MASK)?;
                let hp = inp_m.file(inpainted_dir, id, keys::HEIGHT)?;
                let cp = inp_m.file(inpainted_dir, id, keys::COLOR)?;
                for p in [&mp, &hp, &cp] {
                    if !p.is_file() {
                        return Err(Error::invalid(format!(
                            "{}: missing (listed for patch {id})",
                            p.display()
                        )));
                    }
                }
                let m = raster::read_gray8(&mp)?;
                check_size(&mp, m.width(), m.height(), size)?;
                let h = raster::read_exr(&hp)?;
                check_size(&hp, h.width, h.height, size)?;
                let c = raster::read_rgb(&cp)?;
                check_size(&cp, c.width(), c.height(), size)?;
                Ok((m, h, c))
            })
            .collect::<Result<_>>()?;
        let mut masks = Vec::with_capacity(loaded.len());
        let mut heights = Vec::with_capacity(loaded.len());
        let mut colors = Vec::with_capacity(loaded.len());
        for (m, h, c) in loaded {
            masks.push(m);
            heights.push(h);
            colors.push(c);
        }
        Ok(Inputs {
            scene,
            masks,
            heights,
            colors,
            masks_dir: masks_dir.to_path_buf(),
            inpainted_dir: inpainted_dir.to_path_buf(),
            masks_sha256: fsx::sha256_file(&masks_dir.join(MANIFEST_FILE))?,
            inpainted_sha256: fsx::sha256_file(&inpainted_dir.join(MANIFEST_FILE))?,
        })
    }

    pub fn grid(&self) -> &Grid {
        &self.scene.manifest.grid
    }

    /// The sampler for a mesh whose scene frame has `mesh_origin`.
    pub fn sampler(&self, mesh_origin: [f64; 3]) -> Sampler<'_> {
        let o = self.scene.manifest.origin;
        Sampler {
            grid: *self.grid(),
            offset: [mesh_origin[0] - o[0], mesh_origin[1] - o[1]],
            masks: &self.masks,
            heights: &self.heights,
            colors: &self.colors,
        }
    }
}

/// World-space lookups into the mask and inpainted mosaics, for points given in a mesh's
/// scene frame (which may have another origin than the scene manifest's).
#[derive(Debug, Clone, Copy)]
pub struct Sampler<'a> {
    pub grid: Grid,
    /// Mesh scene frame → manifest scene frame (horizontal; origins have z = 0).
    pub offset: [f64; 2],
    pub masks: &'a [GrayImage],
    pub heights: &'a [HeightMap],
    pub colors: &'a [RgbImage],
}

impl Sampler<'_> {
    #[inline]
    fn xy(&self, x: f64, y: f64) -> (f64, f64) {
        (x + self.offset[0], y + self.offset[1])
    }
    /// Is mesh-frame `(x, y)` inside the merged mask?
    #[inline]
    pub fn in_mask(&self, x: f64, y: f64) -> bool {
        let (x, y) = self.xy(x, y);
        mosaic::sample_mask(&self.grid, self.masks, x, y)
    }
    /// Inpainted height at mesh-frame `(x, y)`.
    #[inline]
    pub fn height(&self, x: f64, y: f64) -> Option<f32> {
        let (x, y) = self.xy(x, y);
        mosaic::sample_height(&self.grid, self.heights, x, y)
    }
    /// Inpainted color at mesh-frame `(x, y)`.
    #[inline]
    pub fn rgb(&self, x: f64, y: f64) -> Option<[f32; 3]> {
        let (x, y) = self.xy(x, y);
        mosaic::sample_rgb(&self.grid, self.colors, x, y)
    }
    /// Continuous global pixel coordinates of mesh-frame `(x, y)` with pixel *edges* on
    /// integers (pixel `(gc, gr)` spans `[gc, gc+1) × [gr, gr+1)`).
    #[inline]
    pub fn to_lattice(&self, x: f64, y: f64) -> (f64, f64) {
        let (x, y) = self.xy(x, y);
        let (u, v) = self.grid.world_to_pixel(x, y);
        (u + 0.5, v + 0.5)
    }
    /// Mesh-frame centre of global pixel `(gc, gr)` (fractional allowed).
    #[inline]
    pub fn lattice_center(&self, gc: f64, gr: f64) -> (f64, f64) {
        let (x, y) = self.grid.pixel_center(gc, gr);
        (x - self.offset[0], y - self.offset[1])
    }
    /// Is global pixel `(gc, gr)` masked (owner rule)?
    #[inline]
    pub fn mask_px(&self, gc: i64, gr: i64) -> bool {
        mosaic::locate(&self.grid, gc, gr)
            .is_some_and(|(i, px, py)| self.masks[i].get_pixel(px, py).0[0] >= 128)
    }
}
