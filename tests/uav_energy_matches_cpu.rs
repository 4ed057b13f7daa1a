//! `shaders/uav_energy.wgsl` against its CPU twin `env::uav_energy` on seeded random states
//! (with `active` / `n_tk` from the CPU `poi_links`, zero and nearly-empty batteries,
//! overlapping UAVs).

mod common;
use acp_gpu::gpu::{GpuEnv, Part, Stage};
use common::*;

#[test]
fn uav_energy_matches_cpu() {
    let Some(ctx) = gpu("uav_energy_matches_cpu") else {
        return;
    };
    let (mut depleted, mut lost, mut loaded) = (0u32, 0u32, 0u32);
    for (case, &(envs, n, k)) in sizes().iter().enumerate() {
        let mut cpu = random_state(n, k, envs, 30 + case as u64);
        let mut g = GpuEnv::new(&ctx, &cpu.p.cfg, envs).unwrap();
        g.host = cpu.clone();
        // Poison the outputs so a kernel that writes nothing cannot pass.
        g.host.load.fill(7);
        g.host.nbrs.fill(7);
        g.host.lost.fill(7);
        g.host.depleted.fill(7);
        g.host.share.fill(-1.0);
        g.upload_state();
        g.run_stage(Stage::UavEnergy).unwrap();
        g.download(&[Part::Uavs]).unwrap();
        for e in 0..envs {
            with_view(&mut cpu, e, acp_gpu::env::uav_energy);
        }
        let h = &g.host;
        let what = |s: &str| format!("{s} (E={envs} N={n} K={k})");
        // Counts are integer loops over the same inputs: exact.
        assert_exact(&what("load"), &h.load, &cpu.load);
        assert_exact(&what("nbrs"), &h.nbrs, &cpu.nbrs);
        assert_exact(&what("lost"), &h.lost, &cpu.lost);
        // share = sum of 1/n_tk in the same order; WGSL division is allowed 2.5 ULP.
        assert_close(&what("share"), &h.share, &cpu.share, 1e-6, 0.0);
        // Energy: E - bill in f32 around 3.6e6 J (1 ULP = 0.25 J); the bill's sqrt and
        // divisions add a few ULP of ~5e3 J. 1e-6 relative plus 0.5 J.
        assert_close(&what("energy"), &h.energy, &cpu.energy, 1e-6, 0.5);
        assert_close(
            &what("energy_used"),
            &h.energy_used,
            &cpu.energy_used,
            1e-6,
            0.5,
        );
        // depleted: exact (the random batteries are either empty, nearly empty or far from a bill).
        assert_exact(&what("depleted"), &h.depleted, &cpu.depleted);
        depleted += cpu.depleted.iter().sum::<u32>();
        lost += cpu.lost.iter().sum::<u32>();
        loaded += cpu.load.iter().filter(|&&l| l > 0).count() as u32;
    }
    eprintln!("uav_energy: {depleted} depleted, {lost} lost, {loaded} UAVs with a load");
    assert!(
        depleted > 10 && lost > 10 && loaded > 100,
        "the random states must exercise every branch"
    );
}
