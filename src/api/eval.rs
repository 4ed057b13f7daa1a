//! The `eval` job: whole episodes of a policy on either backend, written as a run directory
//! (`metrics.json`, `trajectory.jsonl`; README "Quick tour" gives the format).

use super::ApiError;
use crate::config::{Config, Layout, MAX_EPISODES};
use crate::env::EpisodeMetrics;
use crate::gpu::GpuContext;
use crate::{eval, policy, report};
use std::path::PathBuf;

/// What `acp-gpu eval` takes.
pub struct EvalOptions {
    pub cfg: Config,
    /// `random | acs-first | f-first | astar | PATH.safetensors`.
    pub policy: String,
    pub episodes: usize,
    /// Episode `e` uses seed `seed + e`.
    pub seed: u64,
    pub out: PathBuf,
    pub trajectory: bool,
    /// The connectivity safety layer: `Some(true)` on, `Some(false)` off, `None` what the
    /// policy carries (a trained actor's checkpoint metadata; baselines: off).
    pub safety: Option<bool>,
}

/// What it did.
pub struct EvalReport {
    pub episodes: Vec<EpisodeMetrics>,
    pub metrics_path: PathBuf,
    /// The safety layer's margin and interventions per episode, when it was on.
    pub safety: Option<report::SafetyReport>,
}

/// Runs the episodes (on `ctx`'s device when given, else the CPU; `backend` is the name recorded
/// in `metrics.json`) and writes the run directory. The result (trajectory + metrics) is staged
/// and made visible in one step, so a failure or a kill leaves the previous result whole.
pub fn eval(
    o: &EvalOptions,
    ctx: Option<&GpuContext>,
    backend: &str,
) -> Result<EvalReport, ApiError> {
    let (config, out) = (&o.cfg, &o.out);
    if o.episodes == 0 || o.episodes > MAX_EPISODES {
        return Err(ApiError::Episodes(o.episodes));
    }
    super::check_budget(
        config,
        crate::budget::Job::Eval {
            episodes: o.episodes,
            trajectory: o.trajectory,
        },
    )?;
    let (n, k) = (config.env.num_uavs as usize, config.env.num_pois as usize);
    let (mut pol, margin) = policy::by_name_safe(&o.policy, n, k, o.safety)
        .map_err(|e| ApiError::Policy(e.to_string()))?;
    let _lock = report::rundir::lock(out)?;
    report::rundir::remove_temporaries(out);
    let stage = report::rundir::Staged::begin(out, &["trajectory.jsonl", "metrics.json"])?;
    let mut traj = if o.trajectory {
        Some(stage.create("trajectory.jsonl")?)
    } else {
        None
    };
    let mut werr: Option<std::io::Error> = None;
    let mut sink = |b: &[u8]| {
        if let Some(t) = traj.as_mut() {
            if let Err(e) = std::io::Write::write_all(t.writer(), b) {
                werr.get_or_insert(e);
            }
        }
    };
    let (episodes, seed) = (o.episodes, o.seed);
    let eps = match ctx {
        Some(c) => {
            crate::eval::run_episodes_gpu(c, config, pol.as_mut(), episodes, seed, Some(&mut sink))
                .map_err(ApiError::Device)?
        }
        None => eval::run_episodes(config, pol.as_mut(), episodes, seed, Some(&mut sink)),
    };
    if let Some(e) = werr {
        return Err(ApiError::Io {
            what: "writing trajectory.jsonl",
            source: e,
        });
    }
    // Only the grid layout shares its PoIs between episodes; the random layouts draw them from
    // each episode's seed, so each episode's are recorded.
    let shared = config.env.layout == Layout::Grid;
    let seeds: Vec<u64> = eps.iter().map(|e| e.seed).collect();
    let mut all = report::episode_pois(config, if shared { &seeds[..1] } else { &seeds });
    let doc = report::MetricsFile {
        policy: &o.policy,
        backend,
        config,
        pois: all[0].clone(),
        pois_shared: shared,
        episode_pois: (!shared).then(|| std::mem::take(&mut all)),
        episodes: &eps,
        mean: report::mean_metrics(&eps),
        safety: margin.map(|m| report::SafetyReport {
            margin_slots: m,
            interventions_per_episode: pol.interventions().unwrap_or(0) as f64 / eps.len() as f64,
        }),
    };
    let json = serde_json::to_vec_pretty(&doc)?;
    if let Some(t) = traj {
        stage.finish(t)?;
    }
    stage.write("metrics.json", &json)?;
    stage.commit()?;
    let safety = doc.safety.clone();
    Ok(EvalReport {
        episodes: eps,
        metrics_path: out.join("metrics.json"),
        safety,
    })
}
