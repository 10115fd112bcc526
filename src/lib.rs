//! occugrasp: 6-DoF parallel-jaw grasp planning from one depth view, with the
//! local occupancy-enhanced network of "Local Occupancy-Enhanced Object Grasping
//! with Multiple Triplanar Projection" (ECCV 2024), served over gRPC, HTTP and zenoh.
//!
//! # Layout
//! - [`geometry`]: math types, camera model, voxel hashing, FPS, neighbour search.
//! - [`grasp`]: the GraspNet grasp type, gripper model, views, NMS, collision check.
//! - [`formats`]: point-cloud and grasp file formats (NPY, PLY, PCD).
//! - [`model`]: the network in candle (presets `paper` and `cpu`, variant `no_occupancy`).
//! - [`planner`]: model outputs to ranked grasp lists under per-request options.
//! - [`batch`]: dynamic batching of concurrent requests onto worker threads.
//! - [`service`]: the transport-neutral core and its gRPC, HTTP and zenoh adapters.
//! - [`synth`]: the synthetic GraspNet-like benchmark (objects, labels, scenes, views).
//! - [`eval`]: GraspNet AP and local occupancy IoU / F1.
//! - [`train`]: training loop, losses, checkpoints.
//! - [`cli`]: the `occugrasp` subcommands.
//! - [`allocator`]: malloc settings of the long-running process.

pub mod allocator;
pub mod batch;
pub mod bench;
pub mod cli;
pub mod eval;
pub mod formats;
pub mod geometry;
pub mod grasp;
pub mod model;
pub mod planner;
pub mod service;
pub mod synth;
pub mod train;
