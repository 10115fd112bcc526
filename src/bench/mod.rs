//! Performance measurement behind `occugrasp bench`: the request path over
//! every transport, the model alone, and the machine's arithmetic floor, in
//! one process so every figure has its floor measured next to it.
//!
//! - [`stats`]: nearest-rank latency percentiles.
//! - [`process`]: this process's CPU time, RSS and peak RSS, the load average.
//! - [`floor`]: the matrix-product rate on the model's own shapes.
//! - [`load`]: the closed-loop load generator (latency, throughput).
//! - [`model`]: `GraspNet::infer` alone, per stage, against the floor.
//! - [`server`]: the in-process server under test (the service's own startup).
//! - [`transport`]: gRPC, HTTP and zenoh benchmark clients.
//!
//! Speed is measured here and in `benches/`, never asserted by timed tests:
//! the tests of these modules check the arithmetic, not the clock.

pub mod floor;
pub mod load;
pub mod model;
pub mod process;
pub mod server;
pub mod stats;
pub mod transport;
