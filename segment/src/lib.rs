//! `segment` stage (not built yet).

/// Runs the stage.
pub fn run() -> anyhow::Result<()> {
    anyhow::bail!("segment is not built yet")
}
