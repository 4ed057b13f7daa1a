//! `shaders/observe_env.wgsl` against its CPU twin `env::observe_env` (via `EnvBatch::observe`)
//! on seeded random states: features within 2.5 ULP (WGSL division), masks exactly; once with
//! one tile per batch, once with the binding limit lowered so batches of more than 64 envs are
//! observed in tiles of 64 (the path a batch whose observations exceed the adapter's binding
//! limit takes). The masks are bit-packed on the device: K = 257 and N = 34, 40 (33, 39
//! neighbours) cross word boundaries.

mod common;
use acp_gpu::env::ObsBatch;
use acp_gpu::gpu::GpuEnv;
use common::*;

#[test]
fn observe_env_matches_cpu() {
    check("observe_env_matches_cpu", false);
}

#[test]
fn observe_env_in_tiles_matches_cpu() {
    check("observe_env_in_tiles_matches_cpu", true);
}

fn check(test: &str, tiled: bool) {
    let Some(ctx) = gpu(test) else {
        return;
    };
    let (mut in_view, mut nbrs, mut tiles_seen) = (0usize, 0usize, 0usize);
    let mut cases = sizes();
    cases.extend([(3, 40, 25), (64, 34, 33)]);
    for (case, &(envs, n, k)) in cases.iter().enumerate() {
        let cpu = random_state(n, k, envs, 50 + case as u64);
        let mut g = GpuEnv::new(&ctx, &cpu.p.cfg, envs).unwrap();
        if tiled {
            // The largest per-env array is poi_feat (K 4 f32), nbr_feat (N (N-1) 5 f32) or
            // poi_mask (N ceil(K / 32) u32 words): a limit of 64 envs' worth of it makes tiles
            // of 64 envs.
            let per_env = (n * k.div_ceil(32) * 4)
                .max(n * n.saturating_sub(1).max(1) * 20)
                .max(k * 16);
            g.set_obs_binding_limit(64 * per_env as u64 + 3).unwrap();
        }
        g.host = cpu.clone();
        g.upload_state();
        g.observe().unwrap();
        let tiles = g.obs_tiles();
        let want = if tiled { envs.div_ceil(64) } else { 1 };
        assert_eq!(tiles.len(), want, "E={envs}: tiles {tiles:?}");
        assert_eq!(tiles.iter().map(|t| t.1).sum::<usize>(), envs);
        tiles_seen += tiles.len();
        let mut go = ObsBatch::new(envs, n, k);
        go.nbr_mask.fill(7.0);
        go.poi_mask.fill(7.0);
        g.download_obs(&mut go).unwrap();
        let mut co = ObsBatch::new(envs, n, k);
        cpu.observe(&mut co);
        let what = |s: &str| format!("{s} (E={envs} N={n} K={k})");
        // Features are one division or one multiply by a reciprocal: 2.5 ULP -> 1e-6 relative.
        assert_close(&what("self_feat"), &go.self_feat, &co.self_feat, 1e-6, 0.0);
        assert_close(&what("nbr_feat"), &go.nbr_feat, &co.nbr_feat, 1e-6, 0.0);
        assert_close(&what("poi_feat"), &go.poi_feat, &co.poi_feat, 1e-6, 0.0);
        // Masks compare one squared distance with r_comm^2: exact.
        assert_eq!(go.nbr_mask, co.nbr_mask, "{}", what("nbr_mask"));
        assert_eq!(go.poi_mask, co.poi_mask, "{}", what("poi_mask"));
        in_view += co.poi_mask.iter().filter(|&&m| m == 1.0).count();
        nbrs += co.nbr_mask.iter().filter(|&&m| m == 1.0).count();
    }
    assert!(
        in_view > 100 && nbrs > 100,
        "{in_view} PoIs and {nbrs} UAVs in view over all cases"
    );
    if tiled {
        // E = 517 in 9 tiles (the last of 5 envs) for each of the 16 (N, K).
        assert!(tiles_seen >= 16 * 9, "{tiles_seen} tiles");
    }
}
