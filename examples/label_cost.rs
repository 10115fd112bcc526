//! Measures the cost of per-object grasp labels: seconds per object for the
//! first N objects of a split, with the default label config.
//!
//! `cargo run --release --example label_cost -- [split] [count] [max_points]`

use std::time::Instant;

use occugrasp::synth::labels::{LabelConfig, compute_labels};
use occugrasp::synth::objects::{Library, Split, library};

/// CPU seconds (user + system) used by this process so far, all threads.
fn process_cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the parenthesised command name; utime and stime are 14 and 15.
    let after = stat.rsplit(')').next().unwrap_or("");
    let fields: Vec<&str> = after.split_whitespace().collect();
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    (ticks(11) + ticks(12)) / 100.0
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let split: Split = args
        .get(1)
        .map_or(Ok(Split::Seen), |s| s.parse())
        .map_err(anyhow::Error::msg)?;
    let count: usize = args.get(2).map_or(Ok(7), |s| s.parse())?;
    let mut config = LabelConfig::default();
    if let Some(cap) = args.get(3) {
        config.max_points = cap.parse()?;
    }
    println!(
        "split {} objects {count} max_points {} threads {}",
        split.name(),
        config.max_points,
        rayon::current_num_threads()
    );
    let mut total = 0.0;
    let mut total_cpu = 0.0;
    for obj in library(Library::Primitives, split, count, 0) {
        let (start, cpu_start) = (Instant::now(), process_cpu_seconds());
        let labels = compute_labels(&obj, &config);
        let secs = start.elapsed().as_secs_f64();
        let cpu = process_cpu_seconds() - cpu_start;
        total += secs;
        total_cpu += cpu;
        let grasps = labels.mu.len();
        let fc = labels.mu.iter().filter(|&&m| m > 0).count();
        let positive = (0..grasps).filter(|&g| labels.positive(g)).count();
        println!(
            "{:<28} points {:>4}  {:>7.2} s wall {:>7.2} s cpu  fc {:>5.1}%  positive {:>5.1}%  ({:.2} us/grasp wall)",
            obj.name,
            labels.num_points(),
            secs,
            cpu,
            100.0 * fc as f64 / grasps as f64,
            100.0 * positive as f64 / grasps as f64,
            1e6 * secs / grasps as f64
        );
    }
    println!(
        "total {total:.1} s wall ({:.2} s/object), {total_cpu:.1} s cpu ({:.2} s/object)",
        total / count as f64,
        total_cpu / count as f64
    );
    Ok(())
}
