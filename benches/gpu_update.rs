//! Criterion benchmarks of one DDPG update on the device (ci-small, 64 envs: batches of 128
//! slots x 3 UAVs = 384 agents, sampled from a replay of one rollout): pass by pass
//! (`GpuPasses`, 8 readbacks), fused with the critic's Adam on the host (2 readbacks) and fused
//! with it on the device (1 readback), the CPU update for scale, and the host's minibatch
//! sampling alone: with its observations built (the CPU and per-pass variants, and
//! `fused_host_obs`), or with only the sampled slots' compact states gathered, which the fused
//! variants observe on the device (`Batch::device_obs`). Throughput in updates.
//! Without an adapter it prints why and measures nothing.

use acp_gpu::config::Config;
use acp_gpu::env::Params;
use acp_gpu::gpu::{AdapterPref, GpuContext};
use acp_gpu::nn::Arch;
use acp_gpu::train::agent::Learner;
use acp_gpu::train::algo::{self, UpdateCtx};
use acp_gpu::train::batch::Batch;
use acp_gpu::train::replay::Replay;
use acp_gpu::train::rng::SplitMix64;
use acp_gpu::train::{Algo, Rollouts, TrainBackend};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use std::path::Path;
use std::time::Duration;

/// A DDPG learner after one CPU rollout of `envs` envs and the replay it filled.
fn setup(envs: usize) -> (Config, Learner, Replay) {
    let mut cfg = Config::load(Some(Path::new("configs/ci-small.toml")), &[]).expect("ci-small");
    cfg.train.warmup_slots = 0;
    cfg.train.actor_delay_iters = 0;
    cfg.train.updates_per_iter = 1;
    let (n, k) = (cfg.env.num_uavs as usize, cfg.env.num_pois as usize);
    let mut rng = SplitMix64::new(11);
    let mut l =
        Learner::new(Algo::Ddpg, Arch::Transformer, n, k, &cfg.train, &mut rng).expect("learner");
    let mut roll = Rollouts::new(&TrainBackend::Cpu, &cfg, envs, &l).expect("rollouts");
    roll.reset(&(0..envs as u64).collect::<Vec<_>>())
        .expect("reset");
    let (re, bytes) = Algo::Ddpg.replay_layout(envs, &cfg.train, n, k);
    let mut replay = Replay::with_bytes(n, k, bytes, re).expect("replay");
    roll.play(&mut l, &mut rng, &mut replay, false, cfg.train.noise_std)
        .expect("rollout");
    (cfg, l, replay)
}

fn gpu_update(c: &mut Criterion) {
    let ctx = match GpuContext::new(AdapterPref::AllowSoftware) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("gpu_update: skipped, no GPU adapter ({e})");
            return;
        }
    };
    let envs = 64;
    let (cfg, l0, replay) = setup(envs);
    let p = Params::new(&cfg);
    let uc = UpdateCtx::single(&p, &cfg.train, envs);
    let mut grp = c.benchmark_group("ddpg_update_ci_small_64");
    grp.throughput(Throughput::Elements(1));
    grp.sample_size(10);
    grp.measurement_time(Duration::from_secs(8));
    // The host's share of every variant: sampling the minibatch and building its observations
    // (s and s') from the compact replay slots.
    let (mut rng, mut batch) = (SplitMix64::new(3), Batch::default());
    let n_step = (cfg.train.n_step as usize, envs, cfg.train.gamma);
    let slots = cfg.train.batch_slots as usize;
    grp.bench_function("cpu_ddpg_batch_sample", |b| {
        b.iter(|| batch.sample_n(&replay, &p, slots, n_step, &mut rng))
    });
    batch.device_obs = true;
    grp.bench_function("cpu_ddpg_batch_sample_states", |b| {
        b.iter(|| batch.sample_n(&replay, &p, slots, n_step, &mut rng))
    });
    for name in [
        "cpu_ddpg_update",
        "gpu_ddpg_update_per_pass",
        "gpu_ddpg_update_fused_host_adam",
        "gpu_ddpg_update_fused_device_adam",
        "gpu_ddpg_update_fused_host_obs",
    ] {
        let mut l = l0.clone();
        if name != "cpu_ddpg_update" {
            l.use_device(&ctx).expect("device passes");
            match name {
                "gpu_ddpg_update_per_pass" => l.fused = None,
                "gpu_ddpg_update_fused_host_adam" => {
                    if let Some(f) = &l.fused {
                        f.lock().device_adam = false;
                    }
                }
                "gpu_ddpg_update_fused_host_obs" => {
                    if let Some(f) = &l.fused {
                        f.lock().device_obs = false;
                    }
                }
                _ => {}
            }
        }
        let mut rng = SplitMix64::new(3);
        let mut batch = Batch::default();
        grp.bench_function(name, |b| {
            b.iter(|| {
                algo::update(Algo::Ddpg, &mut l, &replay, &mut batch, &mut rng, &uc)
                    .expect("update")
            })
        });
        // A variant the filter left out ran no update.
        if let Some(t) = l.transfers().filter(|_| l.updates > 0) {
            eprintln!(
                "{name}: {:.2} readbacks, {:.0} bytes uploaded per update",
                t.readbacks as f64 / l.updates as f64,
                t.upload_bytes as f64 / l.updates as f64
            );
        }
    }
    grp.finish();
}

criterion_group!(benches, gpu_update);
criterion_main!(benches);
