//! Wrapper of `shaders/observe_env.wgsl`: observations on the device (docs/MODEL.md layout).
//! CPU twin: [`crate::env::observe_env`] (`observe_uav` = its loop over UAVs, `observe_poi` = its
//! loop over PoIs).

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
        Binding::read("ctrl"),
        Binding::read("uav_f"),
        Binding::read("uav_u"),
        Binding::read("poi_f"),
        Binding::read("poi_u"),
        Binding::read_write("self_feat"),
        Binding::read_write("nbr_feat"),
        Binding::read_write("nbr_mask"),
        Binding::read_write("poi_feat"),
        Binding::read_write("poi_mask"),
    ],
};
pub const ENTRY_UAV: &str = "observe_uav";
pub const ENTRY_POI: &str = "observe_poi";

/// Invocations of `observe_uav`.
pub fn threads_uav(d: &Dims) -> u64 {
    d.envs as u64 * d.n as u64
}
/// Invocations of `observe_poi`.
pub fn threads_poi(d: &Dims) -> u64 {
    d.envs as u64 * d.k as u64
}
