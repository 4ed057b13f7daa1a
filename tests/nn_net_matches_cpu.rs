//! The composed device network `gpu::nn_net::GpuNet` against the CPU reference `nn::Net`:
//! actor and critic outputs, every parameter gradient and the critic's dQ/da, on seeded random
//! batches with random masks (all-masked agents included) at several sizes. Also the glue
//! kernels of `shaders/nn_concat.wgsl` against their twins.

mod common;
use acp_gpu::gpu::nn_net::GpuNet;
use acp_gpu::nn::{Arch, Net, NetConfig, NetKind, Obs, Workspace};
use common::gpu;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

fn rel(a: &[f32], b: &[f32]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum();
    let den: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum();
    if den == 0.0 {
        return if num == 0.0 { 0.0 } else { f64::INFINITY };
    }
    (num / den).sqrt()
}

#[test]
fn nn_net_matches_cpu() {
    let Some(ctx) = gpu("nn_net_matches_cpu") else {
        return;
    };
    let mut rng = StdRng::seed_from_u64(31);
    for &(envs, n, k) in &[(1usize, 1usize, 1usize), (7, 3, 25), (512, 6, 100)] {
        // The Q critic also with its neighbours' actions in the neighbour tokens
        // (`train.critic_nbr_actions`: 7 features, the device's widest).
        for (kind, nbr_actions) in [
            (NetKind::Actor, false),
            (NetKind::Critic, false),
            (NetKind::Critic, true),
        ] {
            let cfg = NetConfig {
                nbr_actions,
                ..NetConfig::paper(Arch::Transformer, n, k)
            };
            // The 7-feature case draws from a stream of its own, so the other cases keep theirs.
            let mut own = StdRng::seed_from_u64(37 + envs as u64);
            let rng = if nbr_actions { &mut own } else { &mut rng };
            let net = Net::new(&cfg, kind, "net").expect("net");
            let p: Vec<f32> = net.init_params(rng);
            let mut obs = Obs::<f32>::random(envs, n, k, 0.6, rng);
            if nbr_actions {
                obs.nbr_dim = 7;
                obs.nbr_feat = obs
                    .nbr_feat
                    .chunks_exact(5)
                    .flat_map(|t| {
                        let a = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
                        t.iter().copied().chain(a).collect::<Vec<f32>>()
                    })
                    .collect();
            }
            let m = obs.m;
            obs.nbr_mask[..m].fill(0.0);
            obs.poi_mask[..k].fill(0.0);
            let b = envs * n;
            let ai = net.act_in();
            let act: Vec<f32> = (0..b * ai).map(|_| rng.random_range(-1.0..1.0)).collect();
            let a = (ai > 0).then_some(&act[..]);
            let d_out: Vec<f32> = (0..b * net.out_dim())
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();

            let mut ws = Workspace::new();
            let want = net
                .forward(&p, obs.view(), a, &mut ws)
                .expect("fwd")
                .to_vec();
            let mut g_cpu = vec![0.0; net.num_params()];
            let mut da_cpu = vec![0.0; b * ai];
            net.backward(
                &p,
                obs.view(),
                a,
                &mut ws,
                &d_out,
                &mut g_cpu,
                (ai > 0).then_some(&mut da_cpu[..]),
            )
            .expect("bwd");

            let mut g = GpuNet::new(&ctx, &net, envs).expect("gpu net");
            g.upload_params(&ctx, &p).expect("params");
            g.upload_obs(&ctx, obs.view(), a).expect("obs");
            g.forward(&ctx).expect("gpu fwd");
            let mut got = vec![0.0; want.len()];
            g.read_out(&ctx, &mut got).expect("read");
            let what = format!("E={envs} N={n} K={k} {kind:?} nbr_actions={nbr_actions}");
            // f32 on both sides, different summation order and fused multiply-adds on the
            // device; a wrong index or mask is O(1).
            let e = rel(&got, &want);
            assert!(e < 1e-5, "out {what}: {e}");
            g.backward(&ctx, &d_out).expect("gpu bwd");
            let mut g_gpu = vec![0.0; net.num_params()];
            let mut da_gpu = vec![0.0; b * ai];
            g.read_grads(&ctx, &mut g_gpu, (ai > 0).then_some(&mut da_gpu[..]))
                .expect("grads");
            for t in &net.table.entries {
                let r = t.range();
                let e = rel(&g_gpu[r.clone()], &g_cpu[r]);
                // Gradients summed over up to 3072 agents in another order: 1e-4.
                assert!(e < 1e-4, "grad {} {what}: {e}", t.name);
            }
            if ai > 0 {
                let e = rel(&da_gpu, &da_cpu);
                assert!(e < 1e-5, "dQ/da {what}: {e}");
            }
        }
    }
}

#[test]
fn nn_concat_matches_cpu() {
    use acp_gpu::gpu::buffers::{read_into, storage, upload, Transfers};
    use acp_gpu::gpu::nn_concat::Concat;
    use acp_gpu::nn::linear::{add2, concat_relu, split_relu_bwd};
    let Some(ctx) = gpu("nn_concat_matches_cpu") else {
        return;
    };
    let mut rng = StdRng::seed_from_u64(37);
    for &(b, d, ai) in &[(1usize, 32usize, 0usize), (67, 32, 2), (5, 3, 2)] {
        let mut r =
            |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-1.0..1.0)).collect() };
        let parts = [r(b * d), r(b * d), r(b * d), r(b * ai)];
        let w = 3 * d + ai;
        let dz = r(b * w);
        let mut t = Transfers::default();
        let cat = Concat::new(&ctx, b, d, ai, &mut t);
        let bufs: Vec<wgpu::Buffer> = (0..6)
            .map(|i| {
                storage(
                    &ctx,
                    "cat",
                    (4 * if i < 3 {
                        b * d
                    } else if i == 3 {
                        b * ai
                    } else {
                        b * w
                    }) as u64,
                )
            })
            .collect();
        for (i, p) in parts.iter().enumerate() {
            upload(&ctx, &bufs[i], 0, p, &mut t);
        }
        upload(&ctx, &bufs[5], 0, &dz, &mut t);
        let bg = cat
            .bind_group(
                &ctx,
                [&bufs[0], &bufs[1], &bufs[2], &bufs[3], &bufs[4], &bufs[5]],
            )
            .expect("bg");
        let run = |entry: &str| {
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                cat.record(&ctx, &mut pass, &bg, entry).expect("record");
            }
            ctx.queue.submit([enc.finish()]);
        };
        run("concat_relu");
        let mut z = vec![0.0; b * w];
        read_into(&ctx, &bufs[4], 0, &mut z).expect("z");
        let mut cz = vec![0.0; b * w];
        concat_relu(
            b,
            d,
            ai,
            [&parts[0], &parts[1], &parts[2], &parts[3]],
            &mut cz,
        );
        assert_eq!(z, cz, "concat is exact");
        run("split_relu_bwd");
        let mut got: Vec<Vec<f32>> = parts.iter().map(|p| vec![0.0; p.len()]).collect();
        for (i, g) in got.iter_mut().enumerate() {
            read_into(&ctx, &bufs[i], 0, g).expect("part");
        }
        let mut want: Vec<Vec<f32>> = parts.iter().map(|p| vec![0.0; p.len()]).collect();
        let [w0, w1, w2, w3] = &mut want[..] else {
            unreachable!()
        };
        split_relu_bwd(b, d, ai, &cz, &dz, w0, w1, w2, w3);
        assert_eq!(got, want, "split is exact");
        run("add2");
        let mut s = vec![0.0; b * d];
        read_into(&ctx, &bufs[0], 0, &mut s).expect("sum");
        let mut cs = vec![0.0; b * d];
        add2(&mut cs, &want[1], &want[2]);
        assert_eq!(s, cs, "add is exact");
    }
}
