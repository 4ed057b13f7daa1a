//! TRPO's update with its passes grouped into few submissions and readbacks (`train::algo::trpo::update`
//! with `--backend gpu`, where `train::algo::trpo::fused_applies` allows), modelled on
//! [`crate::train::algo::ppo::device::FusedPpo`]:
//! - [`FusedTrpo::rollout`]: the policy's means over the whole rollout and the value function on
//!   it and on the last observations, one submission and one readback (pass by pass: three);
//!   the fallback (observation normalisation) of:
//! - [`FusedTrpo::rollout_adv`]: the same passes, then GAE(lambda), the returns, the
//!   advantages' normalisation and the surrogate's `dL/dmu` and log-std sum on the device
//!   (`trpo_adv.wgsl`, f32 fixed-order sums where the CPU path's normalisation sums in f64),
//!   one submission and **no readback**: the value regression trains on the returns in place
//!   and [`FusedTrpo::surrogate_cg`]'s readback brings back what the host still needs
//!   ([`FusedTrpo::adv_out`]).
//! - [`FusedTrpo::surrogate`]: the surrogate gradient (the backward of the rollout's actor
//!   forward, from the host's `dL/dmu`) and the policy's means on the Fisher-vector subsample
//!   at the same parameters, one readback (pass by pass: two); the fallback of
//!   [`FusedTrpo::surrogate_cg`], which records the same passes with the conjugate gradient.
//! - [`FusedTrpo::candidates`]: the policy's means on the subsample at every line-search
//!   candidate, `theta + f x` for the 10 step fractions, one submission and one readback (pass
//!   by pass: one forward per candidate tried and one at `theta`, whose means are the
//!   subsample's from [`FusedTrpo::surrogate`], the same kernels on the same inputs). The host
//!   computes each candidate's KL and surrogate with the CPU's code and takes the first that
//!   passes, as the CPU path does, so the choice is the same.
//! - [`FusedTrpo::value_regression`]: every minibatch step of the value regression (forward,
//!   `nn_loss.wgsl` `mse_grad`, backward, `nn_adam.wgsl`'s Adam step), one submission per step
//!   and **no readback of its own**: it does not depend on the policy's step, so the host
//!   submits it once the returns are known (after [`FusedTrpo::rollout`], or on the device
//!   after [`FusedTrpo::rollout_adv`]: [`Targets::Returns`]) and the next
//!   readback ([`FusedTrpo::surrogate_cg`]'s or [`FusedTrpo::surrogate`]'s) brings back the
//!   stepped parameters, moments, the last
//!   clipped gradient and every step's predictions ([`FusedTrpo::value_out`]; the host sums the
//!   logged loss from them in the CPU path's order). Pass by pass: two readbacks a step, Adam
//!   on the host.
//!
//! - [`FusedTrpo::surrogate_cg`]: the surrogate's passes, then, the surrogate gradient kept on
//!   the device, the conjugate gradient's whole loop (every Fisher-vector product, `alpha`,
//!   `beta`, the axpys, the `r'r < 1e-12` stop as an "active" flag, `h = 1e-2 / |v|`, the KL's
//!   log-std part), the final `F x`, the step's scale and the line-search candidates' means,
//!   recorded unrolled in one submission, **one readback** of the surrogate's gradient and
//!   means, `x`, `x'Fx`, the candidates' means and the value regression's results (pass by
//!   pass: two for the surrogate, four per product): `trpo_cg.wgsl` between the products'
//!   network passes, in f32 with fixed-order sums where the CPU path's dot products are f64.
//!   After [`FusedTrpo::rollout_adv`], an iteration's **one readback** (after
//!   [`FusedTrpo::rollout`]'s, two).
//!
//! - [`FusedTrpo::kl_grads`] (the fallback with an explicit observation fold, whose passes read
//!   `to_theta(p)`): the two KL gradients of one Fisher-vector product (at `theta +
//!   h v` and `theta - h v`) after [`FusedTrpo::surrogate`], one submission and one readback
//!   (pass by pass: four, a forward and a backward at each point): both parameter vectors
//!   uploaded into one buffer, then per point a copy into the layers, the forward, a copy of
//!   the means out, `trpo_kl.wgsl`'s `dL/dmu` against the old means (kept on the device since
//!   [`FusedTrpo::surrogate`]), the backward and a copy of the gradient out. The host adds the
//!   log-std part (from the means) and combines `(g+ - g-) / 2h + damping v` as the CPU does.
//!
//! On that fallback the conjugate gradient's loop stays on the host. Every gradient and every
//! sum is one kernel's fixed-order sum: the same inputs give bit-identical results.

use crate::gpu::buffers::{storage, upload, Transfers};
use crate::gpu::nn_adam::AdamGpu;
use crate::gpu::nn_loss::LossOp;
use crate::gpu::nn_net::GpuNet;
use crate::gpu::nn_passes::{add_transfers, max_chunk_envs};
use crate::gpu::trpo_adv::{self as adv, AdvOp, AdvParams};
use crate::gpu::trpo_cg::{self as cg, CgOp, CgParams};
use crate::gpu::trpo_kl::KlGrad;
use crate::gpu::{GpuContext, GpuError};
use crate::nn::{Adam, Net, ObsRef};
use crate::train::algo::common::fused_q::read_parts;
use crate::train::algo::ppo::device::Rollout;
use std::collections::BTreeMap;

/// The actor on the Fisher-vector subsample, with room for the line-search candidates and a
/// Fisher-vector product's two trial points.
struct Sub {
    ga: GpuNet,
    /// `[cands, P]` candidate parameters and `[cands, B, 2]` their means.
    flat: wgpu::Buffer,
    mus: wgpu::Buffer,
    cands: usize,
    /// The means at `theta` `[B, 2]` (copied there by [`FusedTrpo::surrogate`], which sets
    /// `ready`), the trial points' parameters `[2, P]`, gradients `[2, P]` and means `[2, B, 2]`.
    mu_old: wgpu::Buffer,
    pm: wgpu::Buffer,
    g_pm: wgpu::Buffer,
    mu_pm: wgpu::Buffer,
    /// `kl_mu_grad` per trial point (each its own uniform), on `ga`'s output and `d_out`.
    kl: [KlGrad; 2],
    /// The conjugate gradient's state ([`FusedTrpo::surrogate_cg`]), built on first use.
    cg: Option<Cg>,
    ready: bool,
}

/// `trpo_cg.wgsl`'s buffers (room for `cands` candidates) and its four roles: the loop's
/// product (`v` = the direction, gated by the active flag) at each trial point, then `F x`'s
/// (`v` = x, ungated; the step's scale and the candidates too).
struct Cg {
    vecs: wgpu::Buffer,
    sc: wgpu::Buffer,
    roles: [[CgOp; 2]; 2],
    cands: usize,
}

/// Records one product `F v` into slot `FV` of `vecs` (`np` parameters a slot), `v` the roles'
/// vector: the points `theta +- h v`, at each the subsample's forward, the KL's `dL/dmu` and
/// log-std part, the backward and its gradient into `GRADS + k`, then the central difference.
fn record_product(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    ga: &GpuNet,
    (vecs, np): (&wgpu::Buffer, usize),
    roles: &[CgOp; 2],
) -> Result<(), GpuError> {
    {
        let mut pass = enc.begin_compute_pass(&Default::default());
        roles[0].record(ctx, &mut pass, "cg_norm")?;
        roles[0].record(ctx, &mut pass, "cg_points")?;
    }
    for (k, role) in roles.iter().enumerate() {
        ga.record_params_from_at(enc, vecs, (cg::PTS + k) * np);
        ga.record_forward(ctx, enc)?;
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            role.record(ctx, &mut pass, "cg_kl_mu")?;
            role.record(ctx, &mut pass, "cg_kl_ls")?;
        }
        ga.record_backward(ctx, enc)?;
        ga.record_grads_into_at(enc, vecs, (cg::GRADS + k) * np);
    }
    let mut pass = enc.begin_compute_pass(&Default::default());
    roles[0].record(ctx, &mut pass, "cg_fv")
}

impl Cg {
    /// The conjugate gradient's vectors (its slots and `cands` candidates of `np` parameters),
    /// its scalars, and its kernels in both roles (the loop's direction `D`, then `x` for
    /// `F x`), over the subsample's network `s.ga` with the log-std at `ls`.
    fn new(
        ctx: &GpuContext,
        s: &Sub,
        (np, ls): (usize, usize),
        cands: usize,
    ) -> Result<Self, GpuError> {
        let vecs = storage(ctx, "trpo cg vectors", bytes((cg::SLOTS + cands) * np));
        let sc = storage(ctx, "trpo cg scalars", bytes(cg::SCALARS));
        let bufs = (
            &vecs,
            &sc,
            s.ga.out_buffer(),
            &s.mu_old,
            s.ga.d_out_buffer(),
        );
        let role = |v: usize, k: u32| {
            let p = CgParams {
                n: np as u32,
                ls: ls as u32,
                agents: s.ga.b as u32,
                k,
                v: v as u32,
                gated: u32::from(v == cg::D),
                damping: 0.0,
                max_kl: 0.0,
                cands: cands as u32,
                pad0: 0,
                pad1: 0,
                pad2: 0,
            };
            CgOp::new(ctx, p, bufs)
        };
        let roles = [
            [role(cg::D, 0)?, role(cg::D, 1)?],
            [role(cg::X, 0)?, role(cg::X, 1)?],
        ];
        Ok(Cg {
            vecs,
            sc,
            roles,
            cands,
        })
    }

    /// The loop's start: `x = 0`; `r` and `d` hold `g`'s log-std part (`dls`, when the
    /// advantages are the host's; the backward's gradient is copied over the rest); `theta`;
    /// and the roles' damping and KL bound.
    fn start(
        &mut self,
        ctx: &GpuContext,
        theta: &[f32],
        dls: Option<[f32; 2]>,
        (np, ls): (usize, usize),
        c: &CgConfig,
        t: &mut Transfers,
    ) {
        let mut g0 = vec![0f32; np];
        if let Some(dls) = dls {
            g0[ls] += dls[0];
            g0[ls + 1] += dls[1];
        }
        upload(ctx, &self.vecs, bytes(cg::X * np), &vec![0f32; np], t);
        upload(ctx, &self.vecs, bytes(cg::R * np), &g0, t);
        upload(ctx, &self.vecs, bytes(cg::D * np), &g0, t);
        upload(ctx, &self.vecs, bytes(cg::THETA * np), theta, t);
        for r in self.roles.iter_mut().flatten() {
            r.p.damping = c.damping;
            r.p.max_kl = c.max_kl;
            r.write(ctx, t);
        }
    }
}

impl Sub {
    /// Room for `n` candidates of `np` parameters and `od` means each.
    fn ensure_cands(&mut self, ctx: &GpuContext, n: usize, (np, od): (usize, usize)) {
        if self.cands < n {
            self.flat = storage(ctx, "trpo candidates", bytes(n * np));
            self.mus = storage(ctx, "trpo candidate means", bytes(n * od));
            self.cands = n;
        }
    }
}

/// What [`FusedTrpo::surrogate_cg`] runs: the loop's iterations, the damping, the KL
/// bound of the step's scale and the number of line-search candidates.
#[derive(Debug, Clone, Copy)]
pub struct CgConfig {
    pub iters: usize,
    pub damping: f32,
    pub max_kl: f32,
    pub cands: usize,
}

/// What [`FusedTrpo::surrogate_cg`] reads back besides `x`: `x'Fx` and the step's scale
/// `sqrt(2 max_kl / x'Fx)` (f32, on the device).
#[derive(Debug, Clone, Copy)]
pub struct CgOut {
    pub shs: f32,
    pub scale: f32,
}

/// One value-regression minibatch size.
struct VfStep {
    gc: GpuNet,
    target: wgpu::Buffer,
    mse: LossOp,
}

/// The device state of fused TRPO updates (built as sizes are seen); counts its traffic as
/// `GpuPasses` does.
pub struct FusedTrpo {
    ctx: GpuContext,
    roll: Option<Rollout>,
    sub: Option<Sub>,
    vf: BTreeMap<usize, VfStep>,
    adam: Option<AdamGpu>,
    /// Every value-regression step's predictions, `[steps, B]` (grown as needed).
    outs: Option<wgpu::Buffer>,
    /// A value regression submitted by [`FusedTrpo::value_regression`], not yet read back:
    /// each step's number of predictions. The next readback ([`FusedTrpo::surrogate_cg`]'s or
    /// [`FusedTrpo::surrogate`]'s)
    /// brings its results with its own into `vf_out`.
    vf_pending: Option<Vec<usize>>,
    vf_out: Option<ValueOut>,
    /// The advantages' kernels ([`FusedTrpo::rollout_adv`]), rebuilt when the sizes change;
    /// `adv_ready` once they ran this iteration; `adv_out` what the next readback brought.
    adv: Option<AdvState>,
    adv_ready: bool,
    adv_out: Option<AdvOut>,
    /// Host <-> device traffic of the fused passes.
    pub transfers: Transfers,
}

/// `trpo_adv.wgsl`'s buffers: `inp` (rewards, done flags, actions) and `out` (normalised
/// advantages, returns, scalars, raw advantages), laid out as [`AdvParams`] says.
struct AdvState {
    op: AdvOp,
    inp: wgpu::Buffer,
    out: wgpu::Buffer,
}

/// The rollout's inputs of [`FusedTrpo::rollout_adv`], record-major (agent `(s * envs + e) *
/// n + i`): rewards `[A]`, done flags `[slots * envs]`, actions `[A, 2]`; GAE's constants and
/// the policy's standard deviations `exp(log_std)` at `theta`.
pub struct AdvInputs<'a> {
    pub rew: &'a [f32],
    pub done: &'a [f32],
    pub act: &'a [f32],
    pub envs: usize,
    pub n: usize,
    pub gamma: f32,
    pub lambda: f32,
    pub sig: [f32; 2],
}

/// What [`FusedTrpo::rollout_adv`]'s kernels computed, brought back by the next readback
/// ([`FusedTrpo::surrogate_cg`]'s): the normalised advantages and the returns `[A]`, the
/// surrogate gradient's log-std part.
#[derive(Debug, Clone, Default)]
pub struct AdvOut {
    pub adv_n: Vec<f32>,
    pub returns: Vec<f32>,
    pub dls: [f32; 2],
}

/// The surrogate's `dL/dmu` `[A, 2]` and log-std part from the host, or `None`: on the device,
/// from [`FusedTrpo::rollout_adv`].
pub type HostSurrogate<'a> = Option<(&'a [f32], [f32; 2])>;

/// Where a value-regression step's targets come from: the host, or the returns the device
/// computed this iteration ([`FusedTrpo::rollout_adv`]) from agent `offset` on.
#[derive(Debug, Clone, Copy)]
pub enum Targets<'a> {
    Host(&'a [f32]),
    Returns(usize),
}

/// What [`FusedTrpo::value_regression`] reads back.
pub struct ValueOut {
    /// The stepped parameters and Adam moments.
    pub p: Vec<f32>,
    pub m: Vec<f32>,
    pub v: Vec<f32>,
    /// The last step's gradient, clipped (as `Adam::step` leaves the host's).
    pub grads: Vec<f32>,
    /// Each step's predictions, in step order.
    pub outs: Vec<Vec<f32>>,
}

impl ValueOut {
    fn zeroed(np: usize) -> Self {
        Self {
            p: vec![0.0; np],
            m: vec![0.0; np],
            v: vec![0.0; np],
            grads: vec![0.0; np],
            outs: Vec::new(),
        }
    }

    /// `flat`, every step's predictions in step order, cut into `outs` by `sizes`.
    fn split_outs(&mut self, flat: &[f32], sizes: &[usize]) {
        let mut from = 0;
        for n in sizes {
            self.outs.push(flat[from..from + n].to_vec());
            from += n;
        }
    }
}

/// The buffers a value regression reads back into `out` (`flat`: every step's predictions).
fn vf_parts<'a>(
    a: &'a AdamGpu,
    outs: &'a wgpu::Buffer,
    out: &'a mut ValueOut,
    flat: &'a mut Vec<f32>,
) -> [(&'a wgpu::Buffer, &'a mut Vec<f32>); 5] {
    [
        (&a.p, &mut out.p),
        (&a.m, &mut out.m),
        (&a.v, &mut out.v),
        (&a.g, &mut out.grads),
        (outs, flat),
    ]
}

/// Submits `enc` with one readback of the rollout network's gradient (`log_std` 0), `extra`
/// and, where one is pending (`vf`: its steps' sizes and buffers), a value regression's
/// results, which it returns.
fn read_with_value(
    ctx: &GpuContext,
    enc: wgpu::CommandEncoder,
    (ga, grads): (&GpuNet, &mut [f32]),
    mut extra: Vec<(&wgpu::Buffer, &mut Vec<f32>)>,
    vf: (Option<Vec<usize>>, Option<&AdamGpu>, Option<&wgpu::Buffer>),
    t: &mut Transfers,
) -> Result<Option<ValueOut>, GpuError> {
    let (sizes, mut vf) = match vf {
        (Some(sz), Some(a), Some(o)) => {
            let flat = vec![0f32; sz.iter().sum()];
            (sz, Some((ValueOut::zeroed(a.n), flat, a, o)))
        }
        (None, ..) => (Vec::new(), None),
        _ => return Err(GpuError::Wgpu("fused TRPO value state missing".into())),
    };
    {
        let mut parts: Vec<(&wgpu::Buffer, &mut Vec<f32>)> =
            extra.iter_mut().map(|(b, v)| (*b, &mut **v)).collect();
        if let Some((out, flat, a, o)) = vf.as_mut() {
            parts.extend(vf_parts(a, o, out, flat));
        }
        crate::train::algo::common::fused_q::read_nets_and(
            ctx,
            enc,
            &mut [(ga, grads)],
            &mut parts,
            t,
        )?;
    }
    Ok(vf.map(|(mut out, flat, ..)| {
        out.split_outs(&flat, &sizes);
        out
    }))
}

fn bytes(n: usize) -> u64 {
    (n * 4) as u64
}

impl FusedTrpo {
    pub fn new(ctx: &GpuContext) -> Self {
        Self {
            ctx: ctx.clone(),
            roll: None,
            sub: None,
            vf: BTreeMap::new(),
            adam: None,
            outs: None,
            vf_pending: None,
            vf_out: None,
            adv: None,
            adv_ready: false,
            adv_out: None,
            transfers: Transfers::default(),
        }
    }

    /// Whether batches of `slots` envs of `actor` and `critic` fit the device in one piece.
    pub fn fits(&self, actor: &Net, critic: &Net, slots: usize) -> bool {
        let lim = self.ctx.limits.max_storage_buffer_binding_size;
        slots <= max_chunk_envs(actor, lim).min(max_chunk_envs(critic, lim))
    }

    /// The policy's means `[R, 2]` at `theta` on `obs` and the value function's predictions
    /// on `obs` `[R]` and on `last` `[envs]`, in one submission and one readback.
    pub fn rollout(
        &mut self,
        nets: (&Net, &Net),
        params: (&[f32], &[f32]),
        (obs, last): (ObsRef<'_, f32>, ObsRef<'_, f32>),
        outs: (&mut Vec<f32>, &mut Vec<f32>, &mut Vec<f32>),
    ) -> Result<(), GpuError> {
        let ctx = self.ctx.clone();
        self.new_iteration();
        let r = Rollout::ensure(&mut self.roll, &ctx, nets, (obs.envs, last.envs))?;
        let mut t = Transfers::default();
        r.run(&ctx, nets, params, (obs, None, last), outs, &mut t)?;
        self.transfers += t;
        Ok(())
    }

    /// A new iteration: a value regression or advantages of an earlier one (not read back)
    /// are dropped.
    fn new_iteration(&mut self) {
        (self.vf_pending, self.vf_out) = (None, None);
        (self.adv_ready, self.adv_out) = (false, None);
    }

    /// [`FusedTrpo::rollout`]'s three forward passes and then, on the device, GAE(lambda),
    /// the returns, the advantages' normalisation, the surrogate's `dL/dmu` (into the rollout
    /// actor's output gradient, where [`FusedTrpo::surrogate_cg`]'s backward reads it) and its
    /// log-std part (`trpo_adv.wgsl`), in one submission and **no readback**: the next one
    /// ([`FusedTrpo::surrogate_cg`]'s, with `dls` `None`) brings back the normalised
    /// advantages, the returns and the log-std part ([`FusedTrpo::adv_out`]), and the value
    /// regression can train on the returns in place ([`Targets::Returns`]).
    pub fn rollout_adv(
        &mut self,
        nets: (&Net, &Net),
        params: (&[f32], &[f32]),
        (obs, last): (ObsRef<'_, f32>, ObsRef<'_, f32>),
        a: AdvInputs<'_>,
    ) -> Result<(), GpuError> {
        let ctx = self.ctx.clone();
        self.new_iteration();
        let r = Rollout::ensure(&mut self.roll, &ctx, nets, (obs.envs, last.envs))?;
        let agents = r.ga.b;
        let recs = a.done.len();
        let slots = recs / a.envs.max(1);
        let p = AdvParams {
            envs: a.envs as u32,
            n: a.n as u32,
            slots: slots as u32,
            agents: agents as u32,
            gamma: a.gamma,
            lambda: a.lambda,
            sig0: a.sig[0],
            sig1: a.sig[1],
        };
        let sizes_ok = slots * a.envs == recs
            && recs * a.n == agents
            && a.rew.len() == agents
            && a.act.len() == 2 * agents
            && last.envs * last.n == a.envs * a.n
            && nets.0.out_dim() == 2;
        if !sizes_ok {
            return Err(GpuError::Invalid {
                what: "fused TRPO advantages".into(),
                reason: format!(
                    "{} rewards, {recs} done flags, {} actions for {agents} agents of {} envs",
                    a.rew.len(),
                    a.act.len(),
                    a.envs
                ),
            });
        }
        let key = |p: &AdvParams| (p.slots, p.envs, p.n);
        if self.adv.as_ref().map(|s| key(&s.op.p)) != Some(key(&p)) {
            let inp = storage(&ctx, "trpo advantages inputs", bytes(p.inp_len()));
            let out = storage(&ctx, "trpo advantages", bytes(p.out_len()));
            let (v, v_last) = r.values();
            let bufs = [
                v,
                v_last,
                r.ga.out_buffer(),
                &inp,
                &out,
                r.ga.d_out_buffer(),
            ];
            let op = AdvOp::new(&ctx, p, bufs)?;
            self.adv = Some(AdvState { op, inp, out });
        }
        let Some(st) = self.adv.as_mut() else {
            return Err(GpuError::Wgpu("fused TRPO advantages state missing".into()));
        };
        let mut t = Transfers::default();
        let mut enc = r.record(&ctx, params, (obs, None, last), &mut t)?;
        st.op.p = p;
        st.op.write(&ctx, &mut t);
        upload(&ctx, &st.inp, 0, a.rew, &mut t);
        upload(&ctx, &st.inp, bytes(agents), a.done, &mut t);
        upload(&ctx, &st.inp, bytes(agents + recs), a.act, &mut t);
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            st.op.record_all(&ctx, &mut pass)?;
        }
        ctx.queue.submit([enc.finish()]);
        t.submissions += 1;
        self.adv_ready = true;
        self.transfers += t;
        Ok(())
    }

    /// What [`FusedTrpo::rollout_adv`] computed, brought back by [`FusedTrpo::surrogate_cg`]'s
    /// readback.
    pub fn adv_out(&mut self) -> Result<AdvOut, GpuError> {
        self.adv_out
            .take()
            .ok_or_else(|| GpuError::Wgpu("fused TRPO: advantages not read back".into()))
    }

    /// After [`FusedTrpo::rollout`]: the actor's parameter gradient from `d_mu = dL/dmu` over
    /// the rollout into `grads` (`log_std` 0), and the means at the same parameters `theta`
    /// on the subsample `sobs` into `mu_sub`; one submission, one readback, which also brings
    /// back a value regression submitted before it ([`FusedTrpo::value_regression`], its
    /// results then in [`FusedTrpo::value_out`]).
    pub fn surrogate(
        &mut self,
        actor: &Net,
        theta: &[f32],
        d_mu: &[f32],
        sobs: ObsRef<'_, f32>,
        grads: &mut [f32],
        mu_sub: &mut Vec<f32>,
    ) -> Result<(), GpuError> {
        let ctx = self.ctx.clone();
        let mut t = Transfers::default();
        let enc = self.record_surrogate(actor, (theta, Some(d_mu)), sobs, &mut t)?;
        let (Some(r), Some(s)) = (self.roll.as_ref(), self.sub.as_ref()) else {
            return Err(GpuError::Wgpu("fused TRPO surrogate state missing".into()));
        };
        mu_sub.clear();
        mu_sub.resize(s.ga.b * actor.out_dim(), 0.0);
        let vf = (
            self.vf_pending.take(),
            self.adam.as_ref(),
            self.outs.as_ref(),
        );
        let extra = vec![(&s.mu_old, mu_sub)];
        self.vf_out = read_with_value(&ctx, enc, (&r.ga, grads), extra, vf, &mut t)?;
        self.transfers += t;
        Ok(())
    }

    /// Uploads `d_mu`, `theta` and `sobs` and records, into a new encoder, the surrogate's
    /// passes: the backward of the rollout's forward and the subsample's forward at `theta`,
    /// its means copied into `mu_old` (for the Fisher-vector products).
    fn record_surrogate(
        &mut self,
        actor: &Net,
        (theta, d_mu): (&[f32], Option<&[f32]>),
        sobs: ObsRef<'_, f32>,
        t: &mut Transfers,
    ) -> Result<wgpu::CommandEncoder, GpuError> {
        let ctx = self.ctx.clone();
        self.ensure_sub(actor, sobs.envs)?;
        let (Some(r), Some(s)) = (self.roll.as_mut(), self.sub.as_mut()) else {
            return Err(GpuError::Wgpu(
                "fused TRPO: surrogate before rollout".into(),
            ));
        };
        let before = [r.ga.transfers, s.ga.transfers];
        match d_mu {
            Some(d) if d.len() == r.ga.b * actor.out_dim() => {
                upload(&ctx, r.ga.d_out_buffer(), 0, d, t)
            }
            Some(d) => {
                return Err(GpuError::Invalid {
                    what: "fused TRPO surrogate".into(),
                    reason: format!("{} values of dL/dmu for {} agents", d.len(), r.ga.b),
                })
            }
            // `rollout_adv`'s `sur_mu` wrote it there.
            None if self.adv_ready => {}
            None => {
                return Err(GpuError::Wgpu(
                    "fused TRPO: device surrogate before its advantages".into(),
                ))
            }
        }
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        r.ga.record_backward(&ctx, &mut enc)?;
        s.ga.upload_params(&ctx, theta)?;
        s.ga.upload_obs(&ctx, sobs, None)?;
        s.ga.record_forward(&ctx, &mut enc)?;
        let od = s.ga.b * actor.out_dim();
        enc.copy_buffer_to_buffer(s.ga.out_buffer(), 0, &s.mu_old, 0, bytes(od));
        s.ready = true;
        add_transfers(t, before[0], r.ga.transfers);
        add_transfers(t, before[1], s.ga.transfers);
        Ok(enc)
    }

    fn ensure_sub(&mut self, actor: &Net, envs: usize) -> Result<(), GpuError> {
        if self.sub.as_ref().map(|s| s.ga.envs) != Some(envs) {
            let ctx = &self.ctx;
            let ga = GpuNet::new(ctx, actor, envs)?;
            let (np, od) = (actor.num_params(), ga.b * actor.out_dim());
            let mu_old = storage(ctx, "trpo old means", bytes(od));
            let bufs = (ga.out_buffer(), &mu_old, ga.d_out_buffer());
            let kl = [KlGrad::new(ctx, ga.b, bufs)?, KlGrad::new(ctx, ga.b, bufs)?];
            self.sub = Some(Sub {
                flat: storage(ctx, "trpo candidates", 4),
                mus: storage(ctx, "trpo candidate means", 4),
                cands: 0,
                mu_old,
                pm: storage(ctx, "trpo fvp points", bytes(2 * np)),
                g_pm: storage(ctx, "trpo fvp kl gradients", bytes(2 * np)),
                mu_pm: storage(ctx, "trpo fvp means", bytes(2 * od)),
                kl,
                cg: None,
                ready: false,
                ga,
            });
        }
        Ok(())
    }

    /// After [`FusedTrpo::surrogate`], on its subsample: the network part of `grad KL(old ||
    /// new)` at the two trial points `pm` (pass parameters) into `grads` (`log_std` 0) and the
    /// means there into `mus`, `old` being the policy at the surrogate's `theta`; `v2` the
    /// trial points' variances `exp(2 ls)`. One submission, one readback.
    pub fn kl_grads(
        &mut self,
        actor: &Net,
        pm: [&[f32]; 2],
        v2: [[f32; 2]; 2],
        grads: [&mut Vec<f32>; 2],
        mus: [&mut Vec<f32>; 2],
    ) -> Result<(), GpuError> {
        let ctx = self.ctx.clone();
        let s = self.sub.as_mut().filter(|s| s.ready).ok_or_else(|| {
            GpuError::Wgpu("fused TRPO: Fisher-vector product before surrogate".into())
        })?;
        let (np, od) = (actor.num_params(), s.ga.b * actor.out_dim());
        if pm.iter().any(|p| p.len() != np) || s.ga.net.num_params() != np {
            return Err(GpuError::Invalid {
                what: "fused TRPO Fisher-vector product".into(),
                reason: format!("a trial point without {np} parameters"),
            });
        }
        let before = s.ga.transfers;
        let mut t = Transfers::default();
        for k in 0..2 {
            upload(&ctx, &s.pm, bytes(k * np), pm[k], &mut t);
            s.kl[k].set(&ctx, v2[k], &mut t);
        }
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        for k in 0..2 {
            s.ga.record_params_from_at(&mut enc, &s.pm, k * np);
            s.ga.record_forward(&ctx, &mut enc)?;
            enc.copy_buffer_to_buffer(s.ga.out_buffer(), 0, &s.mu_pm, bytes(k * od), bytes(od));
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                s.kl[k].record(&ctx, &mut pass)?;
            }
            s.ga.record_backward(&ctx, &mut enc)?;
            s.ga.record_grads_into_at(&mut enc, &s.g_pm, k * np);
        }
        let (mut g, mut m) = (vec![0f32; 2 * np], vec![0f32; 2 * od]);
        read_parts(
            &ctx,
            enc,
            &mut [(&s.g_pm, &mut g), (&s.mu_pm, &mut m)],
            &mut [],
            &mut t,
        )?;
        for (k, (gk, mk)) in grads.into_iter().zip(mus).enumerate() {
            gk.clear();
            gk.extend_from_slice(&g[k * np..(k + 1) * np]);
            mk.clear();
            mk.extend_from_slice(&m[k * od..(k + 1) * od]);
        }
        add_transfers(&mut t, before, s.ga.transfers);
        self.transfers += t;
        Ok(())
    }

    /// [`FusedTrpo::surrogate`] (its inputs and outputs as there, `dls` the surrogate
    /// gradient's log-std part, a host sum) and then, with the surrogate gradient `g` kept on
    /// the device, on the subsample: `c.iters` iterations of the conjugate gradient for
    /// `F x = g` from `x = 0` (`F v` the central difference of the KL gradient at
    /// `theta +- h v`, `h = 1e-2 / |v|`, plus `c.damping v`, the loop stopping where
    /// `r'r < 1e-12`), then `F x`, `x'Fx` (at least 1e-12), the step's scale
    /// `sqrt(2 max_kl / x'Fx)` and the means on the subsample at each of the `c.cands`
    /// line-search candidates `theta + scale 0.5^j x` (into `mus`, `[B, 2]` each). All
    /// recorded unrolled in **one submission** (`trpo_cg.wgsl` between the products' and the
    /// candidates' network passes) with **one readback** (the surrogate's gradient and means,
    /// `x` into `x`, the scalars, the candidates' means and a pending value regression's
    /// results). `g` on the device is the host's `g` bit for bit: the backward's gradient
    /// copied into `r` and `d` over an upload of zeros with `dls` in the log-std entries (the
    /// backward leaves them alone), as the host adds `dls` to the backward's 0 there.
    pub fn surrogate_cg(
        &mut self,
        actor: &Net,
        (theta, host): (&[f32], HostSurrogate<'_>),
        sobs: ObsRef<'_, f32>,
        c: CgConfig,
        (grads, mu_sub): (&mut [f32], &mut Vec<f32>),
        (x, mus): (&mut Vec<f32>, &mut Vec<Vec<f32>>),
    ) -> Result<CgOut, GpuError> {
        let ctx = self.ctx.clone();
        let mut t = Transfers::default();
        let d_mu = host.map(|h| h.0);
        let mut enc = self.record_surrogate(actor, (theta, d_mu), sobs, &mut t)?;
        let dev_adv = match (host, &self.adv) {
            (Some(_), _) => None,
            (None, Some(a)) => Some(a),
            (None, None) => return Err(GpuError::Wgpu("fused TRPO advantages missing".into())),
        };
        let (Some(r), Some(s)) = (self.roll.as_ref(), self.sub.as_mut()) else {
            return Err(GpuError::Wgpu("fused TRPO surrogate state missing".into()));
        };
        let (np, od) = (actor.num_params(), s.ga.b * actor.out_dim());
        let ls = actor.log_std_range().map(|r| r.start);
        let (Some(ls), true) = (
            ls,
            theta.len() == np && s.ga.net.num_params() == np && r.ga.net.num_params() == np,
        ) else {
            return Err(GpuError::Invalid {
                what: "fused TRPO conjugate gradient".into(),
                reason: format!("parameters or gradient without {np} values, or no log_std"),
            });
        };
        s.ensure_cands(&ctx, c.cands, (np, od));
        if s.cg.as_ref().map(|g| g.cands) != Some(c.cands) {
            s.cg = Some(Cg::new(&ctx, s, (np, ls), c.cands)?);
        }
        let Some(st) = s.cg.as_mut() else {
            return Err(GpuError::Wgpu("fused TRPO cg state missing".into()));
        };
        let before = s.ga.transfers;
        st.start(&ctx, theta, host.map(|h| h.1), (np, ls), &c, &mut t);
        let st = &*st;
        for slot in [cg::R, cg::D] {
            r.ga.record_grads_into_at(&mut enc, &st.vecs, slot * np);
            // The device's log-std part into the entries the backward's copy leaves alone.
            if let Some(a) = dev_adv {
                let from = bytes(2 * a.op.p.agents as usize + adv::DLS);
                enc.copy_buffer_to_buffer(&a.out, from, &st.vecs, bytes(slot * np + ls), 8);
            }
        }
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            st.roles[0][0].record(&ctx, &mut pass, "cg_init")?;
        }
        let product = |enc: &mut wgpu::CommandEncoder, roles: &[CgOp; 2]| {
            record_product(&ctx, enc, &s.ga, (&st.vecs, np), roles)
        };
        for _ in 0..c.iters {
            product(&mut enc, &st.roles[0])?;
            let mut pass = enc.begin_compute_pass(&Default::default());
            for e in ["cg_alpha", "cg_step", "cg_beta", "cg_dir"] {
                st.roles[0][0].record(&ctx, &mut pass, e)?;
            }
        }
        product(&mut enc, &st.roles[1])?;
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            st.roles[1][0].record(&ctx, &mut pass, "cg_shs")?;
            if c.cands > 0 {
                st.roles[1][0].record(&ctx, &mut pass, "cg_cands")?;
            }
        }
        for k in 0..c.cands {
            s.ga.record_params_from_at(&mut enc, &st.vecs, (cg::CANDS + k) * np);
            s.ga.record_forward(&ctx, &mut enc)?;
            enc.copy_buffer_to_buffer(s.ga.out_buffer(), 0, &s.mus, bytes(k * od), bytes(od));
        }
        x.clear();
        x.resize(np, 0.0);
        mu_sub.clear();
        mu_sub.resize(od, 0.0);
        let mut sc = vec![0f32; cg::SCALARS];
        let mut all = vec![0f32; c.cands * od];
        let mut parts = vec![(&st.vecs, x), (&st.sc, &mut sc), (&s.mu_old, mu_sub)];
        if c.cands > 0 {
            parts.push((&s.mus, &mut all));
        }
        let mut adv_flat = vec![0f32; dev_adv.map_or(0, |a| a.op.p.read_len())];
        if let Some(a) = dev_adv {
            parts.push((&a.out, &mut adv_flat));
        }
        let vf = (
            self.vf_pending.take(),
            self.adam.as_ref(),
            self.outs.as_ref(),
        );
        self.vf_out = read_with_value(&ctx, enc, (&r.ga, grads), parts, vf, &mut t)?;
        mus.clear();
        mus.extend(all.chunks(od.max(1)).map(|m| m.to_vec()));
        if let Some(a) = dev_adv {
            let na = a.op.p.agents as usize;
            let dls = 2 * na + adv::DLS;
            self.adv_out = Some(AdvOut {
                adv_n: adv_flat[..na].to_vec(),
                returns: adv_flat[na..2 * na].to_vec(),
                dls: [adv_flat[dls], adv_flat[dls + 1]],
            });
        }
        add_transfers(&mut t, before, s.ga.transfers);
        self.transfers += t;
        Ok(CgOut {
            shs: sc[cg::SHS],
            scale: sc[cg::SCALE],
        })
    }

    /// The means on the subsample `sobs` at each parameter vector of `cands` (`[C, P]`, the
    /// line search's candidates), in one submission and one readback: `mus[c]` `[B, 2]`.
    pub fn candidates(
        &mut self,
        actor: &Net,
        cands: &[Vec<f32>],
        sobs: ObsRef<'_, f32>,
        mus: &mut Vec<Vec<f32>>,
    ) -> Result<(), GpuError> {
        let ctx = self.ctx.clone();
        self.ensure_sub(actor, sobs.envs)?;
        let s = self
            .sub
            .as_mut()
            .ok_or_else(|| GpuError::Wgpu("fused TRPO subsample state missing".into()))?;
        let (np, od) = (actor.num_params(), s.ga.b * actor.out_dim());
        if cands.iter().any(|c| c.len() != np) {
            return Err(GpuError::Invalid {
                what: "fused TRPO candidates".into(),
                reason: format!("a candidate without {np} parameters"),
            });
        }
        s.ensure_cands(&ctx, cands.len(), (np, od));
        let before = s.ga.transfers;
        let mut t = Transfers::default();
        for (c, p) in cands.iter().enumerate() {
            upload(&ctx, &s.flat, bytes(c * np), p, &mut t);
        }
        s.ga.upload_obs(&ctx, sobs, None)?;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        for c in 0..cands.len() {
            s.ga.record_params_from_at(&mut enc, &s.flat, c * np);
            s.ga.record_forward(&ctx, &mut enc)?;
            enc.copy_buffer_to_buffer(s.ga.out_buffer(), 0, &s.mus, bytes(c * od), bytes(od));
        }
        let mut all = vec![0f32; cands.len() * od];
        read_parts(&ctx, enc, &mut [(&s.mus, &mut all)], &mut [], &mut t)?;
        mus.clear();
        mus.extend(all.chunks(od.max(1)).map(|m| m.to_vec()));
        add_transfers(&mut t, before, s.ga.transfers);
        self.transfers += t;
        Ok(())
    }

    /// The value regression's minibatch steps on the device: `order` lists the chunk of
    /// `chunks` (observations, targets) each step trains on; the first step starts from `p`
    /// and `adam`'s state, each step is `mse_grad` on the predictions, the backward pass and
    /// one Adam step (`adam`'s configuration, step count `adam.t + 1 + step`). One
    /// submission per step and no readback of its own: the next one ([`FusedTrpo::surrogate_cg`]'s
    /// or [`FusedTrpo::surrogate`]'s)
    /// brings back the stepped parameters, moments, the last clipped gradient and every step's
    /// predictions ([`FusedTrpo::value_out`]). Nothing else of the iteration reads the buffers
    /// it writes (its own networks and `nn_adam`'s state).
    pub fn value_regression(
        &mut self,
        critic: &Net,
        p: &[f32],
        adam: &Adam<f32>,
        chunks: &[(ObsRef<'_, f32>, Targets<'_>)],
        order: &[usize],
    ) -> Result<(), GpuError> {
        if order.is_empty() {
            return Err(GpuError::Invalid {
                what: "fused TRPO value regression".into(),
                reason: "no steps".into(),
            });
        }
        let ctx = self.ctx.clone();
        let np = critic.num_params();
        if self.adam.as_ref().map(|a| a.n) != Some(np) {
            self.adam = Some(AdamGpu::new(&ctx, np)?);
        }
        let mut t = Transfers::default();
        for (obs, target) in chunks {
            if let std::collections::btree_map::Entry::Vacant(e) = self.vf.entry(obs.envs) {
                let gc = GpuNet::new(&ctx, critic, obs.envs)?;
                let tb = storage(&ctx, "trpo value targets", bytes(gc.b));
                let mse =
                    LossOp::mse_grad(&ctx, gc.out_buffer(), &tb, gc.d_out_buffer(), gc.b, &mut t)?;
                e.insert(VfStep {
                    gc,
                    target: tb,
                    mse,
                });
            }
            let m = obs.envs * obs.n;
            let ok = match target {
                Targets::Host(y) => y.len() == m,
                Targets::Returns(at) => {
                    self.adv_ready
                        && self
                            .adv
                            .as_ref()
                            .is_some_and(|a| at + m <= a.op.p.agents as usize)
                }
            };
            if !ok {
                return Err(GpuError::Invalid {
                    what: "fused TRPO value targets".into(),
                    reason: format!("targets that do not cover {m} agents"),
                });
            }
        }
        let sizes: Vec<usize> = order
            .iter()
            .map(|&c| chunks[c].0.envs * chunks[c].0.n)
            .collect();
        let total: usize = sizes.iter().sum();
        if self.outs.as_ref().is_none_or(|o| o.size() < bytes(total)) {
            self.outs = Some(storage(&ctx, "trpo value predictions", bytes(total)));
        }
        let (Some(a), Some(outs)) = (self.adam.as_ref(), self.outs.as_ref()) else {
            return Err(GpuError::Wgpu("fused TRPO value state missing".into()));
        };
        a.upload_state(&ctx, adam, p, &mut t)?;
        let before: Vec<(usize, Transfers)> =
            self.vf.iter().map(|(k, s)| (*k, s.gc.transfers)).collect();
        let mut at = 0usize;
        for (step, &c) in order.iter().enumerate() {
            let (obs, target) = chunks[c];
            let s = self
                .vf
                .get_mut(&obs.envs)
                .ok_or_else(|| GpuError::Wgpu("fused TRPO value step missing".into()))?;
            a.upload_consts(&ctx, adam, step as u64, &mut t);
            s.gc.upload_obs(&ctx, obs, None)?;
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            match (target, self.adv.as_ref()) {
                (Targets::Host(y), _) => upload(&ctx, &s.target, 0, y, &mut t),
                // The returns are `out`'s second block.
                (Targets::Returns(at), Some(a)) => {
                    let from = bytes(a.op.p.agents as usize + at);
                    enc.copy_buffer_to_buffer(&a.out, from, &s.target, 0, bytes(sizes[step]));
                }
                (Targets::Returns(_), None) => {
                    return Err(GpuError::Wgpu("fused TRPO returns missing".into()))
                }
            }
            s.gc.record_params_from(&mut enc, &a.p);
            s.gc.record_forward(&ctx, &mut enc)?;
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                s.mse.record(&ctx, &mut pass)?;
            }
            s.gc.record_backward(&ctx, &mut enc)?;
            s.gc.record_grads_into(&mut enc, &a.g);
            a.record(&ctx, &mut enc)?;
            enc.copy_buffer_to_buffer(s.gc.out_buffer(), 0, outs, bytes(at), bytes(sizes[step]));
            at += sizes[step];
            ctx.queue.submit([enc.finish()]);
            t.submissions += 1;
        }
        for (k, b) in before {
            if let Some(s) = self.vf.get(&k) {
                add_transfers(&mut t, b, s.gc.transfers);
            }
        }
        self.transfers += t;
        self.vf_pending = Some(sizes);
        Ok(())
    }

    /// The results of the value regression [`FusedTrpo::value_regression`] submitted this
    /// iteration: brought back by [`FusedTrpo::surrogate_cg`]'s or [`FusedTrpo::surrogate`]'s
    /// readback, else (neither since) read back here, one readback.
    pub fn value_out(&mut self) -> Result<ValueOut, GpuError> {
        if let Some(out) = self.vf_out.take() {
            return Ok(out);
        }
        let (Some(sizes), Some(a), Some(o)) = (self.vf_pending.take(), &self.adam, &self.outs)
        else {
            return Err(GpuError::Wgpu(
                "fused TRPO: value results before value regression".into(),
            ));
        };
        let (mut out, mut flat) = (ValueOut::zeroed(a.n), vec![0f32; sizes.iter().sum()]);
        let enc = self.ctx.device.create_command_encoder(&Default::default());
        let mut t = Transfers::default();
        read_parts(
            &self.ctx,
            enc,
            &mut vf_parts(a, o, &mut out, &mut flat),
            &mut [],
            &mut t,
        )?;
        self.transfers += t;
        out.split_outs(&flat, &sizes);
        Ok(out)
    }
}
