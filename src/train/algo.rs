//! The algorithm interface of the training loop: what each algorithm needs from a rollout
//! (a replay ring or just the fresh rollout), and its update of one iteration. Each algorithm's
//! maths lives in its own file (`ddpg.rs`, `td3.rs`, `sac.rs`, `trpo.rs`, `ppo.rs`), written to
//! be read alone; this file is the only place that tells them apart.

use super::agent::Learner;
use super::batch::Batch;
use super::replay::Replay;
use super::rng::SplitMix64;
use super::{ddpg, ppo, sac, td3, trpo, Losses, UpdateError};
use crate::config::TrainConfig;
use crate::env::Params;

/// Training algorithm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algo {
    Ddpg,
    Td3,
    Sac,
    Trpo,
    Ppo,
}

impl Algo {
    pub const ALL: [Algo; 5] = [Algo::Ddpg, Algo::Td3, Algo::Sac, Algo::Trpo, Algo::Ppo];

    pub fn name(self) -> &'static str {
        match self {
            Algo::Ddpg => "ddpg",
            Algo::Td3 => "td3",
            Algo::Sac => "sac",
            Algo::Trpo => "trpo",
            Algo::Ppo => "ppo",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|a| a.name() == s)
    }

    /// On-policy algorithms learn from each fresh rollout alone (a value function `V(s)`, the
    /// replay holds exactly one rollout); the others sample a replay ring (Q critics).
    pub fn on_policy(self) -> bool {
        matches!(self, Algo::Trpo | Algo::Ppo)
    }

    /// A Gaussian policy with a learned state-independent log-std (else a deterministic actor
    /// explored with `train.noise_std`).
    pub fn stochastic(self) -> bool {
        matches!(self, Algo::Sac | Algo::Trpo | Algo::Ppo)
    }

    /// The replay buffer of a run: `(records, bytes)`. On-policy: one record per env and slot of
    /// the rollout (slot-major); off-policy: a ring of `train.replay_bytes`, one record per env.
    pub fn replay_layout(self, envs: usize, t: &TrainConfig, n: usize, k: usize) -> (usize, u64) {
        if self.on_policy() {
            let e = envs * t.rollout_slots as usize;
            (e, (Replay::bytes_per_slot(n, k) * e) as u64)
        } else {
            (envs, t.replay_bytes)
        }
    }
}

/// What an iteration's update may read besides the learner and the replay.
pub struct UpdateCtx<'a> {
    pub p: &'a Params,
    pub t: &'a TrainConfig,
    pub envs: usize,
    /// Iteration about to finish, and the run's total (PPO's learning-rate annealing).
    pub iter: u32,
    pub iterations: u32,
    /// Env-slots collected so far (the off-policy warm-up).
    pub env_steps: u64,
}

impl<'a> UpdateCtx<'a> {
    /// The first iteration of ten, past any warm-up: one update alone (tests and benchmarks).
    pub fn single(p: &'a Params, t: &'a TrainConfig, envs: usize) -> Self {
        Self {
            p,
            t,
            envs,
            iter: 0,
            iterations: 10,
            env_steps: 1 << 20,
        }
    }
}

/// The update of one iteration: TRPO one trust-region step and PPO its epochs on the fresh
/// rollout; DDPG / TD3 / SAC `updates_per_iter` minibatch updates from the ring once
/// `warmup_slots` env-slots are in it (the actor only after `actor_delay_iters`). Returns the
/// losses of each update.
pub fn update(
    algo: Algo,
    l: &mut Learner,
    replay: &Replay,
    batch: &mut Batch,
    rng: &mut SplitMix64,
    c: &UpdateCtx,
) -> Result<Vec<Losses>, UpdateError> {
    // A decaying anchor (`train.anchor_decay_iters`): this iteration's weight, as a constant.
    let decayed;
    let t = if c.t.anchor_decay_iters > 0 {
        decayed = TrainConfig {
            anchor_weight: Some(c.t.anchor_at(c.iter)),
            anchor_decay_iters: 0,
            ..c.t.clone()
        };
        &decayed
    } else {
        c.t
    };
    match algo {
        Algo::Trpo => Ok(vec![trpo::update(l, replay, c.p, c.envs, t)?]),
        Algo::Ppo => {
            let progress = c.iter as f64 / c.iterations.max(1) as f64;
            let train_actor = c.iter >= t.ppo_value_warmup_iters;
            Ok(vec![ppo::update(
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
        Algo::Ddpg | Algo::Td3 | Algo::Sac => {
            if c.env_steps < t.warmup_slots as u64 {
                return Ok(Vec::new());
            }
            let train_actor = c.iter >= t.actor_delay_iters;
            let mut all = Vec::with_capacity(t.updates_per_iter as usize);
            // The fused device update observes the sampled slots itself where it can.
            batch.device_obs = ddpg::device_obs_applies(l, t.batch_slots as usize, t);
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
                all.push(match algo {
                    Algo::Ddpg => ddpg::update(l, batch, t, train_actor)?,
                    Algo::Td3 => td3::update(l, batch, t, rng, train_actor)?,
                    _ => sac::update(l, batch, t, rng, train_actor)?,
                });
            }
            Ok(all)
        }
    }
}
