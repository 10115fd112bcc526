//! The synthetic GraspNet-like benchmark: object library and per-object labels,
//! settled scenes, rendered views with sensor noise, per-view training targets,
//! the on-disk dataset format and the preview image.

pub mod collide;
pub mod contact;
pub mod dataset;
pub mod labels;
pub mod library;
pub mod noise;
pub mod objects;
pub mod preview;
pub mod raycast;
pub mod render;
pub mod scene;
pub mod targets;
