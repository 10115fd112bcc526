//! workspace (to be written).
