//! Wrapper of `shaders/nn_loss.wgsl`: the elementwise glue between the networks of a Q-learning
//! update kept on the device ([`crate::train::algo::common::fused_q`]): the TD target, the MSE gradient, a
//! constant output gradient, TD3+BC's scaled `dL/dQ` and BC term and the pre-tanh penalty's
//! gradient. CPU twins: `train::algo::common::offpolicy::{td_target, mse_grad, fill, td3bc_scale, bc_grad,
//! pretanh_grad}`.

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
        Binding::read_write("aux"),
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
    /// Invocations of the dispatch.
    threads: usize,
    kernel: Arc<Kernel>,
    /// Kept with the bind group that refers to them.
    _params: wgpu::Buffer,
    _dummy: wgpu::Buffer,
    _aux_dummy: wgpu::Buffer,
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
        Self::with(ctx, entry, p, reads, (out, None), (agents, agents), t)
    }

    /// [`LossOp::new`] with the second output `aux` and `threads` invocations writing `width`
    /// entries of each output.
    fn with(
        ctx: &GpuContext,
        entry: &str,
        p: LossParams,
        reads: [Option<&wgpu::Buffer>; 6],
        (out, aux): (&wgpu::Buffer, Option<&wgpu::Buffer>),
        (threads, width): (usize, usize),
        t: &mut Transfers,
    ) -> Result<Self, GpuError> {
        let agents = p.agents as usize;
        let small = |b: Option<&wgpu::Buffer>| b.is_some_and(|b| b.size() < (width * 4) as u64);
        if agents == 0 || small(Some(out)) || small(aux) {
            return Err(GpuError::Invalid {
                what: format!("nn_loss::{entry}"),
                reason: format!(
                    "{agents} agents ({width} entries), output of {} bytes, aux of {:?}",
                    out.size(),
                    aux.map(|b| b.size())
                ),
            });
        }
        let params = super::buffers::uniform(
            ctx,
            "nn_loss params",
            std::mem::size_of::<LossParams>() as u64,
        );
        upload(ctx, &params, 0, &[p], t);
        let dummy = storage(ctx, "nn_loss dummy", 4);
        let aux_dummy = storage(ctx, "nn_loss aux dummy", 4);
        let kernel = ctx.kernel(&SHADER, entry)?;
        kernel.grid(ctx, threads as u64)?;
        let r = reads.map(|b| b.unwrap_or(&dummy));
        let aux = aux.unwrap_or(&aux_dummy);
        let bind = kernel.bind_group(
            ctx,
            &[&params, r[0], r[1], r[2], r[3], r[4], out, r[5], aux],
        );
        Ok(Self {
            agents,
            threads,
            kernel,
            _params: params,
            _dummy: dummy,
            _aux_dummy: aux_dummy,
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

    /// TD3+BC's `dL/dQ`: `g = -lambda / agents`, `lambda = alpha / max(mean |q|, 1e-6)` over
    /// the `agents` entries of `q` (one workgroup; the mean in index order).
    pub fn td3bc_scale(
        ctx: &GpuContext,
        q: &wgpu::Buffer,
        g: &wgpu::Buffer,
        agents: usize,
        alpha: f32,
        t: &mut Transfers,
    ) -> Result<Self, GpuError> {
        let reads = [Some(q), None, None, None, None, None];
        let p = LossParams::flat(agents, alpha);
        // One workgroup of the shader's 64 threads.
        Self::with(ctx, "td3bc_scale", p, reads, (g, None), (1, agents), t)
    }

    /// TD3+BC's BC term over `agents` agents of `width` actions each: `g += 2 (mu - a) /
    /// agents`, `sq = (mu - a)^2`.
    #[allow(clippy::too_many_arguments)]
    pub fn bc_grad(
        ctx: &GpuContext,
        mu: &wgpu::Buffer,
        a: &wgpu::Buffer,
        g: &wgpu::Buffer,
        sq: &wgpu::Buffer,
        (agents, width): (usize, usize),
        t: &mut Transfers,
    ) -> Result<Self, GpuError> {
        let count = agents * width;
        inputs_fit("bc_grad", &[mu, a], count)?;
        let p = LossParams {
            agents: agents as u32,
            per_slot: width as u32,
            twin: 0,
            value: 0.0,
        };
        let reads = [Some(mu), None, Some(a), None, None, None];
        Self::with(ctx, "bc_grad", p, reads, (g, Some(sq)), (count, count), t)
    }

    /// The anchor term over `agents` agents of `width` (2) actions each, weight `w`, against
    /// the pre-trained actor's means `mu0`: `g += dl/dmu w / agents` and `sq` = the loss terms
    /// `l` (squared speed error, circular heading error; `train::pretrain::bc_loss_grad`).
    pub fn anchor_grad(
        ctx: &GpuContext,
        (mu, mu0): (&wgpu::Buffer, &wgpu::Buffer),
        (g, sq): (&wgpu::Buffer, &wgpu::Buffer),
        (agents, width): (usize, usize),
        w: f32,
        t: &mut Transfers,
    ) -> Result<Self, GpuError> {
        let count = agents * width;
        inputs_fit("anchor_grad", &[mu, mu0], count)?;
        if width != 2 {
            return Err(GpuError::Invalid {
                what: "anchor_grad".into(),
                reason: format!("actions of width {width}; the anchor's loss is (speed, heading)"),
            });
        }
        let p = LossParams {
            agents: agents as u32,
            per_slot: width as u32,
            twin: 0,
            value: w,
        };
        let reads = [Some(mu), None, Some(mu0), None, None, None];
        Self::with(
            ctx,
            "anchor_grad",
            p,
            reads,
            (g, Some(sq)),
            (count, count),
            t,
        )
    }

    /// The pre-tanh penalty over `agents` agents of `width` actions each: `g += 2 beta u / (1 -
    /// m^2) / agents`, `sq = u^2`, `m` = `mu` clamped to `+-(1 - 1e-6)`, `u = atanh(m)`.
    pub fn pretanh_grad(
        ctx: &GpuContext,
        mu: &wgpu::Buffer,
        (g, sq): (&wgpu::Buffer, &wgpu::Buffer),
        (agents, width): (usize, usize),
        beta: f32,
        t: &mut Transfers,
    ) -> Result<Self, GpuError> {
        let count = agents * width;
        inputs_fit("pretanh_grad", &[mu], count)?;
        let p = LossParams {
            agents: agents as u32,
            per_slot: width as u32,
            twin: 0,
            value: beta,
        };
        let reads = [Some(mu), None, None, None, None, None];
        Self::with(
            ctx,
            "pretanh_grad",
            p,
            reads,
            (g, Some(sq)),
            (count, count),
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
            .dispatch(ctx, pass, &self.bind, self.threads as u64)
    }
}

/// Every input of `entry` holds `count` f32 entries.
fn inputs_fit(entry: &str, inputs: &[&wgpu::Buffer], count: usize) -> Result<(), GpuError> {
    if inputs.iter().any(|b| b.size() < (count * 4) as u64) {
        return Err(GpuError::Invalid {
            what: format!("nn_loss::{entry}"),
            reason: format!(
                "inputs of {:?} bytes for {count} entries",
                inputs.iter().map(|b| b.size()).collect::<Vec<_>>()
            ),
        });
    }
    Ok(())
}
