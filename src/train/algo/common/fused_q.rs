//! A DDPG, TD3 or SAC update with its intermediate tensors kept on the device: the target actor's
//! actions are copied buffer to buffer into the target critic's action input (TD3: smoothed
//! there by `rollout_actions.wgsl` from noise drawn on the host, then copied to the second
//! target critic; SAC: the current actor's `mu(s') + sigma eps`, unclamped, the noise drawn on
//! the host from the CPU path's stream, the target `min(Q1', Q2') - alpha log pi` with the
//! entropy term summed on the host, and phase 2's action `mu(s) + sigma eps` alike, its `dL/da`
//! read back for the host's log-std gradient), the TD target and the MSE gradients are `nn_loss` kernels, the critics step
//! by `nn_adam` kernels, the policy's `dQ/da` is copied into the actor's output gradient, and
//! the update ends in one readback (one staging buffer, one map) of everything the host needs.
//!
//! The actor's gradient goes through the critic *after* its Adam step (as on the CPU,
//! `train::ddpg`), so the critic's optimiser decides the readbacks:
//! - [`FusedQ::update`], Adam on the device for the critics (`nn_adam.wgsl`): one submission
//!   and **one readback per update**: phase 1 (`a2 = mu'(s')`, `q2 = Q'(s', a2)`, `y = r + disc
//!   (1 - done) q2` (TD3: the smaller of two target critics), `q = Q(s, a)`, `dL/dq = 2 (q - y)
//!   / B`, critic backward; TD3's second critic alike), the critics' Adam steps on their flat
//!   parameters, the first critic's stepped parameters copied into its layers, phase 2 (`a =
//!   mu(s)`, `Q(s, a)`, `dL/dQ = -1 / B`, critic backward to `dQ/da`, actor backward; TD3+BC:
//!   `dL/dQ = -lambda / B` from `mean |Q|` by `td3bc_scale`, and `bc_grad` adds the BC term's
//!   `2 (mu - a) / B` to the actor's output gradient, `a` the replay's actions; the pre-tanh
//!   penalty: `pretanh_grad` adds its gradient after that; the anchor term: the pre-trained
//!   actor's forward on `s` first, `anchor_grad` before the other terms) when the
//!   actor steps (DDPG: every update; TD3: every `td3_policy_delay`), then the critics' new
//!   parameters, moments and clipped gradients, the actor gradient and the loss vectors in one
//!   staging buffer. The host keeps the authoritative state (it uploads the critics' parameters
//!   and moments each update and takes the stepped ones back); the actor's Adam step, the soft
//!   targets and the losses stay on the host.
//! - [`FusedQ::critic_pass`] then [`FusedQ::actor_pass`] (DDPG), Adam on the host: one
//!   readback per phase, for a critic whose Adam step is not the plain one (observation
//!   normalisation steps in another parametrisation, `agent::Slot::step`).
//!
//! The batch must fit one storage binding per buffer ([`FusedQ::fits`]); a larger one runs
//! through the per-pass path (`GpuPasses`, which cuts it into chunks). Every gradient is one
//! kernel's fixed-order sum over the batch: the same inputs give bit-identical results.

use crate::env::slot_state::SlotBatch;
use crate::env::Params;
use crate::gpu::buffers::{storage, submit_and_read, upload, Transfers};
use crate::gpu::env::{GpuEnv, Stage};
use crate::gpu::nn_adam::AdamGpu;
use crate::gpu::nn_loss::LossOp;
use crate::gpu::nn_net::GpuNet;
use crate::gpu::nn_passes::{add_transfers, max_chunk_envs};
use crate::gpu::rollout_actions::RolloutActions;
use crate::gpu::{GpuContext, GpuError};
use crate::nn::{Adam, Net, ObsRef};

/// The buffers of one batch size.
struct Batch {
    slots: usize,
    /// The critics read the global state (`UpdateInputs::global_q`).
    global: bool,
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
    /// Phase 1's `q`, kept while phase 2 runs the critic again.
    q_saved: wgpu::Buffer,
    /// The actor's parameters, flat, copied into `ga` after the target actor's forward.
    actor_flat: wgpu::Buffer,
    /// The critic's Adam step.
    adam: AdamGpu,
    td: LossOp,
    mse: LossOp,
    fill: LossOp,
    /// TD3's second critic and its target, else `None`.
    twin: Option<Twin>,
    /// TD3+BC's actor terms (`train.td3bc_alpha > 0`), else `None` (the plain `-mean Q`).
    bc: Option<Bc>,
    /// The pre-tanh penalty (`train.pretanh_penalty > 0`), else `None`.
    pretanh: Option<Pretanh>,
    /// The anchor term (`train.anchor_weight > 0` with an anchor), else `None`.
    anchor: Option<Anchor>,
    /// Phase 1 ran on the batch now on the device (phase 2 reads its observations).
    critic_done: bool,
    /// The observations of `s` (envs `0..S`) and `s'` (`S..2S`) built on the device from the
    /// sampled slots' states ([`BatchObs::Slots`]), made at the first such update.
    obs_env: Option<GpuEnv>,
    /// This update's observations are `obs_env`'s: phase 1 records the observe and the copies.
    from_slots: bool,
}

/// TD3's additions: the second critic and target critic, its MSE gradient, its Adam step, and
/// the target policy smoothing (`rollout_actions.wgsl`: `clamp(mu'(s') + eps, -1, 1)` in place
/// of the noise `eps`, drawn on the host, uploaded into the first target critic's actions).
struct Twin {
    gct2: GpuNet,
    gc2: GpuNet,
    mse2: LossOp,
    adam2: AdamGpu,
    /// Phase 1's `Q2(s, a)`.
    q2_saved: wgpu::Buffer,
    smooth: RolloutActions,
    /// SAC's additions, else `None`.
    sac: Option<SacBufs>,
}

/// TD3+BC's actor objective on the device: `td3bc_scale` writes the critic's `dL/dQ = -lambda /
/// B` in place of `fill`'s `-1 / B`, and `bc_grad` adds the BC term's `2 (mu - a) / B` to the
/// actor's output gradient, the replay's actions `a` saved from the critic's action input
/// before phase 2 overwrites it with `mu(s)`, and the squared errors read back for the log.
struct Bc {
    alpha: f32,
    act_saved: wgpu::Buffer,
    sq: wgpu::Buffer,
    scale: LossOp,
    grad: LossOp,
}

/// The pre-tanh penalty `beta mean |atanh(mu)|^2` on the device: `pretanh_grad` adds its
/// gradient to the actor's output gradient (after TD3+BC's term, the CPU path's order) and writes
/// each `atanh(mu)^2`, read back for the log.
struct Pretanh {
    beta: f32,
    sq: wgpu::Buffer,
    op: LossOp,
}

/// The anchor term `w mean l(mu(s), mu_0(s))` on the device: the pre-trained actor's
/// parameters `flat` (uploaded when they change, so once per run), its forward on `s` in `ga`
/// (then the actor's parameters copied back in from `actor_flat`) into `mu0`, and
/// `anchor_grad` adding its gradient to the actor's output gradient (before TD3+BC's term and the
/// penalty, the CPU path's order) and writing the loss terms `sq`, read back for the log.
struct Anchor {
    weight: f32,
    flat: wgpu::Buffer,
    /// What `flat` holds (empty before the first upload).
    uploaded: Vec<f32>,
    mu0: wgpu::Buffer,
    sq: wgpu::Buffer,
    op: LossOp,
}

/// SAC's buffers: the entropy term of the targets (`alpha log pi(a'|s')`, on the host from its
/// noise) and the policy's noise `sigma eps` for phase 2, added to `mu(s)` unclamped into the
/// critic's actions (`rollout_actions.wgsl`; the target actions alike, in `smooth`).
struct SacBufs {
    ent: wgpu::Buffer,
    noise: wgpu::Buffer,
    add: RolloutActions,
}

/// What a [`Batch`]'s buffers are sized for.
struct Shape<'a> {
    actor: &'a Net,
    critic: &'a Net,
    global: bool,
    slots: usize,
}

impl Shape<'_> {
    fn agents(&self) -> usize {
        self.slots * self.actor.cfg.n_uavs
    }
    /// Floats of one action column block, `[agents, out_dim]`.
    fn actions(&self) -> usize {
        self.agents() * self.actor.out_dim()
    }
}

fn bytes(n: usize) -> u64 {
    (n * 4) as u64
}

/// Phase 2's uploads: the actor's parameters `p` (unless SAC's phase-1 actor already holds
/// them), the anchor's parameters when they changed, SAC's policy noise (checked against the
/// batch's action count).
fn upload_phase2(
    ctx: &GpuContext,
    x: &UpdateInputs<'_>,
    p: &[f32],
    (actor_flat, anchor, sac): (&wgpu::Buffer, Option<&mut Anchor>, Option<&SacBufs>),
    t: &mut Transfers,
) -> Result<(), GpuError> {
    // SAC's phase-1 actor is the current one: its parameters are in `ga` already (and in
    // `actor_flat` too with the anchor, whose forward runs in `ga` first).
    let same_actor = x.twin.as_ref().is_some_and(|w| w.sac.is_some());
    if !same_actor || anchor.is_some() {
        upload(ctx, actor_flat, 0, p, t);
    }
    if let Some(a) = anchor {
        let Some((p0, _)) = x.anchor else {
            return Err(GpuError::Invalid {
                what: "fused update".into(),
                reason: "the anchor's parameters are missing".into(),
            });
        };
        if a.uploaded.as_slice() != p0 {
            upload(ctx, &a.flat, 0, p0, t);
            a.uploaded = p0.to_vec();
        }
    }
    let sac_noise = x.twin.as_ref().and_then(|w| w.sac.as_ref());
    if let (Some(s), Some(xs)) = (sac, sac_noise) {
        if xs.actor_noise.len() != s.add.count {
            return Err(GpuError::Invalid {
                what: "fused SAC batch".into(),
                reason: format!(
                    "{} policy noise values for {} actions",
                    xs.actor_noise.len(),
                    s.add.count
                ),
            });
        }
        upload(ctx, &s.noise, 0, xs.actor_noise, t);
    }
    Ok(())
}

impl Batch {
    /// Every buffer and kernel of one batch shape: the networks, the targets' and losses'
    /// buffers, and the optional twin (TD3, SAC), TD3+BC, pre-tanh and anchor parts.
    fn new(
        ctx: &GpuContext,
        s: &Shape<'_>,
        (twin, sac): (bool, bool),
        (td3bc, pretanh, anchor): (f32, f32, f32),
    ) -> Result<Self, GpuError> {
        let (actor, critic, global, slots) = (s.actor, s.critic, s.global, s.slots);
        let agents = s.agents();
        // Set-up traffic is not the updates' (as `GpuPasses` counts it).
        let t = &mut Transfers::default();
        let (ga, gct, gc) = (
            GpuNet::new(ctx, actor, slots)?,
            GpuNet::with_view(ctx, critic, slots, global)?,
            GpuNet::with_view(ctx, critic, slots, global)?,
        );
        let (r, disc, done, y) = (
            storage(ctx, "ddpg rewards", bytes(agents)),
            storage(ctx, "ddpg discounts", bytes(slots)),
            storage(ctx, "ddpg done", bytes(slots)),
            storage(ctx, "ddpg targets", bytes(agents)),
        );
        let q_saved = storage(ctx, "ddpg q", bytes(agents));
        let actor_flat = storage(ctx, "ddpg actor params", bytes(actor.num_params()));
        let adam = AdamGpu::new(ctx, critic.num_params())?;
        let n = actor.cfg.n_uavs;
        let twin = match twin {
            true => Some(Twin::new(ctx, s, (&ga, &gct, &gc), &y, sac, t)?),
            false => None,
        };
        let td = LossOp::td_target(
            ctx,
            gct.out_buffer(),
            twin.as_ref().map(|w| w.gct2.out_buffer()),
            &r,
            &disc,
            &done,
            (
                &y,
                twin.as_ref().and_then(|w| w.sac.as_ref()).map(|s| &s.ent),
            ),
            (agents, n),
            t,
        )?;
        let mse = LossOp::mse_grad(ctx, gc.out_buffer(), &y, gc.d_out_buffer(), agents, t)?;
        let fill = LossOp::fill(ctx, gc.d_out_buffer(), agents, -1.0 / agents as f32, t)?;
        let bc = match td3bc > 0.0 {
            true => Some(Bc::new(ctx, s, (&ga, &gc), td3bc, t)?),
            false => None,
        };
        let pretanh = match pretanh > 0.0 {
            true => Some(Pretanh::new(ctx, s, &ga, pretanh, t)?),
            false => None,
        };
        let anchor = match anchor > 0.0 {
            true => Some(Anchor::new(ctx, s, &ga, anchor, t)?),
            false => None,
        };
        Ok(Batch {
            global,
            slots,
            ga,
            gct,
            gc,
            r,
            disc,
            done,
            y,
            q_saved,
            actor_flat,
            adam,
            td,
            mse,
            fill,
            twin,
            bc,
            pretanh,
            anchor,
            critic_done: false,
            obs_env: None,
            from_slots: false,
        })
    }
}

impl Twin {
    /// The second critic and its target (TD3, SAC), its loss and Adam, the target policy's
    /// smoothing (TD3) and, for SAC, the policy's noise and entropy buffers.
    fn new(
        ctx: &GpuContext,
        s: &Shape<'_>,
        (ga, gct, gc): (&GpuNet, &GpuNet, &GpuNet),
        y: &wgpu::Buffer,
        sac: bool,
        t: &mut Transfers,
    ) -> Result<Self, GpuError> {
        let (critic, slots, global) = (s.critic, s.slots, s.global);
        let agents = s.agents();
        let (gct2, gc2) = (
            GpuNet::with_view(ctx, critic, slots, global)?,
            GpuNet::with_view(ctx, critic, slots, global)?,
        );
        let (o, d) = (gc2.out_buffer(), gc2.d_out_buffer());
        let count = s.actions();
        let sac = match sac {
            true => {
                let noise = storage(ctx, "sac policy noise", bytes(count));
                Some(SacBufs {
                    ent: storage(ctx, "sac entropy", bytes(agents)),
                    add: RolloutActions::new(
                        ctx,
                        ga.out_buffer(),
                        gc.act_buffer(),
                        count,
                        false,
                        t,
                    )?,
                    noise,
                })
            }
            false => None,
        };
        Ok(Twin {
            mse2: LossOp::mse_grad(ctx, o, y, d, agents, t)?,
            adam2: AdamGpu::new(ctx, critic.num_params())?,
            q2_saved: storage(ctx, "td3 q2", bytes(agents)),
            smooth: RolloutActions::new(
                ctx,
                ga.out_buffer(),
                gct.act_buffer(),
                count,
                sac.is_none(),
                t,
            )?,
            sac,
            gct2,
            gc2,
        })
    }
}

impl Bc {
    /// TD3+BC's scale of the critic's gradient and its behaviour-cloning gradient, at `alpha`.
    fn new(
        ctx: &GpuContext,
        s: &Shape<'_>,
        (ga, gc): (&GpuNet, &GpuNet),
        alpha: f32,
        t: &mut Transfers,
    ) -> Result<Self, GpuError> {
        let (agents, width) = (s.agents(), s.actor.out_dim());
        let act_saved = storage(ctx, "td3bc actions", gc.act_buffer().size());
        let sq = storage(ctx, "td3bc squared errors", bytes(agents * width));
        Ok(Bc {
            alpha,
            scale: LossOp::td3bc_scale(ctx, gc.out_buffer(), gc.d_out_buffer(), agents, alpha, t)?,
            grad: LossOp::bc_grad(
                ctx,
                ga.out_buffer(),
                &act_saved,
                ga.d_out_buffer(),
                &sq,
                (agents, width),
                t,
            )?,
            act_saved,
            sq,
        })
    }
}

impl Pretanh {
    /// The pre-tanh penalty's gradient at weight `beta`.
    fn new(
        ctx: &GpuContext,
        s: &Shape<'_>,
        ga: &GpuNet,
        beta: f32,
        t: &mut Transfers,
    ) -> Result<Self, GpuError> {
        let (agents, width) = (s.agents(), s.actor.out_dim());
        let sq = storage(ctx, "pre-tanh squares", bytes(agents * width));
        let g = ga.d_out_buffer();
        let op = LossOp::pretanh_grad(ctx, ga.out_buffer(), (g, &sq), (agents, width), beta, t)?;
        Ok(Pretanh { beta, sq, op })
    }
}

impl Anchor {
    /// The anchor term's gradient (the fine-tuning actor's pull to its start) at `weight`.
    fn new(
        ctx: &GpuContext,
        s: &Shape<'_>,
        ga: &GpuNet,
        weight: f32,
        t: &mut Transfers,
    ) -> Result<Self, GpuError> {
        let (agents, width) = (s.agents(), s.actor.out_dim());
        let mu0 = storage(ctx, "anchor means", bytes(agents * width));
        let sq = storage(ctx, "anchor loss terms", bytes(agents * width));
        let op = LossOp::anchor_grad(
            ctx,
            (ga.out_buffer(), &mu0),
            (ga.d_out_buffer(), &sq),
            (agents, width),
            weight,
            t,
        )?;
        Ok(Anchor {
            weight,
            flat: storage(ctx, "anchor params", bytes(s.actor.num_params())),
            uploaded: Vec::new(),
            mu0,
            sq,
            op,
        })
    }
}

/// The device state of fused DDPG / TD3 updates, built at the first batch (and again if its size
/// changes); counts its traffic as `GpuPasses` does.
pub struct FusedQ {
    ctx: GpuContext,
    cur: Option<Batch>,
    /// Host <-> device traffic of the fused updates.
    pub transfers: Transfers,
    /// The critics' Adam step on the device ([`FusedQ::update`]; the default). `false`: on the
    /// host between [`FusedQ::critic_pass`] and [`FusedQ::actor_pass`] (DDPG only; TD3 then
    /// runs pass by pass), for measuring the one against the other (`benches/gpu_update.rs`).
    pub device_adam: bool,
    /// Build the minibatch observations on the device from the sampled slots' compact states
    /// where the update allows it (the default; `train::algo::common::offpolicy::device_obs_applies`). `false`:
    /// always from the host's observations (for measuring the one against the other).
    pub device_obs: bool,
    /// Updates whose observations were built on the device ([`BatchObs::Slots`]).
    pub device_obs_updates: u64,
}

/// Where an update's observations come from.
// Two borrowed views against two references, built once per update: boxing would only add an
// allocation.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy)]
pub enum BatchObs<'a> {
    /// Built on the host (`train::replay::Replay::build_obs`) and uploaded: `s` and `s'`.
    Host {
        obs: ObsRef<'a, f32>,
        next: ObsRef<'a, f32>,
    },
    /// The compact states of `s` (envs `0..S`) and `s'` (envs `S..2S`,
    /// `train::replay::Replay::slot_batch`), uploaded and observed on the device by the env's
    /// `observe_env` (a [`GpuEnv::replay_batch`] of `2 S` envs of `params`' scenario).
    Slots {
        states: &'a SlotBatch,
        params: &'a Params,
    },
}

impl BatchObs<'_> {
    /// Slots (envs) in the batch.
    pub fn slots(&self) -> usize {
        match self {
            BatchObs::Host { obs, .. } => obs.envs,
            BatchObs::Slots { states, .. } => states.envs / 2,
        }
    }
}

/// The host's side of one update: parameters, networks and the batch.
pub struct UpdateInputs<'a> {
    /// The target actor's, the target critic's and the critic's parameters.
    pub params: (&'a [f32], &'a [f32], &'a [f32]),
    /// The actor and critic networks (shapes; the targets have the same).
    pub nets: (&'a Net, &'a Net),
    /// The critics read the global state (`train.central_value` with DDPG / TD3 / SAC:
    /// `Slot::global_q`), the actor its local observation, from the same buffers.
    pub global_q: bool,
    /// States `s` and next states `s'` of the batch's slots.
    pub obs: BatchObs<'a>,
    /// Replay actions and rewards per agent, bootstrap discounts and done flags per slot.
    pub act: &'a [f32],
    pub rew: &'a [f32],
    pub disc: &'a [f32],
    pub done: &'a [f32],
    /// TD3's second critic, else `None`.
    pub twin: Option<TwinInputs<'a>>,
    /// TD3+BC's alpha (`train.td3bc_alpha`; DDPG / TD3 only): > 0 takes its actor objective,
    /// 0 the plain `-mean Q`.
    pub td3bc_alpha: f32,
    /// The pre-tanh penalty's beta (`train.pretanh_penalty`; DDPG / TD3 only), 0 = none.
    pub pretanh_penalty: f32,
    /// The anchor term: the pre-trained actor's parameters and the weight
    /// (`train.anchor_weight` > 0), else `None`.
    pub anchor: Option<(&'a [f32], f32)>,
}

/// TD3's inputs besides DDPG's.
pub struct TwinInputs<'a> {
    /// The second target critic's and critic's parameters.
    pub critic_target: &'a [f32],
    pub critic: &'a [f32],
    /// The target policy smoothing noise `[B, 2]`, clipped, drawn on the host (SAC: the
    /// policy's `sigma eps` at `s'`, unclipped, added to `mu(s')` unclamped).
    pub noise: &'a [f32],
    /// SAC's inputs, else `None` (TD3).
    pub sac: Option<SacInputs<'a>>,
}

/// SAC's inputs besides TD3's: the phase-1 actor is the current one (`params.0` holds its
/// parameters), not a target.
pub struct SacInputs<'a> {
    /// `alpha log pi(a'|s')` per agent `[B]`, subtracted from the smaller target Q.
    pub entropy: &'a [f32],
    /// The policy's `sigma eps` at `s` `[B, 2]` for phase 2 (the actor's step).
    pub actor_noise: &'a [f32],
}

/// What phase 1 reads back besides the critic gradient.
pub struct CriticOut {
    /// `Q(s, a)` `[B]`.
    pub q: Vec<f32>,
    /// The TD targets `[B]`.
    pub y: Vec<f32>,
}

impl UpdateInputs<'_> {
    /// `(td3bc_alpha, pretanh_penalty, anchor weight)`, 0 = off.
    fn objective(&self) -> (f32, f32, f32) {
        let w = self.anchor.map_or(0.0, |a| a.1);
        (self.td3bc_alpha, self.pretanh_penalty, w)
    }
}

impl FusedQ {
    pub fn new(ctx: &GpuContext) -> Self {
        Self {
            ctx: ctx.clone(),
            cur: None,
            transfers: Transfers::default(),
            device_adam: true,
            device_obs: true,
            device_obs_updates: 0,
        }
    }

    /// Whether a batch of `slots` envs of `actor` and `critic` fits the device in one piece.
    pub fn fits(&self, actor: &Net, critic: &Net, slots: usize) -> bool {
        let lim = self.ctx.limits.max_storage_buffer_binding_size;
        slots <= max_chunk_envs(actor, lim).min(max_chunk_envs(critic, lim))
    }

    fn batch(
        &mut self,
        (actor, critic): (&Net, &Net),
        global: bool,
        slots: usize,
        (twin, sac): (bool, bool),
        (td3bc, pretanh, anchor): (f32, f32, f32),
    ) -> Result<&mut Batch, GpuError> {
        // TD3+BC's alpha, the penalty's beta and the anchor's weight are baked into their
        // kernels' uniforms: a new value, a new batch.
        let on = |a: f32| (a > 0.0).then_some(a.to_bits());
        let key = |b: &Batch| {
            let w = b.twin.as_ref();
            let sac = w.is_some_and(|w| w.sac.is_some());
            let bc = b.bc.as_ref().map(|c| c.alpha.to_bits());
            (
                b.slots,
                b.global,
                w.is_some(),
                sac,
                bc,
                b.pretanh.as_ref().map(|c| c.beta.to_bits()),
                b.anchor.as_ref().map(|c| c.weight.to_bits()),
            )
        };
        let want = (slots, global, twin, sac, on(td3bc), on(pretanh), on(anchor));
        if self.cur.as_ref().map(key) != Some(want) {
            if sac && (td3bc > 0.0 || pretanh > 0.0) {
                return Err(GpuError::Invalid {
                    what: "fused SAC update".into(),
                    reason: "TD3+BC and the pre-tanh penalty are DDPG's and TD3's".into(),
                });
            }
            if !self.fits(actor, critic, slots) {
                return Err(GpuError::Invalid {
                    what: "fused DDPG update".into(),
                    reason: format!("a batch of {slots} slots exceeds one storage binding"),
                });
            }
            let shape = Shape {
                actor,
                critic,
                global,
                slots,
            };
            self.cur = Some(Batch::new(
                &self.ctx,
                &shape,
                (twin, sac),
                (td3bc, pretanh, anchor),
            )?);
        }
        self.cur
            .as_mut()
            .ok_or_else(|| GpuError::Wgpu("fused DDPG state missing".into()))
    }

    /// Phase 1 (see the module doc): writes the critic gradient into `grads` (summed over the
    /// batch) and returns `q` and `y`.
    pub fn critic_pass(
        &mut self,
        x: &UpdateInputs<'_>,
        grads: &mut [f32],
    ) -> Result<CriticOut, GpuError> {
        let ctx = self.ctx.clone();
        if x.twin.is_some() {
            return Err(GpuError::Invalid {
                what: "fused critic pass".into(),
                reason: "twin critics step on the device only (FusedQ::update)".into(),
            });
        }
        let b = self.batch(
            x.nets,
            x.global_q,
            x.obs.slots(),
            (false, false),
            x.objective(),
        )?;
        let agents = b.ga.b;
        b.critic_done = false;
        b.ensure_obs_env(&ctx, x)?;
        let before = net_transfers(b);
        let mut t = Transfers::default();
        b.upload_phase1(&ctx, x, &mut t)?;
        let on_device = u64::from(b.from_slots);
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        b.record_phase1(&ctx, &mut enc)?;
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
        self.device_obs_updates += on_device;
        Ok(out)
    }

    /// Phase 2 (see the module doc) on the batch of the last [`FusedQ::critic_pass`], at the
    /// actor's and the (stepped) critic's parameters: writes the actor gradient into `grads`
    /// and returns `Q(s, mu(s))` `[B]` and the actor terms' squares ([`ActorSquares`]).
    pub fn actor_pass(
        &mut self,
        (actor, critic): (&[f32], &[f32]),
        grads: &mut [f32],
    ) -> Result<(Vec<f32>, ActorSquares), GpuError> {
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
        if b.anchor.is_some() {
            return Err(GpuError::Invalid {
                what: "fused DDPG actor pass".into(),
                reason: "the anchor term is fused with the device's Adam only (FusedQ::update)"
                    .into(),
            });
        }
        b.critic_done = false;
        let before = net_transfers(b);
        let mut t = Transfers::default();
        b.ga.upload_params(&ctx, actor)?;
        b.gc.upload_params(&ctx, critic)?;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        b.record_phase2(&ctx, &mut enc)?;
        let mut q = vec![0.0; b.gc.b];
        let mut sq = b.squares();
        let mut extra = vec![(b.gc.out_buffer(), &mut q)];
        b.read_squares(&mut sq, &mut extra);
        read_grads_and(&ctx, enc, &b.ga, grads, &mut extra, &mut t)?;
        let after = net_transfers(b);
        self.add(t, before, after);
        Ok((q, sq))
    }

    /// One whole update in one submission and one readback (see the module doc), the critic
    /// stepped by Adam on the device from the host state `critic_adam` (its step count is the
    /// host's to advance); `actor = Some((parameters, gradient))` also runs phase 2 and writes
    /// the actor gradient there, `None` the critic alone (the actor-delay phase, TD3's delayed
    /// updates). Writes the critic's stepped state into `critic_out` (TD3: the second critic's,
    /// from `twin_state`'s Adam state, into its `CriticState`).
    pub fn update(
        &mut self,
        x: &UpdateInputs<'_>,
        critic_adam: &Adam<f32>,
        actor: Option<(&[f32], &mut [f32])>,
        critic_out: &mut CriticState,
        twin_state: Option<(&Adam<f32>, &mut CriticState)>,
    ) -> Result<FusedOut, GpuError> {
        let ctx = self.ctx.clone();
        let sac = x.twin.as_ref().is_some_and(|w| w.sac.is_some());
        let b = self.batch(
            x.nets,
            x.global_q,
            x.obs.slots(),
            (x.twin.is_some(), sac),
            x.objective(),
        )?;
        b.critic_done = false;
        b.ensure_obs_env(&ctx, x)?;
        let before = net_transfers(b);
        let mut t = Transfers::default();
        b.upload_phase1(&ctx, x, &mut t)?;
        let on_device = u64::from(b.from_slots);
        b.adam.upload_state(&ctx, critic_adam, x.params.2, &mut t)?;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        b.record_phase1(&ctx, &mut enc)?;
        let qb = b.q_saved.size();
        enc.copy_buffer_to_buffer(b.gc.out_buffer(), 0, &b.q_saved, 0, qb);
        b.gc.record_grads_into(&mut enc, &b.adam.g);
        b.adam.record(&ctx, &mut enc)?;
        let n = b.gc.b;
        let mut out = FusedOut {
            q: vec![0.0; n],
            y: vec![0.0; n],
            q2: None,
            q_actor: None,
            d_act: None,
            squares: ActorSquares::default(),
        };
        let mut q2 = vec![0.0; n];
        let mut twin_parts: Vec<(&wgpu::Buffer, &mut Vec<f32>)> = Vec::new();
        match (&b.twin, x.twin.as_ref(), twin_state) {
            (Some(w), Some(xt), Some((adam2, c2))) => {
                w.adam2.upload_state(&ctx, adam2, xt.critic, &mut t)?;
                enc.copy_buffer_to_buffer(w.gc2.out_buffer(), 0, &w.q2_saved, 0, qb);
                w.gc2.record_grads_into(&mut enc, &w.adam2.g);
                w.adam2.record(&ctx, &mut enc)?;
                c2.resize(w.adam2.n);
                twin_parts.push((&w.q2_saved, &mut q2));
                twin_parts.push((&w.adam2.p, &mut c2.p));
                twin_parts.push((&w.adam2.m, &mut c2.m));
                twin_parts.push((&w.adam2.v, &mut c2.v));
                twin_parts.push((&w.adam2.g, &mut c2.grads));
            }
            (None, None, None) => {}
            _ => {
                return Err(GpuError::Invalid {
                    what: "fused update".into(),
                    reason: "the second critic's inputs, state and buffers must come together"
                        .into(),
                })
            }
        }
        critic_out.resize(b.adam.n);
        let mut extra: Vec<(&wgpu::Buffer, &mut Vec<f32>)> = vec![
            (&b.q_saved, &mut out.q),
            (&b.y, &mut out.y),
            (&b.adam.p, &mut critic_out.p),
            (&b.adam.m, &mut critic_out.m),
            (&b.adam.v, &mut critic_out.v),
            (&b.adam.g, &mut critic_out.grads),
        ];
        let twin = !twin_parts.is_empty();
        extra.append(&mut twin_parts);
        let mut q_actor = vec![0.0; n];
        let mut d_act = vec![0.0; (b.gc.d_act_buffer().size() / 4) as usize];
        let mut squares = b.squares();
        match actor {
            Some((p, grads)) => {
                let sac_bufs = b.twin.as_ref().and_then(|w| w.sac.as_ref());
                let bufs = (&b.actor_flat, b.anchor.as_mut(), sac_bufs);
                upload_phase2(&ctx, x, p, bufs, &mut t)?;
                // SAC's phase-1 actor is the current one: its parameters are in `ga` already.
                let same_actor = sac;
                if !same_actor {
                    b.ga.record_params_from(&mut enc, &b.actor_flat);
                }
                b.gc.record_params_from(&mut enc, &b.adam.p);
                b.record_phase2(&ctx, &mut enc)?;
                extra.push((b.gc.out_buffer(), &mut q_actor));
                if sac {
                    extra.push((b.gc.d_act_buffer(), &mut d_act));
                }
                b.read_squares(&mut squares, &mut extra);
                read_grads_and(&ctx, enc, &b.ga, grads, &mut extra, &mut t)?;
                out.q_actor = Some(q_actor);
                if sac {
                    out.d_act = Some(d_act);
                }
                out.squares = squares;
            }
            None => read_parts(&ctx, enc, &mut [], &mut extra, &mut t)?,
        }
        if twin {
            out.q2 = Some(q2);
        }
        let after = net_transfers(b);
        self.add(t, before, after);
        self.device_obs_updates += on_device;
        Ok(out)
    }

    /// The update's own traffic `own` and its networks' uploads between `before` and `after`.
    fn add(&mut self, own: Transfers, before: Transfers, after: Transfers) {
        self.transfers += own;
        add_transfers(&mut self.transfers, before, after);
    }
}

/// What [`FusedQ::update`] reads back besides the actor gradient.
pub struct FusedOut {
    /// `Q(s, a)` and the TD targets `[B]`.
    pub q: Vec<f32>,
    pub y: Vec<f32>,
    /// TD3's `Q2(s, a)` `[B]`.
    pub q2: Option<Vec<f32>>,
    /// `Q(s, mu(s))` at the stepped critic `[B]` (with the actor; SAC: `Q(s, mu(s) + sigma
    /// eps)`).
    pub q_actor: Option<Vec<f32>>,
    /// SAC with the actor: `dL/da` of the actor loss through the stepped critic `[B, 2]` (the
    /// host's log-std gradient).
    pub d_act: Option<Vec<f32>>,
    /// With the actor: the per-entry terms of TD3+BC, the pre-tanh penalty and the anchor.
    pub squares: ActorSquares,
}

/// The per-entry squares (loss terms) of the actor's extra terms `[B, 2]`, read back with the
/// actor gradient (the host sums them for `losses/anchor`: `train::algo::common::offpolicy::fused_anchor`).
#[derive(Debug, Default)]
pub struct ActorSquares {
    /// TD3+BC's `(mu(s) - a)^2`.
    pub bc: Option<Vec<f32>>,
    /// The pre-tanh penalty's `atanh(mu(s))^2`.
    pub pretanh: Option<Vec<f32>>,
    /// The anchor term's loss terms `l(mu(s), mu_0(s))` per entry.
    pub anchor: Option<Vec<f32>>,
}

/// The critic's state after the device's Adam step: parameters, moments and the clipped
/// gradient (`agent::Slot::grads` after a host step).
#[derive(Debug, Default)]
pub struct CriticState {
    pub p: Vec<f32>,
    pub m: Vec<f32>,
    pub v: Vec<f32>,
    pub grads: Vec<f32>,
}

impl CriticState {
    /// Every vector at `n` entries, for a readback of a critic of `n` parameters.
    fn resize(&mut self, n: usize) {
        for v in [&mut self.p, &mut self.m, &mut self.v, &mut self.grads] {
            v.resize(n, 0.0);
        }
    }
}

impl Batch {
    /// SAC's buffers, if this batch is SAC's.
    fn sac(&self) -> Option<&SacBufs> {
        self.twin.as_ref().and_then(|w| w.sac.as_ref())
    }

    /// Destinations for the actor terms' squares this batch computes.
    fn squares(&self) -> ActorSquares {
        let len = |b: &wgpu::Buffer| vec![0.0; (b.size() / 4) as usize];
        ActorSquares {
            bc: self.bc.as_ref().map(|c| len(&c.sq)),
            pretanh: self.pretanh.as_ref().map(|c| len(&c.sq)),
            anchor: self.anchor.as_ref().map(|c| len(&c.sq)),
        }
    }

    /// Adds the actor terms' squares to the readback list `extra`.
    fn read_squares<'a>(
        &'a self,
        sq: &'a mut ActorSquares,
        extra: &mut Vec<(&'a wgpu::Buffer, &'a mut Vec<f32>)>,
    ) {
        if let (Some(c), Some(v)) = (&self.bc, sq.bc.as_mut()) {
            extra.push((&c.sq, v));
        }
        if let (Some(c), Some(v)) = (&self.pretanh, sq.pretanh.as_mut()) {
            extra.push((&c.sq, v));
        }
        if let (Some(c), Some(v)) = (&self.anchor, sq.anchor.as_mut()) {
            extra.push((&c.sq, v));
        }
    }

    /// Phase 1's uploads: the target actor's, target critic's and critic's parameters, `s'`
    /// for the target actor, `(s, a)` for the critic, rewards, discounts and done flags.
    fn upload_phase1(
        &mut self,
        ctx: &GpuContext,
        x: &UpdateInputs<'_>,
        t: &mut Transfers,
    ) -> Result<(), GpuError> {
        let (actor_target, critic_target, critic) = x.params;
        let act = x.act;
        let (rew, disc, done) = (x.rew, x.disc, x.done);
        let (slots, agents) = (self.slots, self.ga.b);
        let next_envs = match x.obs {
            BatchObs::Host { obs, next } => (obs.envs == slots).then_some(next.envs),
            BatchObs::Slots { states, .. } => Some(states.envs.saturating_sub(slots)),
        };
        if next_envs != Some(slots)
            || rew.len() != agents
            || disc.len() != slots
            || done.len() != slots
        {
            return Err(GpuError::Invalid {
                what: "fused DDPG batch".into(),
                reason: format!(
                    "{} rewards, {} discounts, {} done flags, {} states for {slots} slots of {agents} agents",
                    rew.len(),
                    disc.len(),
                    done.len(),
                    match x.obs {
                        BatchObs::Host { obs, next } => format!("{} + {}", obs.envs, next.envs),
                        BatchObs::Slots { states, .. } => format!("{} (s and s')", states.envs),
                    }
                ),
            });
        }
        self.ga.upload_params(ctx, actor_target)?;
        self.gct.upload_params(ctx, critic_target)?;
        self.gc.upload_params(ctx, critic)?;
        match (x.obs, self.obs_env.as_mut()) {
            (BatchObs::Host { obs, next }, _) => {
                self.ga.upload_obs(ctx, next, None)?;
                self.gc.upload_obs(ctx, obs, Some(act))?;
                self.from_slots = false;
            }
            (BatchObs::Slots { states, .. }, Some(env)) => {
                env.upload_slots(states)?;
                self.gc.upload_act(ctx, act)?;
                self.from_slots = true;
            }
            (BatchObs::Slots { .. }, None) => {
                return Err(GpuError::Invalid {
                    what: "fused update observations".into(),
                    reason: "the device observation batch is missing".into(),
                })
            }
        }
        upload(ctx, &self.r, 0, rew, t);
        upload(ctx, &self.disc, 0, disc, t);
        upload(ctx, &self.done, 0, done, t);
        if let (Some(w), Some(xt)) = (self.twin.as_mut(), x.twin.as_ref()) {
            if xt.noise.len() != self.gct.b * self.gct.net.act_in() {
                return Err(GpuError::Invalid {
                    what: "fused TD3 batch".into(),
                    reason: format!("{} noise values for {agents} agents", xt.noise.len()),
                });
            }
            w.gct2.upload_params(ctx, xt.critic_target)?;
            w.gc2.upload_params(ctx, xt.critic)?;
            // The noise goes where the smoothed target actions will be.
            upload(ctx, self.gct.act_buffer(), 0, xt.noise, t);
            match (&w.sac, &xt.sac) {
                (Some(s), Some(xs)) if xs.entropy.len() == agents => {
                    upload(ctx, &s.ent, 0, xs.entropy, t)
                }
                (None, None) => {}
                _ => {
                    return Err(GpuError::Invalid {
                        what: "fused SAC batch".into(),
                        reason: format!(
                        "the entropy term must come with SAC's buffers, one per agent ({agents})"
                    ),
                    })
                }
            }
        }
        Ok(())
    }

    /// For [`BatchObs::Slots`], the device observation batch of `2 S` envs (made once per
    /// batch size: set-up, not an update's traffic), its buffers checked against the networks'
    /// inputs.
    fn ensure_obs_env(&mut self, ctx: &GpuContext, x: &UpdateInputs<'_>) -> Result<(), GpuError> {
        let BatchObs::Slots { params, .. } = x.obs else {
            return Ok(());
        };
        if self.obs_env.is_some() {
            return Ok(());
        }
        let mut env = GpuEnv::replay_batch(ctx, &params.cfg, 2 * self.slots)?;
        env.prepare_observe()?;
        let bufs = env
            .obs_buffers()
            .ok_or_else(|| GpuError::Wgpu("replay batch observations missing".into()))?;
        self.gc.check_obs_window(bufs, 0)?;
        self.ga.check_obs_window(bufs, self.slots)?;
        self.obs_env = Some(env);
        Ok(())
    }

    /// Records phase 1: (with [`BatchObs::Slots`]) the observations of `s` and `s'` on the
    /// device, copied into the critic's and the actor's inputs, then the targets and the
    /// critic's forward and backward.
    fn record_phase1(
        &mut self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
    ) -> Result<(), GpuError> {
        if self.from_slots {
            let env = self
                .obs_env
                .as_mut()
                .ok_or_else(|| GpuError::Wgpu("replay batch missing".into()))?;
            env.record_stages(enc, &[Stage::Observe])?;
            let bufs = env
                .obs_buffers()
                .ok_or_else(|| GpuError::Wgpu("replay batch observations missing".into()))?;
            self.gc.record_obs_copy_at(enc, bufs, 0);
            self.ga.record_obs_copy_at(enc, bufs, self.slots);
        }
        self.ga.record_forward(ctx, enc)?;
        // The target critic reads the target actor's actions and states where they are.
        self.gct.record_obs_from(enc, &self.ga)?;
        let ab = self.gct.act_buffer().size();
        match &self.twin {
            None => {
                enc.copy_buffer_to_buffer(self.ga.out_buffer(), 0, self.gct.act_buffer(), 0, ab)
            }
            Some(w) => {
                {
                    let mut pass = enc.begin_compute_pass(&Default::default());
                    w.smooth.record(ctx, &mut pass)?;
                }
                w.gct2.record_obs_from(enc, &self.ga)?;
                enc.copy_buffer_to_buffer(self.gct.act_buffer(), 0, w.gct2.act_buffer(), 0, ab);
            }
        }
        self.gct.record_forward(ctx, enc)?;
        if let Some(w) = &self.twin {
            w.gct2.record_forward(ctx, enc)?;
        }
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            self.td.record(ctx, &mut pass)?;
        }
        self.gc.record_forward(ctx, enc)?;
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            self.mse.record(ctx, &mut pass)?;
        }
        self.gc.record_backward(ctx, enc)?;
        if let Some(w) = &self.twin {
            w.gc2.record_obs_from(enc, &self.gc)?;
            let cb = w.gc2.act_buffer().size();
            enc.copy_buffer_to_buffer(self.gc.act_buffer(), 0, w.gc2.act_buffer(), 0, cb);
            w.gc2.record_forward(ctx, enc)?;
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                w.mse2.record(ctx, &mut pass)?;
            }
            w.gc2.record_backward(ctx, enc)?;
        }
        Ok(())
    }

    /// Records phase 2 at the parameters now in `ga` and `gc`: the actor on `s` (copied from
    /// the critic's inputs, which hold it since phase 1), the critic on `(s, mu(s))`, `dQ/da`
    /// into the actor's backward.
    fn record_phase2(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
    ) -> Result<(), GpuError> {
        self.ga.record_obs_from(enc, &self.gc)?;
        if let Some(a) = &self.anchor {
            // The pre-trained actor's means first (the actor's forward after it keeps the
            // activations its backward needs).
            self.ga.record_params_from(enc, &a.flat);
            self.ga.record_forward(ctx, enc)?;
            enc.copy_buffer_to_buffer(self.ga.out_buffer(), 0, &a.mu0, 0, a.mu0.size());
            self.ga.record_params_from(enc, &self.actor_flat);
        }
        self.ga.record_forward(ctx, enc)?;
        let ab = self.gc.act_buffer().size();
        if let Some(c) = &self.bc {
            // The replay's actions, still the critic's action input since phase 1.
            enc.copy_buffer_to_buffer(self.gc.act_buffer(), 0, &c.act_saved, 0, ab);
        }
        match self.sac() {
            None => enc.copy_buffer_to_buffer(self.ga.out_buffer(), 0, self.gc.act_buffer(), 0, ab),
            // SAC: `a = mu(s) + sigma eps`, the noise copied in, then the mean added.
            Some(s) => {
                let nb = s.noise.size();
                enc.copy_buffer_to_buffer(&s.noise, 0, self.gc.act_buffer(), 0, nb);
                let mut pass = enc.begin_compute_pass(&Default::default());
                s.add.record(ctx, &mut pass)?;
            }
        }
        self.gc.record_forward(ctx, enc)?;
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            match &self.bc {
                Some(c) => c.scale.record(ctx, &mut pass)?,
                None => self.fill.record(ctx, &mut pass)?,
            }
        }
        self.gc.record_backward(ctx, enc)?;
        let db = self.ga.d_out_buffer().size();
        enc.copy_buffer_to_buffer(self.gc.d_act_buffer(), 0, self.ga.d_out_buffer(), 0, db);
        // `mu(s)` is still the actor's output: the critic's backward does not touch it. The
        // terms in the CPU path's order (`offpolicy::actor_step`), a pass each.
        let terms = [
            self.anchor.as_ref().map(|c| &c.op),
            self.bc.as_ref().map(|c| &c.grad),
            self.pretanh.as_ref().map(|c| &c.op),
        ];
        for op in terms.into_iter().flatten() {
            let mut pass = enc.begin_compute_pass(&Default::default());
            op.record(ctx, &mut pass)?;
        }
        self.ga.record_backward(ctx, enc)
    }
}

/// The networks' transfer counters, summed.
fn net_transfers(b: &Batch) -> Transfers {
    let mut s = Transfers::default();
    let twin = b
        .twin
        .iter()
        .flat_map(|w| [w.gct2.transfers, w.gc2.transfers]);
    let env = b.obs_env.iter().map(|e| e.transfers());
    for t in [b.ga.transfers, b.gct.transfers, b.gc.transfers]
        .into_iter()
        .chain(twin)
        .chain(env)
    {
        s += t;
    }
    s
}

/// Submits `enc` and reads back `net`'s parameter gradient into `grads` (zeros where the net
/// has no gradient, `log_std`) and each `(buffer, destination)` of `extra` (as long as the
/// destination): one staging buffer, one map, counted as one readback in `t`.
fn read_grads_and(
    ctx: &GpuContext,
    enc: wgpu::CommandEncoder,
    net: &GpuNet,
    grads: &mut [f32],
    extra: &mut [(&wgpu::Buffer, &mut Vec<f32>)],
    t: &mut Transfers,
) -> Result<(), GpuError> {
    read_nets_and(ctx, enc, &mut [(net, grads)], extra, t)
}

/// [`read_grads_and`] for several networks: each `(net, grads)` pair's parameter gradient, then
/// `extra`, in one staging buffer, one map, one readback in `t`.
pub(crate) fn read_nets_and(
    ctx: &GpuContext,
    enc: wgpu::CommandEncoder,
    nets: &mut [(&GpuNet, &mut [f32])],
    extra: &mut [(&wgpu::Buffer, &mut Vec<f32>)],
    t: &mut Transfers,
) -> Result<(), GpuError> {
    for (net, grads) in nets.iter() {
        if grads.len() != net.net.num_params() {
            return Err(GpuError::Invalid {
                what: "fused update grads".into(),
                reason: format!("{} values, expected {}", grads.len(), net.net.num_params()),
            });
        }
    }
    let ranges: Vec<_> = nets.iter().map(|(net, _)| net.grad_parts()).collect();
    let mut tmp: Vec<Vec<Vec<f32>>> = ranges
        .iter()
        .map(|rs| rs.iter().map(|(_, r)| vec![0.0; r.len()]).collect())
        .collect();
    {
        let mut parts: Vec<(&wgpu::Buffer, &mut Vec<f32>)> = ranges
            .iter()
            .zip(tmp.iter_mut())
            .flat_map(|(rs, vs)| rs.iter().zip(vs.iter_mut()).map(|((buf, _), v)| (*buf, v)))
            .collect();
        read_parts(ctx, enc, &mut parts, extra, t)?;
    }
    for (((_, grads), rs), vs) in nets.iter_mut().zip(&ranges).zip(&tmp) {
        grads.fill(0.0);
        for ((_, r), v) in rs.iter().zip(vs) {
            grads[r.clone()].copy_from_slice(v);
        }
    }
    Ok(())
}

/// Submits `enc` with the readback of every `(buffer, destination)` of `a` then `b`: one
/// staging buffer, one map, one readback in `t`.
pub(crate) fn read_parts(
    ctx: &GpuContext,
    enc: wgpu::CommandEncoder,
    a: &mut [(&wgpu::Buffer, &mut Vec<f32>)],
    b: &mut [(&wgpu::Buffer, &mut Vec<f32>)],
    t: &mut Transfers,
) -> Result<(), GpuError> {
    let mut views: Vec<(&wgpu::Buffer, u64, &mut [u8])> = Vec::new();
    for (buf, v) in a.iter_mut() {
        views.push((&**buf, 0, bytemuck::cast_slice_mut(&mut v[..])));
    }
    for (buf, v) in b.iter_mut() {
        views.push((&**buf, 0, bytemuck::cast_slice_mut(&mut v[..])));
    }
    let bytes: usize = views.iter().map(|v| v.2.len()).sum();
    submit_and_read(ctx, enc, &mut views)?;
    t.readbacks += 1;
    t.readback_bytes += bytes as u64;
    t.submissions += 1;
    Ok(())
}
