//! Grasp sources the evaluator can score: the label oracle, a random baseline,
//! grasp files, and (through [`GraspSource`]) any in-process planner such as
//! the model.

use crate::eval::view::{Outcome, ViewJudge};
use crate::geometry::workspace::sample_points;
use crate::geometry::{Isometry3, Point3, Vector3};
use crate::grasp::collision::{CollisionConfig, CollisionDetector, TablePlane};
use crate::grasp::views::{
    NUM_ANGLES, NUM_DEPTHS, angle_bin, depth_bin, rotation_from_approach, template_views,
};
use crate::grasp::{GRASP_HEIGHT, Grasp, MAX_WIDTH, widen};
use crate::model::output::Inference;
use crate::planner::{collision_filter, with_occupancy};
use crate::synth::collide::SceneCollider;
use crate::synth::labels::GRASPS_PER_POINT;
use crate::synth::objects::ObjectModel;
use crate::synth::render::LabelledCloud;
use crate::synth::scene::{Scene, random_rotation};
use crate::synth::targets::SceneLabels;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Everything known about one view; planners use what they may (the model
/// only the cloud, the oracle the labels).
pub struct ViewInput<'a> {
    /// Scene index in its dataset.
    pub scene_index: usize,
    /// View index within the scene.
    pub view_index: usize,
    /// The observed, cropped cloud (camera frame) with ids.
    pub cloud: &'a LabelledCloud,
    /// Camera pose in the table frame.
    pub table_from_camera: Isometry3,
    /// Exact scene.
    pub scene: &'a Scene,
    /// Scene labels.
    pub labels: &'a SceneLabels,
    /// Collision geometry.
    pub collider: &'a SceneCollider,
    /// The library objects, by library index.
    pub models: &'a [ObjectModel],
}

impl ViewInput<'_> {
    /// The evaluator's judge of this view (exact scene geometry).
    pub fn judge(&self) -> ViewJudge<'_> {
        ViewJudge {
            scene: self.scene,
            collider: self.collider,
            models: self.models,
            table_from_camera: self.table_from_camera,
        }
    }

    /// Whether a camera-frame point lies inside an object or the table slab
    /// of the exact scene: the truth the occupancy is scored against.
    pub fn occupied(&self, camera_point: &Point3) -> bool {
        self.scene
            .occupied(&(self.table_from_camera * camera_point))
    }
}

/// A planner under evaluation: camera-frame grasps (and optionally occupancy)
/// for one view.
pub trait GraspSource {
    /// Short name for reports.
    fn name(&self) -> String;
    /// Plans one view.
    fn plan(&mut self, view: &ViewInput) -> anyhow::Result<Inference>;
}

/// The label oracle: per object, the collision-free, non-empty label grasps
/// with the lowest μ (score 1.1 − μ, GraspNet's label score).
pub struct Oracle {
    /// Candidate grasps drawn per object before the checks.
    pub per_object: usize,
    /// Seed of the candidate draw.
    pub seed: u64,
}

impl GraspSource for Oracle {
    fn name(&self) -> String {
        "oracle".into()
    }

    fn plan(&mut self, view: &ViewInput) -> anyhow::Result<Inference> {
        let camera_from_table = view.table_from_camera.inverse();
        let views = template_views();
        let mut rng = ChaCha8Rng::seed_from_u64(
            self.seed ^ ((view.scene_index as u64) << 20) ^ view.view_index as u64,
        );
        let mut grasps = Vec::new();
        for (object, labels) in view.scene.objects.iter().zip(&view.labels.objects) {
            let camera_from_object = camera_from_table * object.table_from_object;
            // Candidates at the lowest μ present, widened to the next μ while too few.
            let mut by_mu: Vec<Vec<usize>> = vec![Vec::new(); 11];
            for g in 0..labels.num_points() * GRASPS_PER_POINT {
                let mu = labels.mu(g);
                if mu > 0 {
                    by_mu[mu as usize].push(g);
                }
            }
            let mut candidates = Vec::new();
            for bucket in &mut by_mu {
                bucket.shuffle(&mut rng);
                candidates.extend(bucket.iter().copied());
                if candidates.len() >= self.per_object {
                    break;
                }
            }
            candidates.truncate(self.per_object);
            for g in candidates {
                let (p, rest) = (g / GRASPS_PER_POINT, g % GRASPS_PER_POINT);
                let (v, a, d) = (
                    rest / (NUM_ANGLES * NUM_DEPTHS),
                    (rest / NUM_DEPTHS) % NUM_ANGLES,
                    rest % NUM_DEPTHS,
                );
                let rotation = camera_from_object
                    .rotation
                    .to_rotation_matrix()
                    .into_inner()
                    * rotation_from_approach(&-views[v], angle_bin(a));
                let grasp = Grasp {
                    score: 1.1 - labels.mu(g) as f32 / 10.0,
                    width: labels.labels.width[g].min(MAX_WIDTH),
                    height: GRASP_HEIGHT,
                    depth: depth_bin(d),
                    rotation,
                    translation: (camera_from_object * labels.labels.points[p]).coords,
                    object_id: object.id as i32,
                };
                let gripper = view.judge().gripper_pose(&grasp);
                if !view.collider.collides(&gripper, None) && !view.collider.is_empty(&gripper) {
                    grasps.push(grasp);
                }
            }
        }
        Ok(Inference {
            grasp_points: grasps.len(),
            grasps,
            occupancy: None,
            stage_ms: Vec::new(),
        })
    }
}

/// Uniformly random grasps near the observed points: a random cloud point
/// jittered by up to 1 cm, a uniformly random rotation, width in
/// [0.01, 0.1], depth in {0.01, …, 0.04}, random score.
pub struct RandomPlanner {
    /// Grasps per view.
    pub count: usize,
    /// Seed.
    pub seed: u64,
}

impl GraspSource for RandomPlanner {
    fn name(&self) -> String {
        "random".into()
    }

    fn plan(&mut self, view: &ViewInput) -> anyhow::Result<Inference> {
        let mut rng = ChaCha8Rng::seed_from_u64(
            self.seed ^ ((view.scene_index as u64) << 20) ^ view.view_index as u64,
        );
        let points = &view.cloud.points;
        anyhow::ensure!(
            !points.is_empty(),
            "scene {} view {}: empty cloud",
            view.scene_index,
            view.view_index
        );
        let grasps: Vec<Grasp> = (0..self.count)
            .map(|_| {
                let p: Point3 = points[rng.random_range(0..points.len())];
                let jitter = Vector3::new(
                    rng.random_range(-0.01..0.01),
                    rng.random_range(-0.01..0.01),
                    rng.random_range(-0.01..0.01),
                );
                Grasp {
                    score: rng.random(),
                    width: rng.random_range(0.01..=MAX_WIDTH),
                    height: GRASP_HEIGHT,
                    depth: depth_bin(rng.random_range(0..NUM_DEPTHS)),
                    rotation: random_rotation(&mut rng).to_rotation_matrix().into_inner(),
                    translation: p.coords + jitter,
                    object_id: -1,
                }
            })
            .collect();
        Ok(Inference {
            grasp_points: grasps.len(),
            grasps,
            occupancy: None,
            stage_ms: Vec::new(),
        })
    }
}

/// Grasps dumped to files, as graspnetAPI's `GraspGroup.save_npy` writes them:
/// `<root>/scene_XXXX/view_YY.npy`, an (N, 17) float32 or float64 array of
/// rows (score, width, height, depth, R row-major, t, object id) in the camera
/// frame of that view. A missing file is an error, not an empty view.
pub struct GraspFiles {
    /// Directory holding `scene_XXXX/` folders (for one split).
    pub root: std::path::PathBuf,
}

impl GraspFiles {
    /// The file of one view.
    pub fn path(&self, scene: usize, view: usize) -> std::path::PathBuf {
        self.root
            .join(format!("scene_{scene:04}"))
            .join(format!("view_{view:02}.npy"))
    }
}

impl GraspSource for GraspFiles {
    fn name(&self) -> String {
        format!("files:{}", self.root.display())
    }

    fn plan(&mut self, view: &ViewInput) -> anyhow::Result<Inference> {
        let path = self.path(view.scene_index, view.view_index);
        let grasps = crate::grasp::read_grasps_npy(&path)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        Ok(Inference {
            grasp_points: grasps.len(),
            grasps,
            occupancy: None,
            stage_ms: Vec::new(),
        })
    }
}

/// Another planner's grasps re-scored by the evaluator's own judgement, so
/// that they are ranked perfectly: the AP its candidates allow. Set against
/// the planner's AP it splits a shortfall into proposing poor grasps and
/// ranking good ones low (a diagnostic, not a planner: it reads the scene).
/// A grasp that holds at μ scores 1.3 − μ, one that fails −1; a thousandth of
/// the planner's own score breaks ties in the planner's order.
pub struct RankedByQuality<'a> {
    /// The planner whose grasps are re-scored.
    pub inner: Box<dyn GraspSource + 'a>,
}

/// Score of a grasp of quality `quality` (μ, or −1) when ranked perfectly.
fn quality_rank_score(quality: f32, own_score: f32) -> f32 {
    let rank = if quality > 0.0 { 1.3 - quality } else { -1.0 };
    rank + 1e-3 * own_score.clamp(0.0, 1.0)
}

impl GraspSource for RankedByQuality<'_> {
    fn name(&self) -> String {
        format!("{} ranked by quality", self.inner.name())
    }

    fn plan(&mut self, view: &ViewInput) -> anyhow::Result<Inference> {
        let mut inference = self.inner.plan(view)?;
        let judge = view.judge();
        for grasp in &mut inference.grasps {
            // The judge's gripper pose clips the width, as the scorer does.
            let (_, quality) = judge.judge(grasp, judge.object_of(grasp));
            grasp.score = quality_rank_score(quality, grasp.score);
        }
        Ok(inference)
    }
}

/// The collision check applied to the model's grasps before scoring (the
/// paper's "+CD" rows; the server's `collision_check` is the `occupancy`
/// check for the full model and `observed` for the ablation).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum CollisionCheck {
    /// No check: the network's grasps as they are.
    #[default]
    None,
    /// Against the observed points and the table (GSNet's CD).
    Observed,
    /// Against the observed points, the predicted occupied voxels and the
    /// table (the paper's CD; needs the full model).
    Occupancy,
    /// A diagnostic that reads the scene: against the observed points, every
    /// object's true surface samples and the table, i.e. the check a perfect
    /// shape completion of the whole scene would allow.
    TrueSurface,
    /// A diagnostic that reads the scene: the evaluator's own collision test
    /// (exact gripper boxes against the object shapes and the table), the AP
    /// no collision check can exceed.
    Exact,
}

/// The scene's table (z = 0 of the table frame, normal +z) in the camera
/// frame, with no clearance.
pub fn table_in_camera(table_from_camera: &Isometry3) -> TablePlane {
    let camera_from_table = table_from_camera.inverse();
    let normal = camera_from_table.rotation * Vector3::z();
    TablePlane {
        normal,
        offset: normal.dot(&camera_from_table.translation.vector),
        clearance: 0.0,
    }
}

/// The network, in process: each view's cropped cloud is sampled to the
/// model's `num_points` (without replacement, padded with random repeats when
/// short, as GSNet does), then `GraspNet::infer` gives grasps and, for the
/// full variant, the occupancy of its query voxels (scored as IoU / F1).
/// With a [`CollisionCheck`], grasps that collide with the view's whole
/// observed cloud (and the predicted occupancy) or dip under the known table
/// plane are dropped, through the planner's own filter. A `width_margin`
/// opens every grasp wider before the check, as the service's option does.
pub struct ModelPlanner<'a> {
    /// The loaded network.
    pub net: &'a crate::model::net::GraspNet,
    /// Seed of the point sampling and of the model's FPS.
    pub seed: u64,
    /// Collision check before scoring.
    pub collision: CollisionCheck,
    /// Its parameters (the service's: `planner::served_collision`).
    pub collision_config: CollisionConfig,
    /// Added to every grasp's width (m), capped at the gripper's maximum.
    pub width_margin: f32,
    /// p(occupied) from which a query voxel joins the occupancy check (the
    /// service's: `planner::OCCUPIED_PROBABILITY`).
    pub occupied_probability: f32,
    /// The fraction of such a voxel's edge the gripper regions grow by to
    /// reach its centre (the service's: `planner::OCCUPIED_GROWTH`).
    pub occupied_growth: f32,
    /// The occupancy of its query voxels the full model's grasp features and
    /// the occupancy check read: its own prediction, or a diagnostic's.
    pub occupancy_input: OccupancyInput,
}

/// What the full model is told about its query voxels' occupancy.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum OccupancyInput {
    /// Its own prediction (the model as trained and served).
    #[default]
    Predicted,
    /// The scene's true occupancy (reads the scene): the AP that perfect
    /// local occupancy would allow these weights.
    True,
    /// Every query voxel occupied: the shape features then see the gripper
    /// region's outline, not the object; the AP lost says how much the grasp
    /// head leans on the occupancy.
    AllOccupied,
}

impl<'a> ModelPlanner<'a> {
    /// `net` on its own prediction, no collision check, no width margin, and
    /// the service's check parameters for when a check is asked for.
    pub fn new(net: &'a crate::model::net::GraspNet, seed: u64) -> Self {
        Self {
            net,
            seed,
            collision: CollisionCheck::None,
            collision_config: crate::planner::served_collision(),
            width_margin: 0.0,
            occupied_probability: crate::planner::OCCUPIED_PROBABILITY,
            occupied_growth: crate::planner::OCCUPIED_GROWTH,
            occupancy_input: OccupancyInput::Predicted,
        }
    }
}

impl GraspSource for ModelPlanner<'_> {
    fn name(&self) -> String {
        format!("model:{}", self.net.config().preset)
    }

    fn plan(&mut self, view: &ViewInput) -> anyhow::Result<Inference> {
        let points = &view.cloud.points;
        anyhow::ensure!(
            !points.is_empty(),
            "scene {} view {}: empty cloud",
            view.scene_index,
            view.view_index
        );
        let seed = self.seed ^ ((view.scene_index as u64) << 20) ^ view.view_index as u64;
        let sampled = sample_points(points, self.net.config().num_points, seed);
        let inferred = match self.occupancy_input {
            OccupancyInput::Predicted => self.net.infer(&[&sampled], seed)?,
            OccupancyInput::True => {
                let truth = |_: usize, centres: &[Point3]| {
                    centres
                        .iter()
                        .map(|c| f32::from(u8::from(view.occupied(c))))
                        .collect()
                };
                self.net.infer_given_occupancy(&[&sampled], seed, &truth)?
            }
            OccupancyInput::AllOccupied => {
                let all = |_: usize, centres: &[Point3]| vec![1.0; centres.len()];
                self.net.infer_given_occupancy(&[&sampled], seed, &all)?
            }
        };
        let mut inference = inferred
            .into_iter()
            .next()
            .ok_or_else(|| anyhow::anyhow!("the model returned no result"))?;
        widen(&mut inference.grasps, self.width_margin, MAX_WIDTH);
        let checked =
            |extra: &[Point3]| CollisionDetector::new(points, extra, self.collision_config);
        let detector = match (self.collision, &inference.occupancy) {
            (CollisionCheck::None, _) => return Ok(inference),
            (CollisionCheck::Exact, _) => {
                let judge = view.judge();
                inference.grasps.retain(|g| {
                    let (outcome, _) = judge.judge(g, judge.object_of(g));
                    !matches!(
                        outcome,
                        Outcome::HitsTable | Outcome::HitsClutter | Outcome::HitsTarget
                    )
                });
                return Ok(inference);
            }
            (CollisionCheck::Observed, _) => checked(&[]),
            (CollisionCheck::Occupancy, Some(occupancy)) => with_occupancy(
                checked(&[]),
                occupancy,
                self.occupied_probability,
                self.occupied_growth,
            ),
            (CollisionCheck::Occupancy, None) => {
                anyhow::bail!("--collision-check occupancy needs a model that predicts occupancy")
            }
            (CollisionCheck::TrueSurface, _) => {
                let camera_from_table = view.table_from_camera.inverse();
                let surface: Vec<Point3> = view
                    .collider
                    .surface_points()
                    .map(|p| camera_from_table * p)
                    .collect();
                checked(&surface)
            }
        };
        let table = table_in_camera(&view.table_from_camera);
        let keep = collision_filter(detector, Some(table));
        inference.grasps.retain(|g| keep(g));
        Ok(inference)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::UnitQuaternion;

    #[test]
    fn perfect_ranking_puts_lower_mu_first_and_failures_last_whatever_the_own_score() {
        let order = [
            quality_rank_score(0.2, 0.0),
            quality_rank_score(0.4, 1.0),
            quality_rank_score(1.2, 5.0),
            quality_rank_score(-1.0, 1.0),
            quality_rank_score(-1.0, 0.0),
        ];
        assert!(order.windows(2).all(|w| w[0] > w[1]), "{order:?}");
    }

    #[test]
    fn the_table_plane_in_camera_measures_height_above_the_table() {
        let table_from_camera = Isometry3::from_parts(
            nalgebra::Translation3::new(0.1, -0.2, 0.6),
            UnitQuaternion::from_euler_angles(2.5, 0.3, -0.7),
        );
        let table = table_in_camera(&table_from_camera);
        let camera_from_table = table_from_camera.inverse();
        for (p, height) in [
            (Point3::new(0.0, 0.0, 0.1), 0.1),
            (Point3::new(0.3, -0.1, 0.0), 0.0),
            (Point3::new(-0.2, 0.4, -0.05), -0.05),
        ] {
            let in_camera = camera_from_table * p;
            assert!((table.height(&in_camera) - height).abs() < 1e-5, "{p:?}");
        }
    }
}
