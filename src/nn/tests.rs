//! Tests of the network module: finite-difference gradients (f64), invariances, Adam, checkpoints.
