//! Benchmark clients for the three transports, each sending one prepared
//! request per call and returning the server's per-stage timings.
//!
//! Requests are encoded once per cloud size ([`Payload`]) so the load
//! generator measures the server and the wire, not the client's encoder:
//! gRPC clones a `PlanRequest` whose `xyz` is a shared `Bytes`, HTTP posts a
//! shared JSON body (packed xyz in base64, the compact JSON form) or the
//! protobuf bytes, zenoh sends the protobuf bytes as the query payload.

use std::time::Duration;

use anyhow::{Context, anyhow, bail};
use base64::Engine;
use prost::Message;
use serde::Serialize;

use crate::bench::load::Reply;
use crate::geometry::Point3;
use crate::service::config::ZenohConfig;
use crate::service::proto::{self, grasp_planner_client::GraspPlannerClient};
use crate::service::{json, zenoh as zenoh_adapter};

/// How long one request may take before the client gives up.
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(120);

/// A transport of the service.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Transport {
    Grpc,
    Http,
    Zenoh,
}

impl std::fmt::Display for Transport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Grpc => "grpc",
            Self::Http => "http",
            Self::Zenoh => "zenoh",
        })
    }
}

/// The body the HTTP client posts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum HttpBody {
    /// `{"cloud": {"xyz_b64": ...}}`, answered in JSON.
    Json,
    /// `application/x-protobuf` both ways.
    Protobuf,
}

/// One cloud, encoded for every transport.
#[derive(Clone)]
pub struct Payload {
    pub points: usize,
    pub request: proto::PlanRequest,
    pub protobuf: bytes::Bytes,
    pub json: bytes::Bytes,
}

impl Payload {
    /// Encodes `cloud` with the service's default options, a fixed seed
    /// (requests sharing a seed can share a forward pass when batched) and a
    /// deadline of `timeout_ms` (a benchmark measures throughput past the
    /// default 10 s deadline too; the server caps it at its maximum).
    pub fn new(cloud: &[Point3], collision_check: bool, timeout_ms: u32) -> anyhow::Result<Self> {
        let mut xyz = Vec::with_capacity(cloud.len() * 12);
        for p in cloud {
            for v in [p.x, p.y, p.z] {
                xyz.extend_from_slice(&v.to_le_bytes());
            }
        }
        let request = proto::PlanRequest {
            input: Some(proto::plan_request::Input::Cloud(proto::PointCloud {
                xyz: bytes::Bytes::from(xyz.clone()),
                ..Default::default()
            })),
            options: Some(proto::PlanOptions {
                collision_check: Some(collision_check),
                seed: Some(0),
                timeout_ms: Some(timeout_ms),
                ..Default::default()
            }),
            request_id: String::new(),
        };
        let body = json::PlanRequest {
            cloud: Some(json::Cloud {
                xyz_b64: Some(base64::engine::general_purpose::STANDARD.encode(&xyz)),
                ..Default::default()
            }),
            collision_check: Some(collision_check),
            seed: Some(0),
            timeout_ms: Some(timeout_ms),
            ..Default::default()
        };
        Ok(Self {
            points: cloud.len(),
            protobuf: request.encode_to_vec().into(),
            json: serde_json::to_vec(&body)?.into(),
            request,
        })
    }
}

/// A connected client.
#[derive(Clone)]
pub enum Client {
    Grpc(GraspPlannerClient<tonic::transport::Channel>),
    Http {
        client: reqwest::Client,
        url: String,
        body: HttpBody,
    },
    Zenoh {
        session: zenoh::Session,
        key: String,
    },
}

fn timings(map: impl IntoIterator<Item = (String, f64)>) -> Vec<(String, f64)> {
    map.into_iter().collect()
}

impl Client {
    /// gRPC at `url` (e.g. `http://127.0.0.1:50051`).
    pub async fn grpc(url: &str) -> anyhow::Result<Self> {
        let channel = tonic::transport::Endpoint::from_shared(url.to_owned())
            .with_context(|| format!("gRPC url {url:?}"))?
            .timeout(REQUEST_TIMEOUT)
            .connect()
            .await
            .with_context(|| format!("connecting gRPC {url}"))?;
        Ok(Self::Grpc(
            GraspPlannerClient::new(channel)
                .max_decoding_message_size(64 << 20)
                .max_encoding_message_size(64 << 20),
        ))
    }

    /// HTTP at `url` (e.g. `http://127.0.0.1:8080`).
    pub fn http(url: &str, body: HttpBody) -> anyhow::Result<Self> {
        let client = reqwest::Client::builder()
            .timeout(REQUEST_TIMEOUT)
            .build()?;
        Ok(Self::Http {
            client,
            url: format!("{}/v1/grasps", url.trim_end_matches('/')),
            body,
        })
    }

    /// zenoh: a peer session connecting to `endpoint` (e.g.
    /// `tcp/127.0.0.1:7447`), listening nowhere, scouting off.
    pub async fn zenoh(endpoint: &str, prefix: &str) -> anyhow::Result<Self> {
        let config = ZenohConfig {
            enabled: true,
            listen: Vec::new(),
            connect: vec![endpoint.to_owned()],
            config_file: None,
            prefix: prefix.to_owned(),
        };
        let session = zenoh_adapter::open(&config)
            .await
            .with_context(|| format!("connecting zenoh {endpoint}"))?;
        Ok(Self::Zenoh {
            session,
            key: format!("{prefix}/plan"),
        })
    }

    /// Sends `payload` once.
    pub async fn plan(&self, payload: &Payload) -> anyhow::Result<Reply> {
        match self {
            Self::Grpc(client) => {
                let mut client = client.clone();
                let response = client
                    .plan(payload.request.clone())
                    .await
                    .map_err(|s| anyhow!("gRPC {}: {}", s.code(), s.message()))?;
                let r = response.into_inner();
                Ok(Reply {
                    grasps: r.grasps.len(),
                    timings_ms: timings(r.timings_ms),
                })
            }
            Self::Http { client, url, body } => {
                let request = match body {
                    HttpBody::Json => client
                        .post(url.as_str())
                        .header("content-type", "application/json")
                        .body(payload.json.clone()),
                    HttpBody::Protobuf => client
                        .post(url.as_str())
                        .header("content-type", "application/x-protobuf")
                        .header("accept", "application/x-protobuf")
                        .body(payload.protobuf.clone()),
                };
                let response = request.send().await.context("HTTP request")?;
                let status = response.status();
                let bytes = response.bytes().await.context("HTTP body")?;
                if !status.is_success() {
                    bail!("HTTP {status}: {}", String::from_utf8_lossy(&bytes));
                }
                match body {
                    HttpBody::Json => {
                        let value: serde_json::Value =
                            serde_json::from_slice(&bytes).context("HTTP JSON answer")?;
                        let grasps = value["grasps"].as_array().map_or(0, Vec::len);
                        let timings_ms = value["timings_ms"]
                            .as_object()
                            .map(|m| {
                                m.iter()
                                    .filter_map(|(k, v)| Some((k.clone(), v.as_f64()?)))
                                    .collect()
                            })
                            .unwrap_or_default();
                        Ok(Reply { grasps, timings_ms })
                    }
                    HttpBody::Protobuf => {
                        let r =
                            proto::PlanResponse::decode(bytes).context("HTTP protobuf answer")?;
                        Ok(Reply {
                            grasps: r.grasps.len(),
                            timings_ms: timings(r.timings_ms),
                        })
                    }
                }
            }
            Self::Zenoh { session, key } => {
                let replies = session
                    .get(key.as_str())
                    .payload(payload.protobuf.to_vec())
                    .timeout(REQUEST_TIMEOUT)
                    .await
                    .map_err(|e| anyhow!("zenoh get {key}: {e}"))?;
                let reply = replies
                    .recv_async()
                    .await
                    .map_err(|_| anyhow!("zenoh: no reply on {key}"))?;
                match reply.result() {
                    Ok(sample) => {
                        let r = proto::PlanResponse::decode(&*sample.payload().to_bytes())
                            .context("zenoh answer")?;
                        Ok(Reply {
                            grasps: r.grasps.len(),
                            timings_ms: timings(r.timings_ms),
                        })
                    }
                    Err(error) => {
                        let e = proto::ErrorReply::decode(&*error.payload().to_bytes())
                            .unwrap_or_default();
                        bail!("zenoh error reply {}: {}", e.code, e.message)
                    }
                }
            }
        }
    }
}
