//! Dynamic batching over real sockets: N concurrent distinct requests run in
//! fewer than N batches, and each caller gets its own answer.

use occugrasp::planner::{PlanInput, Planner};
use occugrasp::service::decode::decode_options;
use occugrasp::service::json;

use crate::common::{self, Gate, Options, TestServer, cloud_request, options, scene};

/// A generous deadline: N clouds in one pass on a loaded 2-core machine.
fn slow_ok(seed: u64) -> occugrasp::service::proto::PlanOptions {
    occugrasp::service::proto::PlanOptions {
        timeout_ms: Some(60_000),
        ..options(seed)
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn concurrent_requests_share_batches_and_get_their_own_answers() {
    const N: u64 = 4;
    let gate = Gate::closed();
    let server = TestServer::start(Options {
        max_batch: 8,
        queue_capacity: 16,
        model_gate: Some(gate.clone()),
        ..Options::default()
    })
    .await
    .ready()
    .await;
    let batches_before = server.metric("occugrasp_batches_total").await;
    let forwards_before = server.metric("occugrasp_model_forwards_total").await;
    // Hold the worker on a first request so the others queue up together.
    let mut first_client = server.grpc_client().await;
    let first = tokio::spawn(async move {
        first_client
            .plan(cloud_request(&scene(100), slow_ok(9)))
            .await
    });
    gate.wait_for_arrivals(1).await;
    let mut calls = Vec::new();
    for variant in 0..N {
        let mut client = server.grpc_client().await;
        calls.push(tokio::spawn(async move {
            client
                .plan(cloud_request(&scene(variant), slow_ok(9)))
                .await
        }));
    }
    while server.metric("occugrasp_queue_depth").await < N as f64 {
        tokio::time::sleep(std::time::Duration::from_millis(5)).await;
    }
    gate.open();
    first.await.unwrap().unwrap();
    let planner = Planner::new(common::model::shared());
    for (variant, call) in (0..N).zip(calls) {
        let served: json::PlanResponse = call.await.unwrap().unwrap().into_inner().into();
        let input = PlanInput {
            cloud: scene(variant),
            labels: None,
            options: decode_options(slow_ok(9)).unwrap(),
        };
        let alone = planner.plan(&input).unwrap();
        let expected: Vec<Vec<f32>> = alone
            .grasps
            .iter()
            .map(|g| g.grasp.translation.iter().copied().collect())
            .collect();
        let got: Vec<Vec<f32>> = served
            .grasps
            .iter()
            .map(|g| g.translation.clone())
            .collect();
        assert_eq!(
            got, expected,
            "request {variant} got the answer for its own cloud"
        );
    }
    let batches = server.metric("occugrasp_batches_total").await - batches_before;
    let forwards = server.metric("occugrasp_model_forwards_total").await - forwards_before;
    eprintln!(
        "batching: {} requests ({N} queued together) ran in {batches} batches, {forwards} forwards",
        N + 1
    );
    assert_eq!(
        batches, 2.0,
        "the first request alone, then the {N} queued ones"
    );
    assert_eq!(forwards, (N + 1) as f64, "one forward per cloud");
}
