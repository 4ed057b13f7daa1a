//! Wrapper of `shaders/nn_adam.wgsl`: Adam with global-norm clipping over one flat parameter
//! vector on the device (parameters, gradient and moments in device buffers), the optimiser of
//! the fused updates ([`crate::train::algo::common::fused_q`]). CPU twin: [`crate::nn::Adam::step`] (with
//! [`crate::nn::adam::clip_grad_norm`]); the host keeps the authoritative state, so the state is
//! uploaded before a step and read back after it.

use super::buffers::{storage, upload, Transfers};
use super::{Binding, GpuContext, GpuError, Kernel, Shader};
use crate::nn::Adam;
use std::sync::Arc;

pub static SHADER: Shader = Shader {
    stem: "nn_adam",
    source: include_str!("../../shaders/nn_adam.wgsl"),
    bindings: &[
        Binding::uniform("A"),
        Binding::read_write("g"),
        Binding::read_write("p"),
        Binding::read_write("m"),
        Binding::read_write("v"),
        Binding::read_write("norm"),
    ],
};

super::kernel::uniform_struct! {
    /// The uniform of `nn_adam` (`struct AdamParams` in the shader): the step's constants,
    /// computed on the host as [`Adam::step`] computes them.
    pub struct AdamParams {
        pub n: u32,
        pub clip: u32,
        pub wd: u32,
        pub pad: u32,
        pub max_norm: f32,
        pub b1: f32,
        pub b2: f32,
        pub ob1: f32,
        pub ob2: f32,
        pub step: f32,
        pub inv_bc2: f32,
        pub eps: f32,
        pub decay: f32,
        pub pad1: f32,
        pub pad2: f32,
        pub pad3: f32,
    }
}

impl AdamParams {
    /// The constants of the next step of `adam` (its step count `t + 1`) over `n` parameters:
    /// [`crate::nn::AdamConfig::step_consts`], the ones [`Adam::step`] applies.
    pub fn next_step(adam: &Adam<f32>, n: usize) -> Self {
        Self::at_step(adam, adam.t + 1, n)
    }

    /// The constants of `adam`'s step number `t` (1-based) over `n` parameters.
    pub fn at_step(adam: &Adam<f32>, t: u64, n: usize) -> Self {
        let c = &adam.cfg;
        let k = c.step_consts(t);
        Self {
            n: n as u32,
            clip: u32::from(c.clip_norm.is_some()),
            wd: u32::from(c.weight_decay != 0.0),
            pad: 0,
            max_norm: c.clip_norm.unwrap_or(0.0) as f32,
            b1: k.b1 as f32,
            b2: k.b2 as f32,
            ob1: k.ob1 as f32,
            ob2: k.ob2 as f32,
            step: k.step as f32,
            inv_bc2: k.inv_bc2 as f32,
            eps: k.eps as f32,
            decay: k.decay as f32,
            pad1: 0.0,
            pad2: 0.0,
            pad3: 0.0,
        }
    }
}

/// The device buffers of one flat parameter vector's Adam step.
pub struct AdamGpu {
    pub n: usize,
    params: wgpu::Buffer,
    /// The gradient (clipped in place by the step), parameters and moments, `[n]` each.
    pub g: wgpu::Buffer,
    pub p: wgpu::Buffer,
    pub m: wgpu::Buffer,
    pub v: wgpu::Buffer,
    /// The gradient's L2 norm before clipping, `[1]`.
    pub norm: wgpu::Buffer,
    k_norm: Arc<Kernel>,
    k_step: Arc<Kernel>,
    bind: wgpu::BindGroup,
}

impl AdamGpu {
    pub fn new(ctx: &GpuContext, n: usize) -> Result<Self, GpuError> {
        if n == 0 {
            return Err(GpuError::Invalid {
                what: "nn_adam".into(),
                reason: "no parameters".into(),
            });
        }
        let bytes = (n * 4) as u64;
        let params = super::buffers::uniform(
            ctx,
            "nn_adam params",
            std::mem::size_of::<AdamParams>() as u64,
        );
        let (g, p, m, v, norm) = (
            storage(ctx, "adam g", bytes),
            storage(ctx, "adam p", bytes),
            storage(ctx, "adam m", bytes),
            storage(ctx, "adam v", bytes),
            storage(ctx, "adam norm", 4),
        );
        let k_norm = ctx.kernel(&SHADER, "grad_norm")?;
        let k_step = ctx.kernel(&SHADER, "adam_step")?;
        k_step.grid(ctx, n as u64)?;
        let bind = k_step.bind_group(ctx, &[&params, &g, &p, &m, &v, &norm]);
        Ok(Self {
            n,
            params,
            g,
            p,
            m,
            v,
            norm,
            k_norm,
            k_step,
            bind,
        })
    }

    /// Uploads the host state of the next step: `adam`'s moments and constants and the
    /// parameters `p` (the gradient comes from the device, or [`AdamGpu::upload_grads`]).
    pub fn upload_state(
        &self,
        ctx: &GpuContext,
        adam: &Adam<f32>,
        p: &[f32],
        t: &mut Transfers,
    ) -> Result<(), GpuError> {
        if p.len() != self.n || adam.m.len() != self.n || adam.v.len() != self.n {
            return Err(GpuError::Invalid {
                what: "nn_adam state".into(),
                reason: format!(
                    "{} parameters, {} / {} moments, expected {}",
                    p.len(),
                    adam.m.len(),
                    adam.v.len(),
                    self.n
                ),
            });
        }
        upload(
            ctx,
            &self.params,
            0,
            &[AdamParams::next_step(adam, self.n)],
            t,
        );
        upload(ctx, &self.p, 0, p, t);
        upload(ctx, &self.m, 0, &adam.m, t);
        upload(ctx, &self.v, 0, &adam.v, t);
        Ok(())
    }

    /// Uploads the constants of `adam`'s step `ahead` steps after its next one (several steps
    /// on the device in a row, one submission each: TRPO's value regression).
    pub fn upload_consts(&self, ctx: &GpuContext, adam: &Adam<f32>, ahead: u64, t: &mut Transfers) {
        let k = AdamParams::at_step(adam, adam.t + 1 + ahead, self.n);
        upload(ctx, &self.params, 0, &[k], t);
    }

    /// Uploads a gradient computed on the host.
    pub fn upload_grads(&self, ctx: &GpuContext, g: &[f32], t: &mut Transfers) {
        upload(ctx, &self.g, 0, g, t);
    }

    /// Records the step: the norm (one workgroup), then one thread per parameter.
    pub fn record(&self, ctx: &GpuContext, enc: &mut wgpu::CommandEncoder) -> Result<(), GpuError> {
        let mut pass = enc.begin_compute_pass(&Default::default());
        self.k_norm.dispatch(
            ctx,
            &mut pass,
            &self.bind,
            self.k_norm.workgroup_size as u64,
        )?;
        self.k_step
            .dispatch(ctx, &mut pass, &self.bind, self.n as u64)
    }
}
