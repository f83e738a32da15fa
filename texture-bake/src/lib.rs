//! `texture-bake`: bakes the inpainted bird's-eye-view color back into a mesh's original
//! texture atlas (the paper's alternative to a second UV set, Section III), so the result
//! uses only `TEXCOORD_0` and the original materials.
//!
//! - [`inputs`]: scene, masks and inpainted patches → the global mask field and colors.
//! - [`maskfield`]: the global mask, its feathered blend weight, the triangle test.
//! - [`fold`]: `remesh` output (TEXCOORD_1 atlas primitives) back to one UV set.
//! - [`charts`]: triangles whose UVs a vertex merge pulled across atlas charts.
//! - [`uvraster`]: top-left-rule rasterization in texture space.
//! - [`bake`]: the bake itself and the gutters.
//! - [`assemble`]: a sharded run's regions into one GLB (`docs/scale.md`).
//! - [`cli`]: the command line. Design notes: `docs/texture-bake.md`.

pub mod args;
pub mod assemble;
pub mod bake;
pub mod charts;
pub mod cli;
pub mod fold;
pub mod inputs;
pub mod maskfield;
pub mod ortho;
pub mod tiles;
pub mod uvraster;

pub use bake::{Bev, Params, Stats, bake};

/// Runs the stage from the command line.
pub fn run() -> anyhow::Result<()> {
    cli::run()
}
