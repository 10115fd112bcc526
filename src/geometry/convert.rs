//! The one place where the project's nalgebra types meet the glam types that
//! parry3d 0.31 and rapier3d 0.36 speak (`parry3d::math::{Vector, Pose, Rot3}`,
//! re-exported by rapier as `rapier3d::math`).
//!
//! Everything outside the code that calls parry/rapier keeps nalgebra; call
//! these at that boundary only. Conversions are component-wise copies, so
//! they do not depend on optional nalgebra/glam conversion features.

use parry3d::math::{Pose, Rot3, Vector as ParryVector};

use super::{Isometry3, Point3, UnitQuaternion, Vector3};

/// A nalgebra vector as a parry/rapier vector.
#[inline]
pub fn vector_to_parry(v: &Vector3) -> ParryVector {
    ParryVector::new(v.x, v.y, v.z)
}

/// A nalgebra point as a parry/rapier vector (parry 0.31 has no point type).
#[inline]
pub fn point_to_parry(p: &Point3) -> ParryVector {
    ParryVector::new(p.x, p.y, p.z)
}

/// A parry/rapier vector as a nalgebra vector.
#[inline]
pub fn vector_from_parry(v: ParryVector) -> Vector3 {
    Vector3::new(v.x, v.y, v.z)
}

/// A parry/rapier vector as a nalgebra point.
#[inline]
pub fn point_from_parry(v: ParryVector) -> Point3 {
    Point3::new(v.x, v.y, v.z)
}

/// A nalgebra unit quaternion as a parry/rapier rotation.
#[inline]
pub fn rotation_to_parry(q: &UnitQuaternion) -> Rot3 {
    Rot3::from_xyzw(q.i, q.j, q.k, q.w)
}

/// A parry/rapier rotation as a nalgebra unit quaternion (renormalised).
#[inline]
pub fn rotation_from_parry(q: Rot3) -> UnitQuaternion {
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z))
}

/// A nalgebra rigid transform as a parry/rapier pose.
#[inline]
pub fn pose_to_parry(iso: &Isometry3) -> Pose {
    Pose::from_parts(
        vector_to_parry(&iso.translation.vector),
        rotation_to_parry(&iso.rotation),
    )
}

/// A parry/rapier pose as a nalgebra rigid transform.
#[inline]
pub fn pose_from_parry(pose: &Pose) -> Isometry3 {
    Isometry3::from_parts(
        nalgebra::Translation3::from(vector_from_parry(pose.translation)),
        rotation_from_parry(pose.rotation),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_round_trip_maps_points_the_same_way() {
        let iso = Isometry3::new(Vector3::new(0.1, -0.2, 0.3), Vector3::new(0.4, 1.1, -0.7));
        let pose = pose_to_parry(&iso);
        let p = Point3::new(0.05, 0.02, -0.03);
        let by_nalgebra = iso * p;
        let by_parry = point_from_parry(pose * point_to_parry(&p));
        assert!(
            (by_nalgebra - by_parry).norm() < 1e-6,
            "{by_nalgebra} vs {by_parry}"
        );
        let back = pose_from_parry(&pose);
        assert!((back * p - by_nalgebra).norm() < 1e-6);
    }
}
