//! `occugrasp train`: train a preset and variant on the synthetic benchmark
//! (resumable), plot a run's loss curves, or export a checkpoint's weights
//! as a compact shipped model.

use std::path::PathBuf;

/// Arguments of `occugrasp train` (boxed: the CLI's command enum stays small).
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub options: Box<Options>,
}

/// The options of `occugrasp train`.
#[derive(Debug, clap::Args)]
pub struct Options {
    /// Run directory: checkpoint `last.safetensors`, `losses.csv`,
    /// `validation.csv`, `run.json`, `curves.png`.
    #[arg(long, default_value = "checkpoints/cpu-full")]
    pub run_dir: PathBuf,
    /// Only draw `RUN_DIR/curves.png` from the run's CSV logs and print the
    /// final losses (mean of the last 50 steps), then exit.
    #[arg(long)]
    pub plot: bool,
    /// Only write the checkpoint's weights to this file (compact, f16), then exit.
    #[arg(long, value_name = "WEIGHTS")]
    pub export: Option<PathBuf>,
    /// With `--export`: write the element-wise mean of these weight files
    /// (snapshots of one run, one config) instead of the checkpoint.
    #[arg(long, value_name = "WEIGHTS", num_args = 1.., requires = "export")]
    pub average: Vec<PathBuf>,
    /// With `--export`: write the checkpoint's moving average of the weights
    /// (kept by `--ema-decay`) instead of its weights.
    #[arg(long, requires = "export", conflicts_with = "average")]
    pub ema: bool,
    /// Only print the AP of this weight file on the fixed seeded scene of the
    /// shipped-weights test (2 views), then exit.
    #[arg(long, value_name = "WEIGHTS")]
    pub fixed_scene_ap: Option<PathBuf>,
    /// Continue from `RUN_DIR/last.safetensors` (same settings required).
    #[arg(long)]
    pub resume: bool,
    /// Start a new run from another run's checkpoint: its weights, optimizer
    /// state, step and RNG, under this run's settings (the tensors must
    /// match). Ignored once `RUN_DIR` has a checkpoint of its own.
    #[arg(long, value_name = "CHECKPOINT")]
    pub warm_start: Option<PathBuf>,
    /// Model preset (`cpu`, `paper`, `tiny`).
    #[arg(long, default_value = "cpu")]
    pub preset: String,
    /// `full` or `no_occupancy`.
    #[arg(long, default_value = "full")]
    pub variant: String,
    /// Full variant: the grasp decoder also reads GSNet's crop feature (an
    /// experiment beside the paper's model; part of the run's config).
    #[arg(long)]
    pub grasp_crop: bool,
    /// Full variant: the shape encoder's last layer groups all points about
    /// the grasp point (PointNet++'s group-all), so the shape feature sees
    /// the shape's position in the gripper frame (part of the run's config).
    #[arg(long)]
    pub group_all_at_origin: bool,
    /// Leaky-ReLU hidden layers and zeroed output layers in the view,
    /// refinement and grasp heads, so their units cannot die (part of the
    /// run's config; every run should use it, see `Config::live_heads`).
    #[arg(long)]
    pub live_heads: bool,
    /// Full variant: refined view scores = first view scores (gradient
    /// stopped) + the refinement head's output (part of the run's config).
    #[arg(long)]
    pub residual_refinement: bool,
    /// A head corrects each (angle, depth) bin's score and width from how
    /// its gripper slab lies over the predicted occupancy (`no_occupancy`:
    /// the observed one, a voxel holding a cloud point; `model::contact`;
    /// part of the run's config). Warm-starting from a run without it
    /// starts the head at zero, the same model.
    #[arg(long)]
    pub contact_features: bool,
    /// With `--contact-features`: a second head corrects each angle's bins
    /// from its gripper slab's occupancy profile (1 cm cells along the
    /// approach and across the closing axis; part of the run's config),
    /// starting at zero like the first.
    #[arg(long)]
    pub contact_profile: bool,
    /// Training dataset directories (`occugrasp synth` output).
    #[arg(long, num_args = 1.., default_value = "data/train")]
    pub data: Vec<PathBuf>,
    /// Number of library objects the datasets were made from.
    #[arg(long, default_value_t = 24)]
    pub objects: usize,
    /// Seed of the object library the datasets were made from.
    #[arg(long, default_value_t = 0)]
    pub library_seed: u64,
    /// Label cache directory.
    #[arg(long, default_value = "data/cache")]
    pub cache: PathBuf,
    /// Query voxels sampled per view for the occupancy loss (paper: 15,000).
    #[arg(long, default_value_t = crate::train::objective::PAPER_QUERY_SAMPLE)]
    pub max_queries: usize,
    /// Train without GSNet's mirror / rotation augmentation.
    #[arg(long)]
    pub no_augment: bool,
    /// Held-out dataset for validation during training (none: no validation).
    #[arg(long)]
    pub val_data: Option<PathBuf>,
    /// Views of `--val-data` used per validation.
    #[arg(long, default_value_t = 4)]
    pub val_views: usize,
    /// Validate every this many steps (0 = only at the end of a stretch).
    #[arg(long, default_value_t = 250)]
    pub validate_every: u64,
    /// Total optimizer steps of the run (over every stretch).
    #[arg(long, default_value_t = 20_000)]
    pub steps: u64,
    /// Stop this stretch after this many minutes (then checkpoint).
    #[arg(long)]
    pub minutes: Option<f64>,
    /// Seed of initialisation, shuffling, augmentation and sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Weight of the occupancy loss L_o (the paper's 1; the other weights
    /// stay the paper's: 10 affordance, 100 view, 10 grasp).
    #[arg(long, default_value_t = 1.0)]
    pub occupancy_weight: f64,
    /// Weight of the listwise ranking term on score × graspness (not the
    /// paper's; 0 = off). Its values are logged in the `rank` column.
    #[arg(long, default_value_t = 0.0)]
    pub rank_weight: f64,
    /// Full variant: the shape features select from the sampled query
    /// voxels' true occupancy instead of the predicted one (teacher forcing;
    /// a diagnostic run, evaluated with `occugrasp eval --occupancy-input
    /// true`). The occupancy head still learns from L_o.
    #[arg(long)]
    pub teacher_occupancy: bool,
    /// Samples per optimizer step, their gradients averaged (gradient
    /// accumulation: batch k at the memory of batch 1). `--steps` counts
    /// optimizer steps; the lr decay counts epochs of samples.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=64))]
    pub samples_per_step: u32,
    /// Adam learning rate.
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    /// `PREFIX=FACTOR`: parameters whose name starts with PREFIX train at
    /// FACTOR × the lr (e.g. `contact=10` for a head new to a warm start;
    /// repeatable, first match wins; part of the run's settings).
    #[arg(long, value_name = "PREFIX=FACTOR", value_parser = parse_lr_scale)]
    pub lr_scale: Vec<(String, f64)>,
    /// Learning-rate decay per epoch (lr · decay^epoch).
    #[arg(long, default_value_t = 0.95)]
    pub lr_decay: f64,
    /// Keep an exponential moving average of the weights with this decay
    /// (e.g. 0.999: about the last 1,000 steps) in the checkpoint; export it
    /// with `--export --ema`. Give it on every stretch: a stretch without it
    /// drops the average. Resuming a checkpoint without one starts it at the
    /// current weights.
    #[arg(long, value_name = "DECAY")]
    pub ema_decay: Option<f64>,
    /// Minutes between checkpoints.
    #[arg(long, default_value_t = 10.0)]
    pub checkpoint_minutes: f64,
    /// Samples the loader thread prepares ahead.
    #[arg(long, default_value_t = 2)]
    pub prefetch: usize,
    /// No progress bar (logs only).
    #[arg(long)]
    pub no_progress: bool,
}

/// Runs `occugrasp train`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let args = *args.options;
    if args.plot {
        use crate::train::curves::{FINAL_LOSS_STEPS, final_losses, plot_run};
        let out = plot_run(&args.run_dir, None)?;
        println!("wrote {}", out.display());
        let last = final_losses(&args.run_dir, FINAL_LOSS_STEPS)?;
        let terms: Vec<String> = last
            .means
            .iter()
            .map(|(n, v)| format!("{n} {v:.4}"))
            .collect();
        println!(
            "final losses (mean of steps {}–{}): {}",
            last.first_step,
            last.last_step,
            terms.join(", ")
        );
        return Ok(());
    }
    if let Some(weights) = &args.fixed_scene_ap {
        let ap = crate::train::shipped::fixed_scene_ap(weights, 2)?;
        println!("{}: fixed-scene AP {ap:.3}", weights.display());
        return Ok(());
    }
    crate::train::session::run(&args)
}

/// Parses `--lr-scale PREFIX=FACTOR` (a positive, finite factor).
fn parse_lr_scale(s: &str) -> Result<(String, f64), String> {
    let (prefix, factor) = s
        .split_once('=')
        .ok_or_else(|| format!("`{s}`: expected PREFIX=FACTOR"))?;
    let factor: f64 = factor.parse().map_err(|e| format!("`{s}`: factor: {e}"))?;
    if prefix.is_empty() || !(factor.is_finite() && factor > 0.0) {
        return Err(format!("`{s}`: need a prefix and a positive factor"));
    }
    Ok((prefix.to_string(), factor))
}

#[cfg(test)]
mod tests {
    use super::parse_lr_scale;

    #[test]
    fn lr_scales_parse_as_prefix_and_positive_factor() {
        assert_eq!(parse_lr_scale("contact=10"), Ok(("contact".into(), 10.0)));
        for bad in [
            "contact",
            "=2",
            "contact=0",
            "contact=-1",
            "contact=x",
            "contact=inf",
        ] {
            assert!(parse_lr_scale(bad).is_err(), "{bad}");
        }
    }
}
