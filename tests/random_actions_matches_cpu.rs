//! `shaders/random_actions.wgsl` against its CPU twin `gpu::random_actions::random_action`:
//! bit-exact (integer hash), for several seeds and slot clocks.

mod common;
use acp_gpu::gpu::random_actions::random_action;
use acp_gpu::gpu::{GpuEnv, Part, Stage};
use common::*;

#[test]
fn random_actions_match_cpu_bit_for_bit() {
    let Some(ctx) = gpu("random_actions_match_cpu_bit_for_bit") else {
        return;
    };
    for &(envs, n, k) in &[(3usize, 2usize, 1usize), (517, 13, 1)] {
        let cfg = config(n, k);
        let mut g = GpuEnv::new(&ctx, &cfg, envs).unwrap();
        g.reset(&vec![0; envs]).unwrap();
        for seed in [0u64, 0x1234_5678_9abc_def0] {
            g.set_action_seed(seed);
            // Two slots: the clock must change the draw.
            let mut prev: Option<Vec<f32>> = None;
            for _ in 0..2 {
                let t = g.t();
                g.run_stage(Stage::RandomActions).unwrap();
                g.download(&[Part::Uavs]).unwrap();
                let mut got = vec![0f32; envs * n * 2];
                read_actions(&mut g, &mut got);
                let want: Vec<f32> = (0..got.len() as u32)
                    .map(|i| random_action(seed, t, i))
                    .collect();
                assert_eq!(got, want, "E={envs} N={n} seed={seed} t={t}");
                assert!(got.iter().all(|a| (-1.0..1.0).contains(a)));
                if let Some(p) = &prev {
                    assert_ne!(p, &got, "a new slot must draw new actions");
                }
                prev = Some(got);
                // Advance the clock with one full slot.
                g.run_stage(Stage::MoveUavs).unwrap();
                g.run_stage(Stage::PoiLinks).unwrap();
                g.run_stage(Stage::UavEnergy).unwrap();
                g.run_stage(Stage::CoverageReward).unwrap();
            }
        }
    }
}

fn read_actions(g: &mut GpuEnv, out: &mut [f32]) {
    g.download_actions(out).unwrap();
}
