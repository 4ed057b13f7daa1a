//! The data of one episode as the viewer plays it, slot by slot, re-derived in Rust from an eval
//! run directory: `report::render::load_episode` reads and checks the files (the same reader as
//! the Fig. 9 map), then every recorded slot goes through `EnvBatch::replay_slot`, i.e. the env's
//! own link, energy and reward stages, at the recorded hover positions. That yields what
//! `trajectory.jsonl` does not store (which UAV covers which PoI, lost links, depletions, the
//! UAV-UAV links within `r_comm`) and checks what it does store (`n_tk`, energy, rewards).
//! ACS(t) and fairness(t) are `EnvBatch::metrics` after each slot, so the last slot's numbers
//! are those of `metrics.json` (exactly, for a run evaluated on the CPU).
//!
//! The JSON is compact for large episodes (N = 24, K = 400, 200 slots): positions in tenths of a
//! metre and energies in hectojoules as integers, per-slot PoI links and flags as short strings.

use crate::report::attention::{replay, AttentionError};
use crate::report::render::{load_episode, RunEpisode, TrajUav};
use serde::Serialize;
use std::path::Path;

/// One UAV's attention at every slot, as the page draws it (mean over heads, in thousandths).
#[derive(Debug, Clone, Serialize)]
pub struct AttentionTrack {
    /// `poi[t - 1]`: `"k:w k:w ..."` pairs (base 36 PoI index, weight in 1/1000) of the decision
    /// of slot `t`, weights that round to 0 left out.
    pub poi: Vec<String>,
    /// `uav[t - 1]`: the same over the other UAVs (their indices).
    pub uav: Vec<String>,
}

/// Everything the page draws of one episode.
#[derive(Debug, Clone, Serialize)]
pub struct EpisodeView {
    pub run: String,
    pub policy: String,
    pub episode: usize,
    pub seed: u64,
    pub n: usize,
    pub k: usize,
    pub slots: u32,
    pub side: f32,
    pub r_comm: f32,
    pub r_cov: f32,
    pub e_max_j: f32,
    /// PoI positions, flat `[x0, y0, x1, ...]` in 0.1 m.
    pub pois: Vec<i32>,
    /// `pos[t]`, t = 0 (start) ..= T: flat `[x, y]` per UAV in 0.1 m.
    pub pos: Vec<Vec<i32>>,
    /// `energy[t]`: energy left per UAV in hJ (100 J).
    pub energy: Vec<Vec<i32>>,
    /// `links[t - 1]`: per PoI the UAVs with an active link (base 36 digits), PoIs separated by
    /// `,`; the digit count of PoI k is its `n_tk`.
    pub links: Vec<String>,
    /// `uav_links[t - 1]`: pairs `[i, j, i, j, ...]` of alive UAVs within `r_comm` at the hover.
    pub uav_links: Vec<Vec<u16>>,
    /// `flags[t - 1]`: one digit per UAV, bit 0 border clamp (`chi`), bit 1 lost link, bit 2
    /// battery ran out in this slot.
    pub flags: Vec<String>,
    /// ACS(t), fairness(t) for t = 0..=T (0 at t = 0).
    pub acs: Vec<f32>,
    pub fairness: Vec<f32>,
    /// Team reward (sum over UAVs, eq. 8) of slot t, t = 0..=T (0 at t = 0).
    pub reward: Vec<f32>,
    /// The episode's entry of `metrics.json`, as written there.
    pub summary: serde_json::Value,
    /// Slots where the re-derived `n_tk`, energy or rewards differ from the trajectory's (0 for
    /// a run evaluated on the CPU; a GPU run's f32 maths may flip a link at a threshold).
    pub mismatched_slots: u32,
    /// Per UAV, for a learned actor with attention (else empty).
    pub attention: Vec<AttentionTrack>,
}

/// Tenths of a metre as an integer (positions are within the area, a few km at most).
fn dm(v: f32) -> i32 {
    (v * 10.0).round() as i32
}

fn digit(d: usize) -> char {
    char::from_digit(d as u32 % 36, 36).unwrap_or('?')
}

/// Re-derives episode `episode` of the eval run `run_dir`; with `policy` (a learned actor with
/// attention, the run's own) also every UAV's attention at every slot.
pub fn build(
    run_dir: &Path,
    episode: usize,
    policy: Option<&Path>,
) -> Result<EpisodeView, AttentionError> {
    let run = load_episode(run_dir, episode)?;
    let attention = match policy {
        Some(p) => attention_tracks(&run, p)?,
        None => Vec::new(),
    };
    let mut view = from_run(run_dir, run);
    view.attention = attention;
    Ok(view)
}

/// Every UAV's attention at every slot: the actor re-played on the episode and checked against
/// its trajectory ([`crate::report::attention::replay`]), in the page's compact form.
fn attention_tracks(
    run: &RunEpisode,
    policy: &Path,
) -> Result<Vec<AttentionTrack>, AttentionError> {
    let n = run.env.n();
    let paths: Vec<Vec<[f32; 2]>> = (0..n)
        .map(|i| {
            std::iter::once([run.env.x[i], run.env.y[i]])
                .chain(run.rows.iter().map(|r| [r.uavs[i].x, r.uavs[i].y]))
                .collect()
        })
        .collect();
    let agents: Vec<usize> = (0..n).collect();
    let want: Vec<u32> = (1..=run.config.env.slots).collect();
    let got = replay(
        &run.config,
        run.seed,
        &paths,
        (policy, run.safety_margin),
        &agents,
        &want,
    )?;
    let milli = |w: f32| (w * 1000.0).round() as u32;
    Ok(got
        .into_iter()
        .map(|slots| AttentionTrack {
            poi: slots
                .iter()
                .map(|s| {
                    let pairs: Vec<String> = s
                        .poi_mean
                        .iter()
                        .enumerate()
                        .filter(|(_, &w)| milli(w) > 0)
                        .map(|(j, &w)| format!("{}:{}", radix36(j), milli(w)))
                        .collect();
                    pairs.join(" ")
                })
                .collect(),
            uav: slots
                .iter()
                .map(|s| {
                    let pairs: Vec<String> = s
                        .uav_mean
                        .iter()
                        .enumerate()
                        .filter_map(|(j, w)| w.map(|w| (j, w)))
                        .filter(|&(_, w)| milli(w) > 0)
                        .map(|(j, w)| format!("{}:{}", radix36(j), milli(w)))
                        .collect();
                    pairs.join(" ")
                })
                .collect(),
        })
        .collect())
}

/// `j` in base 36 (PoI indices up to a few thousand: 1-3 digits).
fn radix36(mut j: usize) -> String {
    let mut d = Vec::new();
    loop {
        d.push(digit(j % 36));
        j /= 36;
        if j == 0 {
            break;
        }
    }
    d.iter().rev().collect()
}

/// As [`build`], from an episode already read.
pub fn from_run(run_dir: &Path, run: RunEpisode) -> EpisodeView {
    let RunEpisode {
        config,
        policy,
        episode,
        seed,
        metrics,
        mut env,
        rows,
        ..
    } = run;
    let (n, k) = (env.n(), env.k());
    let p = env.p.clone();
    let pois = (0..k)
        .flat_map(|j| [dm(env.poi_x[j]), dm(env.poi_y[j])])
        .collect();
    let flat = |env: &crate::env::EnvBatch| -> Vec<i32> {
        (0..n).flat_map(|i| [dm(env.x[i]), dm(env.y[i])]).collect()
    };
    let hj = |e: &[f32]| -> Vec<i32> { e.iter().map(|&v| (v / 100.0).round() as i32).collect() };
    let mut pos = vec![flat(&env)];
    let mut energy = vec![hj(&env.energy)];
    let (mut links, mut uav_links, mut flags) = (Vec::new(), Vec::new(), Vec::new());
    let (mut acs, mut fairness, mut reward) = (vec![0f32], vec![0f32], vec![0f32]);
    let mut mismatched_slots = 0u32;
    for row in &rows {
        let col = |f: fn(&TrajUav) -> f32| -> Vec<f32> { row.uavs.iter().map(f).collect() };
        let (x, y) = (col(|u| u.x), col(|u| u.y));
        let (v, w) = (col(|u| u.v), col(|u| u.omega));
        let chi: Vec<u32> = row.uavs.iter().map(|u| u.chi).collect();
        // UAV-UAV links at the hover, among the UAVs alive at the start of the slot: the pairs
        // behind `uav_energy`'s neighbour counts (checked against them below).
        let alive: Vec<bool> = env.energy[..n].iter().map(|&e| e > 0.0).collect();
        let mut pairs = Vec::new();
        let mut deg = vec![0u32; n];
        for i in 0..n {
            for j in i + 1..n {
                let (dx, dy) = (x[j] - x[i], y[j] - y[i]);
                if alive[i] && alive[j] && dx * dx + dy * dy <= p.r_comm2 {
                    pairs.extend([i as u16, j as u16]);
                    deg[i] += 1;
                    deg[j] += 1;
                }
            }
        }
        env.replay_slot(0, &x, &y, &v, &w, &chi);
        debug_assert_eq!(deg, env.nbrs[..n], "pairs and neighbour counts agree");
        uav_links.push(pairs);
        let mut s = String::with_capacity(2 * k);
        for j in 0..k {
            if j > 0 {
                s.push(',');
            }
            for i in 0..n {
                if env.active[j * n + i] != 0 {
                    s.push(digit(i));
                }
            }
        }
        links.push(s);
        flags.push(
            (0..n)
                .map(|i| digit((env.chi[i] + 2 * env.lost[i] + 4 * env.depleted[i]) as usize))
                .collect(),
        );
        let m = env.metrics(0);
        acs.push(m.acs);
        fairness.push(m.fairness);
        reward.push(env.reward[..n].iter().sum());
        // The recorded slot against the re-derived one (energies: relative f32 rounding).
        let same_n = env.n_tk[..k] == row.n[..];
        let same_e = row
            .uavs
            .iter()
            .zip(&env.energy)
            .all(|(u, &e)| (u.energy_j - e).abs() <= 1e-5 * p.e_max);
        let same_r = row
            .rewards
            .iter()
            .zip(&env.reward)
            .all(|(a, b)| (a - b).abs() <= 1e-4);
        mismatched_slots += u32::from(!(same_n && same_e && same_r));
        // Continue from the recorded energy, so one flipped link does not drift the rest.
        for (e, u) in env.energy.iter_mut().zip(&row.uavs) {
            *e = u.energy_j;
        }
        pos.push(flat(&env));
        energy.push(hj(&env.energy));
    }
    EpisodeView {
        run: run_dir.display().to_string(),
        policy,
        episode,
        seed,
        n,
        k,
        slots: config.env.slots,
        side: p.side,
        r_comm: config.env.comm_range_m,
        r_cov: config.env.coverage_range_m,
        e_max_j: p.e_max,
        pois,
        pos,
        energy,
        links,
        uav_links,
        flags,
        acs,
        fairness,
        reward,
        summary: metrics,
        mismatched_slots,
        attention: Vec::new(),
    }
}
