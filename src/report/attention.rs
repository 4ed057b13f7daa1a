//! `acp-gpu render RUN --attention --policy ACTOR`: the attention map of the paper's Fig. 10.
//!
//! The attention weights are not in an `eval` run directory (they would be `heads x (M + K)`
//! floats per agent and slot), so the episode is re-played: the run's resolved config and the
//! episode's seed from `metrics.json`, the actor from `--policy`, through the very
//! `eval::run_episodes` that wrote the run. The actor is deterministic and each agent's forward
//! pass is independent of the others in the batch, so the re-play is the run's episode; it is
//! checked slot by slot against `trajectory.jsonl`, which catches a policy that is not the run's.
//!
//! The weights at slot `t` are those of the forward pass that chose the action of slot `t`,
//! i.e. on the observation of the state after slot `t - 1`; the UAVs are drawn where they were
//! then. Drawn: the mean over heads (the legend says so) of one UAV's weights over the PoIs, as
//! PoI colour and size; that UAV with its coverage circle (`r_cov`) and its observation radius
//! (`r_comm`: PoIs and UAVs outside it are masked, weight exactly 0); the other UAVs labelled
//! with that UAV's weight on them.

use super::figure::{self, de, series_color, Figure, FigureError, FONT};
use super::render::{self, MapData, RenderError, RenderOptions};
use crate::config::Config;
use crate::env::EnvBatch;
use crate::policy::learned::{ActorPolicy, LearnedError};
use crate::policy::Policy;
use plotters::coord::Shift;
use plotters::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Errors of the attention map.
#[derive(Debug, thiserror::Error)]
pub enum AttentionError {
    #[error(transparent)]
    Render(#[from] RenderError),
    #[error(transparent)]
    Policy(#[from] LearnedError),
    #[error("--uav {uav}: the run has {n} UAVs (1..={n})")]
    Uav { uav: usize, n: usize },
    #[error(
        "--policy `{0}`: the actor has no attention encoder (an `mlp` actor has no attention map)"
    )]
    NoAttention(String),
    #[error("--policy `{policy}` does not re-play the run: at slot {t}, UAV {uav} is at ({x:.2}, {y:.2}) m, the run's trajectory has ({tx:.2}, {ty:.2}) m (is this the policy the run was evaluated with?)")]
    Mismatch {
        policy: String,
        t: u32,
        uav: usize,
        x: f32,
        y: f32,
        tx: f32,
        ty: f32,
    },
    #[error(transparent)]
    Figure(#[from] FigureError),
}

/// What to draw.
#[derive(Debug, Clone)]
pub struct AttentionOptions {
    /// The trained actor (`.safetensors`).
    pub policy: PathBuf,
    /// Episode index within the run (0-based).
    pub episode: usize,
    /// The UAV whose attention is drawn, 1-based as in the maps' legends.
    pub uav: usize,
    /// Slots (1..=T) to draw, one panel each; empty = the last slot.
    pub slots: Vec<u32>,
}

/// One UAV's attention at one slot.
#[derive(Debug, Clone, Serialize)]
pub struct SlotAttention {
    /// Slot 1..=T; the weights of the decision of this slot.
    pub t: u32,
    /// Every UAV's position at the decision (the state after slot `t - 1`).
    pub positions: Vec<[f32; 2]>,
    pub heads: usize,
    /// `[heads, K]`, as `Net::attention_map` returns it.
    pub poi_heads: Vec<f32>,
    /// `[heads, M]`, slot `s` = the `s`-th other UAV in index order.
    pub uav_heads: Vec<f32>,
    /// Mean over heads, per PoI.
    pub poi_mean: Vec<f32>,
    /// Mean over heads, per UAV index (`None` for the UAV itself).
    pub uav_mean: Vec<Option<f32>>,
}

/// The data of an attention figure (also what tests check against the actor).
#[derive(Debug, Clone)]
pub struct AttentionData {
    pub map: MapData,
    pub policy: String,
    /// 0-based index of the drawn UAV.
    pub uav: usize,
    pub comm_range_m: f32,
    pub slots: Vec<SlotAttention>,
}

/// Mean over heads of `[heads, len]` weights.
fn head_mean(w: &[f32], heads: usize) -> Vec<f32> {
    let len = w.len() / heads.max(1);
    (0..len)
        .map(|j| (0..heads).map(|h| w[h * len + j]).sum::<f32>() / heads as f32)
        .collect()
}

/// The actor, recording some agents' attention after the forward pass of the chosen slots.
struct Recorder {
    inner: ActorPolicy,
    /// The safety layer the run flew behind (metrics.json `safety`), applied after the actor.
    safety: Option<crate::policy::safety::SafetyLayer>,
    agents: Vec<usize>,
    n: usize,
    want: Vec<u32>,
    t: u32,
    /// `got[a]`: the slots of `agents[a]`.
    got: Vec<Vec<SlotAttention>>,
}

impl Policy for Recorder {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn reset(&mut self, env: &EnvBatch) {
        self.inner.reset(env);
        self.t = 0;
    }

    fn act(&mut self, env: &EnvBatch, actions: &mut [f32]) {
        self.t += 1;
        self.inner.act(env, actions);
        if let Some(layer) = &self.safety {
            layer.apply(env, actions);
        }
        if !self.want.contains(&self.t) {
            return;
        }
        for (a, &agent) in self.agents.iter().enumerate() {
            let map = self
                .inner
                .net()
                .and_then(|net| net.attention_map(self.inner.workspace(), agent));
            // Checked before the re-play (`NoAttention`): a bound transformer actor always has one.
            let Some(m) = map else { return };
            let uav_m = head_mean(&m.uav, m.heads);
            let uav_mean = (0..self.n)
                .map(|j| match j.cmp(&agent) {
                    std::cmp::Ordering::Less => uav_m.get(j).copied(),
                    std::cmp::Ordering::Equal => None,
                    std::cmp::Ordering::Greater => uav_m.get(j - 1).copied(),
                })
                .collect();
            self.got[a].push(SlotAttention {
                t: self.t,
                positions: (0..self.n).map(|i| [env.x[i], env.y[i]]).collect(),
                heads: m.heads,
                poi_mean: head_mean(&m.poi, m.heads),
                uav_mean,
                poi_heads: m.poi,
                uav_heads: m.uav,
            });
        }
    }
}

/// Re-plays episode `opts.episode` of `run_dir` with the actor and returns the chosen UAV's
/// attention at the chosen slots.
pub fn load_attention(
    run_dir: &Path,
    opts: &AttentionOptions,
) -> Result<AttentionData, AttentionError> {
    let map = render::load_map(
        run_dir,
        &RenderOptions {
            episode: opts.episode,
            slots: opts.slots.clone(),
        },
    )?;
    let mpath = run_dir.join("metrics.json");
    let bad = |reason: String| {
        AttentionError::Render(RenderError::Input {
            path: mpath.display().to_string(),
            reason,
        })
    };
    let text = crate::bounded::read_to_string(&mpath, crate::bounded::RESULT_BYTES)
        .map_err(|e| bad(e.to_string()))?;
    // The same file `load_map` checked, unless it was replaced since.
    super::rundir::vouched(run_dir)
        .and_then(|v| v.check_bytes("metrics.json", text.as_bytes()))
        .map_err(bad)?;
    let m: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    let config: Config = serde_json::from_value(m["config"].clone())
        .map_err(|e| bad(format!("field `config`: {e}")))?;
    let n = config.env.num_uavs as usize;
    if opts.uav == 0 || opts.uav > n {
        return Err(AttentionError::Uav { uav: opts.uav, n });
    }
    let want = map.circle_slots.clone();
    let mut got = replay(
        &config,
        map.seed,
        &map.paths,
        (&opts.policy, safety_margin(&m)),
        &[opts.uav - 1],
        &want,
    )?;
    Ok(AttentionData {
        map,
        policy: opts.policy.display().to_string(),
        uav: opts.uav - 1,
        comm_range_m: config.env.comm_range_m,
        slots: got.swap_remove(0),
    })
}

/// The safety layer's margin a run's `metrics.json` records (absent: none was applied).
pub fn safety_margin(metrics: &serde_json::Value) -> Option<f32> {
    metrics["safety"]["margin_slots"].as_f64().map(|m| m as f32)
}

/// Re-plays the episode of `seed` under `config` with the actor of `policy` (behind the safety
/// layer of the given margin, as the run flew) and returns the attention of each UAV of
/// `agents` (0-based) at the slots `want`: `[agent][slot]`. The re-play is checked slot by slot
/// against `paths` (`paths[i][t]`, UAV i at the start and after slot t, as recorded by the
/// run), which catches a policy that is not the run's.
pub fn replay(
    config: &Config,
    seed: u64,
    paths: &[Vec<[f32; 2]>],
    (policy, safety): (&Path, Option<f32>),
    agents: &[usize],
    want: &[u32],
) -> Result<Vec<Vec<SlotAttention>>, AttentionError> {
    let (n, k) = (config.env.num_uavs as usize, config.env.num_pois as usize);
    let pname = policy.display().to_string();
    let bad = |reason: String| {
        AttentionError::Render(RenderError::Input {
            path: pname.clone(),
            reason,
        })
    };
    let mut actor = ActorPolicy::load(policy)?;
    actor.bind(n, k)?;
    if actor
        .net()
        .is_none_or(|net| net.cfg.arch != crate::nn::Arch::Transformer)
    {
        return Err(AttentionError::NoAttention(pname));
    }
    let mut rec = Recorder {
        inner: actor,
        safety: safety.map(|margin_slots| crate::policy::safety::SafetyLayer { margin_slots }),
        agents: agents.to_vec(),
        n,
        want: want.to_vec(),
        t: 0,
        got: vec![Vec::new(); agents.len()],
    };
    let mut lines: Vec<u8> = Vec::new();
    let mut sink = |b: &[u8]| lines.extend_from_slice(b);
    crate::eval::run_episodes(config, &mut rec, 1, seed, Some(&mut sink));

    // The re-played positions against the run's. The CPU path re-plays bit for bit; the
    // tolerance leaves room for a run evaluated on a GPU, whose f32 maths may differ in the last
    // bits, while a different policy is off by metres.
    const TOL_M: f32 = 0.5;
    let slots = config.env.slots;
    let text = std::str::from_utf8(&lines).map_err(|e| bad(format!("re-play: {e}")))?;
    let rows = text.lines().count();
    if rows != slots as usize {
        return Err(bad(format!(
            "re-play wrote {rows} slots, the config has {slots}"
        )));
    }
    for (row, line) in text.lines().enumerate() {
        let v: serde_json::Value =
            serde_json::from_str(line).map_err(|e| bad(format!("re-play: {e}")))?;
        let t = row as u32 + 1;
        for i in 0..n {
            let x = v["uavs"][i]["x"].as_f64().unwrap_or(f64::NAN) as f32;
            let y = v["uavs"][i]["y"].as_f64().unwrap_or(f64::NAN) as f32;
            let [tx, ty] = paths[i][t as usize];
            if !((x - tx).abs() <= TOL_M && (y - ty).abs() <= TOL_M) {
                return Err(AttentionError::Mismatch {
                    policy: pname,
                    t,
                    uav: i + 1,
                    x,
                    y,
                    tx,
                    ty,
                });
            }
        }
    }
    Ok(rec.got)
}

/// Renders the attention map of `run_dir` to `out` (.svg or .png). Returns the data drawn.
pub fn render_attention(
    run_dir: &Path,
    out: &Path,
    opts: &AttentionOptions,
) -> Result<AttentionData, AttentionError> {
    figure::Format::of(out)?;
    let data = load_attention(run_dir, opts)?;
    figure::save(&data, out)?;
    Ok(data)
}

/// Draws a legend mark at a pixel position of the legend strip.
type DrawMark<'a> = dyn Fn(i32, i32) -> Result<(), String> + 'a;

/// Light yellow to dark red: attention weight relative to the panel's largest.
fn heat(c: f32) -> RGBColor {
    let stops = [
        (255.0, 245.0, 200.0),
        (253.0, 141.0, 60.0),
        (165.0, 0.0, 38.0),
    ];
    let c = c.clamp(0.0, 1.0) * 2.0;
    let (a, b, f) = if c < 1.0 {
        (stops[0], stops[1], c)
    } else {
        (stops[1], stops[2], c - 1.0)
    };
    let m = |x: f32, y: f32| (x + (y - x) * f).round() as u8;
    RGBColor(m(a.0, b.0), m(a.1, b.1), m(a.2, b.2))
}

impl AttentionData {
    /// Legend entries per row of the strip under the panels (one per 640 px panel, at most 2).
    fn legend_columns(&self) -> usize {
        self.slots.len().clamp(1, 2)
    }
}

impl Figure for AttentionData {
    fn size(&self) -> (u32, u32) {
        let cols = self.legend_columns() as u32;
        (
            640 * self.slots.len().max(1) as u32,
            700 + 12 + 24 * 4u32.div_ceil(cols),
        )
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        // The policy's file and its directory: the whole path rarely fits a one-panel title.
        let p = Path::new(&self.policy);
        let short = match (p.parent().and_then(|d| d.file_name()), p.file_name()) {
            (Some(d), Some(f)) => format!("{}/{}", d.to_string_lossy(), f.to_string_lossy()),
            _ => self.policy.clone(),
        };
        let title = format!(
            "attention of UAV {} (mean over heads) · {} · episode {} (seed {})",
            self.uav + 1,
            short,
            self.map.episode,
            self.map.seed
        );
        let root = root.titled(&title, (FONT, 20)).map_err(de)?;
        // The legend goes in a strip under the panels, once: inside a panel it would hide PoIs.
        let (_, h) = root.dim_in_pixel();
        let cols = self.legend_columns() as i32;
        let rows = 4i32.div_euclid(cols) + (4 % cols != 0) as i32;
        let (maps, strip) = root.split_vertically(h.saturating_sub((12 + 24 * rows) as u32));
        self.draw_legend(&strip)?;
        let panels = maps.split_evenly((1, self.slots.len().max(1)));
        for (panel, s) in panels.iter().zip(&self.slots) {
            self.draw_panel(panel, s)?;
        }
        Ok(())
    }
}

impl AttentionData {
    /// The legend strip under the panels: the four marks and what they mean.
    fn draw_legend<DB: DrawingBackend>(
        &self,
        strip: &DrawingArea<DB, Shift>,
    ) -> Result<(), String> {
        let cols = self.legend_columns() as i32;
        let col = series_color(self.uav);
        let grey = BLACK.mix(0.35);
        let entries: [(&DrawMark, String); 4] = [
            (
                &|x, y| {
                    strip
                        .draw(&Circle::new((x, y), 6, col.filled()))
                        .map_err(de)
                },
                format!(
                    "UAV {} and its coverage circle (r = {:.0} m)",
                    self.uav + 1,
                    self.map.coverage_range_m
                ),
            ),
            (
                &|x, y| {
                    strip
                        .draw(&Circle::new((x, y), 7, grey.stroke_width(1)))
                        .map_err(de)
                },
                format!(
                    "r_comm = {:.0} m: PoIs, UAVs outside get weight 0 (hollow marks)",
                    self.comm_range_m
                ),
            ),
            (
                &|x, y| {
                    strip
                        .draw(&Circle::new((x, y), 7, heat(1.0).filled()))
                        .map_err(de)
                },
                "PoI colour, size: weight (mean over heads), light = smallest in view".to_string(),
            ),
            (
                &|x, y| {
                    strip
                        .draw(&TriangleMarker::new((x, y), 6, BLACK.filled()))
                        .map_err(de)
                },
                format!(
                    "other UAVs: UAV {}'s weight on them (mean over heads)",
                    self.uav + 1
                ),
            ),
        ];
        for (i, (mark, label)) in entries.iter().enumerate() {
            let (x, y) = (24 + (i as i32 % cols) * 640, 14 + (i as i32 / cols) * 24);
            mark(x, y)?;
            strip
                .draw(&Text::new(label.clone(), (x + 16, y - 7), (FONT, 14)))
                .map_err(de)?;
        }
        Ok(())
    }

    /// One slot's panel: the map, the UAV's ranges, the PoIs by weight and the other UAVs.
    fn draw_panel<DB: DrawingBackend>(
        &self,
        panel: &DrawingArea<DB, Shift>,
        s: &SlotAttention,
    ) -> Result<(), String> {
        let side = self.map.side;
        let col = series_color(self.uav);
        // Colour and size span the weights in view, smallest (light, small) to largest (dark,
        // large): an attention map is read for where the weight concentrates, and near-uniform
        // weights (as of a barely trained actor) would otherwise all look the same.
        let live = || s.poi_mean.iter().copied().filter(|&w| w > 0.0);
        let vmax = live().fold(0f32, f32::max);
        let vmin = live().fold(vmax, f32::min);
        let caption = if vmax > 0.0 {
            format!("t = {} · PoI weights {vmin:.3} .. {vmax:.3}", s.t)
        } else {
            format!("t = {} · no PoI in view", s.t)
        };
        let pad = side * 0.03;
        let mut chart = ChartBuilder::on(panel)
            .caption(caption, (FONT, 16))
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(50)
            .build_cartesian_2d(-pad..side + pad, -pad..side + pad)
            .map_err(de)?;
        chart
            .configure_mesh()
            .x_desc("x (m)")
            .y_desc("y (m)")
            .label_style((FONT, 12))
            .light_line_style(TRANSPARENT)
            .bold_line_style(RGBColor(236, 236, 236))
            .x_label_formatter(&|v| format!("{v:.0}"))
            .y_label_formatter(&|v| format!("{v:.0}"))
            .draw()
            .map_err(de)?;
        let me = s.positions[self.uav];
        for seg in render::circle_segments(me[0], me[1], self.comm_range_m, side) {
            chart
                .draw_series(LineSeries::new(seg, BLACK.mix(0.35).stroke_width(1)))
                .map_err(de)?;
        }
        for seg in render::circle_segments(me[0], me[1], self.map.coverage_range_m, side) {
            chart
                .draw_series(LineSeries::new(seg, col.stroke_width(2)))
                .map_err(de)?;
        }
        // Masked PoIs (weight exactly 0: outside r_comm) as small hollow marks; the others
        // coloured and sized by their weight relative to the panel's largest.
        let rel = |w: f32| {
            if vmax > vmin {
                (w - vmin) / (vmax - vmin)
            } else {
                1.0
            }
        };
        chart
            .draw_series(
                self.map
                    .pois
                    .iter()
                    .zip(&s.poi_mean)
                    .filter(|(_, w)| **w == 0.0)
                    .map(|(p, _)| Circle::new((p[0], p[1]), 3, BLACK.mix(0.35).stroke_width(1))),
            )
            .map_err(de)?;
        chart
            .draw_series(
                self.map
                    .pois
                    .iter()
                    .zip(&s.poi_mean)
                    .filter(|(_, w)| **w > 0.0)
                    .map(|(p, &w)| {
                        let r = 3.0 + 9.0 * rel(w);
                        Circle::new((p[0], p[1]), r.round() as i32, heat(rel(w)).filled())
                    }),
            )
            .map_err(de)?;
        for (j, (p, w)) in s.positions.iter().zip(&s.uav_mean).enumerate() {
            let Some(w) = w else { continue };
            let c = series_color(j);
            chart
                .draw_series([
                    TriangleMarker::new((p[0], p[1]), 8, BLACK.filled()),
                    TriangleMarker::new((p[0], p[1]), 6, c.filled()),
                ])
                .map_err(de)?;
            let label = if *w > 0.0 {
                format!("UAV {} · {:.2}", j + 1, w)
            } else {
                format!("UAV {} · 0 (out of range)", j + 1)
            };
            chart
                .draw_series(std::iter::once(Text::new(
                    label,
                    (p[0] + side * 0.015, p[1] + side * 0.015),
                    (FONT, 12),
                )))
                .map_err(de)?;
        }
        chart
            .draw_series([
                Circle::new((me[0], me[1]), 8, BLACK.filled()),
                Circle::new((me[0], me[1]), 6, col.filled()),
            ])
            .map_err(de)?;
        Ok(())
    }
}
