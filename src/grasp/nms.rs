//! nms (to be written).
