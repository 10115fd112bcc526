//! `occugrasp model`.

/// Arguments of `occugrasp model`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs `occugrasp model`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`occugrasp model` is not built yet")
}
