//! gripper (to be written).
