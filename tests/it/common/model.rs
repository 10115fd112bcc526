//! The model the integration tests serve: the real network, cpu preset,
//! seeded untrained weights, sampling fewer points than the served default so
//! the tests stay fast.

use std::sync::{Arc, LazyLock};

use occugrasp::planner::{GraspModel, ServedGraspNet};

/// Seed of the served weights.
pub const SEED: u64 = 7;
/// Points sampled per cloud in the tests (the cpu preset serves 20 000).
pub const NUM_POINTS: usize = 1024;

/// The served model, built once per test binary.
pub fn shared() -> Arc<dyn GraspModel> {
    static MODEL: LazyLock<Arc<dyn GraspModel>> = LazyLock::new(|| {
        let config = occugrasp::model::Config {
            num_points: NUM_POINTS,
            ..occugrasp::model::Config::cpu()
        };
        Arc::new(ServedGraspNet::seeded(config, SEED).expect("the seeded cpu network builds"))
    });
    MODEL.clone()
}
