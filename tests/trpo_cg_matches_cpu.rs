//! `shaders/trpo_cg.wgsl` (TRPO's conjugate gradient on the device) against its CPU twins
//! `train::algo::trpo::cg_host`: every entry point on random buffers in the shader's layout, at parameter
//! and agent counts that are not multiples of the workgroup (64 threads; a sum is one workgroup of 64), with
//! the loop active and stopped (the gated kernels must leave x, r and d alone), both trial
//! points and both product vectors (an index or slot error moves an O(1) value).

mod common;
use acp_gpu::gpu::buffers::{read_into, storage, upload, Transfers};
use acp_gpu::gpu::trpo_cg::{self as cg, CgOp, CgParams, ENTRIES};
use acp_gpu::gpu::GpuContext;
use acp_gpu::train::algo::trpo::cg_host::{run, CgHost};
use rand::{Rng, SeedableRng};

fn buf(ctx: &GpuContext, v: &[f32], t: &mut Transfers) -> wgpu::Buffer {
    let b = storage(ctx, "test", (v.len() * 4) as u64);
    upload(ctx, &b, 0, v, t);
    b
}

fn random(rng: &mut impl Rng, n: usize, lo: f32, hi: f32) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(lo..hi)).collect()
}

#[test]
fn trpo_cg_kernels_match_their_cpu_twins() {
    let Some(ctx) = common::gpu("trpo_cg_kernels_match_their_cpu_twins") else {
        return;
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(12);
    let mut stats = common::TwinStats::new();
    for (n, agents) in [
        (2usize, 1usize),
        (63, 65),
        (257, 300),
        (1000, 64),
        (130, 4096),
        (4099, 4097),
    ] {
        for (k, v, gated, on) in [
            (0u32, cg::D, 1u32, true),
            (1, cg::D, 1, false),
            (1, cg::X, 0, false),
        ] {
            let mut t = Transfers::default();
            // Log-stds in [-1, 0.5], the vectors in [-1, 1]; rr small enough that cg_norm
            // stops the loop where `on` is false.
            let cands = 3;
            let mut vecs = random(&mut rng, (cg::SLOTS + cands) * n, -1.0, 1.0);
            let ls = rng.random_range(0..n - 1);
            for slot in [cg::THETA, cg::PTS, cg::PTS + 1] {
                for j in 0..2 {
                    vecs[slot * n + ls + j] = rng.random_range(-1.0..0.5);
                }
            }
            let mut sc = random(&mut rng, cg::SCALARS, 0.1, 2.0);
            sc[cg::ACTIVE] = 1.0;
            sc[cg::RR] = if on { 0.7 } else { 1e-13 };
            let mu_old = random(&mut rng, 2 * agents, -1.0, 1.0);
            // Every third agent's means unchanged (a zero difference), the others moved.
            let mu: Vec<f32> = mu_old
                .iter()
                .enumerate()
                .map(|(i, &m)| match (i / 2) % 3 {
                    0 => m,
                    _ => m + rng.random_range(-0.1..0.1f32),
                })
                .collect();
            let dmu = random(&mut rng, 2 * agents, -1.0, 1.0);
            let p = CgParams {
                n: n as u32,
                ls: ls as u32,
                agents: agents as u32,
                k,
                v: v as u32,
                gated,
                damping: 0.1,
                max_kl: 0.01,
                cands: cands as u32,
                pad0: 0,
                pad1: 0,
                pad2: 0,
            };
            let host = CgHost {
                vecs,
                sc,
                mu,
                mu_old,
                dmu,
            };
            for (entry, _) in ENTRIES {
                // cg_norm with `on` false stops the loop: the later kernels see it stopped.
                let mut want = host.clone();
                if !on && *entry != "cg_norm" && *entry != "cg_init" {
                    want.sc[cg::ACTIVE] = 0.0;
                }
                let b = [
                    buf(&ctx, &want.vecs, &mut t),
                    buf(&ctx, &want.sc, &mut t),
                    buf(&ctx, &want.mu, &mut t),
                    buf(&ctx, &want.mu_old, &mut t),
                    buf(&ctx, &want.dmu, &mut t),
                ];
                let op = CgOp::new(&ctx, p, (&b[0], &b[1], &b[2], &b[3], &b[4])).unwrap();
                op.write(&ctx, &mut t);
                ctx.submit_pass(|pass| op.record(&ctx, pass, entry))
                    .unwrap();
                let mut got = want.clone();
                read_into(&ctx, &b[0], 0, &mut got.vecs).unwrap();
                read_into(&ctx, &b[1], 0, &mut got.sc).unwrap();
                read_into(&ctx, &b[4], 0, &mut got.dmu).unwrap();
                run(entry, &p, &mut want).unwrap();
                let what = format!("{entry} n {n} agents {agents} k {k} v {v} gated {gated}");
                if !on && gated == 1 && ["cg_alpha", "cg_step", "cg_beta", "cg_dir"].contains(entry)
                {
                    assert!(got == host_stopped(&host), "{what}: moved while stopped");
                }
                for (name, g, w) in [
                    ("vecs", &got.vecs, &want.vecs),
                    ("sc", &got.sc, &want.sc),
                    ("dmu", &got.dmu, &want.dmu),
                ] {
                    // The same expressions in the same order: elementwise within a few ULP
                    // (WGSL's division 2.5 ULP, exp 3 ULP + 2 ULP of |x|), the sums the same
                    // tree, but a driver may contract `a * b + c` into one rounding: 1e-5
                    // relative, 1e-6 absolute for sums that cancel. A wrong slot, index or
                    // gate moves an O(1) value.
                    let what = format!("{what}: {name}");
                    common::check_twin(&mut stats, (*entry, &what), g, w, (1e-5, 1e-6));
                }
            }
        }
    }
    // Only the kernels with an `exp` (WGSL's against Rust's) may differ there.
    common::report_twins(&ctx, &stats, |e| e.starts_with("cg_kl"));
}

/// `host` with the loop stopped (what a gated kernel must leave as it found it).
fn host_stopped(host: &CgHost) -> CgHost {
    let mut h = host.clone();
    h.sc[cg::ACTIVE] = 0.0;
    h
}
