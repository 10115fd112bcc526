//! The bad-input table: every row on every transport where it applies, each
//! answered with its documented error, and the server keeps serving.

use base64::Engine;
use bytes::{Buf, BufMut};
use occugrasp::service::proto;
use prost::Message;
use serde_json::{Value, json};
use tonic::Code;
use tonic::codec::{Codec, DecodeBuf, Decoder, EncodeBuf, Encoder};

use crate::common::{self, cloud_request, json_points, options, raw_cloud_request, scene};

/// Sends raw bytes as a gRPC message, to test what a typed client cannot send.
#[derive(Clone, Copy, Default)]
struct RawCodec;

impl Codec for RawCodec {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = RawCodec;
    type Decoder = RawCodec;
    fn encoder(&mut self) -> Self::Encoder {
        RawCodec
    }
    fn decoder(&mut self) -> Self::Decoder {
        RawCodec
    }
}

impl Encoder for RawCodec {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn encode(&mut self, item: Vec<u8>, dst: &mut EncodeBuf<'_>) -> Result<(), tonic::Status> {
        dst.put_slice(&item);
        Ok(())
    }
}

impl Decoder for RawCodec {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn decode(&mut self, src: &mut DecodeBuf<'_>) -> Result<Option<Vec<u8>>, tonic::Status> {
        Ok(Some(src.copy_to_bytes(src.remaining()).to_vec()))
    }
}

async fn grpc_raw(path: &'static str, body: Vec<u8>) -> tonic::Status {
    let channel =
        tonic::transport::Channel::from_shared(format!("http://{}", common::shared().grpc))
            .unwrap()
            .connect()
            .await
            .unwrap();
    let mut grpc = tonic::client::Grpc::new(channel).max_encoding_message_size(64 << 20);
    grpc.ready().await.unwrap();
    let path = axum::http::uri::PathAndQuery::from_static(path);
    grpc.unary(tonic::Request::new(body), path, RawCodec)
        .await
        .expect_err("an error status")
}

async fn grpc_code(request: proto::PlanRequest) -> tonic::Status {
    let mut client = common::shared().grpc_client().await;
    client.plan(request).await.expect_err("an error status")
}

async fn zenoh_code(payload: Vec<u8>) -> String {
    let session = common::shared().zenoh_client().await;
    let reply = common::zenoh_query(&session, payload)
        .await
        .expect_err("an error reply");
    session.close().await.unwrap();
    reply.code
}

async fn http(content_type: Option<&str>, body: Vec<u8>) -> (u16, Value) {
    let mut request = reqwest::Client::new()
        .post(common::shared().url("/v1/grasps"))
        .body(body);
    if let Some(content_type) = content_type {
        request = request.header("content-type", content_type);
    }
    let response = request.send().await.unwrap();
    let status = response.status().as_u16();
    (status, response.json().await.expect("a JSON error body"))
}

async fn http_json(body: Value) -> (u16, Value) {
    http(Some("application/json"), serde_json::to_vec(&body).unwrap()).await
}

fn b64(bytes: &[u8]) -> String {
    base64::engine::general_purpose::STANDARD.encode(bytes)
}

/// One row: the wire request (for gRPC, zenoh and HTTP protobuf) and the
/// HTTP JSON body that says the same, with the expected error code.
async fn check_everywhere(
    name: &str,
    request: proto::PlanRequest,
    json_body: Value,
    code: &str,
    needle: &str,
) {
    let grpc = grpc_code(request.clone()).await;
    assert_eq!(grpc.code(), Code::InvalidArgument, "{name}: gRPC {grpc:?}");
    assert!(
        grpc.message().contains(needle),
        "{name}: gRPC message {:?} lacks {needle:?}",
        grpc.message()
    );
    assert_eq!(
        zenoh_code(request.encode_to_vec()).await,
        code,
        "{name}: zenoh"
    );
    let (status, body) = http(Some("application/x-protobuf"), request.encode_to_vec()).await;
    assert_eq!(
        (status, body["error"]["code"].as_str()),
        (400, Some(code)),
        "{name}: HTTP protobuf {body}"
    );
    let (status, body) = http_json(json_body).await;
    assert_eq!(
        (status, body["error"]["code"].as_str()),
        (400, Some(code)),
        "{name}: HTTP JSON {body}"
    );
    let message = body["error"]["message"].as_str().unwrap();
    assert!(
        message.contains(needle),
        "{name}: HTTP message {message:?} lacks {needle:?}"
    );
}

fn points_bytes(points: &[[f32; 3]]) -> Vec<u8> {
    points
        .iter()
        .flatten()
        .flat_map(|c| c.to_le_bytes())
        .collect()
}

fn depth(data: Vec<u8>, fx: f32) -> (proto::PlanRequest, Value) {
    let (width, height) = (16u32, 12u32);
    let request = proto::PlanRequest {
        input: Some(proto::plan_request::Input::Depth(proto::DepthImage {
            width,
            height,
            encoding: proto::DepthEncoding::U16.into(),
            data: data.clone().into(),
            depth_scale: 0.001,
            intrinsics: Some(proto::Intrinsics {
                fx,
                fy: fx,
                cx: 8.0,
                cy: 6.0,
            }),
            ..Default::default()
        })),
        ..Default::default()
    };
    let body = json!({"depth": {"width": width, "height": height, "encoding": "u16", "data_b64": b64(&data),
        "depth_scale": 0.001, "intrinsics": {"fx": fx, "fy": fx, "cx": 8.0, "cy": 6.0}}});
    (request, body)
}

#[tokio::test(flavor = "multi_thread")]
async fn every_bad_input_gets_its_documented_error_and_the_server_keeps_serving() {
    let ok_cloud = json_points(&scene(0));
    let cloud_json = |bytes: &[u8]| json!({"cloud": {"xyz_b64": b64(bytes)}});

    check_everywhere(
        "empty cloud",
        raw_cloud_request(vec![]),
        json!({"cloud": {"points": []}}),
        "invalid_argument",
        "empty",
    )
    .await;
    for (name, bad) in [
        ("NaN", f32::NAN),
        ("Inf", f32::INFINITY),
        ("-Inf", f32::NEG_INFINITY),
    ] {
        let mut points = ok_cloud.clone();
        points[10][2] = bad;
        let bytes = points_bytes(&points);
        check_everywhere(
            name,
            raw_cloud_request(bytes.clone()),
            cloud_json(&bytes),
            "invalid_argument",
            "non-finite",
        )
        .await;
    }
    let two = points_bytes(&ok_cloud[..2]);
    check_everywhere(
        "2 points",
        raw_cloud_request(two.clone()),
        cloud_json(&two),
        "invalid_argument",
        "has 2 points",
    )
    .await;
    let many = points_bytes(&vec![[0.0, 0.0, 0.6]; 50_001]);
    check_everywhere(
        "over max_points",
        raw_cloud_request(many.clone()),
        cloud_json(&many),
        "invalid_argument",
        "at most 50000",
    )
    .await;
    let ragged = points_bytes(&ok_cloud)[..12 * 100 + 5].to_vec();
    check_everywhere(
        "ragged xyz",
        raw_cloud_request(ragged.clone()),
        cloud_json(&ragged),
        "invalid_argument",
        "multiple of 12",
    )
    .await;
    for n in [-1i32, 0, 5000, i32::MAX] {
        let request = cloud_request(
            &scene(0),
            proto::PlanOptions {
                max_grasps: Some(n),
                ..Default::default()
            },
        );
        let body = json!({"cloud": {"points": ok_cloud}, "max_grasps": n});
        check_everywhere(
            "max_grasps",
            request,
            body,
            "invalid_argument",
            "max_grasps must be in 1..=1024",
        )
        .await;
    }
    for margin in [-0.01f32, 0.5] {
        let request = cloud_request(
            &scene(0),
            proto::PlanOptions {
                width_margin: Some(margin),
                ..Default::default()
            },
        );
        let body = json!({"cloud": {"points": ok_cloud}, "width_margin": margin});
        check_everywhere(
            "width_margin",
            request,
            body,
            "invalid_argument",
            "width_margin must be in 0..=0.1",
        )
        .await;
    }
    let (_, body) =
        http_json(json!({"cloud": {"points": ok_cloud}, "max_grasps": 1_000_000_000_000i64})).await;
    assert_eq!(
        body["error"]["code"], "invalid_argument",
        "huge max_grasps in JSON: {body}"
    );
    let pixels: Vec<u8> = (0..16 * 12).flat_map(|_| 600u16.to_le_bytes()).collect();
    let (request, body) = depth(pixels[..100].to_vec(), 500.0);
    check_everywhere("depth size", request, body, "invalid_argument", "needs 384").await;
    for fx in [0.0, -500.0] {
        let (request, body) = depth(pixels.clone(), fx);
        check_everywhere(
            "focal length",
            request,
            body,
            "invalid_argument",
            "focal lengths must be positive",
        )
        .await;
    }

    // HTTP-only rows.
    let (status, body) = http(Some("application/json"), b"{\"cloud\": [".to_vec()).await;
    assert_eq!(
        (status, body["error"]["code"].as_str()),
        (400, Some("invalid_argument")),
        "malformed JSON"
    );
    for wrong in [
        json!({"cloud": {"points": "many"}}),
        json!({"cloud": {"points": ok_cloud}, "max_grasps": "ten"}),
        json!({"cloud": {"points": ok_cloud}, "collision_check": 3}),
        json!({"cloud": {"points": ok_cloud}, "max_grasp": 3}),
    ] {
        let (status, body) = http_json(wrong.clone()).await;
        assert_eq!(
            (status, body["error"]["code"].as_str()),
            (400, Some("invalid_argument")),
            "wrong types {wrong}"
        );
    }
    for content_type in [Some("text/plain"), Some("image/png"), None] {
        let (status, body) = http(content_type, b"hello".to_vec()).await;
        assert_eq!(
            (status, body["error"]["code"].as_str()),
            (415, Some("unsupported_media_type")),
            "{content_type:?}"
        );
    }
    let big = serde_json::to_vec(&json!({"cloud": {"xyz_b64": b64(&vec![0u8; 1 << 20])}})).unwrap();
    let (status, body) = http(Some("application/json"), big).await;
    assert_eq!(
        (status, body["error"]["code"].as_str()),
        (413, Some("payload_too_large")),
        "body over the limit"
    );
    let response = reqwest::get(common::shared().url("/v2/nothing"))
        .await
        .unwrap();
    assert_eq!(response.status(), 404);
    assert_eq!(
        response.json::<Value>().await.unwrap()["error"]["code"],
        "not_found"
    );
    let response = reqwest::Client::new()
        .put(common::shared().url("/v1/grasps"))
        .send()
        .await
        .unwrap();
    assert_eq!(response.status(), 405);
    assert_eq!(
        response.json::<Value>().await.unwrap()["error"]["code"],
        "method_not_allowed"
    );

    // Malformed protobuf, over-limit messages and unknown methods.
    let garbage = vec![0xff, 0xff, 0xff, 0xff, 0x0f];
    let (status, body) = http(Some("application/x-protobuf"), garbage.clone()).await;
    assert_eq!(
        (status, body["error"]["code"].as_str()),
        (400, Some("invalid_argument")),
        "malformed protobuf"
    );
    assert_eq!(zenoh_code(garbage.clone()).await, "invalid_argument");
    let status = grpc_raw("/occugrasp.v1.GraspPlanner/Plan", garbage).await;
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    let oversized = raw_cloud_request(vec![0u8; (1 << 20) + 12]).encode_to_vec();
    assert_eq!(
        grpc_raw("/occugrasp.v1.GraspPlanner/Plan", oversized.clone())
            .await
            .code(),
        Code::ResourceExhausted
    );
    assert_eq!(zenoh_code(oversized).await, "payload_too_large");
    assert_eq!(
        grpc_raw("/occugrasp.v1.GraspPlanner/Nope", vec![])
            .await
            .code(),
        Code::Unimplemented
    );

    // Still serving, on every transport.
    let mut client = common::shared().grpc_client().await;
    assert!(
        !client
            .plan(cloud_request(&scene(0), options(1)))
            .await
            .unwrap()
            .into_inner()
            .grasps
            .is_empty()
    );
    let session = common::shared().zenoh_client().await;
    assert!(
        common::zenoh_query(
            &session,
            cloud_request(&scene(0), options(1)).encode_to_vec()
        )
        .await
        .is_ok()
    );
    let (status, _) = http(
        Some("application/json"),
        serde_json::to_vec(&json!({"cloud": {"points": ok_cloud}})).unwrap(),
    )
    .await;
    assert_eq!(status, 200);
}
