//! The rasters remesh reads: the scene (grid and cameras), the merged masks and the
//! inpainted color and height patches, checked against each other before anything is
//! computed, and the sampler that looks them up in world space through the contract's
//! overlap rule ([`deocclude::mosaic`]).
//!
//! Nothing is held per patch: the masks are folded into a bit per masked global pixel
//! ([`MaskStore`]), the inpainted height is kept for the blocks within one pixel of a
//! masked pixel (every height lookup is at a point inside the mask: elevation
//! replacement, the tileset's region rule, `--dsm`), and the inpainted color only for the
//! blocks the output samples, loaded when the output asks ([`Sampler::ensure_rgb_points`]
//! for recolored vertices, [`Sampler::ensure_rgb_rects`] for the atlas crops). Each patch
//! is read one at a time per thread and dropped once its owned pixels are copied.

use deocclude::grid::{Bounds, Grid};
use deocclude::inputs::StageDir;
use deocclude::manifest::{Scene, keys};
use deocclude::raster::HeightMap;
use deocclude::store::{self, BlockSet, ColorLayer, HeightLayer, MaskStore};
use deocclude::{Error, Result};
use image::{GrayImage, RgbImage};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// The mask and inpainted layers as remesh holds them.
#[derive(Debug)]
pub struct Rasters {
    /// The whole mask: what is recoloured (atlas, vertex colours).
    pub mask: MaskStore,
    /// Its geometry part whose height changed (`deocclude::layers`): where heights are
    /// replaced. Colour-only (shadow) pixels, and geometry pixels inpaint left at their
    /// measured height, are in `mask` only, so no vertex there ever moves.
    pub geometry: MaskStore,
    pub heights: HeightLayer,
    pub colors: ColorLayer,
}

impl Rasters {
    /// Masks folded, heights loaded for the mask's reach, colors loaded on demand.
    pub fn new(
        mask: MaskStore,
        geometry: MaskStore,
        heights: HeightLayer,
        colors: ColorLayer,
    ) -> Result<Self> {
        heights.ensure(&mask.reach())?;
        Ok(Rasters {
            mask,
            geometry,
            heights,
            colors,
        })
    }

    /// From in-memory patches (row-major, as the scene lists them).
    pub fn from_patches(
        grid: &Grid,
        masks: &[GrayImage],
        heights: Vec<HeightMap>,
        colors: Vec<RgbImage>,
    ) -> Result<Self> {
        let mask = MaskStore::from_masks(grid, masks);
        Self::new(
            mask.clone(),
            mask,
            HeightLayer::from_height_maps(grid, heights),
            ColorLayer::from_images(grid, colors),
        )
    }

    /// The sampler for points whose frame is `offset` away from the scene frame.
    pub fn sampler(&self, offset: [f64; 2]) -> Sampler<'_> {
        Sampler {
            grid: *self.mask.grid(),
            offset,
            mask: &self.mask,
            geometry: &self.geometry,
            heights: &self.heights,
            colors: &self.colors,
            core: None,
        }
    }

    /// Bytes of raster data held now.
    pub fn bytes(&self) -> usize {
        self.mask.bytes() + self.geometry.bytes() + self.heights.bytes() + self.colors.bytes()
    }

    /// What is held now, for the report.
    pub fn stats(&self) -> RasterStats {
        let b = self.mask.blocks();
        RasterStats {
            block_side: store::BLOCK,
            blocks: b.count(),
            masked_pixels: self.mask.masked_pixels(),
            mask_blocks: self.mask.masked_blocks(),
            height_blocks: self.heights.blocks_held(),
            color_blocks: self.colors.blocks_held(),
            patch_reads: self.heights.patches_read() + self.colors.patches_read(),
            bytes_held: self.bytes() as u64,
        }
    }

    /// Fails when a lookup fell outside the loaded blocks (the output would differ from
    /// one sampled from the whole patches).
    pub fn check_complete(&self) -> Result<()> {
        let (h, c) = (self.heights.misses(), self.colors.misses());
        if h + c > 0 {
            return Err(Error::invalid(format!(
                "internal error: {h} height and {c} color lookups outside the loaded blocks"
            )));
        }
        Ok(())
    }
}

/// The rasters held (`remesh.json`, `rasters`): blocks of `block_side`² global pixels.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RasterStats {
    pub block_side: u32,
    /// Blocks of the scene's lattice.
    pub blocks: usize,
    pub masked_pixels: u64,
    /// Blocks holding a masked pixel (1 bit per pixel each).
    pub mask_blocks: usize,
    /// Blocks of inpainted height (4 bytes per pixel) and color (3 bytes) held.
    pub height_blocks: usize,
    pub color_blocks: usize,
    /// Patch files decoded for height and color (a patch can be read for both).
    pub patch_reads: usize,
    pub bytes_held: u64,
}

/// Everything remesh reads besides the mesh.
#[derive(Debug)]
pub struct Inputs {
    pub scene: Scene,
    pub rasters: Rasters,
    pub masks_dir: PathBuf,
    pub inpainted_dir: PathBuf,
    pub masks_sha256: String,
    pub inpainted_sha256: String,
}

impl Inputs {
    /// The report's record of what was read: the mesh (or tileset, as `role`) and the three
    /// folders, each with its hash.
    pub fn report_inputs(
        &self,
        role: &str,
        source: &Path,
        sha256: String,
    ) -> Vec<crate::InputInfo> {
        let info = |role: &str, path: &Path, sha256: &str| crate::InputInfo {
            role: role.into(),
            path: path.display().to_string(),
            sha256: sha256.into(),
        };
        vec![
            info(role, source, &sha256),
            info("scene", &self.scene.dir, &self.scene.manifest_sha256),
            info("masks", &self.masks_dir, &self.masks_sha256),
            info("inpainted", &self.inpainted_dir, &self.inpainted_sha256),
        ]
    }

    /// Opens and checks the three folders: manifests of the right kind naming exactly the
    /// scene's patches, every file present (and, as it is read, of the patch size).
    pub fn load(scene_dir: &Path, masks_dir: &Path, inpainted_dir: &Path) -> Result<Self> {
        let scene = Scene::open(scene_dir)?;
        let masks = StageDir::open(masks_dir, "masks", &scene)?;
        let inpainted = StageDir::open(inpainted_dir, "inpainted", &scene)?;
        let ids: Vec<String> = scene.entries()?.iter().map(|e| e.id.clone()).collect();
        // Every file is checked up front, so a missing one fails before any work.
        let id_refs: Vec<&str> = ids.iter().map(String::as_str).collect();
        masks.check_present(&id_refs, &[keys::MASK])?;
        inpainted.check_present(&id_refs, &[keys::HEIGHT, keys::COLOR])?;
        let grid = scene.manifest.grid;
        // The mask and its geometry part, through the one reader of the two layers (it
        // refuses a shadow layer of another size or outside the mask), from one read of
        // each patch. Vertices move only where the height changed: a geometry pixel that
        // inpaint left at its measured height (keep-surface rule) is recoloured, not moved.
        let entries = scene.entries()?;
        let [mask, geometry] = MaskStore::build_layers(&grid, |i| {
            let layers = masks.read_mask_layers(&ids[i])?;
            let moved = if layers.has_geometry() {
                let before = scene.read_height(entries[i])?;
                let after = inpainted.read_height(&ids[i], keys::HEIGHT)?;
                layers.moved_geometry_image(&before, &after)
            } else {
                layers.geometry_image()
            };
            Ok([layers.mask_image(), moved])
        })?;
        let heights = HeightLayer::new(&grid, {
            let (inp, ids) = (inpainted.clone(), ids.clone());
            move |i| Ok(inp.read_height(&ids[i], keys::HEIGHT)?.data)
        });
        let colors = ColorLayer::new(&grid, {
            let inp = inpainted.clone();
            move |i| Ok(store::rgb_values(&inp.read_rgb(&ids[i], keys::COLOR)?))
        });
        Ok(Inputs {
            scene,
            rasters: Rasters::new(mask, geometry, heights, colors)?,
            masks_dir: masks_dir.to_path_buf(),
            inpainted_dir: inpainted_dir.to_path_buf(),
            masks_sha256: masks.sha256,
            inpainted_sha256: inpainted.sha256,
        })
    }

    pub fn grid(&self) -> &Grid {
        &self.scene.manifest.grid
    }

    /// The sampler for a mesh whose scene frame has `mesh_origin`.
    pub fn sampler(&self, mesh_origin: [f64; 3]) -> Sampler<'_> {
        let o = self.scene.manifest.origin;
        Sampler {
            core: self.scene.manifest.core,
            ..self
                .rasters
                .sampler([mesh_origin[0] - o[0], mesh_origin[1] - o[1]])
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
    pub mask: &'a MaskStore,
    /// The geometry part of the mask (see [`Rasters::geometry`]).
    pub geometry: &'a MaskStore,
    pub heights: &'a HeightLayer,
    pub colors: &'a ColorLayer,
    /// A region's core (scene manifest `core`, manifest scene frame): only the triangles
    /// it owns, and the merge components reaching them, change (`docs/scale.md`).
    pub core: Option<Bounds>,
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
        self.mask.sample(x, y)
    }
    /// Is mesh-frame `(x, y)` inside the geometry part of the mask (new heights)?
    #[inline]
    pub fn in_geometry(&self, x: f64, y: f64) -> bool {
        let (x, y) = self.xy(x, y);
        self.geometry.sample(x, y)
    }
    /// Inpainted height at mesh-frame `(x, y)` (held within one pixel of the mask).
    #[inline]
    pub fn height(&self, x: f64, y: f64) -> Option<f32> {
        let (x, y) = self.xy(x, y);
        self.heights.sample_height(x, y)
    }
    /// Inpainted color at mesh-frame `(x, y)`, once loaded by an `ensure_rgb_*` call.
    #[inline]
    pub fn rgb(&self, x: f64, y: f64) -> Option<[f32; 3]> {
        let (x, y) = self.xy(x, y);
        self.colors.sample_rgb(x, y)
    }
    /// Loads the color [`Sampler::rgb`] reads at the mesh-frame points.
    pub fn ensure_rgb_points(&self, pts: impl Iterator<Item = (f64, f64)>) -> Result<()> {
        let mut set = BlockSet::new(&self.grid);
        for (x, y) in pts {
            let (x, y) = self.xy(x, y);
            set.insert_bilinear(&self.grid, x, y);
        }
        self.colors.ensure(&set)
    }
    /// Loads the color of the global pixel rectangles `[c0, c1] × [r0, r1]` (inclusive).
    pub fn ensure_rgb_rects(&self, rects: impl Iterator<Item = [i64; 4]>) -> Result<()> {
        let mut set = BlockSet::new(&self.grid);
        for [c0, r0, c1, r1] in rects {
            set.insert_rect(c0, r0, c1, r1);
        }
        self.colors.ensure(&set)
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
    /// Does the core own the mesh-frame triangle `t` (its BEV centroid, [`Bounds::owns`],
    /// with the core grown by `grow` metres on every side)? Always without a core.
    #[inline]
    pub fn owns(&self, t: [[f32; 3]; 3], grow: f64) -> bool {
        let Some(c) = &self.core else { return true };
        let cx = t.iter().map(|p| p[0] as f64).sum::<f64>() / 3.0;
        let cy = t.iter().map(|p| p[1] as f64).sum::<f64>() / 3.0;
        let (x, y) = self.xy(cx, cy);
        Bounds {
            min_x: c.min_x - grow,
            min_y: c.min_y - grow,
            max_x: c.max_x + grow,
            max_y: c.max_y + grow,
        }
        .owns(x, y)
    }
    /// Is global pixel `(gc, gr)` masked (owner rule)?
    #[inline]
    pub fn mask_px(&self, gc: i64, gr: i64) -> bool {
        self.mask.get(gc, gr)
    }
}
