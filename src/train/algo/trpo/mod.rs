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

/// One TRPO iteration on the rollout in `replay` (slot-major: record `r * envs + e`).
pub fn update(
    l: &mut Learner,
    replay: &Replay,
    p: &Params,
    envs: usize,
    t: &TrainConfig,
) -> Result<crate::train::Losses, UpdateError> {
    let OnPolicyRollout {
        obs,
        obs_last,
        act,
        rew,
        done,
        mut scratch,
    } = OnPolicyRollout::load(replay, p, envs, l.reward_factor());
    let (n, k, recs) = (replay.n, replay.k, replay.len);
    let idx: Vec<usize> = (0..recs).collect();
    let r = l
        .actor
        .net
        .log_std_range()
        .ok_or(UpdateError::Missing("actor.log_std"))?;
    let theta = l.actor.p.clone();
    // The device groups the passes where it can (`train::algo::trpo::device`; same maths, fewer readbacks).
    let dev = fused_applies(l, recs.max(envs))
        .then(|| l.fused_trpo.clone())
        .flatten();
    // On the device (not with an explicit observation fold, whose passes read `to_theta(p)`,
    // converted on the host) the conjugate gradient's whole loop, `F x`, the step's scale and
    // every line-search candidate's means run in the surrogate's submission, `g` kept there,
    // one readback for all (`train::algo::trpo::device`, `gpu::trpo_cg`: f32 with fixed-order sums); here
    // in f64 dot products, below.
    let cg_dev = dev.as_ref().filter(|_| !l.actor.folds_passes());
    // The value regression on the device (not with observation normalisation, whose Adam
    // steps on the host in the normalised parametrisation).
    let vf_dev = dev.as_ref().filter(|_| l.critic.fold.is_none());
    // With both, GAE, the returns, the advantages' normalisation and the surrogate's dL/dmu
    // run on the device too (`gpu::trpo_adv`, f32 fixed-order sums where the host's
    // normalisation sums in f64): no readback of the rollout, one readback an iteration.
    let adv_dev = cg_dev.filter(|_| vf_dev.is_some());
    // ---- advantages (GAE) ----
    let mut v = Vec::new();
    let mut v_last = Vec::new();
    let mut mu_all = None;
    match (&dev, adv_dev) {
        (Some(_), Some(dv)) => {
            let (ap, cp) = (
                l.actor.pass_params(&theta),
                l.critic.pass_params(&l.critic.p),
            );
            let (o, ol) = (l.actor.pass_obs(&obs), l.critic.pass_obs(&obs_last));
            let a = crate::train::algo::trpo::device::AdvInputs {
                rew: &rew,
                done: &done,
                act: &act,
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
        }
        (Some(d), None) => {
            // The rollout's three passes (the policy's means too) in one readback.
            let mut mu = Vec::new();
            let (ap, cp) = (
                l.actor.pass_params(&theta),
                l.critic.pass_params(&l.critic.p),
            );
            let (o, ol) = (l.actor.pass_obs(&obs), l.critic.pass_obs(&obs_last));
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
            l.critic.forward(&obs, None, &mut v)?;
            l.critic.forward(&obs_last, None, &mut v_last)?;
        }
    }
    // On the device these come with the surrogate's readback, below.
    let (mut adv_n, mut returns) = (Vec::new(), Vec::new());
    if adv_dev.is_none() {
        let adv = gae(&v, &v_last, &rew, &done, envs, n, t.gamma, t.trpo_lambda);
        returns = adv.iter().zip(&v).map(|(a, v)| a + v).collect();
        adv_n = normalized(&adv);
    }

    // ---- value function regression, on the device ----
    // It does not depend on the policy's step: on the device (not with observation
    // normalisation, whose Adam steps on the host in the normalised parametrisation) every
    // step is submitted now, Adam there, and comes back with the surrogate's readback; the
    // host takes it after the line search, where the CPU path regresses.
    let mb = (t.batch_slots as usize).max(1);
    let order: Vec<usize> = (0..t.trpo_vf_epochs)
        .flat_map(|_| 0..idx.len().div_ceil(mb))
        .collect();
    let mut vf_targets = Vec::new();
    if let (Some(dv), false) = (vf_dev, order.is_empty()) {
        // Each chunk's observations, its first agent and, when the returns are on the host,
        // its targets (else the device reads the returns from agent `chunk[0] * n` on).
        let chunks: Vec<(ObsBatch, usize, Option<Vec<f32>>)> = idx
            .chunks(mb)
            .map(|chunk| {
                let mut o = ObsBatch::new(chunk.len(), n, k);
                replay.build_obs(p, chunk, false, &mut o, &mut scratch);
                let y = adv_dev.is_none().then(|| target_of(&returns, chunk, n));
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
            .value_regression(&l.critic.net, &l.critic.p, &l.critic.adam, &refs, &order)
            .map_err(device_err)?;
        vf_targets = chunks.into_iter().filter_map(|(_, _, y)| y).collect();
    }

    // ---- subsample for F v and the line search ----
    let sub_recs = (FVP_AGENTS / n).clamp(1, recs);
    let stride = recs / sub_recs;
    let sidx: Vec<usize> = (0..sub_recs).map(|i| i * stride).collect();
    let mut sobs = ObsBatch::new(sub_recs, n, k);
    replay.build_obs(p, &sidx, false, &mut sobs, &mut scratch);
    let sact: Vec<f32> = sidx
        .iter()
        .flat_map(|&rr| act[rr * n * 2..(rr + 1) * n * 2].iter().copied())
        .collect();

    // ---- surrogate gradient on all agents ----
    let ls_theta = [theta[r.start], theta[r.start + 1]];
    let mut d = Vec::new();
    let mut dls = [0f32; 2];
    if adv_dev.is_none() {
        let old_all = match mu_all {
            Some(mu) => PolicyEval { mu, ls: ls_theta },
            None => policy_eval(l, &obs, &theta)?,
        };
        (d, dls) = surrogate_mu_grads(&old_all, &act, &adv_n);
    }
    let mut g = vec![0f32; theta.len()];
    let mut dev_mus = Vec::new();
    let mut dev_cg = None;
    let old_sub = match (&dev, cg_dev) {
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
                    (&theta, adv_dev.is_none().then_some((&d[..], dls))),
                    (&sobs).into(),
                    c,
                    (&mut g, &mut mu),
                    (&mut x, &mut dev_mus),
                )
                .map_err(device_err)?;
            dev_cg = Some((x, out.scale));
            if adv_dev.is_some() {
                let a = dv.lock().adv_out().map_err(device_err)?;
                (adv_n, returns, dls) = (a.adv_n, a.returns, a.dls);
                vf_targets = idx.chunks(mb).map(|c| target_of(&returns, c, n)).collect();
            }
            PolicyEval { mu, ls: ls_theta }
        }
        (Some(dv), None) => {
            // The backward of the rollout's forward and the subsample's means, one readback.
            let mut mu = Vec::new();
            let (tp, so) = (l.actor.pass_params(&theta), l.actor.pass_obs(&sobs));
            dv.lock()
                .surrogate(&l.actor.net, &tp, &d, (&*so).into(), &mut g, &mut mu)
                .map_err(device_err)?;
            l.actor.pass_grads_to_params(&mut g);
            PolicyEval { mu, ls: ls_theta }
        }
        (None, _) => {
            l.actor.backward_params(&theta, &obs, &d, &mut g)?;
            policy_eval(l, &sobs, &theta)?
        }
    };
    g[r.start] += dls[0];
    g[r.start + 1] += dls[1];
    let sadv: Vec<f32> = sidx
        .iter()
        .flat_map(|&rr| adv_n[rr * n..(rr + 1) * n].iter().copied())
        .collect();
    if g.iter().any(|x| !x.is_finite()) {
        return Err(UpdateError::NonFinite("grad.actor (surrogate)".into()));
    }
    let damping = t.trpo_damping as f32;
    let ls_of = |p: &[f32]| [p[r.start], p[r.start + 1]];
    // Both KL gradients of a product: on the device one submission and one readback (the
    // log-std part added here from the means it reads back), else two forwards and backwards.
    let kl_pair = |l: &mut Learner,
                   (plus, minus): (&[f32], &[f32]),
                   gp: &mut Vec<f32>,
                   gm: &mut Vec<f32>|
     -> Result<(), UpdateError> {
        match &dev {
            Some(dv) => {
                let (pp, pn) = (l.actor.pass_params(plus), l.actor.pass_params(minus));
                let (mut mp, mut mn) = (Vec::new(), Vec::new());
                let v2 = [variances(ls_of(plus)), variances(ls_of(minus))];
                dv.lock()
                    .kl_grads(&l.actor.net, [&pp, &pn], v2, [gp, gm], [&mut mp, &mut mn])
                    .map_err(device_err)?;
                for (g, (mu, at)) in [(gp, (mp, plus)), (gm, (mn, minus))] {
                    l.actor.pass_grads_to_params(g);
                    let (dls, _) = kl_ls_grad(&PolicyEval { mu, ls: ls_of(at) }, &old_sub);
                    g[r.start] += dls[0];
                    g[r.start + 1] += dls[1];
                }
            }
            None => {
                kl_grad(l, &sobs, plus, &old_sub, gp)?;
                kl_grad(l, &sobs, minus, &old_sub, gm)?;
            }
        }
        Ok(())
    };
    let fvp = |l: &mut Learner, vv: &[f32]| -> Result<Vec<f32>, UpdateError> {
        let vn = dot(vv, vv).sqrt().max(1e-12) as f32;
        let h = 1e-2 / vn;
        let mut plus = theta.clone();
        let mut minus = theta.clone();
        for ((pp, mm), &x) in plus.iter_mut().zip(minus.iter_mut()).zip(vv) {
            *pp += h * x;
            *mm -= h * x;
        }
        let mut gp = vec![0f32; theta.len()];
        let mut gm = vec![0f32; theta.len()];
        kl_pair(l, (&plus, &minus), &mut gp, &mut gm)?;
        Ok(gp
            .iter()
            .zip(&gm)
            .zip(vv)
            .map(|((a, b), &x)| (a - b) / (2.0 * h) + damping * x)
            .collect())
    };
    // ---- conjugate gradient: F x = g ----
    let (x, scale) = match dev_cg {
        Some(xs) => xs,
        None => host_cg(&g, t, |v| fvp(l, v))?,
    };
    // ---- backtracking line search ----
    let cand_at = |j: i32| -> Vec<f32> {
        let f = scale * 0.5f32.powi(j);
        theta.iter().zip(&x).map(|(&p, &d)| p + f * d).collect()
    };
    // On the device every candidate's means come back together (the host then tries them in
    // order, as below; with the loop on the device they came with `x`); `theta`'s are the
    // subsample's, already here.
    let sur0 = match &dev {
        Some(dv) => {
            if cg_dev.is_none() {
                let cands: Vec<Vec<f32>> = (0..LINE_SEARCH_STEPS)
                    .map(|j| l.actor.pass_params(&cand_at(j)).into_owned())
                    .collect();
                let so = l.actor.pass_obs(&sobs);
                dv.lock()
                    .candidates(&l.actor.net, &cands, (&*so).into(), &mut dev_mus)
                    .map_err(device_err)?;
            }
            kl_and_surrogate_of(&old_sub, &old_sub, &sact, &sadv).1
        }
        None => kl_and_surrogate(l, &sobs, &theta, &old_sub, &sact, &sadv)?.1,
    };
    let mut accepted = 0f32;
    for j in 0..LINE_SEARCH_STEPS {
        let f = scale * 0.5f32.powi(j);
        let cand = cand_at(j);
        let (kl, sur) = match dev_mus.get_mut(j as usize) {
            Some(mu) => {
                let new = PolicyEval {
                    mu: std::mem::take(mu),
                    ls: [cand[r.start], cand[r.start + 1]],
                };
                kl_and_surrogate_of(&new, &old_sub, &sact, &sadv)
            }
            None => kl_and_surrogate(l, &sobs, &cand, &old_sub, &sact, &sadv)?,
        };
        if kl.is_finite() && sur.is_finite() && kl <= 1.5 * t.trpo_max_kl as f32 && sur > sur0 {
            l.actor.p = cand;
            for v in &mut l.actor.p[r.clone()] {
                *v = v.clamp(LOG_STD_MIN, LOG_STD_MAX);
            }
            accepted = f;
            break;
        }
    }
    // ---- value function regression ----
    let vr = ValueRegression {
        order: &order,
        targets: &vf_targets,
        returns: &returns,
        chunks: idx.chunks(mb),
    };
    let vloss = regress_value(l, vf_dev, vr, (replay, p), t, &mut scratch)?;
    l.updates += 1;
    Ok(vec![
        ("losses/value", vloss),
        ("charts/trpo_step", accepted),
        ("charts/trpo_surrogate", sur0),
    ])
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
