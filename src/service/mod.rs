//! The transport-neutral service core and its gRPC, HTTP and zenoh adapters.
//!
//! # Layout
//! - [`proto`]: the generated `occugrasp.v1` messages and gRPC stubs.
//! - [`decode`]: wire request → validated planner input (all limits and defaults).
//! - [`core`]: the [`Service`] every transport calls (decode, batch, encode).
//! - [`error`]: the one error enum and its mapping to every transport.
//! - [`grpc`], [`http`] (with its JSON body in [`json`]), [`zenoh`]: thin adapters.
//! - [`config`], [`server`]: configuration, startup and graceful shutdown.
//! - [`metrics`]: Prometheus counters and histograms.

pub mod codec;
pub mod config;
pub mod core;
pub mod decode;
pub mod error;
pub mod grpc;
pub mod http;
pub mod json;
pub mod metrics;
pub mod server;
pub mod zenoh;

/// The `occugrasp.v1` schema (proto/occugrasp/v1/planner.proto), generated at
/// build time.
pub mod proto {
    #![allow(clippy::all, missing_docs)]
    tonic::include_proto!("occugrasp.v1");

    /// The encoded file descriptor set, served by gRPC reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] =
        include_bytes!(concat!(env!("OUT_DIR"), "/occugrasp_v1_descriptor.bin"));
}

pub use self::core::Service;
pub use error::{ErrorClass, ServiceError};
