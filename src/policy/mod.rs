//! Baseline policies (DESIGN.md section 2): `random`, `acs-first`, `f-first`, `astar`.
//!
//! A policy reads the batch state (it is centralised code standing in for what each UAV would
//! compute from its own view) and writes actions `[E, N, 2]` in network space `[-1, 1]`, so the
//! same `EnvBatch::step` serves baselines and learned actors.

pub mod acs_first;
pub mod astar;
pub mod f_first;
pub mod learned;
pub mod random;
pub mod safety;

use crate::env::EnvBatch;

/// Errors of policy construction.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error(
        "unknown policy `{0}` (expected random, acs-first, f-first, astar or a .safetensors file)"
    )]
    Unknown(String),
}

/// A batched policy.
pub trait Policy: Send {
    /// Display name (as on the command line).
    fn name(&self) -> &str;
    /// Called after every `EnvBatch::reset`, before the first `act`.
    fn reset(&mut self, env: &EnvBatch);
    /// Writes the actions of the current slot for every env and UAV into `actions` (`[E, N, 2]`).
    fn act(&mut self, env: &EnvBatch, actions: &mut [f32]);
    /// UAV actions a safety layer changed so far ([`safety::Shielded`]); `None` without one.
    fn interventions(&self) -> Option<u64> {
        None
    }
}

/// The baseline of that name.
pub fn baseline(name: &str) -> Result<Box<dyn Policy>, PolicyError> {
    Ok(match name {
        "random" => Box::new(random::RandomPolicy::default()),
        "acs-first" => Box::new(acs_first::AcsFirst),
        "f-first" => Box::new(f_first::FFirst::default()),
        "astar" => Box::new(astar::AStar::default()),
        other => return Err(PolicyError::Unknown(other.to_string())),
    })
}

/// A baseline by name, or a trained actor from a `.safetensors` checkpoint, bound to the
/// scenario's N and K, behind the safety layer its checkpoint records (if any).
pub fn by_name(
    name: &str,
    n: usize,
    k: usize,
) -> Result<Box<dyn Policy>, Box<dyn std::error::Error + Send + Sync>> {
    Ok(by_name_safe(name, n, k, None)?.0)
}

/// An error of any policy source (a baseline's name, a checkpoint file).
pub type BoxError = Box<dyn std::error::Error + Send + Sync>;

/// As [`by_name`], behind the connectivity safety layer when `safety` asks for it: `Some(true)`
/// on (at the checkpoint's margin, else one slot's move), `Some(false)` off, `None` what the
/// policy carries (a trained actor's checkpoint metadata; a baseline has none). Returns the
/// policy and the margin applied, in slots' moves.
pub fn by_name_safe(
    name: &str,
    n: usize,
    k: usize,
    safety: Option<bool>,
) -> Result<(Box<dyn Policy>, Option<f32>), BoxError> {
    let (pol, carried): (Box<dyn Policy>, Option<f32>) = if name.ends_with(".safetensors") {
        let mut p = learned::ActorPolicy::load(std::path::Path::new(name))?;
        p.bind(n, k)?;
        let m = p.safety_margin_slots();
        (Box::new(p), m)
    } else {
        (baseline(name)?, None)
    };
    let margin = match safety {
        None => carried,
        Some(false) => None,
        Some(true) => Some(carried.unwrap_or(safety::SafetyLayer::default().margin_slots)),
    };
    Ok(match margin {
        Some(m) => {
            let layer = safety::SafetyLayer { margin_slots: m };
            (Box::new(safety::Shielded::new(pol, layer)), Some(m))
        }
        None => (pol, None),
    })
}

/// Names of the baselines, in the paper's order.
pub const BASELINES: [&str; 4] = ["acs-first", "f-first", "astar", "random"];

/// Speed and heading that fly from `(x, y)` towards `(tx, ty)` at `cruise`, slowing down so the
/// slot's flight does not overshoot the target.
pub fn fly_towards(x: f32, y: f32, tx: f32, ty: f32, cruise: f32, dt_fly: f32) -> (f32, f32) {
    let dx = tx - x;
    let dy = ty - y;
    let dist = (dx * dx + dy * dy).sqrt();
    if dist <= 1e-3 {
        return (0.0, 0.0);
    }
    (cruise.min(dist / dt_fly), dy.atan2(dx))
}
