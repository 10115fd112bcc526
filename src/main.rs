//! The `occugrasp` command line: serve, plan, synth, train, eval, bench, model.

use clap::{Parser, Subcommand};
use occugrasp::cli;

#[derive(Parser)]
#[command(
    name = "occugrasp",
    version,
    about = "6-DoF grasp planning service with local occupancy"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the grasp-planning server (gRPC, HTTP, zenoh).
    Serve(Box<cli::serve::Args>),
    /// Plan grasps for one point-cloud file, locally or against a server.
    Plan(cli::plan::Args),
    /// Generate the synthetic benchmark (scenes, views, labels).
    Synth(cli::synth::Args),
    /// Train the model on the synthetic benchmark.
    Train(cli::train::Args),
    /// Evaluate a planner with GraspNet AP (and occupancy IoU / F1).
    Eval(cli::eval::Args),
    /// Benchmark the request path against a running or in-process server.
    Bench(cli::bench::Args),
    /// Inspect model weights.
    Model(cli::model::Args),
}

fn main() -> anyhow::Result<()> {
    // candle's elementwise ops hand chunks to a pool of spinning threads sized
    // by CANDLE_NUM_THREADS (default: all cores). On a small machine the spin
    // competes with the rayon workers doing the real work (19% of samples in
    // a profile; the model ran about 35% faster without it), so the default
    // here is 1 (elementwise work on the calling thread); set it to override.
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        // SAFETY: first statement of main, before any other thread exists.
        unsafe { std::env::set_var("CANDLE_NUM_THREADS", "1") };
    }
    occugrasp::allocator::keep_freed_memory();
    match Cli::parse().command {
        Command::Serve(args) => cli::serve::run(*args),
        Command::Plan(args) => cli::plan::run(args),
        Command::Synth(args) => cli::synth::run(args),
        Command::Train(args) => cli::train::run(args),
        Command::Eval(args) => cli::eval::run(args),
        Command::Bench(args) => cli::bench::run(args),
        Command::Model(args) => cli::model::run(args),
    }
}
