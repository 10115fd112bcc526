//! `occugrasp synth`.

/// Arguments of `occugrasp synth`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs `occugrasp synth`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`occugrasp synth` is not built yet")
}
