//! CPU network throughput for `acp-gpu bench nn` (DESIGN.md section 6): actor forward, actor
//! forward+backward, critic forward+backward, as JSON lines.
//!
//! Every entity is valid in the benchmark batch (5 neighbours, 100 PoIs for the paper sizes):
//! the worst case for this implementation, which skips masked entities.
//!
//! FLOP convention (`docs/MODEL.md`, "FLOPs per agent"): `gflops` counts the *standard*
//! formulation (per-entity keys/values, PoI keys/values once per env, 2 FLOPs per
//! multiply-add, backward = 2 x forward), the count a PyTorch implementation performs, so the
//! figure compares with PyTorch's; `gflops_executed` counts what this implementation executes.

use super::{Arch, Net, NetConfig, NetKind, NnError, Obs, Workspace};
use crate::env::{POI_FEAT, UAV_FEAT};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::time::Instant;

/// FLOPs of one agent's forward pass, all entities valid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Flops {
    /// Standard formulation (see the module doc).
    pub nominal: f64,
    /// This implementation (attention evaluated in entity-feature space).
    pub executed: f64,
}

/// Forward FLOPs per agent of `net`; forward+backward is counted as 3 x this.
pub fn forward_flops(net: &Net) -> Flops {
    let c = &net.cfg;
    let (d, h, hid) = (c.d_model as f64, c.heads as f64, c.hidden as f64);
    let (m, k, n) = (c.nbr_slots() as f64, c.pois as f64, c.n_uavs as f64);
    let head = 2.0 * (net.z_dim() + net.act_in()) as f64 * hid + 2.0 * hid * net.out_dim() as f64;
    let (nominal, executed) = match c.arch {
        Arch::Transformer => {
            let qs = 2.0 * 2.0 * UAV_FEAT as f64 * d;
            // (entities, features, agents sharing the key/value projections)
            let types = [(m, UAV_FEAT as f64, 1.0), (k, POI_FEAT as f64, n)];
            let mut nom = qs;
            let mut exe = qs;
            for (ne, de, share) in types {
                nom += 2.0 * 2.0 * ne * de * d / share + 2.0 * 2.0 * ne * d + 2.0 * d * d;
                exe += 2.0 * 2.0 * d * de + 2.0 * 2.0 * h * ne * de + 2.0 * d * d;
            }
            (nom, exe)
        }
        Arch::Mlp => {
            let f = 2.0 * c.flat_obs_len() as f64 * hid;
            (f, f)
        }
    };
    Flops {
        nominal: nominal + head,
        executed: executed + head,
    }
}

/// A benchmark batch: `envs * n_uavs` agents, every entity valid, seeded random features.
pub fn bench_obs(envs: usize, n_uavs: usize, pois: usize, seed: u64) -> Obs<f32> {
    let mut rng = StdRng::seed_from_u64(seed);
    Obs::random(envs, n_uavs, pois, 1.0, &mut rng)
}

fn time_it(min_secs: f64, mut f: impl FnMut() -> Result<(), NnError>) -> Result<f64, NnError> {
    f()?; // warm-up: sizes the workspace, faults the pages in
    let start = Instant::now();
    let mut iters = 0u32;
    while iters < 3 || start.elapsed().as_secs_f64() < min_secs {
        f()?;
        iters += 1;
    }
    Ok(start.elapsed().as_secs_f64() / iters as f64)
}

/// One `bench nn` measurement, printed as a JSON line (`"bench": "nn"` first).
#[derive(Debug, Clone, serde::Serialize)]
pub struct NnBenchLine<'a> {
    pub backend: &'a str,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub adapter: Option<String>,
    pub arch: &'a str,
    pub pass: &'a str,
    pub agents: usize,
    pub uav_nbrs: usize,
    pub pois: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub threads: Option<usize>,
    pub agents_per_s: f64,
    pub gflops: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gflops_executed: Option<f64>,
}

impl NnBenchLine<'_> {
    /// The JSON line, `{"bench":"nn",...}`.
    pub fn to_json(&self) -> String {
        #[derive(serde::Serialize)]
        struct Tagged<'a, 'b> {
            bench: &'static str,
            #[serde(flatten)]
            line: &'b NnBenchLine<'a>,
        }
        // Serialising plain fields cannot fail.
        serde_json::to_string(&Tagged {
            bench: "nn",
            line: self,
        })
        .unwrap_or_default()
    }
}

/// `v` rounded to 3 decimals (the printed precision of GFLOP/s).
pub fn milli(v: f64) -> f64 {
    (v * 1e3).round() / 1e3
}

/// Runs the three CPU passes on `envs` envs of `n_uavs` UAVs and `pois` PoIs, each for at least
/// `min_secs`, and returns one JSON line per pass.
pub fn bench_nn_cpu(
    arch: Arch,
    envs: usize,
    n_uavs: usize,
    pois: usize,
    min_secs: f64,
) -> Result<Vec<String>, NnError> {
    let cfg = NetConfig::paper(arch, n_uavs, pois);
    let actor = Net::actor(&cfg)?;
    let critic = Net::new(&cfg, NetKind::Critic, "critic")?;
    let mut rng = StdRng::seed_from_u64(7);
    let pa: Vec<f32> = actor.init_params(&mut rng);
    let pc: Vec<f32> = critic.init_params(&mut rng);
    let obs = bench_obs(envs, n_uavs, pois, 11);
    let b = obs.envs * obs.n;
    let actions: Vec<f32> = (0..b * 2).map(|_| rng.random_range(-1.0..1.0)).collect();
    let ones_a = vec![1.0f32; b * 2];
    let ones_c = vec![1.0f32; b];
    let mut ga = vec![0.0; actor.num_params()];
    let mut gc = vec![0.0; critic.num_params()];
    let mut da = vec![0.0; b * 2];
    let mut wa = Workspace::new();
    let mut wc = Workspace::new();

    let t_fwd = time_it(min_secs, || {
        actor.forward(&pa, obs.view(), None, &mut wa).map(|_| ())
    })?;
    let t_fb = time_it(min_secs, || {
        actor.forward(&pa, obs.view(), None, &mut wa)?;
        actor.backward(&pa, obs.view(), None, &mut wa, &ones_a, &mut ga, None)
    })?;
    let t_cfb = time_it(min_secs, || {
        critic.forward(&pc, obs.view(), Some(&actions), &mut wc)?;
        critic.backward(
            &pc,
            obs.view(),
            Some(&actions),
            &mut wc,
            &ones_c,
            &mut gc,
            Some(&mut da),
        )
    })?;
    let fa = forward_flops(&actor);
    let fc = forward_flops(&critic);
    let line = |pass: &str, secs: f64, fl: Flops, mult: f64| {
        let aps = b as f64 / secs;
        NnBenchLine {
            backend: "cpu",
            adapter: None,
            arch: arch.name(),
            pass,
            agents: b,
            uav_nbrs: cfg.nbr_slots(),
            pois,
            threads: Some(rayon::current_num_threads()),
            agents_per_s: aps.round(),
            gflops: milli(aps * fl.nominal * mult * 1e-9),
            gflops_executed: Some(milli(aps * fl.executed * mult * 1e-9)),
        }
        .to_json()
    };
    Ok(vec![
        line("actor_fwd", t_fwd, fa, 1.0),
        line("actor_fwd_bwd", t_fb, fa, 3.0),
        line("critic_fwd_bwd", t_cfb, fc, 3.0),
    ])
}
