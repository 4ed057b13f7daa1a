//! `shaders/rollout_actions.wgsl` against its CPU twin `train::agent::rollout_actions`
//! (`mean + noise`, clamped or not): bit-exact (one correctly rounded f32 addition and a clamp),
//! at sizes that are not multiples of the workgroup, with means and noise beyond +-1.

mod common;
use acp_gpu::gpu::buffers::{read_into, storage, upload, Transfers};
use acp_gpu::gpu::rollout_actions::RolloutActions;
use acp_gpu::train::agent::rollout_actions;
use rand::{Rng, SeedableRng};

#[test]
fn rollout_actions_match_cpu_bit_for_bit() {
    let Some(ctx) = common::gpu("rollout_actions_match_cpu_bit_for_bit") else {
        return;
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    for count in [1usize, 6, 63, 65, 517 * 13 * 2] {
        for clamp in [false, true] {
            let mean: Vec<f32> = (0..count).map(|_| rng.random_range(-1.0..1.0)).collect();
            let noise: Vec<f32> = (0..count).map(|_| rng.random_range(-1.5..1.5)).collect();
            let mut t = Transfers::default();
            let (mb, ab) = (
                storage(&ctx, "mean", count as u64 * 4),
                storage(&ctx, "actions", count as u64 * 4),
            );
            upload(&ctx, &mb, 0, &mean, &mut t);
            upload(&ctx, &ab, 0, &noise, &mut t);
            let k = RolloutActions::new(&ctx, &mb, &ab, count, clamp, &mut t).unwrap();
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                k.record(&ctx, &mut pass).unwrap();
            }
            ctx.queue.submit([enc.finish()]);
            let mut got = vec![0f32; count];
            read_into(&ctx, &ab, 0, &mut got).unwrap();
            let mut want = noise.clone();
            rollout_actions(&mean, &mut want, clamp);
            assert_eq!(got, want, "count {count} clamp {clamp}");
            if clamp {
                assert!(got.iter().all(|a| (-1.0..=1.0).contains(a)));
            } else if count > 60 {
                assert!(got.iter().any(|a| a.abs() > 1.0), "inputs reach beyond +-1");
            }
        }
    }
    // A buffer smaller than the count is an error, not a panic.
    let mut t = Transfers::default();
    let small = storage(&ctx, "small", 8);
    assert!(RolloutActions::new(&ctx, &small, &small, 3, true, &mut t).is_err());
}
