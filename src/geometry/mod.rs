//! Points, frames and the small geometric kernels every other module leans on.
//!
//! Conventions (see README "Conventions"): metres, radians, f32; the camera frame
//! uses OpenCV axes (x right, y down, z forward). nalgebra types are the project's
//! own math types; parry/rapier speak glam, converted only in [`convert`].

pub mod camera;
pub mod convert;
pub mod fps;
pub mod neighbors;
pub mod voxel;
pub mod workspace;

/// A point in some frame (metres).
pub type Point3 = nalgebra::Point3<f32>;
/// A free vector (metres, or unitless for directions).
pub type Vector3 = nalgebra::Vector3<f32>;
/// A 3x3 matrix; rotations are orthonormal with determinant 1.
pub type Matrix3 = nalgebra::Matrix3<f32>;
/// A rigid transform; name values for their frames, e.g. `base_from_camera`.
pub type Isometry3 = nalgebra::Isometry3<f32>;
/// A unit quaternion rotation.
pub type UnitQuaternion = nalgebra::UnitQuaternion<f32>;
