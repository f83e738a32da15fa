//! `texture-bake`: bakes the inpainted BEV color into a mesh's original texture atlas.
pub mod charts;
pub mod maskfield;
pub mod uvraster;

/// Runs the stage.
pub fn run() -> anyhow::Result<()> {
    anyhow::bail!("texture-bake is not built yet")
}
