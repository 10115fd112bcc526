//! The network of the paper in candle: sparse 3D U-Net backbone, graspable and
//! view heads, multi-group tri-plane local occupancy, occupancy-enhanced grasp
//! head, plus the GSNet-like `no_occupancy` variant. Pure computation: no IO
//! except reading and writing weights.
//!
//! Layout, bottom up:
//! - [`kernels`], [`sparse`], [`scatter_max`], [`bilinear`], [`linear`],
//!   [`plane_conv`], [`gather_add`]: the custom candle ops (fused sparse
//!   convolution, scatter-max, bilinear sampling, fused dense + bias + ReLU,
//!   channels-last 2D convolution + bias + ReLU, gathered-row add + ReLU),
//!   each with
//!   a hand-written backward and a reference test.
//! - [`params`]: the named parameter store, dense / batch-norm / conv layers.
//! - [`backbone`], [`triplane`], [`region`], [`shape`], [`contact`]: the
//!   network's parts.
//! - [`net`]: [`GraspNet`], inference and the two-stage training forward.
//! - [`config`]: sizes and the `paper` / `cpu` presets (why those sizes: there).
//! - [`weights`]: safetensors IO; [`flops`]: the FLOP estimate.
//! - [`synthetic`]: a table-and-objects cloud for benchmarks and tests.

pub mod backbone;
pub mod bilinear;
pub mod config;
pub mod contact;
pub mod flops;
pub mod gather_add;
pub mod kernels;
pub mod linear;
pub mod net;
pub mod output;
pub mod params;
pub mod plane_conv;
pub mod region;
pub mod scatter_max;
pub mod shape;
pub mod sparse;
pub mod synthetic;
pub mod triplane;
pub mod weights;

pub use config::{Config, Variant};
pub use net::{GraspNet, Stage1, Stage2, select_grasp_points};
pub use output::{Inference, Occupancy, Readout};
pub use params::Mode;
pub use region::QueryVoxels;

#[cfg(test)]
mod testing;
#[cfg(test)]
mod tests;
