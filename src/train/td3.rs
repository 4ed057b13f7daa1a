//! TD3 (Fujimoto et al. 2018): DDPG with twin critics (the smaller target Q), target policy
//! smoothing (clipped Gaussian noise on the target action) and delayed actor/target updates.

use super::agent::Learner;
use super::batch::Batch;
use super::ddpg::{actor_step, critic_step, slot_discounts, td_target};
use super::rng::SplitMix64;
use super::{Losses, UpdateError};
use crate::config::TrainConfig;

// ---- ALGO LOGIC ----

/// One TD3 update (the actor and targets move every `td3_policy_delay` calls).
pub fn update(
    l: &mut Learner,
    b: &Batch,
    t: &TrainConfig,
    rng: &mut SplitMix64,
    train_actor: bool,
) -> Result<Losses, UpdateError> {
    let mut a2 = Vec::new();
    l.actor.forward_target(&b.next, None, &mut a2)?;
    for a in a2.iter_mut() {
        let eps = (t.td3_target_noise * rng.normal()).clamp(-t.td3_noise_clip, t.td3_noise_clip);
        *a = (*a + eps).clamp(-1.0, 1.0);
    }
    let mut q1 = Vec::new();
    let mut q2 = Vec::new();
    l.critic.forward_target(&b.next, Some(&a2), &mut q1)?;
    l.critic2
        .as_mut()
        .ok_or(UpdateError::Missing("critic2"))?
        .forward_target(&b.next, Some(&a2), &mut q2)?;
    let mut y = Vec::new();
    let disc = slot_discounts(b, t.gamma);
    td_target(&q1, Some(&q2), (&b.rew, &disc, &b.done), b.obs.n, &mut y);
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
            let (aloss, anchor) = actor_step(l, b, t)?;
            out.push(("losses/actor", aloss));
            if let Some(v) = anchor {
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
