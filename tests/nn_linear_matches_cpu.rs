//! `shaders/nn_linear.wgsl` against its CPU twins `nn::linear::{linear_fwd, act_bwd,
//! linear_bwd_input, linear_bwd_weight}` on seeded random layers, at sizes of the networks
//! (5/4/96/98/430 inputs, 32/2/1 outputs) and awkward batch sizes (1, 7, 65, 3072; thread counts
//! not multiples of the workgroup size of 64).

mod common;
use acp_gpu::gpu::nn_linear::LinearGpu;
use acp_gpu::nn::linear::{act_bwd, linear_bwd_input, linear_bwd_weight, linear_fwd, Act};
use common::gpu;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// `||a - b|| / ||b||` (with `||b|| = 0` only an exact match passes).
fn rel(a: &[f32], b: &[f32]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum();
    let den: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum();
    if den == 0.0 {
        return if num == 0.0 { 0.0 } else { f64::INFINITY };
    }
    (num / den).sqrt()
}

fn rand_vec(rng: &mut StdRng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()
}

#[test]
fn nn_linear_matches_cpu() {
    let Some(ctx) = gpu("nn_linear_matches_cpu") else {
        return;
    };
    let mut rng = StdRng::seed_from_u64(17);
    let cases = [
        (1usize, 5usize, 32usize, Act::Relu),
        (7, 4, 32, Act::None),
        (65, 96, 32, Act::Relu),
        (300, 32, 2, Act::Tanh),
        (3072, 98, 32, Act::Relu),
        (3, 32, 1, Act::None),
        (65, 430, 32, Act::Relu),
    ];
    for (b, inp, out, act) in cases {
        let x = rand_vec(&mut rng, b * inp);
        let w = rand_vec(&mut rng, out * inp);
        let bias = rand_vec(&mut rng, out);
        let dy0 = rand_vec(&mut rng, b * out);
        let mut g = LinearGpu::new(&ctx, b, inp, out, act).expect("layer");
        g.upload(&ctx, &x, &w, &bias, &dy0);
        g.forward(&ctx).expect("forward");
        g.backward(&ctx).expect("backward");
        let (mut y, mut dy, mut dx, mut dw) = (
            vec![0.0; b * out],
            vec![0.0; b * out],
            vec![0.0; b * inp],
            vec![0.0; out * inp + out],
        );
        LinearGpu::read(&ctx, &g.y, &mut y).expect("y");
        LinearGpu::read(&ctx, &g.dy, &mut dy).expect("dy");
        LinearGpu::read(&ctx, &g.dx, &mut dx).expect("dx");
        LinearGpu::read(&ctx, &g.dw, &mut dw).expect("dw");

        let mut cy = vec![0.0; b * out];
        linear_fwd(b, inp, out, act, &x, &w, &bias, &mut cy);
        // f32 sums of up to 430 terms in the same order; the device may fuse multiply-adds
        // and its tanh differs by a few ULP: 1e-5 relative.
        let tol = 1e-5;
        let e = rel(&y, &cy);
        assert!(e < tol, "fwd b={b} in={inp} out={out} {act:?}: {e}");
        // Each backward kernel is fed the device's own inputs, so a ReLU that sits exactly at 0
        // on one side cannot flip a mask and make the comparison flaky.
        let mut cdy = dy0.clone();
        act_bwd(act, &y, &mut cdy);
        let e = rel(&dy, &cdy);
        assert!(e < tol, "act_bwd b={b} {act:?}: {e}");
        let mut cdx = vec![0.0; b * inp];
        linear_bwd_input(b, inp, out, &dy, &w, &mut cdx);
        let e = rel(&dx, &cdx);
        assert!(e < tol, "bwd_input b={b} in={inp} out={out}: {e}");
        let mut cdw = vec![0.0; out * inp + out];
        linear_bwd_weight(b, inp, out, &dy, &x, &mut cdw);
        let e = rel(&dw, &cdw);
        // Sums over up to 3072 agents.
        assert!(e < tol, "bwd_weight b={b} in={inp} out={out}: {e}");
        assert!(cdw.iter().any(|&v| v != 0.0));
    }
}

#[test]
fn nn_linear_twins_match_the_training_path() {
    // The twins (batched, shader loop order) and nn::linear::Linear (per agent, transposed
    // weights) compute the same layer: ties the shader to the FD-checked networks.
    use acp_gpu::nn::linear::Linear;
    let mut rng = StdRng::seed_from_u64(3);
    let (b, inp, out) = (9usize, 7usize, 5usize);
    let x = rand_vec(&mut rng, b * inp);
    let w = rand_vec(&mut rng, out * inp);
    let bias = rand_vec(&mut rng, out);
    let dy = rand_vec(&mut rng, b * out);
    // Transposed parameter vector in the Linear layout: W^T at 0, bias after.
    let mut pt = vec![0.0f32; out * inp + out];
    for o in 0..out {
        for i in 0..inp {
            pt[i * out + o] = w[o * inp + i];
        }
    }
    pt[out * inp..].copy_from_slice(&bias);
    let mut p = w.clone();
    p.extend_from_slice(&bias);
    let l = Linear {
        w: 0,
        b: out * inp,
        inp,
        out,
    };
    let mut y = vec![0.0; b * out];
    linear_fwd(b, inp, out, Act::None, &x, &w, &bias, &mut y);
    let mut gt = vec![0.0f32; out * inp + out];
    for bi in 0..b {
        let mut yl = vec![0.0; out];
        l.forward(&pt, &x[bi * inp..(bi + 1) * inp], &mut yl);
        for (a, c) in yl.iter().zip(&y[bi * out..(bi + 1) * out]) {
            assert!((a - c).abs() < 1e-5, "{a} vs {c}");
        }
        l.acc_grad(
            &mut gt,
            &x[bi * inp..(bi + 1) * inp],
            &dy[bi * out..(bi + 1) * out],
        );
        let mut dxl = vec![0.0; inp];
        l.input_grad(&p, &dy[bi * out..(bi + 1) * out], &mut dxl);
        let mut dx = vec![0.0; b * inp];
        linear_bwd_input(b, inp, out, &dy, &w, &mut dx);
        for (a, c) in dxl.iter().zip(&dx[bi * inp..(bi + 1) * inp]) {
            assert!((a - c).abs() < 1e-5);
        }
    }
    let mut dw = vec![0.0; out * inp + out];
    linear_bwd_weight(b, inp, out, &dy, &x, &mut dw);
    for o in 0..out {
        for i in 0..inp {
            assert!((gt[i * out + o] - dw[o * inp + i]).abs() < 1e-5);
        }
        assert!((gt[out * inp + o] - dw[out * inp + o]).abs() < 1e-5);
    }
}
