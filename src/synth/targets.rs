//! Training targets of one view, assembled as GSNet does (spec §3.3–§3.6),
//! from per-object labels, the scene's collision masks and the camera pose.
//!
//! # For the training loop
//! 1. Load a scene ([`super::dataset`]) to get its [`Scene`] and
//!    [`SceneLabels`], and a view to get its cloud and `table_from_camera`.
//! 2. `let t = ViewTargets::new(&scene, &labels, &table_from_camera);`
//! 3. Per cloud point: `objectness` is `id > 0`; point graspness is stored in
//!    the view file, or recomputed with [`ViewTargets::point_graspness`].
//! 4. After FPS of the seeds (camera frame): `let s = t.assign_seeds(&seeds);`
//!    then per seed [`ViewTargets::view_graspness`] (300 targets, camera
//!    template views) and, for the view index chosen by the network,
//!    [`ViewTargets::grasp_slice`]: 12×4 μ (0 = no force closure, scene
//!    collisions already masked), widths, and the crop rotation
//!    `R_P·R(−v_obj[idx], 0)` (§3.3).
//! 5. Occupancy targets for arbitrary query voxel centres in the camera frame:
//!    [`ViewTargets::occupied`] (exact containment in an object or the table).
//!
//! μ codes: label files store μ as `u8` k meaning μ = k/10 (0 = none). The
//! scene collision mask sets colliding grasps to 0, as GSNet does.

use crate::geometry::{Isometry3, Matrix3, Point3};
use crate::grasp::views::{
    NUM_ANGLES, NUM_DEPTHS, NUM_VIEWS, angle_bin, depth_bin, rotation_from_approach, template_views,
};
use crate::synth::collide::{GripperPose, SceneCollider};
use crate::synth::labels::{GRASPS_PER_POINT, ObjectLabels};
use crate::synth::scene::Scene;
use rayon::prelude::*;
use std::sync::Arc;

/// Point graspness counts grasps with 0 < μ ≤ 0.8 (spec §3.4).
pub const POINT_GRASPNESS_MU: u8 = 8;
/// View graspness counts grasps with 0 < μ ≤ 0.6 (spec §3.5).
pub const VIEW_GRASPNESS_MU: u8 = 6;
/// Grasps per view (12 angles × 4 depths).
pub const GRASPS_PER_VIEW: usize = NUM_ANGLES * NUM_DEPTHS;

/// Collision masks of every object's label grasps in one scene, and the
/// resulting scene-level μ codes.
pub struct SceneLabels {
    /// Per scene object (same order as `Scene::objects`).
    pub objects: Vec<ObjectSceneLabels>,
    /// Raw point graspness g_k of every label point (spec §3.4), per object.
    graspness: Vec<Vec<f32>>,
}

/// One object's labels inside a scene.
pub struct ObjectSceneLabels {
    /// The object's labels (object frame), shared across scenes.
    pub labels: Arc<ObjectLabels>,
    /// Bit-packed scene collision mask over `P × 14400` grasps (bit `g % 8` of
    /// byte `g / 8`): set where a label-positive grasp meets another object or
    /// the table.
    pub collision: Vec<u8>,
}

impl ObjectSceneLabels {
    /// μ code of grasp `g` in this scene: 0 when not force closure, in
    /// self-collision or in scene collision.
    pub fn mu(&self, g: usize) -> u8 {
        if self.labels.positive(g) && self.collision[g / 8] & (1 << (g % 8)) == 0 {
            self.labels.mu[g]
        } else {
            0
        }
    }

    /// Number of label points.
    pub fn num_points(&self) -> usize {
        self.labels.points.len()
    }
}

impl SceneLabels {
    /// Joins objects' labels and collision masks; precomputes point graspness.
    pub fn new(objects: Vec<ObjectSceneLabels>) -> Self {
        let graspness = objects
            .par_iter()
            .map(|o| {
                (0..o.num_points())
                    .map(|p| {
                        let base = p * GRASPS_PER_POINT;
                        let good = (base..base + GRASPS_PER_POINT)
                            .filter(|&g| {
                                let mu = o.mu(g);
                                mu > 0 && mu <= POINT_GRASPNESS_MU
                            })
                            .count();
                        good as f32 / GRASPS_PER_POINT as f32
                    })
                    .collect()
            })
            .collect();
        Self { objects, graspness }
    }

    /// Raw point graspness of label point `point` of scene object `object`.
    pub fn label_graspness(&self, object: usize, point: usize) -> f32 {
        self.graspness[object][point]
    }

    /// Computes the scene collision masks: every label-positive grasp of every
    /// object, gripper model (b) against the other objects and the table.
    /// `labels[k]` are the labels of `scene.objects[k]`.
    pub fn compute(
        scene: &Scene,
        labels: Vec<Arc<ObjectLabels>>,
        collider: &SceneCollider,
    ) -> Self {
        let views = template_views();
        let objects = scene
            .objects
            .iter()
            .zip(labels)
            .map(|(object, labels)| {
                let pose = object.table_from_object;
                let collision: Vec<u8> = (0..labels.points.len())
                    .into_par_iter()
                    .flat_map_iter(|p| {
                        let point = pose * labels.points[p];
                        let mut bits = vec![0u8; GRASPS_PER_POINT / 8];
                        for (v, view) in views.iter().enumerate() {
                            let approach = pose.rotation * -view;
                            for a in 0..NUM_ANGLES {
                                let rotation = rotation_from_approach(&approach, angle_bin(a));
                                for d in 0..NUM_DEPTHS {
                                    let local = ((v * NUM_ANGLES) + a) * NUM_DEPTHS + d;
                                    let g = p * GRASPS_PER_POINT + local;
                                    if !labels.positive(g) {
                                        continue;
                                    }
                                    let gripper = GripperPose {
                                        rotation,
                                        translation: point.coords,
                                        width: labels.width[g],
                                        depth: depth_bin(d),
                                    };
                                    if collider.collides(&gripper, Some(object.id)) {
                                        bits[local / 8] |= 1 << (local % 8);
                                    }
                                }
                            }
                        }
                        bits
                    })
                    .collect();
                ObjectSceneLabels { labels, collision }
            })
            .collect();
        Self::new(objects)
    }
}

/// A seed's label: the nearest label point over all objects.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SeedLabel {
    /// Index into `Scene::objects` / `SceneLabels::objects`.
    pub object: usize,
    /// Label point index within that object.
    pub point: usize,
    /// Distance from the seed to the label point (m).
    pub distance: f32,
}

/// The 12×4 labels of one seed at one camera view (spec §3.6).
#[derive(Clone, Debug, PartialEq)]
pub struct GraspSlice {
    /// μ per (angle, depth), flat index `a·4 + d`; 0 = no force closure.
    pub mu: [f32; GRASPS_PER_VIEW],
    /// Width per (angle, depth) (m).
    pub width: [f32; GRASPS_PER_VIEW],
    /// The crop rotation R_P·R(−v_obj[idx], 0), camera frame.
    pub crop_rotation: Matrix3,
}

/// The targets of one view of a scene.
pub struct ViewTargets<'a> {
    scene: &'a Scene,
    labels: &'a SceneLabels,
    table_from_camera: Isometry3,
    /// Per object: camera-frame label points.
    points: Vec<Vec<Point3>>,
    /// Per object: object view index for each camera template view.
    view_map: Vec<Vec<u16>>,
    /// Per object: camera-frame rotation of the object.
    camera_from_object: Vec<Isometry3>,
    /// Per object: bounding sphere (centre, radius) of its label points.
    spheres: Vec<(Point3, f32)>,
}

impl<'a> ViewTargets<'a> {
    /// Moves every object's labels into the camera frame of this view.
    pub fn new(scene: &'a Scene, labels: &'a SceneLabels, table_from_camera: &Isometry3) -> Self {
        let views = template_views();
        let camera_from_table = table_from_camera.inverse();
        let mut points: Vec<Vec<Point3>> = Vec::new();
        let mut view_map = Vec::new();
        let mut camera_from_object = Vec::new();
        for (object, object_labels) in scene.objects.iter().zip(&labels.objects) {
            let pose = camera_from_table * object.table_from_object;
            points.push(
                object_labels
                    .labels
                    .points
                    .iter()
                    .map(|p| pose * p)
                    .collect(),
            );
            let rotated: Vec<_> = views.iter().map(|v| pose.rotation * v).collect();
            view_map.push(
                views
                    .iter()
                    .map(|target| {
                        let mut best = (f32::NEG_INFINITY, 0u16);
                        for (i, r) in rotated.iter().enumerate() {
                            let c = r.dot(target);
                            if c > best.0 {
                                best = (c, i as u16);
                            }
                        }
                        best.1
                    })
                    .collect(),
            );
            camera_from_object.push(pose);
        }
        let spheres = points
            .iter()
            .map(|ps| {
                let n = ps.len().max(1) as f32;
                let sum = ps.iter().fold(Point3::origin().coords, |a, p| a + p.coords);
                let c = Point3::from(sum / n);
                let r = ps.iter().map(|p| (p - c).norm()).fold(0.0f32, f32::max);
                (c, r)
            })
            .collect();
        Self {
            scene,
            labels,
            table_from_camera: *table_from_camera,
            points,
            view_map,
            camera_from_object,
            spheres,
        }
    }

    /// Nearest label point of each camera-frame point (no cut-off).
    ///
    /// Objects are visited in order of the lower bound `|q − c| − r` of their
    /// label points' bounding sphere and skipped once that bound exceeds the
    /// best distance, so far-away table points cost one pass over a few
    /// objects rather than a search through empty space.
    pub fn assign_seeds(&self, seeds: &[Point3]) -> Vec<Option<SeedLabel>> {
        seeds
            .par_iter()
            .map(|s| {
                let mut order: Vec<(f32, usize)> = self
                    .spheres
                    .iter()
                    .enumerate()
                    .map(|(o, (c, r))| (((s - c).norm() - r).max(0.0), o))
                    .collect();
                order.sort_by(|a, b| a.0.total_cmp(&b.0));
                let mut best: Option<SeedLabel> = None;
                for (bound, object) in order {
                    if best.is_some_and(|b| bound * bound > b.distance) {
                        break;
                    }
                    for (point, p) in self.points[object].iter().enumerate() {
                        let d = (p - s).norm_squared();
                        if best.is_none_or(|b| d < b.distance) {
                            best = Some(SeedLabel {
                                object,
                                point,
                                distance: d,
                            });
                        }
                    }
                }
                best.map(|b| SeedLabel {
                    distance: b.distance.sqrt(),
                    ..b
                })
            })
            .collect()
    }

    /// Point graspness of camera-frame points (spec §3.4): the g of the
    /// nearest label point, min-max normalised over these points (all zero
    /// when the range is zero or there are no labels).
    pub fn point_graspness(&self, points: &[Point3]) -> Vec<f32> {
        let raw: Vec<f32> = self
            .assign_seeds(points)
            .iter()
            .map(|s| s.map_or(0.0, |s| self.labels.label_graspness(s.object, s.point)))
            .collect();
        let lo = raw.iter().copied().fold(f32::INFINITY, f32::min);
        let hi = raw.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        if hi.partial_cmp(&lo) != Some(std::cmp::Ordering::Greater) {
            return vec![0.0; raw.len()];
        }
        raw.iter().map(|v| (v - lo) / (hi - lo)).collect()
    }

    /// View graspness of a seed over the 300 camera template views (spec
    /// §3.5): per view the fraction of its 48 grasps with 0 < μ ≤ 0.6,
    /// min-max normalised with ε = 1e-5.
    pub fn view_graspness(&self, seed: &SeedLabel) -> [f32; NUM_VIEWS] {
        let o = &self.labels.objects[seed.object];
        let base = seed.point * GRASPS_PER_POINT;
        let mut per_object_view = [0f32; NUM_VIEWS];
        for (v, u) in per_object_view.iter_mut().enumerate() {
            let start = base + v * GRASPS_PER_VIEW;
            let good = (start..start + GRASPS_PER_VIEW)
                .filter(|&g| {
                    let mu = o.mu(g);
                    mu > 0 && mu <= VIEW_GRASPNESS_MU
                })
                .count();
            *u = good as f32 / GRASPS_PER_VIEW as f32;
        }
        let map = &self.view_map[seed.object];
        let mut out = [0f32; NUM_VIEWS];
        for (j, o) in out.iter_mut().enumerate() {
            *o = per_object_view[map[j] as usize];
        }
        let lo = out.iter().copied().fold(f32::INFINITY, f32::min);
        let hi = out.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        for o in &mut out {
            *o = (*o - lo) / (hi - lo + 1e-5);
        }
        out
    }

    /// Object view index that camera template view `view` maps to.
    pub fn object_view(&self, seed: &SeedLabel, view: usize) -> usize {
        self.view_map[seed.object][view] as usize
    }

    /// The 12×4 μ and widths of a seed at camera template view `view`, with
    /// the matching crop rotation (spec §3.3, §3.6).
    pub fn grasp_slice(&self, seed: &SeedLabel, view: usize) -> GraspSlice {
        let o = &self.labels.objects[seed.object];
        let object_view = self.object_view(seed, view);
        let start = seed.point * GRASPS_PER_POINT + object_view * GRASPS_PER_VIEW;
        let mut mu = [0f32; GRASPS_PER_VIEW];
        let mut width = [0f32; GRASPS_PER_VIEW];
        for k in 0..GRASPS_PER_VIEW {
            mu[k] = o.mu(start + k) as f32 / 10.0;
            width[k] = o.labels.width[start + k];
        }
        let pose = &self.camera_from_object[seed.object];
        let v_obj = template_views()[object_view];
        let crop_rotation =
            pose.rotation.to_rotation_matrix().into_inner() * rotation_from_approach(&-v_obj, 0.0);
        GraspSlice {
            mu,
            width,
            crop_rotation,
        }
    }

    /// Exact occupancy of a camera-frame point (inside an object or the table).
    pub fn occupied(&self, point_camera: &Point3) -> bool {
        self.scene
            .occupied(&(self.table_from_camera * point_camera))
    }

    /// Camera-frame label points of scene object `object`.
    pub fn label_points(&self, object: usize) -> &[Point3] {
        &self.points[object]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::render::look_at;
    use parry3d::shape::SharedShape;

    /// One box far from everything, two label points: point 0 good only at
    /// object view 7 (μ 0.3 for all 48), point 1 never force closure.
    fn setup() -> (Scene, SceneLabels) {
        let pose = Isometry3::new(
            crate::geometry::Vector3::new(0.0, 0.0, 0.05),
            crate::geometry::Vector3::new(0.3, -0.2, 0.9),
        );
        let scene = Scene::from_poses(vec![(0, SharedShape::cuboid(0.02, 0.02, 0.02), pose)]);
        let n = 2 * GRASPS_PER_POINT;
        let mut mu = vec![0u8; n];
        mu[7 * GRASPS_PER_VIEW..8 * GRASPS_PER_VIEW].fill(3);
        let labels = Arc::new(ObjectLabels {
            points: vec![Point3::new(0.0, 0.0, 0.02), Point3::new(0.02, 0.0, 0.0)],
            normals: vec![crate::geometry::Vector3::z(), crate::geometry::Vector3::x()],
            mu,
            width: vec![0.05; n],
            self_collision: vec![false; n],
        });
        let collision = vec![0u8; n / 8];
        (
            scene,
            SceneLabels::new(vec![ObjectSceneLabels { labels, collision }]),
        )
    }

    #[test]
    fn views_are_reindexed_to_camera_templates() {
        let (scene, labels) = setup();
        let camera = look_at(&Point3::new(0.3, 0.1, 0.5), &Point3::origin());
        let t = ViewTargets::new(&scene, &labels, &camera);
        let seed = t
            .assign_seeds(&[t.label_points(0)[0] + crate::geometry::Vector3::new(0.001, 0.0, 0.0)])
            [0]
        .unwrap();
        assert_eq!((seed.object, seed.point), (0, 0));
        assert!((seed.distance - 0.001).abs() < 1e-5);
        let views = template_views();
        let g = t.view_graspness(&seed);
        // Camera views mapping to object view 7 are the maxima (≈1), the rest 0.
        let hot: Vec<usize> = (0..NUM_VIEWS)
            .filter(|&j| t.object_view(&seed, j) == 7)
            .collect();
        assert!(!hot.is_empty());
        for (j, gj) in g.iter().enumerate() {
            let expect = if hot.contains(&j) { 1.0 } else { 0.0 };
            assert!((gj - expect).abs() < 1e-3, "view {j}: {gj}");
        }
        // The slice at a hot view carries μ 0.3 and the crop rotation's approach is
        // the rotated object view 7, close to the camera template view.
        let j = hot[0];
        let slice = t.grasp_slice(&seed, j);
        assert!(slice.mu.iter().all(|&m| (m - 0.3).abs() < 1e-6));
        let camera_from_object = camera.inverse() * scene.objects[0].table_from_object;
        let approach = slice.crop_rotation.column(0).into_owned();
        assert!((approach + camera_from_object.rotation * views[7]).norm() < 1e-5);
        assert!(approach.dot(&-views[j]) > 0.95);
    }

    #[test]
    fn point_graspness_is_min_max_normalised() {
        let (scene, labels) = setup();
        let camera = look_at(&Point3::new(0.3, 0.1, 0.5), &Point3::origin());
        let t = ViewTargets::new(&scene, &labels, &camera);
        let p = [t.label_points(0)[0], t.label_points(0)[1]];
        assert_eq!(t.point_graspness(&p), vec![1.0, 0.0]);
        assert_eq!(t.point_graspness(&p[1..]), vec![0.0]);
        // A point inside the box is occupied, one above it is not.
        let inside = camera.inverse() * Point3::new(0.0, 0.0, 0.05);
        let above = camera.inverse() * Point3::new(0.0, 0.0, 0.1);
        assert!(t.occupied(&inside) && !t.occupied(&above));
    }
}
