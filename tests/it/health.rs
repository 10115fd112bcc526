//! Readiness: NOT_SERVING / 503 while the model loads, SERVING / 200 after.

use std::time::Duration;

use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

use crate::common::{Gate, Options, TestServer, cloud_request, options, scene};

async fn grpc_health(server: &TestServer, service: &str) -> ServingStatus {
    let channel = tonic::transport::Channel::from_shared(format!("http://{}", server.grpc))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let response = HealthClient::new(channel)
        .check(HealthCheckRequest {
            service: service.into(),
        })
        .await
        .unwrap();
    response.into_inner().status()
}

#[tokio::test(flavor = "multi_thread")]
async fn health_is_not_serving_until_the_model_is_loaded_and_warm() {
    let gate = Gate::closed();
    let server = TestServer::start(Options {
        load_gate: Some(gate.clone()),
        ..Options::default()
    })
    .await;
    gate.wait_for_arrivals(1).await;
    for service in ["", "occugrasp.v1.GraspPlanner"] {
        assert_eq!(
            grpc_health(&server, service).await,
            ServingStatus::NotServing,
            "{service:?}"
        );
    }
    let alive = reqwest::get(server.url("/healthz")).await.unwrap();
    assert_eq!(alive.status(), 200, "alive while loading");
    let ready = reqwest::get(server.url("/readyz")).await.unwrap();
    assert_eq!(ready.status(), 503);
    assert!(ready.headers().contains_key("retry-after"));
    let mut client = server.grpc_client().await;
    let early = client
        .plan(cloud_request(&scene(0), options(1)))
        .await
        .unwrap_err();
    assert_eq!(early.code(), tonic::Code::Unavailable);
    let early = reqwest::Client::new()
        .post(server.url("/v1/grasps"))
        .json(&serde_json::json!({"cloud": {"points": [[0, 0, 1]]}}))
        .send()
        .await
        .unwrap();
    assert_eq!(early.status(), 503);

    gate.open();
    let mut serving = false;
    for _ in 0..1000 {
        if grpc_health(&server, "").await == ServingStatus::Serving {
            serving = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert!(serving, "SERVING after loading");
    assert_eq!(
        grpc_health(&server, "occugrasp.v1.GraspPlanner").await,
        ServingStatus::Serving
    );
    assert_eq!(
        reqwest::get(server.url("/readyz")).await.unwrap().status(),
        200
    );
    assert!(
        client
            .plan(cloud_request(&scene(0), options(1)))
            .await
            .is_ok()
    );
}

#[tokio::test(flavor = "multi_thread")]
async fn shutdown_finishes_accepted_requests_then_stops_listening() {
    let gate = Gate::closed();
    let mut server = TestServer::start(Options {
        model_gate: Some(gate.clone()),
        ..Options::default()
    })
    .await
    .ready()
    .await;
    let mut client = server.grpc_client().await;
    let in_flight =
        tokio::spawn(async move { client.plan(cloud_request(&scene(0), options(1))).await });
    gate.wait_for_arrivals(1).await;
    server.shutdown.cancel();
    tokio::time::sleep(Duration::from_millis(100)).await;
    gate.open();
    let answer = in_flight
        .await
        .unwrap()
        .expect("the accepted request is answered");
    assert!(!answer.into_inner().grasps.is_empty());
    server.done.take().unwrap().await.unwrap().unwrap();
    assert!(
        tokio::net::TcpStream::connect(server.http).await.is_err(),
        "HTTP no longer listens"
    );
    assert!(
        tokio::net::TcpStream::connect(server.grpc).await.is_err(),
        "gRPC no longer listens"
    );
}
