//! File formats: NPY (arrays, graspnetAPI grasp rows), PLY, PCD, and PNG output.

pub mod npy;
pub mod pcd;
pub mod ply;
pub mod png;
