//! Wrapper of `shaders/ppo_loss.wgsl`: the per-agent glue of a fused PPO minibatch step
//! ([`crate::train::algo::ppo::device`]): the clipped surrogate's gradient w.r.t. the actor's mean and its
//! stats, and the (clipped) value loss's gradient. CPU twins:
//! `train::algo::ppo::{surrogate_grads, value_grads}`, which the CPU path uses too.

use super::buffers::{storage, upload, Transfers};
use super::{Binding, GpuContext, GpuError, Kernel, Shader};
use std::sync::Arc;

pub static SHADER: Shader = Shader {
    stem: "ppo_loss",
    source: include_str!("../../shaders/ppo_loss.wgsl"),
    bindings: &[
        Binding::uniform("P"),
        Binding::read("x"),
        Binding::read("act"),
        Binding::read("y"),
        Binding::read("z"),
        Binding::read_write("grad"),
        Binding::read_write("stats"),
    ],
};

/// Stats per agent of the `surrogate` entry: loss, approx KL, clipped, `d_ls / B` (2).
pub const SURROGATE_STATS: usize = 5;

super::kernel::uniform_struct! {
    /// The uniform of `ppo_loss` (`struct PpoParams` in the shader), shared by both entries.
    pub struct PpoParams {
        pub agents: u32,
        pub pad: u32,
        pub clip: f32,
        pub value_clip: f32,
        pub ls0: f32,
        pub ls1: f32,
        pub pad1: f32,
        pub pad2: f32,
    }
}

impl PpoParams {
    /// The uniform of one minibatch step of `agents` agents at the policy's log-std `ls`.
    pub fn new(agents: usize, clip: f32, value_clip: f32, ls: [f32; 2]) -> Self {
        Self {
            agents: agents as u32,
            pad: 0,
            clip,
            value_clip,
            ls0: ls[0],
            ls1: ls[1],
            pad1: 0.0,
            pad2: 0.0,
        }
    }
}

/// The surrogate's buffers: the actor's means `mu` `[B, 2]`, the rollout's actions `[B, 2]`,
/// `logp_old` and the normalised advantages `[B]`; it writes `d_mu` `[B, 2]` (the actor's
/// output gradient) and the stats `[B, 5]`.
pub struct SurrogateBufs<'a> {
    pub mu: &'a wgpu::Buffer,
    pub act: &'a wgpu::Buffer,
    pub logp_old: &'a wgpu::Buffer,
    pub adv: &'a wgpu::Buffer,
    pub d_mu: &'a wgpu::Buffer,
    pub stats: &'a wgpu::Buffer,
}

/// The value loss's buffers: predictions, targets and clip centres `[B]`; it writes `dL/dv`
/// (the value network's output gradient) and `e^2` `[B]`.
pub struct ValueBufs<'a> {
    pub v: &'a wgpu::Buffer,
    pub target: &'a wgpu::Buffer,
    pub centre: &'a wgpu::Buffer,
    pub d_v: &'a wgpu::Buffer,
    pub sq: &'a wgpu::Buffer,
}

/// Both entries bound to one minibatch size's buffers, with their shared uniform.
pub struct PpoLoss {
    pub agents: usize,
    params: wgpu::Buffer,
    k_sur: Arc<Kernel>,
    k_val: Arc<Kernel>,
    /// Kept with the value entry's bind group (its unused `act` slot).
    _dummy: wgpu::Buffer,
    sur: wgpu::BindGroup,
    val: wgpu::BindGroup,
}

impl PpoLoss {
    pub fn new(
        ctx: &GpuContext,
        agents: usize,
        s: SurrogateBufs<'_>,
        v: ValueBufs<'_>,
    ) -> Result<Self, GpuError> {
        let small = |b: &wgpu::Buffer, per: usize| b.size() < (agents * per * 4) as u64;
        if agents == 0
            || [
                (s.mu, 2),
                (s.act, 2),
                (s.logp_old, 1),
                (s.adv, 1),
                (s.d_mu, 2),
                (s.stats, SURROGATE_STATS),
                (v.v, 1),
                (v.target, 1),
                (v.centre, 1),
                (v.d_v, 1),
                (v.sq, 1),
            ]
            .into_iter()
            .any(|(b, per)| small(b, per))
        {
            return Err(GpuError::Invalid {
                what: "ppo_loss".into(),
                reason: format!("{agents} agents, or a buffer too small for them"),
            });
        }
        let params = super::buffers::uniform(
            ctx,
            "ppo_loss params",
            std::mem::size_of::<PpoParams>() as u64,
        );
        let dummy = storage(ctx, "ppo_loss dummy", 4);
        let k_sur = ctx.kernel(&SHADER, "surrogate")?;
        let k_val = ctx.kernel(&SHADER, "value_grad")?;
        k_sur.grid(ctx, agents as u64)?;
        let sur = k_sur.bind_group(
            ctx,
            &[&params, s.mu, s.act, s.logp_old, s.adv, s.d_mu, s.stats],
        );
        let val = k_val.bind_group(
            ctx,
            &[&params, v.v, &dummy, v.target, v.centre, v.d_v, v.sq],
        );
        Ok(Self {
            agents,
            params,
            k_sur,
            k_val,
            _dummy: dummy,
            sur,
            val,
        })
    }

    /// Writes the uniform of the next step (queued before the next submission).
    pub fn set(&self, ctx: &GpuContext, p: PpoParams, t: &mut Transfers) -> Result<(), GpuError> {
        if p.agents as usize != self.agents {
            return Err(GpuError::Invalid {
                what: "ppo_loss".into(),
                reason: format!("{} agents for buffers of {}", p.agents, self.agents),
            });
        }
        upload(ctx, &self.params, 0, &[p], t);
        Ok(())
    }

    /// Records the surrogate's dispatch into `pass`.
    pub fn record_surrogate(
        &self,
        ctx: &GpuContext,
        pass: &mut wgpu::ComputePass<'_>,
    ) -> Result<(), GpuError> {
        self.k_sur
            .dispatch(ctx, pass, &self.sur, self.agents as u64)
    }

    /// Records the value loss's dispatch into `pass`.
    pub fn record_value(
        &self,
        ctx: &GpuContext,
        pass: &mut wgpu::ComputePass<'_>,
    ) -> Result<(), GpuError> {
        self.k_val
            .dispatch(ctx, pass, &self.val, self.agents as u64)
    }
}
