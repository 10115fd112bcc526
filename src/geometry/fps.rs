//! fps (to be written).
