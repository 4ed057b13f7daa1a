//! acp-gpu: multi-UAV area coverage (the T-MARL paper) as batched environments with an exact CPU
//! reference path, baselines, and (in later modules) WGSL kernels and training.

pub mod config;
pub mod env;
pub mod nn;
