//! Criterion benchmark of the full CPU env step (move, links, energy, reward, observations) at
//! the paper's sizes: 512 envs x 6 UAVs x 100 PoIs. Throughput is counted in env-steps; links/s is
//! `env-steps/s * N * K` (`acp-gpu bench env --json` prints both).

use acp_gpu::config::Config;
use acp_gpu::env::{EnvBatch, ObsBatch};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rand::{Rng, SeedableRng};

fn cpu_env_step(c: &mut Criterion) {
    let cfg = Config::default();
    let envs = 512;
    let mut env = EnvBatch::new(&cfg, envs);
    let seeds: Vec<u64> = (0..envs as u64).collect();
    env.reset(&seeds);
    let (n, k) = (env.n(), env.k());
    let mut obs = ObsBatch::new(envs, n, k);
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let acts: Vec<f32> = (0..envs * n * 2)
        .map(|_| rng.random_range(-1.0..=1.0))
        .collect();
    let mut g = c.benchmark_group("env_step");
    g.throughput(Throughput::Elements(envs as u64));
    g.bench_function("cpu_step_observe_512x6x100", |b| {
        b.iter(|| {
            if env.t == cfg.env.slots {
                env.reset(&seeds);
            }
            env.step(&acts);
            env.observe(&mut obs);
        })
    });
    g.finish();
}

criterion_group!(benches, cpu_env_step);
criterion_main!(benches);
