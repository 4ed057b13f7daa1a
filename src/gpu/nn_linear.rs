//! Wrapper of `shaders/nn_linear.wgsl`: one batched linear layer (`[B, in] -> [B, out]`) with
//! its activation, forward and backward on the device. CPU twins: `nn::linear::{linear_fwd,
//! act_bwd, linear_bwd_input, linear_bwd_weight}`.

use super::buffers::{read_into, storage, upload, Transfers};
use super::{Binding, GpuContext, GpuError, Shader};
use crate::nn::linear::Act;

pub static SHADER: Shader = Shader {
    stem: "nn_linear",
    source: include_str!("../../shaders/nn_linear.wgsl"),
    bindings: &[
        Binding::uniform("L"),
        Binding::read("x"),
        Binding::read("w"),
        Binding::read("bias"),
        Binding::read_write("y"),
        Binding::read_write("dy"),
        Binding::read_write("dx"),
        Binding::read_write("dw"),
    ],
};

/// Entry points of the shader.
pub const ENTRIES: [&str; 4] = [
    "linear_fwd",
    "act_bwd",
    "linear_bwd_input",
    "linear_bwd_weight",
];

/// Device buffers of one layer at one batch size.
pub struct LinearGpu {
    pub b: usize,
    pub inp: usize,
    pub out: usize,
    pub act: Act,
    params: wgpu::Buffer,
    pub x: wgpu::Buffer,
    pub w: wgpu::Buffer,
    pub bias: wgpu::Buffer,
    pub y: wgpu::Buffer,
    pub dy: wgpu::Buffer,
    pub dx: wgpu::Buffer,
    pub dw: wgpu::Buffer,
    pub transfers: Transfers,
}

impl LinearGpu {
    pub fn new(
        ctx: &GpuContext,
        b: usize,
        inp: usize,
        out: usize,
        act: Act,
    ) -> Result<Self, GpuError> {
        if b == 0 || inp == 0 || out == 0 {
            return Err(GpuError::Invalid {
                what: "nn_linear".into(),
                reason: format!("empty layer b={b} in={inp} out={out}"),
            });
        }
        let f = 4u64;
        let params = super::buffers::uniform(ctx, "nn_linear params", 16);
        let mut t = Transfers::default();
        let p = [b as u32, inp as u32, out as u32, act as u32];
        upload(ctx, &params, 0, &p, &mut t);
        let (b6, i6, o6) = (b as u64, inp as u64, out as u64);
        Ok(Self {
            b,
            inp,
            out,
            act,
            params,
            x: storage(ctx, "nn x", b6 * i6 * f),
            w: storage(ctx, "nn w", o6 * i6 * f),
            bias: storage(ctx, "nn bias", o6 * f),
            y: storage(ctx, "nn y", b6 * o6 * f),
            dy: storage(ctx, "nn dy", b6 * o6 * f),
            dx: storage(ctx, "nn dx", b6 * i6 * f),
            dw: storage(ctx, "nn dw", (o6 * i6 + o6) * f),
            transfers: t,
        })
    }

    /// Uploads inputs, weights `[out, in]`, bias and the output gradient `dy` (`[B, out]`).
    pub fn upload(&mut self, ctx: &GpuContext, x: &[f32], w: &[f32], bias: &[f32], dy: &[f32]) {
        let t = &mut self.transfers;
        upload(ctx, &self.x, 0, x, t);
        upload(ctx, &self.w, 0, w, t);
        upload(ctx, &self.bias, 0, bias, t);
        upload(ctx, &self.dy, 0, dy, t);
    }

    /// The bind group of this call's buffers (create once, record many times).
    pub fn bind_group(&self, ctx: &GpuContext) -> Result<wgpu::BindGroup, GpuError> {
        let k = ctx.kernel(&SHADER, ENTRIES[0])?;
        Ok(k.bind_group(
            ctx,
            &[
                &self.params,
                &self.x,
                &self.w,
                &self.bias,
                &self.y,
                &self.dy,
                &self.dx,
                &self.dw,
            ],
        ))
    }

    /// Invocations of `entry`.
    pub fn threads(&self, entry: &str) -> usize {
        let (b, i, o) = (self.b, self.inp, self.out);
        match entry {
            "linear_bwd_input" => b * i,
            "linear_bwd_weight" => o * i + o,
            _ => b * o,
        }
    }

    /// Records `entry` into `pass` (for composing layers into one submission).
    pub fn record(
        &self,
        ctx: &GpuContext,
        pass: &mut wgpu::ComputePass<'_>,
        bg: &wgpu::BindGroup,
        entry: &str,
    ) -> Result<(), GpuError> {
        let k = ctx.kernel(&SHADER, entry)?;
        k.dispatch(ctx, pass, bg, self.threads(entry) as u64)
    }

    /// Records `entries` in order into one pass and one submission (thread counts: `threads`).
    fn run(&mut self, ctx: &GpuContext, entries: &[&str]) -> Result<(), GpuError> {
        let bg = self.bind_group(ctx)?;
        ctx.submit_pass(|pass| {
            entries
                .iter()
                .try_for_each(|e| self.record(ctx, pass, &bg, e))
        })?;
        self.transfers.submissions += 1;
        ctx.wait()
    }

    /// `y = act(W x + b)`.
    pub fn forward(&mut self, ctx: &GpuContext) -> Result<(), GpuError> {
        self.run(ctx, &["linear_fwd"])
    }

    /// After [`LinearGpu::forward`]: `dy *= act'`, then `dx` and `dw` (weights then bias).
    pub fn backward(&mut self, ctx: &GpuContext) -> Result<(), GpuError> {
        self.run(ctx, &["act_bwd", "linear_bwd_input", "linear_bwd_weight"])
    }

    /// Reads a device buffer of this layer into `out`.
    pub fn read(ctx: &GpuContext, buf: &wgpu::Buffer, out: &mut [f32]) -> Result<(), GpuError> {
        read_into(ctx, buf, 0, out)
    }
}
