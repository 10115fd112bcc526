//! `occugrasp eval`.

/// Arguments of `occugrasp eval`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs `occugrasp eval`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`occugrasp eval` is not built yet")
}
