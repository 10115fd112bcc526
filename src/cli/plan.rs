//! `occugrasp plan`.

/// Arguments of `occugrasp plan`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs `occugrasp plan`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`occugrasp plan` is not built yet")
}
