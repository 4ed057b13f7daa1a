//! PPO's update with its intermediate tensors kept on the device (`train::algo::ppo::update` with
//! `--backend gpu`, where `train::algo::ppo::fused_applies` allows), modelled on
//! [`crate::train::algo::common::fused_q::FusedQ`]:
//! - [`FusedPpo::minibatch`], one minibatch step in **one submission and one readback**: the
//!   minibatch's observations (and the value function's global-state observations with
//!   `train.central_value`; else the actor's copied on the device), actions, `logp_old`,
//!   normalised advantages, value targets and clip centres are uploaded once with both
//!   networks' parameters; then the actor's forward, the clipped surrogate's gradient w.r.t. the
//!   mean (`ppo_loss.wgsl` `surrogate`, with per-agent loss / approx-KL / clip / log-std
//!   gradient stats), the actor's backward, the value function's forward, the value loss's
//!   gradient (`value_grad`, plain or clipped) and its backward; and one readback of both
//!   parameter gradients and the per-agent stats. The host sums the stats and the log-std
//!   gradient (2 numbers, with the entropy bonus) in agent order, as the CPU path does, and
//!   steps both networks by Adam (the host keeps the authoritative state; the parameters are
//!   uploaded before the next step).
//! - [`FusedPpo::rollout_values`]: the rollout policy's means over the whole rollout and the
//!   value function on it and on the last observations in one submission and one readback.
//!
//! A batch must fit one storage binding per buffer ([`FusedPpo::fits`]); a larger one runs
//! through the per-pass path (`GpuPasses`, which cuts it into chunks). Every gradient is one
//! kernel's fixed-order sum over the batch and the host's sums run in index order: the same
//! inputs give bit-identical results.

use crate::gpu::buffers::{storage, upload, Transfers};
use crate::gpu::nn_net::GpuNet;
use crate::gpu::nn_passes::{add_transfers, max_chunk_envs};
use crate::gpu::ppo_loss::{PpoLoss, PpoParams, SurrogateBufs, ValueBufs, SURROGATE_STATS};
use crate::gpu::{GpuContext, GpuError};
use crate::nn::{Net, ObsRef};
use crate::train::algo::common::fused_q::{read_nets_and, read_parts};
use std::collections::BTreeMap;

/// The buffers of one minibatch size.
struct Step {
    ga: GpuNet,
    gc: GpuNet,
    act: wgpu::Buffer,
    logp_old: wgpu::Buffer,
    adv: wgpu::Buffer,
    target: wgpu::Buffer,
    centre: wgpu::Buffer,
    /// The surrogate's stats `[B, 5]` and the value loss's `e^2` `[B]`.
    stats: wgpu::Buffer,
    sq: wgpu::Buffer,
    loss: PpoLoss,
}

/// The networks of [`FusedPpo::rollout_values`] (and TRPO's, `train::algo::trpo::device`): the actor and
/// the value function on the whole rollout, the value function on the last observations.
pub(crate) struct Rollout {
    key: (usize, usize),
    /// The actor over the rollout (TRPO differentiates its forward pass afterwards).
    pub(crate) ga: GpuNet,
    gc: GpuNet,
    gl: GpuNet,
}

/// A rollout's observations, the value function's where they differ (the global state), the
/// last observations.
pub(crate) type RolloutObs<'a> = (ObsRef<'a, f32>, Option<ObsRef<'a, f32>>, ObsRef<'a, f32>);

impl Rollout {
    /// `slot`'s networks, built again when the rollout's or the last observations' envs
    /// changed.
    pub(crate) fn ensure<'a>(
        slot: &'a mut Option<Rollout>,
        ctx: &GpuContext,
        nets: (&Net, &Net),
        key: (usize, usize),
    ) -> Result<&'a mut Rollout, GpuError> {
        if slot.as_ref().map(|r| r.key) != Some(key) {
            *slot = Some(Rollout {
                key,
                ga: GpuNet::new(ctx, nets.0, key.0)?,
                gc: GpuNet::new(ctx, nets.1, key.0)?,
                gl: GpuNet::new(ctx, nets.1, key.1)?,
            });
        }
        slot.as_mut()
            .ok_or_else(|| GpuError::Wgpu("rollout state missing".into()))
    }

    /// The three passes of [`FusedPpo::rollout_values`] in one submission and one readback,
    /// counted in `t`: `(obs, value_obs, last)` as that function takes them.
    pub(crate) fn run(
        &mut self,
        ctx: &GpuContext,
        nets: (&Net, &Net),
        params: (&[f32], &[f32]),
        obs: RolloutObs<'_>,
        (mu, v, v_last): (&mut Vec<f32>, &mut Vec<f32>, &mut Vec<f32>),
        t: &mut Transfers,
    ) -> Result<(), GpuError> {
        let enc = self.record(ctx, params, obs, t)?;
        let r = self;
        mu.clear();
        mu.resize(r.ga.b * nets.0.out_dim(), 0.0);
        v.clear();
        v.resize(r.gc.b, 0.0);
        v_last.clear();
        v_last.resize(r.gl.b, 0.0);
        read_parts(
            ctx,
            enc,
            &mut [
                (r.ga.out_buffer(), mu),
                (r.gc.out_buffer(), v),
                (r.gl.out_buffer(), v_last),
            ],
            &mut [],
            t,
        )
    }

    /// Uploads the parameters and observations and records the three forward passes of
    /// [`Rollout::run`] into a new encoder (their uploads counted in `t`); the outputs are
    /// then in the networks' output buffers (the value function's: [`Rollout::values`]).
    pub(crate) fn record(
        &mut self,
        ctx: &GpuContext,
        (actor, critic): (&[f32], &[f32]),
        (obs, value_obs, last): RolloutObs<'_>,
        t: &mut Transfers,
    ) -> Result<wgpu::CommandEncoder, GpuError> {
        let r = self;
        let before = [r.ga.transfers, r.gc.transfers, r.gl.transfers];
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        r.ga.upload_params(ctx, actor)?;
        r.ga.upload_obs(ctx, obs, None)?;
        r.gc.upload_params(ctx, critic)?;
        match value_obs {
            Some(vo) => r.gc.upload_obs(ctx, vo, None)?,
            None => r.gc.record_obs_from(&mut enc, &r.ga)?,
        }
        r.gl.upload_params(ctx, critic)?;
        r.gl.upload_obs(ctx, last, None)?;
        r.ga.record_forward(ctx, &mut enc)?;
        r.gc.record_forward(ctx, &mut enc)?;
        r.gl.record_forward(ctx, &mut enc)?;
        for (b, a) in before
            .into_iter()
            .zip([r.ga.transfers, r.gc.transfers, r.gl.transfers])
        {
            add_transfers(t, b, a);
        }
        Ok(enc)
    }

    /// The value function's outputs on the rollout and on the last observations.
    pub(crate) fn values(&self) -> (&wgpu::Buffer, &wgpu::Buffer) {
        (self.gc.out_buffer(), self.gl.out_buffer())
    }
}

/// The device state of fused PPO updates, built per minibatch size as sizes are seen (an
/// update has at most two: the minibatch and the remainder); counts its traffic as
/// `GpuPasses` does.
pub struct FusedPpo {
    ctx: GpuContext,
    steps: BTreeMap<usize, Step>,
    roll: Option<Rollout>,
    /// Host <-> device traffic of the fused steps.
    pub transfers: Transfers,
}

/// The host's side of one minibatch step, per agent in minibatch order.
pub struct MinibatchInputs<'a> {
    /// The actor and value networks (shapes).
    pub nets: (&'a Net, &'a Net),
    /// The actor's parameters and the policy's log-std; `None`: the value function alone (the
    /// value warm-up).
    pub actor: Option<(&'a [f32], [f32; 2])>,
    pub critic: &'a [f32],
    pub obs: ObsRef<'a, f32>,
    /// The value function's observations where they are not `obs` (the global state).
    pub value_obs: Option<ObsRef<'a, f32>>,
    /// The rollout's actions `[B, 2]`, log-probabilities and normalised advantages `[B]`.
    pub act: &'a [f32],
    pub logp_old: &'a [f32],
    pub adv: &'a [f32],
    /// Value targets and clip centres `[B]`.
    pub target: &'a [f32],
    pub centre: &'a [f32],
    pub clip: f32,
    pub value_clip: f32,
}

/// What a minibatch step reads back besides the gradients.
pub struct MinibatchOut {
    /// The surrogate's stats `[B, 5]` (`ppo_loss.wgsl`; empty without the actor).
    pub surrogate: Vec<f32>,
    /// The value loss's `e^2` `[B]`.
    pub value_sq: Vec<f32>,
}

fn bytes(n: usize) -> u64 {
    (n * 4) as u64
}

impl FusedPpo {
    pub fn new(ctx: &GpuContext) -> Self {
        Self {
            ctx: ctx.clone(),
            steps: BTreeMap::new(),
            roll: None,
            transfers: Transfers::default(),
        }
    }

    /// Whether a batch of `slots` envs of `actor` and `critic` fits the device in one piece.
    pub fn fits(&self, actor: &Net, critic: &Net, slots: usize) -> bool {
        let lim = self.ctx.limits.max_storage_buffer_binding_size;
        slots <= max_chunk_envs(actor, lim).min(max_chunk_envs(critic, lim))
    }

    fn too_big(&self, (actor, critic): (&Net, &Net), slots: usize) -> Result<(), GpuError> {
        match self.fits(actor, critic, slots) {
            true => Ok(()),
            false => Err(GpuError::Invalid {
                what: "fused PPO update".into(),
                reason: format!("a batch of {slots} slots exceeds one storage binding"),
            }),
        }
    }

    fn step(&mut self, nets: (&Net, &Net), slots: usize) -> Result<&mut Step, GpuError> {
        if !self.steps.contains_key(&slots) {
            self.too_big(nets, slots)?;
            let ctx = &self.ctx;
            let (actor, critic) = nets;
            let agents = slots * actor.cfg.n_uavs;
            let (ga, gc) = (
                GpuNet::new(ctx, actor, slots)?,
                GpuNet::new(ctx, critic, slots)?,
            );
            let (act, logp_old, adv, target, centre, stats, sq) = (
                storage(ctx, "ppo actions", bytes(2 * agents)),
                storage(ctx, "ppo logp_old", bytes(agents)),
                storage(ctx, "ppo advantages", bytes(agents)),
                storage(ctx, "ppo value targets", bytes(agents)),
                storage(ctx, "ppo value clip centres", bytes(agents)),
                storage(ctx, "ppo surrogate stats", bytes(SURROGATE_STATS * agents)),
                storage(ctx, "ppo value e^2", bytes(agents)),
            );
            let loss = PpoLoss::new(
                ctx,
                agents,
                SurrogateBufs {
                    mu: ga.out_buffer(),
                    act: &act,
                    logp_old: &logp_old,
                    adv: &adv,
                    d_mu: ga.d_out_buffer(),
                    stats: &stats,
                },
                ValueBufs {
                    v: gc.out_buffer(),
                    target: &target,
                    centre: &centre,
                    d_v: gc.d_out_buffer(),
                    sq: &sq,
                },
            )?;
            let s = Step {
                ga,
                gc,
                act,
                logp_old,
                adv,
                target,
                centre,
                stats,
                sq,
                loss,
            };
            self.steps.insert(slots, s);
        }
        self.steps
            .get_mut(&slots)
            .ok_or_else(|| GpuError::Wgpu("fused PPO state missing".into()))
    }

    /// One minibatch step's passes (see the module doc): writes the actor's parameter gradient
    /// (with the actor; `log_std`'s left 0, the host's) into `actor_grads` and the value
    /// function's into `critic_grads`, and returns the per-agent stats.
    pub fn minibatch(
        &mut self,
        x: &MinibatchInputs<'_>,
        actor_grads: &mut [f32],
        critic_grads: &mut [f32],
    ) -> Result<MinibatchOut, GpuError> {
        let ctx = self.ctx.clone();
        let s = self.step(x.nets, x.obs.envs)?;
        let agents = s.ga.b;
        let sizes = [
            (x.act.len(), 2 * agents),
            (x.logp_old.len(), agents),
            (x.adv.len(), agents),
            (x.target.len(), agents),
            (x.centre.len(), agents),
        ];
        if sizes.iter().any(|(a, b)| a != b) {
            return Err(GpuError::Invalid {
                what: "fused PPO minibatch".into(),
                reason: format!("inputs of {sizes:?} (got, expected) values"),
            });
        }
        let before = s.ga.transfers;
        let before_c = s.gc.transfers;
        let mut t = Transfers::default();
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        let ls = x.actor.map_or([0.0; 2], |a| a.1);
        s.loss.set(
            &ctx,
            PpoParams::new(agents, x.clip, x.value_clip, ls),
            &mut t,
        )?;
        if let Some((p, _)) = x.actor {
            s.ga.upload_params(&ctx, p)?;
            s.ga.upload_obs(&ctx, x.obs, None)?;
            upload(&ctx, &s.act, 0, x.act, &mut t);
            upload(&ctx, &s.logp_old, 0, x.logp_old, &mut t);
            upload(&ctx, &s.adv, 0, x.adv, &mut t);
            s.ga.record_forward(&ctx, &mut enc)?;
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                s.loss.record_surrogate(&ctx, &mut pass)?;
            }
            s.ga.record_backward(&ctx, &mut enc)?;
        }
        s.gc.upload_params(&ctx, x.critic)?;
        match (x.value_obs, x.actor) {
            (Some(v), _) => s.gc.upload_obs(&ctx, v, None)?,
            // The same observations as the actor's, already on the device.
            (None, Some(_)) => s.gc.record_obs_from(&mut enc, &s.ga)?,
            (None, None) => s.gc.upload_obs(&ctx, x.obs, None)?,
        }
        upload(&ctx, &s.target, 0, x.target, &mut t);
        upload(&ctx, &s.centre, 0, x.centre, &mut t);
        s.gc.record_forward(&ctx, &mut enc)?;
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            s.loss.record_value(&ctx, &mut pass)?;
        }
        s.gc.record_backward(&ctx, &mut enc)?;
        let mut out = MinibatchOut {
            surrogate: vec![
                0.0;
                if x.actor.is_some() {
                    SURROGATE_STATS * agents
                } else {
                    0
                }
            ],
            value_sq: vec![0.0; agents],
        };
        {
            let mut nets: Vec<(&GpuNet, &mut [f32])> = Vec::new();
            let mut extra: Vec<(&wgpu::Buffer, &mut Vec<f32>)> = Vec::new();
            if x.actor.is_some() {
                nets.push((&s.ga, actor_grads));
                extra.push((&s.stats, &mut out.surrogate));
            }
            nets.push((&s.gc, critic_grads));
            extra.push((&s.sq, &mut out.value_sq));
            read_nets_and(&ctx, enc, &mut nets, &mut extra, &mut t)?;
        }
        add_transfers(&mut t, before, s.ga.transfers);
        add_transfers(&mut t, before_c, s.gc.transfers);
        self.transfers += t;
        Ok(out)
    }

    /// The rollout policy's means `mu_old` `[R, 2]` on `obs` and the value function's
    /// predictions on `value_obs` (`obs` where `None`) `[R]` and on `last` (the value
    /// function's observations after the last slot) `[envs]`, in one submission and one
    /// readback.
    #[allow(clippy::too_many_arguments)]
    pub fn rollout_values(
        &mut self,
        nets: (&Net, &Net),
        (actor, critic): (&[f32], &[f32]),
        obs: ObsRef<'_, f32>,
        value_obs: Option<ObsRef<'_, f32>>,
        last: ObsRef<'_, f32>,
        (mu, v, v_last): (&mut Vec<f32>, &mut Vec<f32>, &mut Vec<f32>),
    ) -> Result<(), GpuError> {
        let ctx = self.ctx.clone();
        let key = (obs.envs, last.envs);
        if self.roll.as_ref().map(|r| r.key) != Some(key) {
            self.too_big(nets, obs.envs.max(last.envs))?;
        }
        let r = Rollout::ensure(&mut self.roll, &ctx, nets, key)?;
        let mut t = Transfers::default();
        r.run(
            &ctx,
            nets,
            (actor, critic),
            (obs, value_obs, last),
            (mu, v, v_last),
            &mut t,
        )?;
        self.transfers += t;
        Ok(())
    }
}
