//! TD3 (Fujimoto et al. 2018): DDPG with twin critics (the smaller target Q), target policy
//! smoothing (clipped Gaussian noise on the target action) and delayed actor/target updates.
//! With `--backend gpu` the update runs fused on the device where DDPG's does
//! (`offpolicy::fused_applies`): one readback per update, the noise drawn on the host from the same
//! stream and uploaded.

use crate::config::TrainConfig;
use crate::train::agent::{rollout_actions, Learner};
use crate::train::algo::common::offpolicy::{
    actor_step, critic_step, fused_anchor, fused_applies, fused_step, slot_discounts, sq_err_sum,
    td_target, OffPolicy, StepFn,
};
use crate::train::batch::Batch;
use crate::train::rng::SplitMix64;
use crate::train::{Losses, UpdateError};

/// TD3 in the registry ([`crate::train::algo::Algo::imp`]).
pub struct Td3;

impl OffPolicy for Td3 {
    const NAME: &'static str = "td3";
    const TWIN: bool = true;
    const STOCHASTIC: bool = false;
    const STEP: StepFn = update;
}

// ---- ALGO LOGIC ----

/// One TD3 update (the actor and targets move every `td3_policy_delay` calls).
pub fn update(
    l: &mut Learner,
    b: &Batch,
    t: &TrainConfig,
    rng: &mut SplitMix64,
    train_actor: bool,
) -> Result<Losses, UpdateError> {
    if fused_applies(l, b, t) {
        let noise = smoothing_noise(b.agents(), t, rng);
        return fused_update(l, b, t, &noise, train_actor);
    }
    b.require_host_obs()?;
    let mut mu2 = Vec::new();
    l.actor.forward_target(&b.next, None, &mut mu2)?;
    // `clamp(mu'(s') + eps, -1, 1)`: the rollout's exploration step, the twin of the kernel the
    // fused update runs.
    let mut a2 = smoothing_noise(b.agents(), t, rng);
    rollout_actions(&mu2, &mut a2, true);
    let mut q1 = Vec::new();
    let mut q2 = Vec::new();
    l.critic.forward_target(&b.next, Some(&a2), &mut q1)?;
    l.critic2
        .as_mut()
        .ok_or(UpdateError::Missing("critic2"))?
        .forward_target(&b.next, Some(&a2), &mut q2)?;
    let mut y = Vec::new();
    let disc = slot_discounts(b, t.gamma);
    td_target(&q1, Some(&q2), (&b.rew, &disc, &b.done), b.uavs(), &mut y);
    let (c1, mean_q) = critic_step(l, 0, b, &y)?;
    let (c2, _) = critic_step(l, 1, b, &y)?;
    l.updates += 1;
    let mut out = vec![
        ("losses/critic", c1),
        ("losses/critic2", c2),
        ("losses/q_mean", mean_q),
    ];
    if l.updates.is_multiple_of(t.td3_policy_delay as u64) {
        if train_actor {
            actor_step(l, b, t, &mut out)?;
            l.actor.soft_update(t.tau);
        }
        l.critic.soft_update(t.tau);
        if let Some(c) = l.critic2.as_mut() {
            c.soft_update(t.tau);
        }
    }
    Ok(out)
}

/// The target policy smoothing noise of a batch of `agents` (`[B, 2]`): `clip(sigma eps, -c, c)`,
/// drawn in the order the CPU path adds it to the target actions.
fn smoothing_noise(agents: usize, t: &TrainConfig, rng: &mut SplitMix64) -> Vec<f32> {
    (0..agents * 2)
        .map(|_| (t.td3_target_noise * rng.normal()).clamp(-t.td3_noise_clip, t.td3_noise_clip))
        .collect()
}

/// [`update`] fused on the device (`offpolicy::fused_step`, one readback) from the smoothing
/// `noise` (drawn from the same stream as the CPU path's): the smoothed target actions, both
/// critics and the delayed actor on the device; losses and soft targets on the host as above.
fn fused_update(
    l: &mut Learner,
    b: &Batch,
    t: &TrainConfig,
    noise: &[f32],
    train_actor: bool,
) -> Result<Losses, UpdateError> {
    let targets_now = (l.updates + 1).is_multiple_of(t.td3_policy_delay as u64);
    let f = fused_step(l, b, t, Some(noise), targets_now && train_actor)?;
    let q2 = f.q2.ok_or(UpdateError::Missing("critic2"))?;
    let bn = f.q.len() as f32;
    l.updates += 1;
    let mut out = vec![
        ("losses/critic", sq_err_sum(&f.q, &f.y) / bn),
        ("losses/critic2", sq_err_sum(&q2, &f.y) / bn),
        ("losses/q_mean", f.q.iter().sum::<f32>() / bn),
    ];
    if targets_now {
        if let Some(q) = f.q_actor {
            out.push(("losses/actor", -q.iter().sum::<f32>() / bn));
            if let Some(v) = fused_anchor(&f.squares, q.len(), t) {
                out.push(("losses/anchor", v));
            }
            l.actor.soft_update(t.tau);
        }
        l.critic.soft_update(t.tau);
        if let Some(c) = l.critic2.as_mut() {
            c.soft_update(t.tau);
        }
    }
    Ok(out)
}
