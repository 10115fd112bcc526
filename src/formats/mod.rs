//! Point-cloud and grasp file formats: NPY (arrays, graspnetAPI grasp rows), PLY, PCD.

pub mod npy;
pub mod pcd;
pub mod ply;
