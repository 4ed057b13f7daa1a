//! `random`: uniform actions in `[-1, 1]^2`, from a per-env stream of the episode seed, so an env's
//! episode is the same alone or in a batch.

use super::Policy;
use crate::env::layout::{episode_rng, STREAM_POLICY};
use crate::env::EnvBatch;
use rand::rngs::StdRng;
use rand::Rng;

/// Uniform random actions.
#[derive(Default)]
pub struct RandomPolicy {
    rngs: Vec<StdRng>,
}

impl Policy for RandomPolicy {
    fn name(&self) -> &str {
        "random"
    }

    fn reset(&mut self, env: &EnvBatch) {
        self.rngs = env
            .seeds
            .iter()
            .map(|&s| episode_rng(s, STREAM_POLICY))
            .collect();
    }

    fn act(&mut self, env: &EnvBatch, actions: &mut [f32]) {
        let n = env.n();
        for (e, rng) in self.rngs.iter_mut().enumerate() {
            for a in &mut actions[e * n * 2..(e + 1) * n * 2] {
                *a = rng.random_range(-1.0f32..=1.0);
            }
        }
    }
}
