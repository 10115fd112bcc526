//! Dynamic batching (to be written).
