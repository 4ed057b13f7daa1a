//! Where a training iteration's wall time goes: process-wide counters of seconds per phase,
//! filled by RAII spans ([`span`]) at the phase boundaries of the loop, the rollout and the PPO
//! update, read by `bench train` ([`snapshot`]).
//!
//! A counter is an atomic add of nanoseconds when a span ends (two clock reads per span, ~50 ns,
//! against phases of milliseconds), so spans cost nothing measurable and stay compiled in. Spans
//! are opened on the trainer's thread only, around whole phases, never nested: the phases add up
//! to at most the loop's wall time, and what they miss is reported as `other`.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// One phase of a training iteration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Env step, observations and the replay's record of each slot.
    RolloutEnv,
    /// The exploring actor's forward pass and its noise.
    RolloutActor,
    /// The learner's forward passes apart from their backward passes (PPO: the rollout's
    /// log-probabilities and values; the actor's minibatch passes with the anchor term).
    LearnerForward,
    /// The learner's backward passes.
    LearnerBackward,
    /// Forward, loss gradient and backward fused chunk by chunk (PPO's minibatches on the CPU
    /// and its device minibatch submission).
    LearnerFused,
    /// Gradient checks, clipping and Adam steps.
    Optimiser,
    /// Loading the rollout, rewards, GAE, value and advantage normalisation, log-probabilities.
    Advantage,
    /// Minibatch observations rebuilt from the replay and the per-agent inputs gathered.
    Minibatch,
    /// Evaluation episodes of the deterministic actor.
    Evaluation,
    /// Log lines and checkpoints written.
    Io,
}

impl Phase {
    /// Every phase, in report order.
    pub const ALL: [Phase; 10] = [
        Phase::RolloutEnv,
        Phase::RolloutActor,
        Phase::LearnerForward,
        Phase::LearnerBackward,
        Phase::LearnerFused,
        Phase::Optimiser,
        Phase::Advantage,
        Phase::Minibatch,
        Phase::Evaluation,
        Phase::Io,
    ];

    /// The phase's key in `bench train`'s JSON.
    pub fn name(self) -> &'static str {
        match self {
            Phase::RolloutEnv => "rollout_env",
            Phase::RolloutActor => "rollout_actor",
            Phase::LearnerForward => "learner_forward",
            Phase::LearnerBackward => "learner_backward",
            Phase::LearnerFused => "learner_fused",
            Phase::Optimiser => "optimiser",
            Phase::Advantage => "advantage",
            Phase::Minibatch => "minibatch",
            Phase::Evaluation => "evaluation",
            Phase::Io => "io",
        }
    }
}

static NANOS: [AtomicU64; Phase::ALL.len()] = [const { AtomicU64::new(0) }; Phase::ALL.len()];

/// Adds the time until it is dropped to its phase.
#[must_use = "a span measures until it is dropped"]
pub struct Span {
    phase: Phase,
    start: Instant,
}

impl Drop for Span {
    fn drop(&mut self) {
        let ns = self.start.elapsed().as_nanos() as u64;
        NANOS[self.phase as usize].fetch_add(ns, Ordering::Relaxed);
    }
}

/// Starts timing `phase`.
pub fn span(phase: Phase) -> Span {
    Span {
        phase,
        start: Instant::now(),
    }
}

/// Seconds spent in each phase since the last [`reset`], in [`Phase::ALL`] order.
pub fn snapshot() -> [f64; Phase::ALL.len()] {
    let mut s = [0f64; Phase::ALL.len()];
    for (o, n) in s.iter_mut().zip(&NANOS) {
        *o = n.load(Ordering::Relaxed) as f64 * 1e-9;
    }
    s
}

/// Zeroes every counter.
pub fn reset() {
    for n in &NANOS {
        n.store(0, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_span_adds_its_duration_to_its_own_phase() {
        let before = snapshot();
        {
            let _s = span(Phase::Minibatch);
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        let after = snapshot();
        let d = after[Phase::Minibatch as usize] - before[Phase::Minibatch as usize];
        assert!((0.019..1.0).contains(&d), "{d}");
    }
}
