//! The memory budget (issue 39, family 1): every allocation whose size follows from the
//! config or the command line (the env batch, its observations, the replay, the expert
//! demonstrations, the update batch, A*'s search, f-first's sweep paths, the buffered
//! trajectory) is estimated here, before it is made, and checked against one limit:
//! `--max-memory`, by default three quarters of the memory the machine has available. A
//! config past it is refused in one line naming the key and the estimate, instead of the kernel's
//! OOM killer or an aborted allocation ending the command.
//!
//! The estimates are upper bounds of the buffers' own sizes (the shapes of `env::EnvBatch`,
//! `train::replay`, `policy::astar`, `policy::f_first`); allocator overhead and the fixed part
//! of the program (networks, code) are not in them.

use crate::config::Config;
use std::sync::OnceLock;

/// One part of an estimate: the key or flag its size follows from, and its bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct Part {
    pub key: &'static str,
    pub what: &'static str,
    pub bytes: u64,
}

/// What a command allocates besides the config's own parts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Job {
    /// `eval` of `episodes` episodes (run [`crate::eval::EVAL_BATCH`] at a time).
    Eval { episodes: usize, trajectory: bool },
    /// `train` (and `bench train`) with `envs` environments; `on_policy` keeps a rollout.
    Train {
        envs: usize,
        on_policy: bool,
        pretrain: bool,
    },
    /// `bench env` of `envs` environments.
    Envs { envs: usize },
}

/// The estimate is past the limit: the two largest parts are named.
#[derive(Debug, thiserror::Error)]
#[error("memory: the command needs an estimated {total} B, more than the memory limit of {limit} B ({limit_from}): `{key}` ({what}) {bytes} B{next}; lower it or raise --max-memory")]
pub struct BudgetError {
    pub key: &'static str,
    pub what: &'static str,
    pub bytes: u64,
    /// The second largest part, as `, then `KEY` (WHAT) N B`, or empty.
    pub next: String,
    pub total: u64,
    pub limit: u64,
    pub limit_from: &'static str,
}

static LIMIT: OnceLock<u64> = OnceLock::new();

/// Sets the limit for this process (`--max-memory`); the first call wins.
pub fn set_limit(bytes: u64) {
    let _ = LIMIT.set(bytes);
}

/// The limit and where it comes from.
pub fn limit() -> (u64, &'static str) {
    match LIMIT.get() {
        Some(&b) => (b, "--max-memory"),
        None => (default_limit(), "default: 3/4 of the available memory"),
    }
}

/// Three quarters of `MemAvailable` (Linux `/proc/meminfo`; `MemTotal` where there is no such
/// line), else 1 TiB.
pub fn default_limit() -> u64 {
    let m = crate::bounded::read_to_string(std::path::Path::new("/proc/meminfo"), 1 << 20)
        .unwrap_or_default();
    let field = |name: &str| {
        m.lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
    };
    field("MemAvailable:")
        .or_else(|| field("MemTotal:"))
        .map(|kib| kib.saturating_mul(1024) / 4 * 3)
        .unwrap_or(1 << 40)
}

/// Parses a size: bytes, or with a suffix K, M, G, T (powers of 1024; `GiB`, `GB` alike).
pub fn parse_size(s: &str) -> Result<u64, String> {
    let t = s.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (num, unit) = t.split_at(split);
    let v: f64 = num
        .parse()
        .map_err(|_| format!("`{s}`: expected a size such as 8G, 512M or 1000000"))?;
    let shift = match unit
        .trim()
        .to_ascii_uppercase()
        .trim_end_matches("IB")
        .trim_end_matches('B')
    {
        "" => 0,
        "K" => 10,
        "M" => 20,
        "G" => 30,
        "T" => 40,
        _ => return Err(format!("`{s}`: unknown unit (expected K, M, G or T)")),
    };
    let b = v * (1u64 << shift) as f64;
    if !(b.is_finite() && b >= 1.0 && b < u64::MAX as f64) {
        return Err(format!("`{s}`: must be at least 1 byte"));
    }
    Ok(b as u64)
}

/// Bytes of one env of the CPU batch (`EnvBatch`: PoI, link and UAV arrays of 4-byte values)
/// and of its observations (self, neighbour, PoI features and masks).
pub fn env_bytes(n: u64, k: u64) -> u64 {
    let state = 4 * (4 * k + k * n + 13 * n + 5) + 8;
    state.saturating_add(4 * env_obs_floats(n, k))
}

/// Floats of one env's observations (`ObsBatch`: self, neighbour, PoI features and masks).
fn env_obs_floats(n: u64, k: u64) -> u64 {
    use crate::env::{POI_FEAT, UAV_FEAT};
    let nb = crate::env::nbr_slots(n as usize) as u64;
    n * UAV_FEAT as u64 + n * nb * (UAV_FEAT as u64 + 1) + k * POI_FEAT as u64 + n * k
}

/// Floats a network pass keeps per agent on the CPU (`nn::Workspace`): the activation cache
/// (query, encoder output, both attentions' means, outputs and weights, head), the chunk's
/// batch matrices, and its share of the chunk's parameter gradient. At the networks' `width`
/// (`train.net_width`: the attention that wide in 2 heads, the heads that wide; DESIGN.md's
/// 32 unset, `NetConfig::paper`), rounded up.
fn pass_floats_per_agent(n: u64, k: u64, width: u64) -> u64 {
    let (d, heads, hid) = (width, 2u64, width);
    let m = crate::env::nbr_slots(n as usize) as u64;
    let cache = 6 * d + heads * (m + k + 7 + 4) + hid + 2;
    let chunk_rows = 2 * (3 * d + 2) + 2 * hid + 2 + 4 * d;
    // ~12k parameters an actor or critic at width 32, growing with its square, one copy per
    // chunk of 128 agents.
    cache + chunk_rows + (128 * width * width).div_ceil(32 * 32)
}

/// Floats of one agent's observation, as the update batch holds it.
fn obs_floats(n: u64, k: u64) -> u64 {
    use crate::env::{POI_FEAT, UAV_FEAT};
    UAV_FEAT as u64 + n.saturating_sub(1) * (UAV_FEAT as u64 + 1) + k * (POI_FEAT as u64 + 1)
}

/// The parts of `job` under `cfg`, largest first.
pub fn estimate(cfg: &Config, job: Job) -> Vec<Part> {
    let (e, b) = (&cfg.env, &cfg.baseline);
    let (n, k) = (e.num_uavs as u64, e.num_pois as u64);
    let mut parts = Vec::new();
    let mut part = |key, what, bytes| parts.push(Part { key, what, bytes });
    // f-first's sweep paths (8 B a waypoint, every UAV's sector), made by every command that
    // plays it: eval, train's expert demonstrations and baseline comparison.
    let side = e.cells as f32 * e.cell_m;
    part(
        "baseline.sweep_arc_step_m",
        "f-first's sweep paths",
        crate::policy::f_first::waypoints_bound(n as usize, side, b.sweep_arc_step_m)
            .saturating_mul(8 * n),
    );
    let envs = match job {
        Job::Eval { episodes, .. } => episodes.min(crate::eval::EVAL_BATCH) as u64,
        Job::Train { envs, .. } | Job::Envs { envs } => envs as u64,
    };
    // A* keeps three one-env batches per env and an open list of (1 + budget x actions) nodes
    // of 24 B per search (one search per rayon thread at a time). It plays eval's batches
    // (train's experts and baseline comparison too), never `bench env`'s.
    let astar_envs = match job {
        Job::Envs { .. } => 0,
        _ => envs.min(crate::eval::EVAL_BATCH as u64),
    };
    let actions = 1 + b.astar_speeds.len() as u64 * b.astar_headings as u64;
    let threads = rayon::current_num_threads() as u64;
    part(
        "baseline.astar_budget",
        "A*'s search",
        (1 + b.astar_budget as u64 * actions)
            .saturating_mul(24 * threads)
            .saturating_add(astar_envs.saturating_mul(3 * env_bytes(n, k))),
    );
    let env_key = match job {
        Job::Eval { .. } => "--episodes",
        _ => "--envs",
    };
    part(
        env_key,
        "the env batch and its observations",
        envs.saturating_mul(env_bytes(n, k)),
    );
    match job {
        Job::Eval { trajectory, .. } => {
            // A batch's trajectory lines are buffered until its episodes end: ~40 B a UAV a slot.
            if trajectory {
                part(
                    "env.slots",
                    "a batch's buffered trajectory",
                    envs.saturating_mul(e.slots as u64)
                        .saturating_mul(40 * n + 64),
                );
            }
        }
        Job::Train {
            envs,
            on_policy,
            pretrain,
        } => train_parts(cfg, envs as u64, (on_policy, pretrain), &mut part),
        Job::Envs { .. } => {}
    }
    parts.sort_by_key(|p| std::cmp::Reverse(p.bytes));
    parts
}

/// The parts of `train` with `envs` envs: the rollout or the replay, the expert demonstrations,
/// the update batch and the evaluation batch.
fn train_parts(
    cfg: &Config,
    envs: u64,
    (on_policy, pretrain): (bool, bool),
    part: &mut impl FnMut(&'static str, &'static str, u64),
) {
    let (e, t) = (&cfg.env, &cfg.train);
    let (n, k) = (e.num_uavs as u64, e.num_pois as u64);
    let slot = crate::train::replay::Replay::bytes_per_slot(n as usize, k as usize) as u64;
    if on_policy {
        let recs = envs.saturating_mul(t.rollout_slots as u64);
        part(
            "train.rollout_slots",
            "the rollout",
            recs.saturating_mul(slot),
        );
        // The update observes the whole rollout once (a copy for the central value
        // function's global state, and the networks' feature-major copies of the
        // entities, about one more), and the rollout's policy and value passes keep
        // every agent's activations. Measured against this estimate (benches/scale.sh's
        // points, `/usr/bin/time -v`): 512 envs at N = 6, K = 100 peak 0.52 GB
        // (estimate 0.53 GB), at N = 24, K = 400 3.43 GB (4.4 GB).
        let copies = 2 + u64::from(t.central_value);
        let per_rec = (4 * copies)
            .saturating_mul(env_obs_floats(n, k))
            .saturating_add(8 * n * pass_floats_per_agent(n, k, t.width() as u64));
        part(
            "train.rollout_slots",
            "the update's rollout observations and activations",
            recs.saturating_mul(per_rec),
        );
    } else {
        part("train.replay_bytes", "the replay buffer", t.replay_bytes);
    }
    if pretrain {
        part(
            "train.expert_acs_episodes",
            "the expert demonstrations",
            t.expert_episodes()
                .saturating_mul(e.slots as u64)
                .saturating_mul(slot),
        );
    }
    // The update batch: observations of its agents, with their gradients (x 2).
    let agents = if on_policy {
        envs.saturating_mul(t.rollout_slots as u64)
            .saturating_mul(n)
            / t.minibatches().max(1) as u64
    } else {
        (t.batch_slots as u64).saturating_mul(n)
    };
    let key = if on_policy {
        "train.ppo_minibatches"
    } else {
        "train.batch_slots"
    };
    part(
        key,
        "the update batch",
        agents.saturating_mul(8 * obs_floats(n, k)),
    );
    // The evaluations run EVAL_BATCH episodes at a time: as eval's batch.
    part(
        "train.eval_episodes",
        "the evaluation batch",
        (t.eval_episodes as u64)
            .min(crate::eval::EVAL_BATCH as u64)
            .saturating_mul(env_bytes(n, k)),
    );
}

/// Checks `job` under `cfg` against [`limit`]: the error names the largest part (boxed: it
/// travels inside every config error).
pub fn check(cfg: &Config, job: Job) -> Result<(), Box<BudgetError>> {
    let parts = estimate(cfg, job);
    let total = parts.iter().fold(0u64, |s, p| s.saturating_add(p.bytes));
    let (limit, source) = limit();
    match parts.first() {
        Some(p) if total > limit => Err(Box::new(BudgetError {
            key: p.key,
            what: p.what,
            bytes: p.bytes,
            next: parts
                .get(1)
                .filter(|q| q.bytes > 0)
                .map(|q| format!(", then `{}` ({}) {} B", q.key, q.what, q.bytes))
                .unwrap_or_default(),
            total,
            limit,
            limit_from: source,
        })),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_with_binary_units() {
        assert_eq!(parse_size("1000").unwrap(), 1000);
        assert_eq!(parse_size("8G").unwrap(), 8 << 30);
        assert_eq!(parse_size("512MiB").unwrap(), 512 << 20);
        assert_eq!(parse_size("1.5k").unwrap(), 1536);
        for bad in ["", "x", "0", "-1", "5Q", "1e999"] {
            assert!(parse_size(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn the_env_batch_estimate_is_its_arrays_sizes() {
        // Worked by hand from EnvBatch::new and Observations::new, 2 UAVs and 3 PoIs:
        // state 4 (4*3 + 3*2 + 13*2 + 5) + 8 = 204; obs 2*5 + 2*1*6 + 3*4 + 2*3 = 40 floats.
        assert_eq!(env_bytes(2, 3), 204 + 160);
    }

    #[test]
    fn f_first_arcs_are_counted_in_integers_and_bound_the_paths() {
        use crate::policy::f_first::{arcs, sector_path, waypoints_bound};
        // Radii 175, 525, 875, 1225, 1575 (<= 1000 sqrt 2 + 175), as the f32 loop had them.
        assert_eq!(arcs(1000.0, 350.0), 5);
        for (side, step) in [
            (1000.0, 350.0),
            (1000.0, 7.0),
            (5000.0, 350.0),
            (1000.0, 3e38),
        ] {
            for i in 0..3 {
                let p = sector_path(i, 3, side, step);
                assert!(
                    p.len() as u64 <= waypoints_bound(3, side, step),
                    "{side} {step}"
                );
            }
        }
        // A huge step is one arc outside the area: the path is its corner, made at once.
        assert_eq!(sector_path(0, 3, 1000.0, 3e38), vec![(0.0, 0.0)]);
        assert_eq!(waypoints_bound(3, 1000.0, 1e-40), u64::MAX);
    }

    #[test]
    fn the_default_config_fits_and_a_tiny_sweep_step_does_not() {
        let mut c = Config::default();
        let job = Job::Eval {
            episodes: 4,
            trajectory: true,
        };
        let total: u64 = estimate(&c, job).iter().map(|p| p.bytes).sum();
        assert!(total < 64 << 20, "{total}");
        c.baseline.sweep_arc_step_m = 1e-7;
        let p = &estimate(&c, job)[0];
        assert_eq!(p.key, "baseline.sweep_arc_step_m");
        assert!(p.bytes > 1 << 40, "{}", p.bytes);
    }
}
