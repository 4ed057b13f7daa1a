//! A DDPG update with its intermediate tensors kept on the device: the target actor's actions
//! are copied buffer to buffer into the target critic's action input, the TD target and the MSE
//! gradient are `nn_loss` kernels, the policy's `dQ/da` is copied into the actor's output
//! gradient, and each phase ends in one readback (one staging buffer, one map) of everything the
//! host needs: the gradients for Adam and the vectors the losses are summed from.
//!
//! Two phases, because the actor's gradient goes through the critic *after* its Adam step (as on
//! the CPU, `train::ddpg`), and Adam runs on the host:
//! 1. critic: `a2 = mu'(s')`, `q2 = Q'(s', a2)`, `y = r + disc (1 - done) q2`, `q = Q(s, a)`,
//!    `dL/dq = 2 (q - y) / B`, critic backward; read back the critic gradient, `q` and `y`.
//! 2. actor (after the host stepped the critic and uploaded it): `a = mu(s)`, `Q(s, a)`,
//!    `dL/dQ = -1 / B`, critic backward to `dQ/da`, actor backward; read back the actor gradient
//!    and `Q(s, a)`.
//!
//! The batch must fit one storage binding per buffer ([`FusedDdpg::fits`]); a larger one runs
//! through the per-pass path (`GpuPasses`, which cuts it into chunks). Every gradient is one
//! kernel's fixed-order sum over the batch: the same inputs give bit-identical results.

use super::buffers::{storage, submit_and_read, upload, Transfers};
use super::nn_loss::LossOp;
use super::nn_net::GpuNet;
use super::nn_passes::max_chunk_envs;
use super::{GpuContext, GpuError};
use crate::nn::{Net, ObsRef};

/// The buffers of one batch size.
struct Batch {
    slots: usize,
    /// Actor and target actor (the phases use it with different parameters, in different
    /// submissions).
    ga: GpuNet,
    /// Target critic on `s'`.
    gct: GpuNet,
    /// Critic: on `(s, a)` in phase 1, on `(s, mu(s))` in phase 2.
    gc: GpuNet,
    r: wgpu::Buffer,
    disc: wgpu::Buffer,
    done: wgpu::Buffer,
    y: wgpu::Buffer,
    td: LossOp,
    mse: LossOp,
    fill: LossOp,
    /// Phase 1 ran on the batch now on the device (phase 2 reads its observations).
    critic_done: bool,
}

/// The device state of fused DDPG updates, built at the first batch (and again if its size
/// changes); counts its traffic as `GpuPasses` does.
pub struct FusedDdpg {
    ctx: GpuContext,
    cur: Option<Batch>,
    /// Host <-> device traffic of the fused updates.
    pub transfers: Transfers,
}

/// What phase 1 reads back besides the critic gradient.
pub struct CriticOut {
    /// `Q(s, a)` `[B]`.
    pub q: Vec<f32>,
    /// The TD targets `[B]`.
    pub y: Vec<f32>,
}

impl FusedDdpg {
    pub fn new(ctx: &GpuContext) -> Self {
        Self {
            ctx: ctx.clone(),
            cur: None,
            transfers: Transfers::default(),
        }
    }

    /// Whether a batch of `slots` envs of `actor` and `critic` fits the device in one piece.
    pub fn fits(&self, actor: &Net, critic: &Net, slots: usize) -> bool {
        let lim = self.ctx.limits.max_storage_buffer_binding_size;
        slots <= max_chunk_envs(actor, lim).min(max_chunk_envs(critic, lim))
    }

    fn batch(&mut self, actor: &Net, critic: &Net, slots: usize) -> Result<&mut Batch, GpuError> {
        if self.cur.as_ref().map(|b| b.slots) != Some(slots) {
            if !self.fits(actor, critic, slots) {
                return Err(GpuError::Invalid {
                    what: "fused DDPG update".into(),
                    reason: format!("a batch of {slots} slots exceeds one storage binding"),
                });
            }
            let ctx = &self.ctx;
            let agents = slots * actor.cfg.n_uavs;
            // Set-up traffic is not the updates' (as `GpuPasses` counts it).
            let t = &mut Transfers::default();
            let (ga, gct, gc) = (
                GpuNet::new(ctx, actor, slots)?,
                GpuNet::new(ctx, critic, slots)?,
                GpuNet::new(ctx, critic, slots)?,
            );
            let bytes = |n: usize| (n * 4) as u64;
            let (r, disc, done, y) = (
                storage(ctx, "ddpg rewards", bytes(agents)),
                storage(ctx, "ddpg discounts", bytes(slots)),
                storage(ctx, "ddpg done", bytes(slots)),
                storage(ctx, "ddpg targets", bytes(agents)),
            );
            let n = actor.cfg.n_uavs;
            let td = LossOp::td_target(
                ctx,
                gct.out_buffer(),
                None,
                &r,
                &disc,
                &done,
                &y,
                (agents, n),
                t,
            )?;
            let mse = LossOp::mse_grad(ctx, gc.out_buffer(), &y, gc.d_out_buffer(), agents, t)?;
            let fill = LossOp::fill(ctx, gc.d_out_buffer(), agents, -1.0 / agents as f32, t)?;
            self.cur = Some(Batch {
                slots,
                ga,
                gct,
                gc,
                r,
                disc,
                done,
                y,
                td,
                mse,
                fill,
                critic_done: false,
            });
        }
        self.cur
            .as_mut()
            .ok_or_else(|| GpuError::Wgpu("fused DDPG state missing".into()))
    }

    /// Phase 1 (see the module doc) at the target actor's, target critic's and critic's
    /// parameters: writes the critic gradient into `grads` (summed over the batch) and returns
    /// `q` and `y`. `disc` and `done` are per slot, `rew` and `act` per agent.
    #[allow(clippy::too_many_arguments)]
    pub fn critic_pass(
        &mut self,
        (actor_target, critic_target, critic): (&[f32], &[f32], &[f32]),
        nets: (&Net, &Net),
        obs: ObsRef<'_, f32>,
        next: ObsRef<'_, f32>,
        act: &[f32],
        (rew, disc, done): (&[f32], &[f32], &[f32]),
        grads: &mut [f32],
    ) -> Result<CriticOut, GpuError> {
        let ctx = self.ctx.clone();
        let slots = obs.envs;
        let b = self.batch(nets.0, nets.1, slots)?;
        let agents = b.ga.b;
        if rew.len() != agents || disc.len() != slots || done.len() != slots || next.envs != slots {
            return Err(GpuError::Invalid {
                what: "fused DDPG batch".into(),
                reason: format!(
                    "{} rewards, {} discounts, {} done flags, {} next states for {slots} slots of {agents} agents",
                    rew.len(),
                    disc.len(),
                    done.len(),
                    next.envs
                ),
            });
        }
        b.critic_done = false;
        let before = net_transfers(b);
        let mut t = Transfers::default();
        b.ga.upload_params(&ctx, actor_target)?;
        b.ga.upload_obs(&ctx, next, None)?;
        b.gct.upload_params(&ctx, critic_target)?;
        b.gc.upload_params(&ctx, critic)?;
        b.gc.upload_obs(&ctx, obs, Some(act))?;
        upload(&ctx, &b.r, 0, rew, &mut t);
        upload(&ctx, &b.disc, 0, disc, &mut t);
        upload(&ctx, &b.done, 0, done, &mut t);
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        b.ga.record_forward(&ctx, &mut enc)?;
        // The target critic reads the target actor's actions and states where they are.
        b.gct.record_obs_from(&mut enc, &b.ga)?;
        let ab = b.gct.act_buffer().size();
        enc.copy_buffer_to_buffer(b.ga.out_buffer(), 0, b.gct.act_buffer(), 0, ab);
        b.gct.record_forward(&ctx, &mut enc)?;
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            b.td.record(&ctx, &mut pass)?;
        }
        b.gc.record_forward(&ctx, &mut enc)?;
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            b.mse.record(&ctx, &mut pass)?;
        }
        b.gc.record_backward(&ctx, &mut enc)?;
        let mut out = CriticOut {
            q: vec![0.0; agents],
            y: vec![0.0; agents],
        };
        read_grads_and(
            &ctx,
            enc,
            &b.gc,
            grads,
            &mut [(b.gc.out_buffer(), &mut out.q), (&b.y, &mut out.y)],
            &mut t,
        )?;
        b.critic_done = true;
        let after = net_transfers(b);
        self.add(t, before, after);
        Ok(out)
    }

    /// Phase 2 (see the module doc) on the batch of the last [`FusedDdpg::critic_pass`], at the
    /// actor's and the (stepped) critic's parameters: writes the actor gradient into `grads`
    /// and returns `Q(s, mu(s))` `[B]`.
    pub fn actor_pass(
        &mut self,
        (actor, critic): (&[f32], &[f32]),
        grads: &mut [f32],
    ) -> Result<Vec<f32>, GpuError> {
        let ctx = self.ctx.clone();
        let b = match self.cur.as_mut() {
            Some(b) if b.critic_done => b,
            _ => {
                return Err(GpuError::Invalid {
                    what: "fused DDPG actor pass".into(),
                    reason: "needs the critic pass on the same batch first".into(),
                })
            }
        };
        b.critic_done = false;
        let before = net_transfers(b);
        let mut t = Transfers::default();
        b.ga.upload_params(&ctx, actor)?;
        b.gc.upload_params(&ctx, critic)?;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        // The critic's inputs still hold s (phase 1); the actor's hold s'.
        b.ga.record_obs_from(&mut enc, &b.gc)?;
        b.ga.record_forward(&ctx, &mut enc)?;
        let ab = b.gc.act_buffer().size();
        enc.copy_buffer_to_buffer(b.ga.out_buffer(), 0, b.gc.act_buffer(), 0, ab);
        b.gc.record_forward(&ctx, &mut enc)?;
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            b.fill.record(&ctx, &mut pass)?;
        }
        b.gc.record_backward(&ctx, &mut enc)?;
        let db = b.ga.d_out_buffer().size();
        enc.copy_buffer_to_buffer(b.gc.d_act_buffer(), 0, b.ga.d_out_buffer(), 0, db);
        b.ga.record_backward(&ctx, &mut enc)?;
        let mut q = vec![0.0; b.gc.b];
        read_grads_and(
            &ctx,
            enc,
            &b.ga,
            grads,
            &mut [(b.gc.out_buffer(), &mut q)],
            &mut t,
        )?;
        let after = net_transfers(b);
        self.add(t, before, after);
        Ok(q)
    }

    fn add(&mut self, own: Transfers, before: Transfers, after: Transfers) {
        let a = &mut self.transfers;
        a.uploads += own.uploads + after.uploads - before.uploads;
        a.upload_bytes += own.upload_bytes + after.upload_bytes - before.upload_bytes;
        a.readbacks += own.readbacks;
        a.readback_bytes += own.readback_bytes;
        a.submissions += own.submissions;
    }
}

/// The three networks' upload counters, summed.
fn net_transfers(b: &Batch) -> Transfers {
    let mut s = Transfers::default();
    for t in [b.ga.transfers, b.gct.transfers, b.gc.transfers] {
        s.uploads += t.uploads;
        s.upload_bytes += t.upload_bytes;
    }
    s
}

/// Submits `enc` and reads back `net`'s parameter gradient into `grads` (zeros where the net
/// has no gradient, `log_std`) and each `(buffer, destination)` of `extra`: one staging buffer,
/// one map, counted as one readback in `t`.
fn read_grads_and(
    ctx: &GpuContext,
    enc: wgpu::CommandEncoder,
    net: &GpuNet,
    grads: &mut [f32],
    extra: &mut [(&wgpu::Buffer, &mut Vec<f32>)],
    t: &mut Transfers,
) -> Result<(), GpuError> {
    if grads.len() != net.net.num_params() {
        return Err(GpuError::Invalid {
            what: "fused update grads".into(),
            reason: format!("{} values, expected {}", grads.len(), net.net.num_params()),
        });
    }
    let ranges = net.grad_parts();
    let mut tmp: Vec<Vec<f32>> = ranges.iter().map(|(_, r)| vec![0.0; r.len()]).collect();
    {
        let mut views: Vec<(&wgpu::Buffer, u64, &mut [u8])> = ranges
            .iter()
            .zip(tmp.iter_mut())
            .map(|((buf, _), v)| (*buf, 0u64, bytemuck::cast_slice_mut(&mut v[..])))
            .collect();
        for (buf, v) in extra.iter_mut() {
            views.push((*buf, 0, bytemuck::cast_slice_mut(&mut v[..])));
        }
        let bytes: usize = views.iter().map(|v| v.2.len()).sum();
        submit_and_read(ctx, enc, &mut views)?;
        t.readbacks += 1;
        t.readback_bytes += bytes as u64;
        t.submissions += 1;
    }
    grads.fill(0.0);
    for ((_, r), v) in ranges.iter().zip(&tmp) {
        grads[r.clone()].copy_from_slice(v);
    }
    Ok(())
}
