//! `shaders/coverage_reward.wgsl` against its CPU twin `env::coverage_reward` on seeded random
//! states (after the CPU `poi_links` and `uav_energy`, so rewards see depletions and penalties).

mod common;
use acp_gpu::gpu::{GpuEnv, Part, Stage};
use common::*;

#[test]
fn coverage_reward_matches_cpu() {
    let Some(ctx) = gpu("coverage_reward_matches_cpu") else {
        return;
    };
    let (mut positive, mut penalised) = (0usize, 0usize);
    for (case, &(envs, n, k)) in sizes().iter().enumerate() {
        let mut cpu = random_state(n, k, envs, 40 + case as u64);
        for e in 0..envs {
            with_view(&mut cpu, e, acp_gpu::env::uav_energy);
        }
        let mut g = GpuEnv::new(&ctx, &cpu.p.cfg, envs).unwrap();
        g.host = cpu.clone();
        g.host.reward.fill(-99.0);
        g.host.fairness_t.fill(-1.0);
        g.upload_state();
        g.run_stage(Stage::CoverageReward).unwrap();
        g.download(&[Part::Uavs, Part::Pois, Part::Episode])
            .unwrap();
        let t = cpu.t;
        for e in 0..envs {
            with_view(&mut cpu, e, |p, v| {
                acp_gpu::env::coverage_reward(p, v, t + 1)
            });
        }
        let h = &g.host;
        let what = |s: &str| format!("{s} (E={envs} N={n} K={k})");
        assert_eq!(h.t, t + 1, "the slot clock advances once");
        // Integer counters: exact.
        assert_exact(&what("cov_count"), &h.cov_count, &cpu.cov_count);
        assert_exact(
            &what("ep_out_of_area"),
            &h.ep_out_of_area,
            &cpu.ep_out_of_area,
        );
        assert_exact(&what("ep_lost"), &h.ep_lost, &cpu.ep_lost);
        assert_exact(&what("ep_depleted"), &h.ep_depleted, &cpu.ep_depleted);
        // Fairness from exact integer sums, one division: 2.5 ULP.
        assert_close(
            &what("fairness_t"),
            &h.fairness_t,
            &cpu.fairness_t,
            1e-6,
            0.0,
        );
        // Rewards f * share / K - p * pen: a few ULP of the coverage term; the penalty is exact.
        assert_close(&what("reward"), &h.reward, &cpu.reward, 1e-6, 1e-9);
        // Returns: random start values plus a sum of N rewards, same order.
        assert_close(&what("ep_return"), &h.ep_return, &cpu.ep_return, 1e-6, 1e-6);
        positive += cpu.reward.iter().filter(|&&r| r > 0.0).count();
        penalised += cpu.reward.iter().filter(|&&r| r < 0.0).count();
    }
    eprintln!("coverage_reward: {positive} positive and {penalised} negative rewards");
    assert!(
        positive > 100 && penalised > 10,
        "the random states must exercise both reward terms"
    );
}
