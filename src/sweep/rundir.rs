//! A run's directory `OUT/runs/NAME/`: its completion marker, its `run.json` record, the metrics
//! the tables read from its `metrics.json`, and the checks that it belongs to this sweep.

use super::{Run, Sweep, SweepError};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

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
pub(super) fn check_same_sweep(sweep: &Sweep, out: &Path) -> Result<(), SweepError> {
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
        if let Ok(text) =
            crate::bounded::read_to_string(&dir.join("config.toml"), crate::bounded::RESULT_BYTES)
        {
            if text != run.config.to_toml() {
                return Err(other("config"));
            }
        }
        let recorded: Option<RunRecord> =
            crate::bounded::read(&dir.join("run.json"), crate::bounded::RESULT_BYTES)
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
    let vouched = crate::report::rundir::vouched(dir).map_err(|r| {
        format!(
            "{}: {r}",
            dir.join(crate::report::rundir::MANIFEST).display()
        )
    })?;
    let text = crate::bounded::read_to_string(&path, crate::bounded::RESULT_BYTES)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    vouched
        .check_bytes("metrics.json", text.as_bytes())
        .map_err(|r| format!("{}: {r}", path.display()))?;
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
