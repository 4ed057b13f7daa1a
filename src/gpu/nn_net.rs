//! A whole transformer actor or critic on the device, composed of the `nn_linear`,
//! `nn_attention` and `nn_concat` kernels: forward and backward for a batch of agents in one
//! submission each, the same maths as [`crate::nn::Net`] (checked against it by
//! `tests/nn_net_matches_cpu.rs`). Layer outputs are chained with buffer copies on the device.

use super::buffers::{pack_mask, read_many, storage, upload, Transfers};
use super::nn_attention::AttentionGpu;
use super::nn_concat::Concat;
use super::nn_linear::LinearGpu;
use super::{GpuContext, GpuError};
use crate::nn::attention::AttnDims;
use crate::nn::linear::{Act, Linear};
use crate::nn::model::TransformerLayers;
use crate::nn::{Net, NetKind, ObsRef};

/// Device state of one network at one batch size.
pub struct GpuNet {
    pub net: Net,
    pub envs: usize,
    pub b: usize,
    layers: TransformerLayers,
    lin_q: LinearGpu,
    lin_s: LinearGpu,
    att_u: AttentionGpu,
    att_p: AttentionGpu,
    fc1: LinearGpu,
    fc2: LinearGpu,
    cat: Concat,
    act: wgpu::Buffer,
    dact: wgpu::Buffer,
    dummy: [wgpu::Buffer; 3],
    bg: Vec<wgpu::BindGroup>,
    pub transfers: Transfers,
}

// Indices into `bg`.
const BG_Q: usize = 0;
const BG_S: usize = 1;
const BG_U: usize = 2;
const BG_P: usize = 3;
const BG_1: usize = 4;
const BG_2: usize = 5;
const BG_CAT_F: usize = 6;
const BG_CAT_B: usize = 7;
const BG_ADD: usize = 8;

fn bytes(n: usize) -> u64 {
    (n * 4) as u64
}

impl GpuNet {
    /// Buffers for `envs` envs of `net` (transformer only).
    pub fn new(ctx: &GpuContext, net: &Net, envs: usize) -> Result<Self, GpuError> {
        Self::with_view(ctx, net, envs, false)
    }

    /// [`GpuNet::new`], with `global` a centralised Q critic's view: its attention reads every
    /// UAV and PoI whatever masks it is given or copied (`ObsBatch::globalized`'s masks, held
    /// on the device), so the fused update can share observation buffers with the actor.
    pub fn with_view(
        ctx: &GpuContext,
        net: &Net,
        envs: usize,
        global: bool,
    ) -> Result<Self, GpuError> {
        let inv = |reason: String| GpuError::Invalid {
            what: "GpuNet".into(),
            reason,
        };
        let layers = net
            .transformer_layers()
            .ok_or_else(|| inv("only the transformer encoder runs on the GPU so far".into()))?;
        let c = &net.cfg;
        if envs == 0 {
            return Err(inv("no envs".into()));
        }
        let b = envs * c.n_uavs;
        let d = c.d_model;
        let ai = net.act_in();
        let dims = |n: usize, de: usize, shared: bool| AttnDims {
            b,
            n_uav: c.n_uavs,
            n,
            de,
            d,
            heads: c.heads,
            dh: d / c.heads,
            shared,
        };
        let out_act = if net.kind == NetKind::Actor {
            Act::Tanh
        } else {
            Act::None
        };
        let mut t = Transfers::default();
        let s = Self {
            net: net.clone(),
            envs,
            b,
            layers,
            lin_q: LinearGpu::new(ctx, b, 5, d, Act::None)?,
            lin_s: LinearGpu::new(ctx, b, 5, d, Act::None)?,
            att_u: AttentionGpu::new(ctx, dims(c.nbr_slots(), c.nbr_dim(), false))?,
            att_p: AttentionGpu::new(ctx, dims(c.pois, 4, true))?,
            fc1: LinearGpu::new(ctx, b, net.z_dim() + ai, c.hidden, Act::Relu)?,
            fc2: LinearGpu::new(ctx, b, c.hidden, net.out_dim(), out_act)?,
            cat: Concat::new(ctx, b, d, ai, &mut t),
            act: storage(ctx, "nn actions", bytes(b * ai)),
            dact: storage(ctx, "nn d_actions", bytes(b * ai)),
            dummy: [
                storage(ctx, "nn dummy0", 4),
                storage(ctx, "nn dummy1", 4),
                storage(ctx, "nn dummy2", 4),
            ],
            bg: Vec::new(),
            transfers: t,
        };
        let mut s = s;
        if global {
            s.att_u.see_all(ctx, c.n_uavs > 1);
            s.att_p.see_all(ctx, true);
        }
        s.bg = vec![
            s.lin_q.bind_group(ctx)?,
            s.lin_s.bind_group(ctx)?,
            s.att_u.bind_group(ctx)?,
            s.att_p.bind_group(ctx)?,
            s.fc1.bind_group(ctx)?,
            s.fc2.bind_group(ctx)?,
            s.cat.bind_group(
                ctx,
                [
                    &s.lin_s.y,
                    &s.att_u.att,
                    &s.att_p.att,
                    &s.act,
                    &s.fc1.x,
                    &s.dummy[0],
                ],
            )?,
            s.cat.bind_group(
                ctx,
                [
                    &s.lin_s.dy,
                    &s.att_u.datt,
                    &s.att_p.datt,
                    &s.dact,
                    &s.fc1.x,
                    &s.fc1.dx,
                ],
            )?,
            s.cat.bind_group(
                ctx,
                [
                    &s.lin_q.dy,
                    &s.att_u.dq,
                    &s.att_p.dq,
                    &s.dummy[0],
                    &s.dummy[1],
                    &s.dummy[2],
                ],
            )?,
        ];
        Ok(s)
    }

    /// The device buffers of the parameters and the parameter range each holds.
    fn param_parts(&self) -> [(&wgpu::Buffer, std::ops::Range<usize>); 10] {
        let l = self.layers;
        let w = |x: Linear| x.w..x.w + x.out * x.inp;
        let b = |x: Linear| x.b..x.b + x.out;
        [
            (&self.lin_q.w, w(l.q)),
            (&self.lin_q.bias, b(l.q)),
            (&self.lin_s.w, w(l.s)),
            (&self.lin_s.bias, b(l.s)),
            (&self.fc1.w, w(l.fc1)),
            (&self.fc1.bias, b(l.fc1)),
            (&self.fc2.w, w(l.fc2)),
            (&self.fc2.bias, b(l.fc2)),
            (&self.att_u.wp, l.uav.block()),
            (&self.att_p.wp, l.poi.block()),
        ]
    }

    /// Uploads a parameter vector of `self.net`.
    pub fn upload_params(&mut self, ctx: &GpuContext, params: &[f32]) -> Result<(), GpuError> {
        if params.len() != self.net.num_params() {
            return Err(GpuError::Invalid {
                what: "GpuNet params".into(),
                reason: format!(
                    "{} values, expected {}",
                    params.len(),
                    self.net.num_params()
                ),
            });
        }
        let mut t = self.transfers;
        for (buf, r) in self.param_parts() {
            upload(ctx, buf, 0, &params[r], &mut t);
        }
        self.transfers = t;
        Ok(())
    }

    /// Records copies of a parameter vector of `self.net` held in the device buffer `flat`
    /// (e.g. the output of a device optimiser step) into the layers: what
    /// [`GpuNet::upload_params`] does from the host.
    pub fn record_params_from(&self, enc: &mut wgpu::CommandEncoder, flat: &wgpu::Buffer) {
        self.record_params_from_at(enc, flat, 0);
    }

    /// [`GpuNet::record_params_from`] with the vector starting at float `at` of `flat` (one of
    /// several vectors there: TRPO's line-search candidates).
    pub fn record_params_from_at(
        &self,
        enc: &mut wgpu::CommandEncoder,
        flat: &wgpu::Buffer,
        at: usize,
    ) {
        for (buf, r) in self.param_parts() {
            enc.copy_buffer_to_buffer(flat, bytes(at + r.start), buf, 0, bytes(r.len()));
        }
    }

    /// Records copies of the parameter gradient of the last backward pass into the device
    /// buffer `flat`, in the parameter layout (`log_std` untouched).
    pub fn record_grads_into(&self, enc: &mut wgpu::CommandEncoder, flat: &wgpu::Buffer) {
        self.record_grads_into_at(enc, flat, 0);
    }

    /// [`GpuNet::record_grads_into`] with the vector starting at float `at` of `flat` (one of
    /// several there: a TRPO Fisher-vector product's two KL gradients).
    pub fn record_grads_into_at(
        &self,
        enc: &mut wgpu::CommandEncoder,
        flat: &wgpu::Buffer,
        at: usize,
    ) {
        for (buf, r) in self.grad_parts() {
            enc.copy_buffer_to_buffer(buf, 0, flat, bytes(at + r.start), bytes(r.len()));
        }
    }

    /// Uploads an observation batch (and the actions of a Q critic).
    pub fn upload_obs(
        &mut self,
        ctx: &GpuContext,
        obs: ObsRef<'_, f32>,
        actions: Option<&[f32]>,
    ) -> Result<(), GpuError> {
        let bad = |reason: String| GpuError::Invalid {
            what: "GpuNet obs".into(),
            reason,
        };
        obs.check().map_err(|e| bad(e.to_string()))?;
        let c = &self.net.cfg;
        if obs.envs != self.envs || obs.n != c.n_uavs || obs.k != c.pois {
            return Err(bad(format!(
                "batch {}x{} with {} PoIs, expected {}x{} with {}",
                obs.envs, obs.n, obs.k, self.envs, c.n_uavs, c.pois
            )));
        }
        if obs.nbr_dim != c.nbr_dim() {
            return Err(bad(format!(
                "neighbour tokens of {} features, the network reads {}",
                obs.nbr_dim,
                c.nbr_dim()
            )));
        }
        let ai = self.net.act_in();
        let a = actions.unwrap_or(&[]);
        if a.len() != self.b * ai {
            return Err(bad(format!(
                "{} action values, expected {}",
                a.len(),
                self.b * ai
            )));
        }
        let t = &mut self.transfers;
        upload(ctx, &self.lin_q.x, 0, obs.self_feat, t);
        upload(ctx, &self.lin_s.x, 0, obs.self_feat, t);
        upload(ctx, &self.att_u.ent, 0, obs.nbr_feat, t);
        upload(
            ctx,
            &self.att_u.mask,
            0,
            &pack_mask(obs.nbr_mask, self.att_u.dims.n),
            t,
        );
        upload(ctx, &self.att_p.ent, 0, obs.poi_feat, t);
        upload(
            ctx,
            &self.att_p.mask,
            0,
            &pack_mask(obs.poi_mask, self.att_p.dims.n),
            t,
        );
        upload(ctx, &self.act, 0, a, t);
        Ok(())
    }

    /// Forward pass; outputs stay on the device until [`GpuNet::read_out`].
    pub fn forward(&mut self, ctx: &GpuContext) -> Result<(), GpuError> {
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        self.record_forward(ctx, &mut enc)?;
        ctx.queue.submit([enc.finish()]);
        self.transfers.submissions += 1;
        Ok(())
    }

    /// Records the forward pass into `enc` (the caller submits), for composing the network
    /// with other device work (the GPU rollout: observe, forward, actions, env step).
    pub fn record_forward(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
    ) -> Result<(), GpuError> {
        let d = self.net.cfg.d_model;
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            self.lin_q
                .record(ctx, &mut pass, &self.bg[BG_Q], "linear_fwd")?;
            self.lin_s
                .record(ctx, &mut pass, &self.bg[BG_S], "linear_fwd")?;
        }
        let qb = bytes(self.b * d);
        enc.copy_buffer_to_buffer(&self.lin_q.y, 0, &self.att_u.q, 0, qb);
        enc.copy_buffer_to_buffer(&self.lin_q.y, 0, &self.att_p.q, 0, qb);
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            self.att_u
                .record(ctx, &mut pass, &self.bg[BG_U], "attn_fwd")?;
            self.att_p
                .record(ctx, &mut pass, &self.bg[BG_P], "attn_fwd")?;
            self.cat
                .record(ctx, &mut pass, &self.bg[BG_CAT_F], "concat_relu")?;
            self.fc1
                .record(ctx, &mut pass, &self.bg[BG_1], "linear_fwd")?;
        }
        let hb = bytes(self.b * self.net.cfg.hidden);
        enc.copy_buffer_to_buffer(&self.fc1.y, 0, &self.fc2.x, 0, hb);
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            self.fc2
                .record(ctx, &mut pass, &self.bg[BG_2], "linear_fwd")?;
        }
        Ok(())
    }

    /// The device buffer of the outputs (`[B, out_dim]`; the actor's mean actions).
    pub fn out_buffer(&self) -> &wgpu::Buffer {
        &self.fc2.y
    }

    /// Checks that observation buffers in the layout of [`crate::env::ObsBatch`]
    /// (`[self_feat, nbr_feat, nbr_mask, poi_feat, poi_mask]`, e.g.
    /// [`crate::gpu::GpuEnv::obs_buffers`]) have exactly this network's input sizes.
    pub fn check_obs_buffers(&self, obs: &[wgpu::Buffer; 5]) -> Result<(), GpuError> {
        let want = self.obs_windows().map(|(b, _)| b.size());
        for (i, (b, w)) in obs.iter().zip(want).enumerate() {
            if b.size() != w {
                return Err(GpuError::Invalid {
                    what: "GpuNet obs buffers".into(),
                    reason: format!("buffer {i} has {} bytes, the network input {w}", b.size()),
                });
            }
        }
        Ok(())
    }

    /// Records device copies of observation buffers (checked by
    /// [`GpuNet::check_obs_buffers`]) into the network's inputs: the same arrays
    /// [`GpuNet::upload_obs`] uploads from the host.
    pub fn record_obs_copy(&self, enc: &mut wgpu::CommandEncoder, obs: &[wgpu::Buffer; 5]) {
        self.record_obs_copy_at(enc, obs, 0);
    }

    /// The network's observation inputs as the five [`crate::env::ObsBatch`] arrays (the first
    /// of `self_feat`'s two copies) and each one's bytes per env.
    fn obs_windows(&self) -> [(&wgpu::Buffer, u64); 5] {
        let e = self.envs.max(1) as u64;
        [
            &self.lin_q.x,
            &self.att_u.ent,
            &self.att_u.mask,
            &self.att_p.ent,
            &self.att_p.mask,
        ]
        .map(|b| (b, b.size() / e))
    }

    /// Checks that observation buffers of a larger batch in the layout of
    /// [`crate::env::ObsBatch`] (a [`crate::gpu::GpuEnv::replay_batch`]'s) hold envs `env0 ..
    /// env0 + envs` of this network's inputs, for [`GpuNet::record_obs_copy_at`].
    pub fn check_obs_window(&self, obs: &[wgpu::Buffer; 5], env0: usize) -> Result<(), GpuError> {
        for (i, (b, (_, per_env))) in obs.iter().zip(self.obs_windows()).enumerate() {
            let want = (env0 + self.envs) as u64 * per_env;
            if b.size() < want || b.size() % per_env.max(1) != 0 {
                return Err(GpuError::Invalid {
                    what: "GpuNet obs window".into(),
                    reason: format!(
                        "buffer {i} has {} bytes, not whole envs of {per_env} bytes up to env {}",
                        b.size(),
                        env0 + self.envs
                    ),
                });
            }
        }
        Ok(())
    }

    /// Records device copies of envs `env0 .. env0 + envs` of observation buffers (checked by
    /// [`GpuNet::check_obs_window`]) into the network's inputs.
    pub fn record_obs_copy_at(
        &self,
        enc: &mut wgpu::CommandEncoder,
        obs: &[wgpu::Buffer; 5],
        env0: usize,
    ) {
        let [self_feat, nbr_feat, nbr_mask, poi_feat, poi_mask] = obs;
        let e0 = env0 as u64;
        for (src, (dst, per_env)) in [self_feat, nbr_feat, nbr_mask, poi_feat, poi_mask]
            .into_iter()
            .zip(self.obs_windows())
        {
            enc.copy_buffer_to_buffer(src, e0 * per_env, dst, 0, dst.size());
        }
        // `self_feat` feeds both W_q and W_s.
        let (dst, per_env) = (&self.lin_s.x, self.obs_windows()[0].1);
        enc.copy_buffer_to_buffer(self_feat, e0 * per_env, dst, 0, dst.size());
    }

    /// Uploads a Q critic's action input alone (its observations come from the device).
    pub fn upload_act(&mut self, ctx: &GpuContext, actions: &[f32]) -> Result<(), GpuError> {
        if actions.len() != self.b * self.net.act_in() {
            return Err(GpuError::Invalid {
                what: "GpuNet actions".into(),
                reason: format!(
                    "{} action values, expected {}",
                    actions.len(),
                    self.b * self.net.act_in()
                ),
            });
        }
        upload(ctx, &self.act, 0, actions, &mut self.transfers);
        Ok(())
    }

    /// Backward pass after [`GpuNet::forward`], from `d_out = dL/d out` (`[B, out_dim]`).
    pub fn backward(&mut self, ctx: &GpuContext, d_out: &[f32]) -> Result<(), GpuError> {
        if d_out.len() != self.b * self.net.out_dim() {
            return Err(GpuError::Invalid {
                what: "GpuNet d_out".into(),
                reason: format!(
                    "{} values, expected {}",
                    d_out.len(),
                    self.b * self.net.out_dim()
                ),
            });
        }
        upload(ctx, &self.fc2.dy, 0, d_out, &mut self.transfers);
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        self.record_backward(ctx, &mut enc)?;
        ctx.queue.submit([enc.finish()]);
        self.transfers.submissions += 1;
        Ok(())
    }

    /// Records the backward pass into `enc` from the output gradient already in
    /// [`GpuNet::d_out_buffer`] (written there by a kernel or a copy of the same submission).
    pub fn record_backward(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
    ) -> Result<(), GpuError> {
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            for e in ["act_bwd", "linear_bwd_input", "linear_bwd_weight"] {
                self.fc2.record(ctx, &mut pass, &self.bg[BG_2], e)?;
            }
        }
        let hb = bytes(self.b * self.net.cfg.hidden);
        enc.copy_buffer_to_buffer(&self.fc2.dx, 0, &self.fc1.dy, 0, hb);
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            for e in ["act_bwd", "linear_bwd_input", "linear_bwd_weight"] {
                self.fc1.record(ctx, &mut pass, &self.bg[BG_1], e)?;
            }
            self.cat
                .record(ctx, &mut pass, &self.bg[BG_CAT_B], "split_relu_bwd")?;
            self.lin_s
                .record(ctx, &mut pass, &self.bg[BG_S], "linear_bwd_weight")?;
            for e in ["attn_bwd_agent", "attn_bwd_weight"] {
                self.att_u.record(ctx, &mut pass, &self.bg[BG_U], e)?;
                self.att_p.record(ctx, &mut pass, &self.bg[BG_P], e)?;
            }
            self.cat.record(ctx, &mut pass, &self.bg[BG_ADD], "add2")?;
            self.lin_q
                .record(ctx, &mut pass, &self.bg[BG_Q], "linear_bwd_weight")?;
        }
        Ok(())
    }

    /// The device buffer of `dL/d out` (`[B, out_dim]`) that the backward pass starts from.
    pub fn d_out_buffer(&self) -> &wgpu::Buffer {
        &self.fc2.dy
    }

    /// The device buffer of a Q critic's action input (`[B, act_in]`).
    pub fn act_buffer(&self) -> &wgpu::Buffer {
        &self.act
    }

    /// The device buffer of `dL/d actions` after a backward pass (`[B, act_in]`).
    pub fn d_act_buffer(&self) -> &wgpu::Buffer {
        &self.dact
    }

    /// The observation inputs, in the order [`GpuNet::upload_obs`] writes them.
    fn obs_inputs(&self) -> [&wgpu::Buffer; 6] {
        [
            &self.lin_q.x,
            &self.lin_s.x,
            &self.att_u.ent,
            &self.att_u.mask,
            &self.att_p.ent,
            &self.att_p.mask,
        ]
    }

    /// Records device copies of `src`'s observation inputs into this network's (the same
    /// batch: `src` has the same envs, UAVs and PoIs), instead of uploading them again.
    pub fn record_obs_from(
        &self,
        enc: &mut wgpu::CommandEncoder,
        src: &GpuNet,
    ) -> Result<(), GpuError> {
        let (a, b) = (&self.net.cfg, &src.net.cfg);
        if (self.envs, a.n_uavs, a.pois) != (src.envs, b.n_uavs, b.pois) {
            return Err(GpuError::Invalid {
                what: "GpuNet obs copy".into(),
                reason: format!(
                    "batch {}x{} with {} PoIs from one of {}x{} with {}",
                    src.envs, b.n_uavs, b.pois, self.envs, a.n_uavs, a.pois
                ),
            });
        }
        for (s, d) in src.obs_inputs().into_iter().zip(self.obs_inputs()) {
            enc.copy_buffer_to_buffer(s, 0, d, 0, d.size());
        }
        Ok(())
    }

    /// The device buffers of the parameter gradient and the parameter range each holds, in
    /// parameter order (`log_std` is in none: its gradient is not the network's).
    pub fn grad_parts(&self) -> [(&wgpu::Buffer, std::ops::Range<usize>); 6] {
        let l = self.layers;
        let lin = |x: Linear| x.w..x.b + x.out;
        [
            (&self.lin_q.dw, lin(l.q)),
            (&self.lin_s.dw, lin(l.s)),
            (&self.att_u.dw, l.uav.block()),
            (&self.att_p.dw, l.poi.block()),
            (&self.fc1.dw, lin(l.fc1)),
            (&self.fc2.dw, lin(l.fc2)),
        ]
    }

    /// Reads the outputs of the last forward pass (`[B, out_dim]`).
    pub fn read_out(&self, ctx: &GpuContext, out: &mut [f32]) -> Result<(), GpuError> {
        read_many(ctx, &mut [(&self.fc2.y, 0, bytemuck::cast_slice_mut(out))])
    }

    /// Reads the parameter gradient (layout of `self.net`'s parameters; `log_std` left 0) and,
    /// for a Q critic, `dL/d actions`.
    pub fn read_grads(
        &self,
        ctx: &GpuContext,
        grads: &mut [f32],
        d_actions: Option<&mut [f32]>,
    ) -> Result<(), GpuError> {
        if grads.len() != self.net.num_params() {
            return Err(GpuError::Invalid {
                what: "GpuNet grads".into(),
                reason: format!("{} values, expected {}", grads.len(), self.net.num_params()),
            });
        }
        grads.fill(0.0);
        let ranges = self.grad_parts();
        let mut parts: Vec<(&wgpu::Buffer, u64, Vec<f32>)> = ranges
            .iter()
            .map(|(buf, r)| (*buf, 0u64, vec![0.0f32; r.len()]))
            .collect();
        let mut da = vec![0.0f32; self.b * self.net.act_in()];
        {
            let mut views: Vec<(&wgpu::Buffer, u64, &mut [u8])> = parts
                .iter_mut()
                .map(|(b, o, v)| (*b, *o, bytemuck::cast_slice_mut(&mut v[..])))
                .collect();
            views.push((&self.dact, 0, bytemuck::cast_slice_mut(&mut da[..])));
            read_many(ctx, &mut views)?;
        }
        for ((_, r), (_, _, v)) in ranges.iter().zip(&parts) {
            grads[r.clone()].copy_from_slice(v);
        }
        if let Some(out) = d_actions {
            if out.len() != da.len() {
                return Err(GpuError::Invalid {
                    what: "GpuNet d_actions".into(),
                    reason: format!("{} values, expected {}", out.len(), da.len()),
                });
            }
            out.copy_from_slice(&da);
        }
        Ok(())
    }
}

/// Device timings of the three passes of `acp-gpu bench nn` (DESIGN.md section 6), as JSON
/// lines with `"backend":"gpu"`: the batch and parameters are uploaded once, then each pass is
/// recorded, submitted and waited for (the backward includes uploading `d_out`; no readback is
/// timed). FLOPs are counted as on the CPU path (`nn::bench::forward_flops`).
pub fn bench_nn_gpu(
    ctx: &GpuContext,
    envs: usize,
    n_uavs: usize,
    pois: usize,
    min_secs: f64,
) -> Result<Vec<String>, GpuError> {
    use crate::nn::bench::{bench_obs, forward_flops};
    use crate::nn::{Arch, NetConfig};
    use rand::{Rng, SeedableRng};
    let err = |e: crate::nn::NnError| GpuError::Invalid {
        what: "bench nn".into(),
        reason: e.to_string(),
    };
    let cfg = NetConfig::paper(Arch::Transformer, n_uavs, pois);
    let actor = Net::actor(&cfg).map_err(err)?;
    let critic = Net::critic(&cfg).map_err(err)?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let pa: Vec<f32> = actor.init_params(&mut rng);
    let pc: Vec<f32> = critic.init_params(&mut rng);
    let obs = bench_obs(envs, n_uavs, pois, 11);
    let b = envs * n_uavs;
    let act: Vec<f32> = (0..b * 2).map(|_| rng.random_range(-1.0..1.0)).collect();
    let mut ga = GpuNet::new(ctx, &actor, envs)?;
    ga.upload_params(ctx, &pa)?;
    ga.upload_obs(ctx, obs.view(), None)?;
    let mut gc = GpuNet::new(ctx, &critic, envs)?;
    gc.upload_params(ctx, &pc)?;
    gc.upload_obs(ctx, obs.view(), Some(&act))?;
    let ones_a = vec![1.0f32; b * 2];
    let ones_c = vec![1.0f32; b];
    let time = |f: &mut dyn FnMut() -> Result<(), GpuError>| -> Result<f64, GpuError> {
        f()?;
        let start = std::time::Instant::now();
        let mut iters = 0u32;
        while iters < 3 || start.elapsed().as_secs_f64() < min_secs {
            f()?;
            iters += 1;
        }
        Ok(start.elapsed().as_secs_f64() / iters as f64)
    };
    let t_f = time(&mut || {
        ga.forward(ctx)?;
        ctx.wait()
    })?;
    let t_fb = time(&mut || {
        ga.forward(ctx)?;
        ga.backward(ctx, &ones_a)?;
        ctx.wait()
    })?;
    let t_cfb = time(&mut || {
        gc.forward(ctx)?;
        gc.backward(ctx, &ones_c)?;
        ctx.wait()
    })?;
    let (fa, fc) = (forward_flops(&actor), forward_flops(&critic));
    let adapter = ctx.adapter_label();
    let line = |pass: &str, secs: f64, nominal: f64, mult: f64| {
        let aps = b as f64 / secs;
        crate::nn::bench::NnBenchLine {
            backend: "gpu",
            adapter: Some(adapter.clone()),
            arch: "transformer",
            pass,
            agents: b,
            uav_nbrs: cfg.nbr_slots(),
            pois,
            threads: None,
            agents_per_s: aps.round(),
            gflops: crate::nn::bench::milli(aps * nominal * mult * 1e-9),
            gflops_executed: None,
        }
        .to_json()
    };
    Ok(vec![
        line("actor_fwd", t_f, fa.nominal, 1.0),
        line("actor_fwd_bwd", t_fb, fa.nominal, 3.0),
        line("critic_fwd_bwd", t_cfb, fc.nominal, 3.0),
    ])
}
