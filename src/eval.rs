//! Running whole episodes of a policy over a batch of environments: what `acp-gpu eval` does,
//! also used by tests, benches and the trainer's evaluation. One loop for both backends: the
//! env batch is an [`EnvBackend`] ([`EnvBatch`] on the CPU, [`GpuEnv`] on the device).

use crate::config::Config;
use crate::env::{EnvBatch, EpisodeMetrics};
use crate::gpu::{GpuContext, GpuEnv, GpuError, Part};
use crate::policy::Policy;
use crate::report;

/// Episodes run side by side in one batch; bounded so the buffered trajectory of a batch stays small.
pub const EVAL_BATCH: usize = 64;

/// Receives finished `trajectory.jsonl` bytes.
pub type TrajectorySink<'a> = &'a mut dyn FnMut(&[u8]);

/// A batch of environments on some backend, as a host policy drives it: the state it reads
/// (and trajectories record) is [`EnvBackend::host`], current after every `reset` / `step`.
pub trait EnvBackend {
    type Error;
    fn host(&self) -> &EnvBatch;
    fn reset(&mut self, seeds: &[u64]) -> Result<(), Self::Error>;
    fn step(&mut self, actions: &[f32]) -> Result<(), Self::Error>;
    /// The metrics of every env of the batch (after its last slot).
    fn metrics(&mut self) -> Result<Vec<EpisodeMetrics>, Self::Error>;
}

/// The CPU reference batch (never fails).
impl EnvBackend for EnvBatch {
    type Error = std::convert::Infallible;
    fn host(&self) -> &EnvBatch {
        self
    }
    fn reset(&mut self, seeds: &[u64]) -> Result<(), Self::Error> {
        EnvBatch::reset(self, seeds);
        Ok(())
    }
    fn step(&mut self, actions: &[f32]) -> Result<(), Self::Error> {
        EnvBatch::step(self, actions);
        Ok(())
    }
    fn metrics(&mut self) -> Result<Vec<EpisodeMetrics>, Self::Error> {
        Ok((0..self.envs).map(|e| EnvBatch::metrics(self, e)).collect())
    }
}

/// The device batch. Transfers: a host policy reads the state, so each slot reads back the
/// `[E, N]` and `[E, K]` arrays the policy needs (the trajectory dump needs the same ones) and
/// uploads the actions; metrics come back once per episode batch. A policy that runs on the
/// device would skip the per-slot readback ([`GpuEnv::step_random`] shows the pattern).
impl EnvBackend for GpuEnv {
    type Error = GpuError;
    fn host(&self) -> &EnvBatch {
        &self.host
    }
    fn reset(&mut self, seeds: &[u64]) -> Result<(), GpuError> {
        GpuEnv::reset(self, seeds)
    }
    fn step(&mut self, actions: &[f32]) -> Result<(), GpuError> {
        GpuEnv::step(self, actions)?;
        // The policy's inputs for the next slot, and the trajectory row of this one.
        self.download(&[Part::Uavs, Part::Pois])
    }
    fn metrics(&mut self) -> Result<Vec<EpisodeMetrics>, GpuError> {
        GpuEnv::metrics(self)
    }
}

/// Runs `episodes` episodes with seeds `seed, seed + 1, ...`. With `traj`, every slot's state of
/// every episode is appended as a `trajectory.jsonl` line, grouped by episode.
pub fn run_episodes(
    cfg: &Config,
    policy: &mut dyn Policy,
    episodes: usize,
    seed: u64,
    traj: Option<TrajectorySink<'_>>,
) -> Vec<EpisodeMetrics> {
    let make = |n| Ok(EnvBatch::new(cfg, n));
    match run_episodes_on(make, cfg, policy, episodes, seed, traj) {
        Ok(v) => v,
        Err(e) => match e {},
    }
}

/// As [`run_episodes`] (same seeds, same batching, same output), with the environment on the
/// device (`eval --backend gpu`).
pub fn run_episodes_gpu(
    ctx: &GpuContext,
    cfg: &Config,
    policy: &mut dyn Policy,
    episodes: usize,
    seed: u64,
    traj: Option<TrajectorySink<'_>>,
) -> Result<Vec<EpisodeMetrics>, GpuError> {
    let make = |n| GpuEnv::new(ctx, cfg, n);
    run_episodes_on(make, cfg, policy, episodes, seed, traj)
}

/// The episode loop of every backend: `make(n)` builds a batch of `n` envs.
pub fn run_episodes_on<B: EnvBackend>(
    mut make: impl FnMut(usize) -> Result<B, B::Error>,
    cfg: &Config,
    policy: &mut dyn Policy,
    episodes: usize,
    seed: u64,
    mut traj: Option<TrajectorySink<'_>>,
) -> Result<Vec<EpisodeMetrics>, B::Error> {
    let mut out = Vec::with_capacity(episodes);
    let mut start = 0;
    while start < episodes {
        let e_count = (episodes - start).min(EVAL_BATCH);
        let seeds: Vec<u64> = (0..e_count).map(|e| seed + (start + e) as u64).collect();
        let mut env = make(e_count)?;
        env.reset(&seeds)?;
        policy.reset(env.host());
        let mut actions = vec![0f32; e_count * env.host().n() * 2];
        let mut lines: Vec<Vec<u8>> = vec![Vec::new(); if traj.is_some() { e_count } else { 0 }];
        for _ in 0..cfg.env.slots {
            policy.act(env.host(), &mut actions);
            env.step(&actions)?;
            for (e, buf) in lines.iter_mut().enumerate() {
                report::trajectory_line(env.host(), e, start + e, buf);
            }
        }
        if let Some(w) = traj.as_mut() {
            for buf in &lines {
                w(buf);
            }
        }
        out.extend(env.metrics()?);
        start += e_count;
    }
    Ok(out)
}
