//! `bev-render` stage (not built yet).

/// Runs the stage.
pub fn run() -> anyhow::Result<()> {
    anyhow::bail!("bev-render is not built yet")
}
