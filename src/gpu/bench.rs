//! `bench env --backend gpu`: env-steps/s and links/s of [`GpuEnv`] with the on-device random
//! policy (no per-step transfer), and where the wall time goes: host-side encoding and
//! submission, waiting for the device, and the final metrics readback.
//!
//! Each slot is `random_actions` + the four step kernels (+ `observe_env` when the observation
//! buffers fit the device limits, as the CPU bench also observes); `slots_per_submit` slots are
//! recorded in one command buffer.

use super::{GpuContext, GpuEnv, GpuError, Stage};
use crate::config::Config;
use serde::Serialize;
use std::time::Instant;

/// One `bench env --backend gpu` result line (the CPU line's fields plus the time split).
#[derive(Debug, Clone, Serialize)]
pub struct GpuEnvBench {
    pub bench: &'static str,
    pub backend: &'static str,
    pub adapter: String,
    pub envs: usize,
    pub uavs: usize,
    pub pois: usize,
    pub steps: usize,
    /// Whether each slot also built the observations (false where they exceed a device limit).
    pub observe: bool,
    pub slots_per_submit: usize,
    pub seconds: f64,
    pub env_steps_per_s: f64,
    pub links_per_s: f64,
    /// Share of the wall time spent encoding and submitting command buffers.
    pub submit_share: f64,
    /// Share of the wall time spent reading back the episode metrics (once, at the end).
    pub readback_share: f64,
    pub uploads: u64,
    pub upload_bytes: u64,
    pub readbacks: u64,
    pub readback_bytes: u64,
    pub submissions: u64,
    /// Where the env step ran (`gpu`; the CPU line says `cpu`).
    pub rollout_device: &'static str,
    /// Each kernel's time per slot, timed alone after the main run (see [`stage_profile`]).
    pub stages: Vec<StageTime>,
}

/// One kernel's wall time per slot when run alone.
#[derive(Debug, Clone, Serialize)]
pub struct StageTime {
    pub stage: &'static str,
    pub seconds_per_slot: f64,
    /// Share of the sum over the slot's kernels.
    pub share: f64,
}

/// Times each stage of `slot` alone: `reps` dispatches of it in one submission, then a wait,
/// best of three (the machine may be shared). Stages change the state they run on (UAVs keep
/// moving, the clock advances), which is fine for timing: the work per dispatch is the same
/// shape as in a slot.
pub fn stage_profile(
    env: &mut GpuEnv,
    slot: &[Stage],
    reps: usize,
) -> Result<Vec<StageTime>, GpuError> {
    let mut out: Vec<StageTime> = Vec::new();
    for &s in slot {
        if out.iter().any(|o| o.stage == s.name()) {
            continue;
        }
        let batch = vec![s; reps.max(1)];
        let mut best = f64::INFINITY;
        for _ in 0..3 {
            env.wait()?;
            let t = Instant::now();
            env.run_stages(&batch)?;
            env.wait()?;
            best = best.min(t.elapsed().as_secs_f64() / reps.max(1) as f64);
        }
        out.push(StageTime {
            stage: s.name(),
            seconds_per_slot: best,
            share: 0.0,
        });
    }
    let total: f64 = out
        .iter()
        .map(|o| o.seconds_per_slot)
        .sum::<f64>()
        .max(1e-12);
    for o in &mut out {
        o.share = o.seconds_per_slot / total;
    }
    Ok(out)
}

/// Times `steps` slots of `envs` environments after a short warm-up.
pub fn bench_env_gpu(
    ctx: &GpuContext,
    cfg: &Config,
    envs: usize,
    steps: usize,
    slots_per_submit: usize,
) -> Result<GpuEnvBench, GpuError> {
    let spb = slots_per_submit.clamp(1, steps.max(1));
    let mut env = GpuEnv::new(ctx, cfg, envs)?;
    let seeds: Vec<u64> = (0..envs as u64).collect();
    env.reset(&seeds)?;
    env.set_action_seed(7);
    let observe = match env.observe() {
        Ok(()) => true,
        Err(GpuError::Limit { .. }) => false,
        Err(e) => return Err(e),
    };
    let slot: Vec<Stage> = if observe {
        let mut s = vec![Stage::RandomActions];
        s.extend_from_slice(&Stage::SLOT);
        s.push(Stage::Observe);
        s
    } else {
        let mut s = vec![Stage::RandomActions];
        s.extend_from_slice(&Stage::SLOT);
        s
    };
    let batch: Vec<Stage> = slot
        .iter()
        .copied()
        .cycle()
        .take(slot.len() * spb)
        .collect();
    // Warm-up: pipelines compiled, buffers resident.
    env.run_stages(&slot)?;
    env.wait()?;
    env.reset(&seeds)?;
    env.wait()?;
    let before = env.transfers();
    let t0 = Instant::now();
    let mut submit = 0f64;
    let mut done = 0;
    while done < steps {
        let n = spb.min(steps - done);
        let ts = Instant::now();
        if n == spb {
            env.run_stages(&batch)?;
        } else {
            env.run_stages(&batch[..slot.len() * n])?;
        }
        submit += ts.elapsed().as_secs_f64();
        done += n;
    }
    env.wait()?;
    let tr = Instant::now();
    let m = env.metrics()?;
    let readback = tr.elapsed().as_secs_f64();
    let secs = t0.elapsed().as_secs_f64().max(1e-9);
    debug_assert_eq!(m.len(), envs);
    let after = env.transfers();
    let es = (envs * steps) as f64 / secs;
    let (n, k) = (env.dims.n, env.dims.k);
    // After the counters above, so the profile's submissions are not counted in them.
    let stages = stage_profile(&mut env, &slot, spb.min(steps).max(2))?;
    Ok(GpuEnvBench {
        bench: "env",
        backend: "gpu",
        adapter: ctx.adapter_label(),
        envs,
        uavs: n,
        pois: k,
        steps,
        observe,
        slots_per_submit: spb,
        seconds: secs,
        env_steps_per_s: es,
        links_per_s: es * (n * k) as f64,
        submit_share: submit / secs,
        readback_share: readback / secs,
        uploads: after.uploads - before.uploads,
        upload_bytes: after.upload_bytes - before.upload_bytes,
        readbacks: after.readbacks - before.readbacks,
        readback_bytes: after.readback_bytes - before.readback_bytes,
        submissions: after.submissions - before.submissions,
        rollout_device: "gpu",
        stages,
    })
}
