//! `OUT/dashboard.html`: the learning curves of a training run in one self-contained page,
//! rewritten by `train` at each evaluation (atomically, from the `log.jsonl` it has just
//! written), with the baselines' evaluation as horizontal lines once they are known (the
//! trainer's closing table). `acp-gpu view RUN... --dashboard` builds the same page for one run
//! or, for several (e.g. one per seed), their mean ± std bands (`report::plot::read_runs`, the
//! reader of `acp-gpu plot`).

use super::page;
use super::ViewError;
use crate::env::EpisodeMetrics;
use crate::report::plot::{self, Group};
use crate::report::{mean_metrics, write_atomic};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One curve of the page.
#[derive(Debug, Clone, Serialize)]
pub struct Curve {
    /// `charts/eval_acs`, `losses/critic`, ...
    pub key: String,
    /// `pretrain`, `rl`, ... (empty when the log has no phase).
    pub phase: String,
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    /// Across-run standard deviation at each point (several runs), else empty.
    pub std: Vec<f64>,
}

/// A baseline's evaluation, keyed like the log's evaluation curves.
#[derive(Debug, Clone, Serialize)]
pub struct Baseline {
    pub name: String,
    pub values: BTreeMap<String, f64>,
}

/// The page's data.
#[derive(Debug, Clone, Serialize)]
pub struct Dashboard {
    pub title: String,
    pub runs: Vec<String>,
    /// `iteration` (one run) or `env-steps` (the mean of several).
    pub x_label: String,
    pub curves: Vec<Curve>,
    pub baselines: Vec<Baseline>,
}

/// The baselines' mean evaluation metrics under the log's keys (`charts/eval_*`).
pub fn baselines(named: &[(String, Vec<EpisodeMetrics>)]) -> Vec<Baseline> {
    named
        .iter()
        .map(|(name, eps)| {
            let m = mean_metrics(eps);
            let values = [
                ("charts/eval_acs", m.acs),
                ("charts/eval_fairness", m.fairness),
                ("charts/eval_return", m.ret),
                ("charts/eval_failed", m.failed),
                ("charts/eval_lost", m.lost),
            ]
            .into_iter()
            .map(|(k, v)| (k.to_string(), v as f64))
            .collect();
            Baseline {
                name: name.clone(),
                values,
            }
        })
        .collect()
}

fn curves(groups: Vec<Group>) -> Vec<Curve> {
    groups
        .into_iter()
        .flat_map(|g| {
            let phase = g.phase;
            g.series.into_iter().map(move |s| Curve {
                key: s.key,
                phase: phase.clone(),
                x: s.points.iter().map(|p| p.0).collect(),
                y: s.points.iter().map(|p| p.1).collect(),
                std: s.std.unwrap_or_default(),
            })
        })
        .collect()
}

/// The dashboard of the logs of `runs` (train run directories): one run's curves, or the mean
/// ± std of several.
pub fn from_runs(runs: &[PathBuf], baselines: Vec<Baseline>) -> Result<Dashboard, ViewError> {
    let logs: Vec<PathBuf> = runs.iter().map(|r| r.join("log.jsonl")).collect();
    for (r, l) in runs.iter().zip(&logs) {
        if !l.is_file() {
            return Err(ViewError::NoLog(r.display().to_string()));
        }
    }
    let (groups, x_label) = if logs.len() == 1 {
        (plot::read_log(&logs[0])?, "iteration")
    } else {
        (plot::read_runs(&logs)?, "env-steps")
    };
    let names: Vec<String> = runs.iter().map(|r| r.display().to_string()).collect();
    Ok(Dashboard {
        title: match names.as_slice() {
            [one] => format!("training: {one}"),
            many => format!("training: mean ± std over {} runs", many.len()),
        },
        runs: names,
        x_label: x_label.into(),
        curves: curves(groups),
        baselines,
    })
}

/// Writes `d` as a page to `out`, atomically.
pub fn write(d: &Dashboard, out: &Path) -> Result<(), ViewError> {
    let html = page::html(&d.title, d, page::DASHBOARD_JS);
    Ok(write_atomic(out, html.as_bytes())?)
}

/// What `train` calls after each evaluation (and at the end, with the closing table's
/// baselines): `RUN/dashboard.html` from `RUN/log.jsonl`.
pub fn write_run(run: &Path, named: &[(String, Vec<EpisodeMetrics>)]) -> Result<(), ViewError> {
    let d = from_runs(&[run.to_path_buf()], baselines(named))?;
    write(&d, &run.join("dashboard.html"))
}
