//! `acp-gpu sweep`: the paper's experiment grids (Figs. 11-12) as method x parameter x seed runs.
//!
//! A sweep file (`configs/sweeps/*.toml`) names a base config, methods, one or more parameter
//! axes (a config key and its values; several axes make a cartesian product), seeds and episodes.
//! Every run is a subprocess of this same binary: baselines through `eval`, learned methods
//! through `train` then `eval --policy RUN/train/best.safetensors`, and checkpoint methods (a
//! label of the file's `[checkpoint]` table mapped to an already trained `.safetensors` actor)
//! through `eval --policy PATH` exactly like a baseline, with the same seeds and episodes. A
//! checkpoint is read, hashed (SHA-256) and bound to every grid point's N and K when the file is
//! loaded, so a missing file or an MLP actor at another N or K is an error before anything runs;
//! `run.json` records its path, size and digest. Processes rather than threads
//! keep runs isolated (a panic or an out-of-memory kills one run, not the sweep) and make a run on
//! a laptop identical to a Slurm task, which runs the very same `sweep --run-index I`.
//!
//! Each run directory `OUT/runs/NAME/` is self-describing: `config.toml` (the resolved config
//! the run used), `run.json` (method, seeds, episodes, axis values, git commit, backend, wall
//! time, the command lines) and the outputs of `eval` (`metrics.json`). The marker `COMPLETE` is
//! written atomically as the very last step, so a run is either complete or redone: a killed sweep
//! resumes where it stopped. A learned run is not trained again from scratch when it has a
//! checkpoint: `train --resume` continues it (training is the expensive part of a sweep). The
//! tables `results.csv` and `results.md` are built from the complete runs only, with the mean and
//! the sample standard deviation over seeds.

use crate::config::{Config, ConfigError};
use crate::policy::learned::ActorPolicy;
use crate::report::{self, ReportError};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

/// Errors of sweeps; each names the file, run or method at fault.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    #[error("sweep file `{path}`: {reason}")]
    File { path: String, reason: String },
    // The config error is part of the message, not a `#[source]` (anyhow's `{:#}` would print
    // it twice).
    #[error("sweep file `{path}`: run `{run}`: {err}")]
    Config {
        path: String,
        run: String,
        err: ConfigError,
    },
    #[error("run `{name}`: {reason}")]
    Run { name: String, reason: String },
    #[error("--run-index {index}: the sweep has {runs} runs (0..{runs})")]
    RunIndex { index: usize, runs: usize },
    #[error("--run-index {index} is `{actual}`, but the script expected `{expected}`: the sweep file changed after `--emit slurm`; emit the script again")]
    RunName {
        index: usize,
        expected: String,
        actual: String,
    },
    #[error("{failed} of {total} runs failed (first: {first})")]
    Failed {
        failed: usize,
        total: usize,
        first: String,
    },
    #[error(transparent)]
    Write(#[from] ReportError),
}

/// Per-method overrides of seeds and episodes (e.g. fewer for the slow `astar`).
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MethodOverride {
    /// Replaces the sweep's `seeds` for this method.
    pub seeds: Option<Vec<u64>>,
    /// Replaces the sweep's `episodes` for this method.
    pub episodes: Option<usize>,
}

/// One parameter axis: a dotted config key and its values.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Axis {
    pub key: String,
    pub values: Vec<toml::Value>,
}

/// Options of `acp-gpu train` for learned methods; only those given are passed.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainOptions {
    /// `--iterations` (default: train's own, 384).
    pub iterations: Option<u64>,
    /// `--envs` (default: train's own, 512).
    pub envs: Option<u64>,
    /// `train.*` overrides for learned runs only (e.g. `"train.bc_max_epochs=20"`). They go into
    /// the learned runs' resolved config (`config.toml`), so the run directory records them; keys
    /// outside `train.` are refused here, as they would make learned and baseline runs of one
    /// grid point evaluate different scenarios.
    #[serde(default)]
    pub set: Vec<String>,
}

/// A sweep file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepFile {
    /// Base config, relative to the sweep file's directory (default: the built-in paper defaults).
    pub config: Option<String>,
    /// Methods: baselines (`acs-first`, ...), learned variants (see [`LEARNED`]) and the labels of
    /// `checkpoint`.
    pub methods: Vec<String>,
    /// Training seeds; a baseline run with seed `s` evaluates episodes `s * seed_stride + e`.
    pub seeds: Vec<u64>,
    /// Evaluation episodes per run.
    pub episodes: usize,
    /// Keeps the episodes of different seeds disjoint (default 1000, so up to 1000 episodes).
    #[serde(default = "default_stride")]
    pub seed_stride: u64,
    /// `--set` overrides applied to every run, before the axis values.
    #[serde(default)]
    pub set: Vec<String>,
    /// Keep `trajectory.jsonl` in every run (large; off by default).
    #[serde(default)]
    pub trajectory: bool,
    /// The parameter axes; the grid is their cartesian product.
    #[serde(default)]
    pub axis: Vec<Axis>,
    /// Per-method overrides, e.g. `[method.astar] seeds = [0, 1]`.
    #[serde(default)]
    pub method: BTreeMap<String, MethodOverride>,
    /// Options for `train`.
    #[serde(default)]
    pub train: TrainOptions,
    /// Trained actors run as eval-only methods: method label -> `.safetensors` path (relative to
    /// the sweep file's directory), e.g. `"trpo-trans@paper-default" =
    /// "../../docs/checkpoints/trpo-trans-s0.safetensors"`. A label is a method like any other
    /// (list it in `methods`; `[method.LABEL]` overrides apply); its runs are `eval --policy PATH`
    /// with the baselines' seeds and episodes, nothing is trained.
    #[serde(default)]
    pub checkpoint: BTreeMap<String, String>,
}

fn default_stride() -> u64 {
    1000
}

/// The learned variants: (sweep name, `--algo`, `--arch`, `--pretrain`). The paper's legend:
/// DDPG-Trans (T-MARL), DDPG-Trans* (no pre-training), DDPG-MLP, TD3-, SAC-, TRPO-Trans; the
/// two `-mlp-nopre` entries are the paper's stated equivalents of earlier work (DDPG-MLP without
/// pre-training = DRL-EC3 [6], TRPO-MLP without pre-training = [9], [12]). `ppo-trans` is the
/// default `train` (ours: PPO-Trans with DAgger pre-training, docs/TRAINING.md).
pub const LEARNED: [(&str, &str, &str, &str); 9] = [
    ("ppo-trans", "ppo", "transformer", "on"),
    ("ddpg-trans", "ddpg", "transformer", "on"),
    ("ddpg-trans-nopre", "ddpg", "transformer", "off"),
    ("ddpg-mlp", "ddpg", "mlp", "on"),
    ("ddpg-mlp-nopre", "ddpg", "mlp", "off"),
    ("td3-trans", "td3", "transformer", "on"),
    ("sac-trans", "sac", "transformer", "on"),
    ("trpo-trans", "trpo", "transformer", "on"),
    ("trpo-mlp-nopre", "trpo", "mlp", "off"),
];

/// How a method runs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum MethodKind {
    /// `eval --policy NAME`.
    Baseline,
    /// `eval --policy PATH` of a trained actor named in the sweep file's `[checkpoint]` table.
    Checkpoint(CheckpointRef),
    /// `train --algo --arch --pretrain`, then `eval` of the best checkpoint.
    Learned {
        algo: &'static str,
        arch: &'static str,
        pretrain: &'static str,
    },
}

/// The kind of method `name`, or `None` when it is unknown.
pub fn method_kind(name: &str) -> Option<MethodKind> {
    if crate::policy::BASELINES.contains(&name) {
        return Some(MethodKind::Baseline);
    }
    LEARNED
        .iter()
        .find(|l| l.0 == name)
        .map(|&(_, algo, arch, pretrain)| MethodKind::Learned {
            algo,
            arch,
            pretrain,
        })
}

/// A checkpoint method's file, as the sweep file names it and as it was read at load time.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CheckpointRef {
    /// The path as written in the sweep file.
    pub spec: String,
    /// The path the runs use: `spec` joined to the sweep file's directory.
    pub path: PathBuf,
    /// SHA-256 of the file's bytes (hex).
    pub sha256: String,
    /// Size of the file in bytes.
    pub bytes: u64,
}

/// Reads the checkpoint of method `label`, hashes it and checks that it loads as an actor.
fn read_checkpoint(
    label: &str,
    spec: &str,
    dir: &Path,
) -> Result<(CheckpointRef, ActorPolicy), String> {
    let path = dir.join(spec);
    if !spec.ends_with(".safetensors") {
        return Err(format!(
            "checkpoint `{label}` = `{spec}`: a trained actor is a `.safetensors` file"
        ));
    }
    let bytes = std::fs::read(&path).map_err(|e| {
        format!(
            "checkpoint `{label}`: cannot read `{}`: {e}",
            path.display()
        )
    })?;
    let actor = ActorPolicy::load(&path)
        .map_err(|e| format!("checkpoint `{label}`: not a loadable actor: {e}"))?;
    Ok((
        CheckpointRef {
            spec: spec.to_string(),
            sha256: report::sha256::sha256_hex(&bytes),
            bytes: bytes.len() as u64,
            path,
        },
        actor,
    ))
}

/// One run of the grid.
#[derive(Debug, Clone)]
pub struct Run {
    /// Position in the grid (the Slurm array index).
    pub index: usize,
    /// Directory name: `METHOD__KEY=VALUE[__KEY=VALUE]__seedS`.
    pub name: String,
    pub method: String,
    pub kind: MethodKind,
    /// Axis values of this run, as (key, value text).
    pub point: Vec<(String, String)>,
    pub seed: u64,
    pub eval_seed: u64,
    pub episodes: usize,
    /// All `--set` overrides of this run (the sweep's, then the axis values).
    pub sets: Vec<String>,
    /// The resolved config (validated at expansion, so a bad value fails before anything runs).
    pub config: Config,
}

impl Run {
    /// Label of the axis point, e.g. `env.num_uavs=3` (`-` for a sweep without axes).
    pub fn point_label(&self) -> String {
        if self.point.is_empty() {
            "-".into()
        } else {
            self.point
                .iter()
                .map(|(k, v)| format!("{k}={v}"))
                .collect::<Vec<_>>()
                .join(", ")
        }
    }
}

/// A loaded and expanded sweep.
#[derive(Debug, Clone)]
pub struct Sweep {
    pub path: PathBuf,
    pub file: SweepFile,
    pub runs: Vec<Run>,
}

/// Text of an axis value for `--set` and for names: strings bare, whole floats without `.0`.
fn value_text(v: &toml::Value) -> Result<String, String> {
    Ok(match v {
        toml::Value::String(s) => s.clone(),
        toml::Value::Integer(i) => i.to_string(),
        toml::Value::Float(f) if f.fract() == 0.0 && f.abs() < 1e15 => format!("{}", *f as i64),
        toml::Value::Float(f) => f.to_string(),
        toml::Value::Boolean(b) => b.to_string(),
        other => {
            return Err(format!(
                "axis value {other} is not a string, number or boolean"
            ))
        }
    })
}

/// Keeps names to characters that are safe in paths, shells and Slurm scripts.
fn sanitize(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "._=-+@".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

impl Sweep {
    /// Loads `path` and expands the grid, method-major, then axis points, then seeds.
    /// `only` restricts the methods (empty = all of the file's).
    pub fn load(path: &Path, only: &[String]) -> Result<Self, SweepError> {
        let ferr = |reason: String| SweepError::File {
            path: path.display().to_string(),
            reason,
        };
        let text = std::fs::read_to_string(path).map_err(|e| ferr(e.to_string()))?;
        let file: SweepFile = toml::from_str(&text).map_err(|e| {
            ferr(
                e.to_string()
                    .split_whitespace()
                    .collect::<Vec<_>>()
                    .join(" "),
            )
        })?;
        if file.methods.is_empty() {
            return Err(ferr("`methods` is empty".into()));
        }
        if file.seeds.is_empty() {
            return Err(ferr("`seeds` is empty".into()));
        }
        if file.episodes == 0 || file.episodes as u64 > file.seed_stride {
            return Err(ferr(format!(
                "`episodes` must be in 1..=seed_stride ({}), got {}",
                file.seed_stride, file.episodes
            )));
        }
        for label in file.checkpoint.keys() {
            if method_kind(label).is_some() {
                return Err(ferr(format!(
                    "[checkpoint] `{label}` is the name of a built-in method; give the checkpoint its own label (e.g. `{label}@paper-default`)"
                )));
            }
            if label.is_empty() || sanitize(label) != *label {
                return Err(ferr(format!(
                    "[checkpoint] label `{label}`: use letters, digits and `._=-+@` only (it names run directories)"
                )));
            }
            if !file.methods.contains(label) {
                return Err(ferr(format!(
                    "[checkpoint] `{label}` is not listed in `methods`"
                )));
            }
        }
        for m in file.methods.iter().chain(file.method.keys()) {
            if method_kind(m).is_none() && !file.checkpoint.contains_key(m) {
                let known: Vec<&str> = crate::policy::BASELINES
                    .iter()
                    .copied()
                    .chain(LEARNED.iter().map(|l| l.0))
                    .collect();
                return Err(ferr(format!(
                    "unknown method `{m}` (known: {}, or a label of the [checkpoint] table)",
                    known.join(", ")
                )));
            }
        }
        for o in file.method.values() {
            if o.episodes == Some(0) || o.seeds.as_ref().is_some_and(|s| s.is_empty()) {
                return Err(ferr(
                    "a [method.*] override has no seeds or 0 episodes".into(),
                ));
            }
        }
        for (key, v) in [
            ("envs", file.train.envs),
            ("iterations", file.train.iterations),
        ] {
            if v == Some(0) {
                return Err(ferr(format!("[train] {key} must be >= 1")));
            }
        }
        for kv in &file.train.set {
            if !kv.starts_with("train.") {
                return Err(ferr(format!(
                    "[train] set: `{kv}`: only `train.*` keys belong here (put scenario keys in the top-level `set`)"
                )));
            }
        }
        for m in only {
            if !file.methods.contains(m) {
                return Err(ferr(format!(
                    "--methods: `{m}` is not among the file's methods ({})",
                    file.methods.join(", ")
                )));
            }
        }
        let mut seen = std::collections::HashSet::new();
        for a in &file.axis {
            if a.values.is_empty() {
                return Err(ferr(format!("axis `{}` has no values", a.key)));
            }
            if !seen.insert(a.key.clone()) {
                return Err(ferr(format!("axis `{}` appears twice", a.key)));
            }
        }
        let dir = path.parent().unwrap_or_else(|| Path::new("."));
        let base = file.config.as_ref().map(|c| dir.join(c));

        // Cartesian product of the axes, first axis slowest.
        let mut points: Vec<Vec<(String, String)>> = vec![Vec::new()];
        for a in &file.axis {
            let mut next = Vec::new();
            for p in &points {
                for v in &a.values {
                    let t = value_text(v).map_err(|r| ferr(format!("axis `{}`: {r}", a.key)))?;
                    let mut q = p.clone();
                    q.push((a.key.clone(), t));
                    next.push(q);
                }
            }
            points = next;
        }

        let mut runs = Vec::new();
        for m in &file.methods {
            if !only.is_empty() && !only.contains(m) {
                continue;
            }
            // A checkpoint is read, hashed and loaded once here, and bound to every grid point's
            // N and K below, so a missing file or an MLP actor at another N or K fails before
            // any run starts.
            let (kind, mut actor) = match file.checkpoint.get(m) {
                Some(spec) => {
                    let (c, a) = read_checkpoint(m, spec, dir).map_err(ferr)?;
                    (MethodKind::Checkpoint(c), Some(a))
                }
                None => (
                    method_kind(m).ok_or_else(|| ferr(format!("unknown method `{m}`")))?,
                    None,
                ),
            };
            let ov = file.method.get(m).cloned().unwrap_or_default();
            let seeds = ov.seeds.clone().unwrap_or_else(|| file.seeds.clone());
            let episodes = ov.episodes.unwrap_or(file.episodes);
            // Seeds x seed_stride used to saturate, so two seeds evaluated the same episodes.
            let eval_seed = |seed: u64| {
                seed.checked_mul(file.seed_stride)
                    .filter(|s| s.checked_add(episodes as u64).is_some())
                    .ok_or_else(|| {
                        ferr(format!(
                            "seed {seed} x seed_stride {} overflows the episode seeds (u64)",
                            file.seed_stride
                        ))
                    })
            };
            for p in &points {
                let mut sets = file.set.clone();
                if matches!(kind, MethodKind::Learned { .. }) {
                    sets.extend(file.train.set.iter().cloned());
                }
                sets.extend(p.iter().map(|(k, v)| format!("{k}={v}")));
                let mut name = sanitize(m);
                for (k, v) in p {
                    name.push_str("__");
                    name.push_str(&sanitize(&format!("{k}={v}")));
                }
                let config =
                    Config::load(base.as_deref(), &sets).map_err(|err| SweepError::Config {
                        path: path.display().to_string(),
                        run: name.clone(),
                        err,
                    })?;
                if let Some(a) = actor.as_mut() {
                    a.bind(config.env.num_uavs as usize, config.env.num_pois as usize)
                        .map_err(|e| ferr(format!("checkpoint `{m}` cannot run `{name}`: {e}")))?;
                }
                for &seed in &seeds {
                    runs.push(Run {
                        index: runs.len(),
                        name: format!("{name}__seed{seed}"),
                        method: m.clone(),
                        kind: kind.clone(),
                        point: p.clone(),
                        seed,
                        eval_seed: eval_seed(seed)?,
                        episodes,
                        sets: sets.clone(),
                        config: config.clone(),
                    });
                }
            }
        }
        let mut names = std::collections::HashSet::new();
        for r in &runs {
            if !names.insert(r.name.clone()) {
                return Err(ferr(format!(
                    "two runs are both named `{}` (repeated seeds or axis values?)",
                    r.name
                )));
            }
        }
        Ok(Sweep {
            path: path.to_path_buf(),
            file,
            runs,
        })
    }
}

/// Where and how runs execute.
#[derive(Debug, Clone)]
pub struct Exec {
    /// The `acp-gpu` binary that runs each step (normally `std::env::current_exe()`).
    pub exe: PathBuf,
    /// The sweep directory; runs go to `OUT/runs/NAME`.
    pub out: PathBuf,
    /// `--backend` passed to every run.
    pub backend: String,
    /// Runs in parallel.
    pub jobs: usize,
}

/// The directory of a run.
pub fn run_dir(out: &Path, run: &Run) -> PathBuf {
    out.join("runs").join(&run.name)
}

/// The marker of a complete run (written last, atomically).
pub const MARKER: &str = "COMPLETE";

/// Whether `run` is complete in `out`.
pub fn is_complete(out: &Path, run: &Run) -> bool {
    let dir = run_dir(out, run);
    // A run whose metrics cannot be read is redone, not dropped from the tables.
    dir.join(MARKER).is_file() && read_metrics(&dir).is_ok()
}

/// Refuses a sweep directory that holds a run of the same name made by another sweep (another
/// config, evaluation seeds or episode count): it would count as this sweep's.
fn check_same_sweep(sweep: &Sweep, out: &Path) -> Result<(), SweepError> {
    for run in &sweep.runs {
        let dir = run_dir(out, run);
        let other = |what: &str| SweepError::File {
            path: sweep.path.display().to_string(),
            reason: format!(
                "`{}` holds run `{}` of another sweep (its {what} differs); choose another --out",
                out.display(),
                run.name
            ),
        };
        if let Ok(text) = std::fs::read_to_string(dir.join("config.toml")) {
            if text != run.config.to_toml() {
                return Err(other("config"));
            }
        }
        let recorded: Option<RunRecord> = std::fs::read(dir.join("run.json"))
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok());
        if let Some(j) = recorded {
            if (j.eval_seed, j.episodes) != (run.eval_seed, run.episodes) {
                return Err(other("evaluation seeds or episode count"));
            }
        }
    }
    Ok(())
}

/// Whether the training directory `tdir` holds a checkpoint that `train --resume` can continue
/// from. `train` writes its first checkpoint right after pre-training; a run killed before that
/// has nothing to resume (and a fresh `train` refuses the half-written directory), so it restarts.
pub fn has_checkpoint(tdir: &Path) -> bool {
    std::fs::read_dir(tdir.join("checkpoints"))
        .map(|d| {
            d.flatten().any(|e| {
                let f = e.file_name();
                let f = f.to_string_lossy();
                f.starts_with("iter-") && f.ends_with(".safetensors")
            })
        })
        .unwrap_or(false)
}

/// `git rev-parse HEAD` (with `-dirty` when the tree has changes) in `dir`, if it is a repository.
pub fn git_commit(dir: &Path) -> Option<String> {
    let run = |args: &[&str]| {
        Command::new("git")
            .arg("-C")
            .arg(dir)
            .args(args)
            .stderr(Stdio::null())
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    let head = run(&["rev-parse", "HEAD"])?;
    let dirty = run(&["status", "--porcelain", "--untracked-files=no"])
        .map(|s| !s.is_empty())
        .unwrap_or(false);
    Some(if dirty { format!("{head}-dirty") } else { head })
}

/// What happened to one run.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// Finished now, in `wall_s` seconds.
    Done { wall_s: f64 },
    /// Already complete from an earlier sweep.
    Skipped,
}

fn run_err(run: &Run, reason: impl Into<String>) -> SweepError {
    SweepError::Run {
        name: run.name.clone(),
        reason: reason.into(),
    }
}

/// Runs one step (`eval` or `train`) as a subprocess, logging to `DIR/STEP.log`.
fn step(
    exec: &Exec,
    run: &Run,
    dir: &Path,
    label: &str,
    args: &[String],
) -> Result<(), SweepError> {
    let log_path = dir.join(format!("{label}.log"));
    let log = std::fs::File::create(&log_path)
        .map_err(|e| run_err(run, format!("{}: {e}", log_path.display())))?;
    let log2 = log
        .try_clone()
        .map_err(|e| run_err(run, format!("{}: {e}", log_path.display())))?;
    let mut cmd = Command::new(&exec.exe);
    cmd.args(args).stdin(Stdio::null()).stdout(log).stderr(log2);
    // Each child uses rayon over all cores; with several jobs, share the cores out instead of
    // oversubscribing them (unless the user chose a thread count).
    if exec.jobs > 1 && std::env::var_os("RAYON_NUM_THREADS").is_none() {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        cmd.env("RAYON_NUM_THREADS", (cores / exec.jobs).max(1).to_string());
    }
    stop_with_parent(&mut cmd);
    let status = cmd
        .status()
        .map_err(|e| run_err(run, format!("cannot start {}: {e}", exec.exe.display())))?;
    if status.success() {
        return Ok(());
    }
    let text = std::fs::read_to_string(&log_path).unwrap_or_default();
    let last = text
        .lines()
        .rev()
        .find(|l| l.starts_with("error"))
        .or_else(|| text.lines().last())
        .unwrap_or("")
        .to_string();
    Err(run_err(
        run,
        format!(
            "`{label}` exited with {} ({}): {last}",
            status.code().map_or("a signal".into(), |c| c.to_string()),
            log_path.display()
        ),
    ))
}

/// Runs `run` unless it is complete. A learned run killed during training continues from its
/// last checkpoint (`train --resume`), one killed before its first checkpoint starts over.
pub fn execute(
    sweep: &Sweep,
    exec: &Exec,
    run: &Run,
    commit: Option<&str>,
) -> Result<Outcome, SweepError> {
    if is_complete(&exec.out, run) {
        return Ok(Outcome::Skipped);
    }
    let dir = run_dir(&exec.out, run);
    report::ensure_dir(&dir)?;
    let started = Instant::now();
    let started_unix = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    // The child reads exactly the config recorded here, so the run directory says what ran.
    let cfg_path = dir.join("config.toml");
    report::write_atomic(&cfg_path, run.config.to_toml().as_bytes())?;
    let p = |x: &Path| x.display().to_string();
    let mut commands: Vec<Vec<String>> = Vec::new();
    let mut resumed = false;
    let policy = match &run.kind {
        MethodKind::Baseline => run.method.clone(),
        MethodKind::Checkpoint(c) => {
            // The file must still be the one the sweep checked (a long sweep, or a Slurm task
            // started later, could otherwise evaluate a replaced checkpoint under the old label).
            let now = std::fs::read(&c.path)
                .map_err(|e| run_err(run, format!("checkpoint `{}`: {e}", c.path.display())))?;
            if report::sha256::sha256_hex(&now) != c.sha256 {
                return Err(run_err(
                    run,
                    format!(
                        "checkpoint `{}` changed after the sweep file was loaded",
                        c.path.display()
                    ),
                ));
            }
            p(&c.path)
        }
        MethodKind::Learned {
            algo,
            arch,
            pretrain,
        } => {
            let tdir = dir.join("train");
            resumed = has_checkpoint(&tdir);
            if !resumed && tdir.exists() {
                std::fs::remove_dir_all(&tdir)
                    .map_err(|e| run_err(run, format!("{}: {e}", tdir.display())))?;
            }
            let mut a: Vec<String> = vec![
                "train".into(),
                "--config".into(),
                p(&cfg_path),
                "--algo".into(),
                algo.to_string(),
                "--arch".into(),
                arch.to_string(),
                "--pretrain".into(),
                pretrain.to_string(),
                "--seed".into(),
                run.seed.to_string(),
                if resumed { "--resume" } else { "--out" }.into(),
                p(&tdir),
                "--backend".into(),
                exec.backend.clone(),
            ];
            if let Some(n) = sweep.file.train.iterations {
                a.extend(["--iterations".into(), n.to_string()]);
            }
            if let Some(n) = sweep.file.train.envs {
                a.extend(["--envs".into(), n.to_string()]);
            }
            step(exec, run, &dir, "train", &a)?;
            commands.push(a);
            p(&tdir.join("best.safetensors"))
        }
    };
    let mut a: Vec<String> = vec![
        "eval".into(),
        "--config".into(),
        p(&cfg_path),
        "--policy".into(),
        policy,
        "--episodes".into(),
        run.episodes.to_string(),
        "--seed".into(),
        run.eval_seed.to_string(),
        "--out".into(),
        p(&dir),
        "--backend".into(),
        exec.backend.clone(),
    ];
    if !sweep.file.trajectory {
        a.push("--no-trajectory".into());
    }
    step(exec, run, &dir, "eval", &a)?;
    commands.push(a);
    let wall_s = started.elapsed().as_secs_f64();

    let m = read_metrics(&dir).map_err(|r| run_err(run, r))?;
    let doc = RunRecord {
        name: run.name.clone(),
        index: run.index,
        method: run.method.clone(),
        kind: match &run.kind {
            MethodKind::Baseline => RunKind::Baseline {
                baseline: run.method.clone(),
            },
            MethodKind::Checkpoint(c) => RunKind::Checkpoint {
                checkpoint: CheckpointRecord {
                    spec: c.spec.clone(),
                    path: p(&c.path),
                    sha256: c.sha256.clone(),
                    bytes: c.bytes,
                },
            },
            MethodKind::Learned {
                algo,
                arch,
                pretrain,
            } => RunKind::Learned {
                algo: algo.to_string(),
                arch: arch.to_string(),
                pretrain: pretrain.to_string(),
            },
        },
        point: run.point.iter().cloned().collect(),
        sets: run.sets.clone(),
        seed: run.seed,
        eval_seed: run.eval_seed,
        episodes: run.episodes,
        backend: m.backend.clone(),
        git_commit: commit.map(str::to_string),
        acp_gpu_version: env!("CARGO_PKG_VERSION").to_string(),
        sweep_file: p(&sweep.path),
        started_unix,
        wall_s,
        commands,
        train_resumed: resumed,
        mean: RunMean {
            acs: m.acs,
            fairness: m.fairness,
            energy_used_j: m.energy_j,
            failed: m.failed,
        },
    };
    let bytes = serde_json::to_vec_pretty(&doc).map_err(|e| run_err(run, e.to_string()))?;
    report::write_atomic(&dir.join("run.json"), &bytes)?;
    report::write_atomic(&dir.join(MARKER), format!("{wall_s:.3}\n").as_bytes())?;
    Ok(Outcome::Done { wall_s })
}

/// `OUT/runs/NAME/run.json`: what ran, with which inputs, and its means (written and read
/// through this struct).
#[derive(Debug, Clone, PartialEq, serde::Serialize, Deserialize)]
pub struct RunRecord {
    pub name: String,
    pub index: usize,
    pub method: String,
    pub kind: RunKind,
    /// The axis values of the run's grid point.
    pub point: BTreeMap<String, String>,
    /// Every `--set` the run's config was built with.
    pub sets: Vec<String>,
    pub seed: u64,
    /// First evaluation seed (`seed x seed_stride`).
    pub eval_seed: u64,
    pub episodes: usize,
    pub backend: String,
    pub git_commit: Option<String>,
    pub acp_gpu_version: String,
    pub sweep_file: String,
    pub started_unix: u64,
    pub wall_s: f64,
    /// The command lines run, in order.
    pub commands: Vec<Vec<String>>,
    pub train_resumed: bool,
    pub mean: RunMean,
}

/// The method of a [`RunRecord`] (`{"baseline": NAME}`, `{"checkpoint": {..}}` or the training
/// arguments).
#[derive(Debug, Clone, PartialEq, serde::Serialize, Deserialize)]
#[serde(untagged)]
pub enum RunKind {
    Baseline {
        baseline: String,
    },
    Checkpoint {
        checkpoint: CheckpointRecord,
    },
    Learned {
        algo: String,
        arch: String,
        pretrain: String,
    },
}

/// The evaluated checkpoint of a checkpoint method.
#[derive(Debug, Clone, PartialEq, serde::Serialize, Deserialize)]
pub struct CheckpointRecord {
    pub spec: String,
    pub path: String,
    pub sha256: String,
    pub bytes: u64,
}

/// Means over a run's episodes, as in its `metrics.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, Deserialize)]
pub struct RunMean {
    pub acs: f64,
    pub fairness: f64,
    pub energy_used_j: f64,
    pub failed: f64,
}

/// The numbers of a finished run that the tables use (means over its episodes).
#[derive(Debug, Clone, PartialEq)]
pub struct RunMetrics {
    pub backend: String,
    pub acs: f64,
    pub fairness: f64,
    /// Energy used per UAV, joules.
    pub energy_j: f64,
    /// Share of failed episodes.
    pub failed: f64,
}

/// Reads `DIR/metrics.json` (written by `eval`).
pub fn read_metrics(dir: &Path) -> Result<RunMetrics, String> {
    let path = dir.join("metrics.json");
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let mean = &v["mean"];
    let num = |k: &str| {
        mean[k]
            .as_f64()
            .ok_or_else(|| format!("{}: no numeric `mean.{k}`", path.display()))
    };
    Ok(RunMetrics {
        backend: v["backend"].as_str().unwrap_or("?").to_string(),
        acs: num("acs")?,
        fairness: num("fairness")?,
        energy_j: num("energy_used_j")?,
        failed: num("failed")?,
    })
}

/// Summary of [`run_all`].
#[derive(Debug, Clone, Default)]
pub struct RunReport {
    pub done: usize,
    pub skipped: usize,
    pub failed: Vec<String>,
}

/// Runs every incomplete run of `sweep`, `exec.jobs` at a time, then writes the tables.
/// A failed run does not stop the others, and the sweep then reports the failures.
pub fn run_all(sweep: &Sweep, exec: &Exec) -> Result<RunReport, SweepError> {
    // One sweep per directory at a time (each run's own directory is locked by its process).
    let _lock = report::rundir::lock(&exec.out)?;
    report::rundir::remove_temporaries(&exec.out);
    check_same_sweep(sweep, &exec.out)?;
    // A copy of the sweep file makes the sweep directory self-describing as well.
    if let Ok(text) = std::fs::read(&sweep.path) {
        report::write_atomic(&exec.out.join("sweep.toml"), &text)?;
    }
    let commit = git_commit(sweep.path.parent().unwrap_or_else(|| Path::new(".")));
    let mut rep = RunReport::default();
    let mut todo: Vec<&Run> = Vec::new();
    for r in &sweep.runs {
        if is_complete(&exec.out, r) {
            rep.skipped += 1;
        } else {
            todo.push(r);
        }
    }
    println!(
        "sweep {}: {} runs, {} already complete, {} to run with {} job(s)",
        sweep.path.display(),
        sweep.runs.len(),
        rep.skipped,
        todo.len(),
        exec.jobs
    );
    let next = AtomicUsize::new(0);
    let finished = AtomicUsize::new(0);
    let results: Mutex<Vec<(usize, Result<Outcome, SweepError>)>> = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..exec.jobs.max(1).min(todo.len().max(1)) {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(run) = todo.get(i) else { break };
                let r = execute(sweep, exec, run, commit.as_deref());
                let k = finished.fetch_add(1, Ordering::Relaxed) + 1;
                match &r {
                    Ok(Outcome::Done { wall_s }) => {
                        println!("[{k}/{}] {} done in {wall_s:.2} s", todo.len(), run.name)
                    }
                    Ok(Outcome::Skipped) => {
                        println!("[{k}/{}] {} already complete", todo.len(), run.name)
                    }
                    Err(e) => println!("[{k}/{}] {} FAILED: {e}", todo.len(), run.name),
                }
                if let Ok(mut v) = results.lock() {
                    v.push((run.index, r));
                }
            });
        }
    });
    let mut results = results.into_inner().unwrap_or_default();
    results.sort_by_key(|(i, _)| *i);
    for (_, r) in results {
        match r {
            Ok(Outcome::Done { .. }) => rep.done += 1,
            Ok(Outcome::Skipped) => rep.skipped += 1,
            Err(e) => rep.failed.push(e.to_string()),
        }
    }
    write_tables(sweep, &exec.out)?;
    if let Some(first) = rep.failed.first() {
        return Err(SweepError::Failed {
            failed: rep.failed.len(),
            total: todo.len(),
            first: first.clone(),
        });
    }
    Ok(rep)
}

/// Runs the single run `index` (a Slurm task). `expected` guards against a sweep file edited
/// after the script was written. Does not write the tables (tasks would race); `--collect` does.
pub fn run_index(
    sweep: &Sweep,
    exec: &Exec,
    index: usize,
    expected: Option<&str>,
) -> Result<(Run, Outcome), SweepError> {
    let run = sweep.runs.get(index).ok_or(SweepError::RunIndex {
        index,
        runs: sweep.runs.len(),
    })?;
    if let Some(e) = expected {
        if e != run.name {
            return Err(SweepError::RunName {
                index,
                expected: e.to_string(),
                actual: run.name.clone(),
            });
        }
    }
    report::ensure_dir(&exec.out)?;
    check_same_sweep(sweep, &exec.out)?;
    let commit = git_commit(sweep.path.parent().unwrap_or_else(|| Path::new(".")));
    let o = execute(sweep, exec, run, commit.as_deref())?;
    Ok((run.clone(), o))
}

/// Linux: the child gets SIGHUP when the sweep dies (even by SIGKILL), so a killed sweep
/// leaves no run going on alone; a `train` child then stops at its next episode boundary with
/// a checkpoint that the next sweep resumes (SIGHUP, not SIGTERM: the kernel sends it once per
/// exiting thread of the sweep, and a second SIGTERM would stop the child at once, without
/// that checkpoint; `crate::signal`). Elsewhere nothing changes.
fn stop_with_parent(cmd: &mut Command) {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt;
        // SAFETY: prctl and getppid are async-signal-safe; the closure allocates nothing.
        unsafe {
            cmd.pre_exec(|| {
                // A sweep started under nohup passes SIGHUP on as ignored; the child must hear it.
                libc::signal(libc::SIGHUP, libc::SIG_DFL);
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGHUP) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // The parent may have died before the prctl: then there is nobody to wait for.
                if libc::getppid() == 1 {
                    return Err(std::io::Error::from_raw_os_error(libc::ESRCH));
                }
                Ok(())
            });
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = cmd;
}

/// Single-quotes `s` for bash.
fn sh_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}

/// Absolute form of `p` (relative to the current directory), for scripts that run elsewhere.
fn absolute(p: &Path) -> PathBuf {
    std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf())
}

/// Writes `OUT/sweep.slurm`: a Slurm array job, one task per run, each running
/// `acp-gpu sweep FILE --out OUT --run-index $SLURM_ARRAY_TASK_ID`. Returns its path.
pub fn emit_slurm(sweep: &Sweep, exec: &Exec, only: &[String]) -> Result<PathBuf, SweepError> {
    report::ensure_dir(&exec.out)?;
    let logs = exec.out.join("slurm");
    report::ensure_dir(&logs)?;
    let n = sweep.runs.len();
    let (file, out, exe) = (
        absolute(&sweep.path),
        absolute(&exec.out),
        absolute(&exec.exe),
    );
    let stem = sweep
        .path
        .file_stem()
        .map(|s| sanitize(&s.to_string_lossy()))
        .unwrap_or_else(|| "sweep".into());
    let mut s = String::new();
    let _ = writeln!(s, "#!/bin/bash");
    let _ = writeln!(
        s,
        "# Generated by `acp-gpu sweep {} --emit slurm`: {n} runs, one array task each.",
        sweep.path.display()
    );
    let _ = writeln!(
        s,
        "# Submit with `sbatch {}`; when the tasks are done, build the tables with\n#   acp-gpu sweep {} --out {} --collect",
        out.join("sweep.slurm").display(),
        file.display(),
        out.display()
    );
    let _ = writeln!(
        s,
        "# A task whose run is already complete returns at once, so resubmitting finishes a grid."
    );
    let _ = writeln!(s, "#SBATCH --job-name=acp-{stem}");
    let _ = writeln!(s, "#SBATCH --array=0-{}", n.saturating_sub(1));
    let _ = writeln!(s, "#SBATCH --cpus-per-task=2");
    let _ = writeln!(
        s,
        "#SBATCH --output={}/%A_%a.out",
        absolute(&logs).display()
    );
    let _ = writeln!(s, "set -euo pipefail");
    let _ = writeln!(s, "RUNS=(");
    for r in &sweep.runs {
        let _ = writeln!(s, "  {}  # {}", sh_quote(&r.name), r.index);
    }
    let _ = writeln!(s, ")");
    let _ = writeln!(
        s,
        "I=\"${{SLURM_ARRAY_TASK_ID:?submit this script with sbatch (SLURM_ARRAY_TASK_ID is unset)}}\""
    );
    let _ = writeln!(s, "echo \"task $I of {n}: ${{RUNS[$I]}}\"");
    let mut cmd = format!(
        "exec \"${{ACP_GPU_BIN:-{}}}\" sweep {} --out {} --backend {} --run-index \"$I\" --run-name \"${{RUNS[$I]}}\"",
        exe.display(),
        sh_quote(&file.display().to_string()),
        sh_quote(&out.display().to_string()),
        sh_quote(&exec.backend)
    );
    if !only.is_empty() {
        cmd.push_str(&format!(" --methods {}", sh_quote(&only.join(","))));
    }
    let _ = writeln!(s, "{cmd}");
    let path = exec.out.join("sweep.slurm");
    report::write_atomic(&path, s.as_bytes())?;
    Ok(path)
}

/// Mean and sample standard deviation (n - 1; 0 for a single value).
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len();
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let m = v.iter().sum::<f64>() / n as f64;
    if n == 1 {
        return (m, 0.0);
    }
    let var = v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1) as f64;
    (m, var.sqrt())
}

/// One (method, axis point) cell of the tables.
#[derive(Debug, Clone)]
pub struct Cell {
    pub method: String,
    pub point: Vec<(String, String)>,
    pub total: usize,
    /// Metrics of the complete runs.
    pub runs: Vec<RunMetrics>,
}

impl Cell {
    fn stat(&self, f: impl Fn(&RunMetrics) -> f64) -> (f64, f64) {
        mean_std(&self.runs.iter().map(f).collect::<Vec<_>>())
    }
}

/// Groups the complete runs of `sweep` in `out` by (method, axis point), in grid order.
pub fn collect(sweep: &Sweep, out: &Path) -> Vec<Cell> {
    let mut cells: Vec<Cell> = Vec::new();
    for r in &sweep.runs {
        let pos = cells
            .iter()
            .position(|c| c.method == r.method && c.point == r.point);
        let idx = match pos {
            Some(i) => i,
            None => {
                cells.push(Cell {
                    method: r.method.clone(),
                    point: r.point.clone(),
                    total: 0,
                    runs: Vec::new(),
                });
                cells.len() - 1
            }
        };
        cells[idx].total += 1;
        if is_complete(out, r) {
            if let Ok(m) = read_metrics(&run_dir(out, r)) {
                cells[idx].runs.push(m);
            }
        }
    }
    cells
}

type Metric = (&'static str, &'static str, fn(&RunMetrics) -> f64, usize);

/// The table columns: (CSV name, Markdown title, value, decimals).
const METRICS: [Metric; 4] = [
    ("acs", "ACS", |m| m.acs, 3),
    ("fairness", "fairness", |m| m.fairness, 3),
    (
        "energy_kj",
        "energy used per UAV (kJ)",
        |m| m.energy_j / 1e3,
        1,
    ),
    ("failed", "failed share of episodes", |m| m.failed, 2),
];

/// `results.csv`: one row per (method, axis point), written with the `csv` crate (quoting what
/// needs it) and read back the same way by `plot`.
pub fn results_csv(sweep: &Sweep, cells: &[Cell]) -> String {
    let mut header = vec!["method".to_string()];
    header.extend(sweep.file.axis.iter().map(|a| a.key.clone()));
    header.extend(["runs_done".to_string(), "runs_total".to_string()]);
    for (name, ..) in METRICS {
        header.extend([format!("{name}_mean"), format!("{name}_std")]);
    }
    let mut rows = vec![header];
    for c in cells {
        let mut r = vec![c.method.clone()];
        r.extend(c.point.iter().map(|(_, v)| v.clone()));
        r.extend([c.runs.len().to_string(), c.total.to_string()]);
        for (_, _, f, _) in METRICS {
            if c.runs.is_empty() {
                r.extend([String::new(), String::new()]);
            } else {
                let (m, sd) = c.stat(f);
                r.extend([format!("{m:.6}"), format!("{sd:.6}")]);
            }
        }
        rows.push(r);
    }
    let mut w = csv::WriterBuilder::new()
        .terminator(csv::Terminator::Any(b'\n'))
        .from_writer(Vec::new());
    for r in &rows {
        // Writing to a Vec cannot fail.
        let _ = w.write_record(r);
    }
    String::from_utf8(w.into_inner().unwrap_or_default()).unwrap_or_default()
}

/// `results.md`: per metric, a table with a row per method and a column per axis point.
pub fn results_md(sweep: &Sweep, cells: &[Cell]) -> String {
    let mut points: Vec<Vec<(String, String)>> = Vec::new();
    let mut methods: Vec<String> = Vec::new();
    for c in cells {
        if !points.contains(&c.point) {
            points.push(c.point.clone());
        }
        if !methods.contains(&c.method) {
            methods.push(c.method.clone());
        }
    }
    let label = |p: &[(String, String)]| {
        if p.is_empty() {
            "all".to_string()
        } else {
            p.iter()
                .map(|(k, v)| format!("{}={v}", k.rsplit('.').next().unwrap_or(k)))
                .collect::<Vec<_>>()
                .join(", ")
        }
    };
    let done: usize = cells.iter().map(|c| c.runs.len()).sum();
    let total: usize = cells.iter().map(|c| c.total).sum();
    let mut s = String::new();
    let _ = writeln!(s, "# Results of `{}`\n", sweep.path.display());
    let _ = writeln!(
        s,
        "{done} of {total} runs complete. Each cell: mean ± sample standard deviation over the \
         seeds of complete runs (each run is itself the mean of its episodes; a cell of one run \
         shows no ±); `(d/n)` marks a cell with only d of its n runs complete, `—` one with \
         none.\n"
    );
    for (_, title, f, dec) in METRICS {
        let _ = writeln!(s, "## {title}\n");
        let _ = write!(s, "| method |");
        for p in &points {
            let _ = write!(s, " {} |", label(p));
        }
        let _ = write!(s, "\n|---|");
        for _ in &points {
            let _ = write!(s, "---|");
        }
        s.push('\n');
        for m in &methods {
            let _ = write!(s, "| {m} |");
            for p in &points {
                let cell = cells.iter().find(|c| &c.method == m && &c.point == p);
                match cell {
                    Some(c) if !c.runs.is_empty() => {
                        let (mean, sd) = c.stat(f);
                        if c.runs.len() > 1 {
                            let _ = write!(s, " {mean:.dec$} ± {sd:.dec$}");
                        } else {
                            // One seed has no spread to show (the CSV keeps its std of 0).
                            let _ = write!(s, " {mean:.dec$}");
                        }
                        if c.runs.len() < c.total {
                            let _ = write!(s, " ({}/{})", c.runs.len(), c.total);
                        }
                        s.push_str(" |");
                    }
                    _ => s.push_str(" — |"),
                }
            }
            s.push('\n');
        }
        s.push('\n');
    }
    s
}

/// Writes `OUT/results.csv` and `OUT/results.md` from the complete runs; returns the cells.
pub fn write_tables(sweep: &Sweep, out: &Path) -> Result<Vec<Cell>, SweepError> {
    report::ensure_dir(out)?;
    let cells = collect(sweep, out);
    report::write_atomic(
        &out.join("results.csv"),
        results_csv(sweep, &cells).as_bytes(),
    )?;
    report::write_atomic(
        &out.join("results.md"),
        results_md(sweep, &cells).as_bytes(),
    )?;
    Ok(cells)
}
