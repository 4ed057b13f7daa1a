//! Wrapper of `shaders/random_actions.wgsl`: the `random` policy on the device (one thread per
//! action component), and its CPU twin [`random_action`], bit-exact (integer hash; the float is
//! 24 random bits scaled by a power of two).

use super::env::{Dims, ENV_BINDINGS};
use super::Shader;

pub static SHADER: Shader = Shader {
    stem: "random_actions",
    source: concat!(
        include_str!("../../shaders/env_common.wgsl"),
        include_str!("../../shaders/env_bindings.wgsl"),
        include_str!("../../shaders/random_actions.wgsl")
    ),
    bindings: ENV_BINDINGS,
};
pub const ENTRY: &str = "random_actions";

/// Invocations of one dispatch.
pub fn threads(d: &Dims) -> u64 {
    d.envs as u64 * d.n as u64 * 2
}

fn pcg(v: u32) -> u32 {
    let s = v.wrapping_mul(747_796_405).wrapping_add(2_891_336_453);
    let w = ((s >> ((s >> 28) + 4)) ^ s).wrapping_mul(277_803_737);
    (w >> 22) ^ w
}

/// Action component `idx` (of `[E, N, 2]`) drawn when `t` slots have been played.
pub fn random_action(seed: u64, t: u32, idx: u32) -> f32 {
    let (lo, hi) = (seed as u32, (seed >> 32) as u32);
    let h = pcg(idx ^ pcg(lo ^ pcg(t ^ pcg(hi))));
    (h >> 8) as f32 * (2.0 / 16_777_216.0) - 1.0
}
