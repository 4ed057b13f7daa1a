//! The `view` job: an episode as a self-contained HTML player (`RUN/view.html`), several runs
//! side by side, an animated GIF, or the training dashboard (`crate::view`).
//!
//! An eval run is read as it is. A train run has no episode to show, so its `best.safetensors`
//! is played first on `--seed` (default the run's held-out `train.eval_seed`, the first episode
//! of its evaluations) through [`super::eval`], into `RUN/view-play/` (an eval run directory
//! like any other), on the CPU reference path.

use super::ApiError;
use crate::config::Config;
use crate::env::EpisodeMetrics;
use crate::report::attention::AttentionError;
use crate::view::{self, dashboard, gif::GifReport, EpisodeView, ViewError};
use std::path::{Path, PathBuf};

/// What `acp-gpu view` takes.
pub struct ViewOptions {
    /// Eval or train run directories (one page; several side by side, or one dashboard).
    pub runs: Vec<PathBuf>,
    /// The page (or dashboard) to write; default `RUN/view.html` (one run),
    /// `RUN/compare.html` (several, in the first run) or `RUN/dashboard.html`.
    pub out: Option<PathBuf>,
    /// Episode of an eval run (0-based).
    pub episode: usize,
    /// The seed a train run's policy is played on.
    pub seed: Option<u64>,
    /// The learned actor whose attention is shown (default: an eval run's own policy when it
    /// is a `.safetensors` file; a train run's `best.safetensors`).
    pub policy: Option<PathBuf>,
    /// Write an animated GIF here instead of the page.
    pub gif: Option<PathBuf>,
    pub gif_frames: usize,
    /// The learning curves of train runs instead of an episode.
    pub dashboard: bool,
}

/// What was written.
pub enum ViewReport {
    Page {
        out: PathBuf,
        bytes: usize,
        panels: Vec<EpisodeView>,
        /// Train runs played first, with the eval run directory each got.
        played: Vec<PathBuf>,
    },
    Gif {
        out: PathBuf,
        gif: GifReport,
        panel: Box<EpisodeView>,
    },
    Dashboard {
        out: PathBuf,
        curves: usize,
        runs: usize,
    },
}

enum Kind {
    Eval,
    Train,
}

fn kind(run: &Path) -> Result<Kind, ApiError> {
    if !run.is_dir() {
        return Err(
            ViewError::from(crate::report::render::RenderError::NoRunDir(
                run.display().to_string(),
            ))
            .into(),
        );
    }
    if run.join("metrics.json").is_file() {
        return Ok(Kind::Eval);
    }
    if run.join("config.toml").is_file() {
        if !run.join("best.safetensors").is_file() {
            return Err(ViewError::NoPolicy(run.display().to_string()).into());
        }
        return Ok(Kind::Train);
    }
    Err(ViewError::NotARun(run.display().to_string()).into())
}

fn train_config(run: &Path) -> Result<Config, ApiError> {
    super::load_config(Some(&run.join("config.toml")), &[])
}

/// Plays a train run's best policy for one episode into `RUN/view-play/`.
fn play(run: &Path, seed: Option<u64>) -> Result<PathBuf, ApiError> {
    let cfg = train_config(run)?;
    let seed = seed.unwrap_or(cfg.train.eval_seed);
    let out = run.join("view-play");
    let o = super::EvalOptions {
        cfg,
        policy: run.join("best.safetensors").display().to_string(),
        episodes: 1,
        seed,
        out: out.clone(),
        trajectory: true,
        // As the checkpoint says, as `eval` does by default.
        safety: None,
    };
    super::eval(&o, None, "cpu")?;
    Ok(out)
}

/// One panel: the episode, with the attention of `policy` (explicit: its errors count) or of
/// the run's own learned actor (implicit: an actor without attention just has none).
fn panel(run: &Path, episode: usize, policy: Option<&Path>) -> Result<EpisodeView, ApiError> {
    if let Some(p) = policy {
        return Ok(view::episode::build(run, episode, Some(p)).map_err(ViewError::from)?);
    }
    let own = crate::report::render::load_episode(run, episode)
        .map_err(ViewError::from)?
        .policy;
    let own = Path::new(&own);
    let learned = own.extension().is_some_and(|e| e == "safetensors") && own.is_file();
    match view::episode::build(run, episode, learned.then_some(own)) {
        Err(AttentionError::NoAttention(_)) => {
            Ok(view::episode::build(run, episode, None).map_err(ViewError::from)?)
        }
        r => Ok(r.map_err(ViewError::from)?),
    }
}

/// The baselines of the closing table, on the first run's evaluation seeds.
fn closing_baselines(run: &Path) -> Result<Vec<(String, Vec<EpisodeMetrics>)>, ApiError> {
    let cfg = train_config(run)?;
    Ok(crate::train::closing_baselines(
        &cfg,
        &run.join("best.safetensors"),
    )?)
}

/// Writes the page, GIF or dashboard.
pub fn view(o: &ViewOptions) -> Result<ViewReport, ApiError> {
    let first = o.runs.first().ok_or(ViewError::TooMany(0))?;
    if o.dashboard {
        for r in &o.runs {
            if !r.join("log.jsonl").is_file() {
                return Err(ViewError::NoLog(r.display().to_string()).into());
            }
        }
        let d = dashboard::from_runs(&o.runs, dashboard::baselines(&closing_baselines(first)?))
            .map_err(ApiError::from)?;
        let out = o
            .out
            .clone()
            .unwrap_or_else(|| first.join("dashboard.html"));
        dashboard::write(&d, &out)?;
        return Ok(ViewReport::Dashboard {
            out,
            curves: d.curves.len(),
            runs: o.runs.len(),
        });
    }
    if o.runs.len() > view::MAX_PANELS || (o.gif.is_some() && o.runs.len() > 1) {
        return Err(ViewError::TooMany(o.runs.len()).into());
    }
    let mut panels = Vec::new();
    let mut played = Vec::new();
    for run in &o.runs {
        let ep = match kind(run)? {
            Kind::Eval => panel(run, o.episode, o.policy.as_deref())?,
            Kind::Train => {
                let dir = play(run, o.seed)?;
                played.push(dir.clone());
                // The played run's policy is `best.safetensors`: its attention by default.
                panel(&dir, 0, o.policy.as_deref())?
            }
        };
        panels.push(ep);
    }
    if let Some(g) = &o.gif {
        let gif = view::gif::write_gif(&panels[0], g, o.gif_frames)?;
        return Ok(ViewReport::Gif {
            out: g.clone(),
            gif,
            panel: Box::new(panels.swap_remove(0)),
        });
    }
    let out = o.out.clone().unwrap_or_else(|| {
        first.join(if o.runs.len() == 1 {
            "view.html"
        } else {
            "compare.html"
        })
    });
    let html = view::episode_page(&panels);
    crate::report::write_atomic(&out, html.as_bytes()).map_err(ViewError::from)?;
    Ok(ViewReport::Page {
        out,
        bytes: html.len(),
        panels,
        played,
    })
}
