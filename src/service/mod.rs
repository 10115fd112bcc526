//! The transport-neutral service core and its gRPC, HTTP and zenoh adapters.
//!
//! # Layout
//! - [`proto`]: the generated `occugrasp.v1` messages and gRPC stubs.
//! - [`error`]: the one error enum and its mapping to every transport.
//! - [`metrics`]: Prometheus counters and histograms.

pub mod error;
pub mod metrics;

/// The `occugrasp.v1` schema (proto/occugrasp/v1/planner.proto), generated at
/// build time.
pub mod proto {
    #![allow(clippy::all, missing_docs)]
    tonic::include_proto!("occugrasp.v1");

    /// The encoded file descriptor set, served by gRPC reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] =
        include_bytes!(concat!(env!("OUT_DIR"), "/occugrasp_v1_descriptor.bin"));
}

pub use error::{ErrorClass, ServiceError};
