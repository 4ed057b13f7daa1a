//! Wrapper of `shaders/uav_energy.wgsl` (stage 3, one thread per env; specialised to the batch's
//! N like `poi_links`, [`super::poi_links::constants`]). CPU twin:
//! [`crate::env::uav_energy`].

use super::env::{Dims, ENV_BINDINGS};
use super::Shader;

pub static SHADER: Shader = Shader {
    stem: "uav_energy",
    source: concat!(
        include_str!("../../shaders/env_common.wgsl"),
        include_str!("../../shaders/env_bindings.wgsl"),
        include_str!("../../shaders/uav_energy.wgsl")
    ),
    bindings: ENV_BINDINGS,
};
pub const ENTRY: &str = "uav_energy";

/// Invocations of one dispatch.
pub fn threads(d: &Dims) -> u64 {
    d.envs as u64
}
