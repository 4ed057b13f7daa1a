//! `acp-gpu plot`: learning curves (the paper's Fig. 14) from a trainer's `log.jsonl`.
//!
//! The log has one JSON object per line with `"iteration"`, an optional `"phase"` (`"pretrain"`
//! or `"rl"`) and numeric keys named `charts/...` and `losses/...` (CleanRL style). Nothing about
//! the key names is hard-wired: every numeric key found becomes a curve. Keys are grouped by
//! (phase, prefix before the first `/`); a group is one row of panels, one panel per key, so
//! quantities of different scales (a loss and an ACS) never share an axis. Rows come in the
//! order pre-training, RL, then other phases; within a phase `charts` before `losses`.
//!
//! Given several logs (e.g. the 5 training seeds of one algorithm), [`plot_runs`] draws the RL
//! phase as Fig. 14 does: the mean over runs against env-steps with a shaded ±1 std band.

use super::figure::{self, de, series_color, Figure, FigureError, FONT};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::collections::BTreeMap;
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
    /// Across-run standard deviation at each point (the band of [`plot_runs`]), else `None`.
    pub std: Option<Vec<f64>>,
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
    let lines =
        crate::bounded::lines(log, crate::bounded::LINES_BYTES).map_err(|e| err(e.to_string()))?;
    type Key = ((u8, String), (u8, String), String, String);
    // (phase rank, prefix rank, phase, prefix) -> key -> points; BTreeMaps keep a stable order.
    let mut groups: BTreeMap<Key, BTreeMap<String, Vec<(f64, f64)>>> = BTreeMap::new();
    for (i, line) in lines.enumerate() {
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
        if !plottable(x) {
            return Err(err(format!(
                "line {}: `iteration` = {x} is out of the plottable range (|v| <= {MAX_ABS:e})",
                i + 1
            )));
        }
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
            if !plottable(y) {
                return Err(err(format!(
                    "line {}: `{k}` = {y} is out of the plottable range (|v| <= {MAX_ABS:e})",
                    i + 1
                )));
            }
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
                .map(|(key, points)| Series {
                    key,
                    points,
                    std: None,
                })
                .collect(),
        })
        .collect())
}

/// The figure: rows of panels.
#[derive(Debug, Clone)]
pub struct Curves {
    pub title: String,
    pub x_label: String,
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
    } else if v.abs() < 0.01 && v.abs() > 1e-12 {
        // Learning rates and the like (1e-3 steps): three decimals would print them as 0.
        // (Below 1e-12 it is the rounding of a tick at 0.)
        let e = format!("{v:.2e}");
        let (m, x) = e.split_once('e').unwrap_or((&e, "0"));
        let m = m.trim_end_matches('0').trim_end_matches('.');
        format!("{m}e{x}")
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

/// The largest magnitude plotted: beyond it the axis span overflows to infinity and the tick
/// search never ends (a log with ±1.7e308 or a results.csv with `inf` hung `plot`).
const MAX_ABS: f64 = 1e30;

fn plottable(v: f64) -> bool {
    v.is_finite() && v.abs() <= MAX_ABS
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
                let band: Vec<(f64, f64)> = match &ser.std {
                    Some(sd) => ser
                        .points
                        .iter()
                        .zip(sd)
                        .map(|(p, s)| (p.1 - s, p.1 + s))
                        .collect(),
                    None => Vec::new(),
                };
                let (y0, y1) = range(
                    ser.points
                        .iter()
                        .map(|p| p.1)
                        .chain(band.iter().flat_map(|b| [b.0, b.1])),
                );
                let mut chart = ChartBuilder::on(area)
                    .caption(format!("{} · {}", grp.title(), ser.key), (FONT, 15))
                    .margin(10)
                    .x_label_area_size(34)
                    .y_label_area_size(62)
                    .build_cartesian_2d(x0..x1, y0..y1)
                    .map_err(de)?;
                chart
                    .configure_mesh()
                    .x_desc(self.x_label.as_str())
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
                if !band.is_empty() {
                    // The ±1 std band: upper edge left to right, lower edge back.
                    let poly: Vec<(f64, f64)> = ser
                        .points
                        .iter()
                        .zip(&band)
                        .map(|(p, b)| (p.0, b.1))
                        .chain(ser.points.iter().zip(&band).rev().map(|(p, b)| (p.0, b.0)))
                        .collect();
                    chart
                        .draw_series(std::iter::once(Polygon::new(poly, col.mix(0.2).filled())))
                        .map_err(de)?;
                }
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
        x_label: "iteration".into(),
        groups,
    };
    figure::save(&fig, out)?;
    Ok(fig.groups)
}

/// The RL phase of several runs' logs as mean ± std across runs (sample std, n - 1) against
/// env-steps (`charts/env_steps`; the iteration where a log lacks it). A curve is kept when
/// every run has it, at the iterations every run logged it.
pub fn read_runs(logs: &[std::path::PathBuf]) -> Result<Vec<Group>, PlotError> {
    if logs.len() < 2 {
        return Err(PlotError::Input {
            path: logs
                .first()
                .map(|p| p.display().to_string())
                .unwrap_or_default(),
            reason: "a mean ± std band needs at least two logs".into(),
        });
    }
    // Per run: (prefix, key) -> iteration -> value, and iteration -> env-steps.
    type Run = (
        BTreeMap<(String, String), BTreeMap<u64, f64>>,
        BTreeMap<u64, f64>,
    );
    let mut runs: Vec<Run> = Vec::new();
    for log in logs {
        let mut curves = BTreeMap::new();
        let mut steps = BTreeMap::new();
        for g in read_log(log)?.into_iter().filter(|g| g.phase == "rl") {
            for s in g.series {
                let pts: BTreeMap<u64, f64> =
                    s.points.iter().map(|&(x, y)| (x as u64, y)).collect();
                if s.key == "charts/env_steps" {
                    steps = pts.clone();
                }
                curves.insert((g.prefix.clone(), s.key), pts);
            }
        }
        if curves.is_empty() {
            return Err(PlotError::Input {
                path: log.display().to_string(),
                reason: "no RL-phase lines (\"phase\": \"rl\") to average".into(),
            });
        }
        runs.push((curves, steps));
    }
    let mut groups: Vec<Group> = Vec::new();
    for ((prefix, key), first) in &runs[0].0 {
        if key == "charts/env_steps" {
            continue;
        }
        let mut points = Vec::new();
        let mut std = Vec::new();
        for &it in first.keys() {
            let ys: Option<Vec<f64>> = runs
                .iter()
                .map(|r| r.0.get(&(prefix.clone(), key.clone()))?.get(&it).copied())
                .collect();
            let Some(ys) = ys else { continue };
            let n = ys.len() as f64;
            let m = ys.iter().sum::<f64>() / n;
            let v = ys.iter().map(|y| (y - m).powi(2)).sum::<f64>() / (n - 1.0);
            let x = runs
                .iter()
                .map(|r| r.1.get(&it).copied().unwrap_or(it as f64))
                .sum::<f64>()
                / n;
            points.push((x, m));
            std.push(v.sqrt());
        }
        if points.is_empty() {
            continue;
        }
        let s = Series {
            key: key.clone(),
            points,
            std: Some(std),
        };
        match groups.iter_mut().find(|g| &g.prefix == prefix) {
            Some(g) => g.series.push(s),
            None => groups.push(Group {
                phase: "rl".into(),
                prefix: prefix.clone(),
                series: vec![s],
            }),
        }
    }
    groups.sort_by_key(|g| prefix_rank(&g.prefix));
    if groups.is_empty() {
        return Err(PlotError::Input {
            path: logs[0].display().to_string(),
            reason: "the logs share no RL-phase curve".into(),
        });
    }
    Ok(groups)
}

/// Plots the mean ± std of several runs' logs (Fig. 14) to `out`. Returns the groups drawn.
pub fn plot_runs(logs: &[std::path::PathBuf], out: &Path) -> Result<Vec<Group>, PlotError> {
    figure::Format::of(out)?;
    let groups = read_runs(logs)?;
    let fig = Curves {
        title: format!("mean ± std over {} runs", logs.len()),
        x_label: "env-steps".into(),
        groups,
    };
    figure::save(&fig, out)?;
    Ok(fig.groups)
}

/// One line of a sweep figure: a method (and the values of all axes but the last).
#[derive(Debug, Clone, PartialEq)]
pub struct SweepLine {
    pub label: String,
    /// Index of the line's method (order of first appearance): its colour.
    pub method: usize,
    /// Index of the line's values of the other axes (order of first appearance): its line style
    /// and marker, so e.g. the two layouts of one method share a colour and differ in dash.
    pub group: usize,
    /// (x category index, mean, std) per metric panel, for the points that have runs.
    pub points: Vec<Vec<(usize, f64, f64)>>,
}

/// A sweep's `results.csv` as the paper's Figs. 11-12: one panel per metric, the last axis on
/// x (as categories, so numbers and layout names work alike), a line with ±1 std error bars per
/// method (and per value of any other axis).
#[derive(Debug, Clone)]
pub struct SweepFigure {
    pub title: String,
    pub x_key: String,
    pub x_values: Vec<String>,
    /// Panel titles (metric names), e.g. `acs`, `fairness`.
    pub metrics: Vec<String>,
    pub lines: Vec<SweepLine>,
}

/// The mean and standard deviation of the metric in columns `c`, `c + 1` of row `f`: `None`
/// for empty cells (no complete run), an error for anything else than plottable numbers.
fn cell(f: &[&str], header: &[&str], c: usize) -> Result<Option<(f64, f64)>, String> {
    if f[c].is_empty() && f[c + 1].is_empty() {
        return Ok(None);
    }
    let (Ok(m), Ok(s)) = (f[c].parse::<f64>(), f[c + 1].parse::<f64>()) else {
        // Anything else than a number or an empty cell used to be skipped silently.
        return Err(format!(
            "`{}` / `{}` under {} / {} is not a number",
            f[c],
            f[c + 1],
            header[c],
            header[c + 1]
        ));
    };
    if !(plottable(m) && plottable(s)) {
        return Err(format!(
            "`{}` / `{}` under {} / {} is not a finite number with |v| <= {MAX_ABS:e}",
            f[c],
            f[c + 1],
            header[c],
            header[c + 1]
        ));
    }
    Ok(Some((m, s)))
}

/// Reads a `results.csv` written by `acp-gpu sweep`.
pub fn read_results(csv: &Path) -> Result<SweepFigure, PlotError> {
    let err = |reason: String| PlotError::Input {
        path: csv.display().to_string(),
        reason,
    };
    let text = crate::bounded::read_to_string(csv, crate::bounded::RESULT_BYTES)
        .map_err(|e| err(e.to_string()))?;
    // The `csv` crate, as the sweep writes it: quoted fields (a method or axis value with a
    // comma) read back whole; a row of another width is an error naming its line.
    let mut rd = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .from_reader(text.as_bytes());
    let mut records = rd.records();
    let header_rec = records
        .next()
        .ok_or_else(|| err("empty file".into()))?
        .map_err(|e| err(e.to_string()))?;
    let header: Vec<&str> = header_rec.iter().collect();
    let done_col = header
        .iter()
        .position(|h| *h == "runs_done")
        .filter(|&i| i >= 1 && header.first() == Some(&"method"))
        .ok_or_else(|| {
            err("not a results.csv of `acp-gpu sweep` (no method/runs_done columns)".into())
        })?;
    let axes = &header[1..done_col];
    let metric_cols: Vec<(usize, String)> = header
        .iter()
        .enumerate()
        .filter_map(|(i, h)| h.strip_suffix("_mean").map(|m| (i, m.to_string())))
        .filter(|(_, m)| m == "acs" || m == "fairness")
        .collect();
    if metric_cols.is_empty() {
        return Err(err("no acs_mean / fairness_mean columns".into()));
    }
    let x_key = axes.last().map(|s| s.to_string()).unwrap_or_default();
    let mut x_values: Vec<String> = Vec::new();
    let mut methods: Vec<String> = Vec::new();
    let mut groups: Vec<String> = Vec::new();
    let mut out: Vec<SweepLine> = Vec::new();
    for (n, rec) in records.enumerate() {
        let rec = rec.map_err(|e| err(format!("line {}: {e}", n + 2)))?;
        let f: Vec<&str> = rec.iter().collect();
        if f.len() != header.len() {
            return Err(err(format!(
                "line {}: {} fields, the header has {}",
                n + 2,
                f.len(),
                header.len()
            )));
        }
        let x = if axes.is_empty() {
            "all"
        } else {
            f[done_col - 1]
        };
        let xi = match x_values.iter().position(|v| v == x) {
            Some(i) => i,
            None => {
                x_values.push(x.to_string());
                x_values.len() - 1
            }
        };
        let mut rest = String::new();
        for (k, v) in axes
            .iter()
            .zip(&f[1..done_col])
            .take(axes.len().saturating_sub(1))
        {
            let _ = std::fmt::Write::write_fmt(
                &mut rest,
                format_args!(", {}={v}", k.rsplit('.').next().unwrap_or(k)),
            );
        }
        let label = format!("{}{rest}", f[0]);
        let index = |v: &mut Vec<String>, x: &str| match v.iter().position(|y| y == x) {
            Some(i) => i,
            None => {
                v.push(x.to_string());
                v.len() - 1
            }
        };
        let li = match out.iter().position(|l| l.label == label) {
            Some(i) => i,
            None => {
                out.push(SweepLine {
                    label,
                    method: index(&mut methods, f[0]),
                    group: index(&mut groups, &rest),
                    points: vec![Vec::new(); metric_cols.len()],
                });
                out.len() - 1
            }
        };
        for (p, (c, _)) in metric_cols.iter().enumerate() {
            if let Some((m, sd)) =
                cell(&f, &header, *c).map_err(|r| err(format!("line {}: {r}", n + 2)))?
            {
                out[li].points[p].push((xi, m, sd));
            }
        }
    }
    out.retain(|l| l.points.iter().any(|p| !p.is_empty()));
    if out.is_empty() {
        return Err(err("no complete runs to plot".into()));
    }
    Ok(SweepFigure {
        title: format!("sweep results: {}", csv.display()),
        x_key,
        x_values,
        metrics: metric_cols.into_iter().map(|(_, m)| m).collect(),
        lines: out,
    })
}

/// Width of the legend column of a sweep figure (pixels).
const LEGEND_W: u32 = 350;

/// Draws a sweep line's points: solid for the first group of the other axes, dashed for the
/// others; circles, triangles and squares by group.
fn sweep_marks<DB: DrawingBackend, C: plotters::coord::CoordTranslate<From = (f64, f64)>>(
    area: &DrawingArea<DB, C>,
    pts: &[(f64, f64)],
    col: RGBColor,
    group: usize,
) -> Result<(), String> {
    if group == 0 {
        area.draw(&PathElement::new(pts.to_vec(), col.stroke_width(2)))
            .map_err(de)?;
    } else {
        for e in DashedLineSeries::new(pts.to_vec(), 7, 5, col.stroke_width(2)) {
            area.draw(&e).map_err(de)?;
        }
    }
    for &p in pts {
        match group % 3 {
            0 => area.draw(&Circle::new(p, 4, col.filled())),
            1 => area.draw(&TriangleMarker::new(p, 5, col.filled())),
            _ => area.draw(&Rectangle::new([p, p], col.stroke_width(8))),
        }
        .map_err(de)?;
    }
    Ok(())
}

impl Figure for SweepFigure {
    fn size(&self) -> (u32, u32) {
        // Taller than 460 only when the legend needs it (20 px a line).
        let h = 460.max(80 + 20 * self.lines.len() as u32);
        (560 * self.metrics.len() as u32 + LEGEND_W, h)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let root = root.titled(&self.title, (FONT, 20)).map_err(de)?;
        // The legend gets its own column: inside a panel it hid the lines of a crowded sweep.
        let (w, _) = root.dim_in_pixel();
        let (plots, legend) = root.split_horizontally(w.saturating_sub(LEGEND_W));
        let cells = plots.split_evenly((1, self.metrics.len()));
        let n = self.x_values.len();
        for (p, area) in cells.iter().enumerate() {
            let (y0, y1) = range(
                self.lines
                    .iter()
                    .flat_map(|l| l.points[p].iter().flat_map(|&(_, m, s)| [m - s, m + s])),
            );
            let mut chart = ChartBuilder::on(area)
                .caption(
                    match self.metrics[p].as_str() {
                        "acs" => "ACS (Fig. 11)",
                        "fairness" => "fairness (Fig. 12)",
                        m => m,
                    },
                    (FONT, 16),
                )
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(56)
                .build_cartesian_2d(-0.5f64..(n as f64 - 0.5), y0..y1)
                .map_err(de)?;
            let xv = self.x_values.clone();
            chart
                .configure_mesh()
                .x_desc(self.x_key.as_str())
                .x_labels(n.max(2) * 2 + 1)
                .x_label_formatter(&move |v| {
                    let i = v.round();
                    if (v - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < xv.len() {
                        xv[i as usize].clone()
                    } else {
                        String::new()
                    }
                })
                .y_label_formatter(&|v| tick(*v))
                .label_style((FONT, 12))
                .light_line_style(TRANSPARENT)
                .bold_line_style(RGBColor(232, 232, 232))
                .draw()
                .map_err(de)?;
            for line in &self.lines {
                let col = series_color(line.method);
                let pts: Vec<(f64, f64)> = line.points[p]
                    .iter()
                    .map(|&(x, m, _)| (x as f64, m))
                    .collect();
                sweep_marks(chart.plotting_area(), &pts, col, line.group)?;
                chart
                    .draw_series(
                        line.points[p]
                            .iter()
                            .filter(|t| t.2 > 0.0)
                            .map(|&(x, m, s)| {
                                let x = x as f64;
                                PathElement::new(vec![(x, m - s), (x, m + s)], col.stroke_width(1))
                            }),
                    )
                    .map_err(de)?;
            }
        }
        // Legend: one row per line, its sample drawn as on the panels, in pixel coordinates.
        // (y grows downwards here: the pixel range is not flipped as a chart's would be)
        let (xr, yr) = legend.get_pixel_range();
        let (lw, lh) = ((xr.end - xr.start) as f64, (yr.end - yr.start) as f64);
        let legend = legend.apply_coord_spec(plotters::coord::cartesian::Cartesian2d::<
            plotters::coord::types::RangedCoordf64,
            plotters::coord::types::RangedCoordf64,
        >::new(0f64..lw, 0f64..lh, (xr, yr)));
        for (i, line) in self.lines.iter().enumerate() {
            let y = 52.0 + 20.0 * i as f64;
            let col = series_color(line.method);
            sweep_marks(&legend, &[(8.0, y), (24.0, y), (40.0, y)], col, line.group)?;
            legend
                .draw(&Text::new(
                    line.label.clone(),
                    (50.0, y - 7.0),
                    (FONT, 12).into_font().color(&BLACK),
                ))
                .map_err(de)?;
        }
        Ok(())
    }
}

/// Plots a sweep's `results.csv` (Figs. 11-12) to `out`.
pub fn plot_results(csv: &Path, out: &Path) -> Result<SweepFigure, PlotError> {
    figure::Format::of(out)?;
    let fig = read_results(csv)?;
    figure::save(&fig, out)?;
    Ok(fig)
}

#[cfg(test)]
mod tests {
    use super::tick;

    #[test]
    fn ticks_keep_small_values_readable() {
        assert_eq!(tick(250.0), "250");
        assert_eq!(tick(0.5), "0.5");
        assert_eq!(tick(-0.0001), "-1e-4");
        assert_eq!(tick(0.00025), "2.5e-4");
        assert_eq!(tick(0.001), "1e-3");
        assert_eq!(tick(0.02), "0.02");
        assert_eq!(tick(0.0006000000001), "6e-4");
        assert_eq!(tick(3e-20), "0");
        assert_eq!(tick(-0.0), "0");
    }
}
