//! Whole episodes: `acs-first` on the paper config gives the same ACS and fairness on the GPU
//! and CPU backends, and the GPU path transfers only what it says it does.

mod common;
use acp_gpu::config::Config;
use acp_gpu::eval::run_episodes_gpu;
use acp_gpu::policy;
use common::*;

/// ACS and fairness may differ by this much per episode. The kernels agree with the CPU to a
/// few ULP (see the per-kernel tests), but a greedy policy turns a 1e-6 m position difference
/// into a different choice only when two PoIs are equidistant; over 256 slots that happens
/// rarely and moves ACS by at most a few coverage-slots in 25 600.
const METRIC_ABS: f32 = 2e-3;

#[test]
fn acs_first_episodes_match_cpu() {
    let Some(ctx) = gpu("acs_first_episodes_match_cpu") else {
        return;
    };
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/paper.toml");
    let cfg = Config::load(Some(std::path::Path::new(path)), &[]).unwrap();
    let episodes = 3;
    let mut pol = policy::baseline("acs-first").unwrap();
    let cpu = acp_gpu::eval::run_episodes(&cfg, pol.as_mut(), episodes, 11, None);
    let mut lines_cpu = Vec::new();
    let mut lines_gpu = Vec::new();
    let mut pol = policy::baseline("acs-first").unwrap();
    let _ = acp_gpu::eval::run_episodes(
        &cfg,
        pol.as_mut(),
        1,
        11,
        Some(&mut |b: &[u8]| lines_cpu.extend_from_slice(b)),
    );
    let mut pol = policy::baseline("acs-first").unwrap();
    let gpu = run_episodes_gpu(&ctx, &cfg, pol.as_mut(), episodes, 11, None).unwrap();
    let mut pol = policy::baseline("acs-first").unwrap();
    run_episodes_gpu(
        &ctx,
        &cfg,
        pol.as_mut(),
        1,
        11,
        Some(&mut |b: &[u8]| lines_gpu.extend_from_slice(b)),
    )
    .unwrap();
    assert_eq!(cpu.len(), gpu.len());
    for (c, g) in cpu.iter().zip(&gpu) {
        eprintln!(
            "seed {}: ACS cpu {:.6} gpu {:.6}, fairness cpu {:.6} gpu {:.6}, return cpu {:.4} gpu {:.4}",
            c.seed, c.acs, g.acs, c.fairness, g.fairness, c.ret, g.ret
        );
        assert_eq!(c.seed, g.seed);
        assert!(
            (c.acs - g.acs).abs() <= METRIC_ABS,
            "ACS seed {}: {} vs {}",
            c.seed,
            c.acs,
            g.acs
        );
        assert!(
            (c.fairness - g.fairness).abs() <= METRIC_ABS,
            "fairness seed {}: {} vs {}",
            c.seed,
            c.fairness,
            g.fairness
        );
        assert!(
            c.acs > 0.05,
            "acs-first must cover something (ACS {})",
            c.acs
        );
        assert_eq!(c.failed, g.failed);
        assert_eq!(c.out_of_area, g.out_of_area);
        for (a, b) in c.energy_used_j.iter().zip(&g.energy_used_j) {
            assert!(close(*a, *b, 1e-3, 1.0), "energy used {a} vs {b}");
        }
    }
    // Same trajectory file shape: one line per slot, same keys.
    let (lc, lg) = (
        String::from_utf8(lines_cpu).unwrap(),
        String::from_utf8(lines_gpu).unwrap(),
    );
    assert_eq!(lc.lines().count(), cfg.env.slots as usize);
    assert_eq!(lc.lines().count(), lg.lines().count());
    let first =
        |s: &str| -> serde_json::Value { serde_json::from_str(s.lines().next().unwrap()).unwrap() };
    let (a, b) = (first(&lc), first(&lg));
    assert_eq!(
        a.as_object().unwrap().keys().collect::<Vec<_>>(),
        b.as_object().unwrap().keys().collect::<Vec<_>>()
    );
    assert_eq!(a["n"], b["n"], "slot 1 coverage counts");
}

#[test]
fn a_device_rollout_transfers_nothing_per_step() {
    let Some(ctx) = gpu("a_device_rollout_transfers_nothing_per_step") else {
        return;
    };
    let cfg = config(6, 100);
    let mut env = acp_gpu::gpu::GpuEnv::new(&ctx, &cfg, 64).unwrap();
    env.reset(&(0..64).collect::<Vec<u64>>()).unwrap();
    let before = env.transfers();
    env.step_random(32).unwrap();
    let after = env.transfers();
    assert_eq!(
        after.submissions - before.submissions,
        1,
        "32 slots, one submission"
    );
    assert_eq!(after.uploads, before.uploads);
    assert_eq!(after.readbacks, before.readbacks);
    let m = env.metrics().unwrap();
    assert_eq!(
        env.transfers().readbacks - after.readbacks,
        1,
        "metrics: one readback"
    );
    assert_eq!(env.t(), 32);
    assert!(
        m.iter().all(|m| m.acs > 0.0),
        "random flights from the corner cover some PoI"
    );
}
