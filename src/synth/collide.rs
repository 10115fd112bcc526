//! The evaluation gripper (spec §1.4 (b), §5 step 5) against a whole scene, on
//! exact geometry.
//!
//! In the gripper frame (x approach, y closing, z height; all inequalities
//! strict): left finger `|z| < 0.01, −0.02 < x < d, −w/2 − 0.01 < y < −w/2`,
//! right finger the mirror image, palm `−0.03 < x < −0.02, |y| < w/2 + 0.01`.
//! GraspNet tests these boxes against points sampled from the models and the
//! table; here each box is tested against the exact object shapes with parry
//! (after a bounding-sphere reject) and against the table slab analytically
//! (a box meets the slab iff one of its corners is below z = 0).
//!
//! The empty test needs points: GraspNet counts model points (voxel-downsampled
//! at 8 mm) inside the inner box `|z| < 0.01, −0.02 < x < d, |y| ≤ w/2` and
//! calls the grasp empty below 10. [`SceneCollider`] keeps 8 mm surface samples
//! of every object for that count and for GraspNet's nearest-model-point
//! object assignment.
//!
//! Everything is in the table frame.

use crate::geometry::convert::{point_to_parry, pose_to_parry};
use crate::geometry::{Isometry3, Matrix3, Point3, Vector3};
use crate::synth::scene::{Scene, TABLE_HALF_EXTENT};
use parry3d::math::Pose3;
use parry3d::shape::{Cuboid, SharedShape};

/// Finger thickness along the closing axis (m).
pub const FINGER_WIDTH: f32 = 0.01;
/// Half the gripper height along z (m).
pub const HALF_HEIGHT: f32 = 0.01;
/// The palm face sits this far behind the grasp point (m).
pub const DEPTH_BASE: f32 = 0.02;
/// Spacing of the model points used by the empty test (m), as GraspNet's
/// voxel down-sampling of its models.
pub const EMPTY_SAMPLE_SPACING: f32 = 0.008;
/// A grasp with fewer model points between its jaws is empty.
pub const EMPTY_MIN_POINTS: usize = 10;

/// A gripper pose in the table frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GripperPose {
    /// Columns: approach, closing axis, height axis.
    pub rotation: Matrix3,
    /// The grasp point.
    pub translation: Vector3,
    /// Jaw opening (m).
    pub width: f32,
    /// Fingertip distance along the approach (m).
    pub depth: f32,
}

impl GripperPose {
    /// The three collision boxes (left finger, right finger, palm) as
    /// (table-frame pose of the box centre, half extents).
    pub fn part_boxes(&self) -> [(Isometry3, Vector3); 3] {
        let (w, d) = (self.width, self.depth);
        let finger_len = d + DEPTH_BASE;
        let finger_x = (d - DEPTH_BASE) / 2.0;
        let finger_y = w / 2.0 + FINGER_WIDTH / 2.0;
        let finger_half = Vector3::new(finger_len / 2.0, FINGER_WIDTH / 2.0, HALF_HEIGHT);
        let palm_half = Vector3::new(0.005, w / 2.0 + FINGER_WIDTH, HALF_HEIGHT);
        let palm_x = -DEPTH_BASE - 0.005;
        let frame = self.isometry();
        [
            (
                frame * Isometry3::translation(finger_x, -finger_y, 0.0),
                finger_half,
            ),
            (
                frame * Isometry3::translation(finger_x, finger_y, 0.0),
                finger_half,
            ),
            (frame * Isometry3::translation(palm_x, 0.0, 0.0), palm_half),
        ]
    }

    /// The table-frame transform of the gripper frame.
    pub fn isometry(&self) -> Isometry3 {
        let rotation = nalgebra::Rotation3::from_matrix_unchecked(self.rotation);
        Isometry3::from_parts(
            self.translation.into(),
            nalgebra::UnitQuaternion::from_rotation_matrix(&rotation),
        )
    }

    /// Bounding sphere of the whole gripper (centre, radius).
    pub fn bounding_sphere(&self) -> (Point3, f32) {
        let x_mid = (self.depth - DEPTH_BASE - 0.01) / 2.0;
        let centre = self.translation + self.rotation.column(0) * x_mid;
        let half_x = (self.depth + DEPTH_BASE + 0.01) / 2.0;
        let half_y = self.width / 2.0 + FINGER_WIDTH;
        let radius = (half_x * half_x + half_y * half_y + HALF_HEIGHT * HALF_HEIGHT).sqrt();
        (centre.into(), radius)
    }

    /// Whether a table-frame point lies in the inner (between the jaws) box.
    pub fn inner_contains(&self, point: &Point3) -> bool {
        let q = self.rotation.transpose() * (point.coords - self.translation);
        q.z.abs() < HALF_HEIGHT
            && q.x > -DEPTH_BASE
            && q.x < self.depth
            && q.y.abs() <= self.width / 2.0
    }
}

/// Whether an oriented box (centre pose, half extents) reaches below the table
/// top inside the table's extent.
fn box_hits_table(pose: &Isometry3, half: &Vector3) -> bool {
    let r = pose.rotation.to_rotation_matrix();
    let c = pose.translation.vector;
    // Lowest z of the box: centre minus the support along −z.
    let reach: f32 = (0..3).map(|i| (r[(2, i)] * half[i]).abs()).sum();
    c.z - reach < 0.0 && c.x.abs() < TABLE_HALF_EXTENT && c.y.abs() < TABLE_HALF_EXTENT
}

struct CollisionObject {
    id: u16,
    shape: SharedShape,
    pose: Pose3,
    centre: Point3,
    radius: f32,
    samples: Vec<Point3>,
}

/// A scene prepared for gripper collision and empty tests.
pub struct SceneCollider {
    objects: Vec<CollisionObject>,
}

impl SceneCollider {
    /// Prepares `scene`; `object_samples(library_index)` gives object-frame
    /// surface points at [`EMPTY_SAMPLE_SPACING`]
    /// ([`crate::synth::objects::ObjectModel::surface_points`]).
    pub fn new<'p>(scene: &Scene, object_samples: impl Fn(usize) -> &'p [Point3]) -> Self {
        let objects = scene
            .objects
            .iter()
            .map(|o| CollisionObject {
                id: o.id,
                shape: o.shape.clone(),
                pose: pose_to_parry(&o.table_from_object),
                centre: o.sphere_centre,
                radius: o.sphere_radius,
                samples: object_samples(o.library_index)
                    .iter()
                    .map(|p| o.table_from_object * p)
                    .collect(),
            })
            .collect();
        Self { objects }
    }

    /// Every object's surface samples (table frame).
    pub fn surface_points(&self) -> impl Iterator<Item = &Point3> {
        self.objects.iter().flat_map(|o| &o.samples)
    }

    /// Whether the gripper's fingers or palm meet the table or any object
    /// other than `skip` (pass `None` to test every object).
    pub fn collides(&self, gripper: &GripperPose, skip: Option<u16>) -> bool {
        let boxes = gripper.part_boxes();
        Self::hits_table(&boxes) || self.collides_with_objects(gripper, &boxes, skip)
    }

    /// Whether any of the gripper's part boxes ([`GripperPose::part_boxes`])
    /// reaches below the table top.
    pub fn hits_table(boxes: &[(Isometry3, Vector3); 3]) -> bool {
        boxes.iter().any(|(pose, half)| box_hits_table(pose, half))
    }

    /// Whether the gripper's fingers or palm meet an object other than `skip`
    /// (the table ignored), e.g. for self-collision labels in an object frame.
    pub fn collides_with_objects(
        &self,
        gripper: &GripperPose,
        boxes: &[(Isometry3, Vector3); 3],
        skip: Option<u16>,
    ) -> bool {
        self.collides_with_any(gripper, boxes, |id| Some(id) != skip)
    }

    /// Whether the gripper's fingers or palm meet object `id` (the others and
    /// the table ignored).
    pub fn collides_with_object(
        &self,
        gripper: &GripperPose,
        boxes: &[(Isometry3, Vector3); 3],
        id: u16,
    ) -> bool {
        self.collides_with_any(gripper, boxes, |other| other == id)
    }

    /// Whether the gripper meets any object whose id passes `tested`.
    fn collides_with_any(
        &self,
        gripper: &GripperPose,
        boxes: &[(Isometry3, Vector3); 3],
        tested: impl Fn(u16) -> bool,
    ) -> bool {
        let (gc, gr) = gripper.bounding_sphere();
        for object in &self.objects {
            if !tested(object.id) {
                continue;
            }
            let reach = gr + object.radius;
            if (object.centre - gc).norm_squared() >= reach * reach {
                continue;
            }
            for (pose, half) in boxes {
                let c = Point3::from(pose.translation.vector);
                let reach = half.norm() + object.radius;
                if (object.centre - c).norm_squared() >= reach * reach {
                    continue;
                }
                let cuboid = Cuboid::new(point_to_parry(&Point3::from(*half)));
                let hit = parry3d::query::intersection_test(
                    &pose_to_parry(pose),
                    &cuboid,
                    &object.pose,
                    object.shape.as_ref(),
                )
                .map(|r| r.intersecting)
                .unwrap_or(false);
                if hit {
                    return true;
                }
            }
        }
        false
    }

    /// Number of object model points between the jaws.
    pub fn inner_count(&self, gripper: &GripperPose) -> usize {
        let (gc, gr) = gripper.bounding_sphere();
        self.objects
            .iter()
            .filter(|o| {
                let reach = gr + o.radius;
                (o.centre - gc).norm_squared() < reach * reach
            })
            .map(|o| {
                o.samples
                    .iter()
                    .filter(|p| gripper.inner_contains(p))
                    .count()
            })
            .sum()
    }

    /// GraspNet's empty test: fewer than [`EMPTY_MIN_POINTS`] between the jaws.
    pub fn is_empty(&self, gripper: &GripperPose) -> bool {
        self.inner_count(gripper) < EMPTY_MIN_POINTS
    }

    /// The object owning the model point nearest to `point` (spec §5 step 3).
    pub fn nearest_object(&self, point: &Point3) -> Option<u16> {
        let mut best = (f32::INFINITY, None);
        for object in &self.objects {
            for p in &object.samples {
                let d = (p - point).norm_squared();
                if d < best.0 {
                    best = (d, Some(object.id));
                }
            }
        }
        best.1
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::grasp::views::rotation_from_approach;
    use crate::synth::objects::{Family, ObjectModel, ObjectSpec, Split};

    /// A library box of the given full edge lengths.
    pub(crate) fn box_model(x: f32, y: f32, z: f32) -> ObjectModel {
        let spec = ObjectSpec {
            family: Family::Box,
            dims: vec![x, y, z],
            seed: 0,
        };
        ObjectModel::build(0, Split::Seen, spec).expect("valid box")
    }

    fn one_box_scene() -> (Scene, Vec<Point3>) {
        // 4 cm wide (y), 6 cm long (x), 8 cm tall box standing on the table.
        let model = box_model(0.06, 0.04, 0.08);
        let points = model.surface_points(EMPTY_SAMPLE_SPACING);
        let scene = Scene::from_poses(vec![(
            0,
            model.shape.clone(),
            Isometry3::translation(0.0, 0.0, 0.04),
        )]);
        (scene, points)
    }

    fn collider(scene: &Scene, points: &[Point3]) -> SceneCollider {
        SceneCollider::new(scene, |_| points)
    }

    /// A top-down grasp across the box's 4 cm (y) side, grasp point on the top face.
    fn top_down(width: f32, depth: f32) -> GripperPose {
        let rotation = rotation_from_approach(&Vector3::new(0.0, 0.0, -1.0), 0.0);
        GripperPose {
            rotation,
            translation: Vector3::new(0.0, 0.0, 0.08),
            width,
            depth,
        }
    }

    #[test]
    fn a_grasp_around_the_box_is_free_and_not_empty() {
        let (scene, points) = one_box_scene();
        let c = collider(&scene, &points);
        let g = top_down(0.06, 0.02);
        // Closing axis of this rotation: check it is along ±y so the jaws clear the 4 cm side.
        assert!(g.rotation.column(1).y.abs() > 0.99, "{:?}", g.rotation);
        assert!(!c.collides(&g, None));
        assert!(!c.is_empty(&g), "{}", c.inner_count(&g));
    }

    #[test]
    fn a_gripper_through_the_box_collides() {
        let (scene, points) = one_box_scene();
        let c = collider(&scene, &points);
        // Jaws narrower than the box: the fingers cut into it.
        assert!(c.collides(&top_down(0.03, 0.02), None));
        // The same gripper ignoring the box (its own object) is free.
        assert!(!c.collides(&top_down(0.03, 0.02), Some(1)));
        // Testing only the box finds it; testing only another id does not.
        let g = top_down(0.03, 0.02);
        let boxes = g.part_boxes();
        assert!(c.collides_with_object(&g, &boxes, 1));
        assert!(!c.collides_with_object(&g, &boxes, 2));
        let free = top_down(0.06, 0.02);
        assert!(!c.collides_with_object(&free, &free.part_boxes(), 1));
    }

    #[test]
    fn a_gripper_pushed_into_the_table_collides() {
        let scene = Scene::from_poses(vec![]);
        let c = collider(&scene, &[]);
        let rotation = rotation_from_approach(&Vector3::new(0.0, 0.0, -1.0), 0.0);
        let low = GripperPose {
            rotation,
            translation: Vector3::new(0.0, 0.0, 0.005),
            width: 0.05,
            depth: 0.01,
        };
        assert!(c.collides(&low, None));
        let high = GripperPose {
            translation: Vector3::new(0.0, 0.0, 0.02),
            ..low
        };
        assert!(!c.collides(&high, None));
        assert!(c.is_empty(&high));
    }
}
