//! SAC (Haarnoja et al. 2018) with a fixed temperature `sac_alpha`, twin critics, and a Gaussian
//! policy whose mean is the actor's `tanh` output and whose log-std is a state-independent
//! parameter (`actor.log_std`). Actions are the reparameterised sample `a = mu + sigma * eps`,
//! unsquashed (the environment clamps to [-1, 1]), so `log pi` is the exact Gaussian density.
//! With `--backend gpu` the update runs fused on the device where DDPG's and TD3's do
//! (`offpolicy::fused_applies`; the anchor term included; observation normalisation and batches
//! over one storage binding take the per-pass path): the noise `sigma eps` of both samples is drawn here
//! from the same stream as the CPU path, uploaded and added to the actor's mean on the device,
//! `alpha log pi` (a function of the noise alone) is computed here and subtracted in the TD
//! target kernel, the critics step by Adam on the device, and the update reads back once (the
//! critics' state, the actor gradient, `Q1(s, a)` and `dL/da` for the log-std gradient below).

use crate::config::TrainConfig;
use crate::train::agent::{bad_grad_tensor, Learner};
use crate::train::algo::common::fused_q::SacInputs;
use crate::train::algo::common::offpolicy::{
    critic_step, fused_anchor, fused_applies, fused_passes, sq_err_sum, OffPolicy, StepFn,
};
use crate::train::algo::common::{LOG_STD_MAX, LOG_STD_MIN};
use crate::train::batch::Batch;
use crate::train::rng::SplitMix64;
use crate::train::{Losses, UpdateError};

const HALF_LN_2PI: f32 = 0.918_938_5;

/// `a = mu + sigma eps` for every agent; returns `log pi(a)` per agent and fills `eps`.
fn sample(
    mu: &[f32],
    ls: [f32; 2],
    rng: &mut SplitMix64,
    a: &mut Vec<f32>,
    eps: &mut Vec<f32>,
) -> Vec<f32> {
    let logp = draw(mu.len() / 2, ls, rng, a, eps);
    for (x, &m) in a.iter_mut().zip(mu) {
        *x += m;
    }
    logp
}

/// The noise of [`sample`] for `agents` agents: `noise = sigma eps` (`[B, 2]`, the fused
/// update adds the mean on the device), `eps`; returns `log pi` per agent (a function of `eps`
/// and `ls` alone).
fn draw(
    agents: usize,
    ls: [f32; 2],
    rng: &mut SplitMix64,
    noise: &mut Vec<f32>,
    eps: &mut Vec<f32>,
) -> Vec<f32> {
    noise.clear();
    eps.clear();
    let mut logp = Vec::with_capacity(agents);
    for _ in 0..agents {
        let mut lp = 0f32;
        for j in 0..2 {
            let e = rng.normal();
            eps.push(e);
            noise.push(ls[j].exp() * e);
            lp += -0.5 * e * e - ls[j] - HALF_LN_2PI;
        }
        logp.push(lp);
    }
    logp
}

/// The log-std gradient (the actor's backward left zeros there), the actor's Adam step and the
/// log-std bounds; returns the actor loss `mean(alpha log pi - Q)`.
fn actor_finish(
    l: &mut Learner,
    (q, d_a, eps, logp): (&[f32], &[f32], &[f32], &[f32]),
    ls: [f32; 2],
    alpha: f32,
) -> Result<f32, UpdateError> {
    let r = l
        .actor
        .net
        .log_std_range()
        .ok_or(UpdateError::Missing("actor.log_std"))?;
    for j in 0..2 {
        // d/dlog sigma_j of mean(alpha log pi - Q) = -alpha + sum_b d_a[b, j] sigma_j eps[b, j].
        let s: f32 = (0..q.len())
            .map(|bi| d_a[2 * bi + j] * eps[2 * bi + j])
            .sum();
        l.actor.grads[r.start + j] = -alpha + s * ls[j].exp();
    }
    if let Some(tn) = bad_grad_tensor(&l.actor) {
        return Err(UpdateError::NonFinite(tn));
    }
    l.actor.step();
    for v in &mut l.actor.p[r] {
        *v = v.clamp(LOG_STD_MIN, LOG_STD_MAX);
    }
    let bn = q.len() as f32;
    Ok((0..q.len()).map(|i| alpha * logp[i] - q[i]).sum::<f32>() / bn)
}

/// [`update`] fused on the device (see the module doc; `offpolicy::fused_passes`, one readback):
/// the same random draws in the same order, the losses and soft targets on the host.
fn fused_update(
    l: &mut Learner,
    b: &Batch,
    t: &TrainConfig,
    rng: &mut SplitMix64,
    (train_actor, ls): (bool, [f32; 2]),
) -> Result<Losses, UpdateError> {
    let alpha = t.sac_alpha;
    let agents = b.agents();
    let (mut noise2, mut eps) = (Vec::new(), Vec::new());
    let logp2 = draw(agents, ls, rng, &mut noise2, &mut eps);
    let entropy: Vec<f32> = logp2.iter().map(|&lp| alpha * lp).collect();
    let mut noise = Vec::new();
    let logp = match train_actor {
        true => draw(agents, ls, rng, &mut noise, &mut eps),
        false => Vec::new(),
    };
    let sac = SacInputs {
        entropy: &entropy,
        actor_noise: &noise,
    };
    let f = fused_passes(l, b, t, Some((&noise2, Some(sac))), train_actor)?;
    let q2 = f.q2.ok_or(UpdateError::Missing("critic2"))?;
    let bn = f.q.len() as f32;
    let mean_q = f.q.iter().sum::<f32>() / bn;
    let mut out = vec![
        ("losses/critic", sq_err_sum(&f.q, &f.y) / bn),
        ("losses/critic2", sq_err_sum(&q2, &f.y) / bn),
    ];
    if let (Some(q), Some(d_a)) = (f.q_actor, f.d_act) {
        let aloss = actor_finish(l, (&q, &d_a, &eps, &logp), ls, alpha)?;
        out.push(("losses/actor", aloss));
        out.push(("losses/q_mean", mean_q));
        out.push(("charts/log_std", 0.5 * (ls[0] + ls[1])));
        if let Some(v) = fused_anchor(&f.squares, agents, t) {
            out.push(("losses/anchor", v));
        }
    } else {
        out.push(("losses/q_mean", mean_q));
    }
    l.critic.soft_update(t.tau);
    if let Some(c) = l.critic2.as_mut() {
        c.soft_update(t.tau);
    }
    l.updates += 1;
    Ok(out)
}

/// SAC in the registry ([`crate::train::algo::Algo::imp`]).
pub struct Sac;

impl OffPolicy for Sac {
    const NAME: &'static str = "sac";
    const TWIN: bool = true;
    const STOCHASTIC: bool = true;
    const STEP: StepFn = update;
}

// ---- ALGO LOGIC ----

/// One SAC update.
pub fn update(
    l: &mut Learner,
    b: &Batch,
    t: &TrainConfig,
    rng: &mut SplitMix64,
    train_actor: bool,
) -> Result<Losses, UpdateError> {
    let ls = l.log_std().ok_or(UpdateError::Missing("actor.log_std"))?;
    let alpha = t.sac_alpha;
    if fused_applies(l, b, t) {
        return fused_update(l, b, t, rng, (train_actor, ls));
    }
    b.require_host_obs()?;
    // Critic targets with the current policy at s'.
    let mut mu2 = Vec::new();
    l.actor.forward(&b.next, None, &mut mu2)?;
    let (mut a2, mut eps) = (Vec::new(), Vec::new());
    let logp2 = sample(&mu2, ls, rng, &mut a2, &mut eps);
    let (mut q1, mut q2) = (Vec::new(), Vec::new());
    l.critic.forward_target(&b.next, Some(&a2), &mut q1)?;
    l.critic2
        .as_mut()
        .ok_or(UpdateError::Missing("critic2"))?
        .forward_target(&b.next, Some(&a2), &mut q2)?;
    let y: Vec<f32> = (0..b.agents())
        .map(|i| {
            b.rew[i]
                + b.discount(i, t.gamma)
                    * (1.0 - b.done_agent(i))
                    * (q1[i].min(q2[i]) - alpha * logp2[i])
        })
        .collect();
    let (c1, mean_q) = critic_step(l, 0, b, &y)?;
    let (c2, _) = critic_step(l, 1, b, &y)?;
    if !train_actor {
        for c in [Some(&mut l.critic), l.critic2.as_mut()]
            .into_iter()
            .flatten()
        {
            c.soft_update(t.tau);
        }
        l.updates += 1;
        return Ok(vec![
            ("losses/critic", c1),
            ("losses/critic2", c2),
            ("losses/q_mean", mean_q),
        ]);
    }
    // Actor: minimise mean(alpha log pi(a|s) - Q1(s, a)), a = mu(s) + sigma eps.
    let mut mu = Vec::new();
    l.actor.forward(&b.obs, None, &mut mu)?;
    let mut a = Vec::new();
    let logp = sample(&mu, ls, rng, &mut a, &mut eps);
    let mut q = Vec::new();
    l.critic.forward(&b.obs, Some(&a), &mut q)?;
    let bn = q.len() as f32;
    let d_q = vec![-1.0 / bn; q.len()];
    let mut d_a = vec![0f32; a.len()];
    l.critic.backward(&b.obs, Some(&a), &d_q, Some(&mut d_a))?;
    // da/dmu = 1: the mean's gradient is d_a, plus the anchor term on the mean.
    let mut d_mu = d_a.clone();
    let anchor = l.anchor_grad(&b.obs, &mu, t.anchor(), &mut d_mu)?;
    l.actor.backward(&b.obs, None, &d_mu, None)?;
    let aloss = actor_finish(l, (&q, &d_a, &eps, &logp), ls, alpha)?;
    l.critic.soft_update(t.tau);
    if let Some(c) = l.critic2.as_mut() {
        c.soft_update(t.tau);
    }
    l.updates += 1;
    let mut out = vec![
        ("losses/critic", c1),
        ("losses/critic2", c2),
        ("losses/actor", aloss),
        ("losses/q_mean", mean_q),
        ("charts/log_std", 0.5 * (ls[0] + ls[1])),
    ];
    if let Some(v) = anchor {
        out.push(("losses/anchor", v));
    }
    Ok(out)
}
