//! `inpaint` stage.
pub mod patchmatch;
pub mod solve;

/// Runs the stage.
pub fn run() -> anyhow::Result<()> {
    anyhow::bail!("inpaint is not built yet")
}
