//! `occugrasp train`.

/// Arguments of `occugrasp train`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs `occugrasp train`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`occugrasp train` is not built yet")
}
