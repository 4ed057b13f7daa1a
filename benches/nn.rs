//! Criterion benchmarks of the CPU networks at the paper sizes (DESIGN.md section 6): 512 envs x
//! 6 UAVs = 3072 agents, 5 neighbours and 100 PoIs, every entity valid. Throughput in agents.

use acp_gpu::nn::bench::bench_obs;
use acp_gpu::nn::{Arch, Net, NetConfig, Workspace};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

const ENVS: usize = 512;
const UAVS: usize = 6;
const POIS: usize = 100;

fn nn(c: &mut Criterion) {
    let b = ENVS * UAVS;
    let obs = bench_obs(ENVS, UAVS, POIS, 11);
    let mut rng = StdRng::seed_from_u64(7);
    let mut g = c.benchmark_group("nn");
    g.throughput(Throughput::Elements(b as u64));
    g.sample_size(20);
    for arch in [Arch::Transformer, Arch::Mlp] {
        let cfg = NetConfig::paper(arch, UAVS, POIS);
        let actor = Net::actor(&cfg).expect("actor");
        let critic = Net::critic(&cfg).expect("critic");
        let pa: Vec<f32> = actor.init_params(&mut rng);
        let pc: Vec<f32> = critic.init_params(&mut rng);
        let act: Vec<f32> = (0..b * 2).map(|_| rng.random_range(-1.0..1.0)).collect();
        let ones = vec![1.0f32; b * 2];
        let mut ga = vec![0.0; actor.num_params()];
        let mut gc = vec![0.0; critic.num_params()];
        let mut da = vec![0.0; b * 2];
        let mut wa = Workspace::new();
        let mut wc = Workspace::new();
        let a = arch.name();
        g.bench_function(format!("cpu_actor_fwd_{a}"), |bn| {
            bn.iter(|| {
                actor.forward(&pa, obs.view(), None, &mut wa).expect("fwd");
            })
        });
        g.bench_function(format!("cpu_actor_fwd_bwd_{a}"), |bn| {
            bn.iter(|| {
                actor.forward(&pa, obs.view(), None, &mut wa).expect("fwd");
                actor
                    .backward(&pa, obs.view(), None, &mut wa, &ones, &mut ga, None)
                    .expect("bwd");
            })
        });
        g.bench_function(format!("cpu_critic_fwd_bwd_{a}"), |bn| {
            bn.iter(|| {
                critic
                    .forward(&pc, obs.view(), Some(&act), &mut wc)
                    .expect("fwd");
                critic
                    .backward(
                        &pc,
                        obs.view(),
                        Some(&act),
                        &mut wc,
                        &ones[..b],
                        &mut gc,
                        Some(&mut da),
                    )
                    .expect("bwd");
            })
        });
    }
    g.finish();
}

criterion_group!(benches, nn);
criterion_main!(benches);
