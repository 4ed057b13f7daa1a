//! Sizes beyond one dispatch or one binding: 65 536 envs run (2D-folded dispatches) and match
//! the CPU, observations included (tiled under the binding limit); K = 10 000 PoIs at 65 536 envs fails up front naming the limit and the largest batch
//! that fits; nothing panics inside wgpu.

mod common;
use acp_gpu::env::EnvBatch;
use acp_gpu::gpu::{GpuEnv, GpuError, Stage};
use common::*;

#[test]
fn sixty_five_thousand_envs_step_like_the_cpu() {
    let Some(ctx) = gpu("sixty_five_thousand_envs_step_like_the_cpu") else {
        return;
    };
    let envs = 65_536;
    let cfg = acp_gpu::config::Config::default();
    let mut g = GpuEnv::new(&ctx, &cfg, envs).unwrap();
    let seeds: Vec<u64> = (0..envs as u64).collect();
    g.reset(&seeds).unwrap();
    // More PoI threads than one dispatch dimension holds on lavapipe (65 535 x 64).
    assert!(envs as u64 * 100 > ctx.limits.max_compute_workgroups_per_dimension as u64 * 64);
    let mut cpu = EnvBatch::new(&cfg, envs);
    cpu.reset(&seeds);
    let mut actions = vec![0f32; envs * 6 * 2];
    for _ in 0..3 {
        g.run_stages(&[Stage::RandomActions]).unwrap();
        g.download_actions(&mut actions).unwrap();
        g.run_stages(&Stage::SLOT).unwrap();
        cpu.step(&actions);
    }
    let m = g.metrics().unwrap();
    // The tail of the batch (last workgroups of the folded grid) did its work too.
    for e in [0, 1, envs / 2, envs - 2, envs - 1] {
        let c = cpu.metrics(e);
        assert!(
            (m[e].acs - c.acs).abs() <= 1e-6,
            "env {e}: ACS {} vs {}",
            m[e].acs,
            c.acs
        );
        assert_eq!(m[e].out_of_area, c.out_of_area, "env {e}");
    }
    let cov_g: u64 = g.host.cov_count.iter().map(|&c| c as u64).sum();
    let cov_c: u64 = cpu.cov_count.iter().map(|&c| c as u64).sum();
    assert!(cov_c > 0);
    // Coverage counts are exact except at delay ties (none expected at this packet size).
    assert_eq!(cov_g, cov_c, "total coverage over 65 536 envs");
    // Observations of 65 536 envs: the largest array is poi_feat (105 MB; the masks are
    // bit-packed, 6.3 MB for poi_mask, 157 MB when it was one f32 per PoI). An adapter whose
    // binding limit is smaller observes in tiles, each bound as a window that fits
    // (`observe_env_matches_cpu` forces tiles at a small limit); either way they match the CPU.
    g.observe().unwrap();
    let tiles = g.obs_tiles();
    let largest = 65_536 * 100 * 4 * 4;
    assert_eq!(
        tiles.len() > 1,
        ctx.limits.max_storage_buffer_binding_size < largest,
        "{tiles:?}"
    );
    let mut go = acp_gpu::env::ObsBatch::new(envs, 6, 100);
    go.poi_mask.fill(7.0);
    go.nbr_mask.fill(7.0);
    g.download_obs(&mut go).unwrap();
    let mut co = acp_gpu::env::ObsBatch::new(envs, 6, 100);
    g.host.observe(&mut co);
    // Masks compare one squared distance with r_comm^2 (exact); features 2.5 ULP.
    assert_eq!(go.poi_mask, co.poi_mask, "poi_mask over 65 536 envs");
    assert_eq!(go.nbr_mask, co.nbr_mask, "nbr_mask over 65 536 envs");
    for (name, a, b) in [
        ("self_feat", &go.self_feat, &co.self_feat),
        ("nbr_feat", &go.nbr_feat, &co.nbr_feat),
        ("poi_feat", &go.poi_feat, &co.poi_feat),
    ] {
        for (i, (x, y)) in a.iter().zip(b.iter()).enumerate() {
            assert!(close(*x, *y, 1e-6, 0.0), "{name}[{i}]: gpu {x} cpu {y}");
        }
    }
}

#[test]
fn ten_thousand_pois_at_65536_envs_fail_up_front_with_the_largest_size_that_fits() {
    let Some(ctx) = gpu("ten_thousand_pois_fail_up_front") else {
        return;
    };
    let mut cfg = config(6, 10_000);
    cfg.env.num_pois = 10_000;
    let err = match GpuEnv::new(&ctx, &cfg, 65_536) {
        Err(e) => e,
        Ok(_) => {
            // A device with > 5 GiB bindings could hold it; nothing to check then.
            eprintln!("device holds 65 536 x 10 000; skipping the limit check");
            return;
        }
    };
    let msg = err.to_string();
    eprintln!("{msg}");
    let GpuError::Limit {
        limit, max, fits, ..
    } = err
    else {
        panic!("expected a limit error, got {msg}");
    };
    assert!(limit.starts_with("max_"), "{limit}");
    // "at most N envs": N PoI planes of 2 x 10 000 f32 per env fit, N + 1 do not.
    let n: u64 = fits
        .split_whitespace()
        .find_map(|w| w.parse().ok())
        .unwrap_or_else(|| panic!("no number in `{fits}`"));
    let per_env = 2 * 10_000 * 4;
    assert!(
        n * per_env <= max && (n + 1) * per_env > max,
        "{n} envs for a {max}-byte limit"
    );
    // A small batch of the same config passes the checks and builds.
    let ok = GpuEnv::new(&ctx, &cfg, 8);
    assert!(ok.is_ok(), "{:?}", ok.err());
}
