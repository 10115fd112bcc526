//! The model the integration tests serve.
//!
//! TEMPORARY: until `model::GraspNet` is on main this is a deterministic
//! stand-in (one grasp per 16th sampled point, score and pose from the
//! point's coordinates), so the transports can be tested end to end. It is
//! replaced by the seeded cpu-preset GraspNet as soon as that lands.

use std::sync::{Arc, LazyLock};

use occugrasp::geometry::{Matrix3, Point3, Vector3};
use occugrasp::grasp::Grasp;
use occugrasp::model::Inference;
use occugrasp::planner::{GraspModel, ModelInfo};

/// Seed of the served weights.
pub const SEED: u64 = 7;

struct StandIn;

impl GraspModel for StandIn {
    fn info(&self) -> ModelInfo {
        ModelInfo {
            model_id: "stand-in".into(),
            preset: "cpu".into(),
            variant: "full".into(),
            weights: format!("seed:{SEED}"),
            untrained: true,
            num_points: 1024,
        }
    }

    fn infer(&self, clouds: &[&[Point3]], seed: u64) -> anyhow::Result<Vec<Inference>> {
        Ok(clouds
            .iter()
            .map(|cloud| {
                let grasps = cloud
                    .iter()
                    .step_by(16)
                    .map(|p| {
                        let phase = (p.x * 37.0 + p.y * 53.0 + p.z * 11.0 + seed as f32).sin();
                        let approach = Vector3::new(phase * 0.5, 0.3, 1.0).normalize();
                        let closing = approach.cross(&Vector3::x()).normalize();
                        let rotation =
                            Matrix3::from_columns(&[approach, closing, approach.cross(&closing)]);
                        Grasp {
                            score: phase.abs(),
                            width: 0.02 + 0.08 * phase.abs(),
                            height: 0.02,
                            depth: 0.02,
                            rotation,
                            translation: p.coords,
                            object_id: -1,
                        }
                    })
                    .collect();
                Inference {
                    grasps,
                    occupancy: None,
                    stage_ms: vec![("decode", 0.0)],
                }
            })
            .collect())
    }
}

/// The served model, built once per test binary.
pub fn shared() -> Arc<dyn GraspModel> {
    static MODEL: LazyLock<Arc<dyn GraspModel>> = LazyLock::new(|| Arc::new(StandIn));
    MODEL.clone()
}
