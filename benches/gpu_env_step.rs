//! Criterion benchmarks of the GPU env path: one slot (device random policy + four stages +
//! observations) at 512 envs, and each kernel alone at 4096 envs, paper sizes (6 UAVs x 100
//! PoIs). Throughput in env-steps. Without an adapter it prints why and measures nothing.

use acp_gpu::config::Config;
use acp_gpu::gpu::{AdapterPref, GpuContext, GpuEnv, Stage};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

fn env(ctx: &GpuContext, envs: usize) -> GpuEnv {
    let cfg = Config::default();
    let mut g = GpuEnv::new(ctx, &cfg, envs).expect("paper sizes fit every adapter");
    g.reset(&(0..envs as u64).collect::<Vec<_>>())
        .expect("reset");
    g.observe().expect("observations fit at these sizes");
    // Spread the UAVs from the corner so link work is typical.
    g.step_random(32).expect("warm-up");
    g.wait().expect("device");
    g
}

fn gpu_env_step(c: &mut Criterion) {
    let ctx = match GpuContext::new(AdapterPref::AllowSoftware) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("gpu_env_step: skipped, no GPU adapter ({e})");
            return;
        }
    };
    let mut slot = vec![Stage::RandomActions];
    slot.extend_from_slice(&Stage::SLOT);
    slot.push(Stage::Observe);
    let envs = 512;
    let mut g = env(&ctx, envs);
    let mut grp = c.benchmark_group("env_step");
    grp.throughput(Throughput::Elements(envs as u64));
    grp.bench_function("gpu_slot_observe_512x6x100", |b| {
        b.iter(|| {
            g.run_stages(&slot).expect("slot");
            g.wait().expect("device");
        })
    });
    grp.finish();
    let envs = 4096;
    let mut g = env(&ctx, envs);
    let mut grp = c.benchmark_group("gpu_stage_4096x6x100");
    grp.throughput(Throughput::Elements(envs as u64));
    for (name, s) in [
        ("gpu_random_actions", Stage::RandomActions),
        ("gpu_move_uavs", Stage::MoveUavs),
        ("gpu_poi_links", Stage::PoiLinks),
        ("gpu_uav_energy", Stage::UavEnergy),
        ("gpu_coverage_reward", Stage::CoverageReward),
        ("gpu_observe_env", Stage::Observe),
    ] {
        grp.bench_function(name, |b| {
            b.iter(|| {
                g.run_stages(&[s]).expect("stage");
                g.wait().expect("device");
            })
        });
    }
    grp.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = gpu_env_step
}
criterion_main!(benches);
