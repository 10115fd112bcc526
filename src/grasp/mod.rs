//! The grasp type in the GraspNet-1Billion / graspnetAPI convention, the gripper
//! model, the 300 approach views, grasp NMS and the collision check.
//!
//! Convention (graspnet-spec §1.2): rotation column 0 is the approach (palm to
//! fingertips), column 1 the closing axis (fingers at ±width/2), column 2 =
//! column 0 × column 1; the translation is the grasp point and the fingertips sit
//! at `translation + depth * approach`.

pub mod collision;
pub mod gripper;
pub mod nms;
pub mod views;

use crate::geometry::{Matrix3, Vector3};

/// Finger thickness along the gripper z axis that every prediction writes (m).
pub const GRASP_HEIGHT: f32 = 0.02;
/// Widest opening of the GraspNet gripper (m).
pub const MAX_WIDTH: f32 = 0.1;

/// One 6-DoF parallel-jaw grasp in the frame of the cloud it was planned on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grasp {
    /// Higher is better.
    pub score: f32,
    /// Jaw opening along the closing axis (m), in [0, 0.1].
    pub width: f32,
    /// Finger thickness along gripper z (m).
    pub height: f32,
    /// Distance from the grasp point to the fingertip plane along the approach (m).
    pub depth: f32,
    /// Columns: approach, closing axis, approach × closing.
    pub rotation: Matrix3,
    /// The grasp point.
    pub translation: Vector3,
    /// Object id (-1 when unknown, as predictions write).
    pub object_id: i32,
}
