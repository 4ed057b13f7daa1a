//! Typed configuration: defaults (the paper's Table I / Sec. V-A, or DESIGN.md), the
//! algorithms' presets ([`PRESETS`]), TOML loading, dotted `--set key=value` overrides and
//! validation. Every number of the environment is a key.
//!
//! Overrides are applied on the TOML value tree *before* deserialising, and checked against the
//! tree of the defaults, so an unknown key or a value of the wrong type is reported with the key's
//! name instead of a serde path.

use serde::{Deserialize, Serialize};
use std::path::Path;

/// Errors of configuration loading and validation; each names the key or file at fault.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("config file `{path}`: {reason}")]
    File { path: String, reason: String },
    #[error("config key `{key}`: {reason}")]
    Key { key: String, reason: String },
    #[error("--set `{arg}`: expected key=value")]
    SetSyntax { arg: String },
    #[error("--set `{args}`: {reason}")]
    Set { args: String, reason: String },
    #[error(transparent)]
    Budget(#[from] Box<crate::budget::BudgetError>),
}

fn key_err(key: &str, reason: impl Into<String>) -> ConfigError {
    ConfigError::Key {
        key: key.to_string(),
        reason: reason.into(),
    }
}

/// `key`'s value `v` must be finite and > 0.
fn pos(key: &str, v: f32) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(key_err(
            key,
            format!("must be a finite number > 0, got {v}"),
        ))
    }
}

/// `key`'s value `v` must be finite and >= 0.
fn nonneg(key: &str, v: f32) -> Result<(), ConfigError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(key_err(
            key,
            format!("must be a finite number >= 0, got {v}"),
        ))
    }
}

/// PoI placement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// Centres of a `sqrt(K) x sqrt(K)` grid over the area (the paper's regular topology).
    Grid,
    /// K PoIs uniform over the area, drawn from the episode seed.
    Uniform,
    /// K PoIs in Gaussian clusters around `clusters` centres, drawn from the episode seed.
    Clustered,
}

/// What picks `best.safetensors` among the trainer's evaluations (`train.best_by`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BestBy {
    /// The mean ACS x fairness of the evaluation episodes (the paper's two measures).
    #[default]
    AcsFairness,
    /// The mean evaluation return (eq. 8 with `env.penalty`: coverage, fairness and the lost
    /// links' penalty together, the objective RL maximises).
    Return,
}

/// A candidate for `best.safetensors`: its `train.best_by` score and whether its evaluation is
/// within `train.best_max_failed` (always, without the key).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pick {
    pub within: bool,
    pub score: f32,
}

impl Pick {
    /// No candidate yet (a run without a start, before its first evaluation).
    pub const NONE: Pick = Pick {
        within: false,
        score: f32::NEG_INFINITY,
    };

    /// The candidate of an evaluation's mean ACS, fairness, return and failed fraction.
    pub fn of(t: &TrainConfig, acs: f32, fairness: f32, ret: f32, failed: f32) -> Pick {
        Pick {
            within: t.best_max_failed.is_none_or(|lim| failed <= lim),
            score: t.best_by.score(acs, fairness, ret),
        }
    }

    /// Whether this candidate replaces `other`: within the limit beats outside it, then the
    /// higher score.
    pub fn beats(self, other: Pick) -> bool {
        (self.within && !other.within) || (self.within == other.within && self.score > other.score)
    }

    /// Whether there is a candidate (a finite score).
    pub fn is_some(self) -> bool {
        self.score.is_finite()
    }
}

impl BestBy {
    /// The score of an evaluation's mean ACS, fairness and return under this pick.
    pub fn score(self, acs: f32, fairness: f32, ret: f32) -> f32 {
        match self {
            BestBy::AcsFairness => acs * fairness,
            BestBy::Return => ret,
        }
    }
}

fn is_default_best_by(b: &BestBy) -> bool {
    *b == BestBy::default()
}

/// The environment: geometry, episode, channel, energy and reward (DESIGN.md section 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnvConfig {
    /// Cells per side of the square area (Sec. V-A: 10 x 10).
    pub cells: u32,
    /// Side of one cell in metres (Sec. V-A: 100 m). Area side `L = cells * cell_m`.
    pub cell_m: f32,
    /// Number of PoIs K (Sec. V-A: one per cell, 100). The grid layout needs a perfect square.
    pub num_pois: u32,
    /// PoI placement: grid | uniform | clustered.
    pub layout: Layout,
    /// Number of Gaussian clusters of the clustered layout (DESIGN.md leaves it open: 4).
    pub clusters: u32,
    /// Standard deviation of a cluster, metres.
    pub cluster_sigma_m: f32,
    /// Number of UAVs N (Sec. V-A: 6).
    pub num_uavs: u32,
    /// Flight height h, metres (Table I: 200 m).
    pub height_m: f32,
    /// UAVs start uniformly in `[0, start_spread_m]^2` at the access-point corner (DESIGN.md).
    pub start_spread_m: f32,
    /// Slots per episode T (Sec. V-A: 256).
    pub slots: u32,
    /// Flying time of a slot (Table I: delta_F = 5 s).
    pub dt_fly_s: f32,
    /// Hover/transmit time of a slot (Table I: delta_T = 25 s).
    pub dt_tx_s: f32,
    /// Maximum speed (Sec. V-A: 25 m/s).
    pub v_max: f32,
    /// Coverage range r_cov, horizontal metres (Sec. V-A: 250 m).
    pub coverage_range_m: f32,
    /// UAV-UAV communication range r_comm (Sec. V-A: 500 m).
    pub comm_range_m: f32,
    /// Carrier frequency fc in GHz (Table I: 2 GHz).
    pub fc_ghz: f32,
    /// Transmit power P_T (Table I: 200 mW).
    pub tx_power_w: f32,
    /// Noise power N_s (Table I: "10e-8 W"; DESIGN.md reads it as 1e-8 W).
    pub noise_w: f32,
    /// Packet size l in bits (DESIGN.md: 50 000).
    pub packet_bits: f32,
    /// Bandwidth B in Hz (Table I: 20 MHz).
    pub bandwidth_hz: f32,
    /// Delay threshold D0 (Table I: 100 ms).
    pub delay_threshold_s: f32,
    /// Blade profile power P0 (Table I: 79.86 W).
    pub p0_w: f32,
    /// Induced power P_i (Table I: 88.63 W).
    pub pi_w: f32,
    /// Rotor tip speed U_tip (Table I: 120 m/s).
    pub u_tip: f32,
    /// Mean rotor induced velocity in hover v0 (Table I: 4.03 m/s).
    pub v0: f32,
    /// Fuselage drag ratio d0 (Table I: 0.6).
    pub d0: f32,
    /// Air density rho (Table I: 1.225 kg/m^3).
    pub rho: f32,
    /// Rotor solidity s (Table I: 0.05).
    pub solidity: f32,
    /// Rotor disc area A (Table I: 0.503 m^2).
    pub disc_area: f32,
    /// Control system power P_c (Table I: 30 W).
    pub p_c_w: f32,
    /// Battery capacity E_max (Table I: 1 kWh = 3.6e6 J).
    pub e_max_j: f32,
    /// Penalty p of eq. 8 (DESIGN.md: 1.0).
    pub penalty: f32,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            cells: 10,
            cell_m: 100.0,
            num_pois: 100,
            layout: Layout::Grid,
            clusters: 4,
            cluster_sigma_m: 100.0,
            num_uavs: 6,
            height_m: 200.0,
            start_spread_m: 100.0,
            slots: 256,
            dt_fly_s: 5.0,
            dt_tx_s: 25.0,
            v_max: 25.0,
            coverage_range_m: 250.0,
            comm_range_m: 500.0,
            fc_ghz: 2.0,
            tx_power_w: 0.2,
            noise_w: 1e-8,
            packet_bits: 50_000.0,
            bandwidth_hz: 20e6,
            delay_threshold_s: 0.1,
            p0_w: 79.86,
            pi_w: 88.63,
            u_tip: 120.0,
            v0: 4.03,
            d0: 0.6,
            rho: 1.225,
            solidity: 0.05,
            disc_area: 0.503,
            p_c_w: 30.0,
            e_max_j: 3.6e6,
            penalty: 1.0,
        }
    }
}

/// Parameters of the hand-written baselines (DESIGN.md section 2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BaselineConfig {
    /// Cruise speed of acs-first / f-first (Sec. V-A: most energy-efficient speed, 10 m/s).
    pub cruise_speed: f32,
    /// Radial step between two arcs of the f-first sweep, metres. Below `2 r_cov` (500 m at the
    /// paper's defaults) neighbouring arcs overlap; 350 m leaves margin for the delay limit,
    /// which makes links inactive beyond ~275 m.
    pub sweep_arc_step_m: f32,
    /// Number of headings of the A-Star action set.
    pub astar_headings: u32,
    /// Speeds of the A-Star action set (m/s); 0 (hover) is always included.
    pub astar_speeds: Vec<f32>,
    /// Search depth of A-Star in slots.
    pub astar_depth: u32,
    /// Node expansions per UAV and slot (best-first budget).
    pub astar_budget: u32,
}

impl Default for BaselineConfig {
    fn default() -> Self {
        Self {
            cruise_speed: 10.0,
            sweep_arc_step_m: 350.0,
            astar_headings: 8,
            astar_speeds: vec![10.0, 25.0],
            astar_depth: 2,
            astar_budget: 16,
        }
    }
}

/// Training hyper-parameters (DESIGN.md section 4). The paper gives gamma (Table I: 0.99) and a
/// learning rate of 0.01 (Table I); the rest are tested defaults, recorded in docs/TRAINING.md.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Discount factor (Table I: 0.99).
    pub gamma: f32,
    /// Soft target update rate (DESIGN 4: soft target update).
    pub tau: f32,
    /// Adam learning rate of the actor in the RL phase of DDPG, TD3 and SAC (PPO's is
    /// `ppo_lr`; TRPO's actor takes trust-region steps). Table I says 0.01 (unspecified optimiser).
    /// [`ACTOR_LR`] here; the algorithm's preset (`configs/algo/<name>.toml`, [`PRESETS`]) holds
    /// its own value.
    pub actor_lr: f64,
    /// Adam learning rate of the critic(s) / value function.
    pub critic_lr: f64,
    /// Global gradient-norm clip of every update.
    pub grad_clip: f64,
    /// Consecutive updates rolled back as non-finite after which training stops (exit 1; the
    /// checkpoints already written, all of good parameters, stay): a run that cannot learn
    /// ends instead of running on unchanged. Unset: [`MAX_NAN_ROLLBACKS`]; read it through
    /// [`TrainConfig::max_nan_rollbacks`]. Unset, it is left out of the written config.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_nan_rollbacks: Option<u32>,
    /// Slots every env plays per iteration (must divide env.slots). The envs play in
    /// lock-step, so a rollout shorter than the episode holds one phase of it; PPO on whole
    /// episodes (`= env.slots`, 256) learns without its early drop (docs/RESULTS.md, "PPO on
    /// whole episodes"). `train.eval_every`, `train.checkpoint_every`, `train.ppo_minibatches`
    /// and `--iterations`, unset, follow it.
    pub rollout_slots: u32,
    /// Gradient updates per iteration (off-policy algorithms).
    pub updates_per_iter: u32,
    /// Replay slots per update (each slot carries all N UAVs: B = batch_slots * N agents).
    pub batch_slots: u32,
    /// Replay buffer capacity in bytes (compact per-env state, see docs/TRAINING.md).
    pub replay_bytes: u64,
    /// Env-slots collected before the first update.
    pub warmup_slots: u32,
    /// RL iterations at the start in which only the critic(s) learn (the actor keeps its
    /// pre-trained behaviour until the critic has seen its own rollouts; off-policy algorithms).
    pub actor_delay_iters: u32,
    /// Std of the Gaussian exploration noise in action space [-1, 1] (DDPG, TD3).
    pub noise_std: f32,
    /// Iterations between evaluations (and `best.safetensors` updates). Unset: every
    /// [`EVAL_EVERY_SLOTS`] slots of play (16 iterations of 16 slots, 1 of 256), resolved
    /// by `train::resolve_defaults`; read it through [`TrainConfig::eval_interval`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eval_every: Option<u32>,
    /// Episodes per evaluation (fixed seeds `eval_seed + e`). 64 since 2026-12-24 (4 before): a
    /// 4-episode block's return has a std of about 9, as large as most RL gains measured here
    /// (docs/RESULTS.md, "64-episode evaluations by default").
    pub eval_episodes: u32,
    /// First evaluation seed (kept apart from training seeds).
    pub eval_seed: u64,
    /// Iterations between checkpoints (rounded up to an episode boundary). Unset: every
    /// [`CHECKPOINT_EVERY_SLOTS`] slots of play (64 iterations of 16 slots, 4 of 256),
    /// resolved by `train::resolve_defaults`; read it through
    /// [`TrainConfig::checkpoint_interval`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub checkpoint_every: Option<u32>,
    /// TD3: actor and target updates every this many critic updates.
    pub td3_policy_delay: u32,
    /// TD3: target policy smoothing noise std and clip.
    pub td3_target_noise: f32,
    pub td3_noise_clip: f32,
    /// SAC: entropy temperature alpha (fixed).
    pub sac_alpha: f32,
    /// SAC / TRPO / PPO: initial log-std of the Gaussian policy. [`INIT_LOG_STD`] here; the
    /// algorithm's preset (`configs/algo/<name>.toml`, [`PRESETS`]) holds its own value (PPO's
    /// with a start is -2).
    pub init_log_std: f32,
    /// TRPO: KL bound of a step.
    pub trpo_max_kl: f64,
    /// TRPO: conjugate-gradient iterations and damping.
    pub trpo_cg_iters: u32,
    pub trpo_damping: f64,
    /// TRPO: GAE lambda.
    pub trpo_lambda: f32,
    /// TRPO: value-function epochs per iteration (minibatches of batch_slots slots).
    pub trpo_vf_epochs: u32,
    /// Pre-training: expert episodes (Sec. V-A: 8 acs-first + 2 f-first).
    pub expert_acs_episodes: u32,
    pub expert_ff_episodes: u32,
    /// Pre-training: expert episodes of the centralised `astar` planner (not in the paper, which
    /// clones its two heuristics; 0 = the paper's experts only).
    pub expert_astar_episodes: u32,
    /// Pre-training: maximum epochs and early-stopping patience (on a held-out expert episode).
    pub bc_max_epochs: u32,
    pub bc_patience: u32,
    /// Pre-training learning rate (actor BC and critic TD(1)).
    pub bc_lr: f64,
    /// Pre-training minibatch in slots (small: the expert set is only ~2 560 slots).
    pub bc_batch_slots: u32,
    /// DAgger rounds after behaviour cloning (not in the paper; 0 = the paper's plain cloning;
    /// default 10, our recipe): the clone is played on the expert scenarios and its states
    /// relabelled by the experts.
    pub bc_dagger_rounds: u32,
    /// Pre-training: evaluate the clone (closed loop, the trainer's evaluation seeds) after the
    /// cloning and after each DAgger round and keep the best one by ACS x fairness (the score
    /// `best.safetensors` keeps), instead of the last round's (default on, our recipe).
    pub bc_select_by_eval: bool,
    /// With `bc_select_by_eval`: the first seed of the episodes the pick evaluates the clones
    /// on (`eval_episodes` of them). Unset: `eval_seed + BC_SELECT_OFFSET` (3 000 000 by
    /// default; `train::resolve_defaults`), episodes of its own, so the start's logged
    /// evaluation is an unbiased one of the picked clone. `= eval_seed` judges on the
    /// evaluation's own episodes (the default before 2026-12-24): the start's logged
    /// evaluation is then the best of the candidates on the very episodes it is scored on
    /// (docs/TRAINING.md). Any other value must not overlap the evaluation's episodes.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bc_select_seed: Option<u64>,
    /// DDPG / TD3 / SAC: n-step returns (1 = the paper's one-step target): the critic's target
    /// is `sum_{j<m} gamma^j r_j + gamma^m (1 - done) Q'(s_m, .)`, `m <= n_step` slots of the
    /// same env, cut at the episode's end and at the newest record.
    pub n_step: u32,
    /// Weight of the anchor term in the DDPG / TD3 / SAC / PPO actor loss (not in the paper; 0 =
    /// the paper's plain `-Q`, PPO's plain surrogate): `anchor_weight * mean l(mu(s), mu_0(s))`,
    /// `mu_0` the actor as it left pre-training and `l` the BC loss (squared speed error +
    /// circular heading error). 0 here; the algorithm's preset (`configs/algo/<name>.toml`,
    /// [`PRESETS`]) holds its own value (SAC's with a start is 4).
    pub anchor_weight: f32,
    /// The anchor's weight decays linearly to 0 over this many RL iterations: at RL iteration
    /// `i` it is `anchor_weight * max(0, 1 - i / anchor_decay_iters)` (the decaying
    /// demonstration term of DAPG, Rajeswaran et al. 2018: hold the start while the critic
    /// learns, then let RL move away from it). 0 = a constant weight. Left out of the written
    /// config at 0, so runs made before the key resume.
    #[serde(skip_serializing_if = "is_zero_u32")]
    pub anchor_decay_iters: u32,
    /// What picks `best.safetensors` (and the start RL must beat to replace it) among the
    /// trainer's evaluations: `acs_fairness` (the mean ACS x fairness) or `return` (the mean
    /// evaluation return, eq. 8 with `env.penalty`, which also counts the lost links). Left out
    /// of the written config at `acs_fairness`, so runs made before the key resume.
    #[serde(skip_serializing_if = "is_default_best_by")]
    pub best_by: BestBy,
    /// A constraint on the `best.safetensors` pick: an evaluation whose fraction of failed
    /// episodes is at most this (in [0, 1]) beats every evaluation above it, whatever their
    /// `best_by` scores; among evaluations on the same side of the limit the higher score wins
    /// (so without one within it the pick is `best_by`'s). The pre-trained start is a candidate
    /// like the others. Unset: no constraint, and the key is left out of the written config.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub best_max_failed: Option<f32>,
    /// The width of every network (the attention's `d_model`, in 2 heads, and the heads'
    /// hidden width): a capacity lever, ours. Unset: DESIGN.md's 32, the paper's, which the
    /// reproduction tables use. Left out of the written config when unset, so runs made before
    /// the key resume.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub net_width: Option<u32>,
    /// GAE lambda of PPO (MAPPO and CleanRL: 0.95).
    pub gae_lambda: f32,
    /// PPO: Adam learning rate of the actor and of the value function (the MAPPO / CleanRL
    /// single rate; `actor_lr` / `critic_lr` are the off-policy algorithms' and TRPO's).
    pub ppo_lr: f64,
    /// PPO: epochs over each rollout.
    pub ppo_epochs: u32,
    /// PPO: minibatches per epoch (each `rollout slots x envs / ppo_minibatches` env-slots).
    /// Unset: one per [`PPO_MINIBATCH_SLOTS`] slots of the rollout (4 of a 16-slot rollout, 64
    /// of the 256-slot episode), so a minibatch is 4 slots of every env whatever the rollout;
    /// read it through [`TrainConfig::minibatches`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ppo_minibatches: Option<u32>,
    /// PPO: clip range of the probability ratio.
    pub ppo_clip: f32,
    /// PPO: clip range of the value prediction around the rollout's (normalised units); 0 = off.
    pub ppo_value_clip: f32,
    /// PPO: entropy bonus coefficient.
    pub ppo_ent_coef: f32,
    /// PPO: anneal both learning rates linearly to 0 over `--iterations`.
    pub ppo_anneal_lr: bool,
    /// PPO: stop an update's epochs once the mean approximate KL of an epoch exceeds this; 0 = off.
    pub ppo_target_kl: f32,
    /// PPO: value normalisation (running mean / std of the returns; the value net predicts
    /// normalised returns).
    pub ppo_value_norm: bool,
    /// PPO: RL iterations at the start in which only the value function learns (critic warm-up:
    /// the pre-trained actor keeps its behaviour until the advantages come from a value function
    /// fitted to its own rollouts); 0 = off.
    pub ppo_value_warmup_iters: u32,
    /// PPO: subtract each slot's mean advantage (over every env and agent of that slot) before
    /// the batch normalisation. The envs play in lock-step, so a slot's records share the
    /// episode's time; the slot's mean is a time-dependent baseline that takes the value
    /// function's per-phase error (largest in the episode's last rollout) out of the policy
    /// gradient. false = CleanRL's / MAPPO's batch normalisation alone.
    pub ppo_slot_baseline: bool,
    /// PPO: the learner's eq. 8 penalty weight is `env.penalty x ppo_penalty_scale` (its
    /// rollouts, expert episodes and pre-training); every evaluation (the trainer's, its
    /// `best.safetensors` pick, its closing table, `eval`) keeps `env.penalty`. 1 = the paper's
    /// reward; the default 0.25 is the measured recipe (docs/RESULTS.md).
    pub ppo_penalty_scale: f32,
    /// DDPG / TD3 / SAC: the learner's eq. 8 penalty weight is `env.penalty x
    /// offpolicy_penalty_scale` (its rollouts and replay, expert episodes and the critic's
    /// pre-training), as `ppo_penalty_scale` is PPO's; evaluations keep `env.penalty`. 1 = the
    /// paper's reward; the default 0.25 is the measured recipe (docs/RESULTS.md).
    pub offpolicy_penalty_scale: f32,
    /// PPO: a Lagrangian penalty weight (constrained RL, Ray et al. 2019): after each of the
    /// trainer's evaluations the learner's penalty scale `lambda` (starting at
    /// `ppo_penalty_scale`) becomes `lambda x exp(ppo_lambda_lr x (failed - ppo_failed_target))`,
    /// `failed` the evaluation's fraction of failed episodes, bounded to
    /// [[`PPO_LAMBDA_MIN`], [`PPO_LAMBDA_MAX`]]; the next training episode plays with it. In
    /// [0, 1]; unset: the scale stays `ppo_penalty_scale`, and the key is left out of the
    /// written config.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ppo_failed_target: Option<f32>,
    /// PPO: the step of `ppo_failed_target`'s update of `log lambda` per unit of constraint
    /// violation (> 0; unset: [`PPO_LAMBDA_LR`], and left out of the written config).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ppo_lambda_lr: Option<f32>,
    /// PPO: weight `w` of a cost on UAVs near the end of their links (a safety margin, not
    /// potential-based: it moves the optimum): each UAV-slot of the learner's rollout pays `w
    /// min(1, max(0, d / r_comm - link_margin))`, `d` the UAV's distance to the nearest other UAV
    /// alive after the slot, so a policy that spreads its UAVs to the edge of `env.comm_range_m`
    /// pays before it loses a link. The logs and every evaluation keep eq. 8. Unset or 0: off
    /// (the other algorithms do not read it); PPO's preset (`configs/algo/ppo.toml`) sets it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ppo_link_cost: Option<f32>,
    /// DDPG / TD3 / SAC: the penalty scale of the RL phase's rollouts and replay only, so the
    /// learner can fine-tune on another reward than it pre-trained on (its expert episodes and
    /// the critic's TD(1) pre-training keep `offpolicy_penalty_scale`, and so its start). Unset:
    /// `offpolicy_penalty_scale` (read it through [`TrainConfig::offpolicy_rl_penalty`]); unset,
    /// it is left out of the written config (TOML and JSON).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub offpolicy_rl_penalty_scale: Option<f32>,
    /// Every algorithm: running observation normalisation (per-feature mean / std of the
    /// observation, from the expert episodes, then every rollout), folded into the networks'
    /// input linears so saved actors read raw observations (docs/TRAINING.md).
    pub obs_norm: bool,
    /// PPO: a centralised value function (centralised training, decentralised execution): it
    /// sees every UAV and every PoI (the global state), the actor only its own observation.
    /// DDPG / TD3 / SAC: the same for the Q critics, `Q(s, a_i)` on the global state (with
    /// `critic_nbr_actions` every other UAV's action as well: MADDPG's centralised critic).
    /// TRPO ignores it. Off here; the algorithm's preset (`configs/algo/<name>.toml`,
    /// [`PRESETS`]) holds its own value (DDPG's and TD3's with a start are on).
    pub central_value: bool,
    /// DDPG / TD3: TD3+BC's actor objective when > 0 (Fujimoto & Gu 2021: alpha 2.5):
    /// `-alpha Q / mean|Q| + mean (mu(s) - a)^2`, `a` the replay's action; 0 = the paper's `-Q`.
    /// The default 1.0 is the measured recipe (docs/RESULTS.md); SAC keeps its own loss.
    pub td3bc_alpha: f32,
    /// Every algorithm: scale the rewards the learner sees by the running std of the agents'
    /// discounted returns (CleanRL's `NormalizeReward`; statistics in checkpoints). The logs and
    /// evaluations keep the raw eq. 8 reward. false = the raw reward (the paper).
    pub reward_scaling: bool,
    /// DDPG / TD3: weight `beta` of a penalty `beta mean |u|^2` on the actor's pre-tanh output
    /// (against actions saturated at +-1, where the critic's gradient vanishes); 0 = none.
    pub pretanh_penalty: f32,
    /// DDPG / TD3: CRR's actor objective (Wang et al. 2020, the binary filter) instead of `-Q`
    /// and TD3+BC's: the actor regresses onto the replay's actions whose Q is above its own
    /// action's, with no gradient through the critic (`train::algo::common::offpolicy::crr_grad`); the anchor and
    /// the pre-tanh penalty still add. false = `td3bc_alpha` decides (docs/TRAINING.md).
    pub crr: bool,
    /// DDPG / TD3 / SAC: each Q critic also reads its neighbours' actions (MADDPG's critic,
    /// Lowe et al. 2017, within the observation): every neighbour token carries that UAV's
    /// action, the replay's in the critic's regression, the target actor's in its target and
    /// the current actor's in the actor's step; the actor's gradient flows through its own
    /// action only. The critics' passes run on the CPU (docs/TRAINING.md). false = the paper's
    /// critic `Q(o_i, a_i)`.
    pub critic_nbr_actions: bool,
    /// DDPG / TD3 / SAC: weight `w` of a potential-based shaping of the RL phase's reward
    /// against lost links (Ng et al. 1999): each UAV's potential is `-w min(1, max(0, d /
    /// r_comm - link_margin))`, `d` its distance to the nearest other UAV alive, and the learner's
    /// reward of a step is `r + gamma' Phi(s') - Phi(s)` (`gamma'` the target's bootstrap
    /// discount, `Phi(s') = 0` at the episode's end), so the critic sees the approach to the
    /// link boundary in the step's own reward. Pre-training, the logs and every evaluation keep
    /// eq. 8. Unset (or 0): none, and the key is left out of the written config.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub link_shaping: Option<f32>,
    /// The fraction of `env.comm_range_m` at which `link_shaping`'s potential starts to fall
    /// (in [0, 1]; unset: [`LINK_MARGIN`]). Unset, it is left out of the written config.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub link_margin: Option<f32>,
    /// The connectivity safety layer in the loop (`policy::safety`, DESIGN.md section 4), on by
    /// default. The rollouts play the corrected actions (the learner keeps the ones it sampled:
    /// the layer is part of what its actions do), every evaluation and the closing table apply
    /// it, and `best.safetensors` records it in its metadata, so `eval` applies it too. CPU
    /// rollouts only: `--backend gpu` needs `train.safety = false`.
    pub safety: bool,
    /// The layer's margin below `r_comm` in slots' longest moves (`v_max * dt_fly`; 1 = the
    /// margin that keeps every link a UAV holds at the start of a slot), in [0, 4].
    pub safety_margin_slots: f32,
}

impl TrainConfig {
    /// The safety layer's margin when the layer is on (`train.safety`), else `None`.
    pub fn safety_margin(&self) -> Option<f32> {
        self.safety.then_some(self.safety_margin_slots)
    }

    /// The networks' width ([`TrainConfig::net_width`], else [`NET_WIDTH`]).
    pub fn width(&self) -> usize {
        self.net_width.unwrap_or(NET_WIDTH) as usize
    }

    /// The pre-training experts and their episode counts, in recording order.
    pub fn experts(&self) -> [(&'static str, u32); 3] {
        [
            ("acs-first", self.expert_acs_episodes),
            ("f-first", self.expert_ff_episodes),
            ("astar", self.expert_astar_episodes),
        ]
    }

    /// Expert episodes in all.
    pub fn expert_episodes(&self) -> u64 {
        self.experts().iter().map(|&(_, e)| e as u64).sum()
    }

    /// `slots` slots of play in `rollout_slots`-slot iterations, at least 1 (the unset
    /// intervals below and `train`'s default budget).
    pub fn rollouts_in(&self, slots: u32) -> u32 {
        (slots / self.rollout_slots.max(1)).max(1)
    }

    /// PPO's minibatches per epoch (`train.ppo_minibatches`; unset: one per
    /// [`PPO_MINIBATCH_SLOTS`] slots of the rollout).
    pub fn minibatches(&self) -> u32 {
        self.ppo_minibatches
            .unwrap_or((self.rollout_slots / PPO_MINIBATCH_SLOTS).max(1))
    }

    /// Iterations between evaluations (`train.eval_every`; unset: every [`EVAL_EVERY_SLOTS`]
    /// slots of play).
    pub fn eval_interval(&self) -> u32 {
        self.eval_every
            .unwrap_or_else(|| self.rollouts_in(EVAL_EVERY_SLOTS))
    }

    /// Iterations between checkpoints before the rounding to an episode boundary
    /// (`train.checkpoint_every`; unset: every [`CHECKPOINT_EVERY_SLOTS`] slots of play).
    pub fn checkpoint_interval(&self) -> u32 {
        self.checkpoint_every
            .unwrap_or_else(|| self.rollouts_in(CHECKPOINT_EVERY_SLOTS))
    }

    /// The anchor term's weight (`train.anchor_weight`).
    pub fn anchor(&self) -> f32 {
        self.anchor_weight
    }

    /// The anchor's weight at RL iteration `iter` (`anchor_decay_iters`' linear decay of
    /// [`TrainConfig::anchor`]).
    pub fn anchor_at(&self, iter: u32) -> f32 {
        let w = self.anchor();
        match self.anchor_decay_iters {
            0 => w,
            d => w * (1.0 - iter as f32 / d as f32).max(0.0),
        }
    }

    /// The RL phase's penalty scale of DDPG / TD3 / SAC (`train.offpolicy_rl_penalty_scale`;
    /// unset: `offpolicy_penalty_scale`).
    pub fn offpolicy_rl_penalty(&self) -> f32 {
        self.offpolicy_rl_penalty_scale
            .unwrap_or(self.offpolicy_penalty_scale)
    }

    /// PPO's Lagrangian penalty update (`train.ppo_failed_target`): `Some((target, step))`, or
    /// `None` when the penalty scale is fixed.
    pub fn ppo_lagrangian(&self) -> Option<(f32, f32)> {
        self.ppo_failed_target
            .map(|target| (target, self.ppo_lambda_lr.unwrap_or(PPO_LAMBDA_LR)))
    }

    /// Consecutive non-finite updates that stop training (`train.max_nan_rollbacks`).
    pub fn max_nan_rollbacks(&self) -> u32 {
        self.max_nan_rollbacks.unwrap_or(MAX_NAN_ROLLBACKS)
    }

    /// The initial log-std of a Gaussian policy (`train.init_log_std`).
    pub fn init_log_std(&self) -> f32 {
        self.init_log_std
    }

    /// `train.ppo_link_cost`'s weight and `train.link_margin`, `None` when the cost is off
    /// (unset or 0).
    pub fn ppo_link_cost(&self) -> Option<(f32, f32)> {
        let w = self.ppo_link_cost.unwrap_or(0.0);
        (w > 0.0).then(|| (w, self.link_margin.unwrap_or(LINK_MARGIN)))
    }

    /// `train.link_shaping`'s weight and margin, `None` when the shaping is off (unset or 0).
    pub fn link_shaping(&self) -> Option<(f32, f32)> {
        let w = self.link_shaping.unwrap_or(0.0);
        (w > 0.0).then(|| (w, self.link_margin.unwrap_or(LINK_MARGIN)))
    }

    /// The actor's learning rate (`train.actor_lr`).
    pub fn actor_lr(&self) -> f64 {
        self.actor_lr
    }

    /// Whether the value function (PPO) or the Q critics (DDPG / TD3 / SAC) read the global
    /// state (`train.central_value`).
    pub fn central(&self) -> bool {
        self.central_value
    }
}

/// `train.ppo_lambda_lr` when unset: with every evaluation failed and a target of 0.5, the
/// penalty scale grows by e^0.125 (x 1.13) per evaluation, from 0.25 to 1 in 11 evaluations.
pub const PPO_LAMBDA_LR: f32 = 0.25;

/// `train.init_log_std` without a preset: the actions are played with std `e^-1 = 0.37` in
/// `[-1, 1]`.
pub const INIT_LOG_STD: f32 = -1.0;

/// The bounds of PPO's Lagrangian penalty scale (`train.ppo_failed_target`), as multiples of
/// `env.penalty`.
pub const PPO_LAMBDA_MIN: f32 = 1.0 / 64.0;
pub const PPO_LAMBDA_MAX: f32 = 16.0;

/// `train.bc_select_seed` is `train.eval_seed` plus this when unset: the clone pick's episodes
/// are apart from the evaluation's (and from the training seeds, 10 000 000 on).
pub const BC_SELECT_OFFSET: u64 = 2_000_000;

/// `train.actor_lr` without a preset.
pub const ACTOR_LR: f64 = 1e-4;

/// `train.ppo_minibatches` when unset: one minibatch per this many slots of the rollout.
pub const PPO_MINIBATCH_SLOTS: u32 = 4;
/// `train.eval_every` when unset is this many slots of play, in iterations.
pub const EVAL_EVERY_SLOTS: u32 = 256;
/// `train.checkpoint_every` when unset is this many slots of play, in iterations.
pub const CHECKPOINT_EVERY_SLOTS: u32 = 1024;
/// `train --iterations` when not given is this many slots of play per env, in iterations: 384
/// iterations of 16 slots, 24 of 256-slot episodes (3.1 M env-slots at 512 envs).
pub const BUDGET_SLOTS: u32 = 6144;

/// `train.link_margin` when the key is unset: `link_shaping`'s potential starts to fall at
/// 0.8 `env.comm_range_m` (400 m of the paper's 500), about one slot of two UAVs flying apart
/// at `v_max` (2 x 25 m/s x 5 s = 250 m) before the link is lost.
pub const LINK_MARGIN: f32 = 0.8;

/// `train.safety_margin_slots`'s default: one slot's longest move.
pub const SAFETY_MARGIN_SLOTS: f32 = 1.0;

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            gamma: 0.99,
            tau: 0.005,
            actor_lr: ACTOR_LR,
            critic_lr: 1e-3,
            grad_clip: 1.0,
            max_nan_rollbacks: None,
            rollout_slots: 16,
            updates_per_iter: 8,
            batch_slots: 128,
            replay_bytes: 128 << 20,
            warmup_slots: 4096,
            actor_delay_iters: 32,
            noise_std: 0.2,
            eval_every: None,
            eval_episodes: 64,
            eval_seed: 1_000_000,
            checkpoint_every: None,
            td3_policy_delay: 2,
            td3_target_noise: 0.2,
            td3_noise_clip: 0.5,
            sac_alpha: 0.01,
            init_log_std: INIT_LOG_STD,
            trpo_max_kl: 0.01,
            trpo_cg_iters: 10,
            trpo_damping: 0.1,
            trpo_lambda: 0.95,
            trpo_vf_epochs: 4,
            expert_acs_episodes: 8,
            expert_ff_episodes: 2,
            expert_astar_episodes: 0,
            bc_max_epochs: 100,
            bc_patience: 8,
            bc_lr: 1e-3,
            bc_batch_slots: 16,
            bc_dagger_rounds: 10,
            bc_select_by_eval: true,
            bc_select_seed: None,
            n_step: 1,
            anchor_weight: 0.0,
            anchor_decay_iters: 0,
            best_by: BestBy::default(),
            best_max_failed: None,
            net_width: None,
            gae_lambda: 0.95,
            ppo_lr: 1e-3,
            ppo_epochs: 4,
            ppo_minibatches: None,
            ppo_clip: 0.2,
            ppo_value_clip: 0.0,
            ppo_ent_coef: 0.0,
            ppo_anneal_lr: true,
            ppo_target_kl: 0.0,
            ppo_value_norm: true,
            ppo_value_warmup_iters: 0,
            ppo_slot_baseline: false,
            ppo_penalty_scale: 0.25,
            offpolicy_penalty_scale: 0.25,
            offpolicy_rl_penalty_scale: None,
            ppo_failed_target: None,
            ppo_lambda_lr: None,
            ppo_link_cost: None,
            obs_norm: false,
            central_value: false,
            td3bc_alpha: 1.0,
            reward_scaling: false,
            pretanh_penalty: 0.0,
            crr: false,
            critic_nbr_actions: false,
            link_shaping: None,
            link_margin: None,
            safety: true,
            safety_margin_slots: SAFETY_MARGIN_SLOTS,
        }
    }
}

/// The whole configuration file.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub env: EnvConfig,
    pub baseline: BaselineConfig,
    pub train: TrainConfig,
}

impl Config {
    /// Loads `path` (or the defaults when `None`), applies `--set` overrides, validates.
    pub fn load(path: Option<&Path>, sets: &[String]) -> Result<Self, ConfigError> {
        Self::load_preset(path, None, sets)
    }

    /// [`Config::load`] with an algorithm's preset ([`PRESETS`]) between the built-in defaults
    /// and `path`: the defaults, then the preset's values, then the file's, then `--set`'s.
    pub fn load_preset(
        path: Option<&Path>,
        preset: Option<Preset>,
        sets: &[String],
    ) -> Result<Self, ConfigError> {
        let mut tree = match preset {
            Some(p) => p.tree()?,
            None => toml::Table::new(),
        };
        let file = match path {
            Some(p) => {
                let text = crate::bounded::read_to_string(p, crate::bounded::CONFIG_BYTES)
                    .map_err(|e| ConfigError::File {
                        path: p.display().to_string(),
                        reason: e.to_string(),
                    })?;
                let v: toml::Table = toml::from_str(&text).map_err(|e| ConfigError::File {
                    path: p.display().to_string(),
                    reason: one_line(&e.to_string()),
                })?;
                check_tree(&toml::Value::Table(v.clone()), &defaults_tree(), "")?;
                v
            }
            None => toml::Table::new(),
        };
        merge(&mut tree, file);
        let mut tree = toml::Value::Table(tree);
        for s in sets {
            apply_set(&mut tree, s)?;
        }
        let cfg: Config = tree.try_into().map_err(|e: toml::de::Error| {
            let reason = one_line(&e.to_string());
            match path {
                // The value at fault may come from the file or from a --set.
                Some(p) if sets.is_empty() => ConfigError::File {
                    path: p.display().to_string(),
                    reason,
                },
                Some(p) => ConfigError::File {
                    path: format!("{}` with --set `{}", p.display(), sets.join(" ")),
                    reason,
                },
                None => ConfigError::Set {
                    args: sets.join(" "),
                    reason,
                },
            }
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Range checks; derived sizes are computed in [`crate::env::Params`]. The checks run in a
    /// fixed order (each helper in turn), so the first error for any input is always the same.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.validate_env()?;
        self.validate_baseline()?;
        self.validate_train_counts()?;
        self.validate_train_weights()?;
        self.validate_train_fractions()?;
        self.validate_astar_speeds()?;
        let t = &self.train;
        if !INIT_LOG_STD_RANGE.contains(&t.init_log_std) {
            let v = t.init_log_std;
            return Err(key_err(
                "train.init_log_std",
                format!(
                    "must be in [{}, {}] (a std of 4.5e-5 to 7.4), got {v}",
                    INIT_LOG_STD_RANGE.start(),
                    INIT_LOG_STD_RANGE.end()
                ),
            ));
        }
        self.validate_sizes()?;
        self.validate_derived()?;
        // What every command makes from the config alone (f-first's paths, A*'s search, one
        // env); each command checks its own parts too (`crate::budget::Job`).
        crate::budget::check(
            self,
            crate::budget::Job::Eval {
                episodes: 1,
                trajectory: false,
            },
        )?;
        Ok(())
    }

    /// `[env]`: sizes, what the layout needs, the u32 fairness sums, the physical constants and
    /// the channel model's height range.
    fn validate_env(&self) -> Result<(), ConfigError> {
        let e = &self.env;
        if e.cells == 0 {
            return Err(key_err("env.cells", "must be >= 1"));
        }
        if e.num_uavs == 0 || e.num_uavs > 64 {
            return Err(key_err(
                "env.num_uavs",
                format!("must be in 1..=64, got {}", e.num_uavs),
            ));
        }
        if e.num_pois == 0 || e.num_pois > 1_000_000 {
            return Err(key_err(
                "env.num_pois",
                format!("must be in 1..=1000000, got {}", e.num_pois),
            ));
        }
        if e.slots == 0 {
            return Err(key_err("env.slots", "must be >= 1"));
        }
        if e.layout == Layout::Grid {
            let s = (e.num_pois as f64).sqrt().round() as u32;
            if s * s != e.num_pois {
                let lo = ((e.num_pois as f64).sqrt().floor() as u32).max(1);
                return Err(key_err(
                    "env.num_pois",
                    format!(
                        "{} is not a perfect square, which layout = \"grid\" needs (nearest: {} or {}); \
                         use a square or layout = \"uniform\"",
                        e.num_pois,
                        lo * lo,
                        (lo + 1) * (lo + 1)
                    ),
                ));
            }
        }
        if e.layout == Layout::Clustered && !(1..=64).contains(&e.clusters) {
            return Err(key_err(
                "env.clusters",
                "must be in 1..=64 for layout = \"clustered\"",
            ));
        }
        // Fairness sums coverage counts in u32 on both backends: K * T^2 must fit.
        if (e.num_pois as u64) * (e.slots as u64) * (e.slots as u64) > u32::MAX as u64 {
            return Err(key_err(
                "env.num_pois",
                format!(
                    "num_pois * slots^2 must stay below 2^32 (exact u32 fairness sums); with slots = {} \
                     the largest num_pois is {}",
                    e.slots,
                    u32::MAX as u64 / (e.slots as u64 * e.slots as u64)
                ),
            ));
        }
        for (k, v) in [
            ("env.cell_m", e.cell_m),
            ("env.height_m", e.height_m),
            ("env.dt_fly_s", e.dt_fly_s),
            ("env.v_max", e.v_max),
            ("env.coverage_range_m", e.coverage_range_m),
            ("env.comm_range_m", e.comm_range_m),
            ("env.fc_ghz", e.fc_ghz),
            ("env.tx_power_w", e.tx_power_w),
            ("env.noise_w", e.noise_w),
            ("env.packet_bits", e.packet_bits),
            ("env.bandwidth_hz", e.bandwidth_hz),
            ("env.delay_threshold_s", e.delay_threshold_s),
            ("env.u_tip", e.u_tip),
            ("env.v0", e.v0),
            ("env.e_max_j", e.e_max_j),
        ] {
            pos(k, v)?;
        }
        for (k, v) in [
            ("env.cluster_sigma_m", e.cluster_sigma_m),
            ("env.start_spread_m", e.start_spread_m),
            ("env.dt_tx_s", e.dt_tx_s),
            ("env.p0_w", e.p0_w),
            ("env.pi_w", e.pi_w),
            ("env.d0", e.d0),
            ("env.rho", e.rho),
            ("env.solidity", e.solidity),
            ("env.disc_area", e.disc_area),
            ("env.p_c_w", e.p_c_w),
            ("env.penalty", e.penalty),
        ] {
            nonneg(k, v)?;
        }
        // The 3GPP UMi-AV model of DESIGN.md is stated for 22.5 m < h <= 300 m.
        if !(e.height_m > 22.5 && e.height_m <= 300.0) {
            return Err(key_err(
                "env.height_m",
                format!(
                    "the UMi-AV channel holds for 22.5 < h <= 300 m, got {}",
                    e.height_m
                ),
            ));
        }
        Ok(())
    }

    /// `[baseline]`: the cruise speed against `env.v_max` and the A* search's bounds (its speeds
    /// are checked after `[train]`, in [`Config::validate_astar_speeds`]).
    fn validate_baseline(&self) -> Result<(), ConfigError> {
        let (e, b) = (&self.env, &self.baseline);
        pos("baseline.cruise_speed", b.cruise_speed)?;
        pos("baseline.sweep_arc_step_m", b.sweep_arc_step_m)?;
        if b.cruise_speed > e.v_max {
            return Err(key_err(
                "baseline.cruise_speed",
                format!("{} exceeds env.v_max = {}", b.cruise_speed, e.v_max),
            ));
        }
        if b.astar_headings == 0 || b.astar_headings > 64 {
            return Err(key_err("baseline.astar_headings", "must be in 1..=64"));
        }
        if b.astar_depth == 0 || b.astar_depth > 4 {
            return Err(key_err("baseline.astar_depth", "must be in 1..=4"));
        }
        // A search expands at most this many nodes a UAV a slot, each stepping one env per
        // action: past these bounds one slot of A* takes hours.
        if b.astar_budget == 0 || b.astar_budget > MAX_ASTAR_BUDGET {
            return Err(key_err(
                "baseline.astar_budget",
                format!("must be in 1..={MAX_ASTAR_BUDGET}"),
            ));
        }
        if b.astar_speeds.len() > 64 {
            return Err(key_err("baseline.astar_speeds", "at most 64 speeds"));
        }
        Ok(())
    }

    /// `[train]`'s discounts, learning rates, rollback bound and the counts that must be >= 1.
    fn validate_train_counts(&self) -> Result<(), ConfigError> {
        let t = &self.train;
        if !(t.gamma > 0.0 && t.gamma <= 1.0) {
            return Err(key_err("train.gamma", "must be in (0, 1]"));
        }
        if !(t.tau > 0.0 && t.tau <= 1.0) {
            return Err(key_err("train.tau", "must be in (0, 1]"));
        }
        // Each with its numerical range: past the maximum every update overflows.
        for (k, v, max) in [
            ("train.actor_lr", t.actor_lr(), MAX_LR),
            ("train.critic_lr", t.critic_lr, MAX_LR),
            ("train.grad_clip", t.grad_clip, MAX_COEF as f64),
            ("train.bc_lr", t.bc_lr, MAX_LR),
            ("train.trpo_max_kl", t.trpo_max_kl, 10.0),
            ("train.ppo_lr", t.ppo_lr, MAX_LR),
            (
                "train.ppo_lambda_lr",
                t.ppo_lambda_lr.unwrap_or(PPO_LAMBDA_LR) as f64,
                MAX_COEF as f64,
            ),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= max) {
                return Err(key_err(k, format!("must be in (0, {max}], got {v}")));
            }
        }
        if t.max_nan_rollbacks() == 0 {
            return Err(key_err("train.max_nan_rollbacks", "must be >= 1"));
        }
        // Divisibility by env.slots is checked by `train` (eval does not care).
        if t.rollout_slots == 0 {
            return Err(key_err("train.rollout_slots", "must be >= 1"));
        }
        for (k, v) in [
            ("train.updates_per_iter", t.updates_per_iter),
            ("train.batch_slots", t.batch_slots),
            ("train.eval_every", t.eval_interval()),
            ("train.eval_episodes", t.eval_episodes),
            ("train.checkpoint_every", t.checkpoint_interval()),
            ("train.td3_policy_delay", t.td3_policy_delay),
            ("train.trpo_cg_iters", t.trpo_cg_iters),
            ("train.bc_max_epochs", t.bc_max_epochs),
            ("train.bc_patience", t.bc_patience),
            ("train.bc_batch_slots", t.bc_batch_slots),
        ] {
            if v == 0 {
                return Err(key_err(k, "must be >= 1"));
            }
        }
        if t.expert_episodes() == 0 {
            return Err(key_err(
                "train.expert_acs_episodes",
                "pre-training needs at least one expert episode",
            ));
        }
        Ok(())
    }

    /// `[train]`'s loss weights and noise scales (>= 0, at most [`MAX_COEF`]), the BC selection
    /// seed against the evaluation's, the safety margin and the DAgger rounds.
    fn validate_train_weights(&self) -> Result<(), ConfigError> {
        let t = &self.train;
        for (k, v) in [
            ("train.noise_std", t.noise_std),
            ("train.sac_alpha", t.sac_alpha),
            ("train.td3_target_noise", t.td3_target_noise),
            ("train.td3_noise_clip", t.td3_noise_clip),
            ("train.trpo_damping", t.trpo_damping as f32),
            ("train.anchor_weight", t.anchor()),
            ("train.td3bc_alpha", t.td3bc_alpha),
            ("train.pretanh_penalty", t.pretanh_penalty),
            ("train.ppo_penalty_scale", t.ppo_penalty_scale),
            ("train.offpolicy_penalty_scale", t.offpolicy_penalty_scale),
            ("train.offpolicy_rl_penalty_scale", t.offpolicy_rl_penalty()),
            ("train.link_shaping", t.link_shaping.unwrap_or(0.0)),
            ("train.ppo_link_cost", t.ppo_link_cost.unwrap_or(0.0)),
        ] {
            nonneg(k, v)?;
            if v > MAX_COEF {
                return Err(key_err(k, format!("must be at most {MAX_COEF}, got {v}")));
            }
        }
        if let Some(sel) = t.bc_select_seed {
            let ne = t.eval_episodes as u64;
            let overlap =
                sel < t.eval_seed.saturating_add(ne) && t.eval_seed < sel.saturating_add(ne);
            if overlap && sel != t.eval_seed {
                return Err(key_err(
                    "train.bc_select_seed",
                    format!(
                        "its {ne} episodes from {sel} overlap the evaluation's from \
                         train.eval_seed = {}",
                        t.eval_seed
                    ),
                ));
            }
        }
        // Beyond 4 slots the bound `r_comm - margin` is below 0 on the paper's scenario.
        let m = t.safety_margin_slots;
        if !(0.0..=4.0).contains(&m) {
            return Err(key_err(
                "train.safety_margin_slots",
                format!("the margin in slots' moves must be in [0, 4], got {m}"),
            ));
        }
        if t.bc_dagger_rounds > 32 {
            return Err(key_err("train.bc_dagger_rounds", "must be in 0..=32"));
        }
        if let Some(w) = t.net_width {
            if !(8..=MAX_NET_WIDTH).contains(&w) || w % 2 != 0 {
                return Err(key_err(
                    "train.net_width",
                    format!(
                        "must be an even width in 8..={MAX_NET_WIDTH} (2 attention heads), got {w}"
                    ),
                ));
            }
        }
        Ok(())
    }

    /// `[train]`'s fractions in [0, 1], PPO's clip and coefficients, and the bounded counts
    /// (`n_step`, PPO's epochs and minibatches).
    fn validate_train_fractions(&self) -> Result<(), ConfigError> {
        let t = &self.train;
        for (k, v) in [
            ("train.trpo_lambda", t.trpo_lambda),
            ("train.gae_lambda", t.gae_lambda),
            ("train.link_margin", t.link_margin.unwrap_or(LINK_MARGIN)),
            (
                "train.ppo_failed_target",
                t.ppo_failed_target.unwrap_or(0.0),
            ),
            ("train.best_max_failed", t.best_max_failed.unwrap_or(0.0)),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(key_err(k, format!("must be in [0, 1], got {v}")));
            }
        }
        if !(t.ppo_clip > 0.0 && t.ppo_clip < 1.0) {
            return Err(key_err(
                "train.ppo_clip",
                format!("must be in (0, 1), got {}", t.ppo_clip),
            ));
        }
        for (k, v) in [
            ("train.ppo_value_clip", t.ppo_value_clip),
            ("train.ppo_ent_coef", t.ppo_ent_coef),
            ("train.ppo_target_kl", t.ppo_target_kl),
        ] {
            nonneg(k, v)?;
        }
        for (k, v, max) in [
            ("train.n_step", t.n_step, 64),
            ("train.ppo_epochs", t.ppo_epochs, 100),
            ("train.ppo_minibatches", t.minibatches(), 1 << 16),
        ] {
            if v == 0 || v > max {
                return Err(key_err(k, format!("must be in 1..={max}, got {v}")));
            }
        }
        Ok(())
    }

    /// `baseline.astar_speeds`: each in (0, env.v_max].
    fn validate_astar_speeds(&self) -> Result<(), ConfigError> {
        let (e, b) = (&self.env, &self.baseline);
        for &s in &b.astar_speeds {
            if !(s.is_finite() && s > 0.0 && s <= e.v_max) {
                return Err(key_err(
                    "baseline.astar_speeds",
                    format!("{s} is not in (0, env.v_max]"),
                ));
            }
        }
        Ok(())
    }

    /// Counts and sizes against [`MAX_EPISODES`] and the machine's memory
    /// ([`memory_budget`]), before anything is allocated: huge values aborted with "memory
    /// allocation failed" (or overflowed a sum) instead of being a user error.
    fn validate_sizes(&self) -> Result<(), ConfigError> {
        let t = &self.train;
        for (k, v) in [
            ("train.eval_episodes", t.eval_episodes),
            ("train.expert_acs_episodes", t.expert_acs_episodes),
            ("train.expert_ff_episodes", t.expert_ff_episodes),
            ("train.expert_astar_episodes", t.expert_astar_episodes),
        ] {
            if v as usize > MAX_EPISODES {
                return Err(key_err(k, format!("{v}: at most {MAX_EPISODES}")));
            }
        }
        let budget = memory_budget();
        if t.replay_bytes > budget {
            return Err(key_err(
                "train.replay_bytes",
                format!(
                    "{} B is more than this machine's memory ({budget} B)",
                    t.replay_bytes
                ),
            ));
        }
        // Pre-training records every expert slot (the replay layout) in memory.
        let (n, k) = (self.env.num_uavs as usize, self.env.num_pois as usize);
        let slot_bytes = crate::train::replay::Replay::bytes_per_slot(n, k) as u64;
        let experts = t
            .expert_episodes()
            .saturating_mul(self.env.slots as u64)
            .saturating_mul(slot_bytes);
        if experts > budget {
            return Err(key_err(
                "train.expert_acs_episodes",
                format!(
                    "the expert episodes need {experts} B of demonstrations, more than this machine's memory ({budget} B)"
                ),
            ));
        }
        Ok(())
    }

    /// Values derived from several keys, each in range alone: the area side, the squared
    /// ranges, the energy of a slot at rest and at full speed (`u_tip`, `v0` near 0 made them
    /// infinite or NaN, and the metrics null).
    fn validate_derived(&self) -> Result<(), ConfigError> {
        let e = &self.env;
        let side = e.cells as f32 * e.cell_m;
        if !(side.is_finite() && side <= MAX_SIDE_M) {
            return Err(key_err(
                "env.cell_m",
                format!("the area side env.cells x env.cell_m = {side} m: at most {MAX_SIDE_M} m"),
            ));
        }
        let p = crate::env::Params::new(self);
        for (k, v) in [
            ("env.comm_range_m", p.r_comm2),
            ("env.coverage_range_m", p.chan.r_cov2),
            ("env.height_m", p.chan.h2),
        ] {
            if !v.is_finite() {
                return Err(key_err(k, format!("its square overflows ({v})")));
            }
        }
        let en = &p.energy;
        if !(en.u_tip2.is_normal() && en.two_v02.is_normal()) {
            return Err(key_err(
                if en.u_tip2.is_normal() {
                    "env.v0"
                } else {
                    "env.u_tip"
                },
                "its square is 0 or not finite in f32 (the propulsion power divides by it)",
            ));
        }
        if let Some((v, j)) = slot_energy_overflow(e) {
            // Name the key whose default value makes the energy finite again.
            let def = EnvConfig::default();
            let culprit = ENERGY_KEYS
                .iter()
                .find(|(_, reset)| {
                    let mut c = e.clone();
                    reset(&mut c, &def);
                    slot_energy_overflow(&c).is_none()
                })
                .map_or("env.v_max", |(k, _)| *k);
            return Err(key_err(
                culprit,
                format!("with this value the energy of a slot at {v} m/s is not finite ({j} J)"),
            ));
        }
        Ok(())
    }

    /// The resolved config as a TOML document (written next to results).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }
}

/// The speed and energy of a slot (at rest or at full speed, fully loaded) that overflows f32.
fn slot_energy_overflow(e: &EnvConfig) -> Option<(f32, f32)> {
    let c = Config {
        env: e.clone(),
        ..Config::default()
    };
    let p = crate::env::Params::new(&c);
    [0.0, e.v_max].into_iter().find_map(|v| {
        let j = crate::env::physics::slot_energy(v, e.num_pois, e.num_uavs - 1, &p.energy);
        (!j.is_finite()).then_some((v, j))
    })
}

/// The keys the slot energy depends on, each with a way to put back its default.
type ResetKey = fn(&mut EnvConfig, &EnvConfig);
macro_rules! env_resets {
    ($($f:ident),*) => {
        [$((concat!("env.", stringify!($f)), (|e, d| e.$f = d.$f) as ResetKey)),*]
    };
}
const ENERGY_KEYS: [(&str, ResetKey); 13] = env_resets!(
    v_max, p0_w, pi_w, u_tip, v0, d0, rho, solidity, disc_area, tx_power_w, p_c_w, dt_fly_s,
    dt_tx_s
);

/// `train.net_width` when unset: DESIGN.md's (the paper's) 32.
pub const NET_WIDTH: u32 = 32;
/// The widest `train.net_width` taken.
pub const MAX_NET_WIDTH: u32 = 256;

/// `train.max_nan_rollbacks` when unset: eight updates in a row rolled back means the run has
/// stopped learning (a single one, from a rare batch, is recovered from by the rollback).
pub const MAX_NAN_ROLLBACKS: u32 = 8;

/// The largest Adam learning rate taken: a step of more than the parameters' own scale.
pub const MAX_LR: f64 = 1.0;

/// The largest value taken for a non-negative coefficient (noise stds, penalty and loss
/// weights): past it every loss it scales overflows f32 within a few updates.
pub const MAX_COEF: f32 = 1.0e6;

/// The range of `train.init_log_std`: a std from 4.5e-5 (a deterministic policy) to 7.4 (seven
/// times the action range [-1, 1]); outside it every update is non-finite or learns nothing.
pub const INIT_LOG_STD_RANGE: std::ops::RangeInclusive<f32> = -10.0..=2.0;

/// The most node expansions of A* a UAV and slot (`baseline.astar_budget`).
pub const MAX_ASTAR_BUDGET: u32 = 1 << 16;

/// The most episodes one evaluation or expert set may have.
pub const MAX_EPISODES: usize = 1_000_000;

/// The largest area side taken, in metres (env.cells x env.cell_m).
pub const MAX_SIDE_M: f32 = 1.0e7;

/// Bytes of memory a single buffer may take: the machine's total memory (Linux
/// `/proc/meminfo`), else 1 TiB. What a command allocates in all is checked against the smaller
/// limit of [`crate::budget`] (`--max-memory`).
pub fn memory_budget() -> u64 {
    crate::bounded::read_to_string(std::path::Path::new("/proc/meminfo"), 1 << 20)
        .ok()
        .and_then(|m| {
            m.lines()
                .find_map(|l| l.strip_prefix("MemTotal:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        })
        .map(|kib| kib.saturating_mul(1024))
        .unwrap_or(1 << 40)
}

fn is_zero_u32(v: &u32) -> bool {
    *v == 0
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// The defaults as a TOML tree: the schema `--set` and config files are checked against. A key
/// whose default is unset (an `Option`, absent from the serialised defaults) is added with a
/// value of its type.
fn defaults_tree() -> toml::Value {
    let mut v =
        toml::Value::try_from(Config::default()).unwrap_or(toml::Value::Table(Default::default()));
    if let Some(t) = v.get_mut("train").and_then(toml::Value::as_table_mut) {
        for k in ["eval_every", "checkpoint_every", "ppo_minibatches"] {
            t.entry(k).or_insert(toml::Value::Integer(16));
        }
        t.entry("anchor_decay_iters")
            .or_insert(toml::Value::Integer(0));
        t.entry("best_by")
            .or_insert(toml::Value::String("acs_fairness".into()));
        t.entry("best_max_failed")
            .or_insert(toml::Value::Float(0.75));
        t.entry("net_width")
            .or_insert(toml::Value::Integer(NET_WIDTH as i64));
        t.entry("max_nan_rollbacks")
            .or_insert(toml::Value::Integer(MAX_NAN_ROLLBACKS as i64));
        t.entry("offpolicy_rl_penalty_scale")
            .or_insert(toml::Value::Float(0.25));
        t.entry("link_shaping").or_insert(toml::Value::Float(0.0));
        t.entry("ppo_link_cost").or_insert(toml::Value::Float(0.0));
        t.entry("ppo_failed_target")
            .or_insert(toml::Value::Float(0.5));
        t.entry("ppo_lambda_lr")
            .or_insert(toml::Value::Float(PPO_LAMBDA_LR as f64));
        t.entry("bc_select_seed")
            .or_insert(toml::Value::Integer(3_000_000));
        t.entry("link_margin")
            .or_insert(toml::Value::Float(LINK_MARGIN as f64));
    }
    v
}

/// The algorithms' presets (`configs/algo/<name>.toml`), embedded so an installed binary has
/// them: each holds the values of the keys whose default is the algorithm's, `[train]` for a
/// run with a start to fine-tune (pre-training or `--init`) and `[from_scratch.train]` the
/// values a run without one takes instead (docs/TRAINING.md, "Presets").
pub const PRESETS: [(&str, &str); 5] = [
    ("ddpg", include_str!("../configs/algo/ddpg.toml")),
    ("td3", include_str!("../configs/algo/td3.toml")),
    ("sac", include_str!("../configs/algo/sac.toml")),
    ("trpo", include_str!("../configs/algo/trpo.toml")),
    ("ppo", include_str!("../configs/algo/ppo.toml")),
];

/// Which preset a config loads ([`Config::load_preset`]): the algorithm (`--algo`) and whether
/// the run has a start (pre-training or `--init`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Preset<'a> {
    pub algo: &'a str,
    pub started: bool,
}

impl Preset<'_> {
    /// The preset's values as a config tree: its `[train]`, with `[from_scratch.train]` over it
    /// for a run without a start.
    pub fn tree(self) -> Result<toml::Table, ConfigError> {
        let path = format!("configs/algo/{}.toml", self.algo);
        let err = |reason: String| ConfigError::File {
            path: path.clone(),
            reason,
        };
        let text = PRESETS
            .iter()
            .find(|(name, _)| *name == self.algo)
            .map(|&(_, text)| text)
            .ok_or_else(|| err("no such preset (ddpg, td3, sac, trpo, ppo)".into()))?;
        let mut v: toml::Table = toml::from_str(text).map_err(|e| err(one_line(&e.to_string())))?;
        match v.remove("from_scratch") {
            Some(toml::Value::Table(scratch)) if !self.started => merge(&mut v, scratch),
            Some(toml::Value::Table(_)) | None => {}
            Some(_) => return Err(err("`from_scratch` must be a table".into())),
        }
        check_tree(&toml::Value::Table(v.clone()), &defaults_tree(), "")?;
        Ok(v)
    }
}

/// Writes `from`'s values over `into`'s, table by table.
fn merge(into: &mut toml::Table, from: toml::Table) {
    for (k, v) in from {
        match (into.get_mut(&k), v) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
            (_, v) => {
                into.insert(k, v);
            }
        }
    }
}

/// Keys that were renamed, and what replaced them (a config that uses the old name is told so).
const RENAMED: &[(&str, &str)] = &[(
    "train.safety_layer",
    "train.safety (on by default) and train.safety_margin_slots (the margin, default 1)",
)];

/// Why `key` is not a key: renamed (naming its successor), or unknown.
fn unknown_key(key: &str) -> String {
    RENAMED.iter().find(|(old, _)| *old == key).map_or(
        "unknown key (see configs/paper.toml for the keys)".to_string(),
        |(_, new)| format!("renamed: use {new}"),
    )
}

/// Checks a loaded file's keys and value types against the defaults, so the error names the key.
fn check_tree(v: &toml::Value, def: &toml::Value, prefix: &str) -> Result<(), ConfigError> {
    if let (toml::Value::Table(t), toml::Value::Table(d)) = (v, def) {
        for (k, val) in t {
            let key = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            match d.get(k) {
                None => return Err(key_err(&key, unknown_key(&key))),
                Some(dv) => {
                    if !same_type(val, dv) {
                        return Err(key_err(
                            &key,
                            format!("expected {}, got {}", type_name(dv), type_name(val)),
                        ));
                    }
                    check_tree(val, dv, &key)?;
                }
            }
        }
    }
    Ok(())
}

fn same_type(v: &toml::Value, d: &toml::Value) -> bool {
    use toml::Value::*;
    matches!(
        (v, d),
        (Integer(_), Integer(_))
            | (Integer(_), Float(_))
            | (Float(_), Float(_))
            | (String(_), String(_))
            | (Boolean(_), Boolean(_))
            | (Array(_), Array(_))
            | (Table(_), Table(_))
    )
}

fn type_name(v: &toml::Value) -> &'static str {
    match v {
        toml::Value::Integer(_) => "an integer",
        toml::Value::Float(_) => "a number",
        toml::Value::String(_) => "a string",
        toml::Value::Boolean(_) => "a boolean",
        toml::Value::Array(_) => "an array",
        toml::Value::Table(_) => "a table",
        toml::Value::Datetime(_) => "a datetime",
    }
}

/// Applies one `key=value` override. The value is read as a TOML literal; a bare word that is not
/// one (`grid`) is taken as a string. Integers given for a number key become floats.
fn apply_set(tree: &mut toml::Value, arg: &str) -> Result<(), ConfigError> {
    let (key, raw) = arg.split_once('=').ok_or_else(|| ConfigError::SetSyntax {
        arg: arg.to_string(),
    })?;
    let key = key.trim();
    let raw = raw.trim();
    let def_root = defaults_tree();
    let mut def = &def_root;
    for part in key.split('.') {
        def = def
            .get(part)
            .ok_or_else(|| key_err(key, unknown_key(key)))?;
    }
    if def.is_table() {
        return Err(key_err(key, "is a section, not a value"));
    }
    let parsed: toml::Value = match toml::from_str::<toml::Table>(&format!("v = {raw}")) {
        Ok(t) => t
            .get("v")
            .cloned()
            .unwrap_or(toml::Value::String(raw.to_string())),
        Err(_) => toml::Value::String(raw.to_string()),
    };
    let value = match (&parsed, def) {
        (toml::Value::Integer(i), toml::Value::Float(_)) => toml::Value::Float(*i as f64),
        (toml::Value::Array(a), toml::Value::Array(_)) => toml::Value::Array(
            a.iter()
                .map(|x| match x {
                    toml::Value::Integer(i) => toml::Value::Float(*i as f64),
                    o => o.clone(),
                })
                .collect(),
        ),
        _ => parsed.clone(),
    };
    if !same_type(&value, def) {
        return Err(key_err(
            key,
            format!("expected {}, got `{raw}`", type_name(def)),
        ));
    }
    let parts: Vec<&str> = key.split('.').collect();
    let mut cur = tree;
    for part in &parts[..parts.len() - 1] {
        let t = cur
            .as_table_mut()
            .ok_or_else(|| key_err(key, "parent is not a table"))?;
        cur = t
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(Default::default()));
    }
    let t = cur
        .as_table_mut()
        .ok_or_else(|| key_err(key, "parent is not a table"))?;
    t.insert(parts[parts.len() - 1].to_string(), value);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_anchor_weight_decays_linearly_to_zero() {
        let mut t = TrainConfig {
            anchor_weight: 2.0,
            ..TrainConfig::default()
        };
        assert_eq!([t.anchor_at(0), t.anchor_at(1000)], [2.0, 2.0]);
        t.anchor_decay_iters = 4;
        let w: Vec<f32> = (0..6).map(|i| t.anchor_at(i)).collect();
        assert_eq!(w, [2.0, 1.5, 1.0, 0.5, 0.0, 0.0]);
        t.anchor_weight = 0.0;
        assert_eq!(t.anchor_at(0), 0.0);
    }

    #[test]
    fn set_overrides_and_errors_name_the_key() {
        let c = Config::load(
            None,
            &["env.num_uavs=8".into(), "env.layout=uniform".into()],
        )
        .unwrap();
        assert_eq!(c.env.num_uavs, 8);
        assert_eq!(c.env.layout, Layout::Uniform);
        let c = Config::load(None, &["env.coverage_range_m=150".into()]).unwrap();
        assert_eq!(c.env.coverage_range_m, 150.0);
        let e = Config::load(None, &["env.nope=1".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("env.nope") && e.contains("unknown"), "{e}");
        let e = Config::load(None, &["env.num_uavs=abc".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("env.num_uavs") && e.contains("integer"), "{e}");
        let e = Config::load(None, &["env.num_uavs=0".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("env.num_uavs"), "{e}");
        let e = Config::load(None, &["env.coverage_range_m=-5".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("env.coverage_range_m"), "{e}");
        let e = Config::load(None, &["env.num_pois=50".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("49") && e.contains("64"), "{e}");
        let e = Config::load(None, &["env.layout=hex".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("hex"), "{e}");
    }
}
