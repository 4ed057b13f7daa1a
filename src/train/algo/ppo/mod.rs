//! PPO (Schulman et al. 2017) with parameter sharing in the MAPPO style (Yu et al. 2022): one
//! Gaussian actor (mean = the actor's `tanh` output, state-independent `actor.log_std`) and one
//! value function `V(s)` (the critic slot), both shared by every UAV; each UAV's slot is one
//! sample. CleanRL's `ppo_continuous_action.py` is the model for the details.
//!
//! One update per iteration on the fresh rollout (`rollout_slots` slots of every env, slot-major
//! in the replay: record `r * envs + e`):
//! 1. the rollout policy's log-probabilities and the value function's predictions;
//! 2. GAE(lambda) advantages and returns, with value normalisation (a running mean / std of the
//!    returns, [`RunningStat`]; the value network predicts normalised returns; its last layer is
//!    rescaled when the statistics move, PopArt's output preservation, [`preserve_outputs`]);
//!    With `train.central_value` the value function reads the global state
//!    ([`ObsBatch::globalized`]: every UAV and PoI visible), the actor its local observation;
//! 3. `ppo_epochs` epochs over `ppo_minibatches` shuffled minibatches: the clipped surrogate with
//!    advantages normalised over the whole batch (with `ppo_slot_baseline` each slot's mean
//!    taken out first, [`center_per_slot`]), an entropy bonus, the value loss (optionally
//!    clipped around the rollout's prediction), each network one Adam step per minibatch with the
//!    global-norm clip of `train.grad_clip`; the learning rates anneal linearly to 0 over the run
//!    when `ppo_anneal_lr`; an epoch loop stops early once the approximate KL passes
//!    `ppo_target_kl` (0 = never).
//!
//! With `--backend gpu` each minibatch step runs fused on the device where it can
//! ([`fused_applies`]): both networks' passes and the losses' gradients in one submission and
//! one readback (`train::algo::ppo::device`; pass by pass it is four), the rollout's three passes of step 1
//! in one more; [`surrogate_grads`] and [`value_grads`] are the CPU twins of its
//! `ppo_loss.wgsl` kernels, and the CPU path below uses them too.

pub mod device;

use crate::config::{TrainConfig, PPO_LAMBDA_MAX, PPO_LAMBDA_MIN};
use crate::env::{ObsBatch, Params};
use crate::gpu::ppo_loss::SURROGATE_STATS;
use crate::gpu::GpuContext;
use crate::nn::NnError;
use crate::train::agent::FusedPasses;
use crate::train::agent::{bad_grad_tensor, Learner};
use crate::train::algo::common::onpolicy::{
    center_per_slot, gae, mean_var, normalized, OnPolicyRollout,
};
use crate::train::algo::common::{LOG_STD_MAX, LOG_STD_MIN};
use crate::train::algo::ppo::device::MinibatchInputs;
use crate::train::algo::{Algorithm, Critics, UpdateCtx};
use crate::train::batch::Batch;
use crate::train::profile::{span, Phase};
use crate::train::replay::Replay;
use crate::train::rng::SplitMix64;
use crate::train::Losses;
use crate::train::Stage;
use crate::train::UpdateError;
use std::sync::{Arc, Mutex};

pub use crate::train::normalize::RunningStat;

const LN_2PI: f32 = 1.837_877_1;

/// PopArt's output preservation (van Hasselt et al. 2016): after the statistics move from `old`
/// to `new`, rescales the value network's last layer so that its denormalised outputs are
/// unchanged (`w' = w s_old / s_new`, `b' = (s_old b + m_old - m_new) / s_new`). Without it a
/// pre-trained value function (fitted to raw returns) read through fresh statistics feeds its
/// error back into the returns and the statistics run away.
pub fn preserve_outputs(
    l: &mut Learner,
    old: RunningStat,
    new: RunningStat,
) -> Result<(), UpdateError> {
    let pre = &l.critic.net.prefix;
    let (w, b) = (
        l.critic
            .net
            .table
            .get(&format!("{pre}.fc2.weight"))
            .map(|e| e.range()),
        l.critic
            .net
            .table
            .get(&format!("{pre}.fc2.bias"))
            .map(|e| e.range()),
    );
    let (Some(w), Some(b)) = (w, b) else {
        return Err(UpdateError::Missing("value.fc2"));
    };
    let (so, sn) = (old.std(), new.std());
    let (mo, mn) = (old.center(), new.center());
    for v in &mut l.critic.p[w] {
        *v = (*v as f64 * so / sn) as f32;
    }
    for v in &mut l.critic.p[b] {
        *v = ((so * *v as f64 + mo - mn) / sn) as f32;
    }
    Ok(())
}

/// Log-density of the diagonal Gaussian policy for one agent's two actions.
#[inline]
fn log_prob(act: &[f32], mu: &[f32], ls: [f32; 2]) -> f32 {
    let mut lp = 0f32;
    for j in 0..2 {
        let z = (act[j] - mu[j]) / ls[j].exp();
        lp += -0.5 * z * z - ls[j] - 0.5 * LN_2PI;
    }
    lp
}

/// One agent's clipped surrogate loss `-min(r A, clip(r, 1 - c, 1 + c) A)`, `r` the probability
/// ratio of its action under the current policy `(mu, exp(ls))` to the rollout's `logp_old`, and
/// the loss's gradient with respect to `mu` and `ls`.
#[derive(Debug, Clone, Copy)]
pub struct Surrogate {
    pub loss: f32,
    pub d_mu: [f32; 2],
    pub d_ls: [f32; 2],
    /// `(r - 1) - ln r`, the low-variance KL estimate (Schulman's k3).
    pub approx_kl: f32,
    /// The ratio is outside `[1 - c, 1 + c]`.
    pub clipped: bool,
}

pub fn clipped_surrogate(
    act: &[f32],
    mu: &[f32],
    ls: [f32; 2],
    logp_old: f32,
    adv: f32,
    clip: f32,
) -> Surrogate {
    let lr = log_prob(act, mu, ls) - logp_old;
    let ratio = lr.exp();
    let s1 = ratio * adv;
    let s2 = ratio.clamp(1.0 - clip, 1.0 + clip) * adv;
    let inside = (ratio - 1.0).abs() <= clip;
    let (mut d_mu, mut d_ls) = ([0f32; 2], [0f32; 2]);
    // The min picks the unclipped term (or both are equal inside the range): its gradient is
    // d(-r A) = -r A d(log p), with d log p / d mu_j = z_j / sigma_j and
    // d log p / d ls_j = z_j^2 - 1. A clipped minimum has no gradient.
    if s1 <= s2 || inside {
        for j in 0..2 {
            let sig = ls[j].exp();
            let z = (act[j] - mu[j]) / sig;
            d_mu[j] = -s1 * z / sig;
            d_ls[j] = -s1 * (z * z - 1.0);
        }
    }
    Surrogate {
        loss: -s1.min(s2),
        d_mu,
        d_ls,
        approx_kl: (ratio - 1.0) - lr,
        clipped: !inside,
    }
}

/// CPU twin of `ppo_loss.wgsl` `surrogate` over a minibatch of `B = logp_old.len()` agents
/// (actions and means `[B, 2]`): `d_mu = dL/dmu / B` (the actor's output gradient) and the
/// per-agent stats `[B, 5]`: loss, approx KL, clipped (0 / 1), `d_ls / B` (2).
#[allow(clippy::too_many_arguments)]
pub fn surrogate_grads(
    act: &[f32],
    mu: &[f32],
    ls: [f32; 2],
    logp_old: &[f32],
    adv: &[f32],
    clip: f32,
    d_mu: &mut [f32],
    stats: &mut [f32],
) {
    let b = logp_old.len() as f32;
    surrogate_grads_of(b, act, mu, ls, logp_old, adv, clip, d_mu, stats)
}

/// [`surrogate_grads`] of a part of a minibatch of `b` agents (the slices are the part's).
#[allow(clippy::too_many_arguments)]
fn surrogate_grads_of(
    b: f32,
    act: &[f32],
    mu: &[f32],
    ls: [f32; 2],
    logp_old: &[f32],
    adv: &[f32],
    clip: f32,
    d_mu: &mut [f32],
    stats: &mut [f32],
) {
    for i in 0..logp_old.len() {
        let s = clipped_surrogate(
            &act[2 * i..2 * i + 2],
            &mu[2 * i..2 * i + 2],
            ls,
            logp_old[i],
            adv[i],
            clip,
        );
        for j in 0..2 {
            d_mu[2 * i + j] = s.d_mu[j] / b;
        }
        stats[SURROGATE_STATS * i..SURROGATE_STATS * (i + 1)].copy_from_slice(&[
            s.loss,
            s.approx_kl,
            f32::from(u8::from(s.clipped)),
            s.d_ls[0] / b,
            s.d_ls[1] / b,
        ]);
    }
}

/// CPU twin of `ppo_loss.wgsl` `value_grad` over `B = v.len()` agents: the value loss `0.5
/// e^2`, `e = v - target` (with `value_clip > 0` the clipped prediction around `centre` where
/// its loss is the larger; no gradient where the prediction is clipped): `d_v = dL/dv / B`
/// and `sq = e^2`.
pub fn value_grads(
    v: &[f32],
    target: &[f32],
    centre: &[f32],
    value_clip: f32,
    d_v: &mut [f32],
    sq: &mut [f32],
) {
    value_grads_of(v.len() as f32, v, target, centre, value_clip, d_v, sq)
}

/// [`value_grads`] of a part of a minibatch of `b` agents (the slices are the part's).
fn value_grads_of(
    b: f32,
    v: &[f32],
    target: &[f32],
    centre: &[f32],
    value_clip: f32,
    d_v: &mut [f32],
    sq: &mut [f32],
) {
    for i in 0..v.len() {
        let (o, y) = (v[i], target[i]);
        let e1 = o - y;
        if value_clip > 0.0 {
            let c = centre[i];
            let oc = c + (o - c).clamp(-value_clip, value_clip);
            let e2 = oc - y;
            if e2 * e2 > e1 * e1 {
                sq[i] = e2 * e2;
                let inside = (o - c).abs() <= value_clip;
                d_v[i] = if inside { e2 / b } else { 0.0 };
                continue;
            }
        }
        sq[i] = e1 * e1;
        d_v[i] = e1 / b;
    }
}

/// The minibatch's surrogate sums over the per-agent stats of [`surrogate_grads`] in agent
/// order (both paths): loss, approx KL and clipped count in f64, the log-std gradient in f32.
fn surrogate_sums(stats: &[f32]) -> (f64, f64, f64, [f32; 2]) {
    let (mut pg, mut kl, mut cf, mut dls) = (0f64, 0f64, 0f64, [0f32; 2]);
    for s in stats.chunks_exact(SURROGATE_STATS) {
        pg += s[0] as f64;
        kl += s[1] as f64;
        cf += s[2] as f64;
        dls[0] += s[3];
        dls[1] += s[4];
    }
    (pg, kl, cf, dls)
}

/// `v[rr * per + ..]` of every record `rr` of `chunk`, `per` values a record, in chunk order,
/// into `out` (reused: no allocation once it has grown to a minibatch).
fn gather_into(v: &[f32], chunk: &[usize], per: usize, out: &mut Vec<f32>) {
    out.clear();
    for &rr in chunk {
        out.extend_from_slice(&v[rr * per..(rr + 1) * per]);
    }
}

/// The records `idx` of `src` (one record = one env-slot: `n` agents and the env's PoIs) into
/// `out`, which has `idx.len()` records; `Replay::build_obs` of the same records, by copy.
fn gather_obs(src: &ObsBatch, idx: &[usize], out: &mut ObsBatch) {
    let (n, k) = (src.n, src.k);
    let nb = crate::env::nbr_slots(n);
    let copy = |from: &[f32], to: &mut [f32], per: usize| {
        for (r, &s) in idx.iter().enumerate() {
            to[r * per..(r + 1) * per].copy_from_slice(&from[s * per..(s + 1) * per]);
        }
    };
    copy(&src.self_feat, &mut out.self_feat, n * 5);
    copy(&src.nbr_feat, &mut out.nbr_feat, n * nb * 5);
    copy(&src.nbr_mask, &mut out.nbr_mask, n * nb);
    copy(&src.poi_feat, &mut out.poi_feat, k * 4);
    copy(&src.poi_mask, &mut out.poi_mask, n * k);
}

/// `out` as `len` zeros, reusing its allocation.
fn zeroed(out: &mut Vec<f32>, len: usize) -> &mut [f32] {
    out.clear();
    out.resize(len, 0.0);
    out
}

/// The per-agent inputs and gradients of one minibatch, kept across minibatches so that the
/// minibatch loop allocates nothing after its first step.
#[derive(Default)]
struct MinibatchBufs {
    act: Vec<f32>,
    logp: Vec<f32>,
    adv: Vec<f32>,
    target: Vec<f32>,
    centre: Vec<f32>,
    d_mu: Vec<f32>,
    stats: Vec<f32>,
    v_sq: Vec<f32>,
}

/// Whether [`update`]'s minibatch steps run fused on the device (`train::algo::ppo::device`, one submission
/// and one readback a step): the device is attached (`Learner::use_device`), the actor's loss
/// is the plain surrogate and entropy bonus (the anchor term, `train.anchor_weight > 0` with a
/// pre-trained anchor, needs the means on the host before the backward: per-pass path), and a
/// minibatch of `slots` slots fits one storage binding per buffer (a larger one takes the
/// per-pass path, which cuts it into chunks). Observation normalisation is covered: Adam steps
/// on the host, in the folded parametrisation, as on the per-pass path.
pub fn fused_applies(l: &Learner, t: &TrainConfig, slots: usize) -> bool {
    let plain_actor = l.anchor.is_none() || t.anchor() <= 0.0;
    plain_actor && fused_fits(l, slots)
}

/// The fused state is attached and a batch of `slots` slots fits it (the rollout's values:
/// [`FusedPpo::rollout_values`], which the anchor does not touch).
fn fused_fits(l: &Learner, slots: usize) -> bool {
    l.fused_ppo
        .as_ref()
        .is_some_and(|f| f.lock().fits(&l.actor.net, &l.critic.net, slots))
}

/// The actor's step after its backward: the log-std gradient `dls` (summed on the host) added,
/// the NaN guard's check, Adam, the log-std clamped.
fn actor_step(
    l: &mut Learner,
    ls_range: &std::ops::Range<usize>,
    dls: [f32; 2],
) -> Result<(), UpdateError> {
    l.actor.grads[ls_range.start] += dls[0];
    l.actor.grads[ls_range.start + 1] += dls[1];
    if let Some(tn) = bad_grad_tensor(&l.actor) {
        return Err(UpdateError::NonFinite(tn));
    }
    l.actor.step();
    for v in &mut l.actor.p[ls_range.clone()] {
        *v = v.clamp(LOG_STD_MIN, LOG_STD_MAX);
    }
    Ok(())
}

/// The value function's step after its backward: the NaN guard's check, Adam.
fn critic_step(l: &mut Learner) -> Result<(), UpdateError> {
    if let Some(tn) = bad_grad_tensor(&l.critic) {
        return Err(UpdateError::NonFinite(tn));
    }
    l.critic.step();
    Ok(())
}

fn log_std_of(l: &Learner) -> Result<(std::ops::Range<usize>, [f32; 2]), UpdateError> {
    let r = l
        .actor
        .net
        .log_std_range()
        .ok_or(UpdateError::Missing("actor.log_std"))?;
    let ls = [l.actor.p[r.start], l.actor.p[r.start + 1]];
    Ok((r, ls))
}

fn device_err(e: crate::gpu::GpuError) -> UpdateError {
    UpdateError::Nn(NnError::Device(e.to_string()))
}

/// PPO in the registry ([`super::Algo::imp`]).
pub struct Ppo;

impl Algorithm for Ppo {
    fn name(&self) -> &'static str {
        "ppo"
    }
    fn critics(&self) -> Critics {
        Critics::Value
    }
    fn stochastic(&self) -> bool {
        true
    }
    fn penalty_scale(&self, t: &TrainConfig, _stage: Stage) -> f32 {
        t.ppo_penalty_scale
    }
    fn adapts_penalty(&self, t: &TrainConfig) -> bool {
        t.ppo_lagrangian().is_some()
    }
    fn agents_per_update(&self, t: &TrainConfig, envs: usize, n: usize) -> usize {
        (envs * t.rollout_slots as usize).div_ceil(t.minibatches() as usize) * n
    }
    fn use_device(&self, l: &mut Learner, ctx: &GpuContext, _nbr_critic: bool) {
        l.fused_ppo = Some(FusedPasses(Arc::new(Mutex::new(device::FusedPpo::new(
            ctx,
        )))));
    }
    fn update(
        &self,
        l: &mut Learner,
        replay: &Replay,
        _batch: &mut Batch,
        rng: &mut SplitMix64,
        c: &UpdateCtx,
        t: &TrainConfig,
    ) -> Result<Vec<Losses>, UpdateError> {
        let progress = c.iter as f64 / c.iterations.max(1) as f64;
        let train_actor = c.iter >= t.ppo_value_warmup_iters;
        Ok(vec![update(
            l,
            replay,
            c.p,
            c.envs,
            t,
            rng,
            progress,
            train_actor,
        )?])
    }
}

// ---- ALGO LOGIC ----

/// One PPO iteration on the rollout in `replay`. `progress` in [0, 1) is the share of the run
/// done before this iteration (learning-rate annealing). With `train_actor` false only the value
/// function learns (`ppo_value_warmup_iters`).
#[allow(clippy::too_many_arguments)]
pub fn update(
    l: &mut Learner,
    replay: &Replay,
    p: &Params,
    envs: usize,
    t: &TrainConfig,
    rng: &mut SplitMix64,
    progress: f64,
    train_actor: bool,
) -> Result<crate::train::Losses, UpdateError> {
    let adv_span = span(Phase::Advantage);
    let OnPolicyRollout {
        obs,
        mut obs_last,
        act,
        mut rew,
        done,
        scratch: _,
    } = OnPolicyRollout::load(replay, p, envs, l.reward_factor());
    let (n, recs) = (replay.n, replay.len);
    let link_cost = t
        .ppo_link_cost()
        .map(|wm| charge_link_cost(replay, p, wm, l.reward_factor(), &mut rew));
    let (ls_range, ls_old) = log_std_of(l)?;
    let central = l.critic.global_obs;
    if central {
        obs_last = obs_last.globalized();
    }
    drop(adv_span);
    let (mu_old, vn_old, vn_last) = rollout_passes(l, &obs, &obs_last, recs)?;

    let adv_span = span(Phase::Advantage);
    let logp_old: Vec<f32> = (0..recs * n)
        .map(|a| log_prob(&act[2 * a..2 * a + 2], &mu_old[2 * a..2 * a + 2], ls_old))
        .collect();
    let tg = Targets::new(l, t, (&vn_old, &vn_last), (&rew, &done), envs, n)?;
    drop(adv_span);

    // ---- learning-rate annealing ----
    let frac = if t.ppo_anneal_lr {
        (1.0 - progress).clamp(0.0, 1.0)
    } else {
        1.0
    };
    l.actor.adam.cfg.lr = t.ppo_lr * frac;
    l.critic.adam.cfg.lr = t.ppo_lr * frac;

    // ---- epochs over minibatches ----
    let mb = recs.div_ceil(t.minibatches() as usize).max(1);
    let mut order: Vec<usize> = (0..recs).collect();
    let ro = RolloutArrays {
        obs: &obs,
        act: &act,
        logp_old: &logp_old,
        adv_n: &tg.adv_n,
        target: &tg.target,
        centre: &tg.v_clip_centre,
    };
    let mut mbs = Minibatch {
        // The minibatch steps on the device in one readback each where they can; the fallbacks
        // (the anchor term, a minibatch over one storage binding) take the per-pass path.
        fused: fused_applies(l, t, mb),
        // The anchor to the pre-trained actor needs the whole minibatch's means before the
        // actor's backward pass: the passes apart.
        anchored: l.anchor.is_some() && t.anchor() > 0.0,
        train_actor,
        ls_range,
        mobs: ObsBatch::default(),
        gobs: ObsBatch::default(),
        mu: Vec::new(),
        vout: Vec::new(),
        bufs: MinibatchBufs::default(),
    };
    let mut sums = UpdateSums::default();
    for _ in 0..t.ppo_epochs {
        sums.epochs += 1;
        for i in (1..order.len()).rev() {
            order.swap(i, rng.below(i as u64 + 1) as usize);
        }
        let (mut ep_kl, mut ep_nb) = (0f64, 0f64);
        for chunk in order.chunks(mb) {
            let m = mbs.step(l, t, &ro, chunk)?;
            l.updates += 1;
            let bf = (chunk.len() * n) as f64;
            sums.add(&m, bf);
            ep_kl += m.kl / bf;
            ep_nb += 1.0;
        }
        if t.ppo_target_kl > 0.0 && ep_kl / ep_nb.max(1.0) > t.ppo_target_kl as f64 {
            break;
        }
    }
    let mut out = sums.losses(l, &tg);
    if l.anchor.is_some() && t.anchor() > 0.0 {
        out.push(("losses/anchor", (sums.anchor / sums.nb.max(1.0)) as f32));
    }
    if let Some(c) = link_cost {
        out.push(("charts/link_cost", c));
    }
    Ok(out)
}

/// The minibatch steps' losses summed over one update (each per agent), for its log line.
#[derive(Default)]
struct UpdateSums {
    pg: f64,
    v: f64,
    kl: f64,
    cf: f64,
    ent: f64,
    anchor: f64,
    /// Minibatch steps.
    nb: f64,
    epochs: u32,
}

impl UpdateSums {
    /// Adds one step of `agents` agents.
    fn add(&mut self, m: &StepSums, agents: f64) {
        self.anchor += m.anchor;
        self.pg += m.pg / agents;
        self.v += m.vl / agents;
        self.kl += m.kl / agents;
        self.cf += m.cf / agents;
        self.ent += (m.ls[0] + m.ls[1]) as f64 + LN_2PI as f64 + 1.0;
        self.nb += 1.0;
    }

    /// The means over the steps, the explained variance of the rollout's value predictions
    /// (CleanRL's diagnostic) and the update's charts.
    fn losses(&self, l: &Learner, tg: &Targets) -> crate::train::Losses {
        let nb = self.nb.max(1.0);
        let (_, yv) = mean_var(&tg.returns);
        let resid: Vec<f32> = tg.returns.iter().zip(&tg.v).map(|(r, v)| r - v).collect();
        let (_, rv) = mean_var(&resid);
        let ev = if yv > 0.0 { 1.0 - rv / yv } else { 0.0 };
        vec![
            ("losses/policy", (self.pg / nb) as f32),
            ("losses/value", (self.v / nb) as f32),
            ("losses/approx_kl", (self.kl / nb) as f32),
            ("losses/clipfrac", (self.cf / nb) as f32),
            ("losses/entropy", (self.ent / nb) as f32),
            ("losses/explained_variance", ev as f32),
            ("charts/ppo_epochs", self.epochs as f32),
            ("charts/learning_rate", l.actor.adam.cfg.lr as f32),
            ("charts/value_norm_std", tg.stat.std() as f32),
        ]
    }
}

/// `(mu_old, vn_old, vn_last)` of [`rollout_passes`].
type RolloutPasses = (Vec<f32>, Vec<f32>, Vec<f32>);

/// The rollout policy's means and the value function's normalised predictions of the rollout's
/// states and of the states after it (`obs_last`, already globalised for a central critic):
/// `(mu_old, vn_old, vn_last)`.
fn rollout_passes(
    l: &mut Learner,
    obs: &ObsBatch,
    obs_last: &ObsBatch,
    recs: usize,
) -> Result<RolloutPasses, UpdateError> {
    let _fwd = span(Phase::LearnerForward);
    let central = l.critic.global_obs;
    let (mut mu_old, mut vn_old, mut vn_last) = (Vec::new(), Vec::new(), Vec::new());
    if fused_fits(l, recs) {
        // One submission and one readback for the three passes (`FusedPpo::rollout_values`).
        let gobs = central.then(|| obs.globalized());
        let dev = l
            .fused_ppo
            .clone()
            .ok_or(UpdateError::Missing("fused PPO"))?;
        // The passes' inputs ([`Slot::pass_inputs`]; the folds share their statistics).
        let (ap, cp) = (
            l.actor.pass_params(&l.actor.p),
            l.critic.pass_params(&l.critic.p),
        );
        let (o, o_last) = (l.actor.pass_obs(obs), l.critic.pass_obs(obs_last));
        let go = gobs.as_ref().map(|g| l.critic.pass_obs(g));
        dev.lock()
            .rollout_values(
                (&l.actor.net, &l.critic.net),
                (&ap, &cp),
                (&*o).into(),
                go.as_ref().map(|g| (&**g).into()),
                (&*o_last).into(),
                (&mut mu_old, &mut vn_old, &mut vn_last),
            )
            .map_err(device_err)?;
    } else {
        l.actor.forward(obs, None, &mut mu_old)?;
        let gobs = central.then(|| obs.globalized());
        l.critic
            .forward(gobs.as_ref().unwrap_or(obs), None, &mut vn_old)?;
        l.critic.forward(obs_last, None, &mut vn_last)?;
    }
    Ok((mu_old, vn_old, vn_last))
}

/// The rollout's values, returns, normalised advantages and value targets.
struct Targets {
    /// Denormalised value predictions of the rollout's states.
    v: Vec<f32>,
    returns: Vec<f32>,
    /// Value targets and the value clip's centre (the rollout's predictions), in the updated
    /// normalised space.
    target: Vec<f32>,
    v_clip_centre: Vec<f32>,
    adv_n: Vec<f32>,
    /// The value normalisation after this rollout's update.
    stat: RunningStat,
}

impl Targets {
    /// GAE from the normalised predictions `(vn_old, vn_last)` and the rollout's rewards and
    /// dones; updates the value normalisation (`train.ppo_value_norm`) and keeps the critic's
    /// outputs ([`preserve_outputs`]).
    fn new(
        l: &mut Learner,
        t: &TrainConfig,
        (vn_old, vn_last): (&[f32], &[f32]),
        (rew, done): (&[f32], &[f32]),
        envs: usize,
        n: usize,
    ) -> Result<Self, UpdateError> {
        let norm_on = t.ppo_value_norm;
        let stat0 = l.value_norm;
        let denorm = |x: f32| if norm_on { stat0.denormalize(x) } else { x };
        let v: Vec<f32> = vn_old.iter().map(|&x| denorm(x)).collect();
        let v_last: Vec<f32> = vn_last.iter().map(|&x| denorm(x)).collect();
        let mut adv = gae(&v, &v_last, rew, done, envs, n, t.gamma, t.gae_lambda);
        let returns: Vec<f32> = adv.iter().zip(&v).map(|(a, v)| a + v).collect();
        if norm_on {
            l.value_norm.update(&returns);
            preserve_outputs(l, stat0, l.value_norm)?;
        }
        let stat = l.value_norm;
        let norm = |x: f32| if norm_on { stat.normalize(x) } else { x };
        let target: Vec<f32> = returns.iter().map(|&r| norm(r)).collect();
        let v_clip_centre: Vec<f32> = v.iter().map(|&x| norm(x)).collect();
        if t.ppo_slot_baseline {
            center_per_slot(&mut adv, envs, n);
        }
        let adv_n = normalized(&adv);
        Ok(Self {
            v,
            returns,
            target,
            v_clip_centre,
            adv_n,
            stat,
        })
    }
}

/// The rollout's per-record arrays a minibatch gathers from.
struct RolloutArrays<'a> {
    obs: &'a ObsBatch,
    act: &'a [f32],
    logp_old: &'a [f32],
    adv_n: &'a [f32],
    target: &'a [f32],
    centre: &'a [f32],
}

/// What one minibatch step gives the update's sums: the surrogate's loss, approx-KL and clipped
/// count and the value loss (sums over the minibatch's agents), the anchor term, the log-std
/// the step started from.
struct StepSums {
    pg: f64,
    kl: f64,
    cf: f64,
    vl: f64,
    anchor: f64,
    ls: [f32; 2],
}

/// The minibatch loop's choices and reused buffers.
struct Minibatch {
    fused: bool,
    anchored: bool,
    train_actor: bool,
    ls_range: std::ops::Range<usize>,
    mobs: ObsBatch,
    gobs: ObsBatch,
    mu: Vec<f32>,
    vout: Vec<f32>,
    bufs: MinibatchBufs,
}

impl Minibatch {
    /// One minibatch (the records `chunk`): gather its inputs, the actor's clipped surrogate
    /// with the entropy bonus (after the value warm-up) and the value function's (clipped)
    /// squared error, their gradients, and both Adam steps.
    fn step(
        &mut self,
        l: &mut Learner,
        t: &TrainConfig,
        ro: &RolloutArrays<'_>,
        chunk: &[usize],
    ) -> Result<StepSums, UpdateError> {
        let (n, k) = (ro.obs.n, ro.obs.k);
        let central = l.critic.global_obs;
        let mb_span = span(Phase::Minibatch);
        if self.mobs.envs != chunk.len() {
            self.mobs = ObsBatch::new(chunk.len(), n, k);
        }
        // The rollout's observations were built once ([`OnPolicyRollout::load`]): a
        // minibatch copies its records' rows instead of observing the replay again.
        gather_obs(ro.obs, chunk, &mut self.mobs);
        let b = (chunk.len() * n) as f32;
        let ls_range = self.ls_range.clone();
        let ls = [l.actor.p[ls_range.start], l.actor.p[ls_range.start + 1]];
        let bufs = &mut self.bufs;
        gather_into(ro.act, chunk, 2 * n, &mut bufs.act);
        gather_into(ro.logp_old, chunk, n, &mut bufs.logp);
        gather_into(ro.adv_n, chunk, n, &mut bufs.adv);
        gather_into(ro.target, chunk, n, &mut bufs.target);
        gather_into(ro.centre, chunk, n, &mut bufs.centre);
        let mobs = &self.mobs;
        let vobs = if central {
            self.gobs.globalize_from(mobs);
            &self.gobs
        } else {
            mobs
        };
        zeroed(&mut bufs.v_sq, chunk.len() * n);
        drop(mb_span);
        let mb = MbView {
            obs: mobs,
            value_obs: central.then_some(vobs),
            b,
            ls,
            ls_range: &ls_range,
        };
        let (pg, kl, cf, s_anchor) = if self.fused {
            device_minibatch(l, t, &mb, bufs, self.train_actor)?
        } else {
            let sums = if self.train_actor {
                cpu_actor(l, t, &mb, bufs, &mut self.mu, self.anchored)?
            } else {
                (0.0, 0.0, 0.0, 0.0)
            };
            cpu_value(l, t, &mb, bufs, &mut self.vout)?;
            sums
        };
        let opt_span = span(Phase::Optimiser);
        critic_step(l)?;
        drop(opt_span);
        let vl: f64 = bufs.v_sq.iter().fold(0f64, |acc, &e| acc + 0.5 * e as f64);
        Ok(StepSums {
            pg,
            kl,
            cf,
            vl,
            anchor: s_anchor,
            ls,
        })
    }
}

/// One minibatch's inputs as its passes read them.
struct MbView<'a> {
    obs: &'a ObsBatch,
    /// The value function's observations when they differ (a central critic's global state).
    value_obs: Option<&'a ObsBatch>,
    /// Agents in the minibatch.
    b: f32,
    ls: [f32; 2],
    ls_range: &'a std::ops::Range<usize>,
}

/// Both networks' passes on the device in one submission and one readback, then the actor's
/// Adam step (after the value warm-up); the value function's squared errors into `bufs.v_sq`.
/// Returns the surrogate's sums `(loss, approx KL, clipped, anchor = 0)`.
fn device_minibatch(
    l: &mut Learner,
    t: &TrainConfig,
    mb: &MbView<'_>,
    bufs: &mut MinibatchBufs,
    train_actor: bool,
) -> Result<(f64, f64, f64, f64), UpdateError> {
    let bwd_span = span(Phase::LearnerFused);
    let dev = l
        .fused_ppo
        .clone()
        .ok_or(UpdateError::Missing("fused PPO"))?;
    let (ap, cp) = (
        l.actor.pass_params(&l.actor.p),
        l.critic.pass_params(&l.critic.p),
    );
    let vobs = mb.value_obs.unwrap_or(mb.obs);
    let (o, vo) = (l.actor.pass_obs(mb.obs), l.critic.pass_obs(vobs));
    let x = MinibatchInputs {
        nets: (&l.actor.net, &l.critic.net),
        actor: train_actor.then_some((&ap[..], mb.ls)),
        critic: &cp,
        obs: (&*o).into(),
        value_obs: mb.value_obs.is_some().then(|| (&*vo).into()),
        act: &bufs.act,
        logp_old: &bufs.logp,
        adv: &bufs.adv,
        target: &bufs.target,
        centre: &bufs.centre,
        clip: t.ppo_clip,
        value_clip: t.ppo_value_clip,
    };
    let o = dev
        .lock()
        .minibatch(&x, &mut l.actor.grads, &mut l.critic.grads)
        .map_err(device_err)?;
    drop(bwd_span);
    let mut sums = (0.0, 0.0, 0.0, 0.0);
    if train_actor {
        let (spg, skl, scf, mut dls) = surrogate_sums(&o.surrogate);
        sums = (spg, skl, scf, 0.0);
        for v in &mut dls {
            *v -= t.ppo_ent_coef;
        }
        let _p = span(Phase::Optimiser);
        actor_step(l, mb.ls_range, dls)?;
    }
    bufs.v_sq = o.value_sq;
    Ok(sums)
}

/// The actor's clipped surrogate with the entropy bonus on the CPU, its gradient and Adam step:
/// forward, surrogate gradient and backward chunk by chunk, or (with the anchor to the
/// pre-trained actor, which needs the whole minibatch's means first) the passes apart; both
/// give the same values. Returns `(loss, approx KL, clipped, anchor)` sums.
fn cpu_actor(
    l: &mut Learner,
    t: &TrainConfig,
    mb: &MbView<'_>,
    bufs: &mut MinibatchBufs,
    mu: &mut Vec<f32>,
    anchored: bool,
) -> Result<(f64, f64, f64, f64), UpdateError> {
    let (b, ls, clip) = (mb.b, mb.ls, t.ppo_clip);
    let agents = bufs.logp.len();
    let mut s_anchor = 0f64;
    let stats = zeroed(&mut bufs.stats, SURROGATE_STATS * agents);
    let (act_mb, logp_mb, adv_mb) = (&bufs.act, &bufs.logp, &bufs.adv);
    if !anchored {
        let _pass = span(Phase::LearnerFused);
        let loss = |first: usize, mu: &[f32], d: &mut [f32], st: &mut [f32]| {
            let a = mu.len() / 2;
            surrogate_grads_of(
                b,
                &act_mb[2 * first..2 * (first + a)],
                mu,
                ls,
                &logp_mb[first..first + a],
                &adv_mb[first..first + a],
                clip,
                d,
                st,
            )
        };
        l.actor
            .forward_backward(mb.obs, (stats, SURROGATE_STATS), &loss, mu)?;
    } else {
        let fwd_span = span(Phase::LearnerForward);
        l.actor.forward(mb.obs, None, mu)?;
        drop(fwd_span);
        let _bwd = span(Phase::LearnerBackward);
        let d = zeroed(&mut bufs.d_mu, mu.len());
        surrogate_grads(act_mb, mu, ls, logp_mb, adv_mb, clip, d, stats);
        // The anchor to the pre-trained actor's means (`train.anchor_weight`; 0 = off).
        if let Some(al) = l.anchor_grad(mb.obs, mu, t.anchor(), &mut bufs.d_mu)? {
            s_anchor += al as f64;
        }
        l.actor.backward(mb.obs, None, &bufs.d_mu, None)?;
    }
    let (spg, skl, scf, mut dls) = surrogate_sums(&bufs.stats);
    // Entropy of the diagonal Gaussian: sum_j log_std_j + const per agent.
    for v in &mut dls {
        *v -= t.ppo_ent_coef;
    }
    let _p = span(Phase::Optimiser);
    actor_step(l, mb.ls_range, dls)?;
    Ok((spg, skl, scf, s_anchor))
}

/// The value function's (clipped) squared error on normalised returns on the CPU, forward,
/// loss gradient and backward chunk by chunk; the squared errors into `bufs.v_sq`.
fn cpu_value(
    l: &mut Learner,
    t: &TrainConfig,
    mb: &MbView<'_>,
    bufs: &mut MinibatchBufs,
    vout: &mut Vec<f32>,
) -> Result<(), UpdateError> {
    let _p = span(Phase::LearnerFused);
    let (b, value_clip) = (mb.b, t.ppo_value_clip);
    let (target_mb, centre_mb) = (&bufs.target, &bufs.centre);
    let loss = |first: usize, v: &[f32], d: &mut [f32], sq: &mut [f32]| {
        let a = v.len();
        value_grads_of(
            b,
            v,
            &target_mb[first..first + a],
            &centre_mb[first..first + a],
            value_clip,
            d,
            sq,
        )
    };
    let vobs = mb.value_obs.unwrap_or(mb.obs);
    l.critic
        .forward_backward(vobs, (&mut bufs.v_sq, 1), &loss, vout)?;
    Ok(())
}

/// `train.ppo_link_cost`: subtracts `w ramp` ([`Replay::link_ramp`] of the state after each
/// record's slot, margin `m`) from every agent's reward in `rew` (`[recs * n]`, already times
/// `factor`, so the cost is too). Returns the mean cost per agent-slot, unscaled.
fn charge_link_cost(
    replay: &Replay,
    p: &Params,
    (w, m): (f32, f32),
    factor: f32,
    rew: &mut [f32],
) -> f32 {
    let (n, r_comm) = (replay.n, p.r_comm2.sqrt());
    let mut ramp = vec![0f32; n];
    let mut sum = 0f64;
    for (rec, r) in rew.chunks_mut(n).enumerate() {
        replay.link_ramp(rec, true, r_comm, m, &mut ramp);
        for (ri, &c) in r.iter_mut().zip(&ramp) {
            *ri -= factor * w * c;
            sum += (w * c) as f64;
        }
    }
    (sum / rew.len().max(1) as f64) as f32
}

/// One step of PPO's Lagrangian penalty scale (`train.ppo_failed_target`): gradient ascent on
/// `log lambda` for the constraint "failed fraction <= target" (Ray et al. 2019's PPO-Lagrangian
/// in log space, so the scale stays positive and moves by a factor, not an amount). Bounded to
/// [[`PPO_LAMBDA_MIN`], [`PPO_LAMBDA_MAX`]]; a scale below the floor (0) starts from the floor.
pub fn lagrangian_step(scale: f32, failed: f32, target: f32, step: f32) -> f32 {
    let s = scale.clamp(PPO_LAMBDA_MIN, PPO_LAMBDA_MAX);
    (s * (step * (failed - target)).exp()).clamp(PPO_LAMBDA_MIN, PPO_LAMBDA_MAX)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lagrangian_scale_rises_above_its_target_falls_below_it_and_stays_bounded() {
        // Every episode failed against a target of 0.5, step 0.5: x e^0.25 per evaluation.
        let up = lagrangian_step(1.0, 1.0, 0.5, 0.5);
        assert!((up - 0.25f32.exp()).abs() < 1e-6, "{up}");
        let down = lagrangian_step(1.0, 0.25, 0.5, 0.5);
        assert!((down - (-0.125f32).exp()).abs() < 1e-6, "{down}");
        assert_eq!(
            lagrangian_step(0.7, 0.5, 0.5, 0.5),
            0.7,
            "on target: unchanged"
        );
        let mut s = 0.25;
        for _ in 0..100 {
            s = lagrangian_step(s, 1.0, 0.0, 1.0);
        }
        assert_eq!(s, PPO_LAMBDA_MAX);
        for _ in 0..1000 {
            s = lagrangian_step(s, 0.0, 1.0, 1.0);
        }
        assert_eq!(s, PPO_LAMBDA_MIN);
        // A scale of 0 cannot stay 0 under a multiplicative step.
        assert!(lagrangian_step(0.0, 1.0, 0.5, 0.5) > PPO_LAMBDA_MIN);
    }

    #[test]
    fn running_stat_merges_like_one_pass() {
        let xs: Vec<f32> = (0..100).map(|i| ((i * 37) % 11) as f32 - 3.5).collect();
        let mut s = RunningStat::default();
        s.update(&xs[..30]);
        s.update(&xs[30..31]);
        s.update(&xs[31..]);
        let (m, v) = mean_var(&xs);
        assert!(
            (s.mean - m).abs() < 1e-9 && (s.var - v).abs() < 1e-9,
            "{s:?} vs {m} {v}"
        );
        assert_eq!(s.count, 100.0);
        let x = 2.25f32;
        assert!((s.denormalize(s.normalize(x)) - x).abs() < 1e-5);
        assert_eq!(RunningStat::from_f64s(&s.to_f64s()), Some(s));
        assert_eq!(RunningStat::from_f64s(&[0.0, -1.0, 1.0]), None);
        assert_eq!(RunningStat::from_f64s(&[f64::NAN, 1.0, 1.0]), None);
        assert_eq!(RunningStat::from_f64s(&[0.0, 1.0]), None);
    }

    #[test]
    fn the_surrogate_gradient_matches_central_differences() {
        // Inside the clip range, below it and above it, with either sign of the advantage.
        let act = [0.4f32, -0.3];
        for (mu, ls, lp_shift, adv) in [
            ([0.1f32, -0.2], [-1.0f32, -0.7], 0.05f32, 1.3f32),
            ([0.1, -0.2], [-1.0, -0.7], 0.6, -0.8),
            ([0.35, -0.1], [-0.5, -1.2], -0.7, 0.9),
            ([0.35, -0.1], [-0.5, -1.2], -0.1, -1.1),
        ] {
            let lp_old = log_prob(&act, &mu, ls) + lp_shift;
            let s = clipped_surrogate(&act, &mu, ls, lp_old, adv, 0.2);
            let f = |mu: [f32; 2], ls: [f32; 2]| {
                clipped_surrogate(&act, &mu, ls, lp_old, adv, 0.2).loss as f64
            };
            let h = 1e-3f32;
            for j in 0..2 {
                let (mut p, mut q) = (mu, mu);
                p[j] += h;
                q[j] -= h;
                let fd = (f(p, ls) - f(q, ls)) / (2.0 * h as f64);
                assert!(
                    (fd - s.d_mu[j] as f64).abs() < 2e-3,
                    "mu {j}: {fd} vs {:?}",
                    s
                );
                let (mut p, mut q) = (ls, ls);
                p[j] += h;
                q[j] -= h;
                let fd = (f(mu, p) - f(mu, q)) / (2.0 * h as f64);
                assert!(
                    (fd - s.d_ls[j] as f64).abs() < 2e-3,
                    "ls {j}: {fd} vs {:?}",
                    s
                );
            }
        }
        // A clipped minimum (ratio far above 1 + c, positive advantage) has no gradient.
        let lp_old = log_prob(&act, &[0.1, -0.2], [-1.0, -0.7]) - 1.0;
        let s = clipped_surrogate(&act, &[0.1, -0.2], [-1.0, -0.7], lp_old, 1.0, 0.2);
        assert!(
            s.clipped && s.d_mu == [0.0; 2] && s.d_ls == [0.0; 2],
            "{s:?}"
        );
        assert!((s.loss + 1.2).abs() < 1e-6);
    }

    #[test]
    fn popart_rescaling_keeps_the_denormalised_values() {
        let (cfg, obs) = crate::train::agent::tests::small();
        let mut rng = SplitMix64::new(3);
        let mut l = Learner::new(
            crate::train::Algo::Ppo,
            crate::nn::Arch::Transformer,
            3,
            25,
            &cfg.train,
            &mut rng,
        )
        .unwrap();
        let mut before = Vec::new();
        l.critic.forward(&obs, None, &mut before).unwrap();
        // From the identity (no data yet) to real statistics, then between two real ones.
        let mut stat = RunningStat::default();
        for batch in [[3.0f32, -5.0, 40.0], [100.0, 90.0, -20.0]] {
            let old = stat;
            stat.update(&batch);
            preserve_outputs(&mut l, old, stat).unwrap();
            let mut after = Vec::new();
            l.critic.forward(&obs, None, &mut after).unwrap();
            for (b, a) in before.iter().zip(&after) {
                let d = stat.denormalize(*a);
                assert!((d - b).abs() < 1e-3 * (1.0 + b.abs()), "{b} vs {d}");
            }
        }
        assert!(stat.std() > 10.0);
    }

    #[test]
    fn the_global_state_unmasks_every_uav_and_poi_and_reuses_its_buffer() {
        let (_, obs) = crate::train::agent::tests::small();
        assert!(obs.poi_mask.contains(&0.0), "the test needs masked PoIs");
        // A reused buffer of another shape ends exactly like a fresh copy with all masks set.
        let mut g = ObsBatch::new(1, 2, 3);
        g.nbr_mask.fill(7.0);
        g.globalize_from(&obs);
        assert_eq!((g.envs, g.n, g.k), (obs.envs, obs.n, obs.k));
        assert_eq!(g.self_feat, obs.self_feat);
        assert_eq!(g.nbr_feat, obs.nbr_feat);
        assert_eq!(g.poi_feat, obs.poi_feat);
        assert_eq!(g.nbr_mask.len(), obs.nbr_mask.len());
        assert!(g.nbr_mask.iter().all(|&m| m == 1.0));
        assert_eq!(g.poi_mask.len(), obs.poi_mask.len());
        assert!(g.poi_mask.iter().all(|&m| m == 1.0));
    }

    #[test]
    fn log_prob_is_the_gaussian_density() {
        let lp = log_prob(&[0.5, -0.25], &[0.0, 0.0], [0.0, (0.5f32).ln()]);
        // N(0.5; 0, 1) * N(-0.25; 0, 0.25)
        let d0 = (-0.125f64).exp() / (2.0 * std::f64::consts::PI).sqrt();
        let d1 = (-0.125f64).exp() / (0.5 * (2.0 * std::f64::consts::PI).sqrt());
        assert!((lp as f64 - (d0 * d1).ln()).abs() < 1e-5, "{lp}");
    }
}
