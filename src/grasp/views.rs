//! views (to be written).
