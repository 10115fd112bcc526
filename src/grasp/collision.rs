//! collision (to be written).
