//! Wrapper of `shaders/nn_attention.wgsl`: masked multi-head attention of one entity type over
//! a batch of agents, forward and backward on the device. CPU twins:
//! `nn::attention::{attn_fwd, attn_bwd_agent, attn_bwd_weight}`.

use super::buffers::{mask_words, pack_mask, read_into, storage, upload, Transfers};
use super::{Binding, GpuContext, GpuError, Shader};
use crate::nn::attention::{AttnDims, MAX_HEADS};

pub static SHADER: Shader = Shader {
    stem: "nn_attention",
    source: include_str!("../../shaders/nn_attention.wgsl"),
    bindings: &[
        Binding::uniform("A"),
        Binding::read("ent"),
        Binding::read("mask"),
        Binding::read("q"),
        Binding::read("wp"),
        Binding::read("datt"),
        Binding::read_write("att"),
        Binding::read_write("cache"),
        Binding::read_write("dq"),
        Binding::read_write("tmp"),
        Binding::read_write("dw"),
    ],
};

/// Entry points of the shader.
pub const ENTRIES: [&str; 3] = ["attn_fwd", "attn_bwd_agent", "attn_bwd_weight"];

/// Device buffers of one attention call at one batch size.
pub struct AttentionGpu {
    pub dims: AttnDims,
    params: wgpu::Buffer,
    pub ent: wgpu::Buffer,
    pub mask: wgpu::Buffer,
    /// What the kernels read as the mask when not `mask` ([`AttentionGpu::see_all`]): a
    /// constant mask, with `mask` still the target of uploads and copies.
    fixed_mask: Option<wgpu::Buffer>,
    pub q: wgpu::Buffer,
    pub wp: wgpu::Buffer,
    pub datt: wgpu::Buffer,
    pub att: wgpu::Buffer,
    pub cache: wgpu::Buffer,
    pub dq: wgpu::Buffer,
    pub tmp: wgpu::Buffer,
    pub dw: wgpu::Buffer,
    pub transfers: Transfers,
}

impl AttentionGpu {
    pub fn new(ctx: &GpuContext, a: AttnDims) -> Result<Self, GpuError> {
        let ok = a.b > 0
            && a.n > 0
            && matches!(a.de, 4 | 5 | 7)
            && a.heads > 0
            && a.heads <= MAX_HEADS
            && a.d == a.heads * a.dh
            && (!a.shared || (a.n_uav > 0 && a.b.is_multiple_of(a.n_uav)));
        if !ok {
            return Err(GpuError::Invalid {
                what: "nn_attention".into(),
                reason: format!("unsupported sizes {a:?}"),
            });
        }
        let params = super::buffers::uniform(ctx, "nn_attention params", 48);
        let mut t = Transfers::default();
        let scale = 1.0 / (a.dh as f32).sqrt();
        let p: [u32; 12] = [
            a.b as u32,
            a.n_uav as u32,
            a.n as u32,
            a.de as u32,
            a.d as u32,
            a.heads as u32,
            a.dh as u32,
            a.shared as u32,
            scale.to_bits(),
            0,
            0,
            0,
        ];
        upload(ctx, &params, 0, &p, &mut t);
        let f = |n: usize| (n * 4) as u64;
        let ents = if a.shared { a.b / a.n_uav } else { a.b };
        Ok(Self {
            dims: a,
            params,
            ent: storage(ctx, "attn ent", f(ents * a.n * a.de)),
            mask: storage(ctx, "attn mask", f(a.b * mask_words(a.n))),
            fixed_mask: None,
            q: storage(ctx, "attn q", f(a.b * a.d)),
            wp: storage(ctx, "attn wp", f(a.param_len())),
            datt: storage(ctx, "attn datt", f(a.b * a.d)),
            att: storage(ctx, "attn att", f(a.b * a.d)),
            cache: storage(ctx, "attn cache", f(a.b * a.cache_stride())),
            dq: storage(ctx, "attn dq", f(a.b * a.d)),
            tmp: storage(ctx, "attn tmp", f(a.b * a.tmp_stride())),
            dw: storage(ctx, "attn dw", f(a.param_len())),
            transfers: t,
        })
    }

    /// Uploads the entities, masks, queries `[B, D]`, parameter block and `datt` `[B, D]`.
    pub fn upload(
        &mut self,
        ctx: &GpuContext,
        ent: &[f32],
        mask: &[f32],
        q: &[f32],
        wp: &[f32],
        datt: &[f32],
    ) {
        let t = &mut self.transfers;
        upload(ctx, &self.ent, 0, ent, t);
        upload(ctx, &self.mask, 0, &pack_mask(mask, self.dims.n), t);
        upload(ctx, &self.q, 0, q, t);
        upload(ctx, &self.wp, 0, wp, t);
        upload(ctx, &self.datt, 0, datt, t);
    }

    /// Makes the kernels read a constant mask instead of `mask`: every entity visible
    /// (`visible`), or none (a centralised Q critic's view, `ObsBatch::globalized`: N = 1's
    /// neighbour slot is padding, so none). Call before [`AttentionGpu::bind_group`].
    pub fn see_all(&mut self, ctx: &GpuContext, visible: bool) {
        let (b, n) = (self.dims.b, self.dims.n);
        let words = pack_mask(&vec![if visible { 1.0 } else { 0.0 }; b * n], n);
        let buf = storage(ctx, "attn fixed mask", (words.len() * 4) as u64);
        upload(ctx, &buf, 0, &words, &mut self.transfers);
        self.fixed_mask = Some(buf);
    }

    /// The bind group of this call's buffers (create once, record many times).
    pub fn bind_group(&self, ctx: &GpuContext) -> Result<wgpu::BindGroup, GpuError> {
        let k = ctx.kernel(&SHADER, ENTRIES[0])?;
        Ok(k.bind_group(
            ctx,
            &[
                &self.params,
                &self.ent,
                self.fixed_mask.as_ref().unwrap_or(&self.mask),
                &self.q,
                &self.wp,
                &self.datt,
                &self.att,
                &self.cache,
                &self.dq,
                &self.tmp,
                &self.dw,
            ],
        ))
    }

    /// Invocations of `entry`.
    pub fn threads(&self, entry: &str) -> usize {
        match entry {
            "attn_bwd_weight" => self.dims.param_len(),
            _ => self.dims.b,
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

    /// `att` and the cache.
    pub fn forward(&mut self, ctx: &GpuContext) -> Result<(), GpuError> {
        self.run(ctx, &["attn_fwd"])
    }

    /// After [`AttentionGpu::forward`]: `dq`, `tmp` and the parameter gradient `dw`.
    pub fn backward(&mut self, ctx: &GpuContext) -> Result<(), GpuError> {
        self.run(ctx, &["attn_bwd_agent", "attn_bwd_weight"])
    }

    pub fn read(ctx: &GpuContext, buf: &wgpu::Buffer, out: &mut [f32]) -> Result<(), GpuError> {
        read_into(ctx, buf, 0, out)
    }
}
