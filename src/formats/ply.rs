//! ply (to be written).
