//! `shaders/trpo_kl.wgsl` `kl_mu_grad` (TRPO's KL gradient w.r.t. the new means, on the device
//! in a fused Fisher-vector product) against its CPU twin `train::algo::trpo::kl_mu_grad`, at agent
//! counts that are not multiples of the workgroup, variances far from 1, equal means (a zero
//! difference) and the two action dimensions' variances apart (an indexing error swaps them).

mod common;
use acp_gpu::gpu::buffers::{read_into, storage, upload, Transfers};
use acp_gpu::gpu::trpo_kl::KlGrad;
use acp_gpu::gpu::GpuContext;
use acp_gpu::train::algo::trpo::kl_mu_grad;
use rand::{Rng, SeedableRng};

fn buf(ctx: &GpuContext, v: &[f32], t: &mut Transfers) -> wgpu::Buffer {
    let b = storage(ctx, "test", (v.len() * 4) as u64);
    upload(ctx, &b, 0, v, t);
    b
}

#[test]
fn kl_mu_grad_kernel_matches_its_cpu_twin() {
    let Some(ctx) = common::gpu("kl_mu_grad_kernel_matches_its_cpu_twin") else {
        return;
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(12);
    let (mut exact, mut total) = (0usize, 0usize);
    for (agents, ls) in [
        (1usize, [0.0f32, 0.0]),
        (63, [-0.5, 0.3]),
        (65, [-4.0, 1.5]),
        (4097, [-1.7, -0.2]),
    ] {
        let mut t = Transfers::default();
        let mu_old: Vec<f32> = (0..2 * agents)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        // Every third agent's means unchanged (a zero gradient), the others moved a little.
        let mu: Vec<f32> = mu_old
            .iter()
            .enumerate()
            .map(|(i, &m)| match (i / 2) % 3 {
                0 => m,
                _ => (m + rng.random_range(-1e-2..1e-2f32)).clamp(-1.0, 1.0),
            })
            .collect();
        let v2 = [(2.0 * ls[0]).exp(), (2.0 * ls[1]).exp()];
        let (bm, bo) = (buf(&ctx, &mu, &mut t), buf(&ctx, &mu_old, &mut t));
        let bd = storage(&ctx, "d", (mu.len() * 4) as u64);
        let op = KlGrad::new(&ctx, agents, (&bm, &bo, &bd)).unwrap();
        op.set(&ctx, v2, &mut t);
        ctx.submit_pass(|pass| op.record(&ctx, pass)).unwrap();
        let mut got = vec![0f32; mu.len()];
        read_into(&ctx, &bd, 0, &mut got).unwrap();
        let mut want = vec![0f32; mu.len()];
        kl_mu_grad(&mu, &mu_old, v2, &mut want);
        for (i, (g, w)) in got.iter().zip(&want).enumerate() {
            // Two divisions, each within 2.5 ULP in WGSL (correctly rounded on lavapipe, where
            // every entry is expected equal: the fused TRPO update's bit-identity with the
            // per-pass one rests on it); another agent's or dimension's value is O(1) off.
            let tol = 6.0 * f32::EPSILON * w.abs().max(g.abs());
            assert!((g - w).abs() <= tol, "{agents} agents [{i}]: {g} vs {w}");
            exact += usize::from(g.to_bits() == w.to_bits());
            total += 1;
        }
    }
    println!("kl_mu_grad: {exact} of {total} entries bit-identical");
    if ctx.info.name.contains("llvmpipe") {
        assert_eq!(exact, total, "lavapipe's division is correctly rounded");
    }
}
