//! objects (to be written).
