//! `acp-gpu plot`: learning curves (the paper's Fig. 14) from a trainer's `log.jsonl`.
//!
//! The log has one JSON object per line with `"iteration"`, an optional `"phase"` (`"pretrain"`
//! or `"rl"`) and numeric keys named `charts/...` and `losses/...` (CleanRL style). Nothing about
//! the key names is hard-wired: every numeric key found becomes a curve. Keys are grouped by
//! (phase, prefix before the first `/`); a group is one row of panels, one panel per key, so
//! quantities of different scales (a loss and an ACS) never share an axis. Rows come in the
//! order pre-training, RL, then other phases; within a phase `charts` before `losses`.

use super::figure::{self, de, series_color, Figure, FigureError, FONT};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::io::BufRead;
use std::path::Path;

/// Errors of `plot`; each names the file (and line) at fault.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("`{path}`: {reason}")]
    Input { path: String, reason: String },
    #[error(transparent)]
    Figure(#[from] FigureError),
}

/// One curve: `(x, y)` points in log order.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub key: String,
    pub points: Vec<(f64, f64)>,
}

/// One row of panels: a phase and a key prefix.
#[derive(Debug, Clone, PartialEq)]
pub struct Group {
    /// As logged (`"pretrain"`, `"rl"`, ...), empty when lines carry no phase.
    pub phase: String,
    /// `charts`, `losses`, ... (the part of the key before the first `/`).
    pub prefix: String,
    pub series: Vec<Series>,
}

impl Group {
    /// Phase name for panel titles, e.g. "pre-training".
    pub fn title(&self) -> String {
        let phase = match self.phase.as_str() {
            "pretrain" => "pre-training",
            "rl" => "RL training",
            "" => "training",
            p => p,
        };
        phase.to_string()
    }
}

fn phase_rank(p: &str) -> (u8, String) {
    match p {
        "pretrain" => (0, String::new()),
        "rl" => (1, String::new()),
        "" => (3, String::new()),
        o => (2, o.to_string()),
    }
}

fn prefix_rank(p: &str) -> (u8, String) {
    match p {
        "charts" => (0, String::new()),
        "losses" => (1, String::new()),
        o => (2, o.to_string()),
    }
}

/// Reads `log` into groups of curves. The x value is `"iteration"` when the line has it, else
/// the line number.
pub fn read_log(log: &Path) -> Result<Vec<Group>, PlotError> {
    let err = |reason: String| PlotError::Input {
        path: log.display().to_string(),
        reason,
    };
    let f = std::fs::File::open(log).map_err(|e| err(e.to_string()))?;
    type Key = ((u8, String), (u8, String), String, String);
    // (phase rank, prefix rank, phase, prefix) -> key -> points; BTreeMaps keep a stable order.
    let mut groups: BTreeMap<Key, BTreeMap<String, Vec<(f64, f64)>>> = BTreeMap::new();
    for (i, line) in std::io::BufReader::new(f).lines().enumerate() {
        let line = line.map_err(|e| err(e.to_string()))?;
        if line.trim().is_empty() {
            continue;
        }
        let v: serde_json::Value =
            serde_json::from_str(&line).map_err(|e| err(format!("line {}: {e}", i + 1)))?;
        let obj = v
            .as_object()
            .ok_or_else(|| err(format!("line {}: not a JSON object", i + 1)))?;
        let x = obj
            .get("iteration")
            .and_then(|x| x.as_f64())
            .unwrap_or(i as f64);
        let phase = obj
            .get("phase")
            .and_then(|p| p.as_str())
            .unwrap_or("")
            .to_string();
        for (k, val) in obj {
            if k == "iteration" || k == "phase" {
                continue;
            }
            let Some(y) = val.as_f64().filter(|y| y.is_finite()) else {
                continue;
            };
            let prefix = k.split_once('/').map(|(p, _)| p).unwrap_or("other");
            groups
                .entry((
                    phase_rank(&phase),
                    prefix_rank(prefix),
                    phase.clone(),
                    prefix.to_string(),
                ))
                .or_default()
                .entry(k.clone())
                .or_default()
                .push((x, y));
        }
    }
    if groups.is_empty() {
        return Err(err(
            "no numeric keys to plot (expected lines like {\"iteration\": 1, \"charts/acs\": 0.5})"
                .into(),
        ));
    }
    Ok(groups
        .into_iter()
        .map(|((_, _, phase, prefix), keys)| Group {
            phase,
            prefix,
            series: keys
                .into_iter()
                .map(|(key, points)| Series { key, points })
                .collect(),
        })
        .collect())
}

/// The figure: rows of panels.
#[derive(Debug, Clone)]
pub struct Curves {
    pub title: String,
    pub groups: Vec<Group>,
}

/// Panels per row at most; a group with more keys wraps onto further rows.
const MAX_COLS: usize = 4;
const PANEL: (u32, u32) = (420, 290);
const TITLE_H: u32 = 40;

impl Curves {
    /// Rows of (group index, series index) in drawing order.
    fn layout(&self) -> Vec<Vec<(usize, usize)>> {
        let mut rows = Vec::new();
        for (g, grp) in self.groups.iter().enumerate() {
            let idx: Vec<(usize, usize)> = (0..grp.series.len()).map(|s| (g, s)).collect();
            for chunk in idx.chunks(MAX_COLS) {
                rows.push(chunk.to_vec());
            }
        }
        rows
    }

    fn cols(&self) -> usize {
        self.layout().iter().map(|r| r.len()).max().unwrap_or(1)
    }
}

/// Tick label: at most 3 decimals, trailing zeros dropped, no "-0".
fn tick(v: f64) -> String {
    let s = if v.abs() >= 100.0 {
        format!("{v:.0}")
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    };
    if s == "-0" {
        "0".into()
    } else {
        s
    }
}

fn range(v: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for x in v {
        lo = lo.min(x);
        hi = hi.max(x);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 {
        let pad = if lo.abs() > 1e-12 {
            lo.abs() * 0.1
        } else {
            1.0
        };
        return (lo - pad, hi + pad);
    }
    let pad = (hi - lo) * 0.05;
    (lo - pad, hi + pad)
}

impl Figure for Curves {
    fn size(&self) -> (u32, u32) {
        let rows = self.layout().len().max(1) as u32;
        (PANEL.0 * self.cols() as u32, TITLE_H + PANEL.1 * rows)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let root = root.titled(&self.title, (FONT, 22)).map_err(de)?;
        let layout = self.layout();
        let cols = self.cols();
        let cells = root.split_evenly((layout.len(), cols));
        for (r, row) in layout.iter().enumerate() {
            for (c, &(g, s)) in row.iter().enumerate() {
                let grp = &self.groups[g];
                let ser = &grp.series[s];
                let area = &cells[r * cols + c];
                let (x0, x1) = range(ser.points.iter().map(|p| p.0));
                let (y0, y1) = range(ser.points.iter().map(|p| p.1));
                let mut chart = ChartBuilder::on(area)
                    .caption(format!("{} · {}", grp.title(), ser.key), (FONT, 15))
                    .margin(10)
                    .x_label_area_size(34)
                    .y_label_area_size(62)
                    .build_cartesian_2d(x0..x1, y0..y1)
                    .map_err(de)?;
                chart
                    .configure_mesh()
                    .x_desc("iteration")
                    .x_labels(6)
                    .y_labels(6)
                    .label_style((FONT, 12))
                    .light_line_style(TRANSPARENT)
                    .bold_line_style(RGBColor(232, 232, 232))
                    .x_label_formatter(&|v| tick(*v))
                    .y_label_formatter(&|v| tick(*v))
                    .draw()
                    .map_err(de)?;
                let col = series_color(g);
                chart
                    .draw_series(LineSeries::new(
                        ser.points.iter().copied(),
                        col.stroke_width(2),
                    ))
                    .map_err(de)?;
                if ser.points.len() == 1 {
                    // A single point is invisible as a line.
                    chart
                        .draw_series(ser.points.iter().map(|&p| Circle::new(p, 4, col.filled())))
                        .map_err(de)?;
                }
            }
        }
        Ok(())
    }
}

/// Plots `log` to `out` (.svg or .png). Returns the groups drawn.
pub fn plot(log: &Path, out: &Path) -> Result<Vec<Group>, PlotError> {
    figure::Format::of(out)?;
    let groups = read_log(log)?;
    let fig = Curves {
        title: format!("learning curves: {}", log.display()),
        groups,
    };
    figure::save(&fig, out)?;
    Ok(fig.groups)
}
