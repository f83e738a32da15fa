//! `remesh` stage (not built yet).

/// Runs the stage.
pub fn run() -> anyhow::Result<()> {
    anyhow::bail!("remesh is not built yet")
}
