//! What one forward pass hands to the planner, per input cloud.

use crate::geometry::Point3;
use crate::grasp::Grasp;

/// The model's answer for one cloud: one decoded grasp per grasp point
/// (unsorted, before NMS), the inferred local occupancy, and stage timings.
#[derive(Clone, Debug, Default)]
pub struct Inference {
    /// One grasp per sampled grasp point, in the input cloud's frame.
    pub grasps: Vec<Grasp>,
    /// Query voxels and their occupancy probability (absent for `no_occupancy`).
    pub occupancy: Option<Occupancy>,
    /// Wall time per model stage in milliseconds, in execution order.
    pub stage_ms: Vec<(&'static str, f64)>,
}

/// Local occupancy inferred around the grasp points.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Occupancy {
    /// Edge of a query voxel (m).
    pub voxel_size: f32,
    /// Query voxel centres, in the input cloud's frame.
    pub centres: Vec<Point3>,
    /// p(occupied) per centre, in [0, 1].
    pub probability: Vec<f32>,
}
