//! Evaluating a grasp source over a stored dataset (one split).

use crate::eval::ap::ApAccumulator;
use crate::eval::occupancy::OccupancyCounts;
use crate::eval::planners::{GraspSource, ViewInput};
use crate::eval::view::OutcomeCounts;
use crate::geometry::voxel::{VoxelMap, voxel_key};
use crate::synth::collide::SceneCollider;
use crate::synth::dataset::{ObjectSource, load_scene, load_view, read_manifest};
use std::path::Path;
use std::time::Instant;

/// Scores of one split.
#[derive(Clone, Debug, Default)]
pub struct SplitResult {
    /// Split name from the manifest.
    pub split: String,
    /// AP bookkeeping.
    pub ap: ApAccumulator,
    /// Occupancy counts (views that returned occupancy only).
    pub occupancy: OccupancyCounts,
    /// The planner's occupancy counts on the query voxels that hold no
    /// observed point: how well it infers the geometry the camera missed.
    pub occupancy_hidden: OccupancyCounts,
    /// The counts of the trivial predictor that calls a query voxel occupied
    /// exactly when it holds an observed point (what the cloud alone says).
    pub observed_points: OccupancyCounts,
    /// Views whose planner returned occupancy.
    pub occupancy_views: usize,
    /// Wall time spent scoring (not planning), seconds.
    pub scoring_s: f64,
    /// Grasps handed to the scorer.
    pub grasps: usize,
    /// Outcomes of the ranked grasps (the first 50 of each view).
    pub outcomes: OutcomeCounts,
}

impl SplitResult {
    /// The JSON object of one split.
    pub fn to_json(&self) -> serde_json::Value {
        let mut v = serde_json::json!({
            "split": self.split,
            "views": self.ap.views(),
            "ap": self.ap.ap(),
            "ap_0.8": self.ap.ap_at(0.8),
            "ap_0.4": self.ap.ap_at(0.4),
            "scoring_s_per_view": self.scoring_s / self.ap.views().max(1) as f64,
            "grasps_per_view": self.grasps as f64 / self.ap.views().max(1) as f64,
            "ranked_per_view": self.outcomes.total() as f64 / self.ap.views().max(1) as f64,
            "outcomes": self.outcomes.to_json(),
        });
        if self.occupancy_views > 0 {
            v["iou"] = self.occupancy.iou().into();
            v["f1"] = self.occupancy.f1().into();
            v["occupancy_voxels"] = self.occupancy.total().into();
            v["iou_all_occupied"] = self.occupancy.all_occupied_iou().into();
            v["iou_hidden"] = self.occupancy_hidden.iou().into();
            v["hidden_voxels"] = self.occupancy_hidden.total().into();
            v["iou_observed_points"] = self.observed_points.iou().into();
        }
        v
    }
}

/// Evaluates `planner` on up to `max_views` views of the dataset in `dir`
/// (scene-major order), calling `progress` after each view.
pub fn evaluate_dataset(
    dir: &Path,
    source: &dyn ObjectSource,
    planner: &mut dyn GraspSource,
    max_views: usize,
    progress: &dyn Fn(),
) -> anyhow::Result<SplitResult> {
    let manifest = read_manifest(dir)?;
    let mut result = SplitResult {
        split: manifest.split.clone(),
        ..Default::default()
    };
    'scenes: for scene_index in 0..manifest.scenes {
        if result.ap.views() >= max_views {
            break;
        }
        let loaded = load_scene(dir, scene_index, source)?;
        let collider = SceneCollider::new(&loaded.scene, |i| source.model_points(i));
        for view_index in 0..loaded.meta.cameras.len() {
            if result.ap.views() >= max_views {
                break 'scenes;
            }
            let view = load_view(dir, scene_index, view_index)?;
            let input = ViewInput {
                scene_index,
                view_index,
                cloud: &view.cloud,
                table_from_camera: view.table_from_camera,
                scene: &loaded.scene,
                labels: &loaded.labels,
                collider: &collider,
                models: source.models(),
            };
            let inference = planner.plan(&input)?;
            let started = Instant::now();
            let score = input.judge().score(&inference.grasps);
            result.ap.add(&score.precision);
            result.outcomes.merge(&score.outcomes);
            result.grasps += inference.grasps.len();
            if let Some(occupancy) = &inference.occupancy {
                let v = occupancy.voxel_size;
                let observed_cells: VoxelMap<()> = input
                    .cloud
                    .points
                    .iter()
                    .map(|p| (voxel_key(p, v), ()))
                    .collect();
                for (c, &p) in occupancy.centres.iter().zip(&occupancy.probability) {
                    let occupied = input.occupied(c);
                    let observed = observed_cells.contains_key(&voxel_key(c, v));
                    result.occupancy.add(p, occupied);
                    result
                        .observed_points
                        .add(f32::from(u8::from(observed)), occupied);
                    if !observed {
                        result.occupancy_hidden.add(p, occupied);
                    }
                }
                result.occupancy_views += 1;
            }
            result.scoring_s += started.elapsed().as_secs_f64();
            progress();
        }
    }
    Ok(result)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::planners::{
        CollisionCheck, ModelPlanner, OccupancyInput, Oracle, RandomPlanner, RankedByQuality,
    };
    use crate::synth::dataset::generate_all;
    use crate::synth::dataset::tests::{ToySource, toy_manifest};

    /// The random planner's grasps scored above the oracle's.
    struct RandomFirst {
        random: RandomPlanner,
        oracle: Oracle,
    }

    impl GraspSource for RandomFirst {
        fn name(&self) -> String {
            "random above oracle".into()
        }

        fn plan(&mut self, view: &ViewInput) -> anyhow::Result<crate::model::output::Inference> {
            let mut inference = self.random.plan(view)?;
            inference.grasps.iter_mut().for_each(|g| g.score += 2.0);
            inference.grasps.extend(self.oracle.plan(view)?.grasps);
            Ok(inference)
        }
    }

    #[test]
    fn planners_run_end_to_end_on_a_stored_split() {
        let dir = std::env::temp_dir().join(format!("occugrasp-eval-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let source = ToySource::new();
        let manifest = crate::synth::dataset::Manifest {
            scenes: 1,
            ..toy_manifest()
        };
        generate_all(&dir, &source, &manifest, || {}).unwrap();
        let mut oracle = Oracle {
            per_object: 100,
            seed: 0,
        };
        let r = evaluate_dataset(&dir, &source, &mut oracle, 10, &|| {}).unwrap();
        assert_eq!(r.ap.views(), 1);
        assert_eq!(r.occupancy_views, 0);
        assert!(r.outcomes.total() > 0 && r.outcomes.total() <= 50);
        assert!(r.outcomes.holds > 0, "the oracle's label grasps hold");
        let mut random = RandomPlanner { count: 64, seed: 0 };
        let rr = evaluate_dataset(&dir, &source, &mut random, 10, &|| {}).unwrap();
        assert!(rr.ap.ap() <= r.ap.ap());
        // Random grasps ranked above the oracle's bury them; ranked by their
        // quality the oracle's come first again, and none is dropped.
        let buried = || RandomFirst {
            random: RandomPlanner { count: 64, seed: 0 },
            oracle: Oracle {
                per_object: 100,
                seed: 0,
            },
        };
        let rb = evaluate_dataset(&dir, &source, &mut buried(), 10, &|| {}).unwrap();
        let mut ranked = RankedByQuality {
            inner: Box::new(buried()),
        };
        let rq = evaluate_dataset(&dir, &source, &mut ranked, 10, &|| {}).unwrap();
        assert!(rb.ap.ap() < r.ap.ap(), "{} vs {}", rb.ap.ap(), r.ap.ap());
        assert!(rq.ap.ap() >= r.ap.ap(), "{} vs {}", rq.ap.ap(), r.ap.ap());
        assert_eq!(rq.grasps, rb.grasps);
        let net =
            crate::model::net::GraspNet::new(crate::model::config::Config::tiny(), 0).unwrap();
        let mut model = ModelPlanner::new(&net, 0);
        let m = evaluate_dataset(&dir, &source, &mut model, 10, &|| {}).unwrap();
        assert_eq!(m.ap.views(), 1);
        assert_eq!(m.occupancy_views, 1);
        for collision in [
            CollisionCheck::Observed,
            CollisionCheck::Occupancy,
            CollisionCheck::TrueSurface,
            CollisionCheck::Exact,
        ] {
            let mut checked = ModelPlanner { collision, ..model };
            let c = evaluate_dataset(&dir, &source, &mut checked, 10, &|| {}).unwrap();
            assert_eq!(c.ap.views(), 1, "{collision:?}");
            assert!(c.grasps <= m.grasps, "{collision:?} only removes grasps");
            if collision == CollisionCheck::Exact {
                // The evaluator's own test: nothing it ranks hits anything.
                assert_eq!(c.outcomes.hits(), 0);
                assert!(c.outcomes.total() > 0);
            }
        }
        // The untrained model's grasps do hit things, so the exact check had
        // work to do.
        assert!(m.outcomes.hits() > 0, "{:?}", m.outcomes);
        assert!(m.occupancy.total() > 0);
        // Given the scene's own occupancy, the model's local regions score
        // perfectly; given every voxel occupied, as calling all occupied does.
        let mut told = ModelPlanner {
            occupancy_input: OccupancyInput::True,
            ..model
        };
        let t = evaluate_dataset(&dir, &source, &mut told, 10, &|| {}).unwrap();
        assert_eq!(t.occupancy.total(), m.occupancy.total());
        assert_eq!(t.occupancy.iou(), 1.0);
        assert_eq!(t.occupancy_hidden.iou(), 1.0);
        assert!(m.occupancy.iou() < 1.0);
        // Every query voxel is either hidden or holds an observed point, and
        // the points-only predictor calls exactly the latter occupied.
        let with_points = m.observed_points.true_positive + m.observed_points.false_positive;
        assert!(with_points > 0 && m.occupancy_hidden.total() > 0);
        assert_eq!(
            with_points + m.occupancy_hidden.total(),
            m.occupancy.total()
        );
        let mut all = ModelPlanner {
            occupancy_input: OccupancyInput::AllOccupied,
            ..model
        };
        let a = evaluate_dataset(&dir, &source, &mut all, 10, &|| {}).unwrap();
        assert_eq!(a.occupancy.iou(), a.occupancy.all_occupied_iou());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
