//! DDPG (Lillicrap et al. 2016) with parameter sharing: one actor and one Q critic for all UAVs,
//! each agent's own eq. 8 reward, targets updated softly.
//!
//! Per update, over the B agents of a sampled batch:
//! `y = r + gamma (1 - done) Q'(s', mu'(s'))`, critic loss `mean (Q(s, a) - y)^2`,
//! actor loss `-mean Q(s, mu(s))` (gradient `dQ/da` through the critic into the actor); with
//! `train.td3bc_alpha > 0` the TD3+BC objective `-alpha Q / mean|Q| + (mu(s) - a)^2` instead.

use super::agent::{bad_grad_tensor, Learner};
use super::batch::Batch;
use super::{Losses, UpdateError};
use crate::config::TrainConfig;

// ---- ALGO LOGIC ----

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
    let mut loss = 0f32;
    let d: Vec<f32> = q
        .iter()
        .zip(y)
        .map(|(&q, &y)| {
            loss += (q - y) * (q - y);
            2.0 * (q - y) / bn
        })
        .collect();
    c.backward(&b.obs, Some(&b.act), &d, None)?;
    if let Some(t) = bad_grad_tensor(c) {
        return Err(UpdateError::NonFinite(t));
    }
    c.step();
    let mean_q = q.iter().sum::<f32>() / bn;
    Ok((loss / bn, mean_q))
}

/// Deterministic policy gradient through critic 0, plus the anchor term when
/// `train.anchor_weight > 0` ([`Learner::anchor_grad`]): returns the actor loss `-mean Q` and the
/// anchor loss.
pub fn actor_step(
    l: &mut Learner,
    b: &Batch,
    t: &TrainConfig,
) -> Result<(f32, Option<f32>), UpdateError> {
    let mut a = Vec::new();
    l.actor.forward(&b.obs, None, &mut a)?;
    let mut q = Vec::new();
    l.critic.forward(&b.obs, Some(&a), &mut q)?;
    let bn = q.len() as f32;
    // TD3+BC (Fujimoto & Gu 2021) when `train.td3bc_alpha > 0`: the Q term is scaled by
    // `alpha / mean |Q|` (detached), so its pull no longer depends on the reward's scale, and a
    // BC term `mean (mu(s) - a)^2` towards the replay's actions keeps the actor near the data.
    let lambda = if t.td3bc_alpha > 0.0 {
        t.td3bc_alpha / (q.iter().map(|v| v.abs()).sum::<f32>() / bn).max(1e-6)
    } else {
        1.0
    };
    let d_q = vec![-lambda / bn; q.len()];
    let mut d_a = vec![0f32; a.len()];
    l.critic.backward(&b.obs, Some(&a), &d_q, Some(&mut d_a))?;
    let mut anchor = l.anchor_grad(&b.obs, &a, t.anchor_weight, &mut d_a)?;
    if t.td3bc_alpha > 0.0 {
        let mut bc = 0f32;
        for ((d, &m), &x) in d_a.iter_mut().zip(&a).zip(&b.act) {
            bc += (m - x) * (m - x);
            *d += 2.0 * (m - x) / bn;
        }
        anchor = Some(anchor.unwrap_or(0.0) + bc / bn);
    }
    // The critic's passes use the critic's workspace: the actor's activations are still there.
    l.actor.backward(&b.obs, None, &d_a, None)?;
    if let Some(t) = bad_grad_tensor(&l.actor) {
        return Err(UpdateError::NonFinite(t));
    }
    l.actor.step();
    Ok((-q.iter().sum::<f32>() / bn, anchor))
}

/// One DDPG update.
/// `train_actor = false` updates only the critic (the actor-delay phase after pre-training).
pub fn update(
    l: &mut Learner,
    b: &Batch,
    t: &TrainConfig,
    train_actor: bool,
) -> Result<Losses, UpdateError> {
    // Targets from the target actor and critic.
    let mut a2 = Vec::new();
    l.actor.forward_target(&b.next, None, &mut a2)?;
    let mut q2 = Vec::new();
    l.critic.forward_target(&b.next, Some(&a2), &mut q2)?;
    let y: Vec<f32> = (0..b.agents())
        .map(|i| b.rew[i] + t.gamma * (1.0 - b.done_agent(i)) * q2[i])
        .collect();
    let (closs, mean_q) = critic_step(l, 0, b, &y)?;
    let mut out = vec![("losses/critic", closs), ("losses/q_mean", mean_q)];
    if train_actor {
        let (aloss, anchor) = actor_step(l, b, t)?;
        out.push(("losses/actor", aloss));
        if let Some(v) = anchor {
            out.push(("losses/anchor", v));
        }
        l.actor.soft_update(t.tau);
    }
    l.critic.soft_update(t.tau);
    l.updates += 1;
    Ok(out)
}
