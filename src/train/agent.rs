//! The learner's networks and optimiser state, shared by every algorithm: one actor (shared by all
//! UAVs), one or two Q critics or a value function, their target copies, Adam moments, and the
//! workspaces of the passes. The algorithms (`algo/ddpg/`, `td3/`, `sac/`, `trpo/`, `ppo/`) are functions
//! over this struct.

use crate::env::{ObsBatch, UAV_FEAT};
use crate::gpu::{GpuContext, GpuError, GpuPasses, Transfers};
use crate::nn::backend::ChunkLoss;
use crate::nn::{
    Adam, AdamConfig, Arch, Net, NetConfig, NetKind, NetPasses, NnError, ObsRef, Workspace, ACT_DIM,
};
use crate::train::algo::common::fused_q::FusedQ;
use crate::train::algo::ppo::device::FusedPpo;
use crate::train::algo::trpo::device::FusedTrpo;
use crate::train::algo::Critics;
use crate::train::normalize::{ObsFold, ObsNorm};
use crate::train::rng::SplitMix64;
use crate::train::{Algo, UpdateError};
use rand::RngCore;
use std::borrow::Cow;
use std::sync::{Arc, Mutex};

/// A network with its parameters, target copy, Adam state and workspace.
#[derive(Debug, Clone)]
pub struct Slot {
    pub net: Net,
    pub target_net: Net,
    pub p: Vec<f32>,
    pub target: Vec<f32>,
    pub adam: Adam<f32>,
    pub ws: Workspace<f32>,
    pub grads: Vec<f32>,
    /// A centralised value function: reads [`ObsBatch::globalized`] observations (PPO with
    /// `train.central_value`; the actor never does).
    pub global_obs: bool,
    /// The device passes of `net` and `target_net` (`--backend gpu`); `None`: the CPU's, in `ws`.
    pub dev: Option<DevPasses>,
    /// The observation normalisation folded into `net`'s input linears (`train.obs_norm`).
    pub fold: Option<ObsFold>,
    /// [`nbr_tokens`]' buffer, reused across passes (a critic with `nbr_actions`; else empty).
    nbr_buf: Vec<f32>,
}

/// A slot's device passes, shared so that a clone of the learner (the NaN guard's last good
/// state) keeps the device buffers instead of building them again.
#[derive(Clone)]
pub struct DevPasses(pub Arc<Mutex<GpuPasses>>);

impl std::fmt::Debug for DevPasses {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "DevPasses")
    }
}

/// A fused device update, shared like [`DevPasses`]: DDPG's, TD3's and SAC's
/// (`train::algo::common::fused_q`), or PPO's (`train::algo::ppo::device`).
pub struct FusedPasses<T = FusedQ>(pub Arc<Mutex<T>>);

impl<T> Clone for FusedPasses<T> {
    fn clone(&self) -> Self {
        Self(self.0.clone())
    }
}

impl<T> FusedPasses<T> {
    /// The device state, locked.
    pub fn lock(&self) -> std::sync::MutexGuard<'_, T> {
        // A panic while holding the lock leaves no half-updated host state behind it.
        self.0.lock().unwrap_or_else(|e| e.into_inner())
    }
}

impl<T> std::fmt::Debug for FusedPasses<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "FusedPasses")
    }
}

/// The neighbour tokens of a Q critic that reads its neighbours' actions
/// ([`NetConfig::nbr_actions`], `train.critic_nbr_actions`), into `out`: `obs.nbr_feat`
/// `[B, M, 5]` with each neighbour's action from `act` (`[B, 2]`, whole slots: agent `e N + j`
/// is UAV `j` of env `e`) appended, `[B, M, 7]`. Neighbour slot `s` of UAV `i` is UAV `j = s`
/// if `s < i`, else `s + 1` (docs/MODEL.md); N = 1's padding slot reads zeros. Returns false
/// (and leaves `out` alone) for every other network.
pub fn nbr_tokens(
    net: &Net,
    obs: &ObsBatch,
    act: Option<&[f32]>,
    out: &mut Vec<f32>,
) -> Result<bool, NnError> {
    if !net.cfg.nbr_actions {
        return Ok(false);
    }
    let (n, m) = (obs.n, crate::env::nbr_slots(obs.n));
    let b = obs.envs * n;
    let act = act.unwrap_or(&[]);
    let shape = |name, expected, got| NnError::Shape {
        name,
        expected,
        got,
    };
    if act.len() != b * ACT_DIM {
        return Err(shape(
            "actions (a critic reading its neighbours' actions)",
            b * ACT_DIM,
            act.len(),
        ));
    }
    if obs.nbr_feat.len() != b * m * UAV_FEAT {
        return Err(shape("nbr_feat", b * m * UAV_FEAT, obs.nbr_feat.len()));
    }
    let d = net.cfg.nbr_dim();
    out.clear();
    out.resize(b * m * d, 0.0);
    for (agent, tokens) in out.chunks_exact_mut(m * d).enumerate() {
        let (e, i) = (agent / n, agent % n);
        for (s, tok) in tokens.chunks_exact_mut(d).enumerate() {
            let src = (agent * m + s) * UAV_FEAT;
            tok[..UAV_FEAT].copy_from_slice(&obs.nbr_feat[src..src + UAV_FEAT]);
            if n > 1 {
                let j = if s < i { s } else { s + 1 };
                let a = (e * n + j) * ACT_DIM;
                tok[UAV_FEAT..].copy_from_slice(&act[a..a + ACT_DIM]);
            }
        }
    }
    Ok(true)
}

/// `obs` as `net`'s pass reads it, with `nbr` ([`nbr_tokens`]) as its neighbour tokens when
/// given.
fn obs_ref<'a>(net: &Net, obs: &'a ObsBatch, nbr: Option<&'a [f32]>) -> ObsRef<'a, f32> {
    let r: ObsRef<'a, f32> = obs.into();
    match nbr {
        Some(t) => ObsRef {
            nbr_feat: t,
            nbr_dim: net.cfg.nbr_dim(),
            ..r
        },
        None => r,
    }
}

/// Runs `f` on the passes of a slot: the device's when attached, else the CPU workspace.
fn with_passes<R>(
    dev: &Option<DevPasses>,
    ws: &mut Workspace<f32>,
    f: impl FnOnce(&mut dyn NetPasses) -> R,
) -> R {
    match dev {
        // A panic while holding the lock leaves no half-updated host state behind it.
        Some(d) => f(&mut *d.0.lock().unwrap_or_else(|e| e.into_inner())),
        None => f(ws),
    }
}

impl Slot {
    fn new(
        cfg: &NetConfig,
        kind: NetKind,
        prefix: &str,
        lr: f64,
        clip: f64,
        rng: &mut SplitMix64,
    ) -> Result<Self, NnError> {
        let net = Net::new(cfg, kind, prefix)?;
        let target_net = Net::new(cfg, kind, &format!("{prefix}_target"))?;
        let p: Vec<f32> = net.init_params(rng);
        let len = p.len();
        Ok(Self {
            target: p.clone(),
            net,
            target_net,
            p,
            adam: Adam::new(
                AdamConfig {
                    lr,
                    clip_norm: Some(clip),
                    ..AdamConfig::default()
                },
                len,
            ),
            ws: Workspace::new(),
            grads: vec![0.0; len],
            global_obs: false,
            dev: None,
            fold: None,
            nbr_buf: Vec::new(),
        })
    }

    /// This (freshly initialised) slot's network built from `cfg` instead, which widens some
    /// input linears (`nbr_actions`: the neighbour tokens' 5 -> 7 features, the mlp's flat
    /// input alike): every kept weight is this slot's, rescaled from `U(+-1/sqrt(in))` to
    /// `U(+-1/sqrt(in'))` with its layer's bias, and every new input column is drawn from
    /// `rng` with the same bound (Adam at `lr`, `clip` as [`Slot::new`]). Target = parameters.
    fn widened(
        &self,
        cfg: &NetConfig,
        (lr, clip): (f64, f64),
        rng: &mut SplitMix64,
    ) -> Result<Self, NnError> {
        let mut w = Slot::new(cfg, self.net.kind, &self.net.prefix, lr, clip, rng)?;
        let (m, nd) = (cfg.nbr_slots(), cfg.nbr_dim());
        // The old input column a new one reads (`None`: a neighbour's action, new).
        let old_col = |inp_old: usize, c: usize| -> Option<usize> {
            if inp_old == UAV_FEAT {
                return (c < UAV_FEAT).then_some(c);
            }
            let nbr_end = UAV_FEAT + nd * m;
            match c {
                c if c < UAV_FEAT => Some(c),
                c if c < nbr_end => {
                    let (slot, f) = ((c - UAV_FEAT) / nd, (c - UAV_FEAT) % nd);
                    (f < UAV_FEAT).then_some(UAV_FEAT + slot * UAV_FEAT + f)
                }
                c => Some(c - nbr_end + UAV_FEAT + UAV_FEAT * m),
            }
        };
        for e in &w.net.table.entries {
            let old = self
                .net
                .table
                .get(&e.name)
                .ok_or_else(|| NnError::Config(format!("no `{}` to widen", e.name)))?;
            let (src, dst) = (old.range(), e.range());
            if old.shape == e.shape {
                // A bias whose weight was widened is rescaled with it.
                let wname = e.name.strip_suffix(".bias").map(|n| format!("{n}.weight"));
                let widened_w = wname.and_then(|n| {
                    let (a, b) = (self.net.table.get(&n)?, w.net.table.get(&n)?);
                    (a.shape != b.shape).then(|| (a.shape[1], b.shape[1]))
                });
                let k = widened_w.map_or(1.0, |(a, b)| (a as f32 / b as f32).sqrt());
                for (d, &v) in w.p[dst].iter_mut().zip(&self.p[src]) {
                    *d = v * k;
                }
                continue;
            }
            let (out, inp_old, inp_new) = (e.shape[0], old.shape[1], e.shape[1]);
            let k = (inp_old as f32 / inp_new as f32).sqrt();
            for r in 0..out {
                for c in 0..inp_new {
                    if let Some(o) = old_col(inp_old, c) {
                        w.p[dst.start + r * inp_new + c] = self.p[src.start + r * inp_old + o] * k;
                    }
                }
            }
        }
        w.target.clone_from(&w.p);
        Ok(w)
    }

    /// `target <- tau p + (1 - tau) target`.
    pub fn soft_update(&mut self, tau: f32) {
        for (t, &p) in self.target.iter_mut().zip(&self.p) {
            *t += tau * (p - *t);
        }
    }

    /// The fold when the passes compute the normalisation explicitly ([`ObsFold::explicit`]).
    fn explicit(&self) -> Option<&ObsFold> {
        self.fold.as_ref().filter(|f| f.explicit)
    }

    /// What a pass of this slot's network reads for the raw-input parameters `params` and the
    /// raw observations `obs`: with an explicit fold `theta = to_theta(params)` and the
    /// normalised observations (the gradients the pass then gives are `d/dtheta`); else both as
    /// given. The fused device paths upload these too.
    pub fn pass_inputs<'a>(
        &self,
        params: &'a [f32],
        obs: &'a ObsBatch,
    ) -> (Cow<'a, [f32]>, Cow<'a, ObsBatch>) {
        (self.pass_params(params), self.pass_obs(obs))
    }

    /// Whether the passes read other parameters than the slot's (an explicit fold: they read
    /// `to_theta(p)` and give `d/dtheta`).
    pub fn folds_passes(&self) -> bool {
        self.explicit().is_some()
    }

    /// A gradient a pass gave (`d/dtheta` with an explicit fold) taken to the raw-input form
    /// `d/dp`, as [`Slot::backward_params`] does.
    pub fn pass_grads_to_params(&self, grads: &mut [f32]) {
        if let Some(f) = self.explicit() {
            f.grads_to_p(grads);
        }
    }

    /// `params` as a pass reads them ([`Slot::pass_inputs`] without the observations).
    pub fn pass_params<'a>(&self, params: &'a [f32]) -> Cow<'a, [f32]> {
        match self.explicit() {
            Some(f) => {
                let mut theta = params.to_vec();
                f.to_theta(&mut theta);
                Cow::Owned(theta)
            }
            None => Cow::Borrowed(params),
        }
    }

    /// `obs` as a pass reads them ([`Slot::pass_inputs`] without the parameters).
    pub fn pass_obs<'a>(&self, obs: &'a ObsBatch) -> Cow<'a, ObsBatch> {
        let o = self.normalized_obs(obs);
        // A centralised Q critic (`train.central_value` with DDPG / TD3 / SAC) reads every UAV
        // and every PoI: the same features with nothing masked. PPO's centralised value
        // function is given globalised observations by its callers (its fused path too).
        if self.global_q() {
            Cow::Owned(o.globalized())
        } else {
            o
        }
    }

    /// `obs` normalised as this slot's passes read it (an explicit fold), the masks as given:
    /// what a fused update shares between the actor and the critics (`train::algo::common::offpolicy::fused_step`).
    pub fn normalized_obs<'a>(&self, obs: &'a ObsBatch) -> Cow<'a, ObsBatch> {
        match self.explicit() {
            Some(f) => Cow::Owned(f.normalize_obs(obs)),
            None => Cow::Borrowed(obs),
        }
    }

    /// Whether this slot is a Q critic that reads the global state (`train.central_value`
    /// with DDPG / TD3 / SAC; [`Slot::pass_obs`] globalises its observations).
    pub fn global_q(&self) -> bool {
        self.global_obs && self.net.kind == NetKind::Critic
    }

    /// Forward pass into an owned vector. A Q critic with `nbr_actions` reads each neighbour's
    /// action from `act` too ([`nbr_tokens`]).
    pub fn forward(
        &mut self,
        obs: &ObsBatch,
        act: Option<&[f32]>,
        out: &mut Vec<f32>,
    ) -> Result<(), NnError> {
        let (p, o) = self.pass_inputs(&self.p, obs);
        let nbr = nbr_tokens(&self.net, &o, act, &mut self.nbr_buf)?.then_some(&self.nbr_buf[..]);
        let net = &self.net;
        with_passes(&self.dev, &mut self.ws, |ps| {
            ps.forward(net, &p, obs_ref(net, &o, nbr), act, out)
        })
    }

    /// Forward pass at other parameters (TRPO's trial points, raw-input form); a later
    /// [`Slot::backward_params`] differentiates at them.
    pub fn forward_params(
        &mut self,
        params: &[f32],
        obs: &ObsBatch,
        out: &mut Vec<f32>,
    ) -> Result<(), NnError> {
        let (p, o) = self.pass_inputs(params, obs);
        let net = &self.net;
        with_passes(&self.dev, &mut self.ws, |ps| {
            ps.forward(net, &p, (&*o).into(), None, out)
        })
    }

    /// Forward pass of the target network.
    pub fn forward_target(
        &mut self,
        obs: &ObsBatch,
        act: Option<&[f32]>,
        out: &mut Vec<f32>,
    ) -> Result<(), NnError> {
        let (p, o) = self.pass_inputs(&self.target, obs);
        let nbr =
            nbr_tokens(&self.target_net, &o, act, &mut self.nbr_buf)?.then_some(&self.nbr_buf[..]);
        let net = &self.target_net;
        with_passes(&self.dev, &mut self.ws, |ps| {
            ps.forward(net, &p, obs_ref(net, &o, nbr), act, out)
        })
    }

    /// Backward after `forward` on the same inputs: fills `self.grads` (with an explicit fold
    /// `d/dtheta`, which [`Slot::step`] takes as it is), optionally `dL/da`. With
    /// `nbr_actions`, `dL/da` is through each agent's own action input only: the neighbours'
    /// actions are inputs of the critic, not differentiated (MADDPG's critic).
    pub fn backward(
        &mut self,
        obs: &ObsBatch,
        act: Option<&[f32]>,
        d_out: &[f32],
        d_act: Option<&mut [f32]>,
    ) -> Result<(), NnError> {
        let (p, o) = self.pass_inputs(&self.p, obs);
        let nbr = nbr_tokens(&self.net, &o, act, &mut self.nbr_buf)?.then_some(&self.nbr_buf[..]);
        let (net, g) = (&self.net, &mut self.grads);
        with_passes(&self.dev, &mut self.ws, |ps| {
            ps.backward(net, &p, obs_ref(net, &o, nbr), act, d_out, g, d_act)
        })
    }

    /// [`Slot::forward`], a per-chunk `loss` and [`Slot::backward`] in one sweep (no action
    /// input): the outputs into `out`, `self.grads` as `backward` fills them, `side` as `loss`
    /// wrote it ([`crate::nn::backend::NetPasses::forward_backward`]; the same values as the
    /// three calls apart).
    pub fn forward_backward(
        &mut self,
        obs: &ObsBatch,
        side: (&mut [f32], usize),
        loss: ChunkLoss<'_>,
        out: &mut Vec<f32>,
    ) -> Result<(), NnError> {
        if self.net.cfg.nbr_actions {
            return Err(NnError::Config(
                "a critic that reads its neighbours' actions takes forward and backward apart"
                    .into(),
            ));
        }
        let (p, o) = self.pass_inputs(&self.p, obs);
        let (net, g) = (&self.net, &mut self.grads);
        with_passes(&self.dev, &mut self.ws, |ps| {
            ps.forward_backward(net, &p, (&*o).into(), side, loss, out, g)
        })
    }

    /// Backward after [`Slot::forward_params`] at `params` (no actions): writes `grads`, with
    /// respect to `params` (raw-input form: an explicit fold's `d/dtheta` is taken back).
    pub fn backward_params(
        &mut self,
        params: &[f32],
        obs: &ObsBatch,
        d_out: &[f32],
        grads: &mut [f32],
    ) -> Result<(), NnError> {
        let (p, o) = self.pass_inputs(params, obs);
        let net = &self.net;
        with_passes(&self.dev, &mut self.ws, |ps| {
            ps.backward(net, &p, (&*o).into(), None, d_out, grads, None)
        })?;
        self.pass_grads_to_params(grads);
        Ok(())
    }

    /// Host <-> device traffic of this slot's passes (`None` on the CPU).
    pub fn transfers(&self) -> Option<Transfers> {
        let d = self.dev.as_ref()?;
        Some(d.0.lock().unwrap_or_else(|e| e.into_inner()).transfers)
    }

    /// One Adam step from `self.grads`; returns the gradient norm before clipping. With
    /// observation normalisation the step is taken on the parameters that read normalised
    /// inputs (`theta`, [`ObsFold`]), so Adam sees the normalised geometry; `p` stays the
    /// raw-input form rollouts and checkpoints read. `grads` are `d/dtheta` already where the
    /// passes normalise explicitly, else `d/dp`, converted here.
    pub fn step(&mut self) -> f64 {
        match &self.fold {
            None => self.adam.step(&mut self.p, &mut self.grads),
            Some(f) => {
                f.to_theta(&mut self.p);
                if !f.explicit {
                    f.grads_to_theta(&mut self.grads);
                }
                let norm = self.adam.step(&mut self.p, &mut self.grads);
                f.to_effective(&mut self.p);
                norm
            }
        }
    }
}

/// Everything that learns.
#[derive(Debug, Clone)]
pub struct Learner {
    pub algo: Algo,
    pub cfg: NetConfig,
    pub actor: Slot,
    /// Q critic (DDPG, TD3, SAC) or value function (TRPO).
    pub critic: Slot,
    /// Second Q critic (TD3, SAC).
    pub critic2: Option<Slot>,
    /// Critic updates done (TD3's policy delay counts these; PPO: minibatch steps).
    pub updates: u64,
    /// The actor's parameters as it left pre-training, when `train.anchor_weight > 0`: the
    /// anchor of the fine-tuning actor loss (see [`Learner::anchor_grad`]).
    pub anchor: Option<Vec<f32>>,
    anchor_ws: Workspace<f32>,
    /// PPO's value normalisation: running statistics of the returns (saved in checkpoints).
    pub value_norm: crate::train::normalize::RunningStat,
    /// Reward scaling (`train.reward_scaling`; saved in checkpoints), else `None`.
    pub reward_scale: Option<crate::train::normalize::RewardScale>,
    /// Running observation normalisation (`train.obs_norm`; saved in checkpoints), else `None`.
    pub obs_norm: Option<ObsNorm>,
    /// DDPG's and TD3's fused device update (`--backend gpu`; `train::algo::common::offpolicy::fused_step`), else
    /// `None`.
    pub fused: Option<FusedPasses>,
    /// PPO's fused device update (`--backend gpu`; `train::algo::ppo::fused_applies`), else `None`.
    pub fused_ppo: Option<FusedPasses<FusedPpo>>,
    /// TRPO's grouped device passes (`--backend gpu`; `train::algo::trpo::fused_applies`), else
    /// `None`.
    pub fused_trpo: Option<FusedPasses<FusedTrpo>>,
}

impl Learner {
    pub fn new(
        algo: Algo,
        arch: Arch,
        n: usize,
        k: usize,
        t: &crate::config::TrainConfig,
        rng: &mut SplitMix64,
    ) -> Result<Self, NnError> {
        let mut cfg = NetConfig::paper(arch, n, k);
        (cfg.d_model, cfg.hidden) = (t.width(), t.width());
        cfg.log_std = algo.stochastic();
        let mut actor = Slot::new(
            &cfg,
            NetKind::Actor,
            "actor",
            t.actor_lr(),
            t.grad_clip,
            rng,
        )?;
        if let Some(r) = actor.net.log_std_range() {
            actor.p[r.clone()].fill(t.init_log_std());
            actor.target[r].fill(t.init_log_std());
        }
        let ccfg = NetConfig {
            log_std: false,
            ..cfg.clone()
        };
        // MADDPG's critic input (`train.critic_nbr_actions`): the Q critics only.
        let qcfg = NetConfig {
            nbr_actions: t.critic_nbr_actions,
            ..ccfg.clone()
        };
        // Its action columns are drawn from a stream of their own, and the rest is the plain
        // critic's draw: the trainer's stream moves as without the option, so a run with it
        // pre-trains the same clone from the same seed (a paired comparison, docs/RESULTS.md).
        let mut extra = SplitMix64::new(rng.clone().next_u64() ^ 0x6E62_725F_6163_7473);
        // `train.central_value`: PPO's value function and the Q critics read the global state
        // (with `critic_nbr_actions` every other UAV's action too: MADDPG's centralised
        // critic); TRPO's value never does. The draw is the local network's: only the masks
        // the passes read change.
        let central = t.central() && algo.imp().central_critic();
        let mut critic = |kind, name| {
            let plain = Slot::new(&ccfg, kind, name, t.critic_lr, t.grad_clip, rng)?;
            let mut s = if kind == NetKind::Critic && qcfg.nbr_actions {
                plain.widened(&qcfg, (t.critic_lr, t.grad_clip), &mut extra)?
            } else {
                plain
            };
            s.global_obs = central;
            Ok::<_, NnError>(s)
        };
        let (critic, critic2) = match algo.imp().critics() {
            Critics::Value => (critic(NetKind::Value, "value")?, None),
            Critics::OneQ => (critic(NetKind::Critic, "critic")?, None),
            Critics::TwinQ => (
                critic(NetKind::Critic, "critic")?,
                Some(critic(NetKind::Critic, "critic2")?),
            ),
        };
        Ok(Self {
            algo,
            cfg,
            actor,
            critic,
            critic2,
            updates: 0,
            anchor: None,
            anchor_ws: Workspace::new(),
            value_norm: Default::default(),
            reward_scale: t
                .reward_scaling
                .then(|| crate::train::normalize::RewardScale::new(t.gamma as f64)),
            obs_norm: t.obs_norm.then(ObsNorm::default),
            fused: None,
            fused_ppo: None,
            fused_trpo: None,
        })
    }

    /// Takes `norm` as the observation statistics of every network, keeping what each network
    /// computes on raw observations (`p` unchanged; PopArt's output preservation, on the input
    /// side): only the parametrisation Adam steps in moves. Used as the statistics move in RL
    /// and on resume.
    pub fn set_obs_norm(&mut self, norm: ObsNorm) -> Result<(), UpdateError> {
        for s in self.slots_mut() {
            s.fold = Some(ObsFold::new(&s.net, &norm).map_err(UpdateError::Other)?);
        }
        self.obs_norm = Some(norm);
        Ok(())
    }

    /// Takes `norm` as the observation statistics of freshly initialised networks: their
    /// parameters are read as `theta` (the initialisation is meant for normalised inputs) and
    /// folded, `p = fold(theta)`, targets alike. Pre-training calls it once with the experts'
    /// statistics.
    pub fn init_obs_norm(&mut self, norm: ObsNorm) -> Result<(), UpdateError> {
        self.set_obs_norm(norm)?;
        for s in self.slots_mut() {
            if let Some(f) = &s.fold {
                f.to_effective(&mut s.p);
                f.to_effective(&mut s.target);
            }
        }
        Ok(())
    }

    /// What the learner multiplies rewards by (1 without reward scaling).
    pub fn reward_factor(&self) -> f32 {
        self.reward_scale.as_ref().map_or(1.0, |r| r.factor())
    }

    /// Every slot, in checkpoint order.
    pub fn slots(&self) -> Vec<&Slot> {
        let mut v = vec![&self.actor, &self.critic];
        if let Some(c) = &self.critic2 {
            v.push(c);
        }
        v
    }

    /// Runs every network pass of the updates on `ctx` (transformer networks only): the same
    /// update code, with [`GpuPasses`] instead of the CPU workspaces. Adam stays on the host.
    /// DDPG, TD3 and SAC also get the fused update ([`FusedQ`]: the tensors stay on the device
    /// between passes, one readback per update), which their updates take where the options
    /// allow (`train::algo::common::offpolicy::fused_applies`); PPO gets [`FusedPpo`] (one readback per minibatch
    /// step, `train::algo::ppo::fused_applies`).
    ///
    /// A Q critic that reads its neighbours' actions (`train.critic_nbr_actions`) has its
    /// passes on the device too (7-feature neighbour tokens, built on the host by
    /// [`nbr_tokens`]), but no fused update: [`FusedQ`] copies the actors' actions into the
    /// critics' own action inputs on the device, not into the neighbour tokens, so the update
    /// takes the per-pass path. A centralised Q critic (`train.central_value`) keeps the fused
    /// update: its device networks read constant all-visible masks (`GpuNet::with_view`).
    pub fn use_device(&mut self, ctx: &GpuContext) -> Result<(), GpuError> {
        let mut nbr_critic = false;
        for s in self.slots_mut() {
            nbr_critic |= s.net.cfg.nbr_actions;
            s.dev = Some(DevPasses(Arc::new(Mutex::new(GpuPasses::new(
                ctx, &s.net,
            )?))));
        }
        self.algo.imp().use_device(self, ctx, nbr_critic);
        Ok(())
    }

    /// Where the updates' network passes run: `cpu` or `gpu`.
    pub fn update_device(&self) -> &'static str {
        if self.actor.dev.is_some() {
            "gpu"
        } else {
            "cpu"
        }
    }

    /// The device traffic of every slot's passes and of the fused update, summed (`None` on
    /// the CPU).
    pub fn transfers(&self) -> Option<Transfers> {
        let mut t: Option<Transfers> = None;
        let fused = self.fused.as_ref().map(|f| f.lock().transfers);
        let fused_ppo = self.fused_ppo.as_ref().map(|f| f.lock().transfers);
        let fused_trpo = self.fused_trpo.as_ref().map(|f| f.lock().transfers);
        for x in self
            .slots()
            .iter()
            .filter_map(|s| s.transfers())
            .chain(fused)
            .chain(fused_ppo)
            .chain(fused_trpo)
        {
            *t.get_or_insert_with(Transfers::default) += x;
        }
        t
    }

    pub fn slots_mut(&mut self) -> Vec<&mut Slot> {
        let mut v = vec![&mut self.actor, &mut self.critic];
        if let Some(c) = &mut self.critic2 {
            v.push(c);
        }
        v
    }

    /// The policy's log-std `[2]` (SAC, TRPO).
    pub fn log_std(&self) -> Option<[f32; 2]> {
        self.actor
            .net
            .log_std_range()
            .map(|r| [self.actor.p[r.start], self.actor.p[r.start + 1]])
    }

    /// Rollout actions for `obs`: the actor's mean plus exploration (Gaussian noise of
    /// `noise_std` for DDPG/TD3, the policy's own std for SAC/TRPO), clipped to [-1, 1] for DDPG
    /// and TD3. SAC/TRPO keep the unclipped sample (the env clamps), so its log-probability is
    /// exact. The noise is drawn by [`Learner::exploration_noise`] and added by
    /// [`rollout_actions`], the two halves the GPU rollout runs on the host and the device.
    pub fn explore(
        &mut self,
        obs: &ObsBatch,
        noise_std: f32,
        rng: &mut SplitMix64,
        mean: &mut Vec<f32>,
        actions: &mut [f32],
    ) -> Result<(), NnError> {
        self.actor.forward(obs, None, mean)?;
        self.exploration_noise(noise_std, rng, actions);
        rollout_actions(mean, actions, self.clamps_actions());
        Ok(())
    }

    /// Whether exploring actions are clipped to [-1, 1] (DDPG, TD3: no log-std head).
    pub fn clamps_actions(&self) -> bool {
        self.log_std().is_none()
    }

    /// One slot's exploration noise, pre-scaled, in action order: `exp(log_std[j % 2]) eps`
    /// (SAC, TRPO) or `noise_std eps` (DDPG, TD3), `eps` standard normals from `rng`.
    pub fn exploration_noise(&self, noise_std: f32, rng: &mut SplitMix64, out: &mut [f32]) {
        match self.log_std() {
            Some(ls) => {
                let s = [ls[0].exp(), ls[1].exp()];
                for (j, a) in out.iter_mut().enumerate() {
                    *a = s[j % 2] * rng.normal();
                }
            }
            None => {
                for a in out.iter_mut() {
                    *a = noise_std * rng.normal();
                }
            }
        }
    }

    /// Adds the anchor term's gradient `weight / B * dl(a, mu_0(s))/da` to `d_a`, for the actor's
    /// actions `a = mu(s)` of the `B` agents of `obs` (`l` = the BC loss of
    /// [`crate::train::pretrain::bc_loss_grad`], `mu_0` = [`Learner::anchor`]). Returns the mean
    /// anchor loss, or `None` (and leaves `d_a` alone) without an anchor or at weight 0.
    pub fn anchor_grad(
        &mut self,
        obs: &ObsBatch,
        a: &[f32],
        weight: f32,
        d_a: &mut [f32],
    ) -> Result<Option<f32>, NnError> {
        let Some(p0) = self.anchor.as_ref().filter(|_| weight > 0.0) else {
            return Ok(None);
        };
        // Own workspace: the actor's holds the activations its backward pass needs.
        let a0 = self
            .actor
            .net
            .forward(p0, obs.into(), None, &mut self.anchor_ws)?;
        let bn = (a.len() / 2).max(1) as f32;
        let mut g = vec![0f32; a.len()];
        let loss = crate::train::pretrain::bc_loss_grad(a, a0, bn / weight, &mut g);
        for (d, g) in d_a.iter_mut().zip(&g) {
            *d += g;
        }
        Ok(Some(loss / bn))
    }

    /// Finite check of every parameter and target; the name of the first bad tensor.
    pub fn first_non_finite(&self) -> Option<String> {
        self.slots().into_iter().find_map(|s| {
            first_bad(&s.net, &s.p, "").or_else(|| first_bad(&s.target_net, &s.target, ""))
        })
    }
}

/// CPU twin of `shaders/rollout_actions.wgsl`: `actions` holds the pre-scaled noise and becomes
/// `mean + noise`, clipped to [-1, 1] when `clamp`.
pub fn rollout_actions(mean: &[f32], actions: &mut [f32], clamp: bool) {
    for (a, &m) in actions.iter_mut().zip(mean) {
        let v = m + *a;
        *a = if clamp { v.clamp(-1.0, 1.0) } else { v };
    }
}

/// The first tensor of `net` whose values in `v` are not all finite, named with `prefix`.
fn first_bad(net: &Net, v: &[f32], prefix: &str) -> Option<String> {
    net.table
        .entries
        .iter()
        .find(|e| v[e.range()].iter().any(|x| !x.is_finite()))
        .map(|e| format!("{prefix}{}", e.name))
}

/// The gradient tensor of `s` that holds a non-finite value, for the NaN guard's log.
pub fn bad_grad_tensor(s: &Slot) -> Option<String> {
    first_bad(&s.net, &s.grads, "grad.")
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::config::Config;
    use crate::env::EnvBatch;
    use crate::nn::Arch;
    use crate::train::batch::Batch;
    use crate::train::pretrain::bc_loss_grad;

    /// A 3-UAV, 25-PoI config and the observations of 4 envs after reset (shared by unit tests).
    pub(crate) fn small() -> (Config, ObsBatch) {
        small_in(&["env.cells=5"])
    }

    /// [`small`] with `sets` in place of its 5 x 5 grid.
    fn small_in(sets: &[&str]) -> (Config, ObsBatch) {
        let sets: Vec<String> = ["env.num_pois=25", "env.num_uavs=3"]
            .iter()
            .chain(sets)
            .map(|s| s.to_string())
            .collect();
        let cfg = Config::load(None, &sets).unwrap();
        let mut env = EnvBatch::new(&cfg, 4);
        env.reset(&[1, 2, 3, 4]);
        let mut obs = ObsBatch::new(4, 3, 25);
        env.observe(&mut obs);
        (cfg, obs)
    }

    /// `train.critic_nbr_actions`: the Q critics (not the actor, not a value function) read
    /// 7-feature neighbour tokens whose last two entries are that neighbour's action from the
    /// same slot; observation normalisation leaves those entries alone (the folded critic
    /// computes what it computed before on raw observations).
    #[test]
    fn the_critic_reads_each_neighbours_action_from_its_slot() {
        let (cfg, obs) = small();
        let t = crate::config::TrainConfig {
            critic_nbr_actions: true,
            ..cfg.train.clone()
        };
        let mut rng = SplitMix64::new(5);
        for algo in [Algo::Ddpg, Algo::Td3, Algo::Sac, Algo::Ppo] {
            let l = Learner::new(algo, Arch::Transformer, 3, 25, &t, &mut rng).unwrap();
            let q = algo != Algo::Ppo;
            assert!(!l.actor.net.cfg.nbr_actions, "{algo:?}");
            assert_eq!(l.critic.net.cfg.nbr_actions, q, "{algo:?}");
            assert!(l.critic2.iter().all(|c| c.net.cfg.nbr_actions), "{algo:?}");
        }
        let mut l = Learner::new(Algo::Ddpg, Arch::Transformer, 3, 25, &t, &mut rng).unwrap();
        let (n, m) = (3, 2);
        let act: Vec<f32> = (0..4 * n * 2).map(|i| i as f32 / 100.0).collect();
        let mut tok = Vec::new();
        assert!(nbr_tokens(&l.critic.net, &obs, Some(&act), &mut tok).unwrap());
        assert_eq!(tok.len(), 4 * n * m * 7);
        for e in 0..4 {
            for i in 0..n {
                let agent = e * n + i;
                let others: Vec<usize> = (0..n).filter(|&j| j != i).collect();
                for (s, &j) in others.iter().enumerate() {
                    let at = (agent * m + s) * 7;
                    let src = (agent * m + s) * UAV_FEAT;
                    assert_eq!(tok[at..at + 5], obs.nbr_feat[src..src + 5]);
                    assert_eq!(
                        tok[at + 5..at + 7],
                        act[(e * n + j) * 2..(e * n + j) * 2 + 2]
                    );
                }
            }
        }
        let mut buf = Vec::new();
        assert!(nbr_tokens(&l.critic.net, &obs, None, &mut buf).is_err());
        // Paired with the plain critic: the same seed gives the same actor and leaves the
        // trainer's stream where the plain learner leaves it; the critic's kept weights are the
        // plain critic's, rescaled to the wider fan-in (`Slot::widened`).
        for arch in [Arch::Transformer, Arch::Mlp] {
            let (mut r1, mut r2) = (SplitMix64::new(9), SplitMix64::new(9));
            let a = Learner::new(Algo::Td3, arch, 3, 25, &cfg.train, &mut r1).unwrap();
            let b = Learner::new(Algo::Td3, arch, 3, 25, &t, &mut r2).unwrap();
            assert_eq!(r1, r2, "{arch:?}: the trainer's stream moved differently");
            assert_eq!(a.actor.p, b.actor.p);
            let name = match arch {
                Arch::Transformer => "critic2.enc.uav.v.weight",
                Arch::Mlp => "critic2.enc.fc.weight",
            };
            let (ca, cb) = (a.critic2.as_ref().unwrap(), b.critic2.as_ref().unwrap());
            let (ea, eb) = (
                ca.net.table.get(name).unwrap(),
                cb.net.table.get(name).unwrap(),
            );
            let (ia, ib) = (ea.shape[1], eb.shape[1]);
            // Transformer: one token, 5 -> 7; mlp: M = 2 neighbour slots, 2 more each.
            let tr = arch == Arch::Transformer;
            assert_eq!(ib - ia, if tr { 2 } else { 4 });
            let k = (ia as f32 / ib as f32).sqrt();
            let (wa, wb) = (&ca.p[ea.range()], &cb.p[eb.range()]);
            // The first feature and the last (the token's 5th; the mlp's last PoI feature)
            // keep their weights.
            let last = if tr { (4, 4) } else { (ia - 1, ib - 1) };
            for (oa, ob) in [(0, 0), last] {
                for r in 0..ea.shape[0] {
                    assert_eq!(
                        wb[r * ib + ob],
                        wa[r * ia + oa] * k,
                        "{arch:?} {name} row {r}"
                    );
                }
            }
            assert_eq!(cb.p, cb.target);
        }
        assert!(!nbr_tokens(&l.actor.net, &obs, None, &mut buf).unwrap());
        // Observation normalisation keeps what the critic computes on raw observations.
        let mut before = Vec::new();
        l.critic.forward(&obs, Some(&act), &mut before).unwrap();
        let mut norm = crate::train::normalize::ObsNorm::default();
        norm.observe(&obs);
        l.set_obs_norm(norm).unwrap();
        let mut after = Vec::new();
        l.critic.forward(&obs, Some(&act), &mut after).unwrap();
        let err = before
            .iter()
            .zip(&after)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(err < 1e-4, "the fold moved the critic's output by {err}");
        // And the critic's output does depend on a neighbour's action.
        let mut moved = act.clone();
        moved[2] += 0.5;
        l.critic.forward(&obs, Some(&moved), &mut after).unwrap();
        assert!(
            (0..3).any(|i| i != 1 && after[i] != before[i]),
            "UAV 1's action moved no neighbour's Q"
        );
    }

    /// `train.central_value` with DDPG / TD3 / SAC: the Q critics (online and target) read the
    /// global state, every UAV and PoI unmasked; the actor and the draw are the local
    /// learner's, and PPO's value function keeps its own route (its callers globalise).
    #[test]
    fn a_central_q_critic_reads_the_global_state() {
        // The paper's 10 x 10 grid: some PoIs are out of every UAV's range.
        let (cfg, obs) = small_in(&[]);
        let masked = |m: &[f32]| m.iter().filter(|&&v| v == 0.0).count();
        assert!(
            masked(&obs.poi_mask) > 0,
            "no PoI out of range: the test could not fail"
        );
        let g = obs.globalized();
        assert_eq!((masked(&g.poi_mask), masked(&g.nbr_mask)), (0, 0));
        let t = crate::config::TrainConfig {
            central_value: true,
            ..cfg.train.clone()
        };
        let act: Vec<f32> = (0..4 * 3 * 2).map(|i| (i as f32 / 12.0) - 1.0).collect();
        for algo in [Algo::Ddpg, Algo::Td3, Algo::Sac] {
            let (mut r1, mut r2) = (SplitMix64::new(9), SplitMix64::new(9));
            let mut a = Learner::new(algo, Arch::Transformer, 3, 25, &cfg.train, &mut r1).unwrap();
            let mut b = Learner::new(algo, Arch::Transformer, 3, 25, &t, &mut r2).unwrap();
            assert_eq!(r1, r2, "{algo:?}");
            assert_eq!((&a.actor.p, &a.critic.p), (&b.actor.p, &b.critic.p));
            assert!(!a.critic.global_q() && !b.actor.global_q(), "{algo:?}");
            assert!(b.critic.global_q(), "{algo:?}");
            assert!(b.critic2.iter().all(|c| c.global_q()), "{algo:?}");
            let (mut local, mut central, mut on_global) = (Vec::new(), Vec::new(), Vec::new());
            a.critic.forward(&obs, Some(&act), &mut local).unwrap();
            b.critic.forward(&obs, Some(&act), &mut central).unwrap();
            a.critic.forward(&g, Some(&act), &mut on_global).unwrap();
            assert_eq!(central, on_global, "{algo:?}");
            assert_ne!(central, local, "{algo:?}");
            b.critic
                .forward_target(&obs, Some(&act), &mut central)
                .unwrap();
            a.critic
                .forward_target(&g, Some(&act), &mut on_global)
                .unwrap();
            assert_eq!(central, on_global, "{algo:?}: the target");
        }
        let l = Learner::new(
            Algo::Ppo,
            Arch::Transformer,
            3,
            25,
            &t,
            &mut SplitMix64::new(9),
        );
        let l = l.unwrap();
        assert!(l.critic.global_obs && !l.critic.global_q());
    }

    #[test]
    fn bc_loss_values_and_gradient() {
        // Speed error 0.5: 0.25. Heading error 1 (= pi rad): 2 (1 - cos pi) / pi^2 = 4 / pi^2.
        // Heading error 2 (a full turn): 0, the same direction.
        let mut d = [0f32; 4];
        let l = bc_loss_grad(&[0.5, 0.5, 0.0, 1.0], &[0.0, -0.5, 0.0, -1.0], 1.0, &mut d);
        let pi = std::f32::consts::PI;
        assert!((l - (0.25 + 4.0 / (pi * pi))).abs() < 1e-5, "{l}");
        assert!((d[0] - 1.0).abs() < 1e-6 && d[1].abs() < 1e-5 && d[3].abs() < 1e-5);
        // Central differences at a generic point.
        let (m, a) = ([0.3f32, -0.7], [-0.1f32, 0.6]);
        let mut g = [0f32; 2];
        bc_loss_grad(&m, &a, 1.0, &mut g);
        for j in 0..2 {
            let h = 1e-3;
            let (mut p, mut q) = (m, m);
            p[j] += h;
            q[j] -= h;
            let mut s = [0f32; 2];
            let fd =
                (bc_loss_grad(&p, &a, 1.0, &mut s) - bc_loss_grad(&q, &a, 1.0, &mut s)) / (2.0 * h);
            assert!((fd - g[j]).abs() < 1e-2, "{j}: {fd} vs {}", g[j]);
        }
    }

    #[test]
    fn anchor_term_is_zero_at_the_anchor_and_pulls_the_actor_back() {
        let (cfg, obs) = small();
        let t = &crate::config::TrainConfig {
            actor_lr: 1e-3,
            ..cfg.train.clone()
        };
        let mut rng = SplitMix64::new(7);
        let mut l = Learner::new(Algo::Ddpg, Arch::Transformer, 3, 25, t, &mut rng).unwrap();
        let mut a = Vec::new();
        // No anchor, or weight 0: nothing.
        let mut d = vec![0.5f32; 4 * 3 * 2];
        l.actor.forward(&obs, None, &mut a).unwrap();
        assert_eq!(l.anchor_grad(&obs, &a, 1.0, &mut d).unwrap(), None);
        l.anchor = Some(l.actor.p.clone());
        assert_eq!(l.anchor_grad(&obs, &a, 0.0, &mut d).unwrap(), None);
        // At the anchor: loss 0, gradient 0.
        let loss = l.anchor_grad(&obs, &a, 1.0, &mut d).unwrap().unwrap();
        assert!(loss.abs() < 1e-9 && d.iter().all(|&v| v == 0.5), "{loss}");
        // Away from it (another initialisation, scaled up so that its actions differ clearly),
        // plain gradient steps on the anchor term alone move the actor's actions towards the
        // anchor's.
        let other = Learner::new(Algo::Ddpg, Arch::Transformer, 3, 25, t, &mut rng).unwrap();
        l.anchor = Some(other.actor.p.iter().map(|v| 3.0 * v).collect());
        let mut b = Batch::default();
        b.obs = obs;
        let mut first = None;
        let mut last = 0.0;
        for _ in 0..60 {
            l.actor.forward(&b.obs, None, &mut a).unwrap();
            let mut d = vec![0f32; a.len()];
            last = l.anchor_grad(&b.obs, &a, 1.0, &mut d).unwrap().unwrap();
            first.get_or_insert(last);
            l.actor.backward(&b.obs, None, &d, None).unwrap();
            l.actor.step();
        }
        let first = first.unwrap();
        println!("anchor loss {first} -> {last}");
        assert!(first > 1e-2 && last < 0.5 * first, "{first} -> {last}");
    }
}
