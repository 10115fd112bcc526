//! Model outputs to grasp lists (to be written).
