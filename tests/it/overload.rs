//! Overload: a full queue refuses at once; a deadline that passes in the
//! queue is answered DEADLINE_EXCEEDED / 504 without compute.

use std::time::{Duration, Instant};

use occugrasp::service::proto;

use crate::common::{Gate, Options, TestServer, cloud_request, json_points, options, scene};

/// One request that reaches the held model and waits there until the gate opens.
async fn hold_one_request(
    server: &TestServer,
    gate: &Gate,
) -> tokio::task::JoinHandle<Result<tonic::Response<proto::PlanResponse>, tonic::Status>> {
    let mut client = server.grpc_client().await;
    let running =
        tokio::spawn(async move { client.plan(cloud_request(&scene(0), options(1))).await });
    gate.wait_for_arrivals(1).await;
    running
}

fn held_server(gate: &std::sync::Arc<Gate>) -> Options {
    Options {
        max_batch: 1,
        queue_capacity: 1,
        model_gate: Some(gate.clone()),
        ..Options::default()
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_full_queue_refuses_at_once_on_every_transport() {
    let gate = Gate::closed();
    let server = TestServer::start(held_server(&gate)).await.ready().await;
    let running = hold_one_request(&server, &gate).await;
    let mut queued_client = server.grpc_client().await;
    let queued = tokio::spawn(async move {
        queued_client
            .plan(cloud_request(&scene(1), options(1)))
            .await
    });
    while server.metric("occugrasp_queue_depth").await < 1.0 {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }

    let started = Instant::now();
    let mut client = server.grpc_client().await;
    let refused = client
        .plan(cloud_request(&scene(2), options(1)))
        .await
        .unwrap_err();
    assert_eq!(
        refused.code(),
        tonic::Code::ResourceExhausted,
        "{refused:?}"
    );
    let http = reqwest::Client::new()
        .post(server.url("/v1/grasps"))
        .json(&serde_json::json!({"cloud": {"points": json_points(&scene(2))}}))
        .send()
        .await
        .unwrap();
    assert_eq!(http.status(), 503);
    assert!(http.headers().contains_key("retry-after"));
    let body: serde_json::Value = http.json().await.unwrap();
    assert_eq!(body["error"]["code"], "overloaded");
    let session = server.zenoh_client().await;
    let reply = crate::common::zenoh_query(
        &session,
        prost::Message::encode_to_vec(&cloud_request(&scene(2), options(1))),
    )
    .await
    .unwrap_err();
    assert_eq!(reply.code, "overloaded");
    assert!(
        started.elapsed() < Duration::from_secs(5),
        "refusals do not wait for the model"
    );

    gate.open();
    assert!(running.await.unwrap().is_ok());
    assert!(
        queued.await.unwrap().is_ok(),
        "the queued request is still answered"
    );
    assert!(server.metric("occugrasp_queue_rejected_total").await >= 3.0);
}

#[tokio::test(flavor = "multi_thread")]
async fn a_deadline_passing_in_the_queue_is_deadline_exceeded() {
    let gate = Gate::closed();
    let server = TestServer::start(Options {
        queue_capacity: 8,
        ..held_server(&gate)
    })
    .await
    .ready()
    .await;
    let running = hold_one_request(&server, &gate).await;

    let mut client = server.grpc_client().await;
    // The request's own timeout (a grpc-timeout header also arms the client's
    // timer, which would race the server's answer).
    let expired = client
        .plan(cloud_request(
            &scene(1),
            proto::PlanOptions {
                timeout_ms: Some(200),
                ..options(1)
            },
        ))
        .await
        .unwrap_err();
    assert_eq!(expired.code(), tonic::Code::DeadlineExceeded, "{expired:?}");
    let mut body = serde_json::json!({"cloud": {"points": json_points(&scene(1))}});
    body["timeout_ms"] = 200.into();
    let http = reqwest::Client::new()
        .post(server.url("/v1/grasps"))
        .json(&body)
        .send()
        .await
        .unwrap();
    assert_eq!(http.status(), 504);
    let body: serde_json::Value = http.json().await.unwrap();
    assert_eq!(body["error"]["code"], "deadline_exceeded");

    gate.open();
    assert!(running.await.unwrap().is_ok());
    // Only the running request and nothing expired reached the model (plus warm-up).
    tokio::time::sleep(Duration::from_millis(50)).await;
    assert_eq!(gate.arrivals(), 1, "expired requests were not computed");
    assert!(server.metric("occugrasp_deadline_exceeded_total").await >= 2.0);
}
