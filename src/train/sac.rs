//! SAC (Haarnoja et al. 2018) with a fixed temperature `sac_alpha`, twin critics, and a Gaussian
//! policy whose mean is the actor's `tanh` output and whose log-std is a state-independent
//! parameter (`actor.log_std`). Actions are the reparameterised sample `a = mu + sigma * eps`,
//! unsquashed (the environment clamps to [-1, 1]), so `log pi` is the exact Gaussian density.

use super::agent::{bad_grad_tensor, Learner};
use super::batch::Batch;
use super::ddpg::critic_step;
use super::rng::SplitMix64;
use super::{Losses, UpdateError};
use crate::config::TrainConfig;

const HALF_LN_2PI: f32 = 0.918_938_5;
/// Bounds of the log-std after each step (keeps exp() and the density finite).
pub const LOG_STD_MIN: f32 = -5.0;
pub const LOG_STD_MAX: f32 = 1.0;

/// `a = mu + sigma eps` for every agent; returns `log pi(a)` per agent and fills `eps`.
fn sample(
    mu: &[f32],
    ls: [f32; 2],
    rng: &mut SplitMix64,
    a: &mut Vec<f32>,
    eps: &mut Vec<f32>,
) -> Vec<f32> {
    a.clear();
    eps.clear();
    let mut logp = Vec::with_capacity(mu.len() / 2);
    for pair in mu.chunks(2) {
        let mut lp = 0f32;
        for j in 0..2 {
            let e = rng.normal();
            eps.push(e);
            a.push(pair[j] + ls[j].exp() * e);
            lp += -0.5 * e * e - ls[j] - HALF_LN_2PI;
        }
        logp.push(lp);
    }
    logp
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
    let anchor = l.anchor_grad(&b.obs, &mu, t.anchor_weight, &mut d_mu)?;
    l.actor.backward(&b.obs, None, &d_mu, None)?;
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
    l.critic.soft_update(t.tau);
    if let Some(c) = l.critic2.as_mut() {
        c.soft_update(t.tau);
    }
    l.updates += 1;
    let aloss = (0..q.len()).map(|i| alpha * logp[i] - q[i]).sum::<f32>() / bn;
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
