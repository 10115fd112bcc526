//! voxel (to be written).
