//! The training loop, independent of what is trained: schedule → loader →
//! loss → backward → Adam, with the learning-rate decay, checkpoints every
//! interval and at the end, CSV logs, a progress bar and periodic validation.
//!
//! A run is resumable at any moment: the checkpoint holds the weights, the
//! Adam moments, the step and the trainer's RNG; every sample is a function
//! of (seed, step) (see [`super::loader`]); the logs are cut back to the
//! checkpoint's step. So a run resumed from step s continues exactly as the
//! uninterrupted run would have, and a kill loses at most one interval.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use candle_core::Var;
use candle_core::backprop::GradStore;
use indicatif::{ProgressBar, ProgressStyle};
use rand_chacha::ChaCha8Rng;

use super::adam::{Adam, AdamParams};
use super::checkpoint::{self, CheckpointMeta, RngState};
use super::ema::Ema;
use super::loader::{self, Loader, Schedule};
use super::log::CsvLog;
use super::loss::{LossParts, LossValues, LossWeights};

/// What the loop trains: its parameters and the loss of one sample.
pub trait Objective {
    type Sample: Send + 'static;
    /// Every parameter by name (batch-norm statistics included: they are
    /// saved, and Adam skips them as they get no gradient).
    fn vars(&self) -> BTreeMap<String, Var>;
    /// The loss parts of one sample; `rng` is the trainer's stream.
    fn loss(&mut self, sample: &Self::Sample, rng: &mut ChaCha8Rng) -> anyhow::Result<LossParts>;
}

/// Validation figures at a step, by name.
pub type Figures = Vec<(String, f64)>;

/// Computes the validation figures of the current weights.
pub type Validator<'a, O> = &'a mut dyn FnMut(&mut O) -> anyhow::Result<Figures>;

/// How the loop runs.
#[derive(Clone, Debug)]
pub struct LoopSettings {
    /// Stop after this many optimizer steps in total (all stretches).
    pub steps: u64,
    /// Stop this stretch after this much wall time (then checkpoint).
    pub time_budget: Option<Duration>,
    pub seed: u64,
    pub adam: AdamParams,
    /// lr = adam.lr · lr_decay^epoch (GSNet: 0.95).
    pub lr_decay: f64,
    pub loss_weights: LossWeights,
    /// Checkpoint file, rewritten every `checkpoint_interval` and at the end.
    pub checkpoint: PathBuf,
    pub checkpoint_interval: Duration,
    /// Per-step loss CSV and per-validation CSV.
    pub loss_log: PathBuf,
    pub validation_log: PathBuf,
    /// Validate every this many steps (0 = never), and at the end.
    pub validate_every: u64,
    /// Samples prepared ahead by the loader thread.
    pub prefetch: usize,
    pub progress_bar: bool,
    /// The run's settings; stored in checkpoints, and a resumed run must match.
    pub run: serde_json::Value,
    /// A new run starts from this checkpoint of another run (weights,
    /// optimizer, step, RNG, wall time) instead of its seed; its settings
    /// may differ, its tensors may not. Unused when resuming an own checkpoint.
    pub warm_start: Option<PathBuf>,
    /// Samples per optimizer step: their gradients are averaged before the
    /// update (gradient accumulation; 1 = one sample per step, the runs so
    /// far). The loader and the lr decay count samples, so a step reads
    /// samples `step·k .. step·k + k` of the schedule.
    pub samples_per_step: usize,
    /// Keep a moving average of the weights with this decay (in the
    /// checkpoint; not part of `run`: it never changes the training).
    pub ema_decay: Option<f64>,
    /// `(name prefix, factor)`: those parameters train at factor × lr
    /// ([`Adam::set_lr_scales`]; part of `run`).
    pub lr_scales: Vec<(String, f64)>,
}

/// What a stretch did.
#[derive(Clone, Debug, PartialEq)]
pub struct Summary {
    pub first_step: u64,
    pub last_step: u64,
    pub wall_seconds: f64,
    /// Total over every stretch.
    pub total_wall_seconds: f64,
    pub skipped_non_finite: u64,
    /// Mean of each term over the last (up to) 50 steps of this stretch.
    pub recent: LossValues,
    pub last_validation: Option<Figures>,
}

/// The header of the loss CSV; the `rank` column only for a run with the
/// ranking term (so the earlier runs' logs keep their header and resume).
pub fn loss_header(rank: bool) -> Vec<&'static str> {
    let mut header = vec!["step", "epoch", "lr", "seconds"];
    header.extend(LossValues::COLUMNS);
    if !rank {
        header.pop();
    }
    header
}

/// Runs (or resumes) training. `prepare(sample, rng)` builds the sample of
/// dataset index `sample` on the loader thread; `validate` computes the
/// validation figures.
pub fn train<O: Objective>(
    objective: &mut O,
    settings: &LoopSettings,
    dataset_len: usize,
    prepare: impl Fn(usize, &mut ChaCha8Rng) -> anyhow::Result<O::Sample> + Send + 'static,
    mut validate: Option<Validator<'_, O>>,
    resume: bool,
) -> anyhow::Result<Summary> {
    let vars = objective.vars();
    let mut adam = Adam::new(&vars, settings.adam)?;
    adam.set_lr_scales(&settings.lr_scales);
    let mut rng = loader::step_rng(settings.seed, loader::TRAINER_STREAM);
    let (mut step, mut previous_wall) = (0u64, 0f64);
    let mut saved_ema = BTreeMap::new();
    let own = resume && settings.checkpoint.exists();
    let start_from = if own {
        Some(&settings.checkpoint)
    } else {
        settings.warm_start.as_ref()
    };
    if let Some(path) = start_from {
        let mut saved = checkpoint::load(path)?;
        anyhow::ensure!(
            !own || saved.meta.run == settings.run,
            "{} was written by a run with other settings:\n  saved: {}\n  now:   {}",
            path.display(),
            saved.meta.run,
            settings.run
        );
        if !own {
            let new = checkpoint::add_new_params(&mut saved, &vars)?;
            if !new.is_empty() {
                tracing::info!(
                    ?new,
                    "parameters new to this run start from their initial values"
                );
            }
        }
        checkpoint::restore_params(&vars, &saved.params)
            .with_context(|| format!("starting from {}", path.display()))?;
        adam.load_state(saved.moments)?;
        rng = saved.meta.rng.restore()?;
        step = saved.meta.step;
        previous_wall = saved.meta.wall_seconds;
        saved_ema = saved.ema;
        anyhow::ensure!(
            own || step < settings.steps,
            "{} is at step {step}, not before --steps {}",
            path.display(),
            settings.steps
        );
        tracing::info!(step, own, "started from {}", path.display());
    } else if resume {
        tracing::info!(
            "no checkpoint at {}; starting fresh",
            settings.checkpoint.display()
        );
    }
    let mut ema = match settings.ema_decay {
        Some(decay) if saved_ema.is_empty() => Some(Ema::new(&vars, decay)?),
        Some(decay) => Some(Ema::restore(&vars, decay, saved_ema)?),
        None => {
            if !saved_ema.is_empty() {
                tracing::warn!("the checkpoint's weight average is dropped (no EMA decay given)");
            }
            None
        }
    };
    let resume_step = (step > 0).then_some(step);
    let with_rank = settings.loss_weights.rank > 0.0;
    let header = loss_header(with_rank);
    let mut loss_log = CsvLog::open(&settings.loss_log, &header, resume_step)?;
    let mut validation_log: Option<CsvLog> = None;

    let per_step = settings.samples_per_step;
    anyhow::ensure!(per_step >= 1, "samples per step must be at least 1");
    let slots = per_step as u64;
    let schedule = Schedule::new(settings.seed, dataset_len);
    let loader = Loader::spawn(
        schedule.clone(),
        step * slots,
        settings.steps * slots,
        settings.prefetch,
        prepare,
    )?;
    let bar = progress_bar(settings, step);
    let first_step = step;
    let started = Instant::now();
    let mut last_checkpoint = Instant::now();
    let mut recent: Vec<LossValues> = Vec::new();
    let mut skipped = 0u64;
    let mut consecutive_bad = 0u32;
    let mut last_validation = None;
    let mut validated_at = step;

    let save = |step: u64,
                adam: &Adam,
                ema: Option<&Ema>,
                rng: &ChaCha8Rng,
                wall: f64|
     -> anyhow::Result<()> {
        let meta = CheckpointMeta {
            format: checkpoint::FORMAT.into(),
            step,
            rng: RngState::capture(rng),
            adam_steps: checkpoint::adam_steps(adam),
            wall_seconds: wall,
            run: settings.run.clone(),
        };
        checkpoint::save(&settings.checkpoint, &vars, adam, ema, &meta)
    };

    while step < settings.steps {
        if settings
            .time_budget
            .is_some_and(|budget| started.elapsed() >= budget)
        {
            break;
        }
        let epoch = schedule.epoch(step * slots);
        adam.params.lr = settings.adam.lr * settings.lr_decay.powi(epoch as i32);
        let t0 = Instant::now();
        let mut grads: Option<GradStore> = None;
        let mut finite = Vec::with_capacity(per_step);
        let mut last = None;
        for slot in step * slots..(step + 1) * slots {
            let prepared = loader.next().context("the loader stopped early")?;
            anyhow::ensure!(
                prepared.step == slot,
                "loader delivered sample slot {} for slot {slot}",
                prepared.step
            );
            let sample = prepared
                .item
                .with_context(|| format!("preparing sample {} for step {step}", prepared.sample))?;
            let parts = objective.loss(&sample, &mut rng)?;
            let total = parts.total(&settings.loss_weights)?;
            let values = parts.values(&total)?;
            last = Some(values);
            if values.total.is_finite() {
                let scaled = if per_step > 1 {
                    (total / per_step as f64)?
                } else {
                    total
                };
                let sample_grads = scaled.backward()?;
                grads = Some(match grads {
                    None => sample_grads,
                    Some(sum) => add_grads(sum, &sample_grads, &vars)?,
                });
                finite.push(values);
                consecutive_bad = 0;
            } else {
                skipped += 1;
                consecutive_bad += 1;
                tracing::warn!(step, "non-finite loss {:?}; sample skipped", values);
                anyhow::ensure!(
                    consecutive_bad < 20,
                    "20 non-finite losses in a row at step {step}; stopping"
                );
            }
        }
        if let Some(grads) = &grads {
            adam.step(grads)?;
            if let Some(ema) = &mut ema {
                ema.update(&vars)?;
            }
        }
        // The step's row: the mean over its finite samples (the last
        // sample's values when none was finite).
        let values = if finite.is_empty() {
            last.expect("a step reads at least one sample")
        } else {
            mean_values(&finite)
        };
        step += 1;
        let seconds = t0.elapsed().as_secs_f64();
        let mut row = vec![epoch as f64, adam.params.lr, seconds];
        row.extend(values.to_array().iter().map(|&v| v as f64));
        row.truncate(header.len() - 1);
        loss_log.row(step, &row)?;
        recent.push(values);
        if recent.len() > 50 {
            recent.remove(0);
        }
        bar.set_position(step);
        bar.set_message(format!("loss {:.3} ({:.2} s/step)", values.total, seconds));

        let due = settings.validate_every > 0 && step % settings.validate_every == 0;
        if due && let Some(validate) = validate.as_deref_mut() {
            last_validation = Some(run_validation(
                validate,
                objective,
                step,
                resume_step,
                settings,
                &mut validation_log,
                &bar,
            )?);
            validated_at = step;
        }
        if last_checkpoint.elapsed() >= settings.checkpoint_interval {
            save(
                step,
                &adam,
                ema.as_ref(),
                &rng,
                previous_wall + started.elapsed().as_secs_f64(),
            )?;
            last_checkpoint = Instant::now();
        }
    }
    if validated_at != step
        && let Some(validate) = validate
    {
        last_validation = Some(run_validation(
            validate,
            objective,
            step,
            resume_step,
            settings,
            &mut validation_log,
            &bar,
        )?);
    }
    let wall = started.elapsed().as_secs_f64();
    if step > first_step || !settings.checkpoint.exists() {
        save(step, &adam, ema.as_ref(), &rng, previous_wall + wall)?;
    }
    bar.finish_and_clear();
    Ok(Summary {
        first_step,
        last_step: step,
        wall_seconds: wall,
        total_wall_seconds: previous_wall + wall,
        skipped_non_finite: skipped,
        recent: mean_values(&recent),
        last_validation,
    })
}

fn run_validation<O>(
    validate: &mut dyn FnMut(&mut O) -> anyhow::Result<Figures>,
    objective: &mut O,
    step: u64,
    resume_step: Option<u64>,
    settings: &LoopSettings,
    log: &mut Option<CsvLog>,
    bar: &ProgressBar,
) -> anyhow::Result<Figures> {
    let figures = validate(objective)?;
    if log.is_none() {
        let mut header = vec!["step"];
        header.extend(figures.iter().map(|(name, _)| name.as_str()));
        *log = Some(CsvLog::open(
            &settings.validation_log,
            &header,
            resume_step,
        )?);
    }
    let values: Vec<f64> = figures.iter().map(|(_, v)| *v).collect();
    log.as_mut().expect("opened above").row(step, &values)?;
    let text: Vec<String> = figures.iter().map(|(k, v)| format!("{k} {v:.4}")).collect();
    bar.println(format!("step {step} validation: {}", text.join(", ")));
    tracing::info!(step, "validation: {}", text.join(", "));
    Ok(figures)
}

fn progress_bar(settings: &LoopSettings, step: u64) -> ProgressBar {
    if !settings.progress_bar {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(settings.steps);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} steps, {per_sec}, ETA {eta} {msg}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    bar.set_position(step);
    bar.reset_eta();
    bar
}

/// `sum + more` for every parameter with a gradient (gradient accumulation).
fn add_grads(
    mut sum: GradStore,
    more: &GradStore,
    vars: &BTreeMap<String, Var>,
) -> anyhow::Result<GradStore> {
    for var in vars.values() {
        let t = var.as_tensor();
        if let Some(g) = more.get(t) {
            let total = match sum.get(t) {
                Some(s) => (s + g)?,
                None => g.clone(),
            };
            sum.insert(t, total);
        }
    }
    Ok(sum)
}

/// The mean of each term.
pub fn mean_values(values: &[LossValues]) -> LossValues {
    let mut sum = [0f64; LossValues::COLUMNS.len()];
    for v in values {
        for (s, x) in sum.iter_mut().zip(v.to_array()) {
            *s += x as f64;
        }
    }
    let n = values.len().max(1) as f64;
    LossValues::from_array(sum.map(|s| (s / n) as f32))
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Tensor};
    use rand::Rng;

    /// A linear model fit to noisy samples: small, but it exercises the
    /// trainer RNG, the loader RNG, Adam and the decay like the real one.
    struct Linear {
        vars: BTreeMap<String, Var>,
    }

    impl Linear {
        fn new() -> Self {
            let mut vars = BTreeMap::new();
            vars.insert(
                "w".into(),
                Var::from_slice(&[0.1f32, -0.2], 2, &Device::Cpu).unwrap(),
            );
            Self { vars }
        }

        /// The same model with a parameter the loss does not read (a head
        /// that a config flag adds): its gradient is zero.
        fn with_extra() -> Self {
            let mut model = Self::new();
            model.vars.insert(
                "extra".into(),
                Var::from_slice(&[0.7f32], 1, &Device::Cpu).unwrap(),
            );
            model
        }
    }

    impl Objective for Linear {
        type Sample = (f32, f32);
        fn vars(&self) -> BTreeMap<String, Var> {
            self.vars.clone()
        }
        fn loss(&mut self, sample: &(f32, f32), rng: &mut ChaCha8Rng) -> anyhow::Result<LossParts> {
            let jitter: f32 = rng.random_range(-0.01..0.01);
            let w = self.vars["w"].as_tensor();
            let x = Tensor::from_slice(&[sample.0, 1.0], 2, &Device::Cpu)?;
            let pred = (w * x)?.sum_all()?;
            let target = Tensor::new(sample.1 + jitter, &Device::Cpu)?;
            let zero = Tensor::new(0f32, &Device::Cpu)?;
            Ok(LossParts {
                occupancy: None,
                objectness: super::super::loss::smooth_l1(&pred, &target, 1.0)?,
                graspness: zero.clone(),
                view: zero.clone(),
                view_refined: None,
                score: zero.clone(),
                width: zero,
                rank: None,
            })
        }
    }

    fn settings(dir: &std::path::Path, steps: u64) -> LoopSettings {
        LoopSettings {
            steps,
            time_budget: None,
            seed: 11,
            adam: AdamParams {
                lr: 0.05,
                ..AdamParams::default()
            },
            lr_decay: 0.9,
            loss_weights: LossWeights::default(),
            checkpoint: dir.join("last.safetensors"),
            checkpoint_interval: Duration::from_secs(3600),
            loss_log: dir.join("losses.csv"),
            validation_log: dir.join("validation.csv"),
            validate_every: 4,
            prefetch: 2,
            progress_bar: false,
            run: serde_json::json!({"test": true}),
            warm_start: None,
            samples_per_step: 1,
            ema_decay: Some(0.8),
            lr_scales: Vec::new(),
        }
    }

    fn prepare(sample: usize, rng: &mut ChaCha8Rng) -> anyhow::Result<(f32, f32)> {
        let x = sample as f32 * 0.5 + rng.random_range(-0.1..0.1);
        Ok((x, 2.0 * x - 1.0))
    }

    fn weights(model: &Linear) -> Vec<f32> {
        model.vars["w"].as_tensor().to_vec1::<f32>().unwrap()
    }

    #[test]
    fn a_resumed_run_ends_exactly_where_an_uninterrupted_run_does() {
        let base = std::env::temp_dir().join(format!("occugrasp-trainer-{}", std::process::id()));
        let (straight_dir, split_dir) = (base.join("straight"), base.join("split"));
        let mut straight = Linear::new();
        let mut validations = 0;
        let mut count = |_: &mut Linear| -> anyhow::Result<Figures> {
            validations += 1;
            Ok(vec![("ap".into(), 0.5)])
        };
        let summary = train(
            &mut straight,
            &settings(&straight_dir, 12),
            5,
            prepare,
            Some(&mut count),
            true,
        )
        .unwrap();
        assert_eq!((summary.first_step, summary.last_step), (0, 12));
        assert_eq!(validations, 3, "steps 4, 8 and 12");

        // Stretch 1 stops at step 7; stretch 2 is a new process: fresh model, resume.
        let mut first = Linear::new();
        train(&mut first, &settings(&split_dir, 7), 5, prepare, None, true).unwrap();
        let mut second = Linear::new();
        let summary = train(
            &mut second,
            &settings(&split_dir, 12),
            5,
            prepare,
            None,
            true,
        )
        .unwrap();
        assert_eq!((summary.first_step, summary.last_step), (7, 12));
        assert_eq!(weights(&straight), weights(&second));
        let average = |dir: &std::path::Path| {
            let saved = checkpoint::load(&dir.join("last.safetensors")).unwrap();
            saved.ema["w"].to_vec1::<f32>().unwrap()
        };
        assert_eq!(
            average(&straight_dir),
            average(&split_dir),
            "the EMA resumes too"
        );
        assert_ne!(average(&straight_dir), weights(&straight));

        let losses = super::super::log::read_series(&split_dir.join("losses.csv")).unwrap();
        let straight_losses =
            super::super::log::read_series(&straight_dir.join("losses.csv")).unwrap();
        let total = |s: &[super::super::plot::Series]| {
            s.iter().find(|s| s.name == "total").unwrap().points.clone()
        };
        assert_eq!(
            total(&losses),
            total(&straight_losses),
            "logs match step for step"
        );
        std::fs::remove_dir_all(base).unwrap();
    }

    /// Under `base`: a run trained straight to step 9 (returned) and another
    /// stopped at step 5 (its directory returned), to warm-start from.
    fn straight_and_source(base: &std::path::Path) -> (Linear, PathBuf) {
        let mut straight = Linear::new();
        let straight_settings = settings(&base.join("straight"), 9);
        train(&mut straight, &straight_settings, 5, prepare, None, false).unwrap();
        let from_dir = base.join("from");
        train(
            &mut Linear::new(),
            &settings(&from_dir, 5),
            5,
            prepare,
            None,
            false,
        )
        .unwrap();
        (straight, from_dir)
    }

    #[test]
    fn a_warm_start_continues_another_runs_state_under_new_settings() {
        let base =
            std::env::temp_dir().join(format!("occugrasp-trainer-warm-{}", std::process::id()));
        let (straight, from_dir) = straight_and_source(&base);
        let warm_dir = base.join("warm");
        // Other settings, the other run's checkpoint: it goes on from step 5.
        let warm = LoopSettings {
            run: serde_json::json!({"test": "warm"}),
            warm_start: Some(from_dir.join("last.safetensors")),
            ..settings(&warm_dir, 9)
        };
        let mut model = Linear::new();
        let summary = train(&mut model, &warm, 5, prepare, None, true).unwrap();
        assert_eq!((summary.first_step, summary.last_step), (5, 9));
        assert_eq!(
            weights(&model),
            weights(&straight),
            "same state, same steps"
        );
        let logged = super::super::log::read_series(&warm_dir.join("losses.csv")).unwrap();
        let steps: Vec<f64> = logged[0].points.iter().map(|p| p.0).collect();
        assert_eq!(steps, [6.0, 7.0, 8.0, 9.0], "its log holds its own steps");
        // Resuming the warm-started run uses its own checkpoint.
        let on = LoopSettings {
            steps: 11,
            ..warm.clone()
        };
        let summary = train(&mut Linear::new(), &on, 5, prepare, None, true).unwrap();
        assert_eq!((summary.first_step, summary.last_step), (9, 11));
        // A start that is not before the target is refused.
        let late = LoopSettings {
            warm_start: Some(from_dir.join("last.safetensors")),
            ..settings(&base.join("late"), 5)
        };
        assert!(train(&mut Linear::new(), &late, 5, prepare, None, true).is_err());
        std::fs::remove_dir_all(base).unwrap();
    }

    #[test]
    fn a_warm_start_gives_parameters_the_checkpoint_lacks_their_initial_values() {
        let base =
            std::env::temp_dir().join(format!("occugrasp-trainer-new-{}", std::process::id()));
        let (straight, from_dir) = straight_and_source(&base);
        let warm_dir = base.join("warm");
        let warm = LoopSettings {
            run: serde_json::json!({"test": "extra"}),
            warm_start: Some(from_dir.join("last.safetensors")),
            ..settings(&warm_dir, 9)
        };
        let mut model = Linear::with_extra();
        let summary = train(&mut model, &warm, 5, prepare, None, true).unwrap();
        assert_eq!((summary.first_step, summary.last_step), (5, 9));
        assert_eq!(
            weights(&model),
            weights(&straight),
            "the shared parameter goes on"
        );
        let extra = |m: &Linear| m.vars["extra"].as_tensor().to_vec1::<f32>().unwrap();
        assert_eq!(
            extra(&model),
            [0.7],
            "no gradient, no change from its start"
        );
        // The run's own checkpoint now holds it: resuming restores it exactly.
        let mut resumed = Linear::with_extra();
        resumed.vars["extra"]
            .set(&Tensor::new(&[0.0f32], &Device::Cpu).unwrap())
            .unwrap();
        let on = LoopSettings {
            steps: 10,
            ..warm.clone()
        };
        train(&mut resumed, &on, 5, prepare, None, true).unwrap();
        assert_eq!(extra(&resumed), [0.7]);
        // Resuming a run is strict: its own checkpoint must hold every parameter.
        let own = LoopSettings {
            steps: 7,
            ..settings(&from_dir, 7)
        };
        let err = train(&mut Linear::with_extra(), &own, 5, prepare, None, true).unwrap_err();
        assert!(format!("{err:#}").contains("extra"), "{err:#}");
        std::fs::remove_dir_all(base).unwrap();
    }

    #[test]
    fn accumulated_gradients_are_the_gradient_of_the_mean_loss() {
        let model = Linear::new();
        let vars = model.vars();
        let w = vars["w"].as_tensor();
        let loss = |x: f32, y: f32| {
            let x = Tensor::from_slice(&[x, 1.0], 2, &Device::Cpu).unwrap();
            let pred = (w * x).unwrap().sum_all().unwrap();
            (pred - y as f64).unwrap().sqr().unwrap()
        };
        let (a, b) = (loss(0.5, 2.0), loss(-1.5, 0.3));
        let accumulated = add_grads(
            (&a / 2.0).unwrap().backward().unwrap(),
            &(&b / 2.0).unwrap().backward().unwrap(),
            &vars,
        )
        .unwrap();
        let joint = ((a + b).unwrap() / 2.0).unwrap().backward().unwrap();
        let values = |g: &GradStore| g.get(w).unwrap().to_vec1::<f32>().unwrap();
        for (x, y) in values(&accumulated).iter().zip(values(&joint)) {
            assert!((x - y).abs() < 1e-6, "{x} vs {y}");
        }
    }

    #[test]
    fn several_samples_per_step_read_k_samples_and_resume_exactly() {
        let base = std::env::temp_dir().join(format!("occugrasp-trainer-k-{}", std::process::id()));
        let with_k = |dir: &std::path::Path, steps: u64| LoopSettings {
            samples_per_step: 3,
            ..settings(dir, steps)
        };
        let read = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let counted = {
            let read = read.clone();
            move |sample: usize, rng: &mut ChaCha8Rng| {
                read.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                prepare(sample, rng)
            }
        };
        let mut straight = Linear::new();
        let summary = train(
            &mut straight,
            &with_k(&base.join("straight"), 6),
            5,
            counted,
            None,
            true,
        )
        .unwrap();
        assert_eq!((summary.first_step, summary.last_step), (0, 6));
        assert_eq!(
            read.load(std::sync::atomic::Ordering::SeqCst),
            18,
            "3 samples a step"
        );
        // Not the one-sample run.
        let mut single = Linear::new();
        train(
            &mut single,
            &settings(&base.join("single"), 6),
            5,
            prepare,
            None,
            true,
        )
        .unwrap();
        assert_ne!(weights(&single), weights(&straight));
        // Stopped at step 4 and resumed: the same weights.
        let split = base.join("split");
        train(
            &mut Linear::new(),
            &with_k(&split, 4),
            5,
            prepare,
            None,
            true,
        )
        .unwrap();
        let mut resumed = Linear::new();
        train(&mut resumed, &with_k(&split, 6), 5, prepare, None, true).unwrap();
        assert_eq!(weights(&resumed), weights(&straight));
        std::fs::remove_dir_all(base).unwrap();
    }

    #[test]
    fn resume_refuses_a_checkpoint_of_other_settings() {
        let dir =
            std::env::temp_dir().join(format!("occugrasp-trainer-other-{}", std::process::id()));
        train(
            &mut Linear::new(),
            &settings(&dir, 2),
            3,
            prepare,
            None,
            true,
        )
        .unwrap();
        let mut other = settings(&dir, 4);
        other.run = serde_json::json!({"test": false});
        assert!(train(&mut Linear::new(), &other, 3, prepare, None, true).is_err());
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn training_reduces_the_loss() {
        let dir =
            std::env::temp_dir().join(format!("occugrasp-trainer-fit-{}", std::process::id()));
        let mut model = Linear::new();
        let constant_lr = LoopSettings {
            lr_decay: 1.0,
            ..settings(&dir, 300)
        };
        train(&mut model, &constant_lr, 5, prepare, None, false).unwrap();
        let w = weights(&model);
        assert!(
            (w[0] - 2.0).abs() < 0.2 && (w[1] + 1.0).abs() < 0.3,
            "fitted {w:?}"
        );
        std::fs::remove_dir_all(dir).unwrap();
    }
}
