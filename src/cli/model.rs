//! `occugrasp model`: inspect, create and smoke-run weight files.
//!
//! - `model info WEIGHTS`: preset, config, parameter count, estimated FLOPs
//!   per 20,000-point cloud.
//! - `model init --preset cpu --variant full --seed S --out FILE`: seeded weights.
//! - `model run [--weights FILE | --preset P] [--points N]`: one forward on a
//!   synthetic table scene; prints grasp and query-voxel counts, per-stage
//!   times and peak memory (the "paper preset runs" check).
//! - `model heads WEIGHTS [--scenes K]`: how varied the heads' outputs are
//!   over the grasp points of K synthetic table scenes (distinct approach
//!   directions, score range): a weight file with dead heads shows one
//!   approach per scene.

use std::path::PathBuf;
use std::time::Instant;

use clap::Subcommand;

use crate::model::flops::ASSUMED_QUERIES_PER_POINT;
use crate::model::{Config, GraspNet, Readout, Variant, synthetic};

/// Arguments of `occugrasp model`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Print preset, config, parameter count and estimated FLOPs of a weight file.
    Info {
        /// The safetensors weight file.
        weights: PathBuf,
        /// Points per cloud for the FLOP estimate.
        #[arg(long, default_value_t = 20_000)]
        points: usize,
    },
    /// Write freshly initialised (seeded) weights.
    Init {
        #[arg(long, default_value = "cpu")]
        preset: String,
        #[arg(long, default_value = "full")]
        variant: Variant,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
    },
    /// One forward on a synthetic table scene (weights from a file, or a
    /// seeded preset); prints counts, stage times and peak memory.
    Run {
        #[arg(long)]
        weights: Option<PathBuf>,
        #[arg(long, default_value = "cpu")]
        preset: String,
        #[arg(long, default_value = "full")]
        variant: Variant,
        #[arg(long, default_value_t = 20_000)]
        points: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Forwards to run (the first is reported separately as warm-up).
        #[arg(long, default_value_t = 1)]
        repeat: usize,
    },
    /// Distinct approach directions and score range of the grasps on
    /// seeded synthetic table scenes (one approach: dead view heads).
    Heads {
        weights: PathBuf,
        #[arg(long, default_value_t = 4)]
        scenes: u64,
        #[arg(long, default_value_t = 20_000)]
        points: usize,
    },
}

/// Runs `occugrasp model`.
pub fn run(args: Args) -> anyhow::Result<()> {
    match args.command {
        Command::Info { weights, points } => {
            let net = GraspNet::load(&weights)?;
            print_info(&net, points)
        }
        Command::Init {
            preset,
            variant,
            seed,
            out,
        } => {
            let config = Config::preset(&preset)?.with_variant(variant);
            let net = GraspNet::new(config, seed)?;
            net.save(&out)?;
            super::print_stdout(&format!(
                "wrote {} ({} parameters, preset {preset}, variant {variant}, seed {seed})\n",
                out.display(),
                net.parameter_count()
            ))
        }
        Command::Run {
            weights,
            preset,
            variant,
            points,
            seed,
            repeat,
        } => {
            let net = match weights {
                Some(w) => GraspNet::load(w)?,
                None => GraspNet::new(Config::preset(&preset)?.with_variant(variant), seed)?,
            };
            print_info(&net, points)?;
            let cloud = synthetic::table_scene(points, seed);
            for i in 0..repeat.max(1) {
                let t = Instant::now();
                let out = net.infer(&[&cloud], seed)?;
                let ms = t.elapsed().as_secs_f64() * 1e3;
                let inf = &out[0];
                let queries = inf.occupancy.as_ref().map_or(0, |o| o.centres.len());
                let occupied = inf
                    .occupancy
                    .as_ref()
                    .map_or(0, |o| o.probability.iter().filter(|&&p| p >= 0.5).count());
                let stages: Vec<String> = inf
                    .stage_ms
                    .iter()
                    .map(|(n, t)| format!("{n} {t:.1}"))
                    .collect();
                super::print_stdout(&format!(
                    "run {i}: {ms:.1} ms, {} grasps of {} grasp points, {queries} query voxels ({occupied} p>=0.5); stages ms: {}\n",
                    inf.grasps.len(),
                    inf.grasp_points,
                    stages.join(", ")
                ))?;
            }
            if let Some(kb) = peak_rss_kib() {
                super::print_stdout(&format!("peak RSS {:.1} MiB\n", kb as f64 / 1024.0))?;
            }
            Ok(())
        }
        Command::Heads {
            weights,
            scenes,
            points,
        } => {
            // The head's own outputs: one arg-max grasp per point, unweighted.
            let net = GraspNet::load(&weights)?.with_readout(Readout::PAPER)?;
            let (mut approaches, mut range) = (0.0, 0.0);
            for seed in 0..scenes {
                let cloud = synthetic::table_scene(points, seed);
                let inference = &net.infer(&[&cloud], seed)?[0];
                let spread = inference.head_spread();
                super::print_stdout(&format!(
                    "scene {seed}: {} grasps, {} distinct approaches, score range {:.4}\n",
                    inference.grasps.len(),
                    spread.distinct_approaches,
                    spread.score_range
                ))?;
                approaches += spread.distinct_approaches as f64;
                range += spread.score_range as f64;
            }
            let n = scenes.max(1) as f64;
            super::print_stdout(&format!(
                "mean: {:.1} distinct approaches, score range {:.4}\n",
                approaches / n,
                range / n
            ))
        }
    }
}

fn print_info(net: &GraspNet, points: usize) -> anyhow::Result<()> {
    let c = net.config();
    super::print_stdout(&format!(
        "preset: {}\nvariant: {}\nparameters: {}\n\
         estimated forward GFLOP per {points}-point cloud: {:.2} (assuming {ASSUMED_QUERIES_PER_POINT} query voxels per grasp point)\n\
         config: {}\n",
        c.preset,
        c.variant,
        net.parameter_count(),
        net.flops_per_cloud(points, ASSUMED_QUERIES_PER_POINT) / 1e9,
        serde_json::to_string(c)?
    ))
}

/// Peak resident set size of this process (Linux `VmHWM`), KiB.
fn peak_rss_kib() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}
