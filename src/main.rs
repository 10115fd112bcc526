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
