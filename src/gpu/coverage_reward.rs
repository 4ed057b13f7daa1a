//! Wrapper of `shaders/coverage_reward.wgsl` (stage 4, one thread per env). CPU twin:
//! [`crate::env::coverage_reward`].

use super::env::{Dims, ENV_BINDINGS};
use super::Shader;

pub static SHADER: Shader = Shader {
    stem: "coverage_reward",
    source: concat!(
        include_str!("../../shaders/env_common.wgsl"),
        include_str!("../../shaders/env_bindings.wgsl"),
        include_str!("../../shaders/coverage_reward.wgsl")
    ),
    bindings: ENV_BINDINGS,
};
pub const ENTRY: &str = "coverage_reward";

/// Invocations of one dispatch.
pub fn threads(d: &Dims) -> u64 {
    d.envs as u64
}
