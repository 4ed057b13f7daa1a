//! The algorithms, one folder each (`ddpg/`, `td3/`, `sac/`, `trpo/`, `ppo/`: its update, its
//! device passes, its CPU twins), the pieces two of them share in `common/`, and this registry:
//! the [`Algorithm`] trait the training loop calls, and [`Algo::imp`], the only place that tells
//! the algorithms apart.

pub mod common;
pub mod ddpg;
pub mod ppo;
pub mod sac;
pub mod td3;
pub mod trpo;

use super::agent::Learner;
use super::batch::Batch;
use super::replay::Replay;
use super::rng::SplitMix64;
use super::{Losses, Stage, UpdateError};
use crate::config::TrainConfig;
use crate::env::Params;
use crate::gpu::GpuContext;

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

    /// The algorithm's implementation (the registry).
    pub fn imp(self) -> &'static dyn Algorithm {
        match self {
            Algo::Ddpg => &ddpg::Ddpg,
            Algo::Td3 => &td3::Td3,
            Algo::Sac => &sac::Sac,
            Algo::Trpo => &trpo::Trpo,
            Algo::Ppo => &ppo::Ppo,
        }
    }

    pub fn name(self) -> &'static str {
        self.imp().name()
    }

    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|a| a.name() == s)
    }

    /// On-policy algorithms learn from each fresh rollout alone (a value function `V(s)`, the
    /// replay holds exactly one rollout); the others sample a replay ring (Q critics).
    pub fn on_policy(self) -> bool {
        self.imp().critics() == Critics::Value
    }

    /// A Gaussian policy with a learned state-independent log-std (else a deterministic actor
    /// explored with `train.noise_std`).
    pub fn stochastic(self) -> bool {
        self.imp().stochastic()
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

/// The critics a learner carries besides its actor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Critics {
    /// A value function `V(s)` (the on-policy algorithms).
    Value,
    /// One Q critic.
    OneQ,
    /// Twin Q critics.
    TwinQ,
}

/// One algorithm as the trainer sees it: what its learner holds, the penalty scale it learns
/// with (its defaults are its preset, `configs/algo/<name>.toml`), its device passes and its update of one iteration.
pub trait Algorithm: Sync {
    /// Its name (`--algo`, checkpoints, logs).
    fn name(&self) -> &'static str;
    /// The critics of its learner.
    fn critics(&self) -> Critics;
    /// A Gaussian policy with a learned state-independent log-std.
    fn stochastic(&self) -> bool;
    /// Whether `train.central_value` gives its critic the global view (TRPO's value never
    /// reads it).
    fn central_critic(&self) -> bool {
        true
    }
    /// The factor on the eq. 8 penalty of the scenario it learns on (see
    /// [`super::learner_config`]).
    fn penalty_scale(&self, t: &TrainConfig, stage: Stage) -> f32;
    /// Its learner's penalty scale adapts (PPO's Lagrangian, `train.ppo_failed_target`).
    fn adapts_penalty(&self, _t: &TrainConfig) -> bool {
        false
    }
    /// Agents in one gradient update of `envs` envs of `n` UAVs.
    fn agents_per_update(&self, t: &TrainConfig, envs: usize, n: usize) -> usize {
        let _ = envs;
        t.batch_slots as usize * n
    }
    /// Attaches its fused device passes to `l` (`--backend gpu`); `nbr_critic`: a critic reads
    /// its neighbours' actions.
    fn use_device(&self, l: &mut Learner, ctx: &GpuContext, nbr_critic: bool);
    /// The update of one iteration (`t`: `c.t` with this iteration's anchor weight).
    fn update(
        &self,
        l: &mut Learner,
        replay: &Replay,
        batch: &mut Batch,
        rng: &mut SplitMix64,
        c: &UpdateCtx,
        t: &TrainConfig,
    ) -> Result<Vec<Losses>, UpdateError>;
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
            anchor_weight: c.t.anchor_at(c.iter),
            anchor_decay_iters: 0,
            ..c.t.clone()
        };
        &decayed
    } else {
        c.t
    };
    algo.imp().update(l, replay, batch, rng, c, t)
}
