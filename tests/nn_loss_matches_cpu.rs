//! `shaders/nn_loss.wgsl` against its CPU twins `train::ddpg::{td_target, mse_grad, fill}`, at
//! agent counts that are not multiples of the workgroup and several agents per slot, with done
//! flags of both values and one and two target critics.

mod common;
use acp_gpu::gpu::buffers::{read_into, storage, upload, Transfers};
use acp_gpu::gpu::nn_loss::LossOp;
use acp_gpu::gpu::GpuContext;
use acp_gpu::train::ddpg::{fill, mse_grad, td_target};
use rand::{Rng, SeedableRng};

fn buf(ctx: &GpuContext, v: &[f32], t: &mut Transfers) -> wgpu::Buffer {
    let b = storage(ctx, "test", (v.len() * 4) as u64);
    upload(ctx, &b, 0, v, t);
    b
}

fn run(ctx: &GpuContext, op: &LossOp, out: &wgpu::Buffer, n: usize) -> Vec<f32> {
    ctx.submit_pass(|pass| op.record(ctx, pass)).unwrap();
    let mut got = vec![0f32; n];
    read_into(ctx, out, 0, &mut got).unwrap();
    got
}

/// `|a - b| <= 2 ulp`: the kernels are the twins' expressions, but the driver may contract
/// `a + b * c` into a fused multiply-add and WGSL division is not correctly rounded (2.5 ULP);
/// an indexing error (another slot's discount, another agent's q) is O(1).
fn near(got: &[f32], want: &[f32], what: &str) {
    assert_eq!(got.len(), want.len());
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let tol = 2.0 * f32::EPSILON * w.abs().max(g.abs()) + 1e-30;
        assert!((g - w).abs() <= tol, "{what} [{i}]: {g} vs {w}");
    }
}

#[test]
fn loss_kernels_match_their_cpu_twins() {
    let Some(ctx) = common::gpu("loss_kernels_match_their_cpu_twins") else {
        return;
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    for (slots, per_slot) in [(1usize, 1usize), (3, 2), (11, 6), (517, 13)] {
        let agents = slots * per_slot;
        let mut t = Transfers::default();
        let mut v = |lo: f32, hi: f32, n: usize| -> Vec<f32> {
            (0..n).map(|_| rng.random_range(lo..hi)).collect()
        };
        let (ent, q2, q3, r, q) = (
            v(-3.0, 3.0, agents),
            v(-20.0, 20.0, agents),
            v(-20.0, 20.0, agents),
            v(-1.0, 1.0, agents),
            v(-20.0, 20.0, agents),
        );
        let disc = v(0.9, 1.0, slots);
        let done: Vec<f32> = (0..slots).map(|s| (s % 3 == 1) as u32 as f32).collect();
        let (bent, bq2, bq3, br, bd, bdn, bq) = (
            buf(&ctx, &ent, &mut t),
            buf(&ctx, &q2, &mut t),
            buf(&ctx, &q3, &mut t),
            buf(&ctx, &r, &mut t),
            buf(&ctx, &disc, &mut t),
            buf(&ctx, &done, &mut t),
            buf(&ctx, &q, &mut t),
        );
        let y_buf = storage(&ctx, "y", (agents * 4) as u64);
        // DDPG, TD3, SAC (the twins' minimum less the entropy term; the CPU's expression in
        // `train::sac::update`, written out).
        for (twin, sac) in [(false, false), (true, true), (true, false)] {
            let q3b = twin.then_some(&bq3);
            let op = LossOp::td_target(
                &ctx,
                &bq2,
                q3b,
                &br,
                &bd,
                &bdn,
                (&y_buf, sac.then_some(&bent)),
                (agents, per_slot),
                &mut t,
            )
            .unwrap();
            let got = run(&ctx, &op, &y_buf, agents);
            let mut want = Vec::new();
            let q3w = twin.then_some(&q3[..]);
            td_target(&q2, q3w, (&r, &disc, &done), per_slot, &mut want);
            if sac {
                for (i, w) in want.iter_mut().enumerate() {
                    let s = i / per_slot;
                    *w = r[i] + disc[s] * (1.0 - done[s]) * (q2[i].min(q3[i]) - ent[i]);
                }
            }
            near(
                &got,
                &want,
                &format!("td_target {slots}x{per_slot} twin {twin} sac {sac}"),
            );
            // Done slots bootstrap nothing: y = r exactly.
            for i in 0..agents {
                if done[i / per_slot] == 1.0 {
                    assert_eq!(got[i], r[i]);
                }
            }
        }
        // The MSE gradient against the targets just computed (y still holds the twin's).
        let mut y = vec![0f32; agents];
        read_into(&ctx, &y_buf, 0, &mut y).unwrap();
        let g_buf = storage(&ctx, "g", (agents * 4) as u64);
        let op = LossOp::mse_grad(&ctx, &bq, &y_buf, &g_buf, agents, &mut t).unwrap();
        let got = run(&ctx, &op, &g_buf, agents);
        let mut want = Vec::new();
        mse_grad(&q, &y, &mut want);
        near(&got, &want, &format!("mse_grad {agents}"));
        let value = -1.0 / agents as f32;
        let op = LossOp::fill(&ctx, &g_buf, agents, value, &mut t).unwrap();
        let got = run(&ctx, &op, &g_buf, agents);
        let mut want = vec![0f32; agents];
        fill(&mut want, value);
        assert_eq!(got, want, "fill {agents}");
    }
}

#[test]
fn a_loss_kernel_refuses_an_output_too_small_for_its_agents() {
    let Some(ctx) = common::gpu("a_loss_kernel_refuses_an_output_too_small_for_its_agents") else {
        return;
    };
    let mut t = Transfers::default();
    let small = storage(&ctx, "g", 8);
    assert!(LossOp::fill(&ctx, &small, 3, 1.0, &mut t).is_err());
    assert!(LossOp::fill(&ctx, &small, 0, 1.0, &mut t).is_err());
    assert!(LossOp::fill(&ctx, &small, 2, 1.0, &mut t).is_ok());
}
