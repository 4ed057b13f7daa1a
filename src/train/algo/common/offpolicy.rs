//! The off-policy core DDPG, TD3 and SAC share: the Q critic's step ([`critic_step`]), the
//! deterministic actor's ([`actor_step`]: `-mean Q`, TD3+BC's objective, CRR's filtered
//! regression, the pre-tanh penalty, the anchor), their CPU twins of `nn_loss.wgsl`, the fused
//! device update's entry points ([`fused_applies`], [`fused_step`], [`fused_passes`]), and the
//! minibatch loop of an iteration ([`minibatch_updates`]).
//!
//! With `--backend gpu` an update runs fused on the device where it can ([`fused_applies`]):
//! the same maths with the intermediate tensors kept there and the critic's Adam step too
//! ([`super::fused_q`]), one readback per update instead of eight, TD3+BC's objective included;
//! `td_target`, `mse_grad`, `fill`, `td3bc_scale` and `bc_grad` are the CPU twins of its
//! `nn_loss.wgsl` kernels, and the CPU path uses them too.

use crate::config::TrainConfig;
use crate::gpu::GpuContext;
use crate::nn::NnError;
use crate::train::agent::{bad_grad_tensor, FusedPasses, Learner};
use crate::train::algo::common::fused_q::{
    ActorSquares, BatchObs, CriticState, FusedOut, FusedQ, SacInputs, TwinInputs, UpdateInputs,
};
use crate::train::algo::{Algorithm, Critics, UpdateCtx};
use crate::train::batch::Batch;
use crate::train::replay::Replay;
use crate::train::rng::SplitMix64;
use crate::train::{Losses, Stage, UpdateError};
use std::sync::{Arc, Mutex};

// ---- ALGO LOGIC ----

/// CPU twin of `nn_loss.wgsl` `td_target`: `y[i] = r[i] + disc[s] (1 - done[s]) q2[i]`, `s = i /
/// per_slot`, with `min(q2[i], q3[i])` for twin critics (TD3).
pub fn td_target(
    q2: &[f32],
    q3: Option<&[f32]>,
    (r, disc, done): (&[f32], &[f32], &[f32]),
    per_slot: usize,
    y: &mut Vec<f32>,
) {
    y.clear();
    y.extend((0..r.len()).map(|i| {
        let s = i / per_slot.max(1);
        let q = match q3 {
            Some(q3) => q2[i].min(q3[i]),
            None => q2[i],
        };
        r[i] + disc[s] * (1.0 - done[s]) * q
    }));
}

/// CPU twin of `nn_loss.wgsl` `mse_grad`: `g = 2 (q - y) / B`, the gradient of
/// `mean (q - y)^2`.
pub fn mse_grad(q: &[f32], y: &[f32], g: &mut Vec<f32>) {
    let bn = q.len() as f32;
    g.clear();
    g.extend(q.iter().zip(y).map(|(&q, &y)| 2.0 * (q - y) / bn));
}

/// CPU twin of `nn_loss.wgsl` `fill`: every entry of `g` set to `value`.
pub fn fill(g: &mut [f32], value: f32) {
    g.fill(value);
}

/// CPU twin of `nn_loss.wgsl` `td3bc_scale`: TD3+BC's `dL/dQ`, every entry of `g` set to
/// `-lambda / B` with `lambda = alpha / max(mean |q|, 1e-6)` (detached), the mean summed in index
/// order as the kernel's one thread does.
pub fn td3bc_scale(q: &[f32], alpha: f32, g: &mut [f32]) {
    let bn = q.len() as f32;
    let mut s = 0f32;
    for &v in q {
        s += v.abs();
    }
    let lambda = alpha / (s / bn).max(1e-6);
    fill(g, -lambda / bn);
}

/// CPU twin of `nn_loss.wgsl` `bc_grad`: TD3+BC's BC term `mean_b |mu_b - a_b|^2` over `agents`
/// agents, its gradient `2 (mu - a) / agents` added to `g` and each entry's `(mu - a)^2` into
/// `sq` (the loss is their sum in index order over `agents`, [`bc_loss`]).
pub fn bc_grad(mu: &[f32], a: &[f32], agents: usize, g: &mut [f32], sq: &mut [f32]) {
    let bn = agents as f32;
    for (((g, sq), &m), &x) in g.iter_mut().zip(sq.iter_mut()).zip(mu).zip(a) {
        let e = m - x;
        *sq = e * e;
        *g += 2.0 * e / bn;
    }
}

/// The BC loss from [`bc_grad`]'s `sq`: their sum in index order over `agents` (both paths).
pub fn bc_loss(sq: &[f32], agents: usize) -> f32 {
    let mut s = 0f32;
    for &v in sq {
        s += v;
    }
    s / agents as f32
}

/// `sum (q - y)^2` in index order (the host sums the losses of both paths this way).
pub fn sq_err_sum(q: &[f32], y: &[f32]) -> f32 {
    q.iter().zip(y).map(|(&q, &y)| (q - y) * (q - y)).sum()
}

/// The bootstrap discount of each slot of `b` (`[S]`).
pub fn slot_discounts(b: &Batch, gamma: f32) -> Vec<f32> {
    (0..b.slots())
        .map(|s| b.discount(s * b.uavs(), gamma))
        .collect()
}

/// Critic regression towards `y` for critic slot `which` (0 = critic, 1 = critic2); returns the
/// loss and the Q values.
pub fn critic_step(
    l: &mut Learner,
    which: usize,
    b: &Batch,
    y: &[f32],
) -> Result<(f32, f32), UpdateError> {
    let c = if which == 0 {
        &mut l.critic
    } else {
        l.critic2.as_mut().ok_or(UpdateError::Missing("critic2"))?
    };
    let mut q = Vec::new();
    c.forward(&b.obs, Some(&b.act), &mut q)?;
    let bn = q.len() as f32;
    let loss = sq_err_sum(&q, y);
    let mut d = Vec::new();
    mse_grad(&q, y, &mut d);
    c.backward(&b.obs, Some(&b.act), &d, None)?;
    if let Some(t) = bad_grad_tensor(c) {
        return Err(UpdateError::NonFinite(t));
    }
    c.step();
    let mean_q = q.iter().sum::<f32>() / bn;
    Ok((loss / bn, mean_q))
}

/// The actor's step, its losses pushed onto `out`: the deterministic policy gradient through
/// critic 0 (`-mean Q`, or TD3+BC's objective when `train.td3bc_alpha > 0`), or CRR's filtered
/// regression when `train.crr` ([`crr_grad`]); plus the anchor term when `train.anchor_weight >
/// 0` ([`Learner::anchor_grad`]) and the pre-tanh penalty. `losses/actor` is `-mean Q(s,
/// mu(s))` for every objective; `losses/anchor` sums the regularisers' losses (anchor, BC, CRR's
/// regression, pre-tanh); CRR adds `losses/crr_kept`, the share of the batch it regresses onto.
pub fn actor_step(
    l: &mut Learner,
    b: &Batch,
    t: &TrainConfig,
    out: &mut Losses,
) -> Result<(), UpdateError> {
    // CRR needs the critic at the replay's actions; forwarded first, so the critic's workspace
    // ends at `(s, mu(s))` as in the other objectives.
    let mut q_data = Vec::new();
    if t.crr {
        l.critic.forward(&b.obs, Some(&b.act), &mut q_data)?;
    }
    let mut a = Vec::new();
    l.actor.forward(&b.obs, None, &mut a)?;
    let mut q = Vec::new();
    l.critic.forward(&b.obs, Some(&a), &mut q)?;
    let bn = q.len() as f32;
    let mut d_a = vec![0f32; a.len()];
    let mut anchor = None;
    if t.crr {
        let mut sq = vec![0f32; q.len()];
        let kept = crr_grad(&a, &b.act, (&q_data, &q), &mut d_a, &mut sq);
        anchor = Some(bc_loss(&sq, q.len()));
        out.push(("losses/crr_kept", kept));
    } else {
        // TD3+BC (Fujimoto & Gu 2021) when `train.td3bc_alpha > 0`: the Q term is scaled by
        // `alpha / mean |Q|` (detached), so its pull no longer depends on the reward's scale,
        // and a BC term `mean (mu(s) - a)^2` towards the replay's actions keeps the actor near
        // the data. The twins of the fused update's kernels (`nn_loss.wgsl` `td3bc_scale`,
        // `bc_grad`).
        let mut d_q = vec![0f32; q.len()];
        if t.td3bc_alpha > 0.0 {
            td3bc_scale(&q, t.td3bc_alpha, &mut d_q);
        } else {
            fill(&mut d_q, -1.0 / bn);
        }
        l.critic.backward(&b.obs, Some(&a), &d_q, Some(&mut d_a))?;
    }
    if let Some(v) = l.anchor_grad(&b.obs, &a, t.anchor(), &mut d_a)? {
        anchor = Some(anchor.unwrap_or(0.0) + v);
    }
    if t.td3bc_alpha > 0.0 && !t.crr {
        let mut sq = vec![0f32; a.len()];
        bc_grad(&a, &b.act, q.len(), &mut d_a, &mut sq);
        anchor = Some(anchor.unwrap_or(0.0) + bc_loss(&sq, q.len()));
    }
    if t.pretanh_penalty > 0.0 {
        anchor = Some(anchor.unwrap_or(0.0) + pretanh_penalty(&a, t.pretanh_penalty, &mut d_a));
    }
    // The critic's passes use the critic's workspace: the actor's activations are still there.
    l.actor.backward(&b.obs, None, &d_a, None)?;
    if let Some(t) = bad_grad_tensor(&l.actor) {
        return Err(UpdateError::NonFinite(t));
    }
    l.actor.step();
    out.push(("losses/actor", -q.iter().sum::<f32>() / bn));
    if let Some(v) = anchor {
        out.push(("losses/anchor", v));
    }
    Ok(())
}

/// CRR's binary filter (Wang et al. 2020, "Critic Regularized Regression"; AWAC's advantage
/// weighting, Nair et al. 2020, in its binary limit) for a deterministic actor of `B` agents:
/// the loss `mean_b 1[Q(s_b, a_b) > Q(s_b, mu(s_b))] |mu(s_b) - a_b|^2`, `a` the replay's
/// actions, `q = (Q(s, a), Q(s, mu(s)))`. No gradient flows through the critic: the actor moves
/// only towards actions that were tried and that the critic ranks above its own, so it cannot
/// climb the critic's errors off the data. Adds `2 w_b (mu_b - a_b) / B` to `g` (`[B, 2]`),
/// writes each agent's weighted squared error into `sq` (`[B]`; the loss is [`bc_loss`] of it)
/// and returns the share of agents kept.
pub fn crr_grad(
    mu: &[f32],
    a: &[f32],
    (q_data, q_pi): (&[f32], &[f32]),
    g: &mut [f32],
    sq: &mut [f32],
) -> f32 {
    let bn = q_pi.len() as f32;
    let dim = mu.len() / q_pi.len().max(1);
    let mut kept = 0usize;
    for (i, s) in sq.iter_mut().enumerate() {
        *s = 0.0;
        if q_data[i] <= q_pi[i] {
            continue;
        }
        kept += 1;
        for j in i * dim..(i + 1) * dim {
            let e = mu[j] - a[j];
            *s += e * e;
            g[j] += 2.0 * e / bn;
        }
    }
    kept as f32 / bn.max(1.0)
}

/// Adds the gradient of `beta mean_b |u_b|^2` (`u = atanh(mu)`, the pre-tanh output, recovered
/// from the action: `d/dmu = 2 beta u / (1 - mu^2) / B`) to `d_a`; returns the penalty. Actions
/// are clamped to `|mu| <= 1 - 1e-6` first, where the f32 tanh saturates. ([`pretanh_grad`],
/// then [`pretanh_loss`].)
pub fn pretanh_penalty(a: &[f32], beta: f32, d_a: &mut [f32]) -> f32 {
    let agents = (a.len() / 2).max(1);
    let mut sq = vec![0f32; a.len()];
    pretanh_grad(a, beta, agents, d_a, &mut sq);
    pretanh_loss(&sq, beta, agents)
}

/// CPU twin of `nn_loss.wgsl` `pretanh_grad`: `g += 2 beta u / (1 - m^2) / agents` and `sq = u^2`
/// per action entry, `m = mu` clamped to `+-(1 - 1e-6)`, `u = atanh(m)`.
pub fn pretanh_grad(mu: &[f32], beta: f32, agents: usize, g: &mut [f32], sq: &mut [f32]) {
    let bn = agents as f32;
    for ((g, sq), &m) in g.iter_mut().zip(sq.iter_mut()).zip(mu) {
        let m = m.clamp(-1.0 + 1e-6, 1.0 - 1e-6);
        let u = m.atanh();
        *sq = u * u;
        *g += 2.0 * beta * u / (1.0 - m * m) / bn;
    }
}

/// The pre-tanh penalty from [`pretanh_grad`]'s `sq`: `beta` times their sum in index order over
/// `agents` (both paths).
pub fn pretanh_loss(sq: &[f32], beta: f32, agents: usize) -> f32 {
    let mut s = 0f32;
    for &v in sq {
        s += v;
    }
    beta * s / agents as f32
}

/// Whether DDPG's update (and TD3's and SAC's) runs fused on the device: the device is attached
/// (`Learner::use_device`), the actor loss is the plain `-mean Q` or TD3+BC's (`td3bc_alpha >
/// 0`; CRR's, `train.crr`, takes the per-pass path), with or without the pre-tanh penalty and the anchor term (the anchor with the critics'
/// Adam on the device and without observation normalisation; else the per-pass path), the
/// batch fits one
/// storage binding per buffer (a larger one takes the per-pass path, which cuts it into
/// chunks), and for twin critics (TD3) both step plainly on the device (observation
/// normalisation steps them on the host: per-pass path).
pub fn fused_applies(l: &Learner, b: &Batch, t: &TrainConfig) -> bool {
    fused_applies_to(l, b.slots(), t)
}

/// [`fused_applies`] for a batch of `slots` slots (decided before sampling it).
pub fn fused_applies_to(l: &Learner, slots: usize, t: &TrainConfig) -> bool {
    // CRR's objective (`train.crr`, DDPG / TD3 only: SAC keeps its own loss) has no fused
    // kernels: the per-pass path.
    if t.crr && !l.algo.stochastic() {
        return false;
    }
    let plain_actor = l.anchor.is_none() || t.anchor() <= 0.0;
    let anchor_ok = |device_adam: bool| {
        plain_actor || (device_adam && l.actor.fold.is_none() && l.critic.fold.is_none())
    };
    let twin_ok = |device_adam: bool| {
        l.critic2
            .as_ref()
            .is_none_or(|c| device_adam && c.fold.is_none() && l.critic.fold.is_none())
    };
    l.fused.as_ref().is_some_and(|f| {
        let f = f.lock();
        anchor_ok(f.device_adam)
            && twin_ok(f.device_adam)
            && f.fits(&l.actor.net, &l.critic.net, slots)
    })
}

/// Whether a batch of `slots` slots for DDPG's update (and TD3's and SAC's) should be sampled
/// without host observations, its `s` and `s'` observed on the device from the slots' compact
/// states (`Batch::device_obs`, `train::algo::common::fused_q::BatchObs::Slots`): the update runs fused
/// ([`fused_applies_to`]), the fused state allows it (`FusedQ::device_obs`, the default) and the
/// networks read the raw observations (no observation normalisation: with `train.obs_norm`
/// the passes read observations normalised on the host, `Slot::pass_obs`, so those stay host-built
/// and uploaded). n-step returns are covered: `s'` is then the state after the last slot followed.
pub fn device_obs_applies(l: &Learner, slots: usize, t: &TrainConfig) -> bool {
    let raw_obs = l.slots().iter().all(|s| s.fold.is_none());
    raw_obs
        && fused_applies_to(l, slots, t)
        && l.fused.as_ref().is_some_and(|f| f.lock().device_obs)
}

/// The device half of a fused DDPG / TD3 update (`train::algo::common::fused_q`; SAC's: [`fused_passes`]),
/// the critics and the actor (`actor_now`) stepped, their targets not: `noise` = TD3's target
/// smoothing noise (twin critics), drawn by the caller. With the critics' plain Adam step the
/// critics step on the device and the whole update is one submission and one readback (their
/// stepped state, the actor gradient, the loss vectors); else (DDPG with observation
/// normalisation) one readback per phase with the critic's Adam on the host between them. The
/// actor's Adam step stays on the host.
pub fn fused_step(
    l: &mut Learner,
    b: &Batch,
    t: &TrainConfig,
    noise: Option<&[f32]>,
    actor_now: bool,
) -> Result<FusedOut, UpdateError> {
    let out = fused_passes(l, b, t, noise.map(|n| (n, None)), actor_now)?;
    if out.q_actor.is_some() {
        if let Some(t) = bad_grad_tensor(&l.actor) {
            return Err(UpdateError::NonFinite(t));
        }
        l.actor.step();
    }
    Ok(out)
}

/// [`fused_step`] without the actor's Adam step (its gradient is in `l.actor.grads` when
/// `q_actor` is `Some`): `twin = (noise, sac)`, SAC's inputs with the entropy term and the
/// policy's noise (the phase-1 actor is then the current one, not the target).
pub fn fused_passes(
    l: &mut Learner,
    b: &Batch,
    t: &TrainConfig,
    twin: Option<(&[f32], Option<SacInputs<'_>>)>,
    actor_now: bool,
) -> Result<FusedOut, UpdateError> {
    let dev = l.fused.clone().ok_or(UpdateError::Missing("fused"))?;
    let mut dev = dev.lock();
    let device = |e: crate::gpu::GpuError| UpdateError::Nn(NnError::Device(e.to_string()));
    let disc = slot_discounts(b, t.gamma);
    let sac = twin.as_ref().is_some_and(|w| w.1.is_some());
    // The passes' inputs ([`Slot::pass_inputs`]: with observation normalisation the networks
    // read normalised observations at `theta`; every slot's fold has the same statistics).
    let c2_params = l
        .critic2
        .as_ref()
        .map(|c2| (c2.pass_params(&c2.target), c2.pass_params(&c2.p)));
    let twin = match (twin, c2_params.as_ref()) {
        (Some((noise, sac)), Some((c2_target, c2_p))) => Some(TwinInputs {
            critic_target: c2_target,
            critic: c2_p,
            noise,
            sac,
        }),
        (None, None) => None,
        _ => return Err(UpdateError::Missing("critic2 or its target noise")),
    };
    let actor_target = l
        .actor
        .pass_params(if sac { &l.actor.p } else { &l.actor.target });
    let (critic_target, critic_p) = (
        l.critic.pass_params(&l.critic.target),
        l.critic.pass_params(&l.critic.p),
    );
    // The local masks: a centralised critic's device networks read all-visible ones of their
    // own (`GpuNet::with_view`), the actor these.
    let (obs, next) = (
        l.critic.normalized_obs(&b.obs),
        l.critic.normalized_obs(&b.next),
    );
    let obs = match (b.has_host_obs(), &b.params) {
        (true, _) => BatchObs::Host {
            obs: (&*obs).into(),
            next: (&*next).into(),
        },
        // The device observes the raw states: only without a fold (`device_obs_applies`).
        (false, Some(params)) if l.critic.fold.is_none() && l.actor.fold.is_none() => {
            BatchObs::Slots {
                states: &b.states,
                params,
            }
        }
        _ => return Err(UpdateError::Missing("the batch's observations or states")),
    };
    let x = UpdateInputs {
        params: (&actor_target, &critic_target, &critic_p),
        nets: (&l.actor.net, &l.critic.net),
        global_q: l.critic.global_q(),
        obs,
        act: &b.act,
        rew: &b.rew,
        disc: &disc,
        done: &b.done,
        twin,
        // SAC's actor objective has neither TD3+BC's terms nor the penalty.
        td3bc_alpha: if sac { 0.0 } else { t.td3bc_alpha },
        pretanh_penalty: if sac { 0.0 } else { t.pretanh_penalty },
        anchor: l
            .anchor
            .as_deref()
            .filter(|_| t.anchor() > 0.0)
            .map(|p0| (p0, t.anchor())),
    };
    let out = if l.critic.fold.is_none() && dev.device_adam {
        let (mut c, mut c2) = (CriticState::default(), CriticState::default());
        let actor = actor_now.then_some((&l.actor.p[..], &mut l.actor.grads[..]));
        let twin_state = l.critic2.as_ref().map(|s| (&s.adam, &mut c2));
        let o = dev
            .update(&x, &l.critic.adam, actor, &mut c, twin_state)
            .map_err(device)?;
        store_device_critics(l, c, c2)?;
        o
    } else {
        if sac {
            return Err(UpdateError::Missing(
                "the critics' Adam on the device (fused SAC)",
            ));
        }
        let c = dev.critic_pass(&x, &mut l.critic.grads).map_err(device)?;
        if let Some(t) = bad_grad_tensor(&l.critic) {
            return Err(UpdateError::NonFinite(t));
        }
        l.critic.step();
        let (q_actor, squares) = match actor_now {
            true => {
                let (ap, cp) = (
                    l.actor.pass_params(&l.actor.p),
                    l.critic.pass_params(&l.critic.p),
                );
                let (q, sq) = dev
                    .actor_pass((&ap, &cp), &mut l.actor.grads)
                    .map_err(device)?;
                (Some(q), sq)
            }
            false => (None, Default::default()),
        };
        FusedOut {
            q: c.q,
            y: c.y,
            q2: None,
            q_actor,
            d_act: None,
            squares,
        }
    };
    Ok(out)
}

/// The critics' gradients, parameters and Adam moments after their Adam step on the device
/// (the second critic's too, with two), each gradient checked.
fn store_device_critics(
    l: &mut Learner,
    c: CriticState,
    c2: CriticState,
) -> Result<(), UpdateError> {
    let twin = l.critic2.as_mut().map(|s| (s, c2));
    for (s, c) in [(&mut l.critic, c)].into_iter().chain(twin) {
        s.grads = c.grads;
        if let Some(t) = bad_grad_tensor(s) {
            return Err(UpdateError::NonFinite(t));
        }
        s.p = c.p;
        s.adam.m = c.m;
        s.adam.v = c.v;
        s.adam.t += 1;
    }
    Ok(())
}

/// `losses/anchor` of a fused update from the read-back squares of `agents` agents: the anchor
/// term's loss (unweighted, as [`Learner::anchor_grad`] returns it), TD3+BC's BC loss, then the
/// pre-tanh penalty added, as [`actor_step`] adds them.
pub fn fused_anchor(sq: &ActorSquares, agents: usize, t: &TrainConfig) -> Option<f32> {
    // The anchor's terms summed as TD3+BC's squares are (`bc_loss`: index order, over `B`).
    let mut anchor: Option<f32> = sq.anchor.as_ref().map(|sq| bc_loss(sq, agents));
    if let Some(sq) = &sq.bc {
        anchor = Some(anchor.unwrap_or(0.0) + bc_loss(sq, agents));
    }
    if let Some(sq) = &sq.pretanh {
        anchor = Some(anchor.unwrap_or(0.0) + pretanh_loss(sq, t.pretanh_penalty, agents));
    }
    anchor
}

/// An off-policy minibatch update: `(learner, batch, config, rng, train_actor)`.
pub type StepFn =
    fn(&mut Learner, &Batch, &TrainConfig, &mut SplitMix64, bool) -> Result<Losses, UpdateError>;

/// What tells DDPG, TD3 and SAC apart; the rest of their [`Algorithm`] is the one below (the
/// penalty scales of [`penalty_scale`], the fused device update, [`minibatch_updates`]).
pub trait OffPolicy: Sync {
    const NAME: &'static str;
    /// Twin Q critics (TD3, SAC), else one (DDPG).
    const TWIN: bool;
    /// A Gaussian policy (SAC), else a deterministic actor.
    const STOCHASTIC: bool;
    /// One minibatch update of the sampled batch (its last argument `train_actor = false`: the
    /// critics only).
    const STEP: StepFn;
}

impl<T: OffPolicy> Algorithm for T {
    fn name(&self) -> &'static str {
        T::NAME
    }
    fn critics(&self) -> Critics {
        if T::TWIN {
            Critics::TwinQ
        } else {
            Critics::OneQ
        }
    }
    fn stochastic(&self) -> bool {
        T::STOCHASTIC
    }
    fn penalty_scale(&self, t: &TrainConfig, stage: Stage) -> f32 {
        penalty_scale(t, stage)
    }
    fn use_device(&self, l: &mut Learner, ctx: &GpuContext, nbr_critic: bool) {
        use_device(l, ctx, nbr_critic)
    }
    fn update(
        &self,
        l: &mut Learner,
        replay: &Replay,
        batch: &mut Batch,
        rng: &mut SplitMix64,
        c: &UpdateCtx,
        t: &TrainConfig,
    ) -> Result<Vec<Losses>, UpdateError> {
        minibatch_updates(l, replay, batch, rng, c, t, T::STEP)
    }
}

/// The eq. 8 penalty factor of DDPG's, TD3's and SAC's learner: `train.offpolicy_penalty_scale`
/// in pre-training, `train.offpolicy_rl_penalty_scale` (unset: the same) in the RL phase.
pub fn penalty_scale(t: &TrainConfig, stage: Stage) -> f32 {
    match stage {
        Stage::Pretrain => t.offpolicy_penalty_scale,
        Stage::Rl => t.offpolicy_rl_penalty(),
    }
}

/// Attaches the fused update ([`FusedQ`]) unless a critic reads its neighbours' actions
/// (`Learner::use_device`).
pub fn use_device(l: &mut Learner, ctx: &GpuContext, nbr_critic: bool) {
    if !nbr_critic {
        l.fused = Some(FusedPasses(Arc::new(Mutex::new(FusedQ::new(ctx)))));
    }
}

/// An off-policy iteration: `updates_per_iter` minibatch updates (`step`: DDPG's, TD3's or
/// SAC's, given the batch, `rng` and whether the actor trains) from the ring once
/// `warmup_slots` env-slots are in it (the actor only after `actor_delay_iters`).
pub fn minibatch_updates(
    l: &mut Learner,
    replay: &Replay,
    batch: &mut Batch,
    rng: &mut SplitMix64,
    c: &UpdateCtx,
    t: &TrainConfig,
    mut step: impl FnMut(
        &mut Learner,
        &Batch,
        &TrainConfig,
        &mut SplitMix64,
        bool,
    ) -> Result<Losses, UpdateError>,
) -> Result<Vec<Losses>, UpdateError> {
    if c.env_steps < t.warmup_slots as u64 {
        return Ok(Vec::new());
    }
    let train_actor = c.iter >= t.actor_delay_iters;
    let mut all = Vec::with_capacity(t.updates_per_iter as usize);
    // The fused device update observes the sampled slots itself where it can.
    batch.device_obs = device_obs_applies(l, t.batch_slots as usize, t);
    for _ in 0..t.updates_per_iter {
        let n_step = (t.n_step as usize, c.envs, t.gamma);
        batch.sample_n(replay, c.p, t.batch_slots as usize, n_step, rng);
        if let Some(shaping) = t.link_shaping() {
            batch.shape_links(replay, c.p.r_comm2.sqrt(), shaping, t.gamma);
        }
        let f = l.reward_factor();
        if f != 1.0 {
            batch.rew.iter_mut().for_each(|r| *r *= f);
        }
        all.push(step(l, batch, t, rng, train_actor)?);
    }
    Ok(all)
}

#[cfg(test)]
mod tests {
    use super::{bc_loss, crr_grad, pretanh_penalty};

    #[test]
    fn crr_regresses_only_onto_actions_the_critic_ranks_above_the_actors() {
        // Three agents, 2-d actions. Agent 0's replay action is rated above the actor's (kept),
        // agent 1's below (dropped), agent 2's equal (dropped: the filter is strict).
        let mu = [0.1f32, -0.2, 0.5, 0.5, 0.0, 0.3];
        let a = [0.4f32, -0.6, -1.0, 1.0, 0.9, -0.9];
        let (q_data, q_pi) = ([2.0f32, 1.0, 3.0], [1.5f32, 1.2, 3.0]);
        let mut g = vec![0.25f32; 6];
        let mut sq = vec![9.0f32; 3];
        let kept = crr_grad(&mu, &a, (&q_data, &q_pi), &mut g, &mut sq);
        assert_eq!(kept, 1.0 / 3.0);
        // By hand: g += 2 (mu - a) / 3 for agent 0 only, added to what was there.
        let want_g = [
            0.25 + 2.0 * (0.1 - 0.4) / 3.0,
            0.25 + 2.0 * (-0.2 + 0.6) / 3.0,
            0.25,
            0.25,
            0.25,
            0.25,
        ];
        for (x, w) in g.iter().zip(want_g) {
            assert!((x - w).abs() < 1e-6, "{g:?}");
        }
        assert_eq!(sq[1], 0.0);
        assert_eq!(sq[2], 0.0);
        let loss = bc_loss(&sq, 3);
        let want = ((0.1f32 - 0.4).powi(2) + (-0.2f32 + 0.6).powi(2)) / 3.0;
        assert!((loss - want).abs() < 1e-6, "{loss} vs {want}");
        // The gradient is the loss's (central differences in f64, the filter held fixed).
        let f = |m: &[f64]| ((m[0] - 0.4).powi(2) + (m[1] + 0.6).powi(2)) / 3.0;
        for j in 0..2 {
            let h = 1e-6;
            let mut hi: Vec<f64> = mu.iter().map(|&v| v as f64).collect();
            let mut lo = hi.clone();
            hi[j] += h;
            lo[j] -= h;
            let fd = (f(&hi) - f(&lo)) / (2.0 * h);
            assert!(
                ((g[j] - 0.25) as f64 - fd).abs() < 1e-5,
                "{j}: {} vs {fd}",
                g[j]
            );
        }
        // Nothing rated above the actor: no pull at all.
        let below = q_pi.map(|q| q - 1.0);
        let mut g0 = vec![0f32; 6];
        assert_eq!(crr_grad(&mu, &a, (&below, &q_pi), &mut g0, &mut sq), 0.0);
        assert!(g0.iter().chain(&sq).all(|&v| v == 0.0));
    }

    #[test]
    fn pretanh_penalty_by_hand_and_against_central_differences() {
        // Two agents' actions; beta 0.5. By hand: u = atanh(mu), penalty = beta sum u^2 / B.
        let a = [0.0f32, 0.5, -0.9, 0.99];
        let beta = 0.5;
        let mut d = vec![0f32; 4];
        let p = pretanh_penalty(&a, beta, &mut d);
        let want: f64 = a.iter().map(|&m| (m as f64).atanh().powi(2)).sum::<f64>() * 0.5 / 2.0;
        assert!((p as f64 - want).abs() < 1e-5, "{p} vs {want}");
        // Zero at mu = 0, growing towards saturation, pushing mu back towards 0.
        assert_eq!(d[0], 0.0);
        assert!(d[1] > 0.0 && d[2] < 0.0 && d[3] > d[1]);
        let f = |x: &[f64]| x.iter().map(|m| m.atanh().powi(2)).sum::<f64>() * 0.5 / 2.0;
        for i in 0..4 {
            let h = 1e-6;
            let mut hi: Vec<f64> = a.iter().map(|&v| v as f64).collect();
            let mut lo = hi.clone();
            hi[i] += h;
            lo[i] -= h;
            let fd = (f(&hi) - f(&lo)) / (2.0 * h);
            // f32 gradient against the f64 derivative: relative 1e-4 (the 1 - mu^2 near 0.99).
            assert!(
                (d[i] as f64 - fd).abs() <= 1e-4 * fd.abs().max(1.0),
                "{i}: {} vs {fd}",
                d[i]
            );
        }
        // Out-of-range and saturated actions stay finite.
        let mut d2 = vec![0f32; 2];
        assert!(pretanh_penalty(&[1.0, -1.5], beta, &mut d2).is_finite());
        assert!(d2.iter().all(|g| g.is_finite()));
    }
}
