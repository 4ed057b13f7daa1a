//! `shaders/observe_env.wgsl` against its CPU twin `env::observe_env` (via `EnvBatch::observe`)
//! on seeded random states: features within 2.5 ULP (WGSL division), masks exactly.

mod common;
use acp_gpu::env::ObsBatch;
use acp_gpu::gpu::GpuEnv;
use common::*;

#[test]
fn observe_env_matches_cpu() {
    let Some(ctx) = gpu("observe_env_matches_cpu") else {
        return;
    };
    let (mut in_view, mut nbrs) = (0usize, 0usize);
    for (case, &(envs, n, k)) in sizes().iter().enumerate() {
        let cpu = random_state(n, k, envs, 50 + case as u64);
        let mut g = GpuEnv::new(&ctx, &cpu.p.cfg, envs).unwrap();
        g.host = cpu.clone();
        g.upload_state();
        g.observe().unwrap();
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
}
