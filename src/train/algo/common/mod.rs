//! What two or more algorithms share: the off-policy core of DDPG, TD3 and SAC (the Q critic's
//! step, the actor's, their CPU twins of `nn_loss.wgsl`, the minibatch loop) and its fused
//! device update, the on-policy rollout's advantages (TRPO, PPO), and the Gaussian policy's
//! log-std bounds (SAC, TRPO, PPO).

pub mod fused_q;
pub mod offpolicy;
pub mod onpolicy;

/// Bounds of the Gaussian policy's state-independent log-std after each step (keeps exp() and
/// the density finite).
pub const LOG_STD_MIN: f32 = -5.0;
pub const LOG_STD_MAX: f32 = 1.0;
