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
