//! From a raw cloud and per-request options to a ranked grasp list:
//! preprocessing ([`crate::geometry::workspace`]), the model, then the
//! post-processing chain approach cone → max opening → min score → (target
//! mask, collision check, NMS, top-k together), counting what each stage
//! removed. A grasp the filters drop suppresses no neighbour in NMS (as GSNet
//! checks collisions before the benchmark's NMS): the target mask and the
//! collision check run inside NMS, best grasp first, on the grasps it would
//! keep, until `max_grasps` are kept ([`crate::grasp::nms::select`]); so a
//! grasp is counted at the first stage that removed it, in the order NMS,
//! target, collision, and what was never reached under `top_k`.
//!
//! [`Planner::plan_batch`] is synchronous and transport-free: the service's
//! batcher calls it on a worker thread, and `occugrasp eval --planner model`
//! calls it in-process.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use rayon::prelude::*;

use crate::geometry::workspace::{self, Crop, CropMode};
use crate::geometry::{Isometry3, Matrix3, Point3, Vector3};
use crate::grasp::collision::{CollisionConfig, CollisionDetector, TablePlane};
use crate::grasp::gripper::EvalGripper;
use crate::grasp::nms::{NmsConfig, select};
use crate::grasp::{Grasp, MAX_WIDTH, widen};
use crate::model::{Inference, Occupancy};

/// Default number of grasps returned.
pub const DEFAULT_MAX_GRASPS: usize = 50;
/// Most grasps one request may ask for.
pub const MAX_GRASPS_LIMIT: usize = 1024;
/// Fewest valid points (and points inside the workspace) a cloud must have.
pub const DEFAULT_MIN_POINTS: usize = 64;
/// NMS thresholds (graspnet-spec §5): translation (m) and rotation (rad).
pub const NMS_TRANSLATION: f32 = 0.03;
pub const NMS_ROTATION: f32 = std::f32::consts::PI / 6.0;
/// Default [`PlanOptions::width_margin`] (m): with the served check, within
/// 0.2 AP of the best margin (5 mm) on the validation scenes for both models,
/// and 5 mm a side for an arm's pose error (README "A finer collision check
/// (session 22)").
pub const DEFAULT_WIDTH_MARGIN: f32 = 0.01;
/// The width margins a request (or `occugrasp eval`) may ask for (m).
pub const WIDTH_MARGIN_RANGE: std::ops::RangeInclusive<f32> = 0.0..=MAX_WIDTH;
/// The pre-grasp pose sits this far back along the approach (m).
pub const PRE_GRASP_OFFSET: f32 = 0.1;
/// The palm face sits this far behind the grasp point (graspnet-spec §1.4 (b)).
const PALM_OFFSET: f32 = 0.02;

/// What the planner needs from a model. `infer` takes clouds already cropped
/// and sampled to [`ModelInfo::num_points`] points and returns one
/// [`Inference`] per cloud.
pub trait GraspModel: Send + Sync {
    fn info(&self) -> ModelInfo;
    fn infer(&self, clouds: &[&[Point3]], seed: u64) -> anyhow::Result<Vec<Inference>>;
}

/// Who the model is (served on `/v1/model` and `GetModelInfo`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ModelInfo {
    pub model_id: String,
    pub preset: String,
    pub variant: String,
    /// "file:<path>" or "seed:<n>".
    pub weights: String,
    /// Seeded, untrained weights: grasps are meaningless.
    pub untrained: bool,
    /// Points sampled from each cropped cloud.
    pub num_points: usize,
}

/// Grasps within `max_angle` (rad) of `direction` (unit, camera frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ApproachCone {
    pub direction: Vector3,
    pub max_angle: f32,
}

/// Per-request options, validated (see `service::decode`).
#[derive(Clone, Debug, PartialEq)]
pub struct PlanOptions {
    pub max_grasps: usize,
    pub min_score: Option<f32>,
    pub collision_check: bool,
    pub return_occupancy: bool,
    /// `None`: the table-plane crop.
    pub workspace: Option<Crop>,
    pub base_from_camera: Option<Isometry3>,
    pub approach_cone: Option<ApproachCone>,
    pub max_opening: Option<f32>,
    /// Every grasp opens this much wider than the model's width (m), up to
    /// `max_opening` or [`MAX_WIDTH`], before the collision check.
    pub width_margin: f32,
    pub target_label: Option<u32>,
    pub seed: u64,
}

impl Default for PlanOptions {
    fn default() -> Self {
        Self {
            max_grasps: DEFAULT_MAX_GRASPS,
            min_score: None,
            collision_check: true,
            return_occupancy: false,
            workspace: None,
            base_from_camera: None,
            approach_cone: None,
            max_opening: None,
            width_margin: DEFAULT_WIDTH_MARGIN,
            target_label: None,
            seed: 0,
        }
    }
}

/// One cloud to plan on (camera frame), with optional per-point labels for
/// [`PlanOptions::target_label`].
#[derive(Clone, Debug, Default)]
pub struct PlanInput {
    pub cloud: Vec<Point3>,
    pub labels: Option<Vec<u32>>,
    pub options: PlanOptions,
}

/// A grasp's pose in the robot base frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BasePose {
    pub rotation: Matrix3,
    pub translation: Vector3,
    /// The grasp translation moved [`PRE_GRASP_OFFSET`] back along the approach.
    pub pre_grasp_translation: Vector3,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlannedGrasp {
    /// Camera frame.
    pub grasp: Grasp,
    /// Set when the request gave `camera_to_base`.
    pub base: Option<BasePose>,
}

/// Whether the collision check ran.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CollisionStatus {
    NotRequested,
    Applied,
}

/// Grasps removed by each post-processing stage.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Removed {
    pub candidates: usize,
    pub nms: usize,
    pub approach_cone: usize,
    pub max_opening: usize,
    pub min_score: usize,
    pub target: usize,
    pub collision: usize,
    pub top_k: usize,
}

#[derive(Clone, Debug)]
pub struct PlanOutput {
    /// Best first.
    pub grasps: Vec<PlannedGrasp>,
    pub occupancy: Option<Occupancy>,
    /// Wall time per stage (ms), in execution order.
    pub stage_ms: Vec<(String, f64)>,
    pub removed: Removed,
    pub collision: CollisionStatus,
    pub warnings: Vec<String>,
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// The cloud cannot be planned on (too few valid points, empty workspace).
    #[error("{0}")]
    Input(String),
    /// The model failed; not the caller's fault.
    #[error("model failure: {0}")]
    Model(String),
}

/// What planning one input gives.
pub type PlanResult = Result<PlanOutput, PlanError>;

/// The model plus the pre- and post-processing around it.
pub struct Planner {
    model: Arc<dyn GraspModel>,
    info: ModelInfo,
    min_points: usize,
    forwards: AtomicU64,
}

impl Planner {
    pub fn new(model: Arc<dyn GraspModel>) -> Self {
        let info = model.info();
        Self {
            model,
            info,
            min_points: DEFAULT_MIN_POINTS,
            forwards: AtomicU64::new(0),
        }
    }

    /// Sets the fewest valid points a cloud must have.
    pub fn with_min_points(mut self, min_points: usize) -> Self {
        self.min_points = min_points.max(1);
        self
    }

    pub fn model_info(&self) -> &ModelInfo {
        &self.info
    }

    /// Model forward passes run so far (one per planned cloud).
    pub fn forward_passes(&self) -> u64 {
        self.forwards.load(Ordering::Relaxed)
    }

    /// Plans every input, the batch's clouds in parallel over the cores, each
    /// through its own forward, and hands each result to `deliver` (with the
    /// input's index) as soon as it is done. A joint forward over the batch
    /// gives the same answers but spreads each op over both cores with little
    /// work per thread: `occugrasp bench --points 20000 --concurrency 1,8`
    /// measured the joint forward of 8 clouds at 73.7 ms per cloud, while
    /// separate forwards served c = 8 at 20.4 req/s (49 ms per cloud).
    pub fn plan_batch(&self, inputs: &[PlanInput], deliver: &(dyn Fn(usize, PlanResult) + Sync)) {
        inputs
            .par_iter()
            .enumerate()
            .for_each(|(i, input)| deliver(i, self.plan(input)));
    }

    /// Plans one input through its own forward.
    pub fn plan(&self, input: &PlanInput) -> PlanResult {
        let started = Instant::now();
        let cloud = self.preprocess(input)?;
        let preprocess_ms = ms_since(started);
        self.forwards.fetch_add(1, Ordering::Relaxed);
        let mut inferences = self
            .model
            .infer(&[cloud.points.as_slice()], input.options.seed)
            .map_err(|error| PlanError::Model(format!("{error:#}")))?;
        match (inferences.pop(), inferences.is_empty()) {
            (Some(inference), true) => {
                Ok(self.postprocess(input, &cloud, inference, preprocess_ms))
            }
            _ => Err(PlanError::Model(
                "the model did not return one inference for one cloud".to_owned(),
            )),
        }
    }

    fn preprocess(&self, input: &PlanInput) -> Result<workspace::Preprocessed, PlanError> {
        let mode = match input.options.workspace {
            Some(crop) => CropMode::Given(crop),
            None => CropMode::Table,
        };
        workspace::preprocess(
            &input.cloud,
            mode,
            self.info.num_points,
            self.min_points,
            input.options.seed,
        )
        .map_err(|e| PlanError::Input(e.to_string()))
    }

    fn postprocess(
        &self,
        input: &PlanInput,
        cloud: &workspace::Preprocessed,
        inference: Inference,
        preprocess_ms: f64,
    ) -> PlanOutput {
        let started = Instant::now();
        let options = &input.options;
        let mut warnings = Vec::new();
        if self.info.untrained {
            warnings.push(format!(
                "the server runs untrained seeded weights ({}): grasps are not meaningful",
                self.info.weights
            ));
        }
        if options.workspace.is_none() && cloud.crop.is_none() {
            warnings.push(
                "no table plane with objects on it was found: the whole cloud was used".to_owned(),
            );
        }
        let mut grasps = inference.grasps;
        let mut removed = Removed {
            candidates: grasps.len(),
            ..Removed::default()
        };
        let not_finite = retain_count(&mut grasps, |g| g.score.is_finite());
        if let Some(cone) = cone_in_camera(options) {
            removed.approach_cone = retain_count(&mut grasps, |g| within_cone(g, &cone));
        }
        if let Some(max_opening) = options.max_opening {
            removed.max_opening = retain_count(&mut grasps, |g| g.width <= max_opening);
        }
        // After the opening filter: the margin never costs a grasp the gripper can make.
        widen(
            &mut grasps,
            options.width_margin,
            options.max_opening.unwrap_or(MAX_WIDTH),
        );
        // A non-finite score never passes (counted with min_score).
        removed.min_score = not_finite;
        if let Some(min_score) = options.min_score {
            removed.min_score += retain_count(&mut grasps, |g| g.score >= min_score);
        }
        let target_points: Option<Vec<Point3>> = match (options.target_label, &input.labels) {
            (Some(target), Some(labels)) => Some(
                cloud
                    .source_index
                    .iter()
                    .zip(&cloud.points)
                    .filter(|(source, _)| labels[**source] == target)
                    .map(|(_, p)| *p)
                    .collect(),
            ),
            _ => None,
        };
        let collision_free = options.collision_check.then(|| {
            collision_free(
                &input.cloud,
                cloud,
                inference.occupancy.as_ref(),
                options.seed,
            )
        });
        // The target and collision tests run inside NMS, on the grasps it
        // would keep, until max_grasps are kept: the same grasps as testing
        // all of them first, at a fraction of the cost (the model reads
        // several grasps out of each grasp point).
        let (mut off_target, mut colliding) = (0, 0);
        let nms = NmsConfig {
            translation: NMS_TRANSLATION,
            rotation: NMS_ROTATION,
        };
        let selection = select(&grasps, &nms, options.max_grasps, |g| {
            if let Some(points) = &target_points
                && !closes_on_any(g, points)
            {
                off_target += 1;
                return false;
            }
            if let Some(free) = &collision_free
                && !free(g)
            {
                colliding += 1;
                return false;
            }
            true
        });
        removed.target = off_target;
        removed.collision = colliding;
        removed.nms = selection.suppressed;
        removed.top_k = selection.unvisited;
        let collision = if options.collision_check {
            CollisionStatus::Applied
        } else {
            CollisionStatus::NotRequested
        };
        let grasps = selection
            .kept
            .iter()
            .map(|&i| PlannedGrasp {
                grasp: grasps[i],
                base: options.base_from_camera.map(|b| base_pose(&grasps[i], &b)),
            })
            .collect();
        let occupancy = match (options.return_occupancy, inference.occupancy) {
            (true, Some(occupancy)) => Some(occupancy),
            (true, None) => {
                warnings.push(format!(
                    "return_occupancy: the {} model predicts no occupancy",
                    self.info.variant
                ));
                None
            }
            (false, _) => None,
        };
        let mut stage_ms = vec![("preprocess".to_owned(), preprocess_ms)];
        stage_ms.extend(
            inference
                .stage_ms
                .iter()
                .map(|(stage, ms)| (format!("model.{stage}"), *ms)),
        );
        stage_ms.push(("postprocess".to_owned(), ms_since(started)));
        PlanOutput {
            grasps,
            occupancy,
            stage_ms,
            removed,
            collision,
            warnings,
        }
    }
}

fn ms_since(started: Instant) -> f64 {
    started.elapsed().as_secs_f64() * 1e3
}

/// Keeps the grasps `keep` accepts and returns how many it removed.
fn retain_count(grasps: &mut Vec<Grasp>, keep: impl Fn(&Grasp) -> bool) -> usize {
    let before = grasps.len();
    grasps.retain(keep);
    before - grasps.len()
}

/// Predicted voxels at or above this p(occupied) join the observed points in
/// the collision check: below the decoder's 0.5, as a missed collision costs
/// more than a grasp given up (README "Occupied voxels as volumes (session 23)").
pub const OCCUPIED_PROBABILITY: f32 = 0.3;
/// An occupied voxel collides when a gripper region grown by this fraction
/// of its edge reaches its centre: half an edge takes in the voxels a region
/// overlaps (all but those it clips at a corner); the centre alone (0) lets
/// through a finger that overlaps the voxel by less than half its edge.
pub const OCCUPIED_GROWTH: f32 = 0.5;
/// The service's collision threshold: any downsampled point in the gripper
/// regions rejects the grasp (GSNet's 0.01 tolerates one 1 cm point).
pub const SERVED_COLLISION_THRESHOLD: f32 = 0.0;
/// The voxel edge (m) the service's check downsamples the whole cropped cloud
/// to: GSNet's 1 cm centroids miss fingers that graze a surface by a few
/// millimetres (README "A finer collision check (session 22)").
pub const SERVED_COLLISION_VOXEL: f32 = 0.003;

/// At most this many cropped points feed the check (a seeded sample of larger
/// clouds): the downsampling costs ~30 ns a point, and the crops of the test
/// views (640×360) hold ~50,000, so their checks read every point.
pub const SERVED_COLLISION_MAX_POINTS: usize = 100_000;

/// The service's collision check: GSNet's finger, bottom and corridor
/// regions around the gripper GraspNet evaluates (palm 2 cm behind the grasp
/// point), at [`SERVED_COLLISION_VOXEL`] with [`SERVED_COLLISION_THRESHOLD`].
pub fn served_collision() -> CollisionConfig {
    CollisionConfig {
        voxel_size: SERVED_COLLISION_VOXEL,
        collision_threshold: SERVED_COLLISION_THRESHOLD,
        palm_depth: Some(EvalGripper::default().depth_base),
        ..CollisionConfig::default()
    }
}

/// Grasps may dip this far into a fitted table plane (plane-fit noise, m).
const TABLE_TOLERANCE: f32 = 0.005;

/// The collision test (graspnet-spec §4) against the observed points inside
/// the crop (all of them up to [`SERVED_COLLISION_MAX_POINTS`], not only the
/// model's sample: the check is finer than it), the predicted occupied
/// voxels, and the table plane when one was fitted.
fn collision_free(
    input: &[Point3],
    cloud: &workspace::Preprocessed,
    occupancy: Option<&Occupancy>,
    seed: u64,
) -> impl Fn(&Grasp) -> bool + use<> {
    let table = cloud.table.map(|plane| TablePlane {
        normal: plane.normal,
        offset: -plane.offset,
        clearance: -TABLE_TOLERANCE,
    });
    let cropped = &cloud.cropped_index;
    let observed: Vec<Point3> = if cropped.len() > SERVED_COLLISION_MAX_POINTS {
        workspace::sample_indices(cropped.len(), SERVED_COLLISION_MAX_POINTS, seed)
            .iter()
            .map(|&k| input[cropped[k]])
            .collect()
    } else {
        cropped.iter().map(|&i| input[i]).collect()
    };
    let mut detector = CollisionDetector::new(&observed, &[], served_collision());
    if let Some(occupancy) = occupancy {
        detector = with_occupancy(detector, occupancy, OCCUPIED_PROBABILITY, OCCUPIED_GROWTH);
    }
    collision_filter(detector, table)
}

/// `detector` with the voxels of `occupancy` at or above `probability` as
/// solid cells, reached by the gripper regions grown by `growth` of their edge
/// (the service's: [`OCCUPIED_PROBABILITY`], [`OCCUPIED_GROWTH`]).
pub fn with_occupancy(
    detector: CollisionDetector,
    occupancy: &Occupancy,
    probability: f32,
    growth: f32,
) -> CollisionDetector {
    let centres = occupied_centres(occupancy, probability);
    detector.with_volumes(centres, growth * occupancy.voxel_size)
}

/// The centres of the voxels of `occupancy` at or above `probability`.
fn occupied_centres(occupancy: &Occupancy, probability: f32) -> Vec<Point3> {
    occupancy
        .centres
        .iter()
        .zip(&occupancy.probability)
        .filter(|(_, p)| **p >= probability)
        .map(|(c, _)| *c)
        .collect()
}

/// Accepts the grasps that `detector` passes and that stay above the `table`.
pub fn collision_filter(
    detector: CollisionDetector,
    table: Option<TablePlane>,
) -> impl Fn(&Grasp) -> bool + use<> {
    move |grasp| detector.check_with_table(grasp, table.as_ref()).is_none()
}

/// The request's approach cone with its direction in the camera frame.
fn cone_in_camera(options: &PlanOptions) -> Option<ApproachCone> {
    let cone = options.approach_cone?;
    let direction = match &options.base_from_camera {
        Some(base_from_camera) => base_from_camera.rotation.inverse() * cone.direction,
        None => cone.direction,
    };
    Some(ApproachCone { direction, ..cone })
}

fn within_cone(grasp: &Grasp, cone: &ApproachCone) -> bool {
    let approach = grasp.rotation.column(0).into_owned();
    approach.dot(&cone.direction).clamp(-1.0, 1.0).acos() <= cone.max_angle
}

/// Whether any point lies between the jaws: from the palm face to the
/// fingertips along the approach, within the opening and the finger height.
fn closes_on_any(grasp: &Grasp, points: &[Point3]) -> bool {
    let to_gripper = grasp.rotation.transpose();
    points.iter().any(|p| {
        let q = to_gripper * (p.coords - grasp.translation);
        q.x >= -PALM_OFFSET
            && q.x <= grasp.depth
            && q.y.abs() <= grasp.width / 2.0
            && q.z.abs() <= grasp.height / 2.0
    })
}

fn base_pose(grasp: &Grasp, base_from_camera: &Isometry3) -> BasePose {
    let rotation = base_from_camera.rotation.to_rotation_matrix().into_inner() * grasp.rotation;
    let translation = (base_from_camera * Point3::from(grasp.translation)).coords;
    let approach = rotation.column(0).into_owned();
    BasePose {
        rotation,
        translation,
        pre_grasp_translation: translation - approach * PRE_GRASP_OFFSET,
    }
}

/// The served network behind [`GraspModel`].
pub struct ServedGraspNet {
    net: crate::model::GraspNet,
    info: ModelInfo,
}

impl ServedGraspNet {
    /// Seeded, untrained weights (development and tests only).
    pub fn seeded(config: crate::model::Config, seed: u64) -> anyhow::Result<Self> {
        let net = crate::model::GraspNet::new(config, seed)?;
        let c = net.config();
        let info = ModelInfo {
            model_id: format!("{}-{}-untrained-seed{seed}", c.preset, c.variant),
            preset: c.preset.clone(),
            variant: c.variant.to_string(),
            weights: format!("seed:{seed}"),
            untrained: true,
            num_points: c.num_points,
        };
        Ok(Self { net, info })
    }

    /// Trained weights from a safetensors file.
    pub fn load(path: &std::path::Path) -> anyhow::Result<Self> {
        let net = crate::model::GraspNet::load(path)?;
        let c = net.config();
        let stem = path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("weights");
        let info = ModelInfo {
            model_id: format!("{}-{}-{stem}", c.preset, c.variant),
            preset: c.preset.clone(),
            variant: c.variant.to_string(),
            weights: format!("file:{}", path.display()),
            untrained: false,
            num_points: c.num_points,
        };
        Ok(Self { net, info })
    }
}

impl GraspModel for ServedGraspNet {
    fn info(&self) -> ModelInfo {
        self.info.clone()
    }

    fn infer(&self, clouds: &[&[Point3]], seed: u64) -> anyhow::Result<Vec<Inference>> {
        self.net.infer(clouds, seed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grasp(score: f32, translation: Vector3, rotation: Matrix3) -> Grasp {
        Grasp {
            score,
            width: 0.05,
            height: 0.02,
            depth: 0.02,
            rotation,
            translation,
            object_id: -1,
        }
    }

    /// A model that returns the same grasps for every cloud.
    struct FixedGrasps(Vec<Grasp>);

    impl GraspModel for FixedGrasps {
        fn info(&self) -> ModelInfo {
            ModelInfo {
                model_id: "fixed".to_owned(),
                preset: "test".to_owned(),
                variant: "test".to_owned(),
                weights: "none".to_owned(),
                untrained: false,
                num_points: 64,
            }
        }

        fn infer(&self, clouds: &[&[Point3]], _seed: u64) -> anyhow::Result<Vec<Inference>> {
            Ok(clouds
                .iter()
                .map(|_| Inference {
                    grasps: self.0.clone(),
                    grasp_points: self.0.len(),
                    ..Inference::default()
                })
                .collect())
        }
    }

    #[test]
    fn a_grasp_the_collision_check_drops_suppresses_no_neighbour() {
        // The best grasp's right finger (y in (0.025, 0.035), x in (-0.04,
        // 0.02)) runs through a row of points; its neighbour 2 cm higher
        // (inside NMS's 3 cm, same rotation) clears them.
        let colliding = grasp(0.9, Vector3::new(0.0, 0.0, 0.5), Matrix3::identity());
        let clear = grasp(0.8, Vector3::new(0.0, 0.0, 0.52), Matrix3::identity());
        let cloud: Vec<Point3> = (0..64)
            .map(|i| Point3::new(-0.03 + 0.01 * (i % 5) as f32, 0.03, 0.5))
            .collect();
        let planner =
            Planner::new(Arc::new(FixedGrasps(vec![colliding, clear]))).with_min_points(1);
        let crop = Crop::camera_aligned(Point3::new(-1.0, -1.0, 0.0), Point3::new(1.0, 1.0, 1.0));
        let plan = |collision_check| {
            let input = PlanInput {
                cloud: cloud.clone(),
                labels: None,
                options: PlanOptions {
                    collision_check,
                    workspace: Some(crop),
                    width_margin: 0.0,
                    ..PlanOptions::default()
                },
            };
            planner.plan(&input).unwrap()
        };
        let checked = plan(true);
        assert_eq!(checked.grasps.len(), 1);
        assert_eq!(checked.grasps[0].grasp, clear);
        assert_eq!((checked.removed.collision, checked.removed.nms), (1, 0));
        let unchecked = plan(false);
        assert_eq!(unchecked.grasps.len(), 1);
        assert_eq!(unchecked.grasps[0].grasp, colliding);
        assert_eq!(unchecked.removed.nms, 1);
    }

    #[test]
    fn the_served_check_rejects_one_point_in_a_finger_that_gsnets_tolerates() {
        // A 5 cm grasp's gripper regions hold 108 voxels of 1 cm: one point
        // is 1/108, below GSNet's 0.01; the served check rejects any point.
        let one = grasp(0.9, Vector3::new(0.0, 0.0, 0.5), Matrix3::identity());
        let cloud = vec![Point3::new(-0.01, 0.03, 0.5)];
        let gsnet = collision_filter(
            CollisionDetector::new(&cloud, &[], CollisionConfig::default()),
            None,
        );
        assert!(gsnet(&one));
        let planner = Planner::new(Arc::new(FixedGrasps(vec![one]))).with_min_points(1);
        let input = PlanInput {
            cloud,
            labels: None,
            options: PlanOptions {
                collision_check: true,
                width_margin: 0.0,
                ..PlanOptions::default()
            },
        };
        let plan = planner.plan(&input).unwrap();
        assert!(plan.grasps.is_empty());
        assert_eq!(plan.removed.collision, 1);
    }

    #[test]
    fn the_served_check_reads_every_cropped_point_not_only_the_sample() {
        // 64 points are sampled for the model out of 6,401; the one in the
        // grasp's finger is not among them, yet the check sees it.
        let one = grasp(0.9, Vector3::new(0.0, 0.0, 0.5), Matrix3::identity());
        let finger = Point3::new(-0.01, 0.03, 0.5);
        let mut cloud: Vec<Point3> = (0..6400)
            .map(|i| Point3::new(0.3 + 0.001 * (i % 80) as f32, 0.001 * (i / 80) as f32, 0.6))
            .collect();
        cloud.push(finger);
        let planner = Planner::new(Arc::new(FixedGrasps(vec![one]))).with_min_points(1);
        let crop = Crop::camera_aligned(Point3::new(-1.0, -1.0, 0.0), Point3::new(1.0, 1.0, 1.0));
        let input = PlanInput {
            cloud,
            labels: None,
            options: PlanOptions {
                collision_check: true,
                workspace: Some(crop),
                width_margin: 0.0,
                ..PlanOptions::default()
            },
        };
        let sampled = planner.preprocess(&input).unwrap();
        assert_eq!(sampled.points.len(), 64);
        assert!(!sampled.points.contains(&finger));
        let plan = planner.plan(&input).unwrap();
        assert!(plan.grasps.is_empty());
        assert_eq!(plan.removed.collision, 1);
    }

    #[test]
    fn an_occupied_voxel_enters_the_check_as_its_volume_not_its_centre() {
        // The right finger spans y in (0.025, 0.035); the first voxel, centred
        // at y = 0.038, overlaps it by 2 mm; the second is not occupied enough.
        let g = grasp(1.0, Vector3::zeros(), Matrix3::identity());
        let occupancy = Occupancy {
            voxel_size: 0.01,
            centres: vec![Point3::new(0.0, 0.038, 0.0), Point3::new(0.0, -0.03, 0.0)],
            probability: vec![0.4, 0.2],
        };
        let centres = occupied_centres(&occupancy, OCCUPIED_PROBABILITY);
        assert_eq!(centres, occupancy.centres[..1]);
        let keeps = |grow: f32| {
            let detector = CollisionDetector::new(&[], &[], served_collision())
                .with_volumes(centres.clone(), grow);
            collision_filter(detector, None)(&g)
        };
        assert!(keeps(0.0), "the centre alone misses the finger");
        assert!(!keeps(OCCUPIED_GROWTH * occupancy.voxel_size));
        // A voxel 4 mm clear of the finger stays clear.
        let clear = [Point3::new(0.0, 0.044, 0.0)];
        let detector = CollisionDetector::new(&[], &[], served_collision())
            .with_volumes(clear.to_vec(), OCCUPIED_GROWTH * occupancy.voxel_size);
        assert!(collision_filter(detector, None)(&g));
    }

    #[test]
    fn the_base_pose_and_pre_grasp_follow_the_transform() {
        let base_from_camera = Isometry3::new(
            Vector3::new(0.5, 0.0, 1.0),
            Vector3::new(std::f32::consts::PI, 0.0, 0.0),
        );
        let g = grasp(
            1.0,
            Vector3::new(0.0, 0.0, 0.6),
            Matrix3::from_columns(&[Vector3::z(), Vector3::y(), -Vector3::x()]),
        );
        let base = base_pose(&g, &base_from_camera);
        assert!(
            (base.translation - Vector3::new(0.5, 0.0, 0.4)).norm() < 1e-5,
            "{base:?}"
        );
        // The camera looks down the base -z axis, so the approach is straight down.
        assert!((base.rotation.column(0) - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-5);
        assert!((base.pre_grasp_translation - Vector3::new(0.5, 0.0, 0.5)).norm() < 1e-5);
    }

    #[test]
    fn the_jaw_region_runs_from_the_palm_to_the_fingertips() {
        let g = grasp(1.0, Vector3::zeros(), Matrix3::identity());
        assert!(closes_on_any(&g, &[Point3::new(0.01, 0.02, 0.0)]));
        assert!(closes_on_any(&g, &[Point3::new(-0.015, 0.0, 0.005)]));
        assert!(
            !closes_on_any(&g, &[Point3::new(0.03, 0.0, 0.0)]),
            "past the fingertips"
        );
        assert!(
            !closes_on_any(&g, &[Point3::new(0.01, 0.03, 0.0)]),
            "outside the opening"
        );
        assert!(
            !closes_on_any(&g, &[Point3::new(0.01, 0.0, 0.02)]),
            "above the fingers"
        );
    }
}
