//! `occugrasp train` end to end: the benchmark files, the model's
//! training-mode forward and the targets joined into the loop of
//! [`super::trainer`].

use crate::cli::train::Options;

/// Runs one training stretch as `args` describe.
pub fn run(args: &Options) -> anyhow::Result<()> {
    anyhow::bail!(
        "training {} / {} needs the model's training-mode forward (issue 3), which has not landed yet; \
         `occugrasp train --plot --run-dir {}` works",
        args.preset,
        args.variant,
        args.run_dir.display()
    )
}
