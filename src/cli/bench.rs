//! `occugrasp bench`: the model alone next to this machine's arithmetic
//! floor, measured in one process.
//!
//! For each cloud size (seeded synthetic table scenes, `--points`): the
//! model's per-stage times at batch 1 and at `--max-batch`, its FLOP estimate,
//! and `model time / (FLOPs / matmul rate)`, the distance to the floor, where
//! the rate is candle's f32 matrix product measured on the model's own shapes
//! ([`crate::bench::floor`]). The load average is printed next to every
//! figure: the machine may be shared.
//!
//! `--json` prints one JSON object on stdout (the table goes to stderr); its
//! keys are documented on [`Report`].

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use serde::Serialize;

use crate::bench::floor::{self, Floor};
use crate::bench::model::{self as model_bench, ModelRun};
use crate::bench::process;
use crate::model::{Config, GraspNet, synthetic};

/// Where trained weights ship (used when present and no flag names weights).
const SHIPPED_WEIGHTS: &str = "models/occugrasp-cpu.safetensors";

/// Arguments of `occugrasp bench`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Weights file (default: models/occugrasp-cpu.safetensors when present,
    /// else seeded untrained cpu weights).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Use seeded UNTRAINED cpu-preset weights (speed is the same as trained).
    #[arg(long, conflicts_with = "weights")]
    pub init_seed: Option<u64>,
    /// Synthetic cloud sizes (points), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "5000,20000,50000")]
    pub points: Vec<usize>,
    /// Clouds per model forward for the batched model figure.
    #[arg(long, default_value_t = 8)]
    pub max_batch: usize,
    /// Timed model forwards per cloud size (after one warm-up).
    #[arg(long, default_value_t = 10)]
    pub model_runs: usize,
    /// Milliseconds of repeated products per matmul shape of the floor.
    #[arg(long, default_value_t = 150)]
    pub floor_ms: u64,
    /// Print the report as JSON on stdout (the table goes to stderr).
    #[arg(long)]
    pub json: bool,
}

/// The machine the figures were taken on.
#[derive(Debug, Serialize)]
pub struct Machine {
    /// Logical CPUs the OS reports.
    pub cpus: usize,
    /// Threads of the rayon pool the model's kernels use.
    pub rayon_threads: usize,
    /// 1-minute load average at the start and the end of the run.
    pub load_start: Option<f64>,
    pub load_end: Option<f64>,
}

/// `occugrasp bench --json`. Keys:
/// - `machine`: cpus, rayon threads, 1-minute load at start and end.
/// - `weights`: `file:<path>` or `seed:<n>`; `untrained`: true for seeded weights.
/// - `preset`, `variant`: the model's config.
/// - `matmul_gflops`: FLOP-weighted matmul rate on the model's shapes (GFLOP/s);
///   `matmul_gflops_1024`: a square 1024³ product; `floor_shapes`: each shape.
/// - `model_gflop_per_request`: the model's FLOP estimate for the 20,000-point
///   cloud (or the first size when 20,000 is not run).
/// - `model`: per size and batch: `model_ms` {count, mean, p50, p90, p99, max}
///   per cloud, `stage_ms` [[stage, ms], ...] per forward, `floor_ms`,
///   `floor_ratio` (median model time / floor time).
/// - `rss_mb`: peak resident set of this process (MiB).
#[derive(Debug, Serialize)]
pub struct Report {
    pub machine: Machine,
    pub weights: String,
    pub untrained: bool,
    pub preset: String,
    pub variant: String,
    pub matmul_gflops: f64,
    pub matmul_gflops_1024: f64,
    pub floor_shapes: Vec<floor::MeasuredShape>,
    pub model_gflop_per_request: f64,
    pub model: Vec<ModelRun>,
    pub rss_mb: Option<f64>,
}

/// The network and where its weights came from.
fn load_model(args: &Args) -> anyhow::Result<(GraspNet, String, bool)> {
    let shipped = PathBuf::from(SHIPPED_WEIGHTS);
    let file = match (&args.weights, args.init_seed) {
        (Some(path), _) => Some(path.clone()),
        (None, None) if shipped.is_file() => Some(shipped),
        _ => None,
    };
    match file {
        Some(path) => {
            let net = GraspNet::load(&path)?;
            Ok((net, format!("file:{}", path.display()), false))
        }
        None => {
            let seed = args.init_seed.unwrap_or(0);
            let net = GraspNet::new(Config::cpu(), seed).context("building the cpu preset")?;
            Ok((net, format!("seed:{seed}"), true))
        }
    }
}

/// Writes a line to the table: stdout, or stderr when stdout carries JSON.
fn say(json: bool, line: &str) {
    if json {
        eprintln!("{line}");
    } else {
        println!("{line}");
    }
}

fn load_note() -> String {
    process::load_average().map_or_else(|| "load ?".to_owned(), |l| format!("load {l:.2}"))
}

/// Runs `occugrasp bench`.
pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(!args.points.is_empty(), "--points needs at least one size");
    anyhow::ensure!(
        args.points.iter().all(|&n| n >= 100),
        "--points: every size must be at least 100"
    );
    anyhow::ensure!(
        (1..=256).contains(&args.max_batch),
        "--max-batch must be in 1..=256"
    );
    let json = args.json;
    let machine_start = process::load_average();
    let (net, weights, untrained) = load_model(&args)?;
    let cfg = net.config().clone();
    say(
        json,
        &format!(
            "occugrasp bench: {}/{} model, weights {weights}{}; {} cpus, rayon {} threads, {}",
            cfg.preset,
            cfg.variant,
            if untrained {
                " (UNTRAINED, seeded: speed only)"
            } else {
                ""
            },
            std::thread::available_parallelism().map_or(0, |n| n.get()),
            rayon::current_num_threads(),
            load_note()
        ),
    );

    let budget = Duration::from_millis(args.floor_ms);
    let shapes = floor::model_shapes(&cfg, cfg.num_points);
    let floor: Floor = floor::measure(&shapes, budget).context("measuring the matmul floor")?;
    say(
        json,
        &format!(
            "floor: candle f32 matmul {:.1} GFLOP/s on the model's shapes (FLOP-weighted), {:.1} GFLOP/s at 1024^3  [{}]",
            floor.matmul_gflops,
            floor.matmul_gflops_1024,
            load_note()
        ),
    );
    for s in &floor.shapes {
        say(
            json,
            &format!(
                "    {:<18} ({:>6} x {:>4}) . ({:>4} x {:>4})  {:>6.1} GFLOP/s  {:>5.1}% of the model's FLOPs",
                s.shape.what,
                s.shape.m,
                s.shape.k,
                s.shape.k,
                s.shape.n,
                s.gflops,
                100.0 * s.shape.model_flops / net.flops_per_cloud(cfg.num_points)
            ),
        );
    }

    let mut model_runs = Vec::new();
    for &n in &args.points {
        let cloud = synthetic::table_scene(n, 0);
        for batch in [1, args.max_batch] {
            if batch == 1
                && model_runs
                    .iter()
                    .any(|r: &ModelRun| r.points == n && r.batch == 1)
            {
                continue;
            }
            let r = model_bench::run(&net, &floor, &cloud, batch, args.model_runs)?;
            say(
                json,
                &format!(
                    "model, {n} points ({} to the model), batch {batch}: p50 {:.1} ms per cloud (p90 {:.1}), \
                 {:.3} GFLOP -> floor {:.1} ms, {:.2}x the floor; {} query voxels; RSS {:.0} MiB  [{}]",
                    r.model_points,
                    r.model_ms.p50,
                    r.model_ms.p90,
                    r.model_gflop_per_request,
                    r.floor_ms,
                    r.floor_ratio,
                    r.query_voxels,
                    r.rss_mb.unwrap_or(f64::NAN),
                    load_note()
                ),
            );
            if batch == 1 {
                let stages: Vec<String> = r
                    .stage_ms
                    .iter()
                    .map(|(name, ms)| format!("{name} {ms:.1}"))
                    .collect();
                say(json, &format!("    stages (ms): {}", stages.join(", ")));
            }
            model_runs.push(r);
            if args.max_batch == 1 {
                break;
            }
        }
    }
    let headline = model_runs
        .iter()
        .find(|r| r.points == 20_000)
        .or(model_runs.first())
        .map_or(0.0, |r| r.model_gflop_per_request);
    let report = Report {
        machine: Machine {
            cpus: std::thread::available_parallelism().map_or(0, |n| n.get()),
            rayon_threads: rayon::current_num_threads(),
            load_start: machine_start,
            load_end: process::load_average(),
        },
        weights,
        untrained,
        preset: cfg.preset.clone(),
        variant: cfg.variant.to_string(),
        matmul_gflops: floor.matmul_gflops,
        matmul_gflops_1024: floor.matmul_gflops_1024,
        floor_shapes: floor.shapes.clone(),
        model_gflop_per_request: headline,
        model: model_runs,
        rss_mb: process::peak_rss_mb(),
    };
    say(
        json,
        &format!(
            "peak RSS {:.0} MiB  [{}]",
            report.rss_mb.unwrap_or(0.0),
            load_note()
        ),
    );
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    }
    Ok(())
}
