//! neighbors (to be written).
