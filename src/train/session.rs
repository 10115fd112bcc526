//! `occugrasp train` end to end: the benchmark files ([`super::data`]), the
//! network's training step ([`super::objective`]) and validation with the
//! evaluator, run by the loop of [`super::trainer`]; plus `--export`, which
//! turns a checkpoint into a compact (f16) weight file.
//!
//! The run directory holds `last.safetensors` (the checkpoint), `losses.csv`,
//! `validation.csv`, `run.json` (settings and one record per stretch) and,
//! after `--plot`, `curves.png`.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use candle_core::DType;

use super::adam::AdamParams;
use super::data::{SplitData, TrainSet};
use super::loss::LossWeights;
use super::objective::GraspObjective;
use super::trainer::{Figures, LoopSettings, Summary, train};
use crate::cli::train::Options;
use crate::eval::planners::ModelPlanner;
use crate::eval::run::evaluate_dataset;
use crate::model::{Config, GraspNet, Variant};

/// Checkpoint file name inside a run directory.
pub const CHECKPOINT: &str = "last.safetensors";

/// AP, AP_0.8, AP_0.4 (in %, as the evaluator reports them) and, for the full
/// model, IoU and F1 of the first `views` views of `split`.
pub fn validate(net: &GraspNet, split: &SplitData, views: usize) -> anyhow::Result<Figures> {
    let mut planner = ModelPlanner::new(net, 0);
    let r = evaluate_dataset(
        &split.dir,
        split.source.as_ref(),
        &mut planner,
        views,
        &|| {},
    )?;
    let mut figures = vec![
        ("ap".to_string(), r.ap.ap()),
        ("ap_0.8".to_string(), r.ap.ap_at(0.8)),
        ("ap_0.4".to_string(), r.ap.ap_at(0.4)),
    ];
    if net.config().variant == Variant::Full {
        figures.push(("iou".to_string(), r.occupancy.iou()));
        figures.push(("f1".to_string(), r.occupancy.f1()));
    }
    Ok(figures)
}

fn model_config(args: &Options) -> anyhow::Result<Config> {
    let variant: Variant = args.variant.parse()?;
    let config = Config {
        grasp_crop: args.grasp_crop,
        group_all_at_origin: args.group_all_at_origin,
        live_heads: args.live_heads,
        residual_refinement: args.residual_refinement,
        contact_features: args.contact_features,
        contact_profile: args.contact_profile,
        ..Config::preset(&args.preset)?.with_variant(variant)
    };
    // Before the (slow) data opening; `GraspNet::new` checks it again.
    config.validate()?;
    Ok(config)
}

/// The paper's loss weights with the occupancy and ranking weights from `args`.
fn loss_weights(args: &Options) -> LossWeights {
    LossWeights {
        occupancy: args.occupancy_weight,
        rank: args.rank_weight,
        ..LossWeights::default()
    }
}

/// What identifies a run: a resumed stretch must match it exactly.
fn run_identity(args: &Options, config: &Config, set: &TrainSet) -> serde_json::Value {
    let data: Vec<serde_json::Value> = set
        .splits
        .iter()
        .map(|s| {
            serde_json::json!({
                "dir": s.dir,
                "split": s.manifest.split,
                "scenes": s.manifest.scenes,
                "views": s.manifest.views,
                "seed": s.manifest.seed,
            })
        })
        .collect();
    let mut identity = serde_json::json!({
        "config": config,
        "data": data,
        "objects": args.objects,
        "library_seed": args.library_seed,
        "seed": args.seed,
        "lr": args.lr,
        "lr_decay": args.lr_decay,
        "max_queries": args.max_queries,
        "augment": !args.no_augment,
        "loss_weights": loss_weights(args),
    });
    // Only settings that differ from the earlier runs' are named, so their
    // identities stay as written.
    if let Some(from) = &args.warm_start {
        identity["warm_start"] = serde_json::json!(from);
    }
    if args.samples_per_step != 1 {
        identity["samples_per_step"] = serde_json::json!(args.samples_per_step);
    }
    if args.teacher_occupancy {
        identity["teacher_occupancy"] = serde_json::json!(true);
    }
    if !args.lr_scale.is_empty() {
        identity["lr_scales"] = serde_json::json!(args.lr_scale);
    }
    identity
}

/// Appends this stretch to `run.json` (created with the settings).
fn record_stretch(
    dir: &Path,
    identity: &serde_json::Value,
    summary: &Summary,
    threads: &str,
) -> anyhow::Result<()> {
    let path = dir.join("run.json");
    let mut record: serde_json::Value = if path.exists() {
        serde_json::from_str(&std::fs::read_to_string(&path)?)
            .with_context(|| format!("parsing {}", path.display()))?
    } else {
        serde_json::json!({ "settings": identity, "stretches": [] })
    };
    let stretch = serde_json::json!({
        "first_step": summary.first_step,
        "last_step": summary.last_step,
        "wall_seconds": summary.wall_seconds,
        "seconds_per_step": summary.wall_seconds / (summary.last_step - summary.first_step).max(1) as f64,
        "rayon_threads": threads,
        "skipped_non_finite": summary.skipped_non_finite,
        "recent_losses": summary.recent,
        "validation": summary.last_validation.as_ref().map(|f| f.iter().map(|(k, v)| (k.clone(), serde_json::Value::from(*v))).collect::<serde_json::Map<_, _>>()),
    });
    record["stretches"]
        .as_array_mut()
        .context("run.json: `stretches` is not a list")?
        .push(stretch);
    record["total_steps"] = summary.last_step.into();
    record["total_wall_seconds"] = summary.total_wall_seconds.into();
    let text = serde_json::to_string_pretty(&record)?;
    super::checkpoint::write_atomically(&path, |tmp| Ok(std::fs::write(tmp, text)?))
}

/// Runs one training stretch (or `--export`) as `args` describe.
pub fn run(args: &Options) -> anyhow::Result<()> {
    if let Some(out) = &args.export {
        if !args.average.is_empty() {
            return export_average(&args.average, out);
        }
        return export(&args.run_dir.join(CHECKPOINT), out, args.ema);
    }
    for (flag, weight) in [
        ("--occupancy-weight", args.occupancy_weight),
        ("--rank-weight", args.rank_weight),
    ] {
        anyhow::ensure!(
            weight.is_finite() && weight >= 0.0,
            "{flag} must be finite and ≥ 0, got {weight}"
        );
    }
    let config = model_config(args)?;
    anyhow::ensure!(
        !args.teacher_occupancy || config.variant == Variant::Full,
        "--teacher-occupancy needs the full variant"
    );
    let splits = args
        .data
        .iter()
        .map(|d| SplitData::open(d, args.objects, args.library_seed, &args.cache))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let set = Arc::new(TrainSet::new(splits, config.num_points));
    anyhow::ensure!(!set.is_empty(), "the training directories hold no views");
    let identity = run_identity(args, &config, &set);
    let validation = match &args.val_data {
        Some(dir) => Some(SplitData::open(
            dir,
            args.objects,
            args.library_seed,
            &args.cache,
        )?),
        None => None,
    };
    let net = GraspNet::new(config.clone(), args.seed)?;
    println!(
        "training {} / {}: {} parameters, {} training views, steps to {}",
        config.preset,
        config.variant,
        net.parameter_count(),
        set.len(),
        args.steps
    );
    let mut objective = GraspObjective::new(net, args.max_queries);
    objective.rank_term = args.rank_weight > 0.0;
    objective.teacher_occupancy = args.teacher_occupancy;
    let settings = LoopSettings {
        steps: args.steps,
        time_budget: args.minutes.map(|m| Duration::from_secs_f64(m * 60.0)),
        seed: args.seed,
        adam: AdamParams {
            lr: args.lr,
            ..AdamParams::default()
        },
        lr_decay: args.lr_decay,
        loss_weights: loss_weights(args),
        checkpoint: args.run_dir.join(CHECKPOINT),
        checkpoint_interval: Duration::from_secs_f64(args.checkpoint_minutes * 60.0),
        loss_log: args.run_dir.join("losses.csv"),
        validation_log: args.run_dir.join("validation.csv"),
        validate_every: args.validate_every,
        prefetch: args.prefetch,
        progress_bar: !args.no_progress,
        run: identity.clone(),
        warm_start: args.warm_start.clone(),
        samples_per_step: args.samples_per_step as usize,
        ema_decay: args.ema_decay,
        lr_scales: args.lr_scale.clone(),
    };
    let loader_set = set.clone();
    let augment = !args.no_augment;
    let prepare = move |index: usize, rng: &mut rand_chacha::ChaCha8Rng| {
        loader_set.prepare(index, rng, augment)
    };
    let val_views = args.val_views;
    let mut validate_fn = |o: &mut GraspObjective| -> anyhow::Result<Figures> {
        let split = validation.as_ref().context("no validation data")?;
        o.net.refresh_inference_weights()?;
        validate(&o.net, split, val_views)
    };
    let validator: Option<super::trainer::Validator<'_, GraspObjective>> =
        if args.val_data.is_some() {
            Some(&mut validate_fn)
        } else {
            None
        };
    let summary = train(
        &mut objective,
        &settings,
        set.len(),
        prepare,
        validator,
        args.resume,
    )?;
    let threads = std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "default".into());
    record_stretch(&args.run_dir, &identity, &summary, &threads)?;
    println!(
        "steps {}..{} in {:.0} s ({:.2} s/step); total {:.0} s; recent losses {:?}; validation {:?}",
        summary.first_step,
        summary.last_step,
        summary.wall_seconds,
        summary.wall_seconds / (summary.last_step - summary.first_step).max(1) as f64,
        summary.total_wall_seconds,
        summary.recent,
        summary.last_validation
    );
    Ok(())
}

/// Writes the mean of weight files (snapshots of one run) as an f16 weight
/// file.
pub fn export_average(inputs: &[PathBuf], out: &Path) -> anyhow::Result<()> {
    let nets = inputs
        .iter()
        .map(GraspNet::load)
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mean = GraspNet::average(&nets, DType::F16).with_context(|| {
        let names: Vec<String> = inputs.iter().map(|p| p.display().to_string()).collect();
        format!("averaging {}", names.join(", "))
    })?;
    save_creating_dir(&mean, out)?;
    println!(
        "wrote {} (f16), the mean of {} weight files",
        out.display(),
        nets.len()
    );
    Ok(())
}

/// Writes the checkpoint's weights, or with `ema` their moving average, as an
/// f16 weight file (the model loader converts back to f32), with the config
/// in its header.
pub fn export(checkpoint: &Path, out: &Path, ema: bool) -> anyhow::Result<()> {
    let saved = super::checkpoint::load(checkpoint)?;
    anyhow::ensure!(
        !ema || !saved.ema.is_empty(),
        "{} holds no weight average (train with --ema-decay)",
        checkpoint.display()
    );
    let config: Config =
        serde_json::from_value(saved.meta.run["config"].clone()).with_context(|| {
            format!(
                "{}: no model config in its run settings",
                checkpoint.display()
            )
        })?;
    let compact = GraspNet::new_with_dtype(config, 0, DType::F16)?;
    let weights = if ema { &saved.ema } else { &saved.params };
    super::checkpoint::restore_params(compact.vars(), weights)?;
    save_creating_dir(&compact, out)?;
    println!(
        "wrote {} (f16) from step {} of {}{}",
        out.display(),
        saved.meta.step,
        checkpoint.display(),
        if ema { " (weight average)" } else { "" }
    );
    Ok(())
}

/// Saves `net` to `out`, creating `out`'s directory first.
fn save_creating_dir(net: &GraspNet, out: &Path) -> anyhow::Result<()> {
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    net.save(out)
}
