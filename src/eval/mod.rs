//! GraspNet-style evaluation on the synthetic benchmark: AP exactly as
//! graspnetAPI computes it (spec §5) but on exact geometry, and local
//! occupancy IoU / F1.
//!
//! - [`ap`]: top-k selection, precision@k, AP aggregation.
//! - [`view`]: scoring one view's grasps (NMS, assignment, collision, empty
//!   test, force closure).
//! - [`planners`]: the grasp sources (oracle, random, files; the model plugs in
//!   through [`planners::GraspSource`]).
//! - [`occupancy`]: IoU / F1 of predicted query voxels.
//! - [`run`]: a split end to end.

pub mod ap;
pub mod occupancy;
pub mod planners;
pub mod run;
pub mod view;
