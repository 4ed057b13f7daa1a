//! Wrapper of `shaders/trpo_kl.wgsl`: the KL term's gradient w.r.t. the actor's mean, the glue
//! between the forward and backward passes of a fused TRPO Fisher-vector product
//! ([`crate::train::algo::trpo::device`]). CPU twin: `train::algo::trpo::kl_mu_grad`, which the CPU path uses too.

use super::buffers::{upload, Transfers};
use super::{Binding, GpuContext, GpuError, Kernel, Shader};
use std::sync::Arc;

pub static SHADER: Shader = Shader {
    stem: "trpo_kl",
    source: include_str!("../../shaders/trpo_kl.wgsl"),
    bindings: &[
        Binding::uniform("P"),
        Binding::read("mu"),
        Binding::read("mu_old"),
        Binding::read_write("d"),
    ],
};

super::kernel::uniform_struct! {
    /// The uniform of `trpo_kl` (`struct KlParams` in the shader).
    pub struct KlParams {
        pub agents: u32,
        pub pad: u32,
        pub v2_0: f32,
        pub v2_1: f32,
    }
}

/// `kl_mu_grad` bound to `[B, 2]` buffers of the new means, the old means and the output
/// gradient, with its own uniform (one per trial point recorded in the same submission: a
/// queued uniform write takes effect for the whole next submission).
pub struct KlGrad {
    pub agents: usize,
    params: wgpu::Buffer,
    kernel: Arc<Kernel>,
    bind: wgpu::BindGroup,
}

impl KlGrad {
    pub fn new(
        ctx: &GpuContext,
        agents: usize,
        (mu, mu_old, d): (&wgpu::Buffer, &wgpu::Buffer, &wgpu::Buffer),
    ) -> Result<Self, GpuError> {
        if agents == 0
            || [mu, mu_old, d]
                .iter()
                .any(|b| b.size() < (agents * 8) as u64)
        {
            return Err(GpuError::Invalid {
                what: "trpo_kl".into(),
                reason: format!("{agents} agents, or a buffer too small for them"),
            });
        }
        let params = super::buffers::uniform(
            ctx,
            "trpo_kl params",
            std::mem::size_of::<KlParams>() as u64,
        );
        let kernel = ctx.kernel(&SHADER, "kl_mu_grad")?;
        kernel.grid(ctx, agents as u64)?;
        let bind = kernel.bind_group(ctx, &[&params, mu, mu_old, d]);
        Ok(Self {
            agents,
            params,
            kernel,
            bind,
        })
    }

    /// Writes the new policy's variances `v2 = exp(2 ls)` (queued before the next submission).
    pub fn set(&self, ctx: &GpuContext, v2: [f32; 2], t: &mut Transfers) {
        let p = KlParams {
            agents: self.agents as u32,
            pad: 0,
            v2_0: v2[0],
            v2_1: v2[1],
        };
        upload(ctx, &self.params, 0, &[p], t);
    }

    /// Records the dispatch into `pass`.
    pub fn record(
        &self,
        ctx: &GpuContext,
        pass: &mut wgpu::ComputePass<'_>,
    ) -> Result<(), GpuError> {
        self.kernel
            .dispatch(ctx, pass, &self.bind, self.agents as u64)
    }
}
