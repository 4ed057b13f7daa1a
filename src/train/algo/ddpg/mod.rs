//! DDPG (Lillicrap et al. 2016) with parameter sharing: one actor and one Q critic for all UAVs,
//! each agent's own eq. 8 reward, targets updated softly.
//!
//! Per update, over the B agents of a sampled batch:
//! `y = r + gamma (1 - done) Q'(s', mu'(s'))`, critic loss `mean (Q(s, a) - y)^2`,
//! actor loss `-mean Q(s, mu(s))` (gradient `dQ/da` through the critic into the actor); with
//! `train.td3bc_alpha > 0` the TD3+BC objective `-alpha Q / mean|Q| + (mu(s) - a)^2` instead;
//! `train.pretanh_penalty = beta > 0` adds `beta mean |u|^2`, `u = atanh(mu(s))` the actor's
//! pre-tanh output, against saturated actions.
//!
//! With `--backend gpu` the update runs fused on the device where it can
//! ([`offpolicy::fused_applies`]); the shared pieces are in [`super::common::offpolicy`].

use super::common::offpolicy::{
    actor_step, critic_step, fused_anchor, fused_applies, fused_step, slot_discounts, sq_err_sum,
    td_target, OffPolicy, StepFn,
};
use crate::config::TrainConfig;
use crate::train::agent::Learner;
use crate::train::batch::Batch;
use crate::train::{Losses, UpdateError};

/// DDPG in the registry ([`super::Algo::imp`]).
pub struct Ddpg;

impl OffPolicy for Ddpg {
    const NAME: &'static str = "ddpg";
    const TWIN: bool = false;
    const STOCHASTIC: bool = false;
    const STEP: StepFn = |l, b, t, _, train_actor| update(l, b, t, train_actor);
}

// ---- ALGO LOGIC ----

/// One DDPG update.
/// `train_actor = false` updates only the critic (the actor-delay phase after pre-training).
pub fn update(
    l: &mut Learner,
    b: &Batch,
    t: &TrainConfig,
    train_actor: bool,
) -> Result<Losses, UpdateError> {
    if fused_applies(l, b, t) {
        return fused_update(l, b, t, train_actor);
    }
    b.require_host_obs()?;
    // Targets from the target actor and critic.
    let mut a2 = Vec::new();
    l.actor.forward_target(&b.next, None, &mut a2)?;
    let mut q2 = Vec::new();
    l.critic.forward_target(&b.next, Some(&a2), &mut q2)?;
    let mut y = Vec::new();
    let disc = slot_discounts(b, t.gamma);
    td_target(&q2, None, (&b.rew, &disc, &b.done), b.uavs(), &mut y);
    let (closs, mean_q) = critic_step(l, 0, b, &y)?;
    let mut out = vec![("losses/critic", closs), ("losses/q_mean", mean_q)];
    if train_actor {
        actor_step(l, b, t, &mut out)?;
        l.actor.soft_update(t.tau);
    }
    l.critic.soft_update(t.tau);
    l.updates += 1;
    Ok(out)
}

/// [`update`] fused on the device ([`fused_step`]); the losses summed on the host in the CPU
/// path's order, the soft targets on the host.
fn fused_update(
    l: &mut Learner,
    b: &Batch,
    t: &TrainConfig,
    train_actor: bool,
) -> Result<Losses, UpdateError> {
    let f = fused_step(l, b, t, None, train_actor)?;
    let bn = f.q.len() as f32;
    let closs = sq_err_sum(&f.q, &f.y) / bn;
    let mean_q = f.q.iter().sum::<f32>() / bn;
    let mut out = vec![("losses/critic", closs), ("losses/q_mean", mean_q)];
    if let Some(q) = f.q_actor {
        out.push(("losses/actor", -q.iter().sum::<f32>() / bn));
        if let Some(v) = fused_anchor(&f.squares, q.len(), t) {
            out.push(("losses/anchor", v));
        }
        l.actor.soft_update(t.tau);
    }
    l.critic.soft_update(t.tau);
    l.updates += 1;
    Ok(out)
}
