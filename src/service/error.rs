//! The one error type of the service and its one mapping to every transport:
//! a gRPC code, an HTTP status, and the stable string code that HTTP JSON
//! errors and zenoh error replies carry. [`ServiceError::class`] is the only
//! place that mapping lives, and it lists every variant (no catch-all), so a
//! new variant cannot ship without a code on every transport.

use std::time::Duration;

use crate::batch::BatchError;

/// Everything a request can fail with.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ServiceError {
    /// The request is malformed or out of range; resending it will not help.
    #[error("{0}")]
    InvalidArgument(String),
    /// The message or body is over the configured size limit.
    #[error("{0}")]
    PayloadTooLarge(String),
    /// An HTTP body in a format the server does not read.
    #[error("{0}")]
    UnsupportedMediaType(String),
    /// An HTTP route or method that does not exist.
    #[error("{0}")]
    NotFound(String),
    /// An HTTP method a route does not serve.
    #[error("{0}")]
    MethodNotAllowed(String),
    /// The queue is full; retry after the given delay.
    #[error("the server is overloaded: {reason}")]
    Overloaded {
        reason: String,
        retry_after: Duration,
    },
    /// The request's deadline passed before it was computed.
    #[error("the deadline passed before the grasps were computed")]
    DeadlineExceeded,
    /// The model is not loaded and warmed up yet.
    #[error("the model is still loading; retry shortly")]
    NotReady { retry_after: Duration },
    /// The server is stopping and takes no new requests.
    #[error("the server is shutting down")]
    ShuttingDown,
    /// A bug or a failed batch; never used for bad input.
    #[error("internal error: {0}")]
    Internal(String),
}

/// How one error shows on each transport.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ErrorClass {
    /// Stable snake_case code (HTTP JSON `error.code`, zenoh `ErrorReply.code`).
    pub code: &'static str,
    pub grpc: tonic::Code,
    pub http: axum::http::StatusCode,
    /// For HTTP `Retry-After` (seconds, rounded up).
    pub retry_after: Option<Duration>,
}

impl ServiceError {
    pub fn invalid(message: impl Into<String>) -> Self {
        Self::InvalidArgument(message.into())
    }

    /// The whole transport mapping.
    pub fn class(&self) -> ErrorClass {
        use axum::http::StatusCode as Http;
        use tonic::Code as Grpc;
        let (code, grpc, http, retry_after) = match self {
            Self::InvalidArgument(_) => (
                "invalid_argument",
                Grpc::InvalidArgument,
                Http::BAD_REQUEST,
                None,
            ),
            Self::PayloadTooLarge(_) => (
                "payload_too_large",
                Grpc::ResourceExhausted,
                Http::PAYLOAD_TOO_LARGE,
                None,
            ),
            Self::UnsupportedMediaType(_) => (
                "unsupported_media_type",
                Grpc::InvalidArgument,
                Http::UNSUPPORTED_MEDIA_TYPE,
                None,
            ),
            Self::NotFound(_) => ("not_found", Grpc::Unimplemented, Http::NOT_FOUND, None),
            Self::MethodNotAllowed(_) => (
                "method_not_allowed",
                Grpc::Unimplemented,
                Http::METHOD_NOT_ALLOWED,
                None,
            ),
            Self::Overloaded { retry_after, .. } => (
                "overloaded",
                Grpc::ResourceExhausted,
                Http::SERVICE_UNAVAILABLE,
                Some(*retry_after),
            ),
            Self::DeadlineExceeded => (
                "deadline_exceeded",
                Grpc::DeadlineExceeded,
                Http::GATEWAY_TIMEOUT,
                None,
            ),
            Self::NotReady { retry_after } => (
                "not_ready",
                Grpc::Unavailable,
                Http::SERVICE_UNAVAILABLE,
                Some(*retry_after),
            ),
            Self::ShuttingDown => (
                "shutting_down",
                Grpc::Unavailable,
                Http::SERVICE_UNAVAILABLE,
                None,
            ),
            Self::Internal(_) => (
                "internal",
                Grpc::Internal,
                Http::INTERNAL_SERVER_ERROR,
                None,
            ),
        };
        ErrorClass {
            code,
            grpc,
            http,
            retry_after,
        }
    }

    pub fn to_status(&self) -> tonic::Status {
        tonic::Status::new(self.class().grpc, self.to_string())
    }

    /// The protobuf error body (zenoh replies, PlanStream items).
    pub fn to_reply(&self) -> crate::service::proto::ErrorReply {
        crate::service::proto::ErrorReply {
            code: self.class().code.to_owned(),
            message: self.to_string(),
        }
    }

    /// The batcher's errors in service terms; `retry_after` is what an
    /// overloaded caller is told to wait.
    pub fn from_batch(error: BatchError, retry_after: Duration) -> Self {
        match error {
            BatchError::QueueFull { capacity } => Self::Overloaded {
                reason: format!("the request queue is full ({capacity} waiting)"),
                retry_after,
            },
            BatchError::DeadlineExceeded => Self::DeadlineExceeded,
            BatchError::ShuttingDown => Self::ShuttingDown,
            BatchError::Failed(message) => Self::Internal(message),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_input_is_never_a_server_error() {
        for error in [
            ServiceError::invalid("x"),
            ServiceError::PayloadTooLarge("x".into()),
            ServiceError::UnsupportedMediaType("x".into()),
            ServiceError::NotFound("x".into()),
            ServiceError::MethodNotAllowed("x".into()),
        ] {
            let class = error.class();
            assert!(class.http.is_client_error(), "{error:?} -> {class:?}");
            assert_ne!(class.grpc, tonic::Code::Internal);
        }
    }

    #[test]
    fn overload_and_readiness_carry_retry_after() {
        let overloaded = ServiceError::from_batch(
            BatchError::QueueFull { capacity: 3 },
            Duration::from_secs(1),
        );
        assert_eq!(
            overloaded.class().http,
            axum::http::StatusCode::SERVICE_UNAVAILABLE
        );
        assert_eq!(overloaded.class().grpc, tonic::Code::ResourceExhausted);
        assert_eq!(overloaded.class().retry_after, Some(Duration::from_secs(1)));
        let expired = ServiceError::from_batch(BatchError::DeadlineExceeded, Duration::ZERO);
        assert_eq!(
            expired.class().http,
            axum::http::StatusCode::GATEWAY_TIMEOUT
        );
        assert_eq!(expired.class().grpc, tonic::Code::DeadlineExceeded);
    }
}
