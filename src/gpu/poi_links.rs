//! Wrapper of `shaders/poi_links.wgsl` (stage 2, one thread per `PPT` PoIs of an env). CPU twin:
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

/// PoIs per thread (`PPT` of `shaders/poi_links.wgsl`, read from it at compile time).
pub const PPT: usize = super::kernel::wgsl_u32(include_str!("../../shaders/poi_links.wgsl"), "PPT");

/// Invocations of one dispatch: one per `PPT` consecutive PoIs of an env.
pub fn threads(d: &Dims) -> u64 {
    d.envs as u64 * d.k.div_ceil(PPT) as u64
}

/// Specialisation of the N-sized kernels (this one, `uav_energy`, `observe_env`): the
/// per-thread link arrays sized to the batch's N (zero-initialising and indexing 64-entry arrays
/// per PoI cost 4x the maths on lavapipe).
pub fn constants(d: &Dims) -> [(&'static str, u32); 1] {
    [("MAXN", d.n.max(1) as u32)]
}

/// This kernel's specialisation: [`constants`] and whether it writes every link's delay
/// (`GpuEnv::with_options`' `debug_links`).
pub fn link_constants(d: &Dims, debug_links: bool) -> [(&'static str, u32); 2] {
    let [maxn] = constants(d);
    [maxn, ("DEBUG_LINKS", u32::from(debug_links))]
}
