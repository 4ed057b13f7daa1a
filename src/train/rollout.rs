//! The rollout of one training iteration on either backend: every env plays `rollout_slots`
//! slots with the exploring actor and the slots go to the replay buffer.
//!
//! - CPU: per slot, `observe`, `Learner::explore`, `EnvBatch::step`, `Replay::begin_slot` /
//!   `end_slot` (the reference path).
//! - GPU ([`GpuRollout`]): the env and the actor's forward pass stay on the device for the whole
//!   rollout. The exploration noise (or the warm-up actions) is drawn here on the host from the
//!   trainer's SplitMix64 stream, slot by slot in the order the CPU path draws it, and uploaded
//!   once; the device adds it to the actor's mean (`rollout_actions`, twin of the CPU's
//!   [`super::agent::rollout_actions`]); the states, actions and rewards the replay stores are
//!   read back once per rollout and pushed with [`Replay::push_slot`]. The random stream, and so
//!   every later draw (minibatches, TD3/SAC noise) and checkpoints, are the same on both
//!   backends; only the actor's forward pass differs by float rounding (docs/GPU.md).

use super::agent::Learner;
use super::gpu_rollout::GpuRollout;
use super::profile::{span, Phase};
use super::replay::Replay;
use super::rng::SplitMix64;
use super::TrainError;
use crate::config::Config;
use crate::env::{EnvBatch, ObsBatch};
use crate::gpu::{GpuContext, GpuError};
use crate::policy::safety::SafetyLayer;

/// Where rollouts run.
#[derive(Clone, Default)]
pub enum TrainBackend {
    /// The CPU reference path.
    #[default]
    Cpu,
    /// Env and actor forward on this device (transformer actors); anything else is an error.
    Gpu(Box<GpuContext>),
    /// `--backend auto` with a hardware adapter: the device where the run can use it, else
    /// (an `mlp` actor, a batch over the device's limits) the CPU, with a note on stderr.
    Auto(Box<GpuContext>),
}

impl TrainBackend {
    pub fn name(&self) -> &'static str {
        match self {
            TrainBackend::Cpu => "cpu",
            TrainBackend::Gpu(_) => "gpu",
            TrainBackend::Auto(_) => "auto",
        }
    }
}

impl std::fmt::Debug for TrainBackend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TrainBackend::Cpu => write!(f, "cpu"),
            TrainBackend::Gpu(c) => write!(f, "gpu ({})", c.adapter_label()),
            TrainBackend::Auto(c) => write!(f, "auto ({})", c.adapter_label()),
        }
    }
}

/// The one statement of what the gpu trainer cannot run: `Some(why)` for an architecture the
/// device networks (`GpuNet`) do not implement. `--backend gpu` refuses it with this reason
/// (`main.rs` before opening an adapter, [`Rollouts::new`] for library callers); `auto` trains
/// it on the CPU with a note.
pub fn device_refuses(arch: crate::nn::Arch) -> Option<&'static str> {
    (arch == crate::nn::Arch::Mlp).then_some(
        "`--arch mlp` runs on the cpu backend only (the device network is transformer-only)",
    )
}

enum Inner {
    Cpu {
        env: Box<EnvBatch>,
        obs: Box<ObsBatch>,
        actions: Vec<f32>,
        mean: Vec<f32>,
        /// The actions the env plays: `actions` after the safety layer (`train.safety`).
        played: Vec<f32>,
    },
    Gpu {
        r: Box<GpuRollout>,
        noise: Vec<f32>,
    },
}

/// The env batch of a training run and how its rollouts are played.
pub struct Rollouts {
    inner: Inner,
    effective: TrainBackend,
    envs: usize,
    n: usize,
    slots: usize,
    episode_slots: u32,
    safety: Option<SafetyLayer>,
    /// UAV actions the safety layer changed so far.
    pub interventions: u64,
}

/// Uniform warm-up actions in [-1, 1] from `rng` (both backends draw them in the same order).
fn warmup_actions(rng: &mut SplitMix64, out: &mut [f32]) {
    for a in out.iter_mut() {
        *a = rng.uniform() * 2.0 - 1.0;
    }
}

impl Rollouts {
    /// `envs` environments of `cfg` on `backend`, rollouts of `train.rollout_slots` slots with
    /// the actor of `l`.
    pub fn new(
        backend: &TrainBackend,
        cfg: &Config,
        envs: usize,
        l: &Learner,
    ) -> Result<Self, TrainError> {
        let n = cfg.env.num_uavs as usize;
        let k = cfg.env.num_pois as usize;
        let slots = cfg.train.rollout_slots as usize;
        let cpu = || Inner::Cpu {
            env: Box::new(EnvBatch::new(cfg, envs)),
            obs: Box::new(ObsBatch::new(envs, n, k)),
            actions: vec![0f32; envs * n * 2],
            mean: Vec::new(),
            played: vec![0f32; envs * n * 2],
        };
        let safety = cfg
            .train
            .safety_margin()
            .map(|m| SafetyLayer { margin_slots: m });
        let refused = device_refuses(l.cfg.arch)
            .or(safety
                .map(|_| "the safety layer (`train.safety`, on by default) corrects actions on the host (cpu rollouts only; `--set train.safety=false` turns it off)"));
        let on_gpu = |ctx: &GpuContext| -> Result<(Inner, TrainBackend), GpuError> {
            let r = GpuRollout::new(ctx, cfg, envs, &l.actor.net, slots, l.clamps_actions())?;
            let inner = Inner::Gpu {
                r: Box::new(r),
                noise: vec![0f32; slots * envs * n * 2],
            };
            Ok((inner, TrainBackend::Gpu(Box::new(ctx.clone()))))
        };
        let (inner, effective) = match (backend, refused) {
            (TrainBackend::Cpu, _) => (cpu(), TrainBackend::Cpu),
            (TrainBackend::Gpu(_), Some(why)) => {
                return Err(TrainError::Setup(format!(
                    "--backend gpu: {why}; use --backend cpu"
                )))
            }
            (TrainBackend::Gpu(ctx), None) => on_gpu(ctx)?,
            (TrainBackend::Auto(ctx), Some(why)) => {
                crate::note!("note: found {}, but {why}", ctx.info.name);
                (cpu(), TrainBackend::Cpu)
            }
            (TrainBackend::Auto(ctx), None) => match on_gpu(ctx) {
                Ok(g) => g,
                Err(e) => {
                    crate::note!(
                        "note: found {}, but training on the cpu backend: {e}",
                        ctx.info.name
                    );
                    (cpu(), TrainBackend::Cpu)
                }
            },
        };
        Ok(Self {
            inner,
            effective,
            envs,
            n,
            slots,
            episode_slots: cfg.env.slots,
            safety,
            interventions: 0,
        })
    }

    /// The backend the rollouts actually run on (`auto` resolved: `cpu` or `gpu`).
    pub fn backend(&self) -> &TrainBackend {
        &self.effective
    }

    /// New episode in every env.
    pub fn reset(&mut self, seeds: &[u64]) -> Result<(), TrainError> {
        match &mut self.inner {
            Inner::Cpu { env, .. } => env.reset(seeds),
            Inner::Gpu { r, .. } => r.reset(seeds)?,
        }
        Ok(())
    }

    /// The eq. 8 penalty weight of the slots played from now on (PPO's Lagrangian scale,
    /// `train.ppo_failed_target`, times `env.penalty`).
    pub fn set_penalty(&mut self, penalty: f32) {
        match &mut self.inner {
            Inner::Cpu { env, .. } => env.p.penalty = penalty,
            Inner::Gpu { r, .. } => r.env.set_penalty(penalty),
        }
    }

    /// The GPU rollout, if that is the backend (tests read its transfer counters).
    pub fn gpu(&self) -> Option<&GpuRollout> {
        match &self.inner {
            Inner::Gpu { r, .. } => Some(r),
            Inner::Cpu { .. } => None,
        }
    }

    /// Plays one rollout into `replay`; returns the reward summed over envs and UAVs, per slot.
    /// `warm`: uniform random actions (the warm-up of runs without pre-training).
    pub fn play(
        &mut self,
        l: &mut Learner,
        rng: &mut SplitMix64,
        replay: &mut Replay,
        warm: bool,
        noise_std: f32,
    ) -> Result<Vec<f64>, TrainError> {
        let mut sums = Vec::with_capacity(self.slots);
        match &mut self.inner {
            Inner::Cpu {
                env,
                obs,
                actions,
                mean,
                played,
            } => {
                for _ in 0..self.slots {
                    if warm {
                        warmup_actions(rng, actions);
                    } else {
                        {
                            let _p = span(Phase::RolloutEnv);
                            env.observe(obs);
                        }
                        let _p = span(Phase::RolloutActor);
                        l.explore(obs, noise_std, rng, mean, actions)?;
                    }
                    let _p = span(Phase::RolloutEnv);
                    let base = replay.begin_slot(env);
                    // The learner keeps the actions it sampled; the env plays them corrected.
                    let step_with = match &self.safety {
                        Some(layer) => {
                            played.copy_from_slice(actions);
                            self.interventions += layer.apply(env, played);
                            &*played
                        }
                        None => &*actions,
                    };
                    env.step(step_with);
                    replay.end_slot(env, base, actions);
                    sums.push(env.reward.iter().map(|&r| r as f64).sum());
                }
            }
            Inner::Gpu { r, noise } => {
                // The device plays env and actor together: all of it counts as the env's.
                let _p = span(Phase::RolloutEnv);
                let a = self.envs * self.n * 2;
                if warm {
                    warmup_actions(rng, noise);
                } else {
                    for chunk in noise.chunks_mut(a) {
                        l.exploration_noise(noise_std, rng, chunk);
                    }
                    r.set_actor(&l.actor.p)?;
                }
                let rec = r.run(noise, warm)?;
                let seeds = &r.env.host.seeds;
                for s in 0..rec.slots {
                    let (before, after) = (rec.state(s), rec.state(s + 1));
                    replay.push_slot(
                        &before,
                        &after,
                        seeds,
                        rec.actions(s),
                        rec.rewards(s),
                        after.t == self.episode_slots,
                    )?;
                    sums.push(rec.rewards(s).iter().map(|&r| r as f64).sum());
                }
            }
        }
        Ok(sums)
    }
}
