//! The `occugrasp` subcommands. Each lives in its own file with its clap `Args`
//! and a `run` function; `main.rs` only dispatches.

pub mod bench;
pub mod eval;
pub mod model;
pub mod plan;
pub mod serve;
pub mod synth;
pub mod train;
