//! HTTP adapter (axum), DESIGN §6:
//!
//! - `POST /v1/grasps`: `application/json` (the body of [`super::json`]),
//!   `application/x-protobuf` (a `PlanRequest`), or a point-cloud file:
//!   `application/x-ply`, `application/x-pcd`, `application/x-npy` (options as
//!   query parameters, e.g. `?max_grasps=10&seed=1`). Answers JSON, or
//!   protobuf when `Accept: application/x-protobuf`.
//! - `GET /healthz` (alive), `/readyz` (model loaded and warmed up),
//!   `/metrics` (Prometheus text), `/v1/model` (model card JSON), `/` (a page
//!   listing these).
//! - Errors: `{"error": {"code", "message"}}` with the status of
//!   [`ServiceError::class`] (and `Retry-After` on 503); never a 500 for bad
//!   input. The body limit is `max_message_bytes`, not axum's 2 MB.
//! - Request ids: the body's `request_id`, else the `X-Request-Id` header,
//!   else a fresh one; echoed in the `X-Request-Id` response header.
//! - `X-Timeout-Ms` sets a deadline like the body's `timeout_ms`.

use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{DefaultBodyLimit, Query, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use prost::Message;
use serde::Deserialize;
use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;

use crate::geometry::Point3;
use crate::service::decode::CloudFile;
use crate::service::{Service, ServiceError, json, proto};

const REQUEST_ID: &str = "x-request-id";
const TIMEOUT_MS: &str = "x-timeout-ms";
const PROTOBUF: &str = "application/x-protobuf";

/// The router, for [`serve`] and for in-process tests.
pub fn router(service: Arc<Service>) -> Router {
    let limit = service.settings().limits.max_message_bytes;
    Router::new()
        .route("/", get(index))
        .route("/v1/grasps", post(plan))
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics))
        .route("/v1/model", get(model))
        .fallback(unknown_route)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(DefaultBodyLimit::max(limit))
        .with_state(service)
}

/// Serves HTTP on `listener` until `shutdown`, then finishes the requests in flight.
pub fn serve(
    service: Arc<Service>,
    listener: TcpListener,
    shutdown: CancellationToken,
) -> tokio::task::JoinHandle<anyhow::Result<()>> {
    let app = router(service);
    tokio::spawn(async move {
        axum::serve(listener, app)
            .with_graceful_shutdown(shutdown.cancelled_owned())
            .await?;
        Ok(())
    })
}

/// An error as JSON with its status (and `Retry-After`).
fn error_response(error: &ServiceError, request_id: Option<&str>) -> Response {
    let class = error.class();
    let mut response = (class.http, axum::Json(json::ErrorBody::from(error))).into_response();
    if let Some(retry_after) = class.retry_after {
        let seconds = retry_after.as_secs_f64().ceil().max(1.0) as u64;
        response
            .headers_mut()
            .insert(header::RETRY_AFTER, HeaderValue::from(seconds));
    }
    if let Some(id) = request_id.and_then(|id| HeaderValue::from_str(id).ok()) {
        response.headers_mut().insert(REQUEST_ID, id);
    }
    response
}

/// Options a point-cloud file upload takes as query parameters.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileOptions {
    max_grasps: Option<i64>,
    min_score: Option<f32>,
    collision_check: Option<bool>,
    return_occupancy: Option<bool>,
    seed: Option<u64>,
    max_opening: Option<f32>,
    width_margin: Option<f32>,
    timeout_ms: Option<u32>,
    request_id: Option<String>,
}

fn header_str<'a>(headers: &'a HeaderMap, name: &str) -> Option<&'a str> {
    headers.get(name).and_then(|v| v.to_str().ok())
}

/// The body's media type, lower-cased, without parameters.
fn media_type(headers: &HeaderMap) -> Option<String> {
    let value = header_str(headers, header::CONTENT_TYPE.as_str())?;
    Some(
        value
            .split(';')
            .next()
            .unwrap_or("")
            .trim()
            .to_ascii_lowercase(),
    )
}

async fn plan(
    State(service): State<Arc<Service>>,
    headers: HeaderMap,
    query: Result<Query<FileOptions>, axum::extract::rejection::QueryRejection>,
    body: Result<Bytes, BytesRejection>,
) -> Response {
    let header_id = header_str(&headers, REQUEST_ID).map(str::to_owned);
    let result = decode_body(&service, &headers, query, body);
    let mut request = match result {
        Ok(request) => request,
        Err(error) => {
            service.metrics().count_request("http", error.class().code);
            tracing::warn!(request_id = header_id.as_deref().unwrap_or(""), code = error.class().code, %error, "bad HTTP request");
            return error_response(&error, header_id.as_deref());
        }
    };
    if request.request_id.is_empty() {
        request.request_id = header_id.unwrap_or_else(|| service.next_request_id());
    }
    let request_id = request.request_id.clone();
    let deadline = header_str(&headers, TIMEOUT_MS)
        .and_then(|v| v.parse().ok())
        .map(Duration::from_millis);
    let wants_protobuf =
        header_str(&headers, header::ACCEPT.as_str()).is_some_and(|a| a.contains(PROTOBUF));
    let mut response = match service.plan("http", request, deadline).await {
        Ok(answer) if wants_protobuf => {
            ([(header::CONTENT_TYPE, PROTOBUF)], answer.encode_to_vec()).into_response()
        }
        Ok(answer) => axum::Json(json::PlanResponse::from(answer)).into_response(),
        Err(error) => return error_response(&error, Some(&request_id)),
    };
    if let Ok(id) = HeaderValue::from_str(&request_id) {
        response.headers_mut().insert(REQUEST_ID, id);
    }
    response
}

fn decode_body(
    service: &Service,
    headers: &HeaderMap,
    query: Result<Query<FileOptions>, axum::extract::rejection::QueryRejection>,
    body: Result<Bytes, BytesRejection>,
) -> Result<proto::PlanRequest, ServiceError> {
    let body = body.map_err(|rejection| {
        let limit = service.settings().limits.max_message_bytes;
        if rejection.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ServiceError::PayloadTooLarge(format!("the body is over the {limit}-byte limit"))
        } else {
            ServiceError::invalid(format!("could not read the body: {rejection}"))
        }
    })?;
    let media = media_type(headers).unwrap_or_default();
    if let Some(format) = CloudFile::from_media_type(&media) {
        let points = format.read(&body)?;
        let Query(options) =
            query.map_err(|e| ServiceError::invalid(format!("bad query parameters: {e}")))?;
        return Ok(file_request(&points, options));
    }
    match media.as_str() {
        "application/json" => {
            let request: json::PlanRequest = serde_json::from_slice(&body)
                .map_err(|e| ServiceError::invalid(format!("malformed JSON body: {e}")))?;
            request.into_proto()
        }
        PROTOBUF | "application/protobuf" | "application/vnd.google.protobuf" => {
            proto::PlanRequest::decode(body)
                .map_err(|e| ServiceError::invalid(format!("malformed protobuf PlanRequest: {e}")))
        }
        other => Err(ServiceError::UnsupportedMediaType(format!(
            "content type {other:?} is not accepted; use application/json, application/x-protobuf, \
             application/x-ply, application/x-pcd or application/x-npy"
        ))),
    }
}

/// The wire request for an uploaded cloud file and its query options.
fn file_request(points: &[Point3], options: FileOptions) -> proto::PlanRequest {
    let xyz = points
        .iter()
        .flat_map(|p| [p.x, p.y, p.z])
        .flat_map(f32::to_le_bytes)
        .collect();
    proto::PlanRequest {
        input: Some(proto::plan_request::Input::Cloud(proto::PointCloud {
            xyz,
            ..Default::default()
        })),
        options: Some(proto::PlanOptions {
            max_grasps: options
                .max_grasps
                .map(|n| n.clamp(i32::MIN.into(), i32::MAX.into()) as i32),
            min_score: options.min_score,
            collision_check: options.collision_check,
            return_occupancy: options.return_occupancy,
            seed: options.seed,
            max_opening: options.max_opening,
            width_margin: options.width_margin,
            timeout_ms: options.timeout_ms,
            ..Default::default()
        }),
        request_id: options.request_id.unwrap_or_default(),
    }
}

async fn healthz() -> Response {
    axum::Json(serde_json::json!({"status": "alive"})).into_response()
}

async fn readyz(State(service): State<Arc<Service>>) -> Response {
    if service.is_ready() {
        axum::Json(serde_json::json!({"status": "ready"})).into_response()
    } else {
        error_response(
            &ServiceError::NotReady {
                retry_after: service.settings().retry_after,
            },
            None,
        )
    }
}

async fn metrics(State(service): State<Arc<Service>>) -> Response {
    (
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        service.render_metrics(),
    )
        .into_response()
}

async fn model(State(service): State<Arc<Service>>) -> Response {
    match service.model_info() {
        Ok(info) => axum::Json(json::ModelCard::from(info)).into_response(),
        Err(error) => error_response(&error, None),
    }
}

async fn index() -> Response {
    let page = "<!doctype html><title>occugrasp</title><h1>occugrasp</h1>\
        <p>6-DoF grasp planning service. Endpoints: <code>POST /v1/grasps</code>, \
        <a href=\"/v1/model\">/v1/model</a>, <a href=\"/readyz\">/readyz</a>, \
        <a href=\"/healthz\">/healthz</a>, <a href=\"/metrics\">/metrics</a>.</p>";
    ([(header::CONTENT_TYPE, "text/html; charset=utf-8")], page).into_response()
}

async fn unknown_route(uri: axum::http::Uri) -> Response {
    error_response(
        &ServiceError::NotFound(format!("no route {}", uri.path())),
        None,
    )
}

async fn method_not_allowed(method: axum::http::Method, uri: axum::http::Uri) -> Response {
    error_response(
        &ServiceError::MethodNotAllowed(format!("{method} is not served on {}", uri.path())),
        None,
    )
}
