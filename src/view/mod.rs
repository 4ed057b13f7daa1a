//! `acp-gpu view`: an episode as one self-contained HTML page that plays it slot by slot (the
//! map, per-slot charts, the attention of a learned actor; several runs side by side,
//! synchronised), its GIF export, and the training dashboard that `train` keeps current.
//!
//! Rust derives every number the page shows ([`episode`]: the env's own stages re-run at the
//! recorded positions); the page's JavaScript (`view.js`, `dashboard.js`, embedded with
//! `include_str!`) only draws. No network: data, style and script are inline, the file opens
//! from disk. Tests drive it in headless Chromium through its `#selftest` mode (docs/VIEWER.md).

pub mod dashboard;
pub mod episode;
pub mod gif;
pub mod page;

pub use episode::EpisodeView;

use crate::report::attention::AttentionError;
use crate::report::plot::PlotError;
use crate::report::render::RenderError;
use crate::report::ReportError;

/// Runs drawn side by side in one page at most (each panel is a map and four charts).
pub const MAX_PANELS: usize = 4;

/// Errors of `view`; each names the file or option at fault.
#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    #[error(transparent)]
    Render(#[from] RenderError),
    #[error(transparent)]
    Attention(#[from] AttentionError),
    #[error(transparent)]
    Write(#[from] ReportError),
    #[error(transparent)]
    Plot(#[from] PlotError),
    #[error("`{0}` is neither an eval run (metrics.json + trajectory.jsonl) nor a train run (best.safetensors + config.toml)")]
    NotARun(String),
    #[error("`{0}`: a train run without best.safetensors (the policy to play is missing)")]
    NoPolicy(String),
    #[error("view: at most {MAX_PANELS} runs side by side, got {0}")]
    TooMany(usize),
    #[error("--dashboard `{0}`: not a train run (no log.jsonl)")]
    NoLog(String),
    #[error("--gif `{path}`: {reason}")]
    Gif { path: String, reason: String },
}

/// The episode player for `panels` (one, or several side by side on one slot axis).
pub fn episode_page(panels: &[EpisodeView]) -> String {
    #[derive(serde::Serialize)]
    struct Data<'a> {
        panels: &'a [EpisodeView],
    }
    let names: Vec<String> = panels
        .iter()
        .map(|p| format!("{} seed {}", p.policy, p.seed))
        .collect();
    page::html(
        &format!("acp-gpu view: {}", names.join(" | ")),
        &Data { panels },
        page::VIEW_JS,
    )
}
