//! Wrapper of `shaders/move_uavs.wgsl` (stage 1, one thread per UAV). CPU twin:
//! [`crate::env::move_uavs`].

use super::env::{Dims, ENV_BINDINGS};
use super::Shader;

pub static SHADER: Shader = Shader {
    stem: "move_uavs",
    source: concat!(
        include_str!("../../shaders/env_common.wgsl"),
        include_str!("../../shaders/env_bindings.wgsl"),
        include_str!("../../shaders/move_uavs.wgsl")
    ),
    bindings: ENV_BINDINGS,
};
pub const ENTRY: &str = "move_uavs";

/// Invocations of one dispatch.
pub fn threads(d: &Dims) -> u64 {
    d.envs as u64 * d.n as u64
}
