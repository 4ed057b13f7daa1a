//! The GPU path: a [`GpuContext`] made once, a cached kernel wrapper ([`kernel`]), one wrapper
//! file per shader in `shaders/` (same stem), [`GpuEnv`], the batched environment kept on the
//! device, and the networks composed of the `nn_*` kernels ([`nn_net::GpuNet`], and
//! [`GpuPasses`], the learner's passes over it). The CPU path in [`crate::env`] and
//! [`crate::nn`] is the oracle every shader is tested against. This module uses only `config`,
//! `env` and `nn`: the trainer's rollout (`crate::train::gpu_rollout`) and the episode loop
//! (`crate::eval`) are built on it, not in it.

pub mod bench;
pub mod buffers;
pub mod context;
pub mod coverage_reward;
pub mod env;
pub mod kernel;
pub mod move_uavs;
pub mod nn_adam;
pub mod nn_attention;
pub mod nn_concat;
pub mod nn_linear;
pub mod nn_loss;
pub mod nn_net;
pub mod nn_passes;
pub mod observe_env;
pub mod poi_links;
pub mod ppo_loss;
pub mod random_actions;
pub mod rollout_actions;
pub mod trpo_adv;
pub mod trpo_cg;
pub mod trpo_kl;
pub mod uav_energy;

pub use bench::{bench_env_gpu, GpuEnvBench};
pub use buffers::Transfers;
pub use context::{list_adapters, AdapterPref, AdapterReport, GpuContext};
pub use env::{Dims, GpuEnv, Part, Stage};
pub use kernel::{Access, Binding, Kernel, Shader};
pub use nn_passes::GpuPasses;

/// Every shader of the crate (the naga test validates each one).
pub fn all_shaders() -> [&'static Shader<'static>; 16] {
    [
        &move_uavs::SHADER,
        &poi_links::SHADER,
        &uav_energy::SHADER,
        &coverage_reward::SHADER,
        &random_actions::SHADER,
        &observe_env::SHADER,
        &nn_linear::SHADER,
        &nn_attention::SHADER,
        &nn_concat::SHADER,
        &rollout_actions::SHADER,
        &nn_loss::SHADER,
        &nn_adam::SHADER,
        &ppo_loss::SHADER,
        &trpo_kl::SHADER,
        &trpo_cg::SHADER,
        &trpo_adv::SHADER,
    ]
}

/// Errors of the GPU path; each names what failed and, for limits, the limit and what fits.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error("no GPU adapter: {reason}")]
    NoAdapter { reason: String },
    #[error("no hardware GPU adapter (only software ones, which `auto` does not take): {reason}")]
    NoHardwareAdapter { reason: String },
    #[error("cannot open a device on `{adapter}`: {reason}")]
    Device { adapter: String, reason: String },
    #[error("{what} exceeds the adapter limit `{limit}` = {max}; {fits}")]
    Limit {
        what: String,
        limit: &'static str,
        max: u64,
        fits: String,
    },
    #[error("shader `{shader}`: {reason}")]
    Shader { shader: String, reason: String },
    #[error("{what}: {reason}")]
    Invalid { what: String, reason: String },
    #[error("wgpu: {0}")]
    Wgpu(String),
}
