//! Point-cloud and grasp file formats: NPY, PLY, PCD (to be written).

pub mod npy;
pub mod pcd;
pub mod ply;
