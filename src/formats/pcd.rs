//! pcd (to be written).
