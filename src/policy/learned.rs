//! A trained actor as a policy: observations from the batch, the shared actor's mean action
//! (deterministic), for any N and K when the encoder is the attention one (parameter sharing +
//! attention over a variable number of entities: the paper's scalability claim).

use super::Policy;
use crate::env::{EnvBatch, ObsBatch};
use crate::nn::{self, CheckpointError, Net, Workspace};
use std::path::Path;

/// Errors of loading a learned policy.
#[derive(Debug, thiserror::Error)]
pub enum LearnedError {
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("policy `{path}`: {reason}")]
    Shape { path: String, reason: String },
}

/// The deterministic actor of a checkpoint.
pub struct ActorPolicy {
    name: String,
    /// The net as saved (its N, K).
    saved: Net,
    /// The net rebuilt for the env's N and K (same parameters).
    net: Option<Net>,
    params: Vec<f32>,
    ws: Workspace<f32>,
    obs: ObsBatch,
    /// The safety layer the checkpoint records (`safety_margin_slots`), if any.
    safety_margin_slots: Option<f32>,
}

impl ActorPolicy {
    pub fn load(path: &Path) -> Result<Self, LearnedError> {
        let (net, params, meta) = nn::checkpoint::load_actor(path)?;
        let mut p = Self::from_params(path.display().to_string(), net, params);
        p.safety_margin_slots = meta.safety_margin_slots;
        Ok(p)
    }

    pub fn from_params(name: String, net: Net, params: Vec<f32>) -> Self {
        Self {
            name,
            saved: net,
            net: None,
            params,
            ws: Workspace::new(),
            obs: ObsBatch::default(),
            safety_margin_slots: None,
        }
    }

    /// The safety layer's margin the checkpoint was trained with (its metadata), if any.
    pub fn safety_margin_slots(&self) -> Option<f32> {
        self.safety_margin_slots
    }

    /// Checks that the actor can drive envs with `n` UAVs and `k` PoIs, and builds its net.
    pub fn bind(&mut self, n: usize, k: usize) -> Result<(), LearnedError> {
        let mut cfg = self.saved.cfg.clone();
        cfg.n_uavs = n;
        cfg.pois = k;
        let net = Net::new(&cfg, self.saved.kind, &self.saved.prefix).map_err(|e| {
            LearnedError::Shape {
                path: self.name.clone(),
                reason: e.to_string(),
            }
        })?;
        if net.table.len != self.saved.table.len {
            return Err(LearnedError::Shape {
                path: self.name.clone(),
                reason: format!(
                    "the {} actor was trained for N = {}, K = {} and has fixed input sizes; this scenario has \
                     N = {n}, K = {k} (only the transformer encoder runs at any N and K)",
                    cfg.arch.name(),
                    self.saved.cfg.n_uavs,
                    self.saved.cfg.pois
                ),
            });
        }
        self.net = Some(net);
        Ok(())
    }

    /// The net bound to the current scenario.
    pub fn net(&self) -> Option<&Net> {
        self.net.as_ref()
    }

    /// The workspace of the last forward pass (attention maps).
    pub fn workspace(&self) -> &Workspace<f32> {
        &self.ws
    }
}

impl Policy for ActorPolicy {
    fn name(&self) -> &str {
        &self.name
    }

    fn reset(&mut self, env: &EnvBatch) {
        if self
            .net
            .as_ref()
            .is_none_or(|n| n.cfg.n_uavs != env.n() || n.cfg.pois != env.k())
        {
            // Callers bind first and get the error there; a mismatch here is a programming error.
            self.bind(env.n(), env.k())
                .expect("ActorPolicy::bind before use");
        }
        if self.obs.envs != env.envs || self.obs.n != env.n() || self.obs.k != env.k() {
            self.obs = ObsBatch::new(env.envs, env.n(), env.k());
        }
    }

    fn act(&mut self, env: &EnvBatch, actions: &mut [f32]) {
        env.observe(&mut self.obs);
        let net = self.net.as_ref().expect("bound in reset");
        match net.forward(&self.params, (&self.obs).into(), None, &mut self.ws) {
            Ok(out) => actions.copy_from_slice(&out[..actions.len()]),
            Err(e) => panic!("actor forward on a bound net: {e}"),
        }
    }
}
