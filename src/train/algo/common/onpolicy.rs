//! What the on-policy algorithms (`trpo/`, `ppo/`) share: the fresh rollout rebuilt from
//! the replay (slot-major records `r * envs + e`), GAE(lambda) advantages and their
//! normalisation.

use crate::env::{ObsBatch, Params};
use crate::train::replay::{ObsScratch, Replay};

/// One rollout of every env, as the update reads it.
pub struct OnPolicyRollout {
    /// Observations of every record `[recs * n]` agents.
    pub obs: ObsBatch,
    /// Observations after the rollout's last slot `[envs * n]` (the bootstrap).
    pub obs_last: ObsBatch,
    /// `[recs * n, 2]`, `[recs * n]`, `[recs]`.
    pub act: Vec<f32>,
    pub rew: Vec<f32>,
    pub done: Vec<f32>,
    pub scratch: ObsScratch,
}

impl OnPolicyRollout {
    /// The rollout in `replay`, its rewards multiplied by `reward_factor` (the learner's
    /// [`crate::train::normalize::RewardScale`], 1 without it).
    pub fn load(replay: &Replay, p: &Params, envs: usize, reward_factor: f32) -> Self {
        let (n, k) = (replay.n, replay.k);
        let recs = replay.len;
        let slots = recs / envs;
        let idx: Vec<usize> = (0..recs).collect();
        let mut scratch = ObsScratch::default();
        let mut obs = ObsBatch::new(recs, n, k);
        replay.build_obs(p, &idx, false, &mut obs, &mut scratch);
        let last: Vec<usize> = ((slots - 1) * envs..recs).collect();
        let mut obs_last = ObsBatch::new(envs, n, k);
        replay.build_obs(p, &last, true, &mut obs_last, &mut scratch);
        let (mut act, mut rew, mut done) = (Vec::new(), Vec::new(), Vec::new());
        replay.gather(&idx, &mut act, &mut rew, &mut done);
        if reward_factor != 1.0 {
            rew.iter_mut().for_each(|r| *r *= reward_factor);
        }
        Self {
            obs,
            obs_last,
            act,
            rew,
            done,
            scratch,
        }
    }
}

/// GAE(lambda) over a slot-major rollout of `envs` envs x `n` agents: `v` and `rew` are
/// `[slots * envs * n]`, `done` is `[slots * envs]`, `v_last` `[envs * n]` bootstraps the slot
/// after the rollout. Returns the advantages.
#[allow(clippy::too_many_arguments)]
pub fn gae(
    v: &[f32],
    v_last: &[f32],
    rew: &[f32],
    done: &[f32],
    envs: usize,
    n: usize,
    gamma: f32,
    lambda: f32,
) -> Vec<f32> {
    let slots = done.len() / envs.max(1);
    let mut adv = vec![0f32; v.len()];
    for e in 0..envs {
        for i in 0..n {
            let mut g = 0f32;
            for s in (0..slots).rev() {
                let r = s * envs + e;
                let a = r * n + i;
                let nd = 1.0 - done[r];
                let v_next = if s + 1 < slots {
                    v[((s + 1) * envs + e) * n + i]
                } else {
                    v_last[e * n + i]
                };
                let delta = rew[a] + gamma * nd * v_next - v[a];
                g = delta + gamma * lambda * nd * g;
                adv[a] = g;
            }
        }
    }
    adv
}

/// Subtracts from every advantage (`[slots * envs * n]`, slot-major) the mean of its slot over
/// the `envs * n` records of that slot (in f64): the per-slot baseline of
/// `train.ppo_slot_baseline`. The envs of a batch play in lock-step, so one slot's records share
/// the episode's time, and the mean is a baseline of the time alone.
pub fn center_per_slot(adv: &mut [f32], envs: usize, n: usize) {
    let per = (envs * n).max(1);
    for slot in adv.chunks_mut(per) {
        let m = slot.iter().map(|&a| a as f64).sum::<f64>() / slot.len() as f64;
        for a in slot {
            *a = (*a as f64 - m) as f32;
        }
    }
}

/// Mean and (population) variance, in f64.
pub fn mean_var(x: &[f32]) -> (f64, f64) {
    let n = x.len().max(1) as f64;
    let m = x.iter().map(|&v| v as f64).sum::<f64>() / n;
    let v = x.iter().map(|&v| (v as f64 - m).powi(2)).sum::<f64>() / n;
    (m, v)
}

/// `(x - mean) / std` over the whole batch (std floored at 1e-8), in f64.
pub fn normalized(x: &[f32]) -> Vec<f32> {
    let (m, v) = mean_var(x);
    let sd = v.sqrt().max(1e-8);
    x.iter().map(|&a| ((a as f64 - m) / sd) as f32).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gae_matches_hand_worked_values() {
        // One env, one agent, 3 slots, no done: gamma 0.5, lambda 1 -> discounted returns minus V.
        let v = [1.0, 2.0, 3.0];
        let adv = gae(
            &v,
            &[4.0],
            &[1.0, 1.0, 1.0],
            &[0.0, 0.0, 0.0],
            1,
            1,
            0.5,
            1.0,
        );
        // G_2 = 1 + 0.5 * 4 = 3; G_1 = 1 + 0.5 * 3 = 2.5; G_0 = 1 + 0.5 * 2.5 = 2.25.
        let want = [2.25 - 1.0, 2.5 - 2.0, 3.0 - 3.0];
        for (a, w) in adv.iter().zip(want) {
            assert!((a - w).abs() < 1e-6, "{adv:?}");
        }
        // lambda 0: one-step TD errors; a done slot cuts the bootstrap.
        let adv = gae(
            &v,
            &[4.0],
            &[1.0, 1.0, 1.0],
            &[0.0, 1.0, 0.0],
            1,
            1,
            0.5,
            0.0,
        );
        let want = [1.0 + 0.5 * 2.0 - 1.0, 1.0 - 2.0, 1.0 + 0.5 * 4.0 - 3.0];
        for (a, w) in adv.iter().zip(want) {
            assert!((a - w).abs() < 1e-6, "{adv:?}");
        }
    }

    #[test]
    fn the_slot_baseline_centres_each_slot_and_keeps_the_differences_within_it() {
        // 2 slots x 2 envs x 3 agents, slot-major: slot 0 is offset by +10, slot 1 by -4.
        let within = [0.5f32, -1.0, 2.0, 0.0, 1.5, -3.0];
        let mut adv: Vec<f32> = within
            .iter()
            .map(|w| w + 10.0)
            .chain(within.iter().map(|w| w * 2.0 - 4.0))
            .collect();
        let before = adv.clone();
        center_per_slot(&mut adv, 2, 3);
        let (m0, m1) = (
            within.iter().sum::<f32>() / 6.0,
            within.iter().map(|w| w * 2.0).sum::<f32>() / 6.0,
        );
        for (i, (&a, &b)) in adv.iter().zip(&before).enumerate() {
            let (off, m) = if i < 6 { (10.0, m0) } else { (-4.0, m1) };
            assert!((a - (b - off - m)).abs() < 1e-5, "{i}: {adv:?}");
        }
        for slot in adv.chunks(6) {
            assert!(slot.iter().sum::<f32>().abs() < 1e-5, "{adv:?}");
        }
        // A batch whose advantages depend on the slot alone carries no signal once centred.
        let mut flat = vec![3.0f32; 6];
        flat.extend([-7.0f32; 6]);
        center_per_slot(&mut flat, 2, 3);
        assert!(flat.iter().all(|a| a.abs() < 1e-6), "{flat:?}");
    }
}
