//! The sweep file (`configs/sweeps/*.toml`) and its expansion into the grid of runs: methods x
//! axis points x seeds, each run's config resolved and validated before anything runs.

use super::checkpoint::read_checkpoint;
use super::{CheckpointRef, SweepError};
use crate::config::Config;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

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

/// The safety-layer suffixes of a method label: `X+safety` flies X behind the connectivity
/// safety layer (`eval --safety on`), `X-no-safety` without it (`eval --safety off`); any other
/// label flies as its policy says (baselines without the layer, a trained actor as its
/// checkpoint's metadata says).
pub const SAFETY_SUFFIXES: [(&str, bool); 2] = [("+safety", true), ("-no-safety", false)];

/// A label without its safety suffix, and the suffix's `--safety` choice.
pub fn split_safety(label: &str) -> (&str, Option<bool>) {
    for (suffix, on) in SAFETY_SUFFIXES {
        if let Some(base) = label.strip_suffix(suffix) {
            if !base.is_empty() {
                return (base, Some(on));
            }
        }
    }
    (label, None)
}

/// The kind of method `name`, or `None` when it is unknown. A safety suffix
/// ([`SAFETY_SUFFIXES`]) on a built-in method names the same method behind (or without) the
/// layer.
pub fn method_kind(name: &str) -> Option<MethodKind> {
    let name = split_safety(name).0;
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
pub(super) fn sanitize(s: &str) -> String {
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
        let ferr = file_err(path);
        let text = crate::bounded::read_to_string(path, crate::bounded::CONFIG_BYTES)
            .map_err(|e| ferr(e.to_string()))?;
        let file: SweepFile = toml::from_str(&text).map_err(|e| {
            ferr(
                e.to_string()
                    .split_whitespace()
                    .collect::<Vec<_>>()
                    .join(" "),
            )
        })?;
        file.check(only).map_err(&ferr)?;
        let points = file.points().map_err(&ferr)?;
        let mut runs = Vec::new();
        for m in &file.methods {
            if only.is_empty() || only.contains(m) {
                file.expand(path, m, &points, &mut runs)?;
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

/// The error of sweep file `path` for `reason`.
fn file_err(path: &Path) -> impl Fn(String) -> SweepError + '_ {
    move |reason| SweepError::File {
        path: path.display().to_string(),
        reason,
    }
}

impl SweepFile {
    /// Everything that can be checked before a config is built: the first failing check's
    /// reason.
    fn check(&self, only: &[String]) -> Result<(), String> {
        if self.methods.is_empty() {
            return Err("`methods` is empty".into());
        }
        if self.seeds.is_empty() {
            return Err("`seeds` is empty".into());
        }
        if self.episodes == 0 || self.episodes as u64 > self.seed_stride {
            return Err(format!(
                "`episodes` must be in 1..=seed_stride ({}), got {}",
                self.seed_stride, self.episodes
            ));
        }
        self.check_methods()?;
        for (key, v) in [
            ("envs", self.train.envs),
            ("iterations", self.train.iterations),
        ] {
            if v == Some(0) {
                return Err(format!("[train] {key} must be >= 1"));
            }
        }
        for kv in &self.train.set {
            if !kv.starts_with("train.") {
                return Err(format!(
                    "[train] set: `{kv}`: only `train.*` keys belong here (put scenario keys in the top-level `set`)"
                ));
            }
        }
        for m in only {
            if !self.methods.contains(m) {
                return Err(format!(
                    "--methods: `{m}` is not among the file's methods ({})",
                    self.methods.join(", ")
                ));
            }
        }
        let mut seen = std::collections::HashSet::new();
        for a in &self.axis {
            if a.values.is_empty() {
                return Err(format!("axis `{}` has no values", a.key));
            }
            if !seen.insert(a.key.clone()) {
                return Err(format!("axis `{}` appears twice", a.key));
            }
        }
        Ok(())
    }

    /// The `[checkpoint]` labels, the method names and the `[method.*]` overrides.
    fn check_methods(&self) -> Result<(), String> {
        for label in self.checkpoint.keys() {
            if method_kind(label).is_some() {
                return Err(format!(
                    "[checkpoint] `{label}` is the name of a built-in method; give the checkpoint its own label (e.g. `{label}@paper-default`)"
                ));
            }
            if label.is_empty() || sanitize(label) != *label {
                return Err(format!(
                    "[checkpoint] label `{label}`: use letters, digits and `._=-+@` only (it names run directories)"
                ));
            }
            if !self.methods.contains(label) {
                return Err(format!("[checkpoint] `{label}` is not listed in `methods`"));
            }
        }
        for m in self.methods.iter().chain(self.method.keys()) {
            if method_kind(m).is_none() && !self.checkpoint.contains_key(m) {
                let known: Vec<&str> = crate::policy::BASELINES
                    .iter()
                    .copied()
                    .chain(LEARNED.iter().map(|l| l.0))
                    .collect();
                return Err(format!(
                    "unknown method `{m}` (known: {}, or a label of the [checkpoint] table; each may end in `+safety` or `-no-safety`)",
                    known.join(", ")
                ));
            }
        }
        for o in self.method.values() {
            if o.episodes == Some(0) || o.seeds.as_ref().is_some_and(|s| s.is_empty()) {
                return Err("a [method.*] override has no seeds or 0 episodes".into());
            }
        }
        Ok(())
    }

    /// The cartesian product of the axes, first axis slowest: each point's `(key, value)`s.
    fn points(&self) -> Result<Vec<Vec<(String, String)>>, String> {
        let mut points: Vec<Vec<(String, String)>> = vec![Vec::new()];
        for a in &self.axis {
            let mut next = Vec::new();
            for p in &points {
                for v in &a.values {
                    let t = value_text(v).map_err(|r| format!("axis `{}`: {r}", a.key))?;
                    let mut q = p.clone();
                    q.push((a.key.clone(), t));
                    next.push(q);
                }
            }
            points = next;
        }
        Ok(points)
    }

    /// Appends method `m`'s runs at every point and seed to `runs`. A checkpoint is read,
    /// hashed and loaded once here, and bound to every grid point's N and K, so a missing file
    /// or an MLP actor at another N or K fails before any run starts.
    fn expand(
        &self,
        path: &Path,
        m: &str,
        points: &[Vec<(String, String)>],
        runs: &mut Vec<Run>,
    ) -> Result<(), SweepError> {
        let ferr = file_err(path);
        let dir = path.parent().unwrap_or_else(|| Path::new("."));
        let base = self.config.as_ref().map(|c| dir.join(c));
        let (kind, mut actor) = match self.checkpoint.get(m) {
            Some(spec) => {
                let (c, a) = read_checkpoint(m, spec, dir).map_err(&ferr)?;
                (MethodKind::Checkpoint(c), Some(a))
            }
            None => (
                method_kind(m).ok_or_else(|| ferr(format!("unknown method `{m}`")))?,
                None,
            ),
        };
        let ov = self.method.get(m).cloned().unwrap_or_default();
        let seeds = ov.seeds.clone().unwrap_or_else(|| self.seeds.clone());
        let episodes = ov.episodes.unwrap_or(self.episodes);
        // Seeds x seed_stride used to saturate, so two seeds evaluated the same episodes.
        let eval_seed = |seed: u64| {
            seed.checked_mul(self.seed_stride)
                .filter(|s| s.checked_add(episodes as u64).is_some())
                .ok_or_else(|| {
                    ferr(format!(
                        "seed {seed} x seed_stride {} overflows the episode seeds (u64)",
                        self.seed_stride
                    ))
                })
        };
        // A learned method's config holds its algorithm's preset (the run's config.toml that
        // `train --config` reads then carries the preset's values).
        let preset = match kind {
            MethodKind::Learned { algo, pretrain, .. } => Some(crate::config::Preset {
                algo,
                started: pretrain == "on",
            }),
            _ => None,
        };
        for p in points {
            let mut sets = self.set.clone();
            if matches!(kind, MethodKind::Learned { .. }) {
                sets.extend(self.train.set.iter().cloned());
            }
            sets.extend(p.iter().map(|(k, v)| format!("{k}={v}")));
            let mut name = sanitize(m);
            for (k, v) in p {
                name.push_str("__");
                name.push_str(&sanitize(&format!("{k}={v}")));
            }
            let config = Config::load_preset(base.as_deref(), preset, &sets).map_err(|err| {
                SweepError::Config {
                    path: path.display().to_string(),
                    run: name.clone(),
                    err,
                }
            })?;
            if let Some(a) = actor.as_mut() {
                a.bind(config.env.num_uavs as usize, config.env.num_pois as usize)
                    .map_err(|e| ferr(format!("checkpoint `{m}` cannot run `{name}`: {e}")))?;
            }
            for &seed in &seeds {
                runs.push(Run {
                    index: runs.len(),
                    name: format!("{name}__seed{seed}"),
                    method: m.to_string(),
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
        Ok(())
    }
}
