//! Wrapper of `shaders/poi_links.wgsl` (stage 2, one thread per PoI). CPU twin:
//! [`crate::env::poi_links`].

use super::env::{Dims, ENV_BINDINGS};
use super::Shader;

pub static SHADER: Shader = Shader {
    stem: "poi_links",
    source: concat!(
        include_str!("../../shaders/env_common.wgsl"),
        include_str!("../../shaders/env_bindings.wgsl"),
        include_str!("../../shaders/poi_links.wgsl")
    ),
    bindings: ENV_BINDINGS,
};
pub const ENTRY: &str = "poi_links";

/// Invocations of one dispatch.
pub fn threads(d: &Dims) -> u64 {
    d.envs as u64 * d.k as u64
}
