//! The learner's minibatch observations built on the device (`GpuEnv::replay_batch`: the sampled
//! slots' compact states uploaded, `shaders/observe_env.wgsl` with each env at its own slot
//! index and PoI layout) against the host's (`Replay::build_obs`, `env::observe_env`): features
//! within 2.5 ULP (WGSL division, as `tests/observe_env_matches_cpu.rs`), masks exactly. Replays
//! of several episodes (so the sampled slots differ in `t` and in layout), one-step and n-step
//! next states, grid and random layouts, N = 1 (the padded neighbour slot) to 13, and UAVs with
//! empty batteries. Bad shapes are errors.

mod common;
use acp_gpu::config::Layout;
use acp_gpu::env::slot_state::SlotBatch;
use acp_gpu::env::{nbr_slots, observe_env, EnvBatch, ObsBatch, Params};
use acp_gpu::gpu::GpuEnv;
use acp_gpu::train::batch::Batch;
use acp_gpu::train::replay::Replay;
use acp_gpu::train::rng::SplitMix64;
use common::*;

/// A replay of `envs` envs over 2.5 episodes of 8 slots (random policy).
fn replay(cfg: &acp_gpu::config::Config, envs: usize) -> Replay {
    let (n, k) = (cfg.env.num_uavs as usize, cfg.env.num_pois as usize);
    let mut env = EnvBatch::new(cfg, envs);
    let mut r = Replay::with_bytes(n, k, 1 << 24, envs).unwrap();
    let mut pol = acp_gpu::policy::baseline("random").unwrap();
    let mut a = vec![0f32; envs * n * 2];
    for slot in 0..20u64 {
        if slot % 8 == 0 {
            env.reset(&(0..envs as u64).map(|e| 100 * slot + e).collect::<Vec<_>>());
            pol.reset(&env);
        }
        pol.act(&env, &mut a);
        let base = r.begin_slot(&env);
        env.step(&a);
        r.end_slot(&env, base, &a);
    }
    r
}

/// `env::observe_env` on every env of `s` (the CPU twin of the device's observation).
fn host_obs(p: &Params, s: &SlotBatch) -> ObsBatch {
    let (n, k) = (s.n, s.k);
    let nb = nbr_slots(n);
    let mut o = ObsBatch::new(s.envs, n, k);
    for e in 0..s.envs {
        let (un, pk) = (e * n..(e + 1) * n, e * k..(e + 1) * k);
        observe_env(
            p,
            s.t[e],
            &s.x[un.clone()],
            &s.y[un.clone()],
            &s.energy[un.clone()],
            &s.chi[un.clone()],
            &s.poi_x[pk.clone()],
            &s.poi_y[pk.clone()],
            &s.cov_count[pk.clone()],
            &s.n_tk[pk.clone()],
            &mut o.self_feat[e * n * 5..(e + 1) * n * 5],
            &mut o.nbr_feat[e * n * nb * 5..(e + 1) * n * nb * 5],
            &mut o.nbr_mask[e * n * nb..(e + 1) * n * nb],
            &mut o.poi_feat[e * k * 4..(e + 1) * k * 4],
            &mut o.poi_mask[e * n * k..(e + 1) * n * k],
        );
    }
    o
}

/// Envs `e0 .. e0 + envs` of `o`.
fn part(o: &ObsBatch, e0: usize, envs: usize) -> ObsBatch {
    let (n, k) = (o.n, o.k);
    let nb = nbr_slots(n);
    let mut p = ObsBatch::new(envs, n, k);
    let r = |w: usize| e0 * w..(e0 + envs) * w;
    p.self_feat.copy_from_slice(&o.self_feat[r(n * 5)]);
    p.nbr_feat.copy_from_slice(&o.nbr_feat[r(n * nb * 5)]);
    p.nbr_mask.copy_from_slice(&o.nbr_mask[r(n * nb)]);
    p.poi_feat.copy_from_slice(&o.poi_feat[r(k * 4)]);
    p.poi_mask.copy_from_slice(&o.poi_mask[r(n * k)]);
    p
}

/// Bit-identical observations.
fn assert_same(what: &str, a: &ObsBatch, b: &ObsBatch) {
    assert_eq!(a.self_feat, b.self_feat, "{what} self_feat");
    assert_eq!(a.nbr_feat, b.nbr_feat, "{what} nbr_feat");
    assert_eq!(a.nbr_mask, b.nbr_mask, "{what} nbr_mask");
    assert_eq!(a.poi_feat, b.poi_feat, "{what} poi_feat");
    assert_eq!(a.poi_mask, b.poi_mask, "{what} poi_mask");
}

/// Features within 2.5 ULP, masks exact; returns the features that are not bit-identical.
fn compare(what: &str, dev: &ObsBatch, host: &ObsBatch) -> usize {
    // Features are one division or one multiply by a reciprocal: 2.5 ULP -> 1e-6 relative.
    assert_close(
        &format!("{what} self_feat"),
        &dev.self_feat,
        &host.self_feat,
        1e-6,
        0.0,
    );
    assert_close(
        &format!("{what} nbr_feat"),
        &dev.nbr_feat,
        &host.nbr_feat,
        1e-6,
        0.0,
    );
    assert_close(
        &format!("{what} poi_feat"),
        &dev.poi_feat,
        &host.poi_feat,
        1e-6,
        0.0,
    );
    // Masks compare one squared distance with r_comm^2: exact.
    assert_eq!(dev.nbr_mask, host.nbr_mask, "{what} nbr_mask");
    assert_eq!(dev.poi_mask, host.poi_mask, "{what} poi_mask");
    let diff = |a: &[f32], b: &[f32]| {
        a.iter()
            .zip(b)
            .filter(|(x, y)| x.to_bits() != y.to_bits())
            .count()
    };
    diff(&dev.self_feat, &host.self_feat)
        + diff(&dev.nbr_feat, &host.nbr_feat)
        + diff(&dev.poi_feat, &host.poi_feat)
}

#[test]
fn replay_slots_observed_on_the_device_match_the_host() {
    let Some(ctx) = gpu("replay_slots_observed_on_the_device_match_the_host") else {
        return;
    };
    let (mut features, mut differ, mut ts, mut dead) = (0usize, 0usize, Vec::new(), 0usize);
    // (N, K, layout, sampled slots, n-step)
    let cases = [
        (1, 25, Layout::Uniform, 5, 1),
        (3, 25, Layout::Grid, 16, 1),
        (3, 25, Layout::Grid, 16, 3),
        (6, 100, Layout::Clustered, 7, 1),
        (13, 257, Layout::Uniform, 3, 2),
    ];
    for (case, &(n, k, layout, slots, steps)) in cases.iter().enumerate() {
        let mut cfg = config(n, k);
        cfg.env.layout = layout;
        if layout == Layout::Grid {
            cfg.env.cells = 5;
        }
        cfg.env.slots = 8;
        cfg.validate().unwrap();
        let p = Params::new(&cfg);
        let envs = 3;
        let r = replay(&cfg, envs);
        // The host's batch, then the same draws for the device's states.
        let mut host = Batch::default();
        host.sample_n(
            &r,
            &p,
            slots,
            (steps, envs, 0.9),
            &mut SplitMix64::new(7 + case as u64),
        );
        let mut dev = Batch::default();
        dev.device_obs = true;
        dev.sample_n(
            &r,
            &p,
            slots,
            (steps, envs, 0.9),
            &mut SplitMix64::new(7 + case as u64),
        );
        assert!(!dev.has_host_obs() && host.has_host_obs());
        assert_eq!(
            (dev.rew.clone(), dev.done.clone()),
            (host.rew.clone(), host.done.clone())
        );
        let mut states = dev.states.clone();
        assert_eq!(states.envs, 2 * slots);
        // The compact states give the host's own observations exactly (the same function).
        let twin = host_obs(&p, &states);
        assert_same(
            &format!("case {case}: s"),
            &part(&twin, 0, slots),
            &host.obs,
        );
        assert_same(
            &format!("case {case}: s'"),
            &part(&twin, slots, slots),
            &host.next,
        );
        ts.extend_from_slice(&states.t);
        let mut g = GpuEnv::replay_batch(&ctx, &cfg, 2 * slots).unwrap();
        for round in 0..3 {
            if round == 2 {
                // Another layout (mirrored): uploaded again, not the cached one observed.
                for x in states.poi_x.iter_mut() {
                    *x = p.side - *x;
                }
            }
            if round == 1 {
                // Empty batteries: such a UAV neither sees nor is seen.
                for (i, e) in states.energy.iter_mut().enumerate() {
                    if i % 3 == 1 {
                        *e = 0.0;
                        dead += 1;
                    }
                }
            }
            let before = g.transfers();
            g.upload_slots(&states).unwrap();
            let up = g.transfers();
            // The PoI layouts go up when they change: round 1's are on the device already.
            let want = if round == 1 { 7 } else { 8 };
            assert_eq!(up.uploads - before.uploads, want, "{up:?}");
            g.observe().unwrap();
            let mut o = ObsBatch::new(2 * slots, n, k);
            o.nbr_mask.fill(7.0);
            o.poi_mask.fill(7.0);
            g.download_obs(&mut o).unwrap();
            let want = host_obs(&p, &states);
            let what = format!("case {case} (N={n} K={k} {layout:?}, {steps}-step) round {round}");
            differ += compare(&what, &o, &want);
            features += o.self_feat.len() + o.nbr_feat.len() + o.poi_feat.len();
        }
    }
    ts.sort_unstable();
    ts.dedup();
    // Sampled slots at several clocks (per-env t is read, not one batch clock), s' at t + 1.
    assert!(ts.len() >= 5, "slot indices {ts:?}");
    assert!(dead > 0);
    println!("{differ} of {features} features not bit-identical; slot indices {ts:?}");
}

#[test]
fn replay_batch_refuses_bad_states() {
    let Some(ctx) = gpu("replay_batch_refuses_bad_states") else {
        return;
    };
    let cfg = config(3, 25);
    let mut g = GpuEnv::replay_batch(&ctx, &cfg, 4).unwrap();
    let mut s = SlotBatch::default();
    // Wrong batch size, wrong N, inconsistent arrays: errors naming the shapes, no panic.
    s.ensure(3, 3, 25);
    assert!(g
        .upload_slots(&s)
        .unwrap_err()
        .to_string()
        .contains("3 envs"));
    s.ensure(4, 2, 25);
    assert!(g.upload_slots(&s).is_err());
    s.ensure(4, 3, 25);
    s.x.pop();
    assert!(g
        .upload_slots(&s)
        .unwrap_err()
        .to_string()
        .contains("consistent: false"));
    s.ensure(4, 3, 24);
    s.ensure(4, 3, 25);
    assert!(g.upload_slots(&s).is_ok());
    // An env of its own episodes has one clock: it takes no replay states.
    let mut plain = GpuEnv::new(&ctx, &cfg, 4).unwrap();
    assert!(plain
        .upload_slots(&s)
        .unwrap_err()
        .to_string()
        .contains("replay_batch"));
    // The replay's side: next slots that do not match, or outside the ring.
    let p = Params::new(&cfg);
    let r = replay(&cfg, 2);
    let mut scratch = Default::default();
    assert!(r
        .slot_batch(&p, (&[0, 1], &[0]), &mut s, &mut scratch)
        .is_err());
    assert!(r
        .slot_batch(&p, (&[0], &[r.cap]), &mut s, &mut scratch)
        .is_err());
}
