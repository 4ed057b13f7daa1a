//! [`SlotState`]: the per-env state of a batch at one slot as borrowed plain arrays, what the
//! replay stores of a slot. Both env batches give it: [`EnvBatch`] directly, the device batch
//! from a rollout's read-back record (`crate::train::gpu_rollout::RolloutRecord::state`), so the
//! device code needs nothing of the trainer.

use super::EnvBatch;

/// The per-env state a replay slot is built from, as plain arrays (`[E, N]` and `[E, K]`, the
/// layout of [`EnvBatch`]), at slot clock `t`.
#[derive(Debug, Clone, Copy)]
pub struct SlotState<'a> {
    pub t: u32,
    pub x: &'a [f32],
    pub y: &'a [f32],
    pub energy: &'a [f32],
    pub chi: &'a [u32],
    pub n_tk: &'a [u32],
    pub cov_count: &'a [u32],
}

impl<'a> SlotState<'a> {
    /// The current state of `env`.
    pub fn of(env: &'a EnvBatch) -> Self {
        Self {
            t: env.t,
            x: &env.x,
            y: &env.y,
            energy: &env.energy,
            chi: &env.chi,
            n_tk: &env.n_tk,
            cov_count: &env.cov_count,
        }
    }

    pub(crate) fn fits(&self, envs: usize, n: usize, k: usize) -> bool {
        let (en, ek) = (envs * n, envs * k);
        self.x.len() >= en
            && self.y.len() >= en
            && self.energy.len() >= en
            && self.chi.len() >= en
            && self.n_tk.len() >= ek
            && self.cov_count.len() >= ek
    }
}

/// The states of a batch of *sampled* slots (the learner's replay minibatch), owned and in the
/// plane layout of the device env (docs/GPU.md, "State on the device"): env `e` of the batch is
/// one sampled slot, at its own slot index `t[e]` of its own episode (PoI layout `poi_x`,
/// `poi_y`). Exactly what `env::observe_env` reads, so the device observes it with its own
/// shader (`gpu::GpuEnv::upload_slots`); built by `train::replay::Replay::slot_batch`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SlotBatch {
    pub envs: usize,
    pub n: usize,
    pub k: usize,
    /// `[E]` slot index of each env.
    pub t: Vec<u32>,
    /// `[E, N]` each.
    pub x: Vec<f32>,
    pub y: Vec<f32>,
    pub energy: Vec<f32>,
    pub chi: Vec<u32>,
    /// `[E, K]` each.
    pub poi_x: Vec<f32>,
    pub poi_y: Vec<f32>,
    pub n_tk: Vec<u32>,
    pub cov_count: Vec<u32>,
}

impl SlotBatch {
    /// Zeroed arrays for `envs` envs of `n` UAVs and `k` PoIs (kept if the shape is the same).
    pub fn ensure(&mut self, envs: usize, n: usize, k: usize) {
        if (self.envs, self.n, self.k) == (envs, n, k) && self.t.len() == envs {
            return;
        }
        let (en, ek) = (envs * n, envs * k);
        *self = Self {
            envs,
            n,
            k,
            t: vec![0; envs],
            x: vec![0.0; en],
            y: vec![0.0; en],
            energy: vec![0.0; en],
            chi: vec![0; en],
            poi_x: vec![0.0; ek],
            poi_y: vec![0.0; ek],
            n_tk: vec![0; ek],
            cov_count: vec![0; ek],
        };
    }

    /// Whether every array has the length its shape gives.
    pub fn is_consistent(&self) -> bool {
        let (en, ek) = (self.envs * self.n, self.envs * self.k);
        self.t.len() == self.envs
            && [
                self.x.len(),
                self.y.len(),
                self.energy.len(),
                self.chi.len(),
            ] == [en; 4]
            && [
                self.poi_x.len(),
                self.poi_y.len(),
                self.n_tk.len(),
                self.cov_count.len(),
            ] == [ek; 4]
    }
}
