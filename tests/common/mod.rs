//! Shared test helpers: GPU gating and seeded random states.
//!
//! [`gpu`] returns a context on any adapter (lavapipe included). With no adapter it prints why
//! and returns `None` (the test then skips), unless `ACP_REQUIRE_GPU=1`, where it panics so CI
//! cannot pass without running the shaders.
#![allow(dead_code)]

pub mod cli;

use acp_gpu::gpu::{AdapterPref, GpuContext};
use std::sync::OnceLock;

/// One context per test binary (tests in a binary run on threads; the device is shared).
pub fn gpu(test: &str) -> Option<GpuContext> {
    static CTX: OnceLock<Result<GpuContext, String>> = OnceLock::new();
    let r =
        CTX.get_or_init(|| GpuContext::new(AdapterPref::AllowSoftware).map_err(|e| e.to_string()));
    match r {
        Ok(c) => Some(c.clone()),
        Err(e) => {
            if std::env::var("ACP_REQUIRE_GPU").as_deref() == Ok("1") {
                panic!("{test}: ACP_REQUIRE_GPU=1 but no GPU adapter: {e}");
            }
            eprintln!(
                "SKIPPED {test}: no GPU adapter ({e}); set ACP_REQUIRE_GPU=1 to fail instead"
            );
            None
        }
    }
}

/// `|a - b| <= abs + rel * max(|a|, |b|)`; NaN and infinities must match exactly.
pub fn close(a: f32, b: f32, rel: f32, abs: f32) -> bool {
    if a == b {
        return true;
    }
    if !a.is_finite() || !b.is_finite() {
        return false;
    }
    (a - b).abs() <= abs + rel * a.abs().max(b.abs())
}

/// A kernel-vs-twin test's tally per entry point: (bit-identical entries, entries, worst
/// relative deviation).
pub type TwinStats = std::collections::BTreeMap<&'static str, (usize, usize, f32)>;

/// Asserts every entry of `got` within [`close`]`(.., rel, abs)` of its twin's `want` (`what`
/// names the case in the message) and tallies them under `entry`.
pub fn check_twin(
    stats: &mut TwinStats,
    (entry, what): (&'static str, &str),
    got: &[f32],
    want: &[f32],
    (rel, abs): (f32, f32),
) {
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        assert!(close(g, w, rel, abs), "{what}[{i}] {g} vs {w}");
        let st = stats.entry(entry).or_default();
        st.0 += usize::from(g.to_bits() == w.to_bits());
        st.1 += 1;
        st.2 = st.2.max((g - w).abs() / w.abs().max(1e-6));
    }
}

/// Prints the tally and, on lavapipe (which contracts no `a * b + c` and rounds its division
/// and sqrt correctly), asserts every entry point bit-identical to its twin but those `exempt`
/// names (WGSL's `exp` against Rust's).
pub fn report_twins(ctx: &GpuContext, stats: &TwinStats, exempt: impl Fn(&str) -> bool) {
    for (e, (exact, total, worst)) in stats {
        println!("{e}: {exact} of {total} entries bit-identical, worst relative {worst:.2e}");
        if ctx.info.name.contains("llvmpipe") && !exempt(e) {
            assert_eq!(exact, total, "{e}: bit-identical to its twin on lavapipe");
        }
    }
}

use acp_gpu::config::{Config, Layout};
use acp_gpu::env::{EnvBatch, EnvView, Params};
use rand::{Rng, SeedableRng};

/// The sizes of issue 3 that the equivalence tests run: `(E, N, K)`, the full product of
/// E in {1, 3, 64, 517}, N in {1, 2, 6, 13}, K in {1, 25, 100, 257} (awkward sizes: none of the
/// thread counts is a multiple of the workgroup size for E = 3 or 517). About 5 M links in all,
/// under a second per kernel on lavapipe.
pub fn sizes() -> Vec<(usize, usize, usize)> {
    let mut v = Vec::new();
    for e in [1, 3, 64, 517] {
        for n in [1, 2, 6, 13] {
            for k in [1, 25, 100, 257] {
                v.push((e, n, k));
            }
        }
    }
    v
}

/// Config with N UAVs and K PoIs placed uniformly (K need not be a square).
pub fn config(n: usize, k: usize) -> Config {
    let mut cfg = Config::default();
    cfg.env.num_uavs = n as u32;
    cfg.env.num_pois = k as u32;
    cfg.env.layout = Layout::Uniform;
    cfg.validate().expect("test config");
    cfg
}

/// A seeded random mid-episode state: UAVs anywhere, ~10% exactly on the border, ~10% on top of
/// another UAV, ~15% with zero energy, ~10% with so little energy they deplete this slot; random
/// coverage counts and last-slot flags. `active` / `n_tk` are made consistent by the CPU
/// `poi_links`.
pub fn random_state(n: usize, k: usize, envs: usize, seed: u64) -> EnvBatch {
    random_state_cfg(&config(n, k), envs, seed)
}

/// [`random_state`] of a given config.
pub fn random_state_cfg(cfg: &Config, envs: usize, seed: u64) -> EnvBatch {
    let (n, k) = (cfg.env.num_uavs as usize, cfg.env.num_pois as usize);
    let mut b = EnvBatch::new(cfg, envs);
    let seeds: Vec<u64> = (0..envs as u64).map(|e| seed * 1000 + e).collect();
    b.reset(&seeds);
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let side = b.p.side;
    let e_max = b.p.e_max;
    let t = rng.random_range(1..b.p.slots);
    b.t = t;
    for e in 0..envs {
        for i in 0..n {
            let u = e * n + i;
            let r: f32 = rng.random();
            let (x, y) = if r < 0.1 {
                let edge = [0.0, side][rng.random_range(0..2)];
                if rng.random::<bool>() {
                    (edge, rng.random_range(0.0..=side))
                } else {
                    (rng.random_range(0.0..=side), edge)
                }
            } else if r < 0.2 && i > 0 {
                let j = e * n + rng.random_range(0..i);
                (b.x[j], b.y[j])
            } else {
                (rng.random_range(0.0..=side), rng.random_range(0.0..=side))
            };
            b.x[u] = x;
            b.y[u] = y;
            let q: f32 = rng.random();
            b.energy[u] = if q < 0.15 {
                0.0
            } else if q < 0.25 {
                rng.random_range(1.0..2000.0)
            } else {
                rng.random_range(0.0..e_max)
            };
            b.v[u] = rng.random_range(0.0..=b.p.v_max);
            b.omega[u] = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
            b.chi[u] = rng.random_range(0..2);
            b.energy_used[u] = e_max - b.energy[u];
        }
        for kk in 0..k {
            b.cov_count[e * k + kk] = rng.random_range(0..t);
        }
        b.ep_return[e] = rng.random_range(-10.0..10.0);
        b.ep_out_of_area[e] = rng.random_range(0..5);
    }
    for e in 0..envs {
        with_view(&mut b, e, acp_gpu::env::poi_links);
    }
    b
}

/// Random actions `[E, N, 2]`, ~10% exactly at +-1 and ~5% outside [-1, 1] (clamped).
pub fn random_actions(len: usize, seed: u64) -> Vec<f32> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0xac7);
    (0..len)
        .map(|_| {
            let r: f32 = rng.random();
            if r < 0.1 {
                [-1.0, 1.0][rng.random_range(0..2)]
            } else if r < 0.15 {
                rng.random_range(-3.0..3.0)
            } else {
                rng.random_range(-1.0..=1.0)
            }
        })
        .collect()
}

/// Runs a CPU stage function on env `e` of `b`.
pub fn with_view(b: &mut EnvBatch, e: usize, f: impl FnOnce(&Params, &mut EnvView)) {
    let (n, k) = (b.p.n, b.p.k);
    let rn = e * n..(e + 1) * n;
    let rk = e * k..(e + 1) * k;
    let mut v = EnvView {
        poi_x: &b.poi_x[rk.clone()],
        poi_y: &b.poi_y[rk.clone()],
        n_tk: &mut b.n_tk[rk.clone()],
        cov_count: &mut b.cov_count[rk],
        active: &mut b.active[e * k * n..(e + 1) * k * n],
        x: &mut b.x[rn.clone()],
        y: &mut b.y[rn.clone()],
        energy: &mut b.energy[rn.clone()],
        v: &mut b.v[rn.clone()],
        omega: &mut b.omega[rn.clone()],
        chi: &mut b.chi[rn.clone()],
        lost: &mut b.lost[rn.clone()],
        depleted: &mut b.depleted[rn.clone()],
        load: &mut b.load[rn.clone()],
        nbrs: &mut b.nbrs[rn.clone()],
        share: &mut b.share[rn.clone()],
        reward: &mut b.reward[rn.clone()],
        energy_used: &mut b.energy_used[rn],
        fairness_t: &mut b.fairness_t[e],
        ep_return: &mut b.ep_return[e],
        ep_out_of_area: &mut b.ep_out_of_area[e],
        ep_lost: &mut b.ep_lost[e],
        ep_depleted: &mut b.ep_depleted[e],
    };
    f(&b.p, &mut v);
}

/// Asserts `close` element-wise, naming the first bad index.
#[track_caller]
pub fn assert_close(what: &str, gpu: &[f32], cpu: &[f32], rel: f32, abs: f32) {
    assert_eq!(gpu.len(), cpu.len(), "{what}: lengths");
    let bad: Vec<usize> = (0..gpu.len())
        .filter(|&i| !close(gpu[i], cpu[i], rel, abs))
        .collect();
    if let Some(&i) = bad.first() {
        panic!(
            "{what}: {} of {} differ beyond rel {rel} / abs {abs}; first at {i}: gpu {} cpu {}",
            bad.len(),
            gpu.len(),
            gpu[i],
            cpu[i]
        );
    }
}

/// Asserts exact equality element-wise, naming the first bad index.
#[track_caller]
pub fn assert_exact(what: &str, gpu: &[u32], cpu: &[u32]) {
    assert_eq!(gpu.len(), cpu.len(), "{what}: lengths");
    if let Some(i) = (0..gpu.len()).find(|&i| gpu[i] != cpu[i]) {
        let n = (0..gpu.len()).filter(|&i| gpu[i] != cpu[i]).count();
        panic!(
            "{what}: {n} of {} differ; first at {i}: gpu {} cpu {}",
            gpu.len(),
            gpu[i],
            cpu[i]
        );
    }
}
