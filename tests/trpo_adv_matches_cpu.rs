//! `shaders/trpo_adv.wgsl` (TRPO's GAE, returns, advantage normalisation and surrogate
//! gradient w.r.t. the means, on the device) against its CPU twins `train::algo::trpo::adv_host`: every
//! entry point on the state its predecessors leave (the twins run in order from random
//! rollouts), at agent counts across the workgroup's 64 (1, 63, 64, 65, 4 097, 6 144) and
//! several slot counts (1 to 17), done flags set, the two action dimensions' standard
//! deviations apart (an indexing error swaps them); then the whole chain on the device against
//! the CPU training path's own f64 normalisation and sequential log-std sum.

mod common;
use acp_gpu::gpu::buffers::{read_into, storage, upload, Transfers};
use acp_gpu::gpu::trpo_adv::{AdvOp, AdvParams, DLS, ENTRIES};
use acp_gpu::gpu::GpuContext;
use acp_gpu::train::algo::common::onpolicy::normalized;
use acp_gpu::train::algo::trpo::adv_host::{run, AdvHost};
use rand::{Rng, SeedableRng};

fn buf(ctx: &GpuContext, v: &[f32], t: &mut Transfers) -> wgpu::Buffer {
    let b = storage(ctx, "test", (v.len() * 4) as u64);
    upload(ctx, &b, 0, v, t);
    b
}

fn random(rng: &mut impl Rng, n: usize, lo: f32, hi: f32) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(lo..hi)).collect()
}

/// Runs `entries` on the device from `host` and reads `out` and `dmu` back.
fn device(ctx: &GpuContext, p: AdvParams, host: &AdvHost, entries: &[&str]) -> AdvHost {
    let mut t = Transfers::default();
    let b = [
        buf(ctx, &host.v, &mut t),
        buf(ctx, &host.v_last, &mut t),
        buf(ctx, &host.mu, &mut t),
        buf(ctx, &host.inp, &mut t),
        buf(ctx, &host.out, &mut t),
        buf(ctx, &host.dmu, &mut t),
    ];
    let op = AdvOp::new(ctx, p, [&b[0], &b[1], &b[2], &b[3], &b[4], &b[5]]).unwrap();
    op.write(ctx, &mut t);
    ctx.submit_pass(|pass| op.record_entries(ctx, pass, entries))
        .unwrap();
    let mut got = host.clone();
    read_into(ctx, &b[4], 0, &mut got.out).unwrap();
    read_into(ctx, &b[5], 0, &mut got.dmu).unwrap();
    got
}

#[test]
fn trpo_adv_kernels_match_their_cpu_twins() {
    let Some(ctx) = common::gpu("trpo_adv_kernels_match_their_cpu_twins") else {
        return;
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(12);
    let mut stats = common::TwinStats::new();
    let (mut worst_norm, mut worst_dls) = (0f32, 0f32);
    for (slots, envs, n) in [
        (1usize, 1usize, 1usize),
        (7, 3, 3),
        (4, 4, 4),
        (5, 13, 1),
        (1, 65, 1),
        (17, 241, 1),
        (16, 64, 6),
    ] {
        let agents = slots * envs * n;
        let p = AdvParams {
            envs: envs as u32,
            n: n as u32,
            slots: slots as u32,
            agents: agents as u32,
            gamma: 0.99,
            lambda: 0.95,
            sig0: 0.4,
            sig1: 1.7,
        };
        let mut inp = random(&mut rng, p.inp_len(), -1.0, 1.0);
        for d in &mut inp[agents..agents + slots * envs] {
            *d = if rng.random_bool(0.1) { 1.0 } else { 0.0 };
        }
        let mut want = AdvHost {
            v: random(&mut rng, agents, -2.0, 2.0),
            v_last: random(&mut rng, envs * n, -2.0, 2.0),
            mu: random(&mut rng, 2 * agents, -1.0, 1.0),
            inp,
            out: random(&mut rng, p.out_len(), -1.0, 1.0),
            dmu: random(&mut rng, 2 * agents, -1.0, 1.0),
        };
        let start = want.clone();
        for (entry, _) in ENTRIES {
            let got = device(&ctx, p, &want, &[entry]);
            run(entry, &p, &mut want).unwrap();
            let what = format!("{entry} slots {slots} envs {envs} n {n}");
            for (name, g, w) in [("out", &got.out, &want.out), ("dmu", &got.dmu, &want.dmu)] {
                // The same expressions in the same order, the sums the same tree: within a few
                // ULP elementwise (a driver may contract `a * b + c`; WGSL's sqrt and division
                // are not required to round correctly), 1e-5 relative and 1e-6 absolute for
                // sums that cancel. An index or layout error moves O(1).
                let what = format!("{what}: {name}");
                common::check_twin(&mut stats, (*entry, &what), g, w, (1e-5, 1e-6));
            }
        }
        // The whole chain in one pass, as `FusedTrpo::rollout_adv` records it, against the
        // twins' chain and against the CPU training path (f64 mean and variance, the log-std
        // part summed in agent order).
        let names: Vec<&str> = ENTRIES.iter().map(|e| e.0).collect();
        let got = device(&ctx, p, &start, &names);
        assert!(
            got.out
                .iter()
                .zip(&want.out)
                .all(|(&g, &w)| common::close(g, w, 1e-5, 1e-6)),
            "chain slots {slots} envs {envs} n {n}"
        );
        let adv = &want.out[2 * agents + 4..];
        let host_n = normalized(adv);
        let sig = [p.sig0, p.sig1];
        let mut dls = [0f32; 2];
        for (i, dl) in (0..2 * agents).map(|i| (i, i % 2)) {
            let z = (want.inp[agents + slots * envs + i] - want.mu[i]) / sig[dl];
            dls[dl] += host_n[i / 2] * (z * z - 1.0) / agents as f32;
        }
        for (g, h) in got.out[..agents].iter().zip(&host_n) {
            worst_norm = worst_norm.max((g - h).abs());
        }
        for (j, h) in dls.iter().enumerate() {
            let g = got.out[2 * agents + DLS + j];
            worst_dls = worst_dls.max((g - h).abs());
        }
    }
    // No `exp` in these kernels (the host passes exp(log_std)): all bit-identical on lavapipe.
    common::report_twins(&ctx, &stats, |_| false);
    println!(
        "against the CPU path: normalised advantages within {worst_norm:.2e}, log-std part \
         within {worst_dls:.2e} (absolute)"
    );
    // The f32 tree against the f64 sums (advantages O(1), normalised O(1)) and the sequential
    // f32 log-std sum: a few f32 ULP of the sums' size.
    assert!(worst_norm < 1e-4, "normalisation {worst_norm}");
    assert!(worst_dls < 1e-4, "log-std part {worst_dls}");
}
