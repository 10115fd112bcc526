//! The model alone, in this process: per-stage times of `GraspNet::infer` on
//! a sampled synthetic cloud, at batch 1 and at a larger batch, next to the
//! FLOP estimate and the floor. This is the "model time" the request-path
//! figures are compared with, free of queueing and transport.

use std::collections::BTreeMap;
use std::time::Instant;

use serde::Serialize;

use crate::bench::floor::Floor;
use crate::bench::process;
use crate::bench::stats::{Summary, median};
use crate::geometry::Point3;
use crate::geometry::workspace::sample_points;
use crate::model::GraspNet;
use crate::model::flops::ASSUMED_QUERIES_PER_POINT;

/// One model measurement.
#[derive(Clone, Debug, Serialize)]
pub struct ModelRun {
    /// Points in the generated cloud.
    pub points: usize,
    /// Points the model saw (the cloud sampled to the preset's `num_points`).
    pub model_points: usize,
    /// Clouds per forward.
    pub batch: usize,
    /// Query voxels of the first cloud's local region (the FLOP estimate
    /// counts them).
    pub query_voxels: usize,
    /// Wall time of one forward, divided by `batch` (ms per cloud).
    pub model_ms: Summary,
    /// Median per-stage time of a forward (ms, whole batch), in execution order.
    pub stage_ms: Vec<(String, f64)>,
    pub model_gflop_per_request: f64,
    /// Time of the estimated FLOPs at the measured matrix rate (ms per cloud).
    pub floor_ms: f64,
    /// Median `model_ms / floor_ms`.
    pub floor_ratio: f64,
    /// Largest resident set of the process sampled after each forward (MiB).
    pub rss_mb: Option<f64>,
}

/// Runs `runs` forwards (after one warm-up) of `batch` copies of `cloud`.
pub fn run(
    net: &GraspNet,
    floor: &Floor,
    cloud: &[Point3],
    batch: usize,
    runs: usize,
) -> anyhow::Result<ModelRun> {
    // Sampled as the service's preprocessing does before the model.
    let sampled = sample_points(cloud, net.config().num_points, 0);
    let clouds: Vec<&[Point3]> = vec![sampled.as_slice(); batch.max(1)];
    // The forwards are seeded, so the warm-up's query voxels are every run's.
    let warm_up = net.infer(&clouds, 0)?;
    let first = warm_up.first();
    let query_voxels = first
        .and_then(|inf| inf.occupancy.as_ref())
        .map_or(0, |o| o.centres.len());
    let queries_per_point = first
        .and_then(|inf| inf.queries_per_grasp_point())
        .unwrap_or(ASSUMED_QUERIES_PER_POINT);
    let mut per_cloud = Vec::with_capacity(runs);
    let mut stages: BTreeMap<usize, (&'static str, Vec<f64>)> = BTreeMap::new();
    let mut rss_mb = None;
    for _ in 0..runs.max(1) {
        let started = Instant::now();
        let out = net.infer(&clouds, 0)?;
        per_cloud.push(started.elapsed().as_secs_f64() * 1e3 / clouds.len() as f64);
        rss_mb = process::rss_mb().map(|r| rss_mb.map_or(r, |m: f64| m.max(r)));
        if let Some(first) = out.first() {
            for (i, (name, ms)) in first.stage_ms.iter().enumerate() {
                stages.entry(i).or_insert((name, Vec::new())).1.push(*ms);
            }
        }
    }
    let flops = net.flops_per_cloud(sampled.len(), queries_per_point);
    let floor_ms = floor.floor_ms(flops);
    let model_ms = Summary::of(&per_cloud);
    Ok(ModelRun {
        points: cloud.len(),
        model_points: sampled.len(),
        batch: clouds.len(),
        query_voxels,
        model_ms,
        stage_ms: stages
            .into_values()
            .map(|(name, v)| (name.to_owned(), median(&v)))
            .collect(),
        model_gflop_per_request: flops / 1e9,
        floor_ms,
        floor_ratio: model_ms.p50 / floor_ms,
        rss_mb,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::floor;
    use crate::model::{Config, synthetic};

    #[test]
    fn tiny_model_run_reports_stages_and_floor() {
        let cfg = Config::tiny();
        let net = GraspNet::new(cfg.clone(), 0).unwrap();
        let fl = floor::measure(
            &floor::model_shapes(&cfg, 400, ASSUMED_QUERIES_PER_POINT),
            std::time::Duration::from_millis(2),
        )
        .unwrap();
        let cloud = synthetic::table_scene(600, 0);
        let r = run(&net, &fl, &cloud, 2, 2).unwrap();
        assert_eq!(
            (r.points, r.model_points, r.batch),
            (600, cfg.num_points, 2)
        );
        assert!(r.stage_ms.iter().any(|(name, _)| name == "backbone"));
        assert!(r.model_gflop_per_request > 0.0 && r.floor_ms > 0.0 && r.floor_ratio > 0.0);
        assert_eq!(r.model_ms.count, 2);
        assert!(r.query_voxels > 0 && r.rss_mb.unwrap() > 0.0);
    }
}
