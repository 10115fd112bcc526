//! Training of the grasp network on the synthetic benchmark: the paper's loss,
//! Adam with a savable state, GSNet's augmentation, a seeded schedule with a
//! background loader, atomic checkpoints, CSV logs and PNG loss curves.
//!
//! - [`loss`]: L = L_o + 10·L_a + 100·L_v + 10·(L_w + L_s) and its parts.
//! - [`adam`]: Adam over named parameters, state exposed for checkpoints.
//! - [`augment`]: mirror + rotation about camera x, with the label mappings.
//! - [`loader`]: per-epoch shuffling and the prefetching loader thread.
//! - [`checkpoint`]: weights + moments + step + RNG in one atomic file.
//! - [`ema`]: the moving average of the weights, the model to ship.
//! - [`log`]: resumable CSV logs; [`plot`] and [`curves`]: the loss-curve PNG.
//! - [`data`]: training views from the benchmark files; [`objective`]: the
//!   network's loss on one view (targets assembled between the two stages).
//! - [`trainer`]: the loop; [`session`]: `occugrasp train` end to end.
//! - [`shipped`]: the fixed-scene AP guard of the shipped weight files.

pub mod adam;
pub mod augment;
pub mod checkpoint;
pub mod curves;
pub mod data;
pub mod ema;
pub mod loader;
pub mod log;
pub mod loss;
pub mod objective;
pub mod plot;
pub mod session;
pub mod shipped;
pub mod trainer;
