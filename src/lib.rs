//! acp-gpu: multi-UAV area coverage (the T-MARL paper) as batched environments with an exact CPU
//! reference path, baselines, and (in later modules) WGSL kernels and training.

// The CPU twins mirror the WGSL kernels' index loops and argument lists on purpose (read them side
// by side), so these two lints would push them away from the shaders.
#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

pub mod api;
pub mod bench;
pub mod bounded;
pub mod budget;
pub mod config;
pub mod console;
pub mod env;
pub mod eval;
pub mod gpu;
pub mod nn;
pub mod policy;
pub mod report;
pub mod sha256;
pub mod signal;
pub mod sweep;
pub mod train;
pub mod view;
