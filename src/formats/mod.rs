//! Point-cloud and grasp file formats: NPY, PLY, PCD (to be written).
