//! `occugrasp eval`: GraspNet AP (and occupancy IoU / F1) of a planner on one
//! or more stored splits of the synthetic benchmark.

use crate::eval::planners::{
    CollisionCheck, GraspFiles, GraspSource, ModelPlanner, OccupancyInput, Oracle, RandomPlanner,
    RankedByQuality,
};
use crate::eval::run::{SplitResult, evaluate_dataset};
use crate::grasp::collision::CollisionConfig;
use crate::grasp::gripper::EvalGripper;
use crate::model::Readout;
use crate::synth::dataset::read_manifest;
use crate::synth::library::LibrarySource;
use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

/// Which planner to score.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PlannerArg {
    /// Best collision-free label grasps (an upper bound).
    Oracle,
    /// Random poses near the observed points (a floor).
    Random,
    /// Grasp files from --grasps.
    Files,
    /// The network from --weights, in process.
    Model,
}

/// The hand `--collision-check` models (`CollisionConfig::palm_depth`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum CollisionHand {
    /// GSNet's: fingers of fixed length, the palm behind them.
    Gsnet,
    /// GraspNet's evaluation gripper: the palm 2 cm behind the grasp point.
    Graspnet,
}

/// Arguments of `occugrasp eval`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Dataset directories written by `occugrasp synth` (one per split).
    #[arg(long = "data", required = true, num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// The planner.
    #[arg(long, value_enum, default_value = "oracle")]
    pub planner: PlannerArg,
    /// Directory of grasp files `<DIR>/<split>/scene_XXXX/view_YY.npy` ((N, 17)
    /// float32/float64 rows, graspnetAPI layout, camera frame); implies
    /// `--planner files`.
    #[arg(long)]
    pub grasps: Option<PathBuf>,
    /// Weight file of `--planner model` (safetensors written by training).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Collision check on the model's grasps before scoring: none, the
    /// observed points (GSNet's CD), or observed + predicted occupancy (the
    /// paper's CD). Both checks also drop grasps under the table.
    #[arg(long, value_enum, default_value = "none")]
    pub collision_check: CollisionCheck,
    /// Open every model grasp this much wider (m) before the collision check
    /// and scoring, as the service's `width_margin` does (0: the model's own
    /// widths; the service's default is `planner::DEFAULT_WIDTH_MARGIN`).
    #[arg(long, default_value_t = 0.0)]
    pub width_margin: f32,
    /// Voxel edge (m) the collision check downsamples its points to: the
    /// service's 0.003 by default; GSNet's is 0.01, which every served figure
    /// before session 22 used.
    #[arg(long, default_value_t = crate::planner::SERVED_COLLISION_VOXEL)]
    pub collision_voxel_size: f32,
    /// Points per voxel of a gripper region's volume above which the check
    /// calls a collision: the service's 0 (any point) by default; served
    /// figures of sessions 17–21 used 0.005 (one 1 cm point for an 8 cm
    /// grasp), earlier ones GSNet's 0.01 (two points).
    #[arg(long, default_value_t = crate::planner::SERVED_COLLISION_THRESHOLD)]
    pub collision_threshold: f32,
    /// The hand the collision check models: GSNet's (fingers 6 cm back from
    /// the fingertips, the palm behind them; served until session 22) or the
    /// gripper GraspNet evaluates (the palm 2 cm behind the grasp point
    /// whatever the depth; the service's).
    #[arg(long, value_enum, default_value = "graspnet")]
    pub collision_hand: CollisionHand,
    /// p(occupied) from which a predicted query voxel joins
    /// `--collision-check occupancy`: the service's 0.3 by default (0.5
    /// until session 22).
    #[arg(long, default_value_t = crate::planner::OCCUPIED_PROBABILITY)]
    pub occupied_probability: f32,
    /// Fraction of such a voxel's edge the gripper regions grow by to reach
    /// its centre: the service's 0.5 by default (the voxels a region
    /// overlaps; 0, the centre alone, until session 22).
    #[arg(long, default_value_t = crate::planner::OCCUPIED_GROWTH)]
    pub occupied_growth: f32,
    /// Re-score the planner's grasps by their true quality before ranking: the
    /// AP its grasps allow when ranked perfectly (a diagnostic that reads the
    /// scene; set against the plain AP it shows how much the ranking loses).
    #[arg(long)]
    pub rank_by_quality: bool,
    /// The occupancy of its query voxels the full model's grasp features and
    /// `--collision-check occupancy` read: its prediction, or, as diagnostics,
    /// the scene's truth (`true`: IoU is then 1) or every voxel occupied.
    #[arg(long, value_enum, default_value = "predicted")]
    pub occupancy_input: OccupancyInput,
    /// Zero the output layers of the contact heads of `--planner model`
    /// (`Config::contact_features`, `contact_profile`): the network without
    /// their correction, a diagnostic of what they add.
    #[arg(long)]
    pub zero_contact_head: bool,
    /// Grasps read out per grasp point of `--planner model`, its best (angle,
    /// depth) bins (1: the paper's arg-max; default: the service's read-out,
    /// `Readout::default()`).
    #[arg(long)]
    pub candidates_per_point: Option<usize>,
    /// Score `--planner model` grasps by the grasp head alone, as the paper
    /// does, not weighted by the point's graspness (the service's default).
    #[arg(long)]
    pub unweighted_scores: bool,
    /// Most views scored per split.
    #[arg(long, default_value_t = usize::MAX)]
    pub views: usize,
    /// Seed of the random planner and the oracle's candidate draw.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Grasps per view of the random planner.
    #[arg(long, default_value_t = 1024)]
    pub random_grasps: usize,
    /// Number of library objects (must match the datasets).
    #[arg(long, default_value_t = 24)]
    pub objects: usize,
    /// Seed of the object library (must match the datasets).
    #[arg(long, default_value_t = 0)]
    pub library_seed: u64,
    /// Label cache directory.
    #[arg(long, default_value = "data/cache")]
    pub cache: PathBuf,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Runs `occugrasp eval`.
pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.collision_check == CollisionCheck::None || args.planner == PlannerArg::Model,
        "--collision-check applies to --planner model only"
    );
    anyhow::ensure!(
        args.width_margin == 0.0 || args.planner == PlannerArg::Model,
        "--width-margin applies to --planner model only"
    );
    anyhow::ensure!(
        crate::planner::WIDTH_MARGIN_RANGE.contains(&args.width_margin),
        "--width-margin must lie in {:?} m",
        crate::planner::WIDTH_MARGIN_RANGE
    );
    anyhow::ensure!(
        (0.002..=0.05).contains(&args.collision_voxel_size),
        "--collision-voxel-size must lie in 0.002..=0.05 m"
    );
    anyhow::ensure!(
        args.collision_threshold >= 0.0 && args.collision_threshold.is_finite(),
        "--collision-threshold must be zero or positive"
    );
    anyhow::ensure!(
        (0.0..=1.0).contains(&args.occupied_probability),
        "--occupied-probability must lie in 0..=1"
    );
    anyhow::ensure!(
        (0.0..=1.0).contains(&args.occupied_growth),
        "--occupied-growth must lie in 0..=1"
    );
    anyhow::ensure!(
        (args.candidates_per_point.is_none() && !args.unweighted_scores)
            || args.planner == PlannerArg::Model,
        "--candidates-per-point and --unweighted-scores apply to --planner model only"
    );
    anyhow::ensure!(
        args.occupancy_input == OccupancyInput::Predicted || args.planner == PlannerArg::Model,
        "--occupancy-input applies to --planner model only"
    );
    let readout = Readout {
        candidates_per_point: args
            .candidates_per_point
            .unwrap_or(Readout::default().candidates_per_point),
        graspness_weighted: !args.unweighted_scores,
    };
    let net = match (args.planner, &args.weights) {
        (PlannerArg::Model, Some(path)) => {
            let net = crate::model::net::GraspNet::load(path)?.with_readout(readout)?;
            Some(if args.zero_contact_head {
                net.without_contact_correction()?
            } else {
                net
            })
        }
        _ if args.zero_contact_head => {
            anyhow::bail!("--zero-contact-head applies to --planner model --weights FILE only")
        }
        _ => None,
    };
    let mut results: Vec<SplitResult> = Vec::new();
    for dir in &args.data {
        let manifest = read_manifest(dir)?;
        let source = LibrarySource::for_dataset(
            dir,
            &manifest,
            args.objects,
            args.library_seed,
            &args.cache,
        )?;
        let mut planner: Box<dyn GraspSource> = match (args.planner, &args.grasps) {
            (_, Some(root)) => Box::new(GraspFiles {
                root: root.join(&manifest.split),
            }),
            (PlannerArg::Files, None) => anyhow::bail!("--planner files needs --grasps DIR"),
            (PlannerArg::Oracle, None) => Box::new(Oracle {
                per_object: 400,
                seed: args.seed,
            }),
            (PlannerArg::Random, None) => Box::new(RandomPlanner {
                count: args.random_grasps,
                seed: args.seed,
            }),
            (PlannerArg::Model, None) => {
                let net = net
                    .as_ref()
                    .context("--planner model needs --weights FILE")?;
                Box::new(ModelPlanner {
                    net,
                    seed: args.seed,
                    collision: args.collision_check,
                    collision_config: CollisionConfig {
                        voxel_size: args.collision_voxel_size,
                        collision_threshold: args.collision_threshold,
                        palm_depth: match args.collision_hand {
                            CollisionHand::Gsnet => None,
                            CollisionHand::Graspnet => Some(EvalGripper::default().depth_base),
                        },
                        ..crate::planner::served_collision()
                    },
                    width_margin: args.width_margin,
                    occupied_probability: args.occupied_probability,
                    occupied_growth: args.occupied_growth,
                    occupancy_input: args.occupancy_input,
                })
            }
        };
        if args.rank_by_quality {
            planner = Box::new(RankedByQuality { inner: planner });
        }
        let total = (manifest.scenes * manifest.views).min(args.views);
        let bar = if args.json {
            ProgressBar::hidden()
        } else {
            ProgressBar::new(total as u64)
        };
        bar.set_style(
            ProgressStyle::with_template("{msg} {wide_bar} {pos}/{len} views")
                .context("progress template")?,
        );
        bar.set_message(format!("eval {} on {}", planner.name(), manifest.split));
        let result = evaluate_dataset(dir, &source, planner.as_mut(), args.views, &|| bar.inc(1))
            .with_context(|| format!("evaluating {}", dir.display()))?;
        bar.finish_and_clear();
        results.push(result);
    }
    if args.json {
        let splits: Vec<serde_json::Value> = results.iter().map(SplitResult::to_json).collect();
        let out = if splits.len() == 1 {
            splits.into_iter().next().unwrap_or_default()
        } else {
            let views: usize = results.iter().map(|r| r.ap.views()).sum();
            let mut all = crate::eval::ap::ApAccumulator::default();
            let mut outcomes = crate::eval::view::OutcomeCounts::default();
            for r in &results {
                all.merge(&r.ap);
                outcomes.merge(&r.outcomes);
            }
            serde_json::json!({
                "views": views,
                "ap": all.ap(),
                "ap_0.8": all.ap_at(0.8),
                "ap_0.4": all.ap_at(0.4),
                "outcomes": outcomes.to_json(),
                "splits": splits,
            })
        };
        println!("{out}");
    } else {
        println!(
            "{:<8} {:>6} {:>7} {:>7} {:>7}  {:>6} {:>6} {:>8}  {:>6} {:>6}  {:>10}",
            "split",
            "views",
            "AP",
            "AP0.8",
            "AP0.4",
            "IoU",
            "F1",
            "IoU(all)",
            "holds",
            "hits",
            "score s/view"
        );
        for r in &results {
            let (iou, f1, all) = if r.occupancy_views > 0 {
                (
                    format!("{:.3}", r.occupancy.iou()),
                    format!("{:.3}", r.occupancy.f1()),
                    format!("{:.3}", r.occupancy.all_occupied_iou()),
                )
            } else {
                ("-".into(), "-".into(), "-".into())
            };
            println!(
                "{:<8} {:>6} {:>7.2} {:>7.2} {:>7.2}  {:>6} {:>6} {:>8}  {:>6.3} {:>6.3}  {:>10.3}",
                r.split,
                r.ap.views(),
                r.ap.ap(),
                r.ap.ap_at(0.8),
                r.ap.ap_at(0.4),
                iou,
                f1,
                all,
                r.outcomes.share(r.outcomes.holds),
                r.outcomes.share(r.outcomes.hits()),
                r.scoring_s / r.ap.views().max(1) as f64
            );
        }
    }
    Ok(())
}
