//! `shaders/nn_loss.wgsl` against its CPU twins `train::algo::common::offpolicy::{td_target, mse_grad, fill,
//! td3bc_scale, bc_grad}`, at agent counts that are not multiples of the workgroup and several
//! agents per slot, with done flags of both values and one and two target critics, TD3+BC's
//! scale at its `1e-6` floor and on inputs where another summation order gives another result,
//! the pre-tanh penalty's gradient (`pretanh_grad`) at and beyond saturation, the anchor term's
//! (`anchor_grad`) against `train::pretrain::bc_loss_grad`;
//! `shaders/ppo_loss.wgsl` against `train::algo::ppo::{surrogate_grads, value_grads}`.

mod common;
use acp_gpu::gpu::buffers::{read_into, storage, upload, Transfers};
use acp_gpu::gpu::nn_loss::LossOp;
use acp_gpu::gpu::GpuContext;
use acp_gpu::train::algo::common::offpolicy::{
    bc_grad, bc_loss, fill, mse_grad, pretanh_grad, pretanh_loss, td3bc_scale, td_target,
};
use acp_gpu::train::pretrain::bc_loss_grad;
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
        // `train::algo::sac::update`, written out).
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

/// `|a - b| <= ulps * eps * scale`.
fn within_ulps(got: f32, want: f32, ulps: f32, scale: f32) -> bool {
    (got - want).abs() <= ulps * f32::EPSILON * scale + 1e-30
}

/// TD3+BC's two actor terms: `td3bc_scale` (`dL/dQ = -lambda / B`, `lambda = alpha / max(mean
/// |q|, 1e-6)`) and `bc_grad` (`g += 2 (mu - a) / B`, `(mu - a)^2`) against their twins.
#[test]
fn td3bc_kernels_match_their_cpu_twins() {
    let Some(ctx) = common::gpu("td3bc_kernels_match_their_cpu_twins") else {
        return;
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(12);
    // (agents, q scale): |q| of O(10), at the floor (mean |q| < 1e-6), and "order": one |q| of
    // 1e8 first and the rest +-1, where the twin's index-order sum loses every 1 (1e8 + 1
    // rounds to 1e8) and any other order (a tree, chunks) keeps some: lambda would move by up
    // to (B - 1) / 1e8, 6.7e-5 relative at 6 721 agents, far outside the tolerance below.
    let cases = [
        (1usize, "o10"),
        (6, "o10"),
        (66, "floor"),
        (517, "o10"),
        (6721, "o10"),
        (6721, "order"),
        (1000, "order"),
    ];
    for (agents, kind) in cases {
        let mut t = Transfers::default();
        let q: Vec<f32> = (0..agents)
            .map(|i| match kind {
                "floor" => rng.random_range(-1e-7..1e-7f32),
                "order" if i == 0 => -1e8,
                "order" => [-1.0, 1.0][rng.random_range(0..2usize)],
                _ => rng.random_range(-20.0..20.0f32),
            })
            .collect();
        let alpha = 2.5f32;
        let bq = buf(&ctx, &q, &mut t);
        // Poisoned: an entry the kernel does not write fails.
        let g_buf = buf(&ctx, &vec![f32::NAN; agents], &mut t);
        let op = LossOp::td3bc_scale(&ctx, &bq, &g_buf, agents, alpha, &mut t).unwrap();
        let got = run(&ctx, &op, &g_buf, agents);
        let mut want = vec![0f32; agents];
        td3bc_scale(&q, alpha, &mut want);
        let what = format!("td3bc_scale {agents} {kind}");
        // The same adds in the same order (correctly rounded in WGSL); the kernel's three
        // divisions may each be 2.5 ULP off on a device (WGSL's bound): 8 ULP. Seen on lavapipe:
        // bit-identical (printed).
        for (i, (g, w)) in got.iter().zip(&want).enumerate() {
            assert!(
                within_ulps(*g, *w, 8.0, w.abs()),
                "{what} [{i}]: {g} vs {w}"
            );
        }
        if kind == "floor" {
            // lambda = alpha / 1e-6.
            assert!(within_ulps(
                want[0],
                -alpha / 1e-6 / agents as f32,
                4.0,
                want[0].abs()
            ));
        }
        if kind == "order" {
            // The index-order sum is 1e8 exactly; a tree order would not be (see above).
            let tree: f32 = q
                .chunks(64)
                .map(|c| c.iter().map(|v| v.abs()).sum::<f32>())
                .sum();
            let other = -(alpha / (tree / agents as f32)) / agents as f32;
            assert!(
                !within_ulps(other, want[0], 8.0, want[0].abs()),
                "{what}: {other}"
            );
        }
        println!(
            "{what}: bit-identical {}",
            got.iter()
                .zip(&want)
                .all(|(a, b)| a.to_bits() == b.to_bits())
        );

        // BC term over 2 actions per agent, added to a random gradient.
        let width = 2;
        let n = agents * width;
        let mut v =
            |lo: f32, hi: f32| -> Vec<f32> { (0..n).map(|_| rng.random_range(lo..hi)).collect() };
        let (mu, a, g0) = (v(-1.0, 1.0), v(-1.2, 1.2), v(-0.1, 0.1));
        let (bmu, ba, bg) = (
            buf(&ctx, &mu, &mut t),
            buf(&ctx, &a, &mut t),
            buf(&ctx, &g0, &mut t),
        );
        let bsq = buf(&ctx, &vec![f32::NAN; n], &mut t);
        let op = LossOp::bc_grad(&ctx, &bmu, &ba, &bg, &bsq, (agents, width), &mut t).unwrap();
        let got_g = run(&ctx, &op, &bg, n);
        let mut got_sq = vec![0f32; n];
        read_into(&ctx, &bsq, 0, &mut got_sq).unwrap();
        let (mut want_g, mut want_sq) = (g0.clone(), vec![0f32; n]);
        bc_grad(&mu, &a, agents, &mut want_g, &mut want_sq);
        let what = format!("bc_grad {agents}x{width}");
        // (mu - a)^2: a subtraction and a product, correctly rounded in WGSL: exact.
        assert_eq!(got_sq, want_sq, "{what} squared errors");
        assert_eq!(
            bc_loss(&got_sq, agents),
            bc_loss(&want_sq, agents),
            "{what} loss"
        );
        // g0 + 2 e / B: the division 2.5 ULP (WGSL), the sum 1 ULP, possibly an FMA: 4 ULP of
        // the terms' sizes. A wrong agent count or a missing term is O(1) of 2 e / B.
        for j in 0..n {
            let term = 2.0 * (mu[j] - a[j]) / agents as f32;
            let scale = g0[j].abs() + term.abs();
            assert!(
                within_ulps(got_g[j], want_g[j], 4.0, scale),
                "{what} [{j}]: {} vs {}",
                got_g[j],
                want_g[j]
            );
        }
    }
}

/// The anchor term's kernel (`anchor_grad`: squared speed error, circular heading error against
/// the pre-trained actor's means, weight `w`) against its twin `train::pretrain::bc_loss_grad`
/// with `div = B / w` (what `Learner::anchor_grad` calls), headings apart by up to 2 (the
/// whole circle) and exactly opposite, where the circular loss differs most from a square.
#[test]
fn anchor_kernel_matches_its_cpu_twin() {
    let Some(ctx) = common::gpu("anchor_kernel_matches_its_cpu_twin") else {
        return;
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let mut worst = 0f32;
    for agents in [1usize, 3, 66, 517] {
        let mut t = Transfers::default();
        let n = 2 * agents;
        let mu: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0f32)).collect();
        let mut mu0: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0f32)).collect();
        if agents > 1 {
            // Opposite headings, and equal ones.
            mu0[1] = mu[1] - 1.0;
            mu0[3] = mu[3];
        }
        let g0: Vec<f32> = (0..n).map(|_| rng.random_range(-0.1..0.1f32)).collect();
        let w = 4.0;
        let (bmu, bmu0, bg) = (
            buf(&ctx, &mu, &mut t),
            buf(&ctx, &mu0, &mut t),
            buf(&ctx, &g0, &mut t),
        );
        let bsq = buf(&ctx, &vec![f32::NAN; n], &mut t);
        let op =
            LossOp::anchor_grad(&ctx, (&bmu, &bmu0), (&bg, &bsq), (agents, 2), w, &mut t).unwrap();
        let got_g = run(&ctx, &op, &bg, n);
        let mut got_sq = vec![0f32; n];
        read_into(&ctx, &bsq, 0, &mut got_sq).unwrap();
        let mut d = vec![0f32; n];
        let want_loss = bc_loss_grad(&mu, &mu0, agents as f32 / w, &mut d);
        let what = format!("anchor_grad {agents}x2");
        for j in 0..n {
            let want_g = g0[j] + d[j];
            // Speed entries: the twin's expressions, 4 ULP (a contracted FMA, WGSL's 2.5-ULP
            // division). Heading entries: WGSL's sin / cos against libm's, 1e-6 absolute on
            // terms of O(1) (measured 7.5e-9 on lavapipe: printed); a wrong sign or entry is
            // O(1 / B).
            let tol = match j % 2 {
                0 => 4.0 * f32::EPSILON * (g0[j].abs() + d[j].abs()) + 1e-30,
                _ => 1e-6 * (1.0 + w / agents as f32),
            };
            assert!(
                (got_g[j] - want_g).abs() <= tol,
                "{what} [{j}]: g {} vs {want_g}",
                got_g[j]
            );
            worst = worst.max((got_g[j] - want_g).abs());
        }
        let got_loss: f32 = got_sq.iter().sum();
        assert!(
            (got_loss - want_loss).abs() <= 1e-5 * want_loss.abs() + 1e-6,
            "{what}: loss {got_loss} vs {want_loss}"
        );
    }
    println!("anchor_grad: worst gradient difference {worst:.2e}");
}

/// The pre-tanh penalty's gradient `g += 2 beta u / (1 - m^2) / B`, `u = atanh(m)`, `m = mu`
/// clamped to `+-(1 - 1e-6)`, and `u^2`, against its twin, with actions at 0, +-1, beyond, at
/// and just inside the clamp bound.
#[test]
fn pretanh_kernel_matches_its_cpu_twin() {
    let Some(ctx) = common::gpu("pretanh_kernel_matches_its_cpu_twin") else {
        return;
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(21);
    let edge = [
        0.0f32, 1.0, -1.0, 1.5, -2.0, 0.999999, -0.999999, 0.9999, 1e-4, -0.5,
    ];
    for agents in [1usize, 5, 66, 517] {
        let mut t = Transfers::default();
        let n = 2 * agents;
        let mu: Vec<f32> = (0..n)
            .map(|j| match j < edge.len() {
                true => edge[j],
                false => rng.random_range(-1.2..1.2f32),
            })
            .collect();
        let g0: Vec<f32> = (0..n).map(|_| rng.random_range(-0.1..0.1f32)).collect();
        let beta = 0.3;
        let (bmu, bg) = (buf(&ctx, &mu, &mut t), buf(&ctx, &g0, &mut t));
        let bsq = buf(&ctx, &vec![f32::NAN; n], &mut t);
        let op = LossOp::pretanh_grad(&ctx, &bmu, (&bg, &bsq), (agents, 2), beta, &mut t).unwrap();
        let got_g = run(&ctx, &op, &bg, n);
        let mut got_sq = vec![0f32; n];
        read_into(&ctx, &bsq, 0, &mut got_sq).unwrap();
        let (mut want_g, mut want_sq) = (g0.clone(), vec![0f32; n]);
        pretanh_grad(&mu, beta, agents, &mut want_g, &mut want_sq);
        let what = format!("pretanh_grad {agents}x2");
        let (mut worst_u, mut exact) = (0f32, 0);
        for j in 0..n {
            let m = mu[j].clamp(-1.0 + 1e-6, 1.0 - 1e-6);
            let u = want_sq[j].sqrt();
            // u = atanh(m): WGSL's atanh inherits log's accuracy (2^-21 absolute near 1, 3 ULP
            // elsewhere) where the CPU's is libm's, plus a division: 1e-6 + 1e-5 |u| (seen:
            // printed). A wrong clamp bound moves u by 0.03 at the bound, a wrong entry O(1).
            let du = 1e-6 + 1e-5 * u;
            let dsq = 2.0 * u * du + du * du;
            assert!(
                (got_sq[j] - want_sq[j]).abs() <= dsq,
                "{what} [{j}] mu {}: u^2 {} vs {}",
                mu[j],
                got_sq[j],
                want_sq[j]
            );
            worst_u = worst_u.max((got_sq[j].sqrt() - u).abs() / (1e-6 + 1e-5 * u));
            // 1 - m^2 cancels near the bound: a device may contract it into an FMA (exact)
            // where the CPU rounds m^2 first, up to ulp(m^2) / (1 - m^2) relative apart.
            let k = (2.0 * beta / (1.0 - m * m) / agents as f32).abs();
            let term = k * u;
            let rel = 2.0 * f32::EPSILON / (1.0 - m * m);
            let tol = k * du + rel * term + 4.0 * f32::EPSILON * (g0[j].abs() + term);
            assert!(
                (got_g[j] - want_g[j]).abs() <= tol,
                "{what} [{j}] mu {}: g {} vs {} (tol {tol})",
                mu[j],
                got_g[j],
                want_g[j]
            );
            exact += usize::from(got_g[j] == want_g[j]);
        }
        let (lg, lw) = (
            pretanh_loss(&got_sq, beta, agents),
            pretanh_loss(&want_sq, beta, agents),
        );
        assert!(
            (lg - lw).abs() <= 1e-5 * lw.abs() + 1e-7,
            "{what} loss {lg} vs {lw}"
        );
        println!(
            "{what}: worst u at {worst_u:.2} of its tolerance; g bit-identical in {exact} of {n}"
        );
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

/// `|a - b| <= rel max(|a|, |b|) + abs`: the PPO kernels go through `exp` (a few ULP on the
/// device, correctly rounded nowhere), so 1e-5 relative; a wrong agent, component or branch is
/// O(1).
fn close_all(got: &[f32], want: &[f32], abs: f32, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let tol = 1e-5 * w.abs().max(g.abs()) + abs;
        assert!((g - w).abs() <= tol, "{what} [{i}]: {g} vs {w}");
    }
}

#[test]
fn ppo_loss_kernels_match_their_cpu_twins() {
    use acp_gpu::gpu::ppo_loss::{PpoLoss, PpoParams, SurrogateBufs, ValueBufs, SURROGATE_STATS};
    use acp_gpu::train::algo::ppo::{surrogate_grads, value_grads};
    let Some(ctx) = common::gpu("ppo_loss_kernels_match_their_cpu_twins") else {
        return;
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(9);
    let ln_2pi = (2.0 * std::f32::consts::PI).ln();
    for (agents, value_clip) in [(1usize, 0.0f32), (7, 0.2), (64, 0.0), (1551, 0.1)] {
        let mut t = Transfers::default();
        let ls = [
            rng.random_range(-1.5..0.0f32),
            rng.random_range(-1.5..0.0f32),
        ];
        let clip = 0.2;
        let mut v = |lo: f32, hi: f32, n: usize| -> Vec<f32> {
            (0..n).map(|_| rng.random_range(lo..hi)).collect()
        };
        let (mu, act, adv) = (
            v(-1.0, 1.0, 2 * agents),
            v(-1.5, 1.5, 2 * agents),
            v(-2.0, 2.0, agents),
        );
        // logp_old: the current log-density shifted by up to +-0.5, so that ratios fall inside
        // the clip range, below and above it.
        let shift = v(-0.5, 0.5, agents);
        let logp_old: Vec<f32> = (0..agents)
            .map(|i| {
                let mut lp = 0f32;
                for j in 0..2 {
                    let z = (act[2 * i + j] - mu[2 * i + j]) / ls[j].exp();
                    lp += -0.5 * z * z - ls[j] - 0.5 * ln_2pi;
                }
                lp + shift[i]
            })
            .collect();
        let (val, target) = (v(-3.0, 3.0, agents), v(-3.0, 3.0, agents));
        let centre: Vec<f32> = val
            .iter()
            .map(|&x| x + rng.random_range(-0.4..0.4))
            .collect();
        let (bmu, bact, blp, badv) = (
            buf(&ctx, &mu, &mut t),
            buf(&ctx, &act, &mut t),
            buf(&ctx, &logp_old, &mut t),
            buf(&ctx, &adv, &mut t),
        );
        let (bv, btg, bc) = (
            buf(&ctx, &val, &mut t),
            buf(&ctx, &target, &mut t),
            buf(&ctx, &centre, &mut t),
        );
        let bytes = |n: usize| (n * 4) as u64;
        let (bdmu, bst, bdv, bsq) = (
            storage(&ctx, "d_mu", bytes(2 * agents)),
            storage(&ctx, "stats", bytes(SURROGATE_STATS * agents)),
            storage(&ctx, "d_v", bytes(agents)),
            storage(&ctx, "sq", bytes(agents)),
        );
        let op = PpoLoss::new(
            &ctx,
            agents,
            SurrogateBufs {
                mu: &bmu,
                act: &bact,
                logp_old: &blp,
                adv: &badv,
                d_mu: &bdmu,
                stats: &bst,
            },
            ValueBufs {
                v: &bv,
                target: &btg,
                centre: &bc,
                d_v: &bdv,
                sq: &bsq,
            },
        )
        .unwrap();
        op.set(&ctx, PpoParams::new(agents, clip, value_clip, ls), &mut t)
            .unwrap();
        ctx.submit_pass(|pass| {
            op.record_surrogate(&ctx, pass)?;
            op.record_value(&ctx, pass)
        })
        .unwrap();
        let read = |b: &wgpu::Buffer, n: usize| {
            let mut got = vec![0f32; n];
            read_into(&ctx, b, 0, &mut got).unwrap();
            got
        };
        let (mut d_mu, mut stats) = (vec![0f32; 2 * agents], vec![0f32; SURROGATE_STATS * agents]);
        surrogate_grads(&act, &mu, ls, &logp_old, &adv, clip, &mut d_mu, &mut stats);
        let what = format!("surrogate {agents}");
        // The gradients are O(1 / B): absolute slack of 1e-6 of that scale.
        let b = agents as f32;
        close_all(
            &read(&bdmu, 2 * agents),
            &d_mu,
            1e-6 / b,
            &format!("{what} d_mu"),
        );
        let got = read(&bst, SURROGATE_STATS * agents);
        let column =
            |v: &[f32], c: usize| -> Vec<f32> { v.chunks(SURROGATE_STATS).map(|s| s[c]).collect() };
        for (c, name, abs) in [
            (0, "loss", 1e-6),
            // `(r - 1) - ln r` cancels: the ULPs of `r = exp(..)` (~1.65 at most here) count
            // absolutely (measured 1.6e-6 on lavapipe).
            (1, "approx_kl", 1e-5),
            (2, "clipped", 0.0),
            (3, "d_ls0 / B", 1e-6 / b),
            (4, "d_ls1 / B", 1e-6 / b),
        ] {
            close_all(
                &column(&got, c),
                &column(&stats, c),
                abs,
                &format!("{what} {name}"),
            );
        }
        // Every case the test means to cover occurs (clipped and not), and the clip flags agree.
        let flags = |s: &[f32]| s.chunks(SURROGATE_STATS).map(|c| c[2]).collect::<Vec<_>>();
        assert_eq!(flags(&got), flags(&stats), "{what} clip flags");
        if agents > 7 {
            let clipped = flags(&stats).iter().filter(|&&f| f == 1.0).count();
            assert!(clipped > 0 && clipped < agents, "{what}: {clipped} clipped");
        }
        let (mut d_v, mut sq) = (vec![0f32; agents], vec![0f32; agents]);
        value_grads(&val, &target, &centre, value_clip, &mut d_v, &mut sq);
        let what = format!("value_grad {agents} clip {value_clip}");
        close_all(&read(&bdv, agents), &d_v, 1e-7, &what);
        close_all(&read(&bsq, agents), &sq, 1e-7, &what);
        if value_clip > 0.0 && agents > 7 {
            // Some predictions are clipped out of their gradient.
            assert!(d_v.contains(&0.0), "{what}");
        }
    }
}
