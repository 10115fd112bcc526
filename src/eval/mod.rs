//! GraspNet-style AP and occupancy IoU / F1 on the synthetic benchmark (to be written).
