//! The `render` job: the trajectory map of Fig. 9 from an eval run directory, or with an actor
//! the attention map of Fig. 10.

use super::ApiError;
use crate::report::attention::{self, AttentionData};
use crate::report::render::{self, MapData};
use std::path::PathBuf;

/// What `acp-gpu render` takes.
pub struct RenderOptions {
    /// Directory written by `eval` (metrics.json + trajectory.jsonl).
    pub run_dir: PathBuf,
    /// Output figure (.svg or .png).
    pub out: PathBuf,
    /// Episode to draw (0-based).
    pub episode: usize,
    /// Slots at which coverage circles (or attention panels) are drawn; empty = the last slot.
    pub slots: Vec<u32>,
    /// Fig. 10: the trained actor (PATH.safetensors) and the UAV (1-based) whose attention is
    /// drawn; `None` draws the trajectory map.
    pub attention: Option<(PathBuf, usize)>,
}

/// What was drawn.
pub enum RenderReport {
    Map(MapData),
    Attention(AttentionData),
}

/// Draws the figure into `o.out`.
pub fn render(o: &RenderOptions) -> Result<RenderReport, ApiError> {
    Ok(match &o.attention {
        Some((policy, uav)) => {
            let opts = attention::AttentionOptions {
                policy: policy.clone(),
                episode: o.episode,
                uav: *uav,
                slots: o.slots.clone(),
            };
            RenderReport::Attention(attention::render_attention(&o.run_dir, &o.out, &opts)?)
        }
        None => {
            let opts = render::RenderOptions {
                episode: o.episode,
                slots: o.slots.clone(),
            };
            RenderReport::Map(render::render(&o.run_dir, &o.out, &opts)?)
        }
    })
}
