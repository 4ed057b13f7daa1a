//! Wrapper of `shaders/trpo_adv.wgsl`: TRPO's GAE(lambda), value targets, advantage
//! normalisation and the surrogate's gradient w.r.t. the means (and its log-std part) on the
//! device, recorded by [`crate::train::algo::trpo::device::FusedTrpo::rollout_adv`] after the rollout's
//! forward passes so that the iteration needs no readback of the rollout. CPU twins, same
//! names and layout: `train::algo::trpo::adv_host`.

use super::buffers::Transfers;
use super::kernel::BoundEntries;
use super::{Binding, GpuContext, GpuError, Shader};

super::kernel::uniform_struct! {
    /// The uniform of `trpo_adv` (`struct AdvParams` in the shader): a rollout of `slots`
    /// slots of `envs` envs of `n` agents each (`agents` = their product), the discount
    /// `gamma`, GAE's `lambda` and the policy's standard deviations `exp(log_std)` (Rust's
    /// `exp`, from the host).
    pub struct AdvParams {
        pub envs: u32,
        pub n: u32,
        pub slots: u32,
        pub agents: u32,
        pub gamma: f32,
        pub lambda: f32,
        pub sig0: f32,
        pub sig1: f32,
    }
}

pub static SHADER: Shader = Shader {
    stem: "trpo_adv",
    source: concat!(
        include_str!("../../shaders/reduce.wgsl"),
        include_str!("../../shaders/trpo_adv.wgsl")
    ),
    bindings: &[
        Binding::uniform("P"),
        Binding::read("v"),
        Binding::read("v_last"),
        Binding::read("mu"),
        Binding::read("inp"),
        Binding::read_write("out"),
        Binding::read_write("dmu"),
    ],
};

/// The scalars of `out` after its `2 agents` values (normalised advantages, returns): the
/// advantages' mean and standard deviation, the surrogate gradient's two log-std entries.
pub const MEAN: usize = 0;
pub const SD: usize = 1;
pub const DLS: usize = 2;
pub const SCALARS: usize = 4;

impl AdvParams {
    /// Values of `inp`: rewards `[A]`, done flags `[slots * envs]`, actions `[A, 2]`.
    pub fn inp_len(&self) -> usize {
        3 * self.agents as usize + (self.slots * self.envs) as usize
    }

    /// Values of `out`: normalised advantages `[A]`, returns `[A]`, [`SCALARS`], advantages
    /// `[A]`; the first [`AdvParams::read_len`] are what the host reads back.
    pub fn out_len(&self) -> usize {
        self.read_len() + self.agents as usize
    }

    /// The normalised advantages, the returns and the scalars.
    pub fn read_len(&self) -> usize {
        2 * self.agents as usize + SCALARS
    }
}

/// Every entry point, whether it is one workgroup's sum (else one thread per agent, or per
/// (env, agent) column for `adv_gae`).
pub const ENTRIES: &[(&str, bool)] = &[
    ("adv_gae", false),
    ("adv_stats", true),
    ("adv_norm", false),
    ("sur_mu", false),
    ("sur_ls", true),
];

/// The kernels bound to their uniform and the buffers `[v, v_last, mu, inp, out, dmu]`: the
/// value function on the rollout `[A]` and on the last observations `[envs * n]`, the
/// policy's means `[A, 2]`, `inp` and `out` as [`AdvParams`] lays them out, the actor's
/// output gradient `[A, 2]`.
pub struct AdvOp {
    pub p: AdvParams,
    ops: BoundEntries,
}

impl AdvOp {
    pub fn new(ctx: &GpuContext, p: AdvParams, bufs: [&wgpu::Buffer; 6]) -> Result<Self, GpuError> {
        let [v, v_last, mu, inp, out, dmu] = bufs;
        let a = p.agents as usize;
        let small = |b: &wgpu::Buffer, n: usize| b.size() < (n * 4) as u64;
        let bad = a == 0
            || a as u64 != u64::from(p.slots) * u64::from(p.envs) * u64::from(p.n)
            || small(v, a)
            || small(v_last, (p.envs * p.n) as usize)
            || small(mu, 2 * a)
            || small(dmu, 2 * a)
            || small(inp, p.inp_len())
            || small(out, p.out_len());
        if bad {
            return Err(GpuError::Invalid {
                what: "trpo_adv".into(),
                reason: format!(
                    "{a} agents for {} slots of {} envs of {}, or a buffer too small for them",
                    p.slots, p.envs, p.n
                ),
            });
        }
        let names: Vec<&str> = ENTRIES.iter().map(|e| e.0).collect();
        let size = std::mem::size_of::<AdvParams>() as u64;
        let ops = BoundEntries::new(ctx, &SHADER, &names, (size, &bufs), a as u64)?;
        Ok(Self { p, ops })
    }

    /// Writes the uniform (queued before the next submission).
    pub fn write(&self, ctx: &GpuContext, t: &mut Transfers) {
        self.ops.write(ctx, &self.p, t);
    }

    /// Records every entry point, in [`ENTRIES`]' order, into `pass`.
    pub fn record_all(
        &self,
        ctx: &GpuContext,
        pass: &mut wgpu::ComputePass<'_>,
    ) -> Result<(), GpuError> {
        (0..ENTRIES.len()).try_for_each(|i| self.dispatch(ctx, pass, i))
    }

    /// Records the dispatches of `entries` (of [`ENTRIES`]), in their order, into `pass`.
    pub fn record_entries(
        &self,
        ctx: &GpuContext,
        pass: &mut wgpu::ComputePass<'_>,
        entries: &[&str],
    ) -> Result<(), GpuError> {
        for e in entries {
            self.dispatch(ctx, pass, self.ops.position(e)?)?;
        }
        Ok(())
    }

    fn dispatch(
        &self,
        ctx: &GpuContext,
        pass: &mut wgpu::ComputePass<'_>,
        i: usize,
    ) -> Result<(), GpuError> {
        let threads = match ENTRIES[i] {
            (_, true) => super::trpo_cg::REDUCE_THREADS as u32,
            ("adv_gae", false) => self.p.envs * self.p.n,
            _ => self.p.agents,
        };
        self.ops.dispatch(ctx, pass, i, u64::from(threads))
    }
}
