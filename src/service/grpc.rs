//! gRPC adapter (tonic): `occugrasp.v1.GraspPlanner` plus the standard
//! `grpc.health.v1.Health` (NOT_SERVING until the model is loaded and warmed
//! up) and server reflection. Message limits are the configured
//! `max_message_bytes`, not tonic's 4 MiB default.

use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;

use futures::{Stream, StreamExt};
use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;
use tonic::transport::server::TcpIncoming;
use tonic::{Request, Response, Status, Streaming};
use tonic_health::ServingStatus;
use tonic_health::server::HealthReporter;

use crate::service::Service;
use crate::service::proto::grasp_planner_server::{GraspPlanner, GraspPlannerServer};
use crate::service::proto::{self, GetModelInfoRequest, ModelInfo, PlanRequest, PlanResponse};

/// Requests of one PlanStream computed concurrently (answers stay in order).
const STREAM_CONCURRENCY: usize = 8;

/// The `GraspPlanner` implementation over the core.
#[derive(Clone)]
pub struct GrpcPlanner {
    service: Arc<Service>,
}

/// The `grpc-timeout` header as a duration (gRPC over HTTP/2 spec: up to 8
/// digits and a unit H, M, S, m, u or n).
fn grpc_timeout(metadata: &tonic::metadata::MetadataMap) -> Option<Duration> {
    let value = metadata.get("grpc-timeout")?.to_str().ok()?;
    let (digits, unit) = value.split_at(value.len().checked_sub(1)?);
    let amount: u64 = digits.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(amount * 3600),
        "M" => Duration::from_secs(amount * 60),
        "S" => Duration::from_secs(amount),
        "m" => Duration::from_millis(amount),
        "u" => Duration::from_micros(amount),
        "n" => Duration::from_nanos(amount),
        _ => return None,
    })
}

/// The size limit of the core, which tonic's own limit cannot report right.
fn too_large(service: &Service, request: &PlanRequest) -> Option<crate::service::ServiceError> {
    let (bytes, limit) = (
        prost::Message::encoded_len(request),
        service.settings().limits.max_message_bytes,
    );
    (bytes > limit).then(|| {
        service.metrics().count_request("grpc", "payload_too_large");
        crate::service::ServiceError::PayloadTooLarge(format!(
            "the message has {bytes} bytes; the limit is {limit}"
        ))
    })
}

impl GrpcPlanner {
    fn checked(&self, request: PlanRequest) -> Result<PlanRequest, Status> {
        match too_large(&self.service, &request) {
            Some(error) => Err(error.to_status()),
            None => Ok(request),
        }
    }
}

#[tonic::async_trait]
impl GraspPlanner for GrpcPlanner {
    async fn plan(&self, request: Request<PlanRequest>) -> Result<Response<PlanResponse>, Status> {
        let deadline = grpc_timeout(request.metadata());
        let request = self.checked(request.into_inner())?;
        let response = self.service.plan("grpc", request, deadline).await;
        response.map(Response::new).map_err(|e| e.to_status())
    }

    type PlanStreamStream =
        Pin<Box<dyn Stream<Item = Result<PlanResponse, Status>> + Send + 'static>>;

    async fn plan_stream(
        &self,
        request: Request<Streaming<PlanRequest>>,
    ) -> Result<Response<Self::PlanStreamStream>, Status> {
        let deadline = grpc_timeout(request.metadata());
        let service = self.service.clone();
        let answers = request
            .into_inner()
            .map(move |item| {
                let service = service.clone();
                async move {
                    let mut request = item?;
                    if let Some(error) = too_large(&service, &request) {
                        return Ok(PlanResponse {
                            request_id: request.request_id,
                            error: Some(error.to_reply()),
                            ..Default::default()
                        });
                    }
                    if request.request_id.is_empty() {
                        request.request_id = service.next_request_id();
                    }
                    let request_id = request.request_id.clone();
                    Ok(match service.plan("grpc", request, deadline).await {
                        Ok(response) => response,
                        Err(error) => PlanResponse {
                            request_id,
                            error: Some(error.to_reply()),
                            ..Default::default()
                        },
                    })
                }
            })
            .buffered(STREAM_CONCURRENCY);
        Ok(Response::new(Box::pin(answers)))
    }

    async fn get_model_info(
        &self,
        _request: Request<GetModelInfoRequest>,
    ) -> Result<Response<ModelInfo>, Status> {
        self.service
            .model_info()
            .map(Response::new)
            .map_err(|e| e.to_status())
    }
}

/// Health statuses this server reports, flipped to SERVING once ready.
#[derive(Clone)]
pub struct Health {
    reporter: HealthReporter,
}

impl Health {
    pub async fn set_serving(&self, serving: bool) {
        let status = if serving {
            ServingStatus::Serving
        } else {
            ServingStatus::NotServing
        };
        self.reporter.set_service_status("", status).await;
        self.reporter
            .set_service_status("occugrasp.v1.GraspPlanner", status)
            .await;
    }
}

/// Serves gRPC on `listener` until `shutdown` fires, then finishes the calls
/// in flight. Health starts NOT_SERVING; the returned [`Health`] flips it.
pub async fn serve(
    service: Arc<Service>,
    listener: TcpListener,
    shutdown: CancellationToken,
) -> anyhow::Result<(Health, tokio::task::JoinHandle<anyhow::Result<()>>)> {
    let (reporter, health_service) = tonic_health::server::health_reporter();
    let health = Health { reporter };
    health.set_serving(false).await;
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;
    // tonic refuses messages over its limit with OUT_OF_RANGE, in the
    // trailers, before any of our code runs. So tonic's hard bound is twice
    // ours, and `checked` answers what lies between with RESOURCE_EXHAUSTED.
    let limit = service.settings().limits.max_message_bytes;
    let planner = GraspPlannerServer::new(GrpcPlanner { service })
        .max_decoding_message_size(limit.saturating_mul(2))
        .max_encoding_message_size(limit);
    let router = tonic::transport::Server::builder()
        .add_service(health_service)
        .add_service(reflection)
        .add_service(planner);
    // Nagle off: tonic applies its own tcp_nodelay default only to listeners
    // it binds; on ours a small reply waited ~40 ms for the client's delayed
    // ACK (gRPC c = 1 p50 was 100 ms against 67 ms over HTTP).
    let incoming = TcpIncoming::from(listener).with_nodelay(Some(true));
    let task = tokio::spawn(async move {
        router
            .serve_with_incoming_shutdown(incoming, shutdown.cancelled_owned())
            .await?;
        Ok(())
    });
    Ok((health, task))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grpc_timeouts_parse_every_unit() {
        let mut metadata = tonic::metadata::MetadataMap::new();
        for (value, expected) in [
            ("2S", Duration::from_secs(2)),
            ("150m", Duration::from_millis(150)),
            ("1M", Duration::from_secs(60)),
            ("5u", Duration::from_micros(5)),
        ] {
            metadata.insert("grpc-timeout", value.parse().unwrap());
            assert_eq!(grpc_timeout(&metadata), Some(expected), "{value}");
        }
        metadata.insert("grpc-timeout", "soon".parse().unwrap());
        assert_eq!(grpc_timeout(&metadata), None);
    }
}
