//! The run-directory side of training: the trainer state a checkpoint carries (a serde struct,
//! with a CRC-32 over it and every tensor), what `--resume` checks before it trusts a run
//! directory (the log is complete up to the checkpoint, a run without a checkpoint was started
//! with these arguments), and which checkpoint is the newest. The commit order itself is in
//! `train()` (log, then replay, then the checkpoint's rename).

use super::TrainError;
use serde_json::Value;
use std::path::{Path, PathBuf};

/// The trainer's state between iterations as the checkpoint header records it (`trainer`).
/// Read with `deny_unknown_fields` and exact integer types, so a value above u32 or a field of
/// the wrong type is refused instead of truncated.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainerState {
    /// Next iteration to run (an episode boundary).
    pub iteration: u32,
    /// SplitMix64 state, as a decimal string (JSON readers lose u64 precision).
    pub rng: String,
    /// Best evaluation ACS x fairness so far (`null` before the first evaluation).
    pub best_score: Option<f32>,
    pub env_steps: u64,
    pub updates: u64,
    /// Adam step count of each learner slot, in `Learner::slots` order.
    pub adam_t: Vec<u64>,
    pub algo: String,
    pub arch: String,
    pub envs: usize,
    pub seed: u64,
    /// The replay file of this checkpoint, in the same directory.
    pub replay: String,
    pub backend: String,
    /// PPO's value normalisation `[mean, var, count]` (exact f64); absent in checkpoints older
    /// than it, which resume with the identity normalisation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub value_norm: Option<[f64; 3]>,
    /// Reward scaling's return statistics `[mean, var, count]` (`train.reward_scaling`); absent
    /// when it is off and in older checkpoints.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reward_scale: Option<[f64; 3]>,
    /// Observation normalisation's per-feature statistics (`train.obs_norm`), `[mean, var,
    /// count]` each; absent when it is off and in older checkpoints.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obs_norm: Option<Vec<[f64; 3]>>,
    /// PPO's Lagrangian penalty scale (`train.ppo_failed_target`) of the next training episode;
    /// absent when the scale is fixed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub penalty_scale: Option<f32>,
    /// Whether the best evaluation so far is within `train.best_max_failed`; absent when the key
    /// is unset (every evaluation is within) and in older checkpoints.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub best_within: Option<bool>,
}

/// The checkpoint metadata key of [`state_crc`].
pub const STATE_CRC_KEY: &str = "trainer_crc32";

/// CRC-32 of a checkpoint's trainer state (its JSON) and of every tensor (name and values, by
/// name), verified on `--resume`: a flipped bit anywhere is refused, not trained on.
pub fn state_crc<'a>(
    trainer: &str,
    tensors: impl IntoIterator<Item = (&'a str, &'a [f32])>,
) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(trainer.as_bytes());
    for (name, vals) in tensors {
        h.update(name.as_bytes());
        h.update(bytemuck::cast_slice(vals));
    }
    h.finalize()
}

/// The line of OUT/config.toml that records the run's config hash (the one its checkpoints
/// carry), so a run stopped before its first checkpoint can be recognised on `--resume`.
pub const CONFIG_HASH_LINE: &str = "# config_hash = ";

/// Where a run's config text (`run_config_text`: a comment line of the run's own choices, then
/// the resolved TOML) differs from OUT/config.toml's: up to three `key (now X, the run's Y)`
/// items, the choices (`algo`, `envs`, `seed`, ...) and the TOML's `section.key`s alike;
/// `iterations` is not compared (a resume may go further). Empty when the file cannot be read
/// or nothing differs but what the hash covers and the text does not show.
pub fn config_differences(out: &Path, now: &str) -> Vec<String> {
    let Ok(old) =
        crate::bounded::read_to_string(&out.join("config.toml"), crate::bounded::RESULT_BYTES)
    else {
        return Vec::new();
    };
    // `# algo = ppo, arch = transformer, ...` -> (key, value) pairs.
    let choices = |text: &str| -> Vec<(String, String)> {
        text.lines()
            .find_map(|l| l.strip_prefix("# algo = ").map(|r| format!("algo = {r}")))
            .map(|l| {
                l.split(", ")
                    .filter_map(|kv| kv.split_once(" = "))
                    .filter(|(k, _)| *k != "iterations")
                    .map(|(k, v)| (k.to_string(), v.to_string()))
                    .collect()
            })
            .unwrap_or_default()
    };
    let keys = |text: &str| -> Vec<(String, String)> {
        let Ok(t) = text.parse::<toml::Table>() else {
            return Vec::new();
        };
        let mut v = Vec::new();
        for (sec, tab) in &t {
            match tab.as_table() {
                Some(tab) => v.extend(
                    tab.iter()
                        .map(|(k, x)| (format!("{sec}.{k}"), x.to_string())),
                ),
                None => v.push((sec.clone(), tab.to_string())),
            }
        }
        v
    };
    let mut diffs = Vec::new();
    for (a, b) in [(choices(now), choices(&old)), (keys(now), keys(&old))] {
        let get = |set: &[(String, String)], k: &str| {
            set.iter().find(|(x, _)| x == k).map(|(_, v)| v.clone())
        };
        // Each key once, in the order it first appears (this run's keys, then the file's).
        let mut seen = std::collections::BTreeSet::new();
        for k in a.iter().chain(&b).map(|(k, _)| k) {
            if !seen.insert(k) {
                continue;
            }
            let (x, y) = (get(&a, k), get(&b, k));
            if x != y {
                let show = |v: Option<String>| v.unwrap_or_else(|| "unset".into());
                diffs.push(format!("`{k}` (now {}, the run's {})", show(x), show(y)));
            }
        }
    }
    diffs.truncate(3);
    diffs
}

/// Whether a run directory without a checkpoint was started by a run of these arguments
/// (`hash`, recorded in OUT/config.toml), or stopped before even its config.toml: then it can
/// start again. One whose config is another run's (or has no hash line) is refused, naming
/// where it differs from `now` (this run's config text).
pub fn started_here(out: &Path, hash: &str, now: &str) -> Result<bool, TrainError> {
    let Ok(text) =
        crate::bounded::read_to_string(&out.join("config.toml"), crate::bounded::RESULT_BYTES)
    else {
        return Ok(true);
    };
    let recorded = text
        .lines()
        .find_map(|l| l.strip_prefix(CONFIG_HASH_LINE))
        .map(str::trim);
    match recorded {
        Some(h) if h == hash => Ok(true),
        Some(_) => {
            let diffs = config_differences(out, now);
            let at = if diffs.is_empty() {
                String::new()
            } else {
                format!(" (it differs in {})", diffs.join(", "))
            };
            Err(TrainError::Resume {
                path: out.display().to_string(),
                reason: format!("no checkpoint yet, and its config.toml is of other arguments{at}; resume with the same arguments"),
            })
        }
        None => Err(TrainError::Resume {
            path: out.display().to_string(),
            reason: "no checkpoint in checkpoints/".into(),
        }),
    }
}

/// The lines of `log.jsonl` (`text`) a resume at checkpoint iteration `iter` keeps, verified
/// (issue 39): every line up to the checkpoint's last iteration parses as a JSON object with a
/// `phase`, the pre-training lines come first (and exist with `pretrain`), and the RL lines are
/// iterations `0..iter` in order. What follows (the iterations after the checkpoint, which the
/// resume replays) is dropped; where that tail is damaged (a line that does not parse, out of
/// order) the second value is a warning saying where it was cut. Damage before the checkpoint's
/// last line is an error: those lines cannot be replayed.
pub fn resume_log(
    text: &str,
    iter: u32,
    pretrain: bool,
) -> Result<(Vec<String>, Option<String>), String> {
    let mut kept = Vec::new();
    let mut rl = 0u32;
    let mut seen_pretrain = false;
    for (i, line) in text.lines().enumerate() {
        let no = i + 1;
        let (object, phase, it) = line_keys(line);
        let phase = phase.as_deref();
        let ok_rl = phase == Some("rl") && it == Some(rl as u64);
        // Past the checkpoint's lines (and into the RL phase): the replayed tail.
        // (At iteration 0 the tail starts with the first RL line: a damaged line before it
        // could be a pre-training line, and is refused.)
        if rl == iter && (iter > 0 || phase == Some("rl")) {
            let damaged = text.lines().skip(i).enumerate().find(|(j, l)| {
                let (_, p, t) = line_keys(l);
                !(p.as_deref() == Some("rl") && t == Some(iter as u64 + *j as u64))
            });
            let warn = damaged.map(|(j, _)| {
                format!(
                    "log.jsonl: line {} after the checkpoint's iteration {iter} is damaged; the log is cut at the checkpoint",
                    no + j
                )
            });
            return finish(kept, rl, iter, pretrain, seen_pretrain).map(|k| (k, warn));
        }
        match phase {
            Some("rl") if ok_rl => rl += 1,
            Some("rl") => {
                return Err(format!(
                    "log.jsonl line {no}: RL line of iteration {} where the checkpoint at iteration {iter} expects iteration {rl}",
                    it.map_or("?".into(), |t| t.to_string())
                ))
            }
            Some(_) if rl == 0 => seen_pretrain = true,
            _ => {
                return Err(format!(
                    "log.jsonl line {no} (before the checkpoint's iteration {iter}) is damaged: {}",
                    if !object {
                        "not a JSON object"
                    } else {
                        "no phase, or a pre-training line among the RL lines"
                    }
                ))
            }
        }
        kept.push(line.to_string());
    }
    finish(kept, rl, iter, pretrain, seen_pretrain).map(|k| (k, None))
}

/// A log line's `phase` and `iteration`, and whether it is a JSON object at all.
fn line_keys(line: &str) -> (bool, Option<String>, Option<u64>) {
    match serde_json::from_str::<Value>(line) {
        Ok(v) if v.is_object() => (
            true,
            v.get("phase").and_then(Value::as_str).map(String::from),
            v.get("iteration").and_then(Value::as_u64),
        ),
        _ => (false, None, None),
    }
}

fn finish(
    kept: Vec<String>,
    rl: u32,
    iter: u32,
    pretrain: bool,
    seen_pretrain: bool,
) -> Result<Vec<String>, String> {
    if pretrain && !seen_pretrain {
        return Err("log.jsonl lacks the pre-training lines".into());
    }
    if rl != iter {
        return Err(format!(
            "log.jsonl holds {rl} RL lines, not iterations 0..{iter} of the checkpoint"
        ));
    }
    Ok(kept)
}

/// The newest `iter-NNNNNN.safetensors` of `dir` (temporaries never count).
pub fn newest_checkpoint(dir: &Path) -> Option<(u32, PathBuf)> {
    let mut newest: Option<(u32, PathBuf)> = None;
    for e in std::fs::read_dir(dir).ok()?.flatten() {
        let f = e.file_name().to_string_lossy().to_string();
        if let Some(num) = f
            .strip_prefix("iter-")
            .and_then(|s| s.strip_suffix(".safetensors"))
        {
            if let Ok(i) = num.parse::<u32>() {
                if newest.as_ref().is_none_or(|(j, _)| i > *j) {
                    newest = Some((i, e.path()));
                }
            }
        }
    }
    newest
}
