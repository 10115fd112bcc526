//! Training: losses, loop, checkpoints (to be written).
