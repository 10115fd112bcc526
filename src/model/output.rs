//! What one forward pass hands to the planner, per input cloud.

use crate::geometry::Point3;
use crate::grasp::Grasp;

/// How the grasp head's (angle, depth) scores of each grasp point become
/// grasps. The paper (spec §2.7) keeps each point's arg-max bin with its
/// score ([`Readout::PAPER`]). The default keeps each point's best bins as
/// separate grasps, so that the collision check can fall back to a point's
/// next-best bin instead of losing the point and NMS can keep bins far enough
/// apart, and it weights each score by the point's predicted graspness
/// (together +5.6 AP for the full model and +6.2 for the ablation, served,
/// on the validation scenes; README, "Reading out more than one grasp per
/// point").
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Readout {
    /// Best bins kept per grasp point, by score (1: the arg-max only).
    pub candidates_per_point: usize,
    /// A grasp's score is its bin's score times its point's predicted
    /// graspness (clamped at 0); otherwise the bin's score alone.
    pub graspness_weighted: bool,
}

impl Readout {
    /// The paper's read-out: the arg-max bin, its score.
    pub const PAPER: Self = Self {
        candidates_per_point: 1,
        graspness_weighted: false,
    };
}

impl Default for Readout {
    /// 16 bins per point: the fewest within 0.1 AP of keeping all 48, for
    /// both shipped models, on the validation scenes (README, "Reading out
    /// more than one grasp per point").
    fn default() -> Self {
        Self {
            candidates_per_point: 16,
            graspness_weighted: true,
        }
    }
}

/// The model's answer for one cloud: the grasps read out of each grasp point
/// (unsorted, before NMS), the inferred local occupancy, and stage timings.
#[derive(Clone, Debug, Default)]
pub struct Inference {
    /// The grasps of the sampled grasp points, in the input cloud's frame:
    /// point-major, each point's [`Readout::candidates_per_point`] best bins
    /// best first.
    pub grasps: Vec<Grasp>,
    /// Grasp points the grasps came from.
    pub grasp_points: usize,
    /// Query voxels and their occupancy probability (absent for `no_occupancy`).
    pub occupancy: Option<Occupancy>,
    /// Wall time per model stage in milliseconds, in execution order.
    pub stage_ms: Vec<(&'static str, f64)>,
}

/// How varied one cloud's grasps are across its grasp points: a dead head
/// (hidden units all off, README "The view heads were dead") gives one
/// approach direction for every grasp point and scores from the bias alone.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeadSpread {
    /// Distinct approach directions among the grasps.
    pub distinct_approaches: usize,
    /// Largest minus smallest grasp score.
    pub score_range: f32,
}

impl Inference {
    /// The spread of the heads' outputs over this cloud's grasps.
    pub fn head_spread(&self) -> HeadSpread {
        let approaches: std::collections::BTreeSet<[i32; 3]> = self
            .grasps
            .iter()
            .map(|g| {
                let a = g.approach();
                [a.x, a.y, a.z].map(|v| (v * 1e4).round() as i32)
            })
            .collect();
        let (lo, hi) = self
            .grasps
            .iter()
            .fold((f32::MAX, f32::MIN), |(lo, hi), g| {
                (lo.min(g.score), hi.max(g.score))
            });
        HeadSpread {
            distinct_approaches: approaches.len(),
            score_range: if self.grasps.is_empty() { 0.0 } else { hi - lo },
        }
    }

    /// Query voxels per grasp point, the FLOP estimate's data-dependent count
    /// (`None` without occupancy or grasps).
    pub fn queries_per_grasp_point(&self) -> Option<f64> {
        let occupancy = self.occupancy.as_ref()?;
        (self.grasp_points > 0).then(|| occupancy.centres.len() as f64 / self.grasp_points as f64)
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
    use crate::geometry::Matrix3;

    #[test]
    fn head_spread_counts_approaches_and_the_score_range() {
        let grasp = |approach_angle: f32, score: f32| {
            let (s, c) = approach_angle.sin_cos();
            Grasp {
                score,
                rotation: Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0),
                ..Grasp::default()
            }
        };
        let dead = Inference {
            grasps: vec![grasp(0.3, 0.5); 5],
            ..Inference::default()
        };
        let spread = dead.head_spread();
        assert_eq!(spread.distinct_approaches, 1);
        assert_eq!(spread.score_range, 0.0);
        let live = Inference {
            grasps: vec![grasp(0.3, 0.5), grasp(0.3, 0.1), grasp(1.0, 0.9)],
            ..Inference::default()
        };
        let spread = live.head_spread();
        assert_eq!(spread.distinct_approaches, 2);
        assert!((spread.score_range - 0.8).abs() < 1e-6);
        assert_eq!(Inference::default().head_spread().score_range, 0.0);
    }

    #[test]
    fn queries_per_grasp_point_counts_voxels_per_grasp_point_not_per_grasp() {
        let occupancy = Occupancy {
            voxel_size: 0.01,
            centres: vec![Point3::origin(); 6],
            probability: vec![0.5; 6],
        };
        let full = Inference {
            grasps: vec![Grasp::default(); 12],
            grasp_points: 4,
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
            grasp_points: 0,
            occupancy: Some(occupancy),
            ..Inference::default()
        };
        assert_eq!(empty.queries_per_grasp_point(), None);
    }
}
