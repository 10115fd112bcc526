//! The network of the paper in candle: sparse 3D U-Net backbone, graspable and
//! view heads, multi-group tri-plane local occupancy, occupancy-enhanced grasp
//! head, plus the GSNet-like `no_occupancy` variant. Pure computation: no IO
//! except reading weights.

pub mod output;

pub use output::{Inference, Occupancy};
