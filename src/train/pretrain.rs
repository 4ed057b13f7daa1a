//! Baseline-assisted pre-training (Sec. IV-C): expert episodes (8 `acs-first` + 2 `f-first`,
//! Sec. V-A) are recorded into a replay buffer; the actor is behaviour-cloned on the experts'
//! actions and the critic is trained by TD(1) on the Monte-Carlo returns of eq. 28
//! (`G_t = sum_{s >= t} gamma^(s-t) r_s`, per UAV), each with early stopping on a held-out expert
//! episode (one more `acs-first` episode of an unseen seed). The best parameters on the held-out
//! loss are kept. The heading part of the BC loss is circular (see `bc_loss_grad`).

use super::agent::{Learner, Slot};
use super::batch::Batch;
use super::replay::Replay;
use super::rng::SplitMix64;
use super::UpdateError;
use crate::config::{Config, TrainConfig};
use crate::env::{EnvBatch, Params};
use crate::nn::{Adam, AdamConfig};
use crate::policy::{self, Policy};

/// Recorded expert slots with per-agent Monte-Carlo returns.
pub struct ExpertData {
    pub replay: Replay,
    /// `[slots, N]`, indexed like the replay.
    pub returns: Vec<f32>,
}

/// Seeds of the expert episodes (kept away from training and evaluation seeds).
pub const EXPERT_SEED: u64 = 2_000_000;

/// Plays `episodes` of each `(policy, episodes)` and records every slot, with the per-UAV
/// Monte-Carlo returns of what was played. With a `driver` (DAgger), the driver's actor flies
/// and each slot is labelled with the expert's action in the state the driver reached (the
/// returns then belong to the driver and are not used).
pub fn record(
    cfg: &Config,
    runs: &[(&str, u32)],
    seed0: u64,
    driver: Option<&Learner>,
) -> Result<ExpertData, UpdateError> {
    let (n, k, t) = (
        cfg.env.num_uavs as usize,
        cfg.env.num_pois as usize,
        cfg.env.slots as usize,
    );
    let total: usize = runs.iter().map(|(_, e)| *e as usize).sum::<usize>() * t;
    let bytes = (Replay::bytes_per_slot(n, k) * total) as u64;
    let mut replay =
        Replay::with_bytes(n, k, bytes, 1).map_err(|e| UpdateError::Other(e.to_string()))?;
    let mut returns = vec![0f32; total * n];
    let gamma = cfg.train.gamma;
    let mut seed = seed0;
    for &(name, eps) in runs {
        if eps == 0 {
            continue;
        }
        let e = eps as usize;
        let seeds: Vec<u64> = (0..e as u64).map(|i| seed + i).collect();
        seed += e as u64;
        let mut env = EnvBatch::new(cfg, e);
        env.reset(&seeds);
        let mut pol = policy::baseline(name).map_err(|er| UpdateError::Other(er.to_string()))?;
        pol.reset(&env);
        let mut actor = match driver {
            Some(l) => {
                let mut a = policy::learned::ActorPolicy::from_params(
                    "clone".into(),
                    l.actor.net.clone(),
                    l.actor.p.clone(),
                );
                a.bind(n, k)
                    .map_err(|er| UpdateError::Other(er.to_string()))?;
                a.reset(&env);
                Some(a)
            }
            None => None,
        };
        let mut label = vec![0f32; e * n * 2];
        let mut flown = vec![0f32; e * n * 2];
        let start = replay.head;
        for _ in 0..t {
            pol.act(&env, &mut label);
            let a = match actor.as_mut() {
                Some(act) => {
                    act.act(&env, &mut flown);
                    &flown
                }
                None => &label,
            };
            let base = replay.begin_slot(&env);
            env.step(a);
            replay.end_slot(&env, base, &label);
        }
        // Returns, backwards in time, per env and UAV. Record of (slot s, env j) = start + s*e + j.
        let rew = replay_rewards(&replay);
        for j in 0..e {
            for i in 0..n {
                let mut g = 0f32;
                for s in (0..t).rev() {
                    let r = start + s * e + j;
                    g = rew[r * n + i] + gamma * g;
                    returns[r * n + i] = g;
                }
            }
        }
    }
    Ok(ExpertData { replay, returns })
}

fn replay_rewards(r: &Replay) -> Vec<f32> {
    let idx: Vec<usize> = (0..r.len).collect();
    let (mut a, mut rew, mut d) = (Vec::new(), Vec::new(), Vec::new());
    r.gather(&idx, &mut a, &mut rew, &mut d);
    rew
}

/// One line of the pre-training log.
pub struct EpochLog {
    pub epoch: u32,
    /// Training losses; `None` once that network has early-stopped.
    pub bc: Option<f32>,
    pub bc_val: f32,
    pub td1: Option<f32>,
    pub td1_val: f32,
}

/// Loss (and, when `train`, one Adam step) of the actor's BC or the critic's TD(1) on a batch.
fn bc_td1_pass(
    slot: &mut Slot,
    critic: bool,
    uses_action: bool,
    b: &Batch,
    g: &[f32],
    train: bool,
) -> Result<f32, UpdateError> {
    // A centralised value function (PPO, `train.central_value`) reads the global state.
    let global;
    let obs = if critic && slot.net.kind == crate::nn::NetKind::Value && slot.global_obs {
        global = b.obs.globalized();
        &global
    } else {
        &b.obs
    };
    let mut out = Vec::new();
    let act = if critic && uses_action {
        Some(&b.act[..])
    } else {
        None
    };
    slot.forward(obs, act, &mut out)?;
    let bn = b.agents() as f32;
    let mut loss = 0f32;
    let d: Vec<f32> = if critic {
        out.iter()
            .zip(g)
            .map(|(&q, &g)| {
                loss += (q - g) * (q - g);
                2.0 * (q - g) / bn
            })
            .collect()
    } else {
        let mut d = vec![0f32; out.len()];
        loss = bc_loss_grad(&out, &b.act, bn, &mut d);
        d
    };
    if train {
        slot.backward(obs, act, &d, None)?;
        if let Some(t) = super::agent::bad_grad_tensor(slot) {
            return Err(UpdateError::NonFinite(t));
        }
        slot.step();
    }
    Ok(loss / bn)
}

/// The behaviour-cloning loss of actions `out` against `target` (`[B, 2]`), summed over agents,
/// with `dloss/dout / div` written to `d`. Speed (even index): squared error. Heading (odd
/// index, `omega = a1 pi`, absolute): the circular loss `2 (1 - cos(pi (m - a))) / pi^2`, which
/// equals the squared error near `m = a` but does not average headings of -pi and +pi into 0 (the
/// opposite direction). Also the anchor term of the fine-tuning actor loss (`train.anchor_weight`).
pub fn bc_loss_grad(out: &[f32], target: &[f32], div: f32, d: &mut [f32]) -> f32 {
    let pi = std::f32::consts::PI;
    let mut loss = 0f32;
    for (i, ((&m, &a), g)) in out.iter().zip(target).zip(d.iter_mut()).enumerate() {
        if i % 2 == 0 {
            loss += (m - a) * (m - a);
            *g = 2.0 * (m - a) / div;
        } else {
            let dlt = pi * (m - a);
            loss += 2.0 * (1.0 - dlt.cos()) / (pi * pi);
            *g = 2.0 * dlt.sin() / pi / div;
        }
    }
    loss
}

fn returns_of(data: &ExpertData, idx: &[usize], n: usize) -> Vec<f32> {
    idx.iter()
        .flat_map(|&s| data.returns[s * n..(s + 1) * n].iter().copied())
        .collect()
}

/// Pre-trains `l` in place; `log` receives one line per epoch. With `train.bc_select_by_eval`,
/// `judge(l, round)` scores the clone after the cloning (round 0) and after each DAgger round
/// (ACS x fairness of a closed-loop evaluation), and the best-scoring actor is kept.
pub fn pretrain(
    l: &mut Learner,
    cfg: &Config,
    rng: &mut SplitMix64,
    mut log: impl FnMut(&EpochLog),
    mut judge: impl FnMut(&Learner, u32) -> Result<f32, UpdateError>,
) -> Result<(), UpdateError> {
    let t = &cfg.train;
    let p = Params::new(cfg);
    let runs = t.experts();
    let (train, held) = record_experts(l, cfg, &p, &runs)?;
    let uses_action = !l.algo.on_policy();
    let bs = t.bc_batch_slots as usize;
    for s in [Some(&mut l.actor), Some(&mut l.critic), l.critic2.as_mut()]
        .into_iter()
        .flatten()
    {
        s.adam = Adam::new(
            AdamConfig {
                lr: t.bc_lr,
                clip_norm: Some(t.grad_clip),
                ..AdamConfig::default()
            },
            s.p.len(),
        );
    }
    let mut fit = Fit {
        t,
        p: &p,
        n: p.n,
        uses_action,
        bs,
        train: &train,
        held: &held,
        held_idx: (0..held.replay.len).collect(),
        batch: Batch::default(),
    };
    let best = fit.clone_experts(l, rng, &mut log)?;
    // ---- optional DAgger rounds (not in the paper; `train.bc_dagger_rounds`, default 0) ----
    // Plain cloning only sees the experts' states; a clone that drifts (e.g. to the border, where
    // the experts never go) has no data there. Each round plays the clone on the expert
    // scenarios, labels every visited state with the expert's action, and clones again on all
    // data (actor only; the critic keeps its TD(1) fit to the experts' returns).
    let mut extra: Vec<ExpertData> = Vec::new();
    let mut pick = if t.bc_select_by_eval {
        Some((judge(l, 0)?, l.actor.p.clone()))
    } else {
        None
    };
    for round in 0..t.bc_dagger_rounds {
        extra.push(record(cfg, &runs, EXPERT_SEED, Some(l))?);
        fit.dagger_round(l, &extra, round, best[1], rng, &mut log)?;
        if let Some((best, p)) = pick.as_mut() {
            let score = judge(l, round + 1)?;
            if score > *best {
                (*best, *p) = (score, l.actor.p.clone());
            }
        }
    }
    // Further rounds are driven by the latest clone; RL starts from the best one.
    if let Some((_, p)) = pick {
        l.actor.p = p;
    }
    start_rl(l, t);
    Ok(())
}

/// Records the expert episodes and the held-out one, and starts reward scaling (the returns are
/// rescaled in place) and observation normalisation from them.
fn record_experts(
    l: &mut Learner,
    cfg: &Config,
    p: &Params,
    runs: &[(&str, u32)],
) -> Result<(ExpertData, ExpertData), UpdateError> {
    let n = p.n;
    let mut train = record(cfg, runs, EXPERT_SEED, None)?;
    // Early stopping watches one held-out episode of the main expert (the one with most episodes).
    let main = runs
        .iter()
        .max_by_key(|&&(_, e)| e)
        .map_or("acs-first", |r| r.0);
    let mut held = record(cfg, &[(main, 1)], EXPERT_SEED + 1000, None)?;
    // Reward scaling starts from the experts' discounted returns; the critic is then fitted to
    // returns on the scale RL will train it on.
    if let Some(rs) = l.reward_scale.as_mut() {
        rs.stat.update(&train.returns);
        let f = rs.factor();
        for g in train.returns.iter_mut().chain(held.returns.iter_mut()) {
            *g *= f;
        }
    }
    // Observation normalisation starts from the experts' observations; the fresh networks'
    // initialisation is read as one for normalised inputs.
    if l.obs_norm.is_some() {
        let idx: Vec<usize> = (0..train.replay.len).collect();
        let mut obs = crate::env::ObsBatch::new(idx.len(), n, train.replay.k);
        let mut scratch = Default::default();
        train
            .replay
            .build_obs(p, &idx, false, &mut obs, &mut scratch);
        let mut norm = super::normalize::ObsNorm::default();
        norm.observe(&obs);
        l.init_obs_norm(norm)?;
    }
    Ok((train, held))
}

/// What the cloning epochs share: the scenario, the batch size, the expert data and the
/// held-out episode, and one batch buffer.
struct Fit<'a> {
    t: &'a TrainConfig,
    p: &'a Params,
    n: usize,
    uses_action: bool,
    bs: usize,
    train: &'a ExpertData,
    held: &'a ExpertData,
    held_idx: Vec<usize>,
    batch: Batch,
}

impl Fit<'_> {
    /// Behaviour-clones the actor and fits the critics by TD(1) on the experts, each network
    /// early-stopped on the held-out loss, and leaves each at its best parameters. Returns the
    /// best held-out losses (actor, critic, second critic).
    fn clone_experts(
        &mut self,
        l: &mut Learner,
        rng: &mut SplitMix64,
        log: &mut impl FnMut(&EpochLog),
    ) -> Result<[f32; 3], UpdateError> {
        let t = self.t;
        let mut order: Vec<usize> = (0..self.train.replay.len).collect();
        // Networks: 0 actor (BC), 1 critic (TD(1)), 2 the second critic of TD3 / SAC (TD(1) from
        // its own initialisation, so that the twin critics differ: a copy of critic 1 would stay
        // equal to it through RL, identical targets and batches, and min(Q1, Q2) would be Q1).
        let twin = l.critic2.is_some();
        let mut best = [f32::INFINITY; 3];
        let mut best_p = [
            l.actor.p.clone(),
            l.critic.p.clone(),
            l.critic2.as_ref().map(|c| c.p.clone()).unwrap_or_default(),
        ];
        let mut stale = [0, 0, if twin { 0 } else { t.bc_patience }];
        for epoch in 0..t.bc_max_epochs {
            // Fisher-Yates with the trainer's stream.
            for i in (1..order.len()).rev() {
                order.swap(i, rng.below(i as u64 + 1) as usize);
            }
            let active = stale.map(|s| s < t.bc_patience);
            let (bc, td1, nb) = self.train_epoch(l, &order, active)?;
            let val = self.held_losses(l, active)?;
            for j in 0..3 {
                if stale[j] >= t.bc_patience {
                    continue;
                }
                if val[j] < best[j] {
                    best[j] = val[j];
                    best_p[j] = match j {
                        0 => l.actor.p.clone(),
                        1 => l.critic.p.clone(),
                        _ => l.critic2.as_ref().map(|c| c.p.clone()).unwrap_or_default(),
                    };
                    stale[j] = 0;
                } else {
                    stale[j] += 1;
                }
            }
            log(&EpochLog {
                epoch,
                bc: active[0].then_some(bc / nb),
                bc_val: val[0],
                td1: active[1].then_some(td1 / nb),
                td1_val: val[1],
            });
            if stale.iter().all(|&s| s >= t.bc_patience) {
                break;
            }
        }
        let [ba, bc, bc2] = best_p;
        l.actor.p = ba;
        l.critic.p = bc;
        if let Some(c2) = l.critic2.as_mut() {
            c2.p = bc2;
        }
        Ok(best)
    }

    /// One training epoch over the expert slots in `order` for the `active` networks: the summed
    /// BC and TD(1) losses and the number of batches.
    fn train_epoch(
        &mut self,
        l: &mut Learner,
        order: &[usize],
        active: [bool; 3],
    ) -> Result<(f32, f32, f32), UpdateError> {
        let (p, n, uses_action) = (self.p, self.n, self.uses_action);
        let (mut bc, mut td1, mut nb) = (0f32, 0f32, 0f32);
        for chunk in order.chunks(self.bs) {
            self.batch.load(&self.train.replay, p, chunk);
            let g = returns_of(self.train, chunk, n);
            if active[0] {
                bc += bc_td1_pass(&mut l.actor, false, uses_action, &self.batch, &g, true)?;
            }
            if active[1] {
                td1 += bc_td1_pass(&mut l.critic, true, uses_action, &self.batch, &g, true)?;
            }
            if let Some(c2) = l.critic2.as_mut().filter(|_| active[2]) {
                bc_td1_pass(c2, true, uses_action, &self.batch, &g, true)?;
            }
            nb += 1.0;
        }
        Ok((bc, td1, nb))
    }

    /// The mean held-out losses (actor BC, critic TD(1), second critic TD(1) while `active[2]`).
    fn held_losses(&mut self, l: &mut Learner, active: [bool; 3]) -> Result<[f32; 3], UpdateError> {
        let (p, n, uses_action) = (self.p, self.n, self.uses_action);
        let (mut bv, mut tv, mut tv2, mut nv) = (0f32, 0f32, 0f32, 0f32);
        for chunk in self.held_idx.chunks(self.bs) {
            self.batch.load(&self.held.replay, p, chunk);
            let g = returns_of(self.held, chunk, n);
            bv += bc_td1_pass(&mut l.actor, false, uses_action, &self.batch, &g, false)?;
            tv += bc_td1_pass(&mut l.critic, true, uses_action, &self.batch, &g, false)?;
            if let Some(c2) = l.critic2.as_mut().filter(|_| active[2]) {
                tv2 += bc_td1_pass(c2, true, uses_action, &self.batch, &g, false)?;
            }
            nv += 1.0;
        }
        Ok([bv / nv, tv / nv, tv2 / nv])
    }

    /// One DAgger round's cloning: the actor is cloned on the experts' and the `extra` labelled
    /// data, early-stopped on the held-out loss, and left at its best parameters. `td1_val` is
    /// the critic's held-out loss the log lines repeat.
    fn dagger_round(
        &mut self,
        l: &mut Learner,
        extra: &[ExpertData],
        round: u32,
        td1_val: f32,
        rng: &mut SplitMix64,
        log: &mut impl FnMut(&EpochLog),
    ) -> Result<(), UpdateError> {
        let (t, p, bs, uses_action) = (self.t, self.p, self.bs, self.uses_action);
        let train = self.train;
        let mut best_v = f32::INFINITY;
        let mut best_a = l.actor.p.clone();
        let mut stale = 0;
        for epoch in 0..t.bc_max_epochs {
            let mut chunks: Vec<(usize, Vec<usize>)> = Vec::new();
            for (di, d) in std::iter::once(train).chain(extra.iter()).enumerate() {
                let mut o: Vec<usize> = (0..d.replay.len).collect();
                for i in (1..o.len()).rev() {
                    o.swap(i, rng.below(i as u64 + 1) as usize);
                }
                chunks.extend(o.chunks(bs).map(|c| (di, c.to_vec())));
            }
            for i in (1..chunks.len()).rev() {
                chunks.swap(i, rng.below(i as u64 + 1) as usize);
            }
            let (mut bc, mut nb) = (0f32, 0f32);
            for (di, c) in &chunks {
                let d = if *di == 0 { train } else { &extra[di - 1] };
                self.batch.load(&d.replay, p, c);
                bc += bc_td1_pass(&mut l.actor, false, uses_action, &self.batch, &[], true)?;
                nb += 1.0;
            }
            let (mut bv, mut nv) = (0f32, 0f32);
            for c in self.held_idx.chunks(bs) {
                self.batch.load(&self.held.replay, p, c);
                bv += bc_td1_pass(&mut l.actor, false, uses_action, &self.batch, &[], false)?;
                nv += 1.0;
            }
            let v = bv / nv;
            log(&EpochLog {
                epoch: t.bc_max_epochs * (round + 1) + epoch,
                bc: Some(bc / nb),
                bc_val: v,
                td1: None,
                td1_val,
            });
            if v < best_v {
                best_v = v;
                best_a = l.actor.p.clone();
                stale = 0;
            } else {
                stale += 1;
                if stale >= t.bc_patience {
                    break;
                }
            }
        }
        l.actor.p = best_a;
        Ok(())
    }
}

/// Readies `l` for RL: every target starts at its net, and every network gets fresh Adam
/// moments at RL's learning rates (the pre-training moments belong to other losses).
fn start_rl(l: &mut Learner, t: &TrainConfig) {
    for s in l.slots_mut() {
        s.target = s.p.clone();
    }
    let (alr, clr) = (t.actor_lr(), t.critic_lr);
    l.actor.adam = Adam::new(
        AdamConfig {
            lr: alr,
            clip_norm: Some(t.grad_clip),
            ..AdamConfig::default()
        },
        l.actor.p.len(),
    );
    for s in [Some(&mut l.critic), l.critic2.as_mut()]
        .into_iter()
        .flatten()
    {
        s.adam = Adam::new(
            AdamConfig {
                lr: clr,
                clip_norm: Some(t.grad_clip),
                ..AdamConfig::default()
            },
            s.p.len(),
        );
    }
}
