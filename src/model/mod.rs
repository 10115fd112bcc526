//! The network of the paper in candle: sparse 3D U-Net backbone, graspable and
//! view heads, multi-group tri-plane local occupancy, occupancy-enhanced grasp
//! head, plus the GSNet-like `no_occupancy` variant. Pure computation: no IO
//! except reading weights.

pub mod backbone;
pub mod bilinear;
pub mod config;
pub mod kernels;
pub mod output;
pub mod params;
pub mod scatter_max;
pub mod sparse;

pub use config::{Config, Variant};
pub use output::{Inference, Occupancy};
