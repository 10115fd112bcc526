//! `occugrasp bench`.

/// Arguments of `occugrasp bench`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs `occugrasp bench`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`occugrasp bench` is not built yet")
}
