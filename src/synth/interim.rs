//! Stand-ins for pieces that the geometry/grasp/labels work provides on main
//! (glam conversion, the 300 views, rotation from approach and angle). They
//! exist only so that the scene, render and evaluation code can be written and
//! tested before those land; each is deleted once its real twin is on main.

use crate::geometry::{Isometry3, Matrix3, Point3, Vector3};
use parry3d::math::{Pose3, Rot3, Vec3};

/// nalgebra vector to parry's glam vector.
pub fn to_glam(v: &Vector3) -> Vec3 {
    Vec3::new(v.x, v.y, v.z)
}

/// nalgebra point to parry's glam vector.
pub fn point_to_glam(p: &Point3) -> Vec3 {
    Vec3::new(p.x, p.y, p.z)
}

/// parry's glam vector to a nalgebra point.
pub fn point_from_glam(v: Vec3) -> Point3 {
    Point3::new(v.x, v.y, v.z)
}

/// parry's glam vector to a nalgebra vector.
pub fn from_glam(v: Vec3) -> Vector3 {
    Vector3::new(v.x, v.y, v.z)
}

/// nalgebra isometry to parry's pose.
pub fn pose_to_glam(iso: &Isometry3) -> Pose3 {
    let q = iso.rotation.quaternion();
    Pose3::from_parts(
        to_glam(&iso.translation.vector),
        Rot3::from_xyzw(q.i, q.j, q.k, q.w),
    )
}

/// parry's pose to a nalgebra isometry.
pub fn pose_from_glam(pose: &Pose3) -> Isometry3 {
    let r = pose.rotation;
    let q = nalgebra::Quaternion::new(r.w, r.x, r.y, r.z);
    Isometry3::from_parts(
        nalgebra::Translation3::new(pose.translation.x, pose.translation.y, pose.translation.z),
        nalgebra::UnitQuaternion::from_quaternion(q),
    )
}

/// Number of template views.
pub const NUM_VIEWS: usize = 300;

/// The 300 Fibonacci-sphere views (graspnet-spec §2.4).
pub fn template_views() -> Vec<Vector3> {
    let n = NUM_VIEWS as f64;
    let phi = (5f64.sqrt() - 1.0) / 2.0;
    (0..NUM_VIEWS)
        .map(|i| {
            let i = i as f64;
            let z = (2.0 * i + 1.0) / n - 1.0;
            let r = (1.0 - z * z).sqrt();
            let a = 2.0 * std::f64::consts::PI * i * phi;
            Vector3::new((r * a.cos()) as f32, (r * a.sin()) as f32, z as f32)
        })
        .collect()
}

/// Grasp rotation from an approach vector and an in-plane angle (spec §1.3).
pub fn rotation_from_approach(approach: &Vector3, angle: f32) -> Matrix3 {
    let a = approach.normalize();
    let b = Vector3::new(-a.y, a.x, 0.0);
    let b0 = if b.norm() < 1e-6 {
        Vector3::new(0.0, 1.0, 0.0)
    } else {
        b.normalize()
    };
    let c0 = a.cross(&b0);
    let (s, c) = angle.sin_cos();
    Matrix3::from_columns(&[a, b0 * c + c0 * s, -b0 * s + c0 * c])
}

/// Angles per view and depths per angle of the grasp labels.
pub const NUM_ANGLES: usize = 12;
/// Depths per angle.
pub const NUM_DEPTHS: usize = 4;
/// Grasps per label point: 300 views × 12 angles × 4 depths.
pub const GRASPS_PER_POINT: usize = NUM_VIEWS * NUM_ANGLES * NUM_DEPTHS;

/// Per-object grasp labels in the object frame (layout of the labels module:
/// entry `((p·300 + v)·12 + a)·4 + d`).
#[derive(Clone, Debug, Default)]
pub struct ObjectLabels {
    /// Label (grasp) points on the surface, object frame.
    pub points: Vec<Point3>,
    /// Minimal friction coefficient code: 0 = never force closure, k = μ k/10.
    pub mu: Vec<u8>,
    /// Jaw opening from the contacts (m).
    pub width: Vec<f32>,
    /// The gripper meets the object itself.
    pub self_collision: Vec<bool>,
}

impl ObjectLabels {
    /// Whether grasp `g` is a label positive: force closure at some μ and no
    /// self-collision.
    pub fn positive(&self, g: usize) -> bool {
        self.mu[g] > 0 && !self.self_collision[g]
    }
}

/// In-plane angle of angle index `a` (rad).
pub fn angle_of(a: usize) -> f32 {
    a as f32 * std::f32::consts::PI / NUM_ANGLES as f32
}

/// Depth of depth index `d` (m).
pub fn depth_of(d: usize) -> f32 {
    (d + 1) as f32 * 0.01
}

/// Contacts of parallel jaws closed on `shape` (object frame): each jaw starts
/// at `centre ± (width/2)·axis` and moves toward the centre until it touches
/// the surface. Returns ((point, outward normal) per jaw) or `None` when a jaw
/// meets nothing before the centre.
pub fn close_jaws(
    shape: &dyn parry3d::shape::Shape,
    centre: &Point3,
    axis: &Vector3,
    width: f32,
) -> Option<[(Point3, Vector3); 2]> {
    let axis = axis.normalize();
    let half = width / 2.0;
    let jaw = |sign: f32| {
        let start = centre + axis * (sign * half);
        let ray = parry3d::query::Ray::new(point_to_glam(&start), to_glam(&(axis * -sign)));
        let hit = shape.cast_local_ray_and_get_normal(&ray, half, false)?;
        Some((
            point_from_glam(ray.point_at(hit.time_of_impact)),
            from_glam(hit.normal),
        ))
    };
    Some([jaw(1.0)?, jaw(-1.0)?])
}

/// The larger of the two contact angles of the antipodal test (spec §5.1):
/// angle between each contact normal and the line joining the contacts,
/// sign-insensitive. `None` when the contacts coincide.
pub fn antipodal_angle(contacts: &[(Point3, Vector3); 2]) -> Option<f32> {
    let line = contacts[1].0 - contacts[0].0;
    let len = line.norm();
    if len < 1e-6 {
        return None;
    }
    let line = line / len;
    let angle = |n: &Vector3| n.normalize().dot(&line).abs().min(1.0).acos();
    Some(angle(&contacts[0].1).max(angle(&contacts[1].1)))
}
