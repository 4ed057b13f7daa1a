//! Throughput measurements behind `acp-gpu bench`: whole env steps (move, links, energy, reward,
//! observations) on the CPU path. One JSON line per measurement (DESIGN.md section 6).

use crate::config::Config;
use crate::env::{EnvBatch, ObsBatch};
use rand::{Rng, SeedableRng};
use serde::Serialize;
use std::time::Instant;

/// One `bench env` result line.
#[derive(Debug, Clone, Serialize)]
pub struct EnvBench {
    pub bench: &'static str,
    pub backend: String,
    pub adapter: String,
    pub envs: usize,
    pub uavs: usize,
    pub pois: usize,
    pub steps: usize,
    pub threads: usize,
    pub seconds: f64,
    /// Share of the time spent in `observe` (the rest is `step`).
    pub observe_share: f64,
    pub env_steps_per_s: f64,
    pub links_per_s: f64,
    /// Where the env step ran (`cpu`; the GPU line says `gpu`).
    pub rollout_device: &'static str,
}

/// Distinct random action slots cycled through by the benchmark (generated before timing).
const ACTION_SLOTS: usize = 16;

/// Times `steps` slots of `envs` environments (step + observe), after a short warm-up.
pub fn bench_env_cpu(cfg: &Config, envs: usize, steps: usize) -> EnvBench {
    let mut env = EnvBatch::new(cfg, envs);
    let seeds: Vec<u64> = (0..envs as u64).collect();
    env.reset(&seeds);
    let (n, k) = (env.n(), env.k());
    let mut obs = ObsBatch::new(envs, n, k);
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let acts: Vec<f32> = (0..ACTION_SLOTS * envs * n * 2)
        .map(|_| rng.random_range(-1.0..=1.0))
        .collect();
    let slot = envs * n * 2;
    let slots = cfg.env.slots as usize;
    let mut obs_secs = 0f64;
    let mut run = |count: usize, env: &mut EnvBatch, obs_secs: &mut f64| {
        for s in 0..count {
            if env.t as usize == slots {
                env.reset(&seeds);
            }
            let a = &acts[(s % ACTION_SLOTS) * slot..(s % ACTION_SLOTS + 1) * slot];
            env.step(a);
            let t = Instant::now();
            env.observe(&mut obs);
            *obs_secs += t.elapsed().as_secs_f64();
        }
    };
    run(8.min(steps), &mut env, &mut obs_secs);
    obs_secs = 0.0;
    let t0 = Instant::now();
    run(steps, &mut env, &mut obs_secs);
    let secs = t0.elapsed().as_secs_f64().max(1e-9);
    let es = (envs * steps) as f64 / secs;
    EnvBench {
        bench: "env",
        backend: "cpu".into(),
        adapter: format!("{} CPU threads (rayon)", rayon::current_num_threads()),
        envs,
        uavs: n,
        pois: k,
        steps,
        threads: rayon::current_num_threads(),
        seconds: secs,
        observe_share: obs_secs / secs,
        env_steps_per_s: es,
        links_per_s: es * (n * k) as f64,
        rollout_device: "cpu",
    }
}

/// One `bench train` result line: the RL loop (rollout + updates) of the trainer.
#[derive(Debug, Clone, Serialize)]
pub struct TrainBench {
    pub bench: &'static str,
    pub backend: String,
    /// The device of the rollouts (`gpu`) or the CPU threads.
    pub adapter: String,
    pub algo: String,
    pub envs: usize,
    pub uavs: usize,
    pub pois: usize,
    pub iterations: u32,
    pub seconds: f64,
    pub env_steps_per_s: f64,
    pub updates_per_s: f64,
    /// Agents per gradient update (`batch_slots * N`).
    pub agents_per_update: usize,
    /// Share of the loop's wall time spent in rollouts (the rest: updates, evaluation, logs).
    pub rollout_share: f64,
    /// Where the rollouts (env step and actor forward) ran: `gpu`, `cpu` (or `auto`).
    pub rollout_device: &'static str,
    /// Env-slots per second of rollout time alone.
    pub rollout_env_steps_per_s: f64,
    /// Where the updates' network passes ran (`cpu`, `gpu`; Adam is on the host on both).
    pub update_device: &'static str,
    /// Updates per second of update time alone, and the agents they learn from per second.
    pub learner_updates_per_s: f64,
    pub learner_agents_per_s: f64,
    /// Device traffic of the updates, per update (`null` on the CPU).
    pub update_readbacks_per_update: Option<f64>,
    pub update_uploads_per_update: Option<f64>,
    pub update_upload_bytes_per_update: Option<f64>,
    /// Where the loop's wall time went ([`crate::train::profile`]), in report order, then
    /// `other` (the loop's time outside every phase).
    pub phases: Vec<PhaseTime>,
}

/// One phase of `bench train`'s breakdown.
#[derive(Debug, Clone, Serialize)]
pub struct PhaseTime {
    pub phase: &'static str,
    pub seconds: f64,
    /// Milliseconds per iteration.
    pub ms_per_iteration: f64,
    /// Share of the loop's wall time.
    pub share: f64,
}

impl TrainBench {
    /// The summary line and the phase breakdown as a table, for a terminal.
    pub fn table(&self) -> String {
        let mut s = format!(
            "train {} ({}, {}): {} envs: {:.0} env-steps/s, {:.1} updates/s of {} agents \
             ({} iterations in {:.2} s); learner on {}: {:.2} updates/s, {:.0} agents/s\n",
            self.backend,
            self.adapter,
            self.algo,
            self.envs,
            self.env_steps_per_s,
            self.updates_per_s,
            self.agents_per_update,
            self.iterations,
            self.seconds,
            self.update_device,
            self.learner_updates_per_s,
            self.learner_agents_per_s
        );
        s.push_str(&format!(
            "{:<18} {:>10} {:>12} {:>7}\n",
            "phase", "seconds", "ms / iter", "share"
        ));
        for p in &self.phases {
            s.push_str(&format!(
                "{:<18} {:>10.3} {:>12.1} {:>6.1}%\n",
                p.phase,
                p.seconds,
                p.ms_per_iteration,
                100.0 * p.share
            ));
        }
        s.pop();
        s
    }
}

/// Agents in one gradient update: a replay batch (`batch_slots * N`) off-policy, a PPO minibatch
/// (`envs * rollout_slots / ppo_minibatches * N`), TRPO's whole rollout.
fn agents_per_update(cfg: &Config, envs: usize, algo: crate::train::Algo) -> usize {
    let (t, n) = (&cfg.train, cfg.env.num_uavs as usize);
    algo.imp().agents_per_update(t, envs, n)
}

/// Times `iterations` trainer iterations (no pre-training, updates from the first iteration) in a
/// scratch directory that is removed afterwards, with rollouts on `backend`.
pub fn bench_train(
    cfg: &Config,
    envs: usize,
    iterations: u32,
    algo: crate::train::Algo,
    backend: &crate::train::TrainBackend,
) -> Result<TrainBench, crate::train::TrainError> {
    let mut cfg = cfg.clone();
    cfg.train.warmup_slots = 0;
    cfg.train.actor_delay_iters = 0;
    cfg.train.eval_every = Some(u32::MAX);
    cfg.train.checkpoint_every = Some(u32::MAX / 2);
    cfg.train.eval_episodes = 1;
    let dir = std::env::temp_dir().join(format!("acp-bench-train-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let opts = crate::train::TrainOptions {
        cfg: cfg.clone(),
        envs,
        algo,
        arch: crate::nn::Arch::Transformer,
        pretrain: false,
        iterations,
        seed: 0,
        out: dir.clone(),
        resume: false,
        progress: false,
        backend: backend.clone(),
        init: None,
    };
    crate::train::profile::reset();
    let t0 = std::time::Instant::now();
    let r = crate::train::train(&opts);
    let spent = crate::train::profile::snapshot();
    // The phases are shares of the whole call (the final checkpoint and log writes are after
    // the loop's clock stops).
    let wall = t0.elapsed().as_secs_f64().max(1e-9);
    let _ = std::fs::remove_dir_all(&dir);
    let s = r?;
    let secs = s.loop_seconds.max(1e-9);
    let ups = s.loop_updates.max(1) as f64;
    let lups = s.loop_updates as f64 / s.update_seconds.max(1e-9);
    let it = f64::from(iterations.max(1));
    let phase = |name, seconds: f64| PhaseTime {
        phase: name,
        seconds,
        ms_per_iteration: 1e3 * seconds / it,
        share: seconds / wall,
    };
    let mut phases: Vec<PhaseTime> = crate::train::profile::Phase::ALL
        .iter()
        .zip(spent)
        .map(|(p, t)| phase(p.name(), t))
        .collect();
    phases.push(phase("other", (wall - spent.iter().sum::<f64>()).max(0.0)));
    let adapter = match backend {
        crate::train::TrainBackend::Cpu => {
            format!("{} CPU threads (rayon)", rayon::current_num_threads())
        }
        crate::train::TrainBackend::Gpu(c) | crate::train::TrainBackend::Auto(c) => {
            c.adapter_label()
        }
    };
    Ok(TrainBench {
        bench: "train",
        backend: backend.name().into(),
        adapter,
        algo: algo.name().into(),
        envs,
        uavs: cfg.env.num_uavs as usize,
        pois: cfg.env.num_pois as usize,
        iterations,
        seconds: secs,
        env_steps_per_s: s.loop_env_steps as f64 / secs,
        updates_per_s: s.loop_updates as f64 / secs,
        agents_per_update: agents_per_update(&cfg, envs, algo),
        rollout_share: s.rollout_seconds / secs,
        rollout_device: match backend {
            crate::train::TrainBackend::Cpu => "cpu",
            crate::train::TrainBackend::Gpu(_) => "gpu",
            // `auto` picks per run (the device where the batch fits); bench train passes `gpu`.
            crate::train::TrainBackend::Auto(_) => "auto",
        },
        rollout_env_steps_per_s: s.loop_env_steps as f64 / s.rollout_seconds.max(1e-9),
        update_device: s.update_device,
        learner_updates_per_s: lups,
        learner_agents_per_s: lups * agents_per_update(&cfg, envs, algo) as f64,
        update_readbacks_per_update: s.update_transfers.map(|t| t.readbacks as f64 / ups),
        update_uploads_per_update: s.update_transfers.map(|t| t.uploads as f64 / ups),
        update_upload_bytes_per_update: s.update_transfers.map(|t| t.upload_bytes as f64 / ups),
        phases,
    })
}
