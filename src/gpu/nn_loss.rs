//! Wrapper of `shaders/nn_loss.wgsl`: the elementwise glue between the networks of a Q-learning
//! update kept on the device ([`crate::gpu::nn_fused`]): the TD target, the MSE gradient and a
//! constant output gradient. CPU twins: `train::ddpg::{td_target, mse_grad, fill}`.

use super::buffers::{storage, upload, Transfers};
use super::{Binding, GpuContext, GpuError, Kernel, Shader};
use std::sync::Arc;

pub static SHADER: Shader = Shader {
    stem: "nn_loss",
    source: include_str!("../../shaders/nn_loss.wgsl"),
    bindings: &[
        Binding::uniform("P"),
        Binding::read("q"),
        Binding::read("q3"),
        Binding::read("r"),
        Binding::read("disc"),
        Binding::read("done"),
        Binding::read_write("out"),
        Binding::read("ent"),
    ],
};

super::kernel::uniform_struct! {
    /// The uniform of `nn_loss` (`struct LossParams` in the shader).
    pub struct LossParams {
        pub agents: u32,
        pub per_slot: u32,
        pub twin: u32,
        pub value: f32,
    }
}

impl LossParams {
    /// The uniform of a per-agent entry that reads no slots (`mse_grad`, `fill`).
    fn flat(agents: usize, value: f32) -> Self {
        Self {
            agents: agents as u32,
            per_slot: 1,
            twin: 0,
            value,
        }
    }
}

/// One entry point of the shader bound to its buffers, ready to record.
pub struct LossOp {
    pub agents: usize,
    kernel: Arc<Kernel>,
    /// Kept with the bind group that refers to them.
    _params: wgpu::Buffer,
    _dummy: wgpu::Buffer,
    bind: wgpu::BindGroup,
}

impl LossOp {
    /// `entry` over `agents` threads with the reads `[q, q3, r, disc, done, ent]` (`None`: unused by
    /// the entry, bound to a dummy) and the output `out`.
    fn new(
        ctx: &GpuContext,
        entry: &str,
        p: LossParams,
        reads: [Option<&wgpu::Buffer>; 6],
        out: &wgpu::Buffer,
        t: &mut Transfers,
    ) -> Result<Self, GpuError> {
        let agents = p.agents as usize;
        if agents == 0 || out.size() < (agents * 4) as u64 {
            return Err(GpuError::Invalid {
                what: format!("nn_loss::{entry}"),
                reason: format!("{agents} agents, output of {} bytes", out.size()),
            });
        }
        let params = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("nn_loss params"),
            size: std::mem::size_of::<LossParams>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        upload(ctx, &params, 0, &[p], t);
        let dummy = storage(ctx, "nn_loss dummy", 4);
        let kernel = ctx.kernel(&SHADER, entry)?;
        kernel.grid(ctx, agents as u64)?;
        let r = reads.map(|b| b.unwrap_or(&dummy));
        let bind = kernel.bind_group(ctx, &[&params, r[0], r[1], r[2], r[3], r[4], out, r[5]]);
        Ok(Self {
            agents,
            kernel,
            _params: params,
            _dummy: dummy,
            bind,
        })
    }

    /// `y = r + disc[s] (1 - done[s]) q2` (`q3`: `min(q2, q3)`; `ent` too: `min(q2, q3) - ent`,
    /// SAC's), `per_slot` agents per slot.
    #[allow(clippy::too_many_arguments)]
    pub fn td_target(
        ctx: &GpuContext,
        q2: &wgpu::Buffer,
        q3: Option<&wgpu::Buffer>,
        r: &wgpu::Buffer,
        disc: &wgpu::Buffer,
        done: &wgpu::Buffer,
        (y, ent): (&wgpu::Buffer, Option<&wgpu::Buffer>),
        (agents, per_slot): (usize, usize),
        t: &mut Transfers,
    ) -> Result<Self, GpuError> {
        if ent.is_some() && q3.is_none() {
            return Err(GpuError::Invalid {
                what: "nn_loss::td_target".into(),
                reason: "the entropy term comes with twin critics (SAC)".into(),
            });
        }
        let p = LossParams {
            agents: agents as u32,
            per_slot: per_slot.max(1) as u32,
            twin: u32::from(q3.is_some()) + u32::from(ent.is_some()),
            value: 0.0,
        };
        let reads = [Some(q2), q3, Some(r), Some(disc), Some(done), ent];
        Self::new(ctx, "td_target", p, reads, y, t)
    }

    /// `g = 2 (q - y) / agents`.
    pub fn mse_grad(
        ctx: &GpuContext,
        q: &wgpu::Buffer,
        y: &wgpu::Buffer,
        g: &wgpu::Buffer,
        agents: usize,
        t: &mut Transfers,
    ) -> Result<Self, GpuError> {
        let reads = [Some(q), None, Some(y), None, None, None];
        Self::new(ctx, "mse_grad", LossParams::flat(agents, 0.0), reads, g, t)
    }

    /// `g = value` over `agents` entries.
    pub fn fill(
        ctx: &GpuContext,
        g: &wgpu::Buffer,
        agents: usize,
        value: f32,
        t: &mut Transfers,
    ) -> Result<Self, GpuError> {
        Self::new(
            ctx,
            "fill",
            LossParams::flat(agents, value),
            [None; 6],
            g,
            t,
        )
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
