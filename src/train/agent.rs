//! The learner's networks and optimiser state, shared by every algorithm: one actor (shared by all
//! UAVs), one or two Q critics or a value function, their target copies, Adam moments, and the
//! workspaces of the passes. Algorithms (`ddpg.rs`, `td3.rs`, `sac.rs`, `trpo.rs`) are functions
//! over this struct.

use crate::env::ObsBatch;
use crate::nn::{Adam, AdamConfig, Arch, Net, NetConfig, NetKind, NnError, Workspace};
use crate::train::rng::SplitMix64;
use crate::train::Algo;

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
        })
    }

    /// `target <- tau p + (1 - tau) target`.
    pub fn soft_update(&mut self, tau: f32) {
        for (t, &p) in self.target.iter_mut().zip(&self.p) {
            *t += tau * (p - *t);
        }
    }

    /// Forward pass into an owned vector.
    pub fn forward(
        &mut self,
        obs: &ObsBatch,
        act: Option<&[f32]>,
        out: &mut Vec<f32>,
    ) -> Result<(), NnError> {
        let o = self.net.forward(&self.p, obs.into(), act, &mut self.ws)?;
        out.clear();
        out.extend_from_slice(o);
        Ok(())
    }

    /// Forward pass of the target network.
    pub fn forward_target(
        &mut self,
        obs: &ObsBatch,
        act: Option<&[f32]>,
        out: &mut Vec<f32>,
    ) -> Result<(), NnError> {
        let o = self
            .target_net
            .forward(&self.target, obs.into(), act, &mut self.ws)?;
        out.clear();
        out.extend_from_slice(o);
        Ok(())
    }

    /// Backward after `forward` on the same inputs: fills `self.grads`, optionally `dL/da`.
    pub fn backward(
        &mut self,
        obs: &ObsBatch,
        act: Option<&[f32]>,
        d_out: &[f32],
        d_act: Option<&mut [f32]>,
    ) -> Result<(), NnError> {
        self.net.backward(
            &self.p,
            obs.into(),
            act,
            &mut self.ws,
            d_out,
            &mut self.grads,
            d_act,
        )
    }

    /// One Adam step from `self.grads`; returns the gradient norm before clipping.
    pub fn step(&mut self) -> f64 {
        self.adam.step(&mut self.p, &mut self.grads)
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
    /// Critic updates done (TD3's policy delay counts these).
    pub updates: u64,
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
        cfg.log_std = matches!(algo, Algo::Sac | Algo::Trpo);
        let mut actor = Slot::new(&cfg, NetKind::Actor, "actor", t.actor_lr, t.grad_clip, rng)?;
        if let Some(r) = actor.net.log_std_range() {
            actor.p[r.clone()].fill(t.init_log_std);
            actor.target[r].fill(t.init_log_std);
        }
        let ccfg = NetConfig {
            log_std: false,
            ..cfg.clone()
        };
        let mut critic = |kind, name| Slot::new(&ccfg, kind, name, t.critic_lr, t.grad_clip, rng);
        let (critic, critic2) = match algo {
            Algo::Trpo => (critic(NetKind::Value, "value")?, None),
            Algo::Ddpg => (critic(NetKind::Critic, "critic")?, None),
            Algo::Td3 | Algo::Sac => (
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
        })
    }

    /// Every slot, in checkpoint order.
    pub fn slots(&self) -> Vec<&Slot> {
        let mut v = vec![&self.actor, &self.critic];
        if let Some(c) = &self.critic2 {
            v.push(c);
        }
        v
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
