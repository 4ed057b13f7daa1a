//! Batch semantics: determinism, batch independence, PoI order, observations and masks.

use acp_gpu::config::Config;
use acp_gpu::env::{nbr_slots, EnvBatch, ObsBatch, POI_FEAT, UAV_FEAT};
use acp_gpu::eval::run_episodes;
use acp_gpu::policy;

fn cfg(sets: &[&str]) -> Config {
    let s: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Config::load(None, &s).expect("test config")
}

/// Plays a whole episode of `policy` on a batch with the given seeds; returns the batch.
fn play(c: &Config, pol: &str, seeds: &[u64]) -> EnvBatch {
    let mut env = EnvBatch::new(c, seeds.len());
    env.reset(seeds);
    let mut p = policy::baseline(pol).unwrap();
    p.reset(&env);
    let mut a = vec![0.0; seeds.len() * env.n() * 2];
    for _ in 0..c.env.slots {
        p.act(&env, &mut a);
        env.step(&a);
    }
    env
}

#[test]
fn same_seed_same_episode() {
    // Same seed, same backend (cpu): bit-identical results, twice in a row.
    let c = cfg(&["env.layout=uniform"]);
    for pol in ["random", "acs-first"] {
        let a = play(&c, pol, &[5, 6, 7]);
        let b = play(&c, pol, &[5, 6, 7]);
        for e in 0..3 {
            assert_eq!(a.metrics(e), b.metrics(e), "{pol} env {e}");
        }
        assert_eq!(a.x, b.x);
        assert_eq!(a.energy, b.energy);
        assert_eq!(a.cov_count, b.cov_count);
    }
}

#[test]
fn an_episode_is_the_same_alone_or_inside_a_batch_of_512() {
    // Env 37 of a 512-env batch (seeds 1000..1512, run on both cores) against seed 1037 alone.
    let c = cfg(&["env.layout=clustered"]);
    let seeds: Vec<u64> = (1000..1512).collect();
    for pol in ["random", "acs-first"] {
        let big = play(&c, pol, &seeds);
        let alone = play(&c, pol, &[1037]);
        let (n, k) = (big.n(), big.k());
        assert_eq!(big.metrics(37), alone.metrics(0), "{pol}");
        assert_eq!(&big.x[37 * n..38 * n], &alone.x[..]);
        assert_eq!(&big.poi_x[37 * k..38 * k], &alone.poi_x[..]);
        assert_eq!(&big.cov_count[37 * k..38 * k], &alone.cov_count[..]);
        // And different seeds do give different episodes.
        assert_ne!(big.metrics(37).acs, big.metrics(38).acs, "{pol}");
    }
}

#[test]
fn poi_order_does_not_change_coverage() {
    let c = cfg(&["env.layout=uniform"]);
    let mut a = EnvBatch::new(&c, 1);
    a.reset(&[3]);
    let mut b = a.clone();
    let k = a.k();
    // Reverse the PoIs of b.
    b.poi_x.reverse();
    b.poi_y.reverse();
    let mut rp = policy::baseline("random").unwrap();
    rp.reset(&a);
    let mut act = vec![0.0; a.n() * 2];
    for _ in 0..64 {
        rp.act(&a, &mut act);
        a.step(&act);
        b.step(&act);
        for kk in 0..k {
            assert_eq!(a.n_tk[kk], b.n_tk[k - 1 - kk]);
        }
        assert_eq!(a.load, b.load);
        assert_eq!(a.energy, b.energy);
    }
    assert_eq!(a.metrics(0).acs, b.metrics(0).acs);
    assert_eq!(a.metrics(0).fairness, b.metrics(0).fairness);
    // Rewards sum the same terms in another order: equal up to f32 rounding.
    for i in 0..a.n() {
        assert!((a.reward[i] - b.reward[i]).abs() <= 1e-6 * a.reward[i].abs().max(1.0));
    }
}

#[test]
fn observations_follow_the_documented_layout() {
    let c = cfg(&["env.num_uavs=3", "env.num_pois=4", "env.cells=10"]);
    let mut env = EnvBatch::new(&c, 2);
    env.reset(&[0, 1]);
    // Env 1: UAV 0 at (100, 100), UAV 1 at (400, 100) (300 m: neighbour), UAV 2 at (900, 900)
    // (far: not a neighbour of either). PoIs of the 2x2 grid: (250,250), (750,250), (250,750), (750,750).
    for (i, (x, y)) in [(100.0, 100.0), (400.0, 100.0), (900.0, 900.0)]
        .into_iter()
        .enumerate()
    {
        env.x[3 + i] = x;
        env.y[3 + i] = y;
    }
    env.energy[3 + 2] = 1.8e6;
    let mut obs = ObsBatch::new(2, 3, 4);
    env.observe(&mut obs);
    let b = 3; // env 1, UAV 0
    assert_eq!(
        &obs.self_feat[b * UAV_FEAT..(b + 1) * UAV_FEAT],
        &[1.0, 0.1, 0.1, 0.0, 0.0]
    );
    let m = nbr_slots(3);
    assert_eq!(m, 2);
    // Slots of UAV 0: j = 1, j = 2.
    assert_eq!(&obs.nbr_mask[b * m..(b + 1) * m], &[1.0, 0.0]);
    // x / L computed as x * (1 / L): equal to 1 ulp.
    let f = &obs.nbr_feat[(b * m + 1) * UAV_FEAT..(b * m + 2) * UAV_FEAT];
    for (a, e) in f.iter().zip([0.5, 0.9, 0.9, 0.0, 0.0]) {
        assert!((a - e).abs() < 1e-6, "{f:?}");
    }
    // UAV 2 (far): slots j = 0, j = 1, neither in range.
    assert_eq!(&obs.nbr_mask[(b + 2) * m..(b + 3) * m], &[0.0, 0.0]);
    // PoIs within 500 m of UAV 0 at (100,100): (250,250) 212 m yes, (750,250) 667 m no,
    // (250,750) no, (750,750) no.
    assert_eq!(&obs.poi_mask[b * 4..(b + 1) * 4], &[1.0, 0.0, 0.0, 0.0]);
    assert_eq!(
        &obs.poi_feat[4 * POI_FEAT..4 * POI_FEAT + 4],
        &[0.25, 0.25, 0.0, 0.0]
    );
    // After a slot: t/T and c_k(t), n_tk/N appear.
    env.step(&[-1.0, 0.0].repeat(6));
    env.observe(&mut obs);
    assert!((obs.self_feat[b * UAV_FEAT + 4] - 1.0 / 256.0).abs() < 1e-9);
    // PoI (250,250) is 212 m from UAV 0 and 212 m from UAV 1 at (400,100): both active? D at
    // 212 m is well under D0, so n_tk = 2, n/N = 2/3, c_k(1) = 1.
    let o = (4) * POI_FEAT;
    assert_eq!(obs.poi_feat[o + 2], 1.0);
    assert!((obs.poi_feat[o + 3] - 2.0 / 3.0).abs() < 1e-6);
    // A grounded UAV has all masks 0.
    env.energy[3] = 0.0;
    env.observe(&mut obs);
    assert_eq!(&obs.nbr_mask[b * m..(b + 1) * m], &[0.0, 0.0]);
    assert!(obs.poi_mask[b * 4..(b + 1) * 4].iter().all(|&v| v == 0.0));
    // ... and is no neighbour of UAV 1 any more.
    assert_eq!(obs.nbr_mask[(b + 1) * m], 0.0);
}

#[test]
fn single_uav_has_one_masked_neighbour_slot() {
    let c = cfg(&["env.num_uavs=1", "env.num_pois=4"]);
    let mut env = EnvBatch::new(&c, 1);
    env.reset(&[0]);
    let mut obs = ObsBatch::new(1, 1, 4);
    env.observe(&mut obs);
    assert_eq!(obs.nbr_mask, vec![0.0]);
    assert_eq!(obs.nbr_feat, vec![0.0; UAV_FEAT]);
}

#[test]
fn eval_runs_chunks_identically() {
    // 70 episodes run in two batches (64 + 6) equal the same episodes run one by one.
    let c = cfg(&["env.slots=16", "env.layout=uniform"]);
    let mut p = policy::baseline("random").unwrap();
    let all = run_episodes(&c, p.as_mut(), 70, 9, None);
    for e in [0usize, 63, 64, 69] {
        let one = run_episodes(&c, p.as_mut(), 1, 9 + e as u64, None);
        assert_eq!(all[e], one[0], "episode {e}");
    }
}
