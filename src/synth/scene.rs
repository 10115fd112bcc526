//! Cluttered table scenes: library objects dropped on a table and settled with
//! rapier3d, plus the exact geometric queries every other part of the
//! benchmark asks of a scene (containment, occupancy, object ids).
//!
//! Frame: the *table frame*, z up, table top at z = 0. The table is a slab
//! `|x|, |y| ≤ 0.5`, `-0.05 ≤ z ≤ 0` (GraspNet's evaluation table, spec §5).
//! Object ids: 0 is the table, objects are 1..=n in scene order.
//!
//! Scenes are deterministic from (split, scene index, seed): the random stream
//! is a ChaCha8 seeded from those three, and rapier's solver is deterministic
//! on one thread for the same inputs.

use crate::geometry::convert::{point_to_parry, pose_from_parry, pose_to_parry, vector_to_parry};
use crate::geometry::{Isometry3, Point3, UnitQuaternion, Vector3};
use parry3d::shape::SharedShape;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::{ColliderBuilder, PhysicsWorld, RigidBodyBuilder};

/// Half the table's side length (m).
pub const TABLE_HALF_EXTENT: f32 = 0.5;
/// Table slab thickness below z = 0 (m).
pub const TABLE_THICKNESS: f32 = 0.05;
/// Object id of the table.
pub const TABLE_ID: u16 = 0;
/// Objects whose drop position is inside this square (±m) around the origin.
const DROP_HALF_EXTENT: f32 = 0.12;
/// Physics step (s) and the longest settling time (steps).
const SETTLE_DT: f32 = 1.0 / 120.0;
const SETTLE_MAX_STEPS: usize = 1200;

/// Errors of scene construction.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// Not enough candidate objects to fill a scene.
    #[error("a scene needs at least one candidate object, got none")]
    NoCandidates,
    /// The requested object count range is empty or outside 1..=250.
    #[error("object count range {0}..={1} is invalid")]
    BadCount(usize, usize),
}

/// One object resting in a scene.
#[derive(Clone)]
pub struct SceneObject {
    /// Scene object id (1-based; 0 is the table).
    pub id: u16,
    /// Index of the object in the candidate list the scene was drawn from.
    pub library_index: usize,
    /// Exact geometry in the object frame.
    pub shape: SharedShape,
    /// Pose of the object in the table frame.
    pub table_from_object: Isometry3,
    /// Bounding sphere in the table frame (centre, radius), for fast rejects.
    pub sphere_centre: Point3,
    /// Bounding sphere radius (m).
    pub sphere_radius: f32,
}

impl SceneObject {
    /// Places `shape` at `table_from_object`.
    pub fn new(
        id: u16,
        library_index: usize,
        shape: SharedShape,
        table_from_object: Isometry3,
    ) -> Self {
        let sphere = shape.compute_bounding_sphere(&pose_to_parry(&table_from_object));
        let c = sphere.center();
        Self {
            id,
            library_index,
            shape,
            table_from_object,
            sphere_centre: Point3::new(c.x, c.y, c.z),
            sphere_radius: sphere.radius(),
        }
    }

    /// Whether a table-frame point lies inside (or on) the object.
    pub fn contains(&self, point: &Point3) -> bool {
        if (point - self.sphere_centre).norm_squared() > self.sphere_radius * self.sphere_radius {
            return false;
        }
        let local = self.table_from_object.inverse_transform_point(point);
        self.shape.contains_local_point(point_to_parry(&local))
    }

    /// Lowest z of the object's table-frame bounding box.
    pub fn min_z(&self) -> f32 {
        self.shape
            .compute_aabb(&pose_to_parry(&self.table_from_object))
            .mins
            .z
    }
}

/// A settled scene: objects on the table.
#[derive(Clone)]
pub struct Scene {
    /// The objects, ids 1..=n in order.
    pub objects: Vec<SceneObject>,
}

/// How to draw a scene.
#[derive(Clone, Copy, Debug)]
pub struct SceneSpec {
    /// Fewest and most objects (inclusive).
    pub min_objects: usize,
    /// Most objects (inclusive).
    pub max_objects: usize,
}

impl Default for SceneSpec {
    fn default() -> Self {
        Self {
            min_objects: 5,
            max_objects: 10,
        }
    }
}

/// The random stream of scene `index` of split `split_tag` under `seed`.
pub fn scene_rng(split_tag: u64, index: u64, seed: u64) -> ChaCha8Rng {
    // splitmix64 of the three, so nearby indices give unrelated streams.
    let mut z = seed
        ^ split_tag.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ index.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    ChaCha8Rng::seed_from_u64(z ^ (z >> 31))
}

impl Scene {
    /// Draws 5–10 (per `spec`) of `candidates`, drops them above the table
    /// with random orientations and settles them. Objects that end up off the
    /// table are removed.
    pub fn generate(
        candidates: &[SharedShape],
        spec: SceneSpec,
        rng: &mut impl Rng,
    ) -> Result<Self, SceneError> {
        if candidates.is_empty() {
            return Err(SceneError::NoCandidates);
        }
        if spec.min_objects == 0 || spec.min_objects > spec.max_objects || spec.max_objects > 250 {
            return Err(SceneError::BadCount(spec.min_objects, spec.max_objects));
        }
        // A scene whose objects mostly rolled off is drawn again (same stream).
        for _ in 0..4 {
            let scene = Self::draw(candidates, spec, rng);
            if scene.objects.len() >= spec.min_objects.div_ceil(2) {
                return Ok(scene);
            }
        }
        Ok(Self::draw(candidates, spec, rng))
    }

    fn draw(candidates: &[SharedShape], spec: SceneSpec, rng: &mut impl Rng) -> Self {
        let count = rng.random_range(spec.min_objects..=spec.max_objects);
        let mut picks: Vec<usize> = (0..candidates.len()).collect();
        // Without replacement while candidates last, then with replacement.
        let mut chosen = Vec::with_capacity(count);
        for _ in 0..count {
            if picks.is_empty() {
                chosen.push(rng.random_range(0..candidates.len()));
            } else {
                chosen.push(picks.swap_remove(rng.random_range(0..picks.len())));
            }
        }
        let drops = drop_poses(candidates, &chosen, rng);
        let shapes: Vec<SharedShape> = chosen.iter().map(|&i| candidates[i].clone()).collect();
        let settled = settle(&shapes, &drops);
        let mut objects = Vec::with_capacity(count);
        for ((library_index, shape), pose) in chosen.into_iter().zip(shapes).zip(settled) {
            let t = pose.translation.vector;
            let on_table = t.x.abs() < TABLE_HALF_EXTENT - 0.05
                && t.y.abs() < TABLE_HALF_EXTENT - 0.05
                && t.z > -0.01;
            if on_table {
                let id = objects.len() as u16 + 1;
                objects.push(SceneObject::new(id, library_index, shape, pose));
            }
        }
        Self { objects }
    }

    /// Builds a scene from known poses (ids assigned in order).
    pub fn from_poses(items: Vec<(usize, SharedShape, Isometry3)>) -> Self {
        let objects = items
            .into_iter()
            .enumerate()
            .map(|(k, (library_index, shape, pose))| {
                SceneObject::new(k as u16 + 1, library_index, shape, pose)
            })
            .collect();
        Self { objects }
    }

    /// Id of what occupies a table-frame point: `Some(0)` for the table slab,
    /// `Some(id)` for an object, `None` for free space. Exact (parry
    /// containment).
    pub fn occupant(&self, point: &Point3) -> Option<u16> {
        if let Some(object) = self.objects.iter().find(|o| o.contains(point)) {
            return Some(object.id);
        }
        in_table(point).then_some(TABLE_ID)
    }

    /// Whether a table-frame point is inside an object or the table slab.
    pub fn occupied(&self, point: &Point3) -> bool {
        self.occupant(point).is_some()
    }

    /// Occupied 0.01-style voxel centres of the objects (not the table).
    ///
    /// Voxel `(i, j, k)` has centre `((i, j, k) + 0.5) · voxel` in the table
    /// frame; returned are the integer indices of centres inside an object.
    /// Table voxels are all those with `k < 0` inside the table extent, so
    /// they are not listed.
    pub fn object_voxels(&self, voxel: f32) -> Vec<[i32; 3]> {
        let mut out = Vec::new();
        for object in &self.objects {
            let aabb = object
                .shape
                .compute_aabb(&pose_to_parry(&object.table_from_object));
            let lo = aabb.mins / voxel - 0.5;
            let hi = aabb.maxs / voxel - 0.5;
            for i in lo.x.ceil() as i32..=hi.x.floor() as i32 {
                for j in lo.y.ceil() as i32..=hi.y.floor() as i32 {
                    for k in lo.z.ceil() as i32..=hi.z.floor() as i32 {
                        let c = Point3::new(
                            (i as f32 + 0.5) * voxel,
                            (j as f32 + 0.5) * voxel,
                            (k as f32 + 0.5) * voxel,
                        );
                        if object.contains(&c) {
                            out.push([i, j, k]);
                        }
                    }
                }
            }
        }
        out.sort_unstable();
        out.dedup();
        out
    }
}

/// Whether a table-frame point lies in the table slab.
pub fn in_table(point: &Point3) -> bool {
    point.x.abs() <= TABLE_HALF_EXTENT
        && point.y.abs() <= TABLE_HALF_EXTENT
        && point.z <= 0.0
        && point.z >= -TABLE_THICKNESS
}

/// Drop poses: random x, y in the drop square, random orientation, stacked
/// heights so that no two objects start overlapping.
fn drop_poses(candidates: &[SharedShape], chosen: &[usize], rng: &mut impl Rng) -> Vec<Isometry3> {
    let mut height = 0.0f32;
    chosen
        .iter()
        .map(|&i| {
            let radius = candidates[i].compute_local_bounding_sphere().radius();
            let centre_offset = candidates[i].compute_local_bounding_sphere().center();
            let rotation = random_rotation(rng);
            height += radius + 0.01;
            let offset = rotation * Vector3::new(centre_offset.x, centre_offset.y, centre_offset.z);
            let t = Vector3::new(
                rng.random_range(-DROP_HALF_EXTENT..DROP_HALF_EXTENT),
                rng.random_range(-DROP_HALF_EXTENT..DROP_HALF_EXTENT),
                height,
            ) - offset;
            height += radius;
            Isometry3::from_parts(t.into(), rotation)
        })
        .collect()
}

/// A uniformly random rotation (Shoemake's method).
pub fn random_rotation(rng: &mut impl Rng) -> UnitQuaternion {
    let (u1, u2, u3): (f32, f32, f32) = (rng.random(), rng.random(), rng.random());
    let tau = std::f32::consts::TAU;
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    let q = nalgebra::Quaternion::new(
        a * (tau * u2).cos(),
        a * (tau * u2).sin(),
        b * (tau * u3).sin(),
        b * (tau * u3).cos(),
    );
    UnitQuaternion::from_quaternion(q)
}

/// Rigid-body settling: the table is a fixed cuboid, the objects are dynamic
/// bodies with continuous collision detection; the simulation runs until every
/// body sleeps (or `SETTLE_MAX_STEPS`). Returns the final poses.
pub fn settle(shapes: &[SharedShape], drops: &[Isometry3]) -> Vec<Isometry3> {
    let mut world = PhysicsWorld::new();
    world.gravity = vector_to_parry(&Vector3::new(0.0, 0.0, -9.81));
    world.integration_parameters.dt = SETTLE_DT;
    let table = world.insert_body(RigidBodyBuilder::fixed().translation(vector_to_parry(
        &Vector3::new(0.0, 0.0, -TABLE_THICKNESS / 2.0),
    )));
    world.insert_collider(
        ColliderBuilder::cuboid(TABLE_HALF_EXTENT, TABLE_HALF_EXTENT, TABLE_THICKNESS / 2.0)
            .friction(0.8),
        Some(table),
    );
    let handles: Vec<_> = shapes
        .iter()
        .zip(drops)
        .map(|(shape, pose)| {
            world
                .insert(
                    RigidBodyBuilder::dynamic()
                        .pose(pose_to_parry(pose))
                        .ccd_enabled(true)
                        .linear_damping(2.0)
                        .angular_damping(20.0),
                    ColliderBuilder::new(shape.clone())
                        .density(500.0)
                        .friction(0.8)
                        .restitution(0.0),
                )
                .0
        })
        .collect();
    for step in 0..SETTLE_MAX_STEPS {
        world.step();
        if step > 30 && handles.iter().all(|&h| world.bodies[h].is_sleeping()) {
            break;
        }
    }
    handles
        .iter()
        .map(|&h| pose_from_parry(world.bodies[h].position()))
        .collect()
}

/// Linear speed and angular speed of bodies after [`settle`] are not kept; the
/// test re-simulates one extra step to check that the rest poses are at rest.
#[cfg(test)]
pub(crate) fn residual_motion(shapes: &[SharedShape], poses: &[Isometry3]) -> f32 {
    let moved = settle_steps(shapes, poses, 30);
    poses
        .iter()
        .zip(&moved)
        .map(|(a, b)| (a.translation.vector - b.translation.vector).norm())
        .fold(0.0, f32::max)
}

#[cfg(test)]
fn settle_steps(shapes: &[SharedShape], poses: &[Isometry3], steps: usize) -> Vec<Isometry3> {
    let mut world = PhysicsWorld::new();
    world.gravity = vector_to_parry(&Vector3::new(0.0, 0.0, -9.81));
    world.integration_parameters.dt = SETTLE_DT;
    let table = world.insert_body(RigidBodyBuilder::fixed().translation(vector_to_parry(
        &Vector3::new(0.0, 0.0, -TABLE_THICKNESS / 2.0),
    )));
    world.insert_collider(
        ColliderBuilder::cuboid(TABLE_HALF_EXTENT, TABLE_HALF_EXTENT, TABLE_THICKNESS / 2.0),
        Some(table),
    );
    let handles: Vec<_> = shapes
        .iter()
        .zip(poses)
        .map(|(s, p)| {
            world
                .insert(
                    RigidBodyBuilder::dynamic().pose(pose_to_parry(p)),
                    ColliderBuilder::new(s.clone()).density(500.0).friction(0.8),
                )
                .0
        })
        .collect();
    for _ in 0..steps {
        world.step();
    }
    handles
        .iter()
        .map(|&h| pose_from_parry(world.bodies[h].position()))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn test_shapes() -> Vec<SharedShape> {
        vec![
            SharedShape::cuboid(0.03, 0.02, 0.015),
            SharedShape::ball(0.025),
            SharedShape::cylinder(0.03, 0.02),
            SharedShape::capsule_z(0.02, 0.015),
            SharedShape::compound(vec![
                (
                    parry3d::math::Pose3::identity(),
                    SharedShape::cuboid(0.04, 0.01, 0.01),
                ),
                (
                    parry3d::math::Pose3::translation(0.03, 0.0, 0.03),
                    SharedShape::cuboid(0.01, 0.01, 0.03),
                ),
            ]),
        ]
    }

    #[test]
    fn settled_objects_rest_on_the_table() {
        let shapes = test_shapes();
        let mut rng = scene_rng(0, 3, 7);
        let scene = Scene::generate(&shapes, SceneSpec::default(), &mut rng).unwrap();
        assert!(
            scene.objects.len() >= 4,
            "objects fell off: {}",
            scene.objects.len()
        );
        for o in &scene.objects {
            assert!(o.min_z() >= -0.001, "object {} sinks: {}", o.id, o.min_z());
            assert!(o.min_z() < 0.2, "object {} floats: {}", o.id, o.min_z());
        }
        let scene_shapes: Vec<_> = scene.objects.iter().map(|o| o.shape.clone()).collect();
        let poses: Vec<_> = scene.objects.iter().map(|o| o.table_from_object).collect();
        let drift = residual_motion(&scene_shapes, &poses);
        assert!(drift < 0.002, "objects still moving: {drift} m in 0.25 s");
    }

    #[test]
    fn scenes_are_deterministic() {
        let shapes = test_shapes();
        let a = Scene::generate(&shapes, SceneSpec::default(), &mut scene_rng(1, 2, 3)).unwrap();
        let b = Scene::generate(&shapes, SceneSpec::default(), &mut scene_rng(1, 2, 3)).unwrap();
        assert_eq!(a.objects.len(), b.objects.len());
        for (x, y) in a.objects.iter().zip(&b.objects) {
            assert_eq!(x.table_from_object, y.table_from_object);
        }
    }

    #[test]
    fn occupancy_inside_and_outside() {
        let pose = Isometry3::translation(0.1, 0.0, 0.02);
        let scene = Scene::from_poses(vec![(0, SharedShape::cuboid(0.03, 0.02, 0.02), pose)]);
        assert_eq!(scene.occupant(&Point3::new(0.12, 0.01, 0.03)), Some(1));
        assert_eq!(scene.occupant(&Point3::new(0.14, 0.0, 0.02)), None);
        assert_eq!(
            scene.occupant(&Point3::new(0.3, 0.3, -0.01)),
            Some(TABLE_ID)
        );
        assert_eq!(scene.occupant(&Point3::new(0.3, 0.3, -0.06)), None);
        // 6 x 4 x 4 voxels of 1 cm have their centres inside the box.
        assert_eq!(scene.object_voxels(0.01).len(), 6 * 4 * 4);
    }
}
