//! The network-pass seam of the learner: forward and backward of one network over a batch of
//! agents, on some device. Every algorithm's update calls its networks through
//! [`crate::train::agent::Slot`], which holds one of these; the CPU reference is the
//! [`Workspace`] itself, the device one is `crate::gpu::nn_passes::GpuPasses`. So DDPG, TD3,
//! SAC, TRPO and PPO run the same update code on either backend.
//!
//! Contract (the CPU's): `backward` follows a `forward` of the same network shape with the same
//! parameters on the same batch, and overwrites `grads` (summed over the batch, the `log_std`
//! entries 0) and, when asked, `d_actions`.

use super::{Net, NnError, ObsRef, Workspace};

/// A per-chunk loss of [`NetPasses::forward_backward`]: `(first, out, d_out, side)` for the
/// agents `first..first + out.len() / out_dim`.
pub type ChunkLoss<'a> = &'a (dyn Fn(usize, &[f32], &mut [f32], &mut [f32]) + Sync);

/// Forward and backward passes of a network over a batch of agents.
pub trait NetPasses: Send {
    /// `cpu` or `gpu`: where the passes run.
    fn device(&self) -> &'static str;

    /// Outputs `[B, out_dim]` of `net` at `params` into `out` (cleared first).
    fn forward(
        &mut self,
        net: &Net,
        params: &[f32],
        obs: ObsRef<'_, f32>,
        actions: Option<&[f32]>,
        out: &mut Vec<f32>,
    ) -> Result<(), NnError>;

    /// `grads = dL/d params` and `d_actions = dL/d actions` from `d_out = dL/d out`, after
    /// [`NetPasses::forward`] on the same inputs.
    #[allow(clippy::too_many_arguments)]
    fn backward(
        &mut self,
        net: &Net,
        params: &[f32],
        obs: ObsRef<'_, f32>,
        actions: Option<&[f32]>,
        d_out: &[f32],
        grads: &mut [f32],
        d_actions: Option<&mut [f32]>,
    ) -> Result<(), NnError>;

    /// Forward, `loss` and backward (no action input): the outputs into `out`, `grads` as
    /// [`NetPasses::backward`] gives them, `side` (`side_per` values an agent) as `loss` wrote
    /// it. The CPU runs it chunk by chunk ([`Net::forward_backward`]); this default (the
    /// device's) runs the three over the whole batch, which gives the same values.
    #[allow(clippy::too_many_arguments)]
    fn forward_backward(
        &mut self,
        net: &Net,
        params: &[f32],
        obs: ObsRef<'_, f32>,
        side: (&mut [f32], usize),
        loss: ChunkLoss<'_>,
        out: &mut Vec<f32>,
        grads: &mut [f32],
    ) -> Result<(), NnError> {
        self.forward(net, params, obs, None, out)?;
        let mut d_out = vec![0f32; out.len()];
        loss(0, out, &mut d_out, side.0);
        self.backward(net, params, obs, None, &d_out, grads, None)
    }
}

impl NetPasses for Workspace<f32> {
    fn device(&self) -> &'static str {
        "cpu"
    }

    fn forward(
        &mut self,
        net: &Net,
        params: &[f32],
        obs: ObsRef<'_, f32>,
        actions: Option<&[f32]>,
        out: &mut Vec<f32>,
    ) -> Result<(), NnError> {
        let o = net.forward(params, obs, actions, self)?;
        out.clear();
        out.extend_from_slice(o);
        Ok(())
    }

    fn backward(
        &mut self,
        net: &Net,
        params: &[f32],
        obs: ObsRef<'_, f32>,
        actions: Option<&[f32]>,
        d_out: &[f32],
        grads: &mut [f32],
        d_actions: Option<&mut [f32]>,
    ) -> Result<(), NnError> {
        net.backward(params, obs, actions, self, d_out, grads, d_actions)
    }

    fn forward_backward(
        &mut self,
        net: &Net,
        params: &[f32],
        obs: ObsRef<'_, f32>,
        side: (&mut [f32], usize),
        loss: ChunkLoss<'_>,
        out: &mut Vec<f32>,
        grads: &mut [f32],
    ) -> Result<(), NnError> {
        let o = net.forward_backward(params, obs, self, side, loss, grads)?;
        out.clear();
        out.extend_from_slice(o);
        Ok(())
    }
}
