//! The synthetic GraspNet-like benchmark (to be written).
