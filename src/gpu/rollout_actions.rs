//! Wrapper of `shaders/rollout_actions.wgsl`: a rollout's exploring actions on the device,
//! `actions = mean + noise` (clamped to [-1, 1] for DDPG/TD3) in place of the noise the rollout
//! copied into the env's action buffer. CPU twin: [`crate::train::agent::rollout_actions`],
//! which `Learner::explore` uses, so both backends compute the same two operations.

use super::buffers::{upload, Transfers};
use super::{Binding, GpuContext, GpuError, Kernel, Shader};
use std::sync::Arc;

pub static SHADER: Shader = Shader {
    stem: "rollout_actions",
    source: include_str!("../../shaders/rollout_actions.wgsl"),
    bindings: &[
        Binding::uniform("R"),
        Binding::read("mean"),
        Binding::read_write("actions"),
    ],
};
pub const ENTRY: &str = "rollout_actions";

/// The kernel bound to one mean buffer and one action buffer of `count` components.
pub struct RolloutActions {
    pub count: usize,
    /// Kept with the bind group that refers to it.
    _params: wgpu::Buffer,
    kernel: Arc<Kernel>,
    bind: wgpu::BindGroup,
}

impl RolloutActions {
    /// `mean` and `actions` hold at least `count` f32; `clamp`: clip to [-1, 1] (DDPG, TD3).
    pub fn new(
        ctx: &GpuContext,
        mean: &wgpu::Buffer,
        actions: &wgpu::Buffer,
        count: usize,
        clamp: bool,
        t: &mut Transfers,
    ) -> Result<Self, GpuError> {
        let need = (count * 4) as u64;
        if count == 0 || mean.size() < need || actions.size() < need {
            return Err(GpuError::Invalid {
                what: "rollout_actions".into(),
                reason: format!(
                    "{count} components, buffers of {} and {} bytes",
                    mean.size(),
                    actions.size()
                ),
            });
        }
        let params = super::buffers::uniform(ctx, "rollout_actions params", 16);
        upload(ctx, &params, 0, &[count as u32, u32::from(clamp), 0, 0], t);
        let kernel = ctx.kernel(&SHADER, ENTRY)?;
        kernel.grid(ctx, count as u64)?;
        let bind = kernel.bind_group(ctx, &[&params, mean, actions]);
        Ok(Self {
            count,
            _params: params,
            kernel,
            bind,
        })
    }

    /// Records the dispatch into `pass`.
    pub fn record(
        &self,
        ctx: &GpuContext,
        pass: &mut wgpu::ComputePass<'_>,
    ) -> Result<(), GpuError> {
        self.kernel
            .dispatch(ctx, pass, &self.bind, self.count as u64)
    }
}
