//! `occugrasp serve`.

/// Arguments of `occugrasp serve`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs `occugrasp serve`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`occugrasp serve` is not built yet")
}
