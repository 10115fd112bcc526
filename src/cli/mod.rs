//! The `occugrasp` subcommands. Each lives in its own file with its clap `Args`
//! and a `run` function; `main.rs` only dispatches.

pub mod bench;
pub mod eval;
pub mod model;
pub mod plan;
pub mod serve;
pub mod synth;
pub mod train;

/// Writes `text` to stdout. A reader that closed the pipe early (`| head`)
/// is not an error: `println!` would panic there.
pub fn print_stdout(text: &str) -> anyhow::Result<()> {
    use std::io::Write;
    match std::io::stdout().lock().write_all(text.as_bytes()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => Ok(other?),
    }
}
