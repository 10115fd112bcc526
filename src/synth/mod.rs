//! The synthetic GraspNet-like benchmark (to be written).

pub mod labels;
pub mod objects;
pub mod raycast;
