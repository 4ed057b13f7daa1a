//! `eval --backend gpu`: whole episodes of a host policy on [`GpuEnv`], producing the same
//! [`EpisodeMetrics`] and `trajectory.jsonl` lines as [`crate::eval::run_episodes`].
//!
//! Transfers: a baseline policy runs on the CPU and reads the state, so each slot reads back the
//! `[E, N]` and `[E, K]` arrays the policy needs (and the trajectory dump needs the same ones) and
//! uploads the actions; metrics come back once per episode batch. A policy that runs on the
//! device would skip the per-slot readback ([`GpuEnv::step_random`] shows the pattern).

use super::{GpuContext, GpuEnv, GpuError, Part};
use crate::config::Config;
use crate::env::EpisodeMetrics;
use crate::eval::EVAL_BATCH;
use crate::policy::Policy;
use crate::report;

/// Receives `trajectory.jsonl` bytes, one episode's lines at a time.
pub type TrajSink<'a> = &'a mut dyn FnMut(&[u8]);

/// As [`crate::eval::run_episodes`] (same seeds `seed, seed + 1, ...`, same batching, same
/// output), with the environment on the device.
pub fn run_episodes_gpu(
    ctx: &GpuContext,
    cfg: &Config,
    policy: &mut dyn Policy,
    episodes: usize,
    seed: u64,
    mut traj: Option<TrajSink<'_>>,
) -> Result<Vec<EpisodeMetrics>, GpuError> {
    let mut out = Vec::with_capacity(episodes);
    let mut start = 0;
    while start < episodes {
        let e_count = (episodes - start).min(EVAL_BATCH);
        let seeds: Vec<u64> = (0..e_count).map(|e| seed + (start + e) as u64).collect();
        let mut env = GpuEnv::new(ctx, cfg, e_count)?;
        env.reset(&seeds)?;
        policy.reset(&env.host);
        let mut actions = vec![0f32; e_count * env.dims.n * 2];
        let mut lines: Vec<Vec<u8>> = vec![Vec::new(); if traj.is_some() { e_count } else { 0 }];
        for _ in 0..cfg.env.slots {
            policy.act(&env.host, &mut actions);
            env.step(&actions)?;
            // The policy's inputs for the next slot, and the trajectory row of this one.
            env.download(&[Part::Uavs, Part::Pois])?;
            for (e, buf) in lines.iter_mut().enumerate() {
                report::trajectory_line(&env.host, e, start + e, buf);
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
