//! `texture-bake` stage (not built yet).

/// Runs the stage.
pub fn run() -> anyhow::Result<()> {
    anyhow::bail!("texture-bake is not built yet")
}
