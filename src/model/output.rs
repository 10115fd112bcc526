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

impl Inference {
    /// Query voxels per grasp point, the FLOP estimate's data-dependent count
    /// (`None` without occupancy or grasps).
    pub fn queries_per_grasp_point(&self) -> Option<f64> {
        let occupancy = self.occupancy.as_ref()?;
        (!self.grasps.is_empty()).then(|| occupancy.centres.len() as f64 / self.grasps.len() as f64)
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn queries_per_grasp_point_counts_voxels_per_grasp() {
        let occupancy = Occupancy {
            voxel_size: 0.01,
            centres: vec![Point3::origin(); 6],
            probability: vec![0.5; 6],
        };
        let full = Inference {
            grasps: vec![Grasp::default(); 4],
            occupancy: Some(occupancy.clone()),
            ..Inference::default()
        };
        assert_eq!(full.queries_per_grasp_point(), Some(1.5));
        let ablation = Inference {
            occupancy: None,
            ..full.clone()
        };
        assert_eq!(ablation.queries_per_grasp_point(), None);
        let empty = Inference {
            grasps: Vec::new(),
            occupancy: Some(occupancy),
            ..Inference::default()
        };
        assert_eq!(empty.queries_per_grasp_point(), None);
    }
}
