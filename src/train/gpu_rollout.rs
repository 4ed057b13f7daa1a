//! [`GpuRollout`]: a trainer's rollout with the environment and the actor's forward pass on the
//! device for all its slots. Per rollout: one upload of the actor's parameters (after the
//! updates) and one of the exploration noise for every slot (drawn on the host from the
//! trainer's random stream, in the order the CPU path draws it), one submission per slot
//! (observe, copy observations into the network, actor forward, `rollout_actions`, the four env
//! stages, copies of what the replay stores into device record buffers), and one readback of
//! the record at the end ([`RolloutRecord`]), which the trainer turns into replay slots.

use crate::config::Config;
use crate::env::slot_state::SlotState;
use crate::gpu::buffers::{read_many, upload, Transfers};
use crate::gpu::env::poi_counters_into;
use crate::gpu::nn_net::GpuNet;
use crate::gpu::rollout_actions::RolloutActions;
use crate::gpu::{GpuContext, GpuEnv, GpuError, Stage};
use crate::nn::Net;
use crate::nn::NetKind;

/// The environment batch and the actor on the device, with the rollout's record buffers.
pub struct GpuRollout {
    ctx: GpuContext,
    pub env: GpuEnv,
    net: GpuNet,
    acts: RolloutActions,
    slots: usize,
    noise: wgpu::Buffer,
    rec_state: wgpu::Buffer,
    rec_out: wgpu::Buffer,
    transfers: Transfers,
}

/// What one rollout recorded, read back in one go: `slots + 1` state snapshots (before every
/// slot and after the last; layout of [`GpuEnv::record_snapshot`], its PoI counter pairs split
/// into planes once read back) and per slot the actions
/// and rewards.
#[derive(Debug, Clone)]
pub struct RolloutRecord {
    pub envs: usize,
    pub n: usize,
    pub k: usize,
    pub slots: usize,
    /// Slot clock before the first slot.
    pub t0: u32,
    snap: Vec<u32>,
    out: Vec<f32>,
}

impl RolloutRecord {
    fn snap_words(&self) -> usize {
        4 * self.envs * self.n + 2 * self.envs * self.k
    }

    /// Rewrites each snapshot's PoI counters from the device's `[E, K]` pairs into the planes
    /// `n_tk`, `cov_count` that [`RolloutRecord::state`] hands out.
    fn split_poi_counters(&mut self) {
        let (en, ek, words) = (self.envs * self.n, self.envs * self.k, self.snap_words());
        let mut pairs = vec![0u32; 2 * ek];
        for w in self.snap.chunks_exact_mut(words) {
            let tail = &mut w[4 * en..];
            pairs.copy_from_slice(tail);
            let (n_tk, cov) = tail.split_at_mut(ek);
            poi_counters_into(&pairs, n_tk, cov);
        }
    }

    /// The state before slot `s` (`s == slots`: after the last slot), as the replay takes it.
    pub fn state(&self, s: usize) -> SlotState<'_> {
        let (en, ek) = (self.envs * self.n, self.envs * self.k);
        let w = &self.snap[s * self.snap_words()..(s + 1) * self.snap_words()];
        let f: &[f32] = bytemuck::cast_slice(&w[..3 * en]);
        SlotState {
            t: self.t0 + s as u32,
            x: &f[..en],
            y: &f[en..2 * en],
            energy: &f[2 * en..3 * en],
            chi: &w[3 * en..4 * en],
            n_tk: &w[4 * en..4 * en + ek],
            cov_count: &w[4 * en + ek..4 * en + 2 * ek],
        }
    }

    /// Actions `[E, N, 2]` of slot `s`.
    pub fn actions(&self, s: usize) -> &[f32] {
        let en = self.envs * self.n;
        &self.out[s * 3 * en..s * 3 * en + 2 * en]
    }

    /// Rewards `[E, N]` of slot `s`.
    pub fn rewards(&self, s: usize) -> &[f32] {
        let en = self.envs * self.n;
        &self.out[s * 3 * en + 2 * en..(s + 1) * 3 * en]
    }
}

impl GpuRollout {
    /// `envs` environments of `cfg` and the actor `actor` (transformer) for rollouts of
    /// `slots` slots; `clamp`: exploring actions are clipped to [-1, 1] (DDPG, TD3).
    pub fn new(
        ctx: &GpuContext,
        cfg: &Config,
        envs: usize,
        actor: &Net,
        slots: usize,
        clamp: bool,
    ) -> Result<Self, GpuError> {
        if actor.kind != NetKind::Actor || slots == 0 {
            return Err(GpuError::Invalid {
                what: "GpuRollout".into(),
                reason: "needs an actor network and at least one slot".into(),
            });
        }
        let mut env = GpuEnv::new(ctx, cfg, envs)?;
        env.prepare_observe()?;
        let net = GpuNet::new(ctx, actor, envs)?;
        let obs = env.obs_buffers().ok_or_else(|| GpuError::Invalid {
            what: "GpuRollout".into(),
            reason: "observation buffers missing".into(),
        })?;
        net.check_obs_buffers(obs)?;
        let a = envs * env.dims.n * 2;
        let mut transfers = Transfers::default();
        let acts = RolloutActions::new(
            ctx,
            net.out_buffer(),
            env.actions_buffer(),
            a,
            clamp,
            &mut transfers,
        )?;
        let sizes = [
            ("rollout noise [slots, E, N, 2]", (slots * a * 4) as u64),
            (
                "rollout state record [slots + 1, 4 E N + 2 E K]",
                (slots as u64 + 1) * env.snapshot_bytes(),
            ),
            (
                "rollout slot record [slots, 3 E N]",
                slots as u64 * env.slot_output_bytes(),
            ),
        ];
        let max = ctx.limits.max_buffer_size;
        let readback = sizes[1].1 + sizes[2].1;
        for (what, bytes) in sizes
            .iter()
            .copied()
            .chain([("rollout readback", readback)])
        {
            if bytes > max {
                let per_env = bytes / envs as u64;
                return Err(GpuError::Limit {
                    what: format!("{what} ({bytes} bytes)"),
                    limit: "max_buffer_size",
                    max,
                    fits: format!(
                        "at most {} envs fit with {slots} slots per rollout",
                        max / per_env.max(1)
                    ),
                });
            }
        }
        let buf = |label: &str, bytes: u64| {
            ctx.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: bytes.max(4),
                usage: wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        };
        Ok(Self {
            ctx: ctx.clone(),
            noise: buf(sizes[0].0, sizes[0].1),
            rec_state: buf(sizes[1].0, sizes[1].1),
            rec_out: buf(sizes[2].0, sizes[2].1),
            env,
            net,
            acts,
            slots,
            transfers,
        })
    }

    /// Slots per rollout.
    pub fn slots(&self) -> usize {
        self.slots
    }

    /// New episode in every env (see [`GpuEnv::reset`]).
    pub fn reset(&mut self, seeds: &[u64]) -> Result<(), GpuError> {
        self.env.reset(seeds)
    }

    /// Uploads the actor's parameters (once per rollout, after the updates).
    pub fn set_actor(&mut self, params: &[f32]) -> Result<(), GpuError> {
        self.net.upload_params(&self.ctx, params)
    }

    /// Plays one rollout. `noise` is `[slots, E, N, 2]`: per slot the pre-scaled exploration
    /// noise added to the actor's mean, or with `warmup` the actions themselves (uniform
    /// warm-up actions; no observation or forward pass then, as on the CPU path).
    pub fn run(&mut self, noise: &[f32], warmup: bool) -> Result<RolloutRecord, GpuError> {
        let d = self.env.dims;
        let a = d.envs * d.n * 2;
        if noise.len() != self.slots * a {
            return Err(GpuError::Invalid {
                what: "rollout noise".into(),
                reason: format!(
                    "{} values, expected [slots, E, N, 2] = {}",
                    noise.len(),
                    self.slots * a
                ),
            });
        }
        upload(&self.ctx, &self.noise, 0, noise, &mut self.transfers);
        let t0 = self.env.t();
        let (snap, outb) = (self.env.snapshot_bytes(), self.env.slot_output_bytes());
        for s in 0..self.slots {
            let mut enc = self
                .ctx
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                    label: Some("rollout slot"),
                });
            if s == 0 {
                self.env.record_snapshot(&mut enc, &self.rec_state, 0);
            }
            if !warmup {
                self.env.record_stages(&mut enc, &[Stage::Observe])?;
                let Some(obs) = self.env.obs_buffers() else {
                    return Err(GpuError::Invalid {
                        what: "GpuRollout".into(),
                        reason: "observation buffers missing".into(),
                    });
                };
                self.net.record_obs_copy(&mut enc, obs);
                self.net.record_forward(&self.ctx, &mut enc)?;
            }
            let ab = (a * 4) as u64;
            enc.copy_buffer_to_buffer(&self.noise, s as u64 * ab, self.env.actions_buffer(), 0, ab);
            if !warmup {
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some("rollout actions"),
                    timestamp_writes: None,
                });
                self.acts.record(&self.ctx, &mut pass)?;
            }
            self.env.record_stages(&mut enc, &Stage::SLOT)?;
            self.env
                .record_slot_outputs(&mut enc, &self.rec_out, s as u64 * outb);
            self.env
                .record_snapshot(&mut enc, &self.rec_state, (s as u64 + 1) * snap);
            self.ctx.queue.submit([enc.finish()]);
            self.env.count_submission();
        }
        let mut rec = RolloutRecord {
            envs: d.envs,
            n: d.n,
            k: d.k,
            slots: self.slots,
            t0,
            snap: vec![0u32; (self.slots + 1) * (snap as usize / 4)],
            out: vec![0f32; self.slots * (outb as usize / 4)],
        };
        {
            let mut parts: Vec<(&wgpu::Buffer, u64, &mut [u8])> = vec![
                (&self.rec_state, 0, bytemuck::cast_slice_mut(&mut rec.snap)),
                (&self.rec_out, 0, bytemuck::cast_slice_mut(&mut rec.out)),
            ];
            let bytes: u64 = parts.iter().map(|p| p.2.len() as u64).sum();
            read_many(&self.ctx, &mut parts)?;
            self.transfers.readbacks += 1;
            self.transfers.readback_bytes += bytes;
            self.transfers.submissions += 1;
        }
        rec.split_poi_counters();
        Ok(rec)
    }

    /// Host <-> device traffic of the env, the network and the rollout itself.
    pub fn transfers(&self) -> Transfers {
        let mut t = self.env.transfers();
        for o in [self.transfers, self.net.transfers] {
            t.uploads += o.uploads;
            t.upload_bytes += o.upload_bytes;
            t.readbacks += o.readbacks;
            t.readback_bytes += o.readback_bytes;
            t.submissions += o.submissions;
        }
        t
    }
}
