//! One request per transport, answered in the DESIGN §6 shape; the three
//! transports agree exactly with each other and with the in-process planner.

use occugrasp::planner::{PlanInput, Planner};
use occugrasp::service::decode::decode_options;
use occugrasp::service::{json, proto};
use prost::Message;

use crate::common::{self, cloud_request, json_points, options, scene};

fn assert_design_shape(grasps: &[json::Grasp]) {
    assert!(!grasps.is_empty(), "no grasps");
    for pair in grasps.windows(2) {
        assert!(pair[0].score >= pair[1].score, "grasps are best first");
    }
    for g in grasps {
        assert_eq!((g.rotation.len(), g.translation.len()), (9, 3));
        assert!((0.0..=0.1).contains(&g.width), "width {}", g.width);
        assert_eq!(g.height, 0.02);
    }
}

async fn via_grpc(request: proto::PlanRequest) -> json::PlanResponse {
    let mut client = common::shared().grpc_client().await;
    client
        .plan(request)
        .await
        .expect("gRPC Plan")
        .into_inner()
        .into()
}

async fn via_http(body: serde_json::Value) -> json::PlanResponse {
    let response = reqwest::Client::new()
        .post(common::shared().url("/v1/grasps"))
        .json(&body)
        .send()
        .await
        .unwrap();
    assert_eq!(response.status(), 200);
    assert!(response.headers().contains_key("x-request-id"));
    response.json().await.unwrap()
}

async fn via_zenoh(request: proto::PlanRequest) -> json::PlanResponse {
    let session = common::shared().zenoh_client().await;
    let response = common::zenoh_query(&session, request.encode_to_vec())
        .await
        .expect("zenoh answer");
    session.close().await.unwrap();
    response.into()
}

fn json_body(points: &[occugrasp::geometry::Point3], seed: u64) -> serde_json::Value {
    serde_json::json!({"cloud": {"points": json_points(points)}, "seed": seed, "max_grasps": 20, "collision_check": false})
}

#[tokio::test(flavor = "multi_thread")]
async fn grpc_returns_grasps_in_the_design_shape() {
    let response = via_grpc(cloud_request(&scene(0), options(1))).await;
    assert_design_shape(&response.grasps);
    assert!(response.grasps.len() <= 20);
    assert!(!response.model_id.is_empty() && !response.request_id.is_empty());
    assert!(
        response.timings_ms.contains_key("queue") && response.timings_ms.contains_key("preprocess")
    );
    assert_eq!(response.collision_check, "not_requested");
}

#[tokio::test(flavor = "multi_thread")]
async fn http_returns_grasps_in_the_design_shape() {
    let response = via_http(json_body(&scene(0), 1)).await;
    assert_design_shape(&response.grasps);
    let raw: serde_json::Value = reqwest::Client::new()
        .post(common::shared().url("/v1/grasps"))
        .json(&json_body(&scene(0), 1))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    for key in ["grasps", "occupancy", "timings_ms", "model_id"] {
        assert!(raw.get(key).is_some(), "{key} missing from {raw}");
    }
    let grasp = &raw["grasps"][0];
    for key in [
        "score",
        "width",
        "height",
        "depth",
        "rotation",
        "translation",
    ] {
        assert!(grasp.get(key).is_some(), "{key} missing from {grasp}");
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn zenoh_returns_grasps_in_the_design_shape() {
    let response = via_zenoh(cloud_request(&scene(0), options(1))).await;
    assert_design_shape(&response.grasps);
}

#[tokio::test(flavor = "multi_thread")]
async fn the_three_transports_and_the_planner_agree_exactly() {
    let cloud = scene(3);
    let grpc = via_grpc(cloud_request(&cloud, options(5))).await.grasps;
    let http = via_http(json_body(&cloud, 5)).await.grasps;
    let zenoh = via_zenoh(cloud_request(&cloud, options(5))).await.grasps;
    assert_eq!(grpc, http, "gRPC and HTTP differ");
    assert_eq!(grpc, zenoh, "gRPC and zenoh differ");
    let planner = Planner::new(common::model::shared());
    let input = PlanInput {
        cloud,
        labels: None,
        options: decode_options(options(5)).unwrap(),
    };
    let local = planner.plan(&input).unwrap();
    let local: Vec<(f32, Vec<f32>)> = local
        .grasps
        .iter()
        .map(|g| (g.grasp.score, g.grasp.translation.iter().copied().collect()))
        .collect();
    let served: Vec<(f32, Vec<f32>)> = grpc
        .iter()
        .map(|g| (g.score, g.translation.clone()))
        .collect();
    assert_eq!(
        local, served,
        "the server's answer is the in-process planner's"
    );
    let other_seed = via_grpc(cloud_request(&scene(3), options(6))).await.grasps;
    assert_ne!(grpc, other_seed, "the seed matters");
}

#[tokio::test(flavor = "multi_thread")]
async fn the_same_endpoint_takes_protobuf_ply_and_npy() {
    let cloud = scene(2);
    let client = reqwest::Client::new();
    let protobuf = client
        .post(common::shared().url("/v1/grasps"))
        .header("content-type", "application/x-protobuf")
        .header("accept", "application/x-protobuf")
        .body(cloud_request(&cloud, options(4)).encode_to_vec())
        .send()
        .await
        .unwrap();
    assert_eq!(protobuf.status(), 200);
    let protobuf: json::PlanResponse = proto::PlanResponse::decode(protobuf.bytes().await.unwrap())
        .unwrap()
        .into();
    let ply = client
        .post(common::shared().url("/v1/grasps?seed=4&max_grasps=20&collision_check=false"))
        .header("content-type", "application/x-ply")
        .body(occugrasp::formats::ply::write_binary(&cloud))
        .send()
        .await
        .unwrap();
    assert_eq!(ply.status(), 200);
    let ply: json::PlanResponse = ply.json().await.unwrap();
    assert_eq!(protobuf.grasps, ply.grasps);
    use occugrasp::formats::npy::{NpyArray, NpyData, encode_npy};
    let array = NpyArray {
        shape: vec![cloud.len(), 3],
        data: NpyData::F32(cloud.iter().flat_map(|p| [p.x, p.y, p.z]).collect()),
    };
    let npy = client
        .post(common::shared().url("/v1/grasps?seed=4&max_grasps=20&collision_check=false"))
        .header("content-type", "application/x-npy")
        .body(encode_npy(&array).unwrap())
        .send()
        .await
        .unwrap();
    assert_eq!(npy.status(), 200);
    let npy: json::PlanResponse = npy.json().await.unwrap();
    assert_eq!(npy.grasps, ply.grasps);
    assert_design_shape(&ply.grasps);
}

#[tokio::test(flavor = "multi_thread")]
async fn plan_stream_answers_each_request_in_order() {
    let mut client = common::shared().grpc_client().await;
    let mut requests: Vec<proto::PlanRequest> = (0..3)
        .map(|v| cloud_request(&scene(v), options(1)))
        .collect();
    for (i, r) in requests.iter_mut().enumerate() {
        r.request_id = format!("stream-{i}");
    }
    requests.insert(
        1,
        proto::PlanRequest {
            request_id: "bad".into(),
            ..Default::default()
        },
    );
    let answers = client
        .plan_stream(futures::stream::iter(requests))
        .await
        .unwrap()
        .into_inner();
    let answers: Vec<proto::PlanResponse> = futures::StreamExt::collect::<Vec<_>>(answers)
        .await
        .into_iter()
        .map(|a| a.expect("stream item"))
        .collect();
    let ids: Vec<&str> = answers.iter().map(|a| a.request_id.as_str()).collect();
    assert_eq!(ids, ["stream-0", "bad", "stream-1", "stream-2"]);
    assert_eq!(answers[1].error.as_ref().unwrap().code, "invalid_argument");
    assert!(
        answers
            .iter()
            .enumerate()
            .all(|(i, a)| (i == 1) == a.grasps.is_empty())
    );
}

#[tokio::test(flavor = "multi_thread")]
async fn zenoh_pub_sub_answers_on_the_grasps_key() {
    let session = common::shared().zenoh_client().await;
    let subscriber = session
        .declare_subscriber("occugrasp/grasps/cam0")
        .await
        .unwrap();
    let payload = cloud_request(&scene(1), options(2)).encode_to_vec();
    let expected = via_grpc(cloud_request(&scene(1), options(2))).await.grasps;
    // Publish until the server's subscriber has seen this new session.
    let sample = loop {
        session
            .put("occugrasp/cloud/cam0", payload.clone())
            .await
            .unwrap();
        match tokio::time::timeout(
            std::time::Duration::from_millis(500),
            subscriber.recv_async(),
        )
        .await
        {
            Ok(sample) => break sample.unwrap(),
            Err(_) => continue,
        }
    };
    let response: json::PlanResponse = proto::PlanResponse::decode(&*sample.payload().to_bytes())
        .unwrap()
        .into();
    assert_eq!(response.grasps, expected);
}

#[tokio::test(flavor = "multi_thread")]
async fn model_info_is_served_on_grpc_and_http() {
    let mut client = common::shared().grpc_client().await;
    let info = client
        .get_model_info(proto::GetModelInfoRequest {})
        .await
        .unwrap()
        .into_inner();
    let card: json::ModelCard = reqwest::get(common::shared().url("/v1/model"))
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(card, json::ModelCard::from(info));
    assert!(
        card.untrained && card.warnings.iter().any(|w| w.contains("UNTRAINED")),
        "{card:?}"
    );
}
