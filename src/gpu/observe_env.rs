//! Wrapper of `shaders/observe_env.wgsl`: observations on the device (docs/MODEL.md layout).
//! CPU twin: [`crate::env::observe_env`] (`observe_uav` = its loop over UAVs, `observe_poi` = its
//! loop over PoIs). Dispatched per *tile* of envs ([`ObsTile`]): each observation buffer is one
//! buffer, bound per tile as a window that fits the adapter's storage-binding limit, so batches
//! whose observations exceed it (65 536 envs on lavapipe's 128 MiB) still observe.

use super::env::Dims;
use super::{Binding, Shader};

pub static SHADER: Shader = Shader {
    stem: "observe_env",
    source: concat!(
        include_str!("../../shaders/env_common.wgsl"),
        include_str!("../../shaders/observe_env.wgsl")
    ),
    bindings: &[
        Binding::uniform("P"),
        Binding::read_write("ctrl"),
        Binding::read("uav_f"),
        Binding::read("uav_u"),
        Binding::read("poi_f"),
        Binding::read("poi_u"),
        Binding::read_write("self_feat"),
        Binding::read_write("nbr_feat"),
        Binding::read_write("nbr_mask"),
        Binding::read_write("poi_feat"),
        Binding::read_write("poi_mask"),
        Binding::read("uav_live"),
        Binding::uniform("T"),
    ],
};

super::kernel::uniform_struct! {
    /// The tile uniform of `observe_env` (`struct ObsTile` in the shader): envs
    /// `env0 .. env0 + envs` of the batch, written at tile-local indices of the bound windows;
    /// `t_env = 1`: each env's own slot index (`ctrl[CTRL_T_ENV + e]`, a replay batch), else
    /// the batch's `ctrl[CTRL_T]`.
    pub struct ObsTile {
        pub env0: u32,
        pub envs: u32,
        pub t_env: u32,
        pub pad1: u32,
    }
}
pub const ENTRY_UAV: &str = "observe_uav";
pub const ENTRY_POI: &str = "observe_poi";

/// Invocations of `observe_uav` for a tile of `envs` envs: one per env.
pub fn threads_uav(envs: usize) -> u64 {
    envs as u64
}
/// Invocations of `observe_poi` for a tile of `envs` envs: one per word of 32 consecutive PoIs
/// of an env (the shader's `OPT`: each thread stores one word of every UAV's bit-packed mask).
pub fn threads_poi(envs: usize, d: &Dims) -> u64 {
    envs as u64 * super::buffers::mask_words(d.k) as u64
}

/// Envs per tile: the most whose window of every observation array (`per_env` bytes each) fits
/// `limit` bytes, a multiple of 64 so every window offset is a multiple of 256 bytes (the
/// largest `min_storage_buffer_offset_alignment` wgpu allows); `None` if not even 64 fit.
pub fn tile_envs(envs: usize, per_env: &[u64], limit: u64) -> Option<usize> {
    let most = per_env
        .iter()
        .map(|&b| limit / b.max(1))
        .min()
        .unwrap_or(u64::MAX);
    if most >= envs as u64 {
        return Some(envs);
    }
    let t = most / 64 * 64;
    (t > 0).then_some(t as usize)
}
