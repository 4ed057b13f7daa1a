//! `acp-gpu render`: the trajectory map of the paper's Fig. 9 from an `eval` run directory.
//!
//! Reads `RUN/metrics.json` (resolved config, per-episode seed, ACS, fairness) and
//! `RUN/trajectory.jsonl` (state after every slot). PoIs are coloured by their normalised coverage
//! time `c_k(T)` = the share of slots with at least one active link (`n_tk > 0`), which is exactly
//! the quantity whose mean is the ACS; each UAV's path is drawn in its own colour from its start
//! (triangle) to its end (cross); coverage circles of radius `env.coverage_range_m` are drawn
//! around every UAV at the chosen slots.
//!
//! Start positions and PoI positions are not in the trajectory file: they are recomputed from the
//! resolved config and the episode's seed with the same `EnvBatch::reset` that `eval` ran, so an
//! episode of a random layout gets its own PoIs, not episode 0's.

use super::figure::{self, de, series_color, Figure, FigureError, FONT};
use crate::config::Config;
use crate::env::EnvBatch;
use plotters::coord::types::RangedCoordf32;
use plotters::coord::Shift;
use plotters::prelude::*;
use serde::Deserialize;
use std::path::Path;

/// Errors of `render`; each names the file or option at fault.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("run directory `{0}` does not exist")]
    NoRunDir(String),
    #[error("`{path}`: {reason}")]
    Input { path: String, reason: String },
    #[error("--episode {episode}: the run has {available} episode(s) (0..{available})")]
    Episode { episode: usize, available: usize },
    #[error("--slots {slot}: slots are 1..={slots} (state after slot t)")]
    Slot { slot: u32, slots: u32 },
    #[error(transparent)]
    Figure(#[from] FigureError),
}

/// What to draw.
#[derive(Debug, Clone)]
pub struct RenderOptions {
    /// Episode index within the run (0-based, as in `trajectory.jsonl`).
    pub episode: usize,
    /// Slots at which coverage circles are drawn; empty = the last slot.
    pub slots: Vec<u32>,
}

/// The data of one map, also returned to callers (tests check it against `metrics.json`).
#[derive(Debug, Clone)]
pub struct MapData {
    pub policy: String,
    pub episode: usize,
    pub seed: u64,
    pub acs: f64,
    pub fairness: f64,
    pub side: f32,
    pub coverage_range_m: f32,
    pub pois: Vec<[f32; 2]>,
    /// Normalised coverage time per PoI, in [0, 1].
    pub coverage: Vec<f32>,
    /// `paths[i][t]`: UAV i at the start (t = 0) and after slot t = 1..=T.
    pub paths: Vec<Vec<[f32; 2]>>,
    /// Slots that get coverage circles.
    pub circle_slots: Vec<u32>,
    pub slots: u32,
}

/// One UAV of a `trajectory.jsonl` row (state after the slot).
#[derive(Debug, Clone, Deserialize)]
pub struct TrajUav {
    pub x: f32,
    pub y: f32,
    pub energy_j: f32,
    pub v: f32,
    pub omega: f32,
    pub chi: u32,
}

/// One `trajectory.jsonl` row: the state after slot `t` of an episode.
#[derive(Debug, Clone, Deserialize)]
pub struct TrajRow {
    pub episode: usize,
    pub t: u32,
    pub uavs: Vec<TrajUav>,
    /// `n_tk` of the slot, per PoI.
    pub n: Vec<u32>,
    /// Eq. 8 reward of the slot, per UAV.
    pub rewards: Vec<f32>,
}

/// One episode of an eval run, as read and checked from its files: what the Fig. 9 map and
/// `acp-gpu view` draw from.
#[derive(Debug, Clone)]
pub struct RunEpisode {
    pub config: Config,
    pub policy: String,
    pub episode: usize,
    pub seed: u64,
    /// The episode's entry of `metrics.json` (`acs`, `fairness`, `failed`, ...), as written.
    pub metrics: serde_json::Value,
    pub acs: f64,
    pub fairness: f64,
    /// The safety layer's margin the run flew behind (`metrics.json` `safety`), if any.
    pub safety_margin: Option<f32>,
    /// One env reset as `eval` reset it for this seed: PoIs and start positions.
    pub env: EnvBatch,
    /// Slots 1..=T in order.
    pub rows: Vec<TrajRow>,
}

fn input_err(path: &Path, reason: impl Into<String>) -> RenderError {
    RenderError::Input {
        path: path.display().to_string(),
        reason: reason.into(),
    }
}

/// Reads and checks episode `episode` of the eval run `run_dir` (metrics.json, trajectory.jsonl).
pub fn load_episode(run_dir: &Path, episode: usize) -> Result<RunEpisode, RenderError> {
    if !run_dir.is_dir() {
        return Err(RenderError::NoRunDir(run_dir.display().to_string()));
    }
    let vouched = super::rundir::vouched(run_dir)
        .map_err(|r| input_err(&run_dir.join(super::rundir::MANIFEST), r))?;
    let mpath = run_dir.join("metrics.json");
    let text = crate::bounded::read_to_string(&mpath, crate::bounded::RESULT_BYTES)
        .map_err(|e| input_err(&mpath, e.to_string()))?;
    vouched
        .check_bytes("metrics.json", text.as_bytes())
        .map_err(|r| input_err(&mpath, r))?;
    let m: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| input_err(&mpath, e.to_string()))?;
    let config: Config = serde_json::from_value(m["config"].clone())
        .map_err(|e| input_err(&mpath, format!("field `config`: {e}")))?;
    config
        .validate()
        .map_err(|e| input_err(&mpath, e.to_string()))?;
    let eps = m["episodes"]
        .as_array()
        .ok_or_else(|| input_err(&mpath, "no `episodes` array"))?;
    let ep = eps.get(episode).ok_or(RenderError::Episode {
        episode,
        available: eps.len(),
    })?;
    let seed = ep["seed"]
        .as_u64()
        .ok_or_else(|| input_err(&mpath, "episode without an integer `seed`"))?;
    let num = |k: &str| {
        ep[k]
            .as_f64()
            .ok_or_else(|| input_err(&mpath, format!("episode without a numeric `{k}`")))
    };
    let (acs, fairness) = (num("acs")?, num("fairness")?);
    let policy = m["policy"].as_str().unwrap_or("?").to_string();
    let (n, k, slots) = (
        config.env.num_uavs as usize,
        config.env.num_pois as usize,
        config.env.slots,
    );

    // The same reset as `eval` for this episode's seed: PoIs and start positions.
    let mut env = EnvBatch::new(&config, 1);
    env.reset(&[seed]);

    let tpath = run_dir.join("trajectory.jsonl");
    vouched
        .check_file("trajectory.jsonl")
        .map_err(|r| input_err(&tpath, r))?;
    let side = config.env.cells as f32 * config.env.cell_m;
    let rows = read_rows(&tpath, episode, (n, k, slots), side)?;
    Ok(RunEpisode {
        config,
        policy,
        episode,
        seed,
        metrics: ep.clone(),
        acs,
        fairness,
        safety_margin: super::attention::safety_margin(&m),
        env,
        rows,
    })
}

/// The rows of episode `episode` of trajectory file `tpath`, checked: slots 1..=`slots` in
/// order, each with `n` UAVs and `k` PoIs, within the `side` m area.
fn read_rows(
    tpath: &Path,
    episode: usize,
    (n, k, slots): (usize, usize, u32),
    side: f32,
) -> Result<Vec<TrajRow>, RenderError> {
    let lines = crate::bounded::lines(tpath, crate::bounded::LINES_BYTES).map_err(|e| {
        input_err(
            tpath,
            format!("{e} (the run has no trajectory; was eval run with --no-trajectory?)"),
        )
    })?;
    let mut rows: Vec<TrajRow> = Vec::with_capacity(slots as usize);
    for (lineno, line) in lines.enumerate() {
        let line = line.map_err(|e| input_err(tpath, e.to_string()))?;
        if line.trim().is_empty() {
            continue;
        }
        let row: TrajRow = serde_json::from_str(&line)
            .map_err(|e| input_err(tpath, format!("line {}: {e}", lineno + 1)))?;
        if row.episode < episode {
            continue;
        }
        if row.episode > episode {
            break; // lines are grouped by episode
        }
        check_row(&row, rows.len() as u32 + 1, (n, k), side)
            .map_err(|r| input_err(tpath, format!("line {}: {r}", lineno + 1)))?;
        rows.push(row);
    }
    if rows.len() != slots as usize {
        return Err(input_err(
            tpath,
            format!("episode {episode} has {} of {slots} slots", rows.len()),
        ));
    }
    Ok(rows)
}

/// One trajectory row against slot `next_t`: its sizes, and positions and values that a
/// damaged file would break. The reason, without the line number.
fn check_row(row: &TrajRow, next_t: u32, (n, k): (usize, usize), side: f32) -> Result<(), String> {
    if row.t != next_t || row.uavs.len() != n || row.n.len() != k || row.rewards.len() != n {
        return Err(format!(
            "expected slot {next_t} with {n} UAVs and {k} PoIs, got slot {} with {} and {}",
            row.t,
            row.uavs.len(),
            row.n.len()
        ));
    }
    // Positions stay within the area (the env clamps them at the border); anything else is a
    // damaged file, and non-finite or huge coordinates would stall the drawing.
    let inside = |v: f32| v.is_finite() && (-1.0..=side + 1.0).contains(&v);
    for (i, u) in row.uavs.iter().enumerate() {
        if !(inside(u.x) && inside(u.y)) {
            return Err(format!(
                "UAV {} at ({}, {}) is outside the {side} m area",
                i + 1,
                u.x,
                u.y
            ));
        }
        if !(u.energy_j.is_finite() && u.v.is_finite() && u.omega.is_finite()) {
            return Err(format!("UAV {} has a non-finite value", i + 1));
        }
    }
    Ok(())
}

/// Reads the data of episode `opts.episode` of `run_dir`.
pub fn load_map(run_dir: &Path, opts: &RenderOptions) -> Result<MapData, RenderError> {
    let run = load_episode(run_dir, opts.episode)?;
    let slots = run.config.env.slots;
    let mut circle_slots = if opts.slots.is_empty() {
        vec![slots]
    } else {
        opts.slots.clone()
    };
    for &s in &circle_slots {
        if s == 0 || s > slots {
            return Err(RenderError::Slot { slot: s, slots });
        }
    }
    circle_slots.sort_unstable();
    circle_slots.dedup();
    let (config, env) = (&run.config, &run.env);
    let n = config.env.num_uavs as usize;
    let pois: Vec<[f32; 2]> = env
        .poi_x
        .iter()
        .zip(&env.poi_y)
        .map(|(&x, &y)| [x, y])
        .collect();
    let mut paths: Vec<Vec<[f32; 2]>> = (0..n).map(|i| vec![[env.x[i], env.y[i]]]).collect();
    let mut covered = vec![0u32; config.env.num_pois as usize];
    for row in &run.rows {
        for (p, u) in paths.iter_mut().zip(&row.uavs) {
            p.push([u.x, u.y]);
        }
        for (c, &nk) in covered.iter_mut().zip(&row.n) {
            *c += (nk > 0) as u32;
        }
    }
    let coverage = covered.iter().map(|&c| c as f32 / slots as f32).collect();
    Ok(MapData {
        policy: run.policy,
        episode: opts.episode,
        seed: run.seed,
        acs: run.acs,
        fairness: run.fairness,
        side: config.env.cells as f32 * config.env.cell_m,
        coverage_range_m: config.env.coverage_range_m,
        pois,
        coverage,
        paths,
        circle_slots,
        slots,
    })
}

/// Renders the map of `run_dir` to `out` (.svg or .png). Returns the data drawn.
pub fn render(run_dir: &Path, out: &Path, opts: &RenderOptions) -> Result<MapData, RenderError> {
    // Check the format before the (possibly long) read of the trajectory.
    figure::Format::of(out)?;
    let data = load_map(run_dir, opts)?;
    figure::save(&data, out)?;
    Ok(data)
}

/// Light to dark blue, as the paper's colour bar (uncovered PoIs light, always-covered dark).
pub(crate) fn blues(c: f32) -> RGBColor {
    let lo = (222.0, 235.0, 247.0);
    let hi = (8.0, 48.0, 107.0);
    let c = c.clamp(0.0, 1.0);
    let m = |a: f32, b: f32| (a + (b - a) * c).round() as u8;
    RGBColor(m(lo.0, hi.0), m(lo.1, hi.1), m(lo.2, hi.2))
}

/// The parts of a circle inside the area `[0, side]^2`, as polylines (plotters does not clip
/// series to the plotting area, so a circle near the border would spill over the axes).
pub(crate) fn circle_segments(cx: f32, cy: f32, r: f32, side: f32) -> Vec<Vec<(f32, f32)>> {
    const STEPS: usize = 96;
    let mut segs: Vec<Vec<(f32, f32)>> = vec![Vec::new()];
    for s in 0..=STEPS {
        let a = s as f32 / STEPS as f32 * std::f32::consts::TAU;
        let (x, y) = (cx + r * a.cos(), cy + r * a.sin());
        let inside = (0.0..=side).contains(&x) && (0.0..=side).contains(&y);
        match (inside, segs.last_mut()) {
            (true, Some(last)) => last.push((x, y)),
            (false, Some(last)) if !last.is_empty() => segs.push(Vec::new()),
            _ => {}
        }
    }
    segs.retain(|s| s.len() > 1);
    segs
}

impl Figure for MapData {
    fn size(&self) -> (u32, u32) {
        (960, 820)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let (map_area, bar_area) = root.split_horizontally(840);
        self.draw_map(&map_area)?;
        draw_colour_bar(&bar_area)
    }
}

impl MapData {
    /// The map: PoIs by coverage, each UAV's path, its coverage circles at the chosen slots,
    /// start and end marks, and the legend.
    fn draw_map<DB: DrawingBackend>(
        &self,
        map_area: &DrawingArea<DB, Shift>,
    ) -> Result<(), String> {
        let side = self.side;
        let title = format!(
            "{} · episode {} (seed {}) · ACS {:.3} · fairness {:.3}",
            self.policy, self.episode, self.seed, self.acs, self.fairness
        );
        let mut chart = ChartBuilder::on(map_area)
            .caption(title, (FONT, 22))
            .margin(12)
            .x_label_area_size(42)
            .y_label_area_size(58)
            .build_cartesian_2d(0f32..side, 0f32..side)
            .map_err(de)?;
        chart
            .configure_mesh()
            .x_desc("x (m)")
            .y_desc("y (m)")
            .label_style((FONT, 14))
            .light_line_style(TRANSPARENT)
            .bold_line_style(RGBColor(232, 232, 232))
            .x_label_formatter(&|v| format!("{v:.0}"))
            .y_label_formatter(&|v| format!("{v:.0}"))
            .draw()
            .map_err(de)?;

        // PoIs under everything else.
        chart
            .draw_series(
                self.pois
                    .iter()
                    .zip(&self.coverage)
                    .map(|(p, &c)| Circle::new((p[0], p[1]), 6, blues(c).filled())),
            )
            .map_err(de)?;
        chart
            .draw_series(
                self.pois
                    .iter()
                    .map(|p| Circle::new((p[0], p[1]), 6, BLACK.mix(0.6).stroke_width(1))),
            )
            .map_err(de)?;

        for (i, path) in self.paths.iter().enumerate() {
            let col = series_color(i);
            // One element per segment: plotters polygonises a thick polyline, and its joins
            // break into dots where a path doubles back (a retraced sweep, a period-2
            // oscillation) or repeats a point (a hovering UAV).
            chart
                .draw_series(path.windows(2).filter(|w| w[0] != w[1]).map(|w| {
                    PathElement::new(
                        vec![(w[0][0], w[0][1]), (w[1][0], w[1][1])],
                        col.stroke_width(2),
                    )
                }))
                .map_err(de)?
                .label(format!("UAV {}", i + 1))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], col.stroke_width(3))
                });
        }
        // Circles and marks after all paths, so no later path hides an earlier UAV's marks
        // (uncoordinated baselines often fly the very same path).
        for (i, path) in self.paths.iter().enumerate() {
            let col = series_color(i);
            for &t in &self.circle_slots {
                let c = path[t as usize];
                for seg in circle_segments(c[0], c[1], self.coverage_range_m, side) {
                    chart
                        .draw_series(LineSeries::new(seg, col.stroke_width(1)))
                        .map_err(de)?;
                }
                chart
                    .draw_series(std::iter::once(Circle::new((c[0], c[1]), 4, col.filled())))
                    .map_err(de)?;
            }
        }
        for (i, path) in self.paths.iter().enumerate() {
            let col = series_color(i);
            let (s, e) = (path[0], path[path.len() - 1]);
            chart
                .draw_series([
                    TriangleMarker::new((s[0], s[1]), 9, BLACK.filled()),
                    TriangleMarker::new((s[0], s[1]), 7, col.filled()),
                ])
                .map_err(de)?;
            chart
                .draw_series([
                    Cross::new((e[0], e[1]), 8, BLACK.stroke_width(5)),
                    Cross::new((e[0], e[1]), 7, col.stroke_width(3)),
                ])
                .map_err(de)?;
        }
        self.draw_legend(&mut chart)
    }

    /// The legend: one entry per UAV (its path's series), then the marks' entries (empty
    /// series: a label without data).
    fn draw_legend<'a, DB: DrawingBackend + 'a>(
        &self,
        chart: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf32, RangedCoordf32>>,
    ) -> Result<(), String> {
        chart
            .draw_series(std::iter::empty::<Circle<(f32, f32), i32>>())
            .map_err(de)?
            .label("start")
            .legend(|(x, y)| TriangleMarker::new((x + 9, y), 6, BLACK.filled()));
        chart
            .draw_series(std::iter::empty::<Circle<(f32, f32), i32>>())
            .map_err(de)?
            .label("end")
            .legend(|(x, y)| Cross::new((x + 9, y), 5, BLACK.stroke_width(2)));
        let slots: Vec<String> = self.circle_slots.iter().map(|t| t.to_string()).collect();
        chart
            .draw_series(std::iter::empty::<Circle<(f32, f32), i32>>())
            .map_err(de)?
            .label(format!(
                "coverage r = {:.0} m at t = {}",
                self.coverage_range_m,
                slots.join(", ")
            ))
            .legend(|(x, y)| Circle::new((x + 9, y), 6, BLACK.stroke_width(1)));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.5))
            .label_font((FONT, 14))
            .draw()
            .map_err(de)?;
        Ok(())
    }
}

/// The colour bar of normalised coverage time.
fn draw_colour_bar<DB: DrawingBackend>(bar_area: &DrawingArea<DB, Shift>) -> Result<(), String> {
    let mut bar = ChartBuilder::on(bar_area)
        .margin_top(60)
        .margin_bottom(54)
        .margin_right(8)
        .y_label_area_size(44)
        .caption("coverage", (FONT, 15))
        .build_cartesian_2d(0f32..1f32, 0f32..1f32)
        .map_err(de)?;
    bar.configure_mesh()
        .disable_x_mesh()
        .disable_y_mesh()
        .disable_x_axis()
        .y_labels(6)
        .y_label_formatter(&|v| format!("{v:.1}"))
        .label_style((FONT, 13))
        .draw()
        .map_err(de)?;
    const STEPS: usize = 64;
    bar.draw_series((0..STEPS).map(|s| {
        let (a, b) = (s as f32 / STEPS as f32, (s + 1) as f32 / STEPS as f32);
        Rectangle::new([(0.0, a), (1.0, b)], blues((a + b) / 2.0).filled())
    }))
    .map_err(de)?;
    Ok(())
}
