//! `shaders/move_uavs.wgsl` against its CPU twin `env::move_uavs` on seeded random states.

mod common;
use acp_gpu::gpu::{GpuEnv, Part, Stage};
use common::*;

#[test]
fn move_uavs_matches_cpu() {
    let Some(ctx) = gpu("move_uavs_matches_cpu") else {
        return;
    };
    let mut border_ties = 0;
    for (case, &(envs, n, k)) in sizes().iter().enumerate() {
        let mut cpu = random_state(n, k, envs, 10 + case as u64);
        let actions = random_actions(envs * n * 2, case as u64);
        let (x0, y0) = (cpu.x.clone(), cpu.y.clone());
        let mut g = GpuEnv::new(&ctx, &cpu.p.cfg, envs).unwrap();
        g.host = cpu.clone();
        g.upload_state();
        g.upload_actions(&actions).unwrap();
        g.run_stage(Stage::MoveUavs).unwrap();
        g.download(&[Part::Uavs]).unwrap();
        for e in 0..envs {
            let a = &actions[e * n * 2..(e + 1) * n * 2];
            with_view(&mut cpu, e, |p, v| acp_gpu::env::move_uavs(p, v, a));
        }
        let h = &g.host;
        let what = |s: &str| format!("{s} (E={envs} N={n} K={k})");
        // v and omega are one multiply-add of a clamped action: 1 ULP allowed for a fused
        // multiply-add on the device.
        assert_close(&what("v"), &h.v, &cpu.v, 2e-7, 0.0);
        assert_close(&what("omega"), &h.omega, &cpu.omega, 2e-7, 0.0);
        // Positions: x + v dt cos(w) with a <= 125 m step; WGSL cos/sin are allowed ~1e-6
        // absolute error on [-pi, pi], so 1e-3 m on the step plus f32 rounding of 1000 m.
        assert_close(&what("x"), &h.x, &cpu.x, 1e-6, 1e-3);
        assert_close(&what("y"), &h.y, &cpu.y, 1e-6, 1e-3);
        // chi is exact unless the unclamped target lies within 1e-3 m of the border (a tie).
        for u in 0..envs * n {
            if h.chi[u] != cpu.chi[u] {
                let (v, w) = (cpu.v[u], cpu.omega[u]);
                let nx = x0[u] + v * cpu.p.dt_fly * w.cos();
                let ny = y0[u] + v * cpu.p.dt_fly * w.sin();
                let near = [nx, ny]
                    .iter()
                    .any(|&c| c.abs() < 1e-3 || (c - cpu.p.side).abs() < 1e-3);
                assert!(
                    near,
                    "{}: chi differs at {u} away from the border",
                    what("chi")
                );
                border_ties += 1;
            }
        }
        // Grounded UAVs do not move: their positions come back bit-identical.
        let grounded = (0..envs * n).filter(|&u| h.energy[u] <= 0.0).count();
        for u in (0..envs * n).filter(|&u| h.energy[u] <= 0.0) {
            assert_eq!(
                (h.x[u], h.y[u], h.v[u]),
                (x0[u], y0[u], 0.0),
                "grounded UAV {u} moved"
            );
        }
        if envs * n >= 64 {
            assert!(grounded > 0, "the random state must contain grounded UAVs");
        }
    }
    eprintln!("move_uavs: {border_ties} chi ties at the border");
    assert!(border_ties <= 2, "{border_ties} chi ties");
}
