//! GraspNet-style evaluation on the synthetic benchmark: AP (spec §5) and local
//! occupancy IoU / F1.

pub mod ap;
pub mod occupancy;
