//! `inpaint` stage (not built yet).

/// Runs the stage.
pub fn run() -> anyhow::Result<()> {
    anyhow::bail!("inpaint is not built yet")
}
