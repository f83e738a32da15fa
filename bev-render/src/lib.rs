//! `bev-render`: a textured mesh in, orthographic bird's-eye-view patches out.
//!
//! The first stage of the pipeline (paper, Section III): an orthographic camera looks
//! straight down on the mesh and renders, per patch of the global grid
//! ([`deocclude::grid::Grid`]), a color image and an exact height map. Output, one scene
//! folder:
//!
//! ```text
//! manifest.json        deocclude::manifest::SceneManifest (grid, cameras, files)
//! color/<id>.png       RGB8 (sRGB), black where nothing was hit
//! height/<id>.exr      f32 scene Z (= world Z), NaN where nothing was hit
//! height16/<id>.tif    16-bit, normalized between height_min and height_max
//! coverage/<id>.png    Gray8, 255 where the mesh was hit
//! ```
//!
//! With `--dsm` ([`dsm`]) a GeoTIFF DSM (and orthophoto) takes the mesh's place: the same
//! scene folder, on a grid aligned with the DSM's pixels (`docs/geotiff.md`).
//!
//! Library use: [`Renderer`] draws single patches in memory ([`Renderer::render_patch`]);
//! [`render_scene`] does the whole folder exactly as the command line does.

mod cli;
pub mod dsm;
pub mod raster;
pub mod scene;
pub mod texture;
pub mod tiled;

pub use cli::{Cli, run, run_with};
pub use dsm::{DsmOptions, DsmStats, render_dsm};
pub use raster::{Bins, DrawOptions, PatchRaster, Renderer};
pub use scene::{
    GsdSource, Plan, RenderOptions, RenderStats, derive_gsd, plan, render_plan, render_scene,
};
