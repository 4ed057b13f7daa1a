//! One update of every algorithm with the network passes on the device (`Learner::use_device`,
//! `--backend gpu`) against the same update on the CPU: same learner, same replay, same random
//! stream, so the only difference is the float rounding of the passes. Every tensor of every
//! network (parameters and targets) is compared after the update, and the device traffic per
//! update is checked. DDPG, TD3 and SAC take their fused device update (`train::algo::common::fused_q`) where it
//! applies, PPO its fused minibatch step (`train::algo::ppo::device`).

mod common;
use acp_gpu::config::Config;
use acp_gpu::env::Params;
use acp_gpu::nn::Arch;
use acp_gpu::train::agent::Learner;
use acp_gpu::train::algo::{self, UpdateCtx};
use acp_gpu::train::batch::Batch;
use acp_gpu::train::replay::Replay;
use acp_gpu::train::rng::SplitMix64;
use acp_gpu::train::{Algo, Rollouts, TrainBackend};
use std::path::Path;

/// ci-small with a short rollout (8 slots in 4 PPO minibatches) and small batches. TD3 runs 2
/// minibatch updates (its policy delay: the second one updates the actor and the targets);
/// `central` = PPO's centralised value.
fn cfg(algo: Algo, central: bool) -> Config {
    let mut c = Config::load(Some(Path::new("configs/ci-small.toml")), &[]).unwrap();
    let t = &mut c.train;
    t.rollout_slots = 8;
    t.ppo_minibatches = Some(4);
    t.batch_slots = 16;
    t.updates_per_iter = if algo == Algo::Td3 { 2 } else { 1 };
    t.central_value = central;
    t.warmup_slots = 0;
    t.actor_delay_iters = 0;
    c
}

/// A learner after one CPU rollout of `envs` envs, the replay it filled and the rng after it.
fn setup(algo: Algo, central: bool, envs: usize) -> (Config, Learner, Replay, SplitMix64) {
    setup_cfg(algo, cfg(algo, central), envs)
}

/// [`setup`] on a given config.
fn setup_cfg(algo: Algo, cfg: Config, envs: usize) -> (Config, Learner, Replay, SplitMix64) {
    let (n, k) = (cfg.env.num_uavs as usize, cfg.env.num_pois as usize);
    let mut rng = SplitMix64::new(11);
    let mut l = Learner::new(algo, Arch::Transformer, n, k, &cfg.train, &mut rng).unwrap();
    let mut roll = Rollouts::new(&TrainBackend::Cpu, &cfg, envs, &l).unwrap();
    roll.reset(&(0..envs as u64).map(|e| 500 + e).collect::<Vec<_>>())
        .unwrap();
    let (re, bytes) = algo.replay_layout(envs, &cfg.train, n, k);
    let mut replay = Replay::with_bytes(n, k, bytes, re).unwrap();
    roll.play(&mut l, &mut rng, &mut replay, false, cfg.train.noise_std)
        .unwrap();
    (cfg, l, replay, rng)
}

/// Folds observation statistics of 4 replay slots into `l` (away from the identity: the fold
/// is not a no-op).
fn fold_replay_stats(cfg: &Config, l: &mut Learner, replay: &Replay) {
    let mut norm = acp_gpu::train::normalize::ObsNorm::default();
    let mut b = Batch::default();
    b.sample(replay, &Params::new(cfg), 4, &mut SplitMix64::new(3));
    norm.observe(&b.obs);
    l.set_obs_norm(norm).unwrap();
}

fn update(
    cfg: &Config,
    l: &mut Learner,
    replay: &Replay,
    rng: &mut SplitMix64,
    envs: usize,
) -> Vec<Vec<(&'static str, f32)>> {
    let p = Params::new(cfg);
    let c = UpdateCtx::single(&p, &cfg.train, envs);
    let losses = algo::update(l.algo, l, replay, &mut Batch::default(), rng, &c).unwrap();
    assert!(!losses.is_empty());
    losses
}

/// Checks every tensor of every network and target of `gpu` against `cpu` (both updated from
/// `l0`) within `tol` of the CPU's step; returns the worst deviation and its tensor.
fn check_tensors(
    what: &str,
    cpu: &Learner,
    gpu: &Learner,
    l0: &Learner,
    tol: f32,
) -> (f32, String) {
    let mut worst = (0f32, String::new());
    for ((sc, sg), s0) in cpu.slots().iter().zip(gpu.slots()).zip(l0.slots()) {
        for e in &sc.net.table.entries {
            let r = e.range();
            for (which, a, b, z) in [
                ("", &sc.p[r.clone()], &sg.p[r.clone()], &s0.p[r.clone()]),
                (
                    "target of ",
                    &sc.target[r.clone()],
                    &sg.target[r.clone()],
                    &s0.target[r.clone()],
                ),
            ] {
                let step = step_of(a, z);
                let d = max_dev(a, b, step);
                if d > worst.0 {
                    worst = (d, format!("{which}{}", e.name));
                }
                assert!(
                    d <= tol,
                    "{what} {which}{}: deviation {d} of the step {step}",
                    e.name
                );
            }
        }
    }
    worst
}

/// What a deviation is relative to: the update's own size, the largest change of the tensor
/// from `z` to `a` on the CPU (at least 1e-6, tensors the update leaves alone).
fn step_of(a: &[f32], z: &[f32]) -> f32 {
    a.iter()
        .zip(z)
        .map(|(x, y)| (x - y).abs())
        .fold(1e-6, f32::max)
}

/// Largest `|a - b| / scale` over a tensor pair, less one ULP of the value (`eps |v|`): a soft
/// target moves by `tau (p - t)`, a few ULP of `t` (ci-small's actor targets: 5e-7 against the
/// 1e-6 floor of `scale`), so a `p` within the rule can round `t` to the neighbouring float, 3e-8
/// at |t| ~ 0.3, 3 % of the floor (seen with TD3+BC's update, 3 of 160 entries of
/// `actor.enc.uav.k.weight`'s target). A step's size of error is still counted in full.
fn max_dev(a: &[f32], b: &[f32], scale: f32) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| {
            let ulp = f32::EPSILON * x.abs().max(y.abs());
            ((x - y).abs() - ulp).max(0.0) / scale
        })
        .fold(0.0, f32::max)
}

#[test]
fn one_update_of_every_algorithm_on_the_device_matches_the_cpu() {
    let Some(ctx) = common::gpu("one_update_of_every_algorithm_on_the_device_matches_the_cpu")
    else {
        return;
    };
    let envs = 6;
    let cases = Algo::ALL
        .map(|a| (a, false))
        .into_iter()
        .chain([(Algo::Ppo, true)]);
    for (algo, central) in cases {
        let (cfg, l0, replay, rng0) = setup(algo, central, envs);
        let (mut cpu, mut rc) = (l0.clone(), rng0);
        update(&cfg, &mut cpu, &replay, &mut rc, envs);
        let (mut gpu, mut rg) = (l0.clone(), rng0);
        gpu.use_device(&ctx).unwrap();
        assert_eq!(gpu.update_device(), "gpu");
        update(&cfg, &mut gpu, &replay, &mut rg, envs);
        // The same draws: the random stream does not depend on the device.
        assert_eq!(rc.below(1 << 40), rg.below(1 << 40), "{algo:?}");
        assert_eq!(cpu.updates, gpu.updates);
        let worst = check_tensors(&format!("{algo:?}"), &cpu, &gpu, &l0, TOL);
        let t = gpu.transfers().unwrap();
        println!(
            "{algo:?} (central value {central}): worst tensor {} at {:.2e} of its step; device traffic {t:?}",
            worst.1, worst.0
        );
        assert!(t.readbacks > 0 && t.submissions > 0, "{t:?}");
        // Determinism: the same update on the device again gives bit-identical parameters.
        let (mut again, mut ra) = (l0.clone(), rng0);
        again.use_device(&ctx).unwrap();
        update(&cfg, &mut again, &replay, &mut ra, envs);
        for (a, b) in again.slots().iter().zip(gpu.slots()) {
            assert!(
                a.p == b.p && a.target == b.target,
                "{algo:?} not deterministic"
            );
        }
    }
}

/// Critics that read their neighbours' actions (`train.critic_nbr_actions`, 7-feature neighbour
/// tokens) run their passes on the device as well, through the per-pass path (no fused update):
/// one update of DDPG, TD3 and SAC matches the CPU's within [`TOL`], every critic's passes
/// read back from the device, and the device update is deterministic.
#[test]
fn critics_reading_their_neighbours_actions_update_on_the_device_as_on_the_cpu() {
    let Some(ctx) =
        common::gpu("critics_reading_their_neighbours_actions_update_on_the_device_as_on_the_cpu")
    else {
        return;
    };
    let envs = 6;
    for algo in [Algo::Ddpg, Algo::Td3, Algo::Sac] {
        let mut c = cfg(algo, false);
        c.train.critic_nbr_actions = true;
        c.train.td3bc_alpha = if algo == Algo::Sac { 0.0 } else { 1.0 };
        let (cfg, l0, replay, rng0) = setup_cfg(algo, c, envs);
        assert_eq!(l0.critic.net.cfg.nbr_dim(), 7);
        let (mut cpu, mut rc) = (l0.clone(), rng0);
        let lc = update(&cfg, &mut cpu, &replay, &mut rc, envs);
        let after = rc.below(1 << 40);
        let run = || {
            let (mut gpu, mut rg) = (l0.clone(), rng0);
            gpu.use_device(&ctx).unwrap();
            let lg = update(&cfg, &mut gpu, &replay, &mut rg, envs);
            assert_eq!(after, rg.below(1 << 40), "{algo:?}");
            (gpu, lg)
        };
        let (gpu, lg) = run();
        assert!(gpu.fused.is_none(), "{algo:?}: a fused update was attached");
        for s in gpu.slots() {
            let t = s.transfers().expect("every slot's passes on the device");
            if s.net.cfg.nbr_actions {
                assert!(t.readbacks > 0, "{algo:?} {}: {t:?}", s.net.prefix);
            }
        }
        let worst = check_tensors(&format!("{algo:?} nbr"), &cpu, &gpu, &l0, TOL);
        check_losses(&format!("{algo:?} nbr"), &lc, &lg, None);
        println!(
            "{algo:?} with the neighbours' actions: worst tensor {} at {:.2e} of its step",
            worst.1, worst.0
        );
        let (again, _) = run();
        for (a, b) in again.slots().iter().zip(gpu.slots()) {
            assert!(
                a.p == b.p && a.target == b.target,
                "{algo:?} not deterministic"
            );
        }
    }
}

/// The logged losses of a device update against the CPU's: the same keys in the same order,
/// each value within 1e-3 relative (1e-5 absolute; `abs_for = (key, abs)` sets another absolute
/// slack for one key).
fn check_losses(
    case: &str,
    lc: &[Vec<(&'static str, f32)>],
    lg: &[Vec<(&'static str, f32)>],
    abs_for: Option<(&str, f32)>,
) {
    assert_eq!(lc.len(), lg.len());
    for (a, b) in lc.iter().flatten().zip(lg.iter().flatten()) {
        assert_eq!(a.0, b.0, "{case}");
        let abs = match abs_for {
            Some((k, abs)) if k == a.0 => abs,
            _ => 1e-5,
        };
        assert!(
            common::close(a.1, b.1, 1e-3, abs),
            "{case} {}: cpu {} gpu {}",
            a.0,
            a.1,
            b.1
        );
    }
}

/// The actor's largest deviation of `gpu` from `cpu` (both updated from `l0`) relative to each
/// tensor's step on the CPU, as [`check_tensors`] measures it, and its tensor.
fn actor_worst(cpu: &Learner, gpu: &Learner, l0: &Learner) -> (f32, String) {
    let mut worst = (0f32, String::new());
    for e in &cpu.actor.net.table.entries {
        let r = e.range();
        let (a, b, z) = (
            &cpu.actor.p[r.clone()],
            &gpu.actor.p[r.clone()],
            &l0.actor.p[r],
        );
        let d = max_dev(a, b, step_of(a, z));
        if d > worst.0 {
            worst = (d, e.name.to_string());
        }
    }
    worst
}

/// Makes `l`'s Q critics centralised (`train.central_value`: `Slot::global_q`) and checks that
/// the global view changes the CPU's update (ci-small hides some PoIs from each UAV), so a device
/// update that ignored it would fail the comparison.
fn centralise(cfg: &Config, l: &mut Learner, replay: &Replay, rng: SplitMix64, envs: usize) {
    let (mut local, mut r) = (l.clone(), rng);
    update(cfg, &mut local, replay, &mut r, envs);
    l.critic.global_obs = true;
    if let Some(c) = l.critic2.as_mut() {
        c.global_obs = true;
    }
    let (mut central, mut r) = (l.clone(), rng);
    update(cfg, &mut central, replay, &mut r, envs);
    assert_ne!(
        local.critic.p, central.critic.p,
        "the global view changed nothing"
    );
}

/// The readbacks of `l`'s per-pass device path (every slot's `GpuPasses`).
fn per_pass_readbacks(l: &Learner) -> u64 {
    l.slots()
        .iter()
        .map(|s| s.transfers().unwrap().readbacks)
        .sum()
}

/// Tolerance on every parameter after the update, as a fraction of the largest change the CPU's
/// update made to that tensor. The passes differ by reduction order (the device sums each
/// weight's gradient over the agents in one loop, the CPU in chunks of 48 then over chunks) and
/// by the f32 ULPs of `exp` / `tanh`; Adam's early steps are about `lr * g / |g|`, so a relative
/// gradient error becomes about the same relative error of the step. Measured on lavapipe (ci-small,
/// 6 envs), less one ULP of each value ([`max_dev`]; 6.0e-3 on a DDPG / SAC critic target
/// before that allowance): at most 1.9e-3 (DDPG), 5.2e-3 (SAC), 3.0e-3 (TD3, 2 updates), 1.4e-3
/// (TRPO), 1.3e-3 (PPO, 4 epochs x 4 minibatches, local or centralised value; fused: 1.3e-3, 1.4e-3
/// central, 1.1e-3 / 1.4e-3 with the value clip), TD3+BC fused 2.1e-3 (DDPG) / 3.5e-3 (TD3); the
/// bound leaves 3x. Adam's step hardly depends on the gradient's scale, so the raw gradients are checked
/// directly by `chunked_device_passes_match_the_cpu` (and tests/nn_net_matches_cpu.rs).
const TOL: f32 = 2e-2;

/// `GpuPasses` (the learner's device passes) against the CPU workspace through the one
/// `NetPasses` interface, with the batch cut into chunks of 2 envs (5 envs: chunks 2, 2, 1), as
/// a batch over the device's binding limit is: outputs, every gradient, dQ/da; one readback per
/// chunk and pass; a backward without its forward is an error, not a wrong gradient.
#[test]
fn chunked_device_passes_match_the_cpu() {
    use acp_gpu::gpu::GpuPasses;
    use acp_gpu::nn::{NetConfig, NetKind, NetPasses, Obs, Workspace};
    use rand::{Rng, SeedableRng};
    let Some(ctx) = common::gpu("chunked_device_passes_match_the_cpu") else {
        return;
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let (envs, n, k) = (5, 3, 25);
    for kind in [NetKind::Actor, NetKind::Critic] {
        let net =
            acp_gpu::nn::Net::new(&NetConfig::paper(Arch::Transformer, n, k), kind, "x").unwrap();
        let p: Vec<f32> = net.init_params(&mut rng);
        let obs = Obs::<f32>::random(envs, n, k, 0.6, &mut rng);
        let ai = net.act_in();
        let act: Vec<f32> = (0..envs * n * ai)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let a = (ai > 0).then_some(&act[..]);
        let d_out: Vec<f32> = (0..envs * n * net.out_dim())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let run = |ps: &mut dyn NetPasses| {
            let mut out = Vec::new();
            ps.forward(&net, &p, obs.view(), a, &mut out).unwrap();
            let mut g = vec![0f32; net.num_params()];
            let mut da = vec![0f32; envs * n * ai];
            let d = (ai > 0).then_some(&mut da[..]);
            ps.backward(&net, &p, obs.view(), a, &d_out, &mut g, d)
                .unwrap();
            (out, g, da)
        };
        let want = run(&mut Workspace::new());
        let mut dev = GpuPasses::new(&ctx, &net).unwrap();
        dev.chunk_envs = 2;
        let got = run(&mut dev);
        assert_eq!(dev.transfers.readbacks, 6, "{:?}", dev.transfers);
        // As tests/nn_net_matches_cpu.rs: f32, another summation order (here also the chunks
        // summed on the host); a wrong chunk offset is O(1).
        let rel = |a: &[f32], b: &[f32]| {
            let num: f64 = a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum();
            let den: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum();
            (num / den.max(1e-30)).sqrt()
        };
        assert!(rel(&got.0, &want.0) < 1e-5, "{kind:?} out");
        for t in &net.table.entries {
            if net.log_std_range() == Some(t.range()) {
                continue;
            }
            let e = rel(&got.1[t.range()], &want.1[t.range()]);
            assert!(e < 1e-4, "{kind:?} grad {}: {e}", t.name);
        }
        if ai > 0 {
            assert!(rel(&got.2, &want.2) < 1e-5, "{kind:?} dQ/da");
        }
        // A backward on a batch size whose forward was not the last pass.
        let small = Obs::<f32>::random(1, n, k, 0.6, &mut rng);
        let mut g = vec![0f32; net.num_params()];
        let d1 = vec![0f32; n * net.out_dim()];
        let a1 = vec![0f32; n * ai];
        let a1 = (ai > 0).then_some(&a1[..]);
        assert!(dev
            .backward(&net, &p, small.view(), a1, &d1, &mut g, None)
            .is_err());
    }
}

/// DDPG's, TD3's and SAC's fused device update (`train::algo::common::fused_q`: the tensors stay on the device
/// between the passes, the TD target and the MSE gradient are kernels, the critics step by Adam
/// on the device) against the CPU update: every tensor after the step as above, the logged
/// losses, and its traffic: exactly one readback per update, with or without the actor (TD3:
/// two updates, the second with the delayed actor; SAC: its noise drawn on the host, the
/// entropy-regularised target, the log-std gradient from the read-back `dL/da`), none by the
/// per-pass path. With the
/// critic's Adam on the host (`device_adam = false`, or observation normalisation: Adam steps
/// in the folded parametrisation) one readback per phase. TD3+BC (`td3bc_alpha = 1`, DDPG and
/// TD3) is fused too: its scaled `dL/dQ` and BC term as kernels, `losses/anchor` from the
/// read-back squared errors, one readback per update, and a second device run bit-identical;
/// with the pre-tanh penalty as well (`pretanh_grad` after the BC term, both in
/// `losses/anchor`). SAC with observation normalisation and the anchor term (DDPG, TD3, SAC;
/// SAC's default) take the per-pass path; all still match.
#[test]
fn fused_ddpg_td3_and_sac_updates_match_the_cpu_in_one_readback() {
    let Some(ctx) = common::gpu("fused_ddpg_td3_and_sac_updates_match_the_cpu_in_one_readback")
    else {
        return;
    };
    let envs = 6;
    let cases = [
        ("fused", Algo::Ddpg, 0, 0.0, false),
        ("critic only", Algo::Ddpg, 1, 0.0, false),
        ("host adam", Algo::Ddpg, 0, 0.0, false),
        ("td3", Algo::Td3, 0, 0.0, false),
        ("obs_norm", Algo::Ddpg, 0, 0.0, true),
        ("td3bc", Algo::Ddpg, 0, 1.0, false),
        ("td3 td3bc", Algo::Td3, 0, 1.0, false),
        ("pretanh", Algo::Ddpg, 0, 1.0, false),
        ("sac", Algo::Sac, 0, 0.0, false),
        ("sac critic only", Algo::Sac, 1, 0.0, false),
        ("sac obs_norm", Algo::Sac, 0, 0.0, true),
        // The anchor term (SAC's default since 2026-12-17), fused: the pre-trained actor's
        // forward in the same submission, `anchor_grad` on its means.
        ("ddpg anchor", Algo::Ddpg, 0, 0.0, false),
        ("td3 anchor", Algo::Td3, 0, 0.0, false),
        ("sac anchor", Algo::Sac, 0, 0.0, false),
        // Centralised Q critics (`train.central_value`), fused: the critics' device networks
        // read all-visible masks while the actor reads the batch's own.
        ("central", Algo::Ddpg, 0, 1.0, false),
        ("td3 central", Algo::Td3, 0, 1.0, false),
        ("sac central", Algo::Sac, 0, 0.0, false),
    ];
    for (case, algo, delay, td3bc, obs_norm) in cases {
        let (mut cfg, mut l0, replay, rng0) = setup(algo, false, envs);
        if obs_norm {
            fold_replay_stats(&cfg, &mut l0, &replay);
        }
        let anchored = case.ends_with("anchor");
        if anchored {
            cfg.train.anchor_weight = 4.0;
            l0.anchor = Some(l0.actor.p.iter().map(|v| 0.9 * v).collect());
        }
        cfg.train.actor_delay_iters = delay;
        cfg.train.td3bc_alpha = td3bc;
        if case == "pretanh" {
            cfg.train.pretanh_penalty = 0.1;
        }
        if case.ends_with("central") {
            centralise(&cfg, &mut l0, &replay, rng0, envs);
        }
        let (mut cpu, mut rc) = (l0.clone(), rng0);
        let lc = update(&cfg, &mut cpu, &replay, &mut rc, envs);
        let (mut gpu, mut rg) = (l0.clone(), rng0);
        gpu.use_device(&ctx).unwrap();
        if case == "host adam" {
            gpu.fused.as_ref().unwrap().lock().device_adam = false;
        }
        let lg = update(&cfg, &mut gpu, &replay, &mut rg, envs);
        assert_eq!(rc.below(1 << 40), rg.below(1 << 40), "{case}");
        if obs_norm {
            // With observation normalisation the passes read normalised observations at the
            // normalised-input parameters (`ObsFold::explicit`), so the rule is the others'
            // (measured: 5.4e-3 DDPG, 3.9e-3 SAC; through the fold on raw inputs it was 3.4e-2
            // and 0.35). The fused update against the per-pass device update: the same
            // kernels in the same order, only the TD target and the MSE gradient moved from
            // the host into kernels (SAC with the fold is not fused: the per-pass path on both).
            let (mut passes, mut rp) = (l0.clone(), rng0);
            passes.use_device(&ctx).unwrap();
            passes.fused = None;
            update(&cfg, &mut passes, &replay, &mut rp, envs);
            check_tensors("obs_norm fused vs passes", &passes, &gpu, &l0, 1e-3);
        }
        let worst = check_tensors(case, &cpu, &gpu, &l0, TOL);
        // The losses: the same sums on the host over device outputs (f32, other reduction order
        // in the passes than the CPU's: 1e-3 relative, as the outputs of
        // `chunked_device_passes_match_the_cpu` are checked to 1e-5 of their norm).
        check_losses(case, &lc, &lg, None);
        let fused = gpu.fused.as_ref().unwrap().lock().transfers;
        let passes = per_pass_readbacks(&gpu);
        println!(
            "{case}: worst tensor {} at {:.2e} of its step; fused traffic {fused:?}, per-pass readbacks {passes}",
            worst.1, worst.0
        );
        let keys: Vec<&str> = lg.iter().flatten().map(|k| k.0).collect();
        match case {
            // Two updates (the policy delay): the second one moves the actor and the targets.
            "td3" | "td3 td3bc" | "td3 anchor" | "td3 central" => {
                assert_eq!((fused.readbacks, passes), (2, 0), "{fused:?}");
                // The actor's keys (and TD3+BC's or the anchor's loss) in the second update only.
                let extra = if case == "td3" { 1 } else { 2 };
                assert_eq!(lg[0].len() + extra, lg[1].len(), "{lg:?}");
                assert!(keys.contains(&"losses/critic2"), "{keys:?}");
            }
            "fused" | "critic only" | "td3bc" | "pretanh" | "ddpg anchor" | "central" => {
                assert_eq!((fused.readbacks, passes), (1, 0), "{fused:?}");
                assert_eq!(
                    keys.contains(&"losses/actor"),
                    case != "critic only",
                    "{keys:?}"
                );
            }
            "sac" | "sac critic only" | "sac anchor" | "sac central" => {
                assert_eq!((fused.readbacks, passes), (1, 0), "{fused:?}");
                let actor = case != "sac critic only";
                assert_eq!(keys.contains(&"losses/actor"), actor, "{keys:?}");
                assert!(keys.contains(&"losses/critic2"), "{keys:?}");
            }
            "obs_norm" | "host adam" => {
                assert_eq!((fused.readbacks, passes), (2, 0), "{fused:?}")
            }
            _ => assert_eq!((fused.readbacks, passes > 0), (0, true), "{fused:?}"),
        }
        assert_eq!(gpu.transfers().unwrap().readbacks, fused.readbacks + passes);
        assert_eq!(
            keys.contains(&"losses/anchor"),
            (td3bc > 0.0 || anchored) && case != "critic only",
            "{case}: {keys:?}"
        );
        if td3bc > 0.0 || anchored {
            // Determinism: the same update on the device again, bit-identical parameters,
            // moments and losses.
            let (mut again, mut ra) = (l0.clone(), rng0);
            again.use_device(&ctx).unwrap();
            let la = update(&cfg, &mut again, &replay, &mut ra, envs);
            assert_eq!(la, lg, "{case} losses not deterministic");
            for (a, b) in again.slots().iter().zip(gpu.slots()) {
                assert!(
                    a.p == b.p && a.target == b.target && a.adam.m == b.adam.m,
                    "{case} not deterministic"
                );
            }
        }
    }
}

/// The fused updates with their minibatch observations built on the device (`Batch::device_obs`:
/// the sampled slots' compact states uploaded, `observe_env` on a `GpuEnv::replay_batch`, the
/// observations copied into the networks' inputs; `offpolicy::device_obs_applies`) against the CPU
/// update (every tensor, the TOL rule) and against the same fused update from host-built
/// observations (`FusedQ::device_obs = false`: within 1e-3 of the step, bit-identical where the
/// device's observations are, as on lavapipe), DDPG, TD3 (two updates), SAC and DDPG with 3-step
/// returns. It must not fall back silently: every update is counted in
/// `FusedQ::device_obs_updates` and uploads less than a fifth of the host path's bytes; with
/// observation normalisation (the boundary: the passes read host-normalised observations) none
/// is. Still one readback per update, and a second device run bit-identical.
#[test]
fn fused_updates_observe_the_sampled_slots_on_the_device() {
    let Some(ctx) = common::gpu("fused_updates_observe_the_sampled_slots_on_the_device") else {
        return;
    };
    let envs = 6;
    let cases = [
        ("ddpg", Algo::Ddpg, 1),
        ("td3", Algo::Td3, 1),
        ("sac", Algo::Sac, 1),
        ("ddpg 3-step", Algo::Ddpg, 3),
        ("ddpg obs_norm", Algo::Ddpg, 1),
        ("ddpg central", Algo::Ddpg, 1),
        ("td3 central", Algo::Td3, 1),
    ];
    for (case, algo, n_step) in cases {
        let (mut cfg, mut l0, replay, rng0) = setup(algo, false, envs);
        cfg.train.n_step = n_step;
        if case.ends_with("central") {
            centralise(&cfg, &mut l0, &replay, rng0, envs);
        }
        let obs_norm = case.ends_with("obs_norm");
        if obs_norm {
            fold_replay_stats(&cfg, &mut l0, &replay);
        }
        let updates = cfg.train.updates_per_iter as u64;
        let (mut cpu, mut rc) = (l0.clone(), rng0);
        let lc = update(&cfg, &mut cpu, &replay, &mut rc, envs);
        let run = |device_obs: bool| {
            let (mut g, mut r) = (l0.clone(), rng0);
            g.use_device(&ctx).unwrap();
            g.fused.as_ref().unwrap().lock().device_obs = device_obs;
            let losses = update(&cfg, &mut g, &replay, &mut r, envs);
            let mut c = rc;
            assert_eq!(c.below(1 << 40), r.below(1 << 40), "{case}");
            let (t, on_dev) = {
                let f = g.fused.as_ref().unwrap().lock();
                (f.transfers, f.device_obs_updates)
            };
            (g, losses, t, on_dev)
        };
        let (dev, ld, td, on_dev) = run(true);
        let (host, lh, th, on_host) = run(false);
        let worst = check_tensors(case, &cpu, &dev, &l0, TOL);
        check_losses(case, &lc, &ld, None);
        assert_eq!(on_host, 0, "{case}");
        // One readback per update (with observation normalisation one per phase: Adam on the host).
        let per = if obs_norm { 2 } else { 1 };
        assert_eq!(
            (td.readbacks, th.readbacks),
            (per * updates, per * updates),
            "{case}"
        );
        let identical = dev
            .slots()
            .iter()
            .zip(host.slots())
            .all(|(a, b)| a.p == b.p && a.target == b.target);
        println!(
            "{case}: worst tensor {} at {:.2e} of its step; upload bytes per update {} (device obs) / {} (host obs), uploads {} / {}; device vs host obs bit-identical: {identical}",
            worst.1,
            worst.0,
            td.upload_bytes / updates,
            th.upload_bytes / updates,
            td.uploads / updates,
            th.uploads / updates,
        );
        if obs_norm {
            // The boundary: normalised observations are the host's.
            assert_eq!((on_dev, td), (0, th), "{case}");
            continue;
        }
        assert_eq!(on_dev, updates, "{case}: fell back to host observations");
        // The bytes, exactly: per update the host path uploads `s` and `s'` (`self_feat` twice,
        // for W_q and W_s; the masks bit-packed, a u32 per 32 entities), the device path the
        // compact states of 2 S envs (slot index; x, y, energy, chi; live positions; n_tk,
        // cov_count) and the grid's PoI layout once.
        let (s, n, k) = (
            cfg.train.batch_slots as u64,
            cfg.env.num_uavs as u64,
            cfg.env.num_pois as u64,
        );
        let m = (n - 1).max(1);
        let (wm, wk) = (m.div_ceil(32), k.div_ceil(32));
        let host_obs = 2 * s * 4 * (2 * 5 * n + 5 * n * m + n * wm + 4 * k + n * wk);
        let e = 2 * s;
        let states = 4 * e + 16 * e * n + 8 * e * n + 8 * e * k;
        assert_eq!(
            th.upload_bytes - td.upload_bytes,
            updates * (host_obs - states) - 8 * e * k,
            "{case}: {} bytes uploaded, {} with host observations",
            td.upload_bytes,
            th.upload_bytes
        );
        check_tensors(
            &format!("{case} device vs host obs"),
            &host,
            &dev,
            &l0,
            1e-3,
        );
        assert_eq!(ld.len(), lh.len());
        // Determinism: the same update again, bit-identical.
        let (again, la, _, _) = run(true);
        assert_eq!(la, ld, "{case} losses not deterministic");
        for (a, b) in again.slots().iter().zip(dev.slots()) {
            assert!(
                a.p == b.p && a.target == b.target && a.adam.m == b.adam.m,
                "{case} not deterministic"
            );
        }
    }
}

/// PPO's fused minibatch step (`train::algo::ppo::device`: both networks' passes, the clipped surrogate's
/// and the value loss's gradients as `ppo_loss.wgsl` kernels, one submission and one readback a
/// step; the rollout's three passes in one more) against the CPU update: every tensor as above,
/// the logged losses, and its traffic: exactly one readback per minibatch step plus one for the
/// rollout's values, none by the per-pass path. Local and central value, with and without the
/// value clip, the value warm-up (value function alone) and observation normalisation are
/// fused; the anchor term takes the per-pass path for the minibatch steps (4 readbacks a step:
/// each network's forward and backward), as the whole update does without the fused state
/// (plus 3 for the rollout's passes: the count before the fused path).
#[test]
fn fused_ppo_update_matches_the_cpu_in_one_readback_per_minibatch_step() {
    let Some(ctx) =
        common::gpu("fused_ppo_update_matches_the_cpu_in_one_readback_per_minibatch_step")
    else {
        return;
    };
    let envs = 6;
    // (case, central value, value clip)
    let cases = [
        ("local", false, 0.0),
        ("central", true, 0.0),
        ("local value clip", false, 0.05),
        ("central value clip", true, 0.05),
        ("value warm-up", false, 0.05),
        ("obs_norm", false, 0.0),
        ("anchor", false, 0.0),
        ("per-pass", false, 0.0),
    ];
    for (case, central, value_clip) in cases {
        let (mut cfg, mut l0, replay, rng0) = setup(Algo::Ppo, central, envs);
        cfg.train.ppo_value_clip = value_clip;
        cfg.train.ppo_ent_coef = 0.01;
        if case == "value warm-up" {
            cfg.train.ppo_value_warmup_iters = 1;
        }
        if case == "anchor" {
            cfg.train.anchor_weight = 0.5;
            l0.anchor = Some(l0.actor.p.iter().map(|v| 0.9 * v).collect());
        }
        if case == "obs_norm" {
            fold_replay_stats(&cfg, &mut l0, &replay);
        }
        let (mut cpu, mut rc) = (l0.clone(), rng0);
        let lc = update(&cfg, &mut cpu, &replay, &mut rc, envs);
        let next_draw = rc.below(1 << 40);
        let run = |l: &mut Learner| {
            let mut r = rng0;
            l.use_device(&ctx).unwrap();
            if case == "per-pass" {
                l.fused_ppo = None;
            }
            let losses = update(&cfg, l, &replay, &mut r, envs);
            assert_eq!(next_draw, r.below(1 << 40), "{case}");
            losses
        };
        let mut gpu = l0.clone();
        let lg = run(&mut gpu);
        let steps = gpu.updates - l0.updates;
        assert_eq!(steps, cpu.updates - l0.updates);
        assert_eq!(steps, 16, "4 epochs x 4 minibatches");
        if case == "obs_norm" {
            // As DDPG's: the passes normalise explicitly, so the rule is the others' (measured
            // 1.2e-2; through the fold on raw inputs 4.0e-2). Against the per-pass device path
            // (the same network kernels; the surrogate's `exp` moved from the host into a
            // kernel, a few ULP apart): measured 4.2e-3.
            let mut passes = l0.clone();
            passes.use_device(&ctx).unwrap();
            passes.fused_ppo = None;
            update(&cfg, &mut passes, &replay, &mut rng0.clone(), envs);
            let w = check_tensors("obs_norm fused vs passes", &passes, &gpu, &l0, TOL);
            println!("obs_norm fused vs passes: worst {} at {:.2e}", w.1, w.0);
        }
        let worst = check_tensors(case, &cpu, &gpu, &l0, TOL);
        // The losses: the same host sums over the device's per-agent values (rule of the
        // DDPG test above); the clip fraction counts agents, where one agent whose ratio sits
        // at the clip boundary may flip (1 / 36 of one minibatch of 16): 2e-3 absolute.
        check_losses(case, &lc, &lg, Some(("losses/clipfrac", 2e-3)));
        let fused = gpu
            .fused_ppo
            .as_ref()
            .map_or(Default::default(), |f| f.lock().transfers);
        let passes = per_pass_readbacks(&gpu);
        println!(
            "{case}: worst tensor {} at {:.2e} of its step; fused traffic {fused:?}, per-pass readbacks {passes}; losses {:?}",
            worst.1, worst.0, lg[0]
        );
        match case {
            "anchor" => assert_eq!((fused.readbacks, passes), (1, 4 * steps), "{case}"),
            "per-pass" => assert_eq!((fused.readbacks, passes), (0, 4 * steps + 3), "{case}"),
            _ => assert_eq!((fused.readbacks, passes), (steps + 1, 0), "{case}"),
        }
        assert_eq!(gpu.transfers().unwrap().readbacks, fused.readbacks + passes);
        // Determinism: the same update on the device again, bit-identical parameters.
        let mut again = l0.clone();
        run(&mut again);
        for (a, b) in again.slots().iter().zip(gpu.slots()) {
            assert!(
                a.p == b.p && a.adam.m == b.adam.m,
                "{case} not deterministic"
            );
        }
    }
}

/// The cause of the observation-normalisation deviation, kept measured: the learner's passes of
/// a DDPG actor and critic, with replay statistics folded in, against an f64 reference of the
/// same function (`d/dtheta` of the normalised-input network). Through the fold on raw
/// observations (how the passes ran before `ObsFold::explicit`) the gradient of a nearly
/// constant feature (a neighbour's battery: mean 0.998, std at the 0.01 floor) is a small
/// difference of O(mean) terms whose rounding `1 / std` magnifies: measured 1.1e-5 (actor) and
/// 5.9e-5 (critic) of the tensor's largest entry on `enc.uav.k.weight` (CPU). With the
/// normalisation explicit, as the slots now compute, every tensor is within 1.2e-6 on the CPU
/// and on the device (measured: actor 1.17e-6 / 1.17e-6, critic 7.9e-7 / 6.9e-7; on
/// `enc.uav.k.weight` 3.7e-7 / 2.8e-7 and 6.9e-7 / 6.9e-7); asserted: 5e-6 for both, and
/// the raw-input route at least 10x worse on that tensor, or the test would not show the
/// cause.
#[test]
fn obs_norm_passes_match_an_f64_reference() {
    use acp_gpu::nn::{Obs, Workspace};
    let Some(ctx) = common::gpu("obs_norm_passes_match_an_f64_reference") else {
        return;
    };
    let envs = 6;
    let (cfg, mut l, replay, _) = setup(Algo::Ddpg, false, envs);
    fold_replay_stats(&cfg, &mut l, &replay);
    let mut b = Batch::default();
    b.sample(&replay, &Params::new(&cfg), 16, &mut SplitMix64::new(4));
    let mut dev = l.clone();
    dev.use_device(&ctx).unwrap();
    let rel = |a: &[f32], t: &[f64]| {
        let mx = t.iter().fold(1e-30f64, |a, &b| a.max(b.abs()));
        a.iter()
            .zip(t)
            .map(|(&x, &y)| (x as f64 - y).abs())
            .fold(0.0, f64::max)
            / mx
    };
    let to64 = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<f64>>();
    for (slot, dslot) in [
        (&mut l.actor, &mut dev.actor),
        (&mut l.critic, &mut dev.critic),
    ] {
        let fold = slot.fold.clone().unwrap();
        assert!(fold.explicit);
        let net = slot.net.clone();
        let bsz = b.obs.envs * b.obs.n;
        let d_out: Vec<f32> = (0..bsz * net.out_dim())
            .map(|i| ((i * 7919 % 2001) as f32 / 1000.0 - 1.0) / bsz as f32)
            .collect();
        let act = (net.act_in() > 0).then_some(&b.act[..]);
        let mut out = Vec::new();
        let mut grads = |s: &mut acp_gpu::train::agent::Slot| {
            s.forward(&b.obs, act, &mut out).unwrap();
            s.backward(&b.obs, act, &d_out, None).unwrap();
            s.grads.clone()
        };
        let (g_cpu, g_dev) = (grads(slot), grads(dslot));
        // The reference: f64 passes over the inputs the slot's passes read.
        let (theta, nobs) = slot.pass_inputs(&slot.p, &b.obs);
        let o64 = Obs::<f64>::from_view((&*nobs).into());
        let a64 = act.map(to64);
        let mut ws = Workspace::<f64>::new();
        let t64 = to64(&theta);
        net.forward(&t64, o64.view(), a64.as_deref(), &mut ws)
            .unwrap();
        let mut g_ref = vec![0f64; net.num_params()];
        net.backward(
            &t64,
            o64.view(),
            a64.as_deref(),
            &mut ws,
            &to64(&d_out),
            &mut g_ref,
            None,
        )
        .unwrap();
        // The raw-input route: `p` on raw observations, then the fold's chain rule.
        let mut ws32 = Workspace::<f32>::new();
        net.forward(&slot.p, (&b.obs).into(), act, &mut ws32)
            .unwrap();
        let mut g_raw = vec![0f32; net.num_params()];
        net.backward(
            &slot.p,
            (&b.obs).into(),
            act,
            &mut ws32,
            &d_out,
            &mut g_raw,
            None,
        )
        .unwrap();
        fold.grads_to_theta(&mut g_raw);
        let mut most = (0f64, 0f64);
        for e in &net.table.entries {
            let r = e.range();
            let (c, d) = (
                rel(&g_cpu[r.clone()], &g_ref[r.clone()]),
                rel(&g_dev[r.clone()], &g_ref[r.clone()]),
            );
            most = (most.0.max(c), most.1.max(d));
            assert!(
                c < 5e-6 && d < 5e-6,
                "{}: cpu {c:.2e} device {d:.2e}",
                e.name
            );
            if e.name.ends_with("enc.uav.k.weight") {
                let raw = rel(&g_raw[r.clone()], &g_ref[r.clone()]);
                println!(
                    "{}: explicit cpu {c:.2e} device {d:.2e}; raw-input route {raw:.2e}",
                    e.name
                );
                assert!(raw > 10.0 * c.max(d), "{}: raw route {raw:.2e}", e.name);
            }
        }
        println!(
            "{}: every tensor within {:.2e} (cpu), {:.2e} (device)",
            net.prefix, most.0, most.1
        );
    }
}

/// TRPO's grouped device passes (`train::algo::trpo::device`): the rollout's three passes in one readback;
/// the surrogate gradient with the subsample's means, the whole conjugate gradient on that
/// gradient kept on the device (its `trpo_cg_iters` Fisher-vector products and `F x`,
/// `trpo_cg.wgsl`'s f32 loop), every line-search candidate's means and the whole value
/// regression (Adam on the device, submitted once the returns are known) in one: 2 readbacks
/// an update (3 with the surrogate's own, 4 with the value regression's too, 15 before the
/// loop moved to the device, 4 + one per product).
/// Against the CPU: every tensor within the rule above, the logged losses within 1e-3 relative
/// (`charts/trpo_step` too: the line search accepts the CPU's candidate). Against the per-pass
/// device update: within the rule (the loop's sums in f32 on the device, f64 on the host);
/// with observation normalisation (an explicit fold, whose passes read `to_theta(p)`) the loop
/// stays on the host with one readback per product, and the actor is bit-identical to the
/// per-pass one (the same kernels on the same inputs); its value regression stays per-pass
/// (Adam in the normalised parametrisation on the host); without the grouped state the whole
/// update is per-pass (the count before).
#[test]
fn fused_trpo_update_matches_the_cpu_in_few_readbacks() {
    let Some(ctx) = common::gpu("fused_trpo_update_matches_the_cpu_in_few_readbacks") else {
        return;
    };
    let envs = 6;
    for case in ["fused", "obs_norm", "per-pass"] {
        let (cfg, mut l0, replay, rng0) = setup(Algo::Trpo, false, envs);
        if case == "obs_norm" {
            fold_replay_stats(&cfg, &mut l0, &replay);
        }
        let (mut cpu, mut rc) = (l0.clone(), rng0);
        let lc = update(&cfg, &mut cpu, &replay, &mut rc, envs);
        let run = |l: &mut Learner, grouped: bool| {
            let mut r = rng0;
            l.use_device(&ctx).unwrap();
            if !grouped {
                l.fused_trpo = None;
            }
            update(&cfg, l, &replay, &mut r, envs)
        };
        let mut gpu = l0.clone();
        let lg = run(&mut gpu, case != "per-pass");
        let worst = check_tensors(case, &cpu, &gpu, &l0, TOL);
        check_losses(case, &lc, &lg, None);
        let (fused, passes) = (
            gpu.fused_trpo
                .as_ref()
                .map(|f| f.lock().transfers)
                .unwrap_or_default(),
            per_pass_readbacks(&gpu),
        );
        println!("trpo {case}: worst {worst:?}; grouped {fused:?}, per-pass readbacks {passes}");
        println!(
            "trpo {case}: actor worst {:?}, losses cpu {:?} device {:?}",
            actor_worst(&cpu, &gpu, &l0),
            lc[0],
            lg[0]
        );
        // Fisher-vector products: one per CG iteration and `F x`; grouped, one readback each
        // (both KL gradients), pass by pass four (a forward and a backward at theta +- h v).
        let products = cfg.train.trpo_cg_iters as u64 + 1;
        let fvp = 4 * products;
        // The value regression's steps: epochs x minibatches of `batch_slots` records.
        let recs = (cfg.train.rollout_slots as usize * envs) as u64;
        let vf = cfg.train.trpo_vf_epochs as u64 * recs.div_ceil(cfg.train.batch_slots as u64);
        let accepted = lg[0].iter().any(|k| k.0 == "charts/trpo_step" && k.1 > 0.0);
        assert!(
            accepted,
            "the line search took no step: the case proves little"
        );
        match case {
            "fused" => assert_eq!((fused.readbacks, passes), (1, 0), "{case}"),
            "obs_norm" => assert_eq!((fused.readbacks, passes), (3 + products, 2 * vf), "{case}"),
            // 2 rollout values, 1 + 1 surrogate gradient, 1 subsample, the products, the line
            // search's theta and the candidates up to the accepted one, 2 per value step.
            _ => {
                assert_eq!(fused.readbacks, 0);
                assert!(passes >= 5 + fvp + 2 + 2 * vf, "{passes}");
            }
        }
        assert_eq!(gpu.transfers().unwrap().readbacks, fused.readbacks + passes);
        if case != "per-pass" {
            let mut per_pass = l0.clone();
            run(&mut per_pass, false);
            // The device's conjugate gradient sums in f32 (the per-pass loop in f64 on the
            // host): the same within the rule, not bit for bit.
            if case == "obs_norm" {
                assert!(
                    per_pass.actor.p == gpu.actor.p,
                    "{case}: the grouped actor differs from the per-pass one"
                );
            }
            let w = check_tensors("trpo grouped vs passes", &per_pass, &gpu, &l0, TOL);
            println!("trpo {case} vs per-pass: worst {w:?}");
        }
        // Determinism: bit-identical again.
        let mut again = l0.clone();
        run(&mut again, case != "per-pass");
        for (a, b) in again.slots().iter().zip(gpu.slots()) {
            assert!(
                a.p == b.p && a.adam.m == b.adam.m,
                "{case} not deterministic"
            );
        }
    }
}
