//! Wrapper of `shaders/trpo_cg.wgsl`: the kernels of TRPO's conjugate gradient on the device
//! ([`crate::train::algo::trpo::device::FusedTrpo::surrogate_cg`] records the whole loop, with the
//! Fisher-vector products' network passes, in one submission). CPU twins, same names and
//! layout: `train::algo::trpo::cg_host`.

use super::buffers::Transfers;
use super::kernel::BoundEntries;
use super::{Binding, GpuContext, GpuError, Shader};

pub static SHADER: Shader = Shader {
    stem: "trpo_cg",
    source: concat!(
        include_str!("../../shaders/reduce.wgsl"),
        include_str!("../../shaders/trpo_cg.wgsl")
    ),
    bindings: &[
        Binding::uniform("P"),
        Binding::read_write("vecs"),
        Binding::read_write("sc"),
        Binding::read("mu"),
        Binding::read("mu_old"),
        Binding::read_write("dmu"),
    ],
};

super::kernel::uniform_struct! {
    /// The uniform of `trpo_cg` (`struct CgParams` in the shader): `n` parameters, `log_std` at
    /// `ls`, `agents` in the subsample, trial point `k` (0: `+ h v`, 1: `- h v`), the product's
    /// vector in slot `v`, `gated` 1 where the active flag gates (the loop) and 0 for `F x`,
    /// the KL bound `max_kl` and `cands` line-search candidates.
    pub struct CgParams {
        pub n: u32,
        pub ls: u32,
        pub agents: u32,
        pub k: u32,
        pub v: u32,
        pub gated: u32,
        pub damping: f32,
        pub max_kl: f32,
        pub cands: u32,
        pub pad0: u32,
        pub pad1: u32,
        pub pad2: u32,
    }
}

/// The slots of `vecs` (`[SLOTS + cands, n]`): the solution first, so reading `n` values from
/// offset 0 reads it.
pub const X: usize = 0;
pub const R: usize = 1;
pub const D: usize = 2;
pub const FV: usize = 3;
pub const THETA: usize = 4;
/// The two trial points `theta + h v`, `theta - h v`, then their two KL gradients.
pub const PTS: usize = 5;
pub const GRADS: usize = 7;
/// The line search's candidates, from this slot on.
pub const CANDS: usize = 9;
pub const SLOTS: usize = 9;

/// The scalars of `sc`.
pub const RR: usize = 0;
pub const ACTIVE: usize = 1;
pub const H: usize = 2;
pub const ALPHA: usize = 3;
pub const BETA: usize = 4;
pub const SHS: usize = 5;
pub const SCALE: usize = 6;
pub const SCALARS: usize = 7;

/// Threads of a reduction entry point: one workgroup (`RW` in the shader).
pub const REDUCE_THREADS: usize = 64;

/// Every entry point, with what its threads cover.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Threads {
    /// One workgroup (a fixed-order sum).
    Reduce,
    /// One per parameter.
    Params,
    /// One per agent.
    Agents,
    /// One per parameter of every candidate.
    Cands,
}

pub const ENTRIES: &[(&str, Threads)] = &[
    ("cg_init", Threads::Reduce),
    ("cg_norm", Threads::Reduce),
    ("cg_points", Threads::Params),
    ("cg_kl_mu", Threads::Agents),
    ("cg_kl_ls", Threads::Reduce),
    ("cg_fv", Threads::Params),
    ("cg_alpha", Threads::Reduce),
    ("cg_step", Threads::Params),
    ("cg_beta", Threads::Reduce),
    ("cg_dir", Threads::Params),
    ("cg_shs", Threads::Reduce),
    ("cg_cands", Threads::Cands),
];

/// The kernels bound to one role's uniform (`p`) and the buffers `(vecs, sc, mu, mu_old,
/// dmu)`: `vecs` `[SLOTS + cands, n]`, `sc` `[SCALARS]`, the actor's output means `[agents, 2]`, the
/// means at `theta` and the actor's output gradient. Each role has its own uniform (a queued
/// uniform write takes effect for the whole next submission).
pub struct CgOp {
    pub p: CgParams,
    ops: BoundEntries,
}

impl CgOp {
    pub fn new(
        ctx: &GpuContext,
        p: CgParams,
        (vecs, sc, mu, mu_old, dmu): (
            &wgpu::Buffer,
            &wgpu::Buffer,
            &wgpu::Buffer,
            &wgpu::Buffer,
            &wgpu::Buffer,
        ),
    ) -> Result<Self, GpuError> {
        let (n, agents) = (p.n as usize, p.agents as usize);
        let small = vecs.size() < ((SLOTS + p.cands as usize) * n * 4) as u64
            || sc.size() < (SCALARS * 4) as u64
            || [mu, mu_old, dmu]
                .iter()
                .any(|b| b.size() < (agents * 8) as u64);
        if n == 0
            || agents == 0
            || p.ls as usize + 2 > n
            || p.k > 1
            || p.v as usize >= SLOTS
            || small
        {
            return Err(GpuError::Invalid {
                what: "trpo_cg".into(),
                reason: format!(
                    "{n} parameters (log_std at {}), {agents} agents, point {}, slot {}, or a \
                     buffer too small for them",
                    p.ls, p.k, p.v
                ),
            });
        }
        let names: Vec<&str> = ENTRIES.iter().map(|e| e.0).collect();
        let bufs = [vecs, sc, mu, mu_old, dmu];
        let size = std::mem::size_of::<CgParams>() as u64;
        let threads = (n * (p.cands as usize).max(1)).max(agents) as u64;
        let ops = BoundEntries::new(ctx, &SHADER, &names, (size, &bufs), threads)?;
        Ok(Self { p, ops })
    }

    /// Writes the uniform (queued before the next submission).
    pub fn write(&self, ctx: &GpuContext, t: &mut Transfers) {
        self.ops.write(ctx, &self.p, t);
    }

    /// Records the dispatch of entry point `entry` (one of [`ENTRIES`]) into `pass`.
    pub fn record(
        &self,
        ctx: &GpuContext,
        pass: &mut wgpu::ComputePass<'_>,
        entry: &str,
    ) -> Result<(), GpuError> {
        let i = self.ops.position(entry)?;
        let threads = match ENTRIES[i].1 {
            Threads::Reduce => REDUCE_THREADS,
            Threads::Params => self.p.n as usize,
            Threads::Agents => self.p.agents as usize,
            Threads::Cands => (self.p.n * self.p.cands) as usize,
        };
        self.ops.dispatch(ctx, pass, i, threads as u64)
    }
}
