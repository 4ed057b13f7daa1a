//! TRPO (Schulman et al. 2015), on-policy, with a Gaussian policy (mean = the actor's `tanh`
//! output, state-independent `actor.log_std`) and a value function `V(s)` (the critic slot).
//!
//! One update per iteration on the fresh rollout (`rollout_slots` slots of every env):
//! GAE(lambda) advantages from `V`, normalised; the surrogate gradient `g`; the natural direction
//! `x = F^-1 g` by conjugate gradient, with Fisher-vector products as central finite differences
//! of the KL gradient (`F v ~ (grad KL(theta + h v) - grad KL(theta - h v)) / 2h`, plus damping) on
//! a subsample of agents; the step `sqrt(2 delta / x'Fx) x` shrunk by a backtracking line search
//! until the KL bound holds and the surrogate improves; then `trpo_vf_epochs` epochs of Adam on
//! the value regression.

pub mod adv_host;
pub mod cg_host;
pub mod device;

use crate::config::TrainConfig;
use crate::env::{ObsBatch, Params};
use crate::gpu::GpuContext;
use crate::train::agent::FusedPasses;
use crate::train::agent::{bad_grad_tensor, Learner};
use crate::train::algo::common::onpolicy::{gae, normalized, OnPolicyRollout};
use crate::train::algo::common::{LOG_STD_MAX, LOG_STD_MIN};
use crate::train::algo::trpo::device::Targets;
use crate::train::algo::{Algorithm, Critics, UpdateCtx};
use crate::train::batch::Batch;
use crate::train::replay::{ObsScratch, Replay};
use crate::train::rng::SplitMix64;
use crate::train::Losses;
use crate::train::Stage;
use crate::train::UpdateError;
use std::sync::{Arc, Mutex};

/// Agents used for the Fisher-vector products and the line search.
const FVP_AGENTS: usize = 4096;

struct PolicyEval {
    mu: Vec<f32>,
    ls: [f32; 2],
}

fn policy_eval(l: &mut Learner, obs: &ObsBatch, params: &[f32]) -> Result<PolicyEval, UpdateError> {
    let r = l
        .actor
        .net
        .log_std_range()
        .ok_or(UpdateError::Missing("actor.log_std"))?;
    let mut mu = Vec::new();
    l.actor.forward_params(params, obs, &mut mu)?;
    Ok(PolicyEval {
        mu,
        ls: [params[r.start], params[r.start + 1]],
    })
}

/// `grad KL(old || new)` (mean over agents) at `params`, where `new` is the policy at `params`.
fn kl_grad(
    l: &mut Learner,
    obs: &ObsBatch,
    params: &[f32],
    old: &PolicyEval,
    out: &mut [f32],
) -> Result<f32, UpdateError> {
    let new = policy_eval(l, obs, params)?;
    let mut d = vec![0f32; new.mu.len()];
    kl_mu_grad(&new.mu, &old.mu, variances(new.ls), &mut d);
    l.actor.backward_params(params, obs, &d, out)?;
    let r = l
        .actor
        .net
        .log_std_range()
        .ok_or(UpdateError::Missing("actor.log_std"))?;
    let (dls, kl) = kl_ls_grad(&new, old);
    out[r.start] += dls[0];
    out[r.start + 1] += dls[1];
    Ok(kl)
}

/// `exp(ls)^2` per action dimension: the policy's variances.
fn variances(ls: [f32; 2]) -> [f32; 2] {
    let s = [ls[0].exp(), ls[1].exp()];
    [s[0] * s[0], s[1] * s[1]]
}

/// The gradient of the mean KL(old || new) over the `B` agents w.r.t. the new means `mu`
/// `[B, 2]`: `d = (mu - mu_old) / v2 / B`, `v2` the new policy's [`variances`]. Twin of
/// `trpo_kl.wgsl` `kl_mu_grad` (the device path of the Fisher-vector products).
pub fn kl_mu_grad(mu: &[f32], mu_old: &[f32], v2: [f32; 2], d: &mut [f32]) {
    let b = (mu.len() / 2) as f32;
    for (i, (dm, (&mn, &mo))) in d.iter_mut().zip(mu.iter().zip(mu_old)).enumerate() {
        *dm = (mn - mo) / v2[i % 2] / b;
    }
}

/// The log-std part of `grad KL(old || new)` and the mean KL, summed over the agents in index
/// order (both paths: the device's Fisher-vector products read the means back for it).
fn kl_ls_grad(new: &PolicyEval, old: &PolicyEval) -> ([f32; 2], f32) {
    let b = (new.mu.len() / 2) as f32;
    let mut dls = [0f32; 2];
    let mut kl = 0f32;
    let (v2, s_old) = (variances(new.ls), [old.ls[0].exp(), old.ls[1].exp()]);
    for (i, (&mn, &mo)) in new.mu.iter().zip(&old.mu).enumerate() {
        let j = i % 2;
        let diff = mn - mo;
        let q = (s_old[j] * s_old[j] + diff * diff) / v2[j];
        dls[j] += (1.0 - q) / b;
        kl += (new.ls[j] - old.ls[j]) + 0.5 * q - 0.5;
    }
    (dls, kl / b)
}

/// Mean KL(old || new) and surrogate `mean A exp(logp_new - logp_old)` at `params`.
fn kl_and_surrogate(
    l: &mut Learner,
    obs: &ObsBatch,
    params: &[f32],
    old: &PolicyEval,
    act: &[f32],
    adv: &[f32],
) -> Result<(f32, f32), UpdateError> {
    let new = policy_eval(l, obs, params)?;
    Ok(kl_and_surrogate_of(&new, old, act, adv))
}

/// [`kl_and_surrogate`] of the policy `new` (its means on the subsample and log-std).
fn kl_and_surrogate_of(new: &PolicyEval, old: &PolicyEval, act: &[f32], adv: &[f32]) -> (f32, f32) {
    let b = adv.len();
    let (mut kl, mut sur) = (0f32, 0f32);
    for a in 0..b {
        let mut dlogp = 0f32;
        for j in 0..2 {
            let i = 2 * a + j;
            let (sn, so) = (new.ls[j].exp(), old.ls[j].exp());
            let diff = new.mu[i] - old.mu[i];
            kl += (new.ls[j] - old.ls[j]) + 0.5 * (so * so + diff * diff) / (sn * sn) - 0.5;
            let zn = (act[i] - new.mu[i]) / sn;
            let zo = (act[i] - old.mu[i]) / so;
            dlogp += -0.5 * zn * zn - new.ls[j] + 0.5 * zo * zo + old.ls[j];
        }
        sur += adv[a] * dlogp.exp();
    }
    (kl / b as f32, sur / b as f32)
}

/// Step fractions the backtracking line search tries: `scale 0.5^j`, `j < 10`.
const LINE_SEARCH_STEPS: i32 = 10;

/// Whether [`update`] groups its passes on the device (`train::algo::trpo::device`): the device is attached
/// (`Learner::use_device`) and batches of `slots` envs (the rollout, the last observations,
/// the subsample, the value minibatches) fit one storage binding per buffer (a larger one
/// takes the per-pass path, which cuts it into chunks).
pub fn fused_applies(l: &Learner, slots: usize) -> bool {
    l.fused_trpo
        .as_ref()
        .is_some_and(|f| f.lock().fits(&l.actor.net, &l.critic.net, slots))
}

fn device_err(e: crate::gpu::GpuError) -> UpdateError {
    UpdateError::Nn(crate::nn::NnError::Device(e.to_string()))
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(&x, &y)| x as f64 * y as f64).sum()
}

/// TRPO in the registry ([`super::Algo::imp`]).
pub struct Trpo;

impl Algorithm for Trpo {
    fn name(&self) -> &'static str {
        "trpo"
    }
    fn critics(&self) -> Critics {
        Critics::Value
    }
    fn stochastic(&self) -> bool {
        true
    }
    fn central_critic(&self) -> bool {
        false
    }
    fn penalty_scale(&self, _t: &TrainConfig, _stage: Stage) -> f32 {
        1.0
    }
    fn agents_per_update(&self, t: &TrainConfig, envs: usize, n: usize) -> usize {
        envs * t.rollout_slots as usize * n
    }
    fn use_device(&self, l: &mut Learner, ctx: &GpuContext, _nbr_critic: bool) {
        l.fused_trpo = Some(FusedPasses(Arc::new(Mutex::new(device::FusedTrpo::new(
            ctx,
        )))));
    }
    fn update(
        &self,
        l: &mut Learner,
        replay: &Replay,
        _batch: &mut Batch,
        _rng: &mut SplitMix64,
        c: &UpdateCtx,
        t: &TrainConfig,
    ) -> Result<Vec<Losses>, UpdateError> {
        Ok(vec![update(l, replay, c.p, c.envs, t)?])
    }
}

// ---- ALGO LOGIC ----

/// One TRPO iteration on the rollout in `replay` (slot-major: record `r * envs + e`): the
/// advantages, the value regression's submission (device), the surrogate's gradient, the
/// natural direction by conjugate gradient, the line search, and the value regression.
pub fn update(
    l: &mut Learner,
    replay: &Replay,
    p: &Params,
    envs: usize,
    t: &TrainConfig,
) -> Result<crate::train::Losses, UpdateError> {
    let mut ro = OnPolicyRollout::load(replay, p, envs, l.reward_factor());
    let (n, recs) = (replay.n, replay.len);
    let idx: Vec<usize> = (0..recs).collect();
    let r = l
        .actor
        .net
        .log_std_range()
        .ok_or(UpdateError::Missing("actor.log_std"))?;
    let theta = l.actor.p.clone();
    let routes = Routes::of(l, recs, envs);
    let mut adv = advantages(l, &routes, &ro, &theta, r.clone(), envs, t)?;

    // ---- value function regression, on the device ----
    // It does not depend on the policy's step: on the device (not with observation
    // normalisation, whose Adam steps on the host in the normalised parametrisation) every
    // step is submitted now, Adam there, and comes back with the surrogate's readback; the
    // host takes it after the line search, where the CPU path regresses.
    let mb = (t.batch_slots as usize).max(1);
    let order: Vec<usize> = (0..t.trpo_vf_epochs)
        .flat_map(|_| 0..idx.len().div_ceil(mb))
        .collect();
    let mut vf_targets = match &routes.vf {
        Some(dv) if !order.is_empty() => {
            let vr = ValueRegression {
                order: &order,
                targets: &[],
                returns: &adv.returns,
                chunks: idx.chunks(mb),
            };
            submit_value_regression(
                l,
                dv,
                routes.adv.is_none(),
                vr,
                (replay, p),
                &mut ro.scratch,
            )?
        }
        _ => Vec::new(),
    };

    let sub = Subsample::new(replay, p, &ro.act, &mut ro.scratch);
    let mut sur = surrogate_gradient(l, &routes, &ro, &theta, r.clone(), &mut adv, &sub, t)?;
    if routes.adv.is_some() {
        vf_targets = idx
            .chunks(mb)
            .map(|c| target_of(&adv.returns, c, n))
            .collect();
    }
    let sadv: Vec<f32> = sub
        .idx
        .iter()
        .flat_map(|&rr| adv.adv_n[rr * n..(rr + 1) * n].iter().copied())
        .collect();

    // ---- conjugate gradient: F x = g ----
    let (x, scale) = match sur.cg.take() {
        Some(xs) => xs,
        None => {
            let fisher = Fisher {
                dev: routes.dev.as_ref(),
                theta: &theta,
                sobs: &sub.obs,
                old: &sur.old,
                r: r.clone(),
                damping: t.trpo_damping as f32,
            };
            host_cg(&sur.g, t, |v| fisher.fvp(l, v))?
        }
    };
    let step = Step {
        theta: &theta,
        x: &x,
        scale,
        r: r.clone(),
    };
    let (accepted, sur0) = step.line_search(l, &routes, &sub, &sadv, &mut sur, t)?;

    // ---- value function regression ----
    let vr = ValueRegression {
        order: &order,
        targets: &vf_targets,
        returns: &adv.returns,
        chunks: idx.chunks(mb),
    };
    let vloss = regress_value(l, routes.vf.as_ref(), vr, (replay, p), t, &mut ro.scratch)?;
    l.updates += 1;
    Ok(vec![
        ("losses/value", vloss),
        ("charts/trpo_step", accepted),
        ("charts/trpo_surrogate", sur0),
    ])
}

type Dev = FusedPasses<device::FusedTrpo>;

/// Where the parts of one update run. The device groups the passes where it can
/// (`train::algo::trpo::device`; same maths, fewer readbacks).
struct Routes {
    /// The device's passes, when they fit.
    dev: Option<Dev>,
    /// The conjugate gradient's whole loop on the device (not with an explicit observation
    /// fold, whose passes read `to_theta(p)`, converted on the host): `F x`, the step's scale
    /// and every line-search candidate's means run in the surrogate's submission, `g` kept
    /// there, one readback for all (`gpu::trpo_cg`: f32 with fixed-order sums); else on the
    /// host in f64 dot products ([`host_cg`]).
    cg: Option<Dev>,
    /// The value regression on the device (not with observation normalisation, whose Adam
    /// steps on the host in the normalised parametrisation).
    vf: Option<Dev>,
    /// With both, GAE, the returns, the advantages' normalisation and the surrogate's dL/dmu
    /// run on the device too (`gpu::trpo_adv`, f32 fixed-order sums where the host's
    /// normalisation sums in f64): no readback of the rollout, one readback an iteration.
    adv: Option<Dev>,
}

impl Routes {
    fn of(l: &Learner, recs: usize, envs: usize) -> Self {
        let dev = fused_applies(l, recs.max(envs))
            .then(|| l.fused_trpo.clone())
            .flatten();
        let cg = dev.clone().filter(|_| !l.actor.folds_passes());
        let vf = dev.clone().filter(|_| l.critic.fold.is_none());
        let adv = cg.clone().filter(|_| vf.is_some());
        Self { dev, cg, vf, adv }
    }
}

/// The rollout's normalised advantages and returns (empty while they are on the device, until
/// the surrogate's readback) and, from the device's grouped rollout passes, the policy's means.
struct Advantages {
    adv_n: Vec<f32>,
    returns: Vec<f32>,
    mu_all: Option<Vec<f32>>,
}

/// The values of the rollout and of its bootstrap, and GAE(lambda) from them.
fn advantages(
    l: &mut Learner,
    routes: &Routes,
    ro: &OnPolicyRollout,
    theta: &[f32],
    r: std::ops::Range<usize>,
    envs: usize,
    t: &TrainConfig,
) -> Result<Advantages, UpdateError> {
    let n = ro.obs.n;
    let (mut v, mut v_last) = (Vec::new(), Vec::new());
    let mut mu_all = None;
    match (&routes.dev, &routes.adv) {
        (Some(_), Some(dv)) => {
            let (ap, cp) = (
                l.actor.pass_params(theta),
                l.critic.pass_params(&l.critic.p),
            );
            let (o, ol) = (l.actor.pass_obs(&ro.obs), l.critic.pass_obs(&ro.obs_last));
            let a = crate::train::algo::trpo::device::AdvInputs {
                rew: &ro.rew,
                done: &ro.done,
                act: &ro.act,
                envs,
                n,
                gamma: t.gamma,
                lambda: t.trpo_lambda,
                sig: [theta[r.start].exp(), theta[r.start + 1].exp()],
            };
            dv.lock()
                .rollout_adv(
                    (&l.actor.net, &l.critic.net),
                    (&ap, &cp),
                    ((&*o).into(), (&*ol).into()),
                    a,
                )
                .map_err(device_err)?;
            // On the device these come with the surrogate's readback.
            return Ok(Advantages {
                adv_n: Vec::new(),
                returns: Vec::new(),
                mu_all,
            });
        }
        (Some(d), None) => {
            // The rollout's three passes (the policy's means too) in one readback.
            let mut mu = Vec::new();
            let (ap, cp) = (
                l.actor.pass_params(theta),
                l.critic.pass_params(&l.critic.p),
            );
            let (o, ol) = (l.actor.pass_obs(&ro.obs), l.critic.pass_obs(&ro.obs_last));
            d.lock()
                .rollout(
                    (&l.actor.net, &l.critic.net),
                    (&ap, &cp),
                    ((&*o).into(), (&*ol).into()),
                    (&mut mu, &mut v, &mut v_last),
                )
                .map_err(device_err)?;
            mu_all = Some(mu);
        }
        (None, _) => {
            l.critic.forward(&ro.obs, None, &mut v)?;
            l.critic.forward(&ro.obs_last, None, &mut v_last)?;
        }
    }
    let adv = gae(
        &v,
        &v_last,
        &ro.rew,
        &ro.done,
        envs,
        n,
        t.gamma,
        t.trpo_lambda,
    );
    Ok(Advantages {
        returns: adv.iter().zip(&v).map(|(a, v)| a + v).collect(),
        adv_n: normalized(&adv),
        mu_all,
    })
}

/// Submits every step of the value regression to the device, Adam there (it comes back with
/// the surrogate's readback). Returns each chunk's targets when they are on the host (`host`),
/// else nothing: the device reads the returns from agent `chunk[0] * n` on.
fn submit_value_regression(
    l: &mut Learner,
    dv: &Dev,
    host: bool,
    vr: ValueRegression<'_>,
    (replay, p): (&Replay, &Params),
    scratch: &mut ObsScratch,
) -> Result<Vec<Vec<f32>>, UpdateError> {
    let (n, k) = (replay.n, replay.k);
    let chunks: Vec<(ObsBatch, usize, Option<Vec<f32>>)> = vr
        .chunks
        .map(|chunk| {
            let mut o = ObsBatch::new(chunk.len(), n, k);
            replay.build_obs(p, chunk, false, &mut o, scratch);
            let y = host.then(|| target_of(vr.returns, chunk, n));
            (o, chunk[0] * n, y)
        })
        .collect();
    let refs: Vec<_> = chunks
        .iter()
        .map(|(o, at, y)| {
            let y = y.as_deref().map_or(Targets::Returns(*at), Targets::Host);
            (o.into(), y)
        })
        .collect();
    dv.lock()
        .value_regression(&l.critic.net, &l.critic.p, &l.critic.adam, &refs, vr.order)
        .map_err(device_err)?;
    Ok(chunks.into_iter().filter_map(|(_, _, y)| y).collect())
}

/// The evenly strided subsample of records for `F v` and the line search.
struct Subsample {
    idx: Vec<usize>,
    obs: ObsBatch,
    act: Vec<f32>,
}

impl Subsample {
    fn new(replay: &Replay, p: &Params, act: &[f32], scratch: &mut ObsScratch) -> Self {
        let (n, k, recs) = (replay.n, replay.k, replay.len);
        let sub_recs = (FVP_AGENTS / n).clamp(1, recs);
        let stride = recs / sub_recs;
        let idx: Vec<usize> = (0..sub_recs).map(|i| i * stride).collect();
        let mut obs = ObsBatch::new(sub_recs, n, k);
        replay.build_obs(p, &idx, false, &mut obs, scratch);
        let act = idx
            .iter()
            .flat_map(|&rr| act[rr * n * 2..(rr + 1) * n * 2].iter().copied())
            .collect();
        Self { idx, obs, act }
    }
}

/// The surrogate's gradient `g` on all agents, the old policy on the subsample and, with the
/// device's conjugate gradient, its `(x, scale)` and the line-search candidates' means.
struct Surrogate {
    g: Vec<f32>,
    old: PolicyEval,
    cg: Option<(Vec<f32>, f32)>,
    mus: Vec<Vec<f32>>,
}

#[allow(clippy::too_many_arguments)]
fn surrogate_gradient(
    l: &mut Learner,
    routes: &Routes,
    ro: &OnPolicyRollout,
    theta: &[f32],
    r: std::ops::Range<usize>,
    adv: &mut Advantages,
    sub: &Subsample,
    t: &TrainConfig,
) -> Result<Surrogate, UpdateError> {
    let ls_theta = [theta[r.start], theta[r.start + 1]];
    let mut d = Vec::new();
    let mut dls = [0f32; 2];
    if routes.adv.is_none() {
        let old_all = match adv.mu_all.take() {
            Some(mu) => PolicyEval { mu, ls: ls_theta },
            None => policy_eval(l, &ro.obs, theta)?,
        };
        (d, dls) = surrogate_mu_grads(&old_all, &ro.act, &adv.adv_n);
    }
    let mut g = vec![0f32; theta.len()];
    let mut mus = Vec::new();
    let mut cg = None;
    let old = match (&routes.dev, &routes.cg) {
        (Some(_), Some(dv)) => {
            let c = crate::train::algo::trpo::device::CgConfig {
                iters: t.trpo_cg_iters as usize,
                damping: t.trpo_damping as f32,
                max_kl: t.trpo_max_kl as f32,
                cands: LINE_SEARCH_STEPS as usize,
            };
            let (mut mu, mut x) = (Vec::new(), Vec::new());
            let out = dv
                .lock()
                .surrogate_cg(
                    &l.actor.net,
                    (theta, routes.adv.is_none().then_some((&d[..], dls))),
                    (&sub.obs).into(),
                    c,
                    (&mut g, &mut mu),
                    (&mut x, &mut mus),
                )
                .map_err(device_err)?;
            cg = Some((x, out.scale));
            if routes.adv.is_some() {
                let a = dv.lock().adv_out().map_err(device_err)?;
                (adv.adv_n, adv.returns, dls) = (a.adv_n, a.returns, a.dls);
            }
            PolicyEval { mu, ls: ls_theta }
        }
        (Some(dv), None) => {
            // The backward of the rollout's forward and the subsample's means, one readback.
            let mut mu = Vec::new();
            let (tp, so) = (l.actor.pass_params(theta), l.actor.pass_obs(&sub.obs));
            dv.lock()
                .surrogate(&l.actor.net, &tp, &d, (&*so).into(), &mut g, &mut mu)
                .map_err(device_err)?;
            l.actor.pass_grads_to_params(&mut g);
            PolicyEval { mu, ls: ls_theta }
        }
        (None, _) => {
            l.actor.backward_params(theta, &ro.obs, &d, &mut g)?;
            policy_eval(l, &sub.obs, theta)?
        }
    };
    g[r.start] += dls[0];
    g[r.start + 1] += dls[1];
    if g.iter().any(|x| !x.is_finite()) {
        return Err(UpdateError::NonFinite("grad.actor (surrogate)".into()));
    }
    Ok(Surrogate { g, old, cg, mus })
}

/// Fisher-vector products on the subsample, as central finite differences of the KL gradient.
struct Fisher<'a> {
    dev: Option<&'a Dev>,
    theta: &'a [f32],
    sobs: &'a ObsBatch,
    old: &'a PolicyEval,
    r: std::ops::Range<usize>,
    damping: f32,
}

impl Fisher<'_> {
    fn ls_of(&self, p: &[f32]) -> [f32; 2] {
        [p[self.r.start], p[self.r.start + 1]]
    }

    /// Both KL gradients of a product: on the device one submission and one readback (the
    /// log-std part added here from the means it reads back), else two forwards and backwards.
    fn kl_pair(
        &self,
        l: &mut Learner,
        (plus, minus): (&[f32], &[f32]),
        gp: &mut Vec<f32>,
        gm: &mut Vec<f32>,
    ) -> Result<(), UpdateError> {
        match self.dev {
            Some(dv) => {
                let (pp, pn) = (l.actor.pass_params(plus), l.actor.pass_params(minus));
                let (mut mp, mut mn) = (Vec::new(), Vec::new());
                let v2 = [variances(self.ls_of(plus)), variances(self.ls_of(minus))];
                dv.lock()
                    .kl_grads(&l.actor.net, [&pp, &pn], v2, [gp, gm], [&mut mp, &mut mn])
                    .map_err(device_err)?;
                for (g, (mu, at)) in [(gp, (mp, plus)), (gm, (mn, minus))] {
                    l.actor.pass_grads_to_params(g);
                    let new = PolicyEval {
                        mu,
                        ls: self.ls_of(at),
                    };
                    let (dls, _) = kl_ls_grad(&new, self.old);
                    g[self.r.start] += dls[0];
                    g[self.r.start + 1] += dls[1];
                }
            }
            None => {
                kl_grad(l, self.sobs, plus, self.old, gp)?;
                kl_grad(l, self.sobs, minus, self.old, gm)?;
            }
        }
        Ok(())
    }

    /// `F v`, damped.
    fn fvp(&self, l: &mut Learner, vv: &[f32]) -> Result<Vec<f32>, UpdateError> {
        let vn = dot(vv, vv).sqrt().max(1e-12) as f32;
        let h = 1e-2 / vn;
        let mut plus = self.theta.to_vec();
        let mut minus = self.theta.to_vec();
        for ((pp, mm), &x) in plus.iter_mut().zip(minus.iter_mut()).zip(vv) {
            *pp += h * x;
            *mm -= h * x;
        }
        let mut gp = vec![0f32; self.theta.len()];
        let mut gm = vec![0f32; self.theta.len()];
        self.kl_pair(l, (&plus, &minus), &mut gp, &mut gm)?;
        Ok(gp
            .iter()
            .zip(&gm)
            .zip(vv)
            .map(|((a, b), &x)| (a - b) / (2.0 * h) + self.damping * x)
            .collect())
    }
}

/// The natural step `scale x` from `theta`, halved until it is accepted.
struct Step<'a> {
    theta: &'a [f32],
    x: &'a [f32],
    scale: f32,
    r: std::ops::Range<usize>,
}

impl Step<'_> {
    fn candidate(&self, j: i32) -> Vec<f32> {
        let f = self.scale * 0.5f32.powi(j);
        self.theta
            .iter()
            .zip(self.x)
            .map(|(&p, &d)| p + f * d)
            .collect()
    }

    /// The backtracking line search: the first candidate within 1.5 `max_kl` whose surrogate
    /// improves becomes the actor. Returns the accepted step's factor (0 if none) and the
    /// surrogate at `theta`.
    fn line_search(
        &self,
        l: &mut Learner,
        routes: &Routes,
        sub: &Subsample,
        sadv: &[f32],
        sur: &mut Surrogate,
        t: &TrainConfig,
    ) -> Result<(f32, f32), UpdateError> {
        let r = &self.r;
        // On the device every candidate's means come back together (the host then tries them
        // in order, as below; with the loop on the device they came with `x`); `theta`'s are
        // the subsample's, already here.
        let old = &sur.old;
        let sur0 = match &routes.dev {
            Some(dv) => {
                if routes.cg.is_none() {
                    let cands: Vec<Vec<f32>> = (0..LINE_SEARCH_STEPS)
                        .map(|j| l.actor.pass_params(&self.candidate(j)).into_owned())
                        .collect();
                    let so = l.actor.pass_obs(&sub.obs);
                    dv.lock()
                        .candidates(&l.actor.net, &cands, (&*so).into(), &mut sur.mus)
                        .map_err(device_err)?;
                }
                kl_and_surrogate_of(old, old, &sub.act, sadv).1
            }
            None => kl_and_surrogate(l, &sub.obs, self.theta, old, &sub.act, sadv)?.1,
        };
        for j in 0..LINE_SEARCH_STEPS {
            let f = self.scale * 0.5f32.powi(j);
            let cand = self.candidate(j);
            let (kl, s) = match sur.mus.get_mut(j as usize) {
                Some(mu) => {
                    let new = PolicyEval {
                        mu: std::mem::take(mu),
                        ls: [cand[r.start], cand[r.start + 1]],
                    };
                    kl_and_surrogate_of(&new, old, &sub.act, sadv)
                }
                None => kl_and_surrogate(l, &sub.obs, &cand, old, &sub.act, sadv)?,
            };
            if kl.is_finite() && s.is_finite() && kl <= 1.5 * t.trpo_max_kl as f32 && s > sur0 {
                l.actor.p = cand;
                for v in &mut l.actor.p[r.clone()] {
                    *v = v.clamp(LOG_STD_MIN, LOG_STD_MAX);
                }
                return Ok((f, sur0));
            }
        }
        Ok((0.0, sur0))
    }
}

/// The conjugate gradient on the host: `x` with `F x = g` after at most `trpo_cg_iters`
/// iterations (f64 dot products), and the step's scale `sqrt(2 max_kl / x' F x)`; `fvp`:
/// `v -> F v` (damped).
fn host_cg(
    g: &[f32],
    t: &TrainConfig,
    mut fvp: impl FnMut(&[f32]) -> Result<Vec<f32>, UpdateError>,
) -> Result<(Vec<f32>, f32), UpdateError> {
    let mut x = vec![0f32; g.len()];
    let mut res = g.to_vec();
    let mut dir = g.to_vec();
    let mut rr = dot(&res, &res);
    for _ in 0..t.trpo_cg_iters {
        if rr < 1e-12 {
            break;
        }
        let fd = fvp(&dir)?;
        let alpha = (rr / dot(&dir, &fd).max(1e-12)) as f32;
        for i in 0..x.len() {
            x[i] += alpha * dir[i];
            res[i] -= alpha * fd[i];
        }
        let rr2 = dot(&res, &res);
        let beta = (rr2 / rr) as f32;
        for i in 0..dir.len() {
            dir[i] = res[i] + beta * dir[i];
        }
        rr = rr2;
    }
    let fx = fvp(&x)?;
    let shs = dot(&x, &fx).max(1e-12);
    Ok((x, (2.0 * t.trpo_max_kl / shs).sqrt() as f32))
}

/// The surrogate's gradient on all agents w.r.t. the policy's means (`d`, divided by the agent
/// count) and its two log-stds (`dls`), at the rollout policy `old_all` with the normalised
/// advantages `adv_n`.
fn surrogate_mu_grads(old_all: &PolicyEval, act: &[f32], adv_n: &[f32]) -> (Vec<f32>, [f32; 2]) {
    let b = adv_n.len() as f32;
    let (s0, s1) = (old_all.ls[0].exp(), old_all.ls[1].exp());
    let sig = [s0, s1];
    let mut d = vec![0f32; old_all.mu.len()];
    let mut dls = [0f32; 2];
    for (i, dm) in d.iter_mut().enumerate() {
        let j = i % 2;
        let z = (act[i] - old_all.mu[i]) / sig[j];
        let a = adv_n[i / 2];
        *dm = a * z / sig[j] / b;
        dls[j] += a * (z * z - 1.0) / b;
    }
    (d, dls)
}

/// The value regression's inputs: the step order over the chunks (each a minibatch of rollout
/// records; `trpo_vf_epochs` passes), the device path's targets per chunk, the returns.
struct ValueRegression<'a> {
    order: &'a [usize],
    targets: &'a [Vec<f32>],
    returns: &'a [f32],
    chunks: std::slice::Chunks<'a, usize>,
}

/// `trpo_vf_epochs` epochs of value regression onto the returns: taken from the device when
/// `vf_dev` ran it there (submitted before the line search), else stepped here. Returns the mean
/// loss of its steps, summed in step and agent order on both paths.
fn regress_value(
    l: &mut Learner,
    vf_dev: Option<&FusedPasses<device::FusedTrpo>>,
    v: ValueRegression,
    (replay, p): (&Replay, &Params),
    t: &TrainConfig,
    scratch: &mut ObsScratch,
) -> Result<f32, UpdateError> {
    let n = replay.n;
    let mut vloss = 0f32;
    let mut nb = 0f32;
    let mut mobs = ObsBatch::default();
    // The logged loss, summed in step and agent order on both paths.
    let sq_err = |out: &[f32], target: &[f32], vloss: &mut f32| {
        let bn = out.len() as f32;
        for (&o, &y) in out.iter().zip(target) {
            *vloss += (o - y) * (o - y) / bn;
        }
    };
    if let (Some(dv), false) = (vf_dev, v.order.is_empty()) {
        let out = dv.lock().value_out().map_err(device_err)?;
        for (o, &c) in out.outs.iter().zip(v.order) {
            sq_err(o, &v.targets[c], &mut vloss);
            nb += 1.0;
        }
        l.critic.grads = out.grads;
        if let Some(tn) = bad_grad_tensor(&l.critic) {
            return Err(UpdateError::NonFinite(tn));
        }
        if out.p.iter().any(|x| !x.is_finite()) {
            return Err(UpdateError::NonFinite("value (device regression)".into()));
        }
        l.critic.p = out.p;
        l.critic.adam.m = out.m;
        l.critic.adam.v = out.v;
        l.critic.adam.t += v.order.len() as u64;
    } else {
        for _ in 0..t.trpo_vf_epochs {
            for chunk in v.chunks.clone() {
                if mobs.envs != chunk.len() {
                    mobs = ObsBatch::new(chunk.len(), n, replay.k);
                }
                replay.build_obs(p, chunk, false, &mut mobs, scratch);
                let target = target_of(v.returns, chunk, n);
                let mut out = Vec::new();
                l.critic.forward(&mobs, None, &mut out)?;
                sq_err(&out, &target, &mut vloss);
                let mut dv = Vec::new();
                crate::train::algo::common::offpolicy::mse_grad(&out, &target, &mut dv);
                l.critic.backward(&mobs, None, &dv, None)?;
                if let Some(tn) = bad_grad_tensor(&l.critic) {
                    return Err(UpdateError::NonFinite(tn));
                }
                l.critic.step();
                nb += 1.0;
            }
        }
    }
    Ok(vloss / nb.max(1.0))
}

/// The returns of `chunk`'s records, agent by agent: a value regression's targets.
fn target_of(returns: &[f32], chunk: &[usize], n: usize) -> Vec<f32> {
    chunk
        .iter()
        .flat_map(|&rr| returns[rr * n..(rr + 1) * n].iter().copied())
        .collect()
}
