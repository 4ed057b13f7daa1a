//! Wrapper of `shaders/nn_concat.wgsl`: head-input concatenation with ReLU, its backward split,
//! and the sum of two query gradients. CPU twins: `nn::linear::{concat_relu, split_relu_bwd,
//! add2}`.

use super::buffers::{upload, Transfers};
use super::{Binding, GpuContext, GpuError, Shader};

pub static SHADER: Shader = Shader {
    stem: "nn_concat",
    source: include_str!("../../shaders/nn_concat.wgsl"),
    bindings: &[
        Binding::uniform("C"),
        Binding::read_write("p0"),
        Binding::read_write("p1"),
        Binding::read_write("p2"),
        Binding::read_write("p3"),
        Binding::read_write("z"),
        Binding::read_write("dz"),
    ],
};

/// Sizes of the glue kernels (`b` agents, parts of width `d`, `act_in` action inputs).
pub struct Concat {
    pub b: usize,
    pub d: usize,
    pub act_in: usize,
    params: wgpu::Buffer,
}

impl Concat {
    pub fn new(ctx: &GpuContext, b: usize, d: usize, act_in: usize, t: &mut Transfers) -> Self {
        let params = super::buffers::uniform(ctx, "nn_concat params", 16);
        upload(
            ctx,
            &params,
            0,
            &[b as u32, d as u32, act_in as u32, 0u32],
            t,
        );
        Self {
            b,
            d,
            act_in,
            params,
        }
    }

    /// A bind group of `[p0, p1, p2, p3, z, dz]` (all distinct buffers).
    pub fn bind_group(
        &self,
        ctx: &GpuContext,
        bufs: [&wgpu::Buffer; 6],
    ) -> Result<wgpu::BindGroup, GpuError> {
        let k = ctx.kernel(&SHADER, "concat_relu")?;
        let [a, b, c, d, e, f] = bufs;
        Ok(k.bind_group(ctx, &[&self.params, a, b, c, d, e, f]))
    }

    /// Records `entry` (`concat_relu`, `split_relu_bwd`, `add2`).
    pub fn record(
        &self,
        ctx: &GpuContext,
        pass: &mut wgpu::ComputePass<'_>,
        bg: &wgpu::BindGroup,
        entry: &str,
    ) -> Result<(), GpuError> {
        let threads = match entry {
            "add2" => self.b * self.d,
            _ => self.b * (3 * self.d + self.act_in),
        };
        ctx.kernel(&SHADER, entry)?
            .dispatch(ctx, pass, bg, threads as u64)
    }
}
