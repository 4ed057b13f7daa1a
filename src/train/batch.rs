//! A sampled training batch: whole replay slots, expanded to all their agents
//! (`B = slots * N`), observations rebuilt by the environment's own `observe_env`: on the host,
//! or (with [`Batch::device_obs`], the fused device update) on the device from the sampled
//! slots' compact states ([`Batch::states`]).

use crate::env::slot_state::SlotBatch;
use crate::env::{ObsBatch, Params};
use crate::train::replay::{ObsScratch, Replay};
use crate::train::rng::SplitMix64;

/// Buffers of one batch, reused across updates.
#[derive(Debug, Default)]
pub struct Batch {
    pub idx: Vec<usize>,
    pub obs: ObsBatch,
    pub next: ObsBatch,
    /// `[B, 2]`
    pub act: Vec<f32>,
    /// `[B]`
    pub rew: Vec<f32>,
    /// `[S]` per slot; [`Batch::done_agent`] per agent.
    pub done: Vec<f32>,
    /// `[S]` bootstrap discount per slot (`gamma^m` of an m-step return, [`Batch::sample_n`]);
    /// empty: one-step, `gamma` ([`Batch::discount`]).
    pub disc: Vec<f32>,
    /// Set by the caller before sampling: leave `obs` and `next` empty and gather the compact
    /// states of `s` and `s'` into `states` instead, for the device to observe
    /// (`train::algo::common::offpolicy::device_obs_applies`).
    pub device_obs: bool,
    /// With `device_obs`: the states of `s` (envs `0..S`) and `s'` (`S..2S`),
    /// `Replay::slot_batch`; else empty.
    pub states: SlotBatch,
    /// The scenario of `states` (kept from the first device sample: one scenario per batch).
    pub params: Option<Params>,
    /// UAVs per slot.
    n: usize,
    last: Vec<usize>,
    scratch: ObsScratch,
}

impl Batch {
    /// Samples `slots` slots uniformly and rebuilds their observations.
    pub fn sample(&mut self, replay: &Replay, p: &Params, slots: usize, rng: &mut SplitMix64) {
        let mut idx = std::mem::take(&mut self.idx);
        replay.sample(rng, slots, &mut idx);
        self.load(replay, p, &idx);
        self.idx = idx;
    }

    /// Loads the given slots.
    pub fn load(&mut self, replay: &Replay, p: &Params, idx: &[usize]) {
        replay.gather(idx, &mut self.act, &mut self.rew, &mut self.done);
        self.load_obs(replay, p, idx, idx);
    }

    /// Rebuilds the observations of slots `idx` and the `next` states of slots `next_idx` (with
    /// `device_obs`: their compact states instead).
    fn load_obs(&mut self, replay: &Replay, p: &Params, idx: &[usize], next_idx: &[usize]) {
        let (n, k) = (replay.n, replay.k);
        self.n = n;
        if self.device_obs {
            self.obs = ObsBatch::default();
            self.next = ObsBatch::default();
            if self.params.is_none() {
                self.params = Some(p.clone());
            }
            // Sampled indices are within the ring, so this cannot fail; an error leaves the
            // states empty, which the device update refuses.
            if replay
                .slot_batch(p, (idx, next_idx), &mut self.states, &mut self.scratch)
                .is_err()
            {
                self.states = SlotBatch::default();
            }
            return;
        }
        self.states = SlotBatch::default();
        if self.obs.envs != idx.len() || self.obs.n != n || self.obs.k != k {
            self.obs = ObsBatch::new(idx.len(), n, k);
            self.next = ObsBatch::new(idx.len(), n, k);
        }
        replay.build_obs(p, idx, false, &mut self.obs, &mut self.scratch);
        replay.build_obs(p, next_idx, true, &mut self.next, &mut self.scratch);
    }

    /// Samples `slots` slots uniformly with `steps`-step returns ([`Replay::n_step`]; `envs`
    /// records per ring slot): the rewards are discounted sums, `next` is the state after the
    /// last slot followed, and `disc` its discount. `steps == 1` is [`Batch::sample`].
    pub fn sample_n(
        &mut self,
        replay: &Replay,
        p: &Params,
        slots: usize,
        (steps, envs, gamma): (usize, usize, f32),
        rng: &mut SplitMix64,
    ) {
        if steps <= 1 {
            self.sample(replay, p, slots, rng);
            self.disc.clear();
            return;
        }
        let (mut idx, mut last) = (
            std::mem::take(&mut self.idx),
            std::mem::take(&mut self.last),
        );
        replay.sample(rng, slots, &mut idx);
        replay.gather(&idx, &mut self.act, &mut self.rew, &mut self.done);
        replay.n_step(
            &idx,
            envs,
            steps,
            gamma,
            &mut self.rew,
            &mut self.done,
            &mut self.disc,
            &mut last,
        );
        self.load_obs(replay, p, &idx, &last);
        self.idx = idx;
        self.last = last;
    }

    /// Adds `train.link_shaping`'s potential-based term to the sampled rewards: per agent
    /// `w (ramp(s) - gamma' (1 - done) ramp(s'))` ([`Replay::link_ramp`]; the potential is `-w
    /// ramp`), `s` the sampled slot's state, `s'` the bootstrap state of its target and `gamma'`
    /// its discount, so an m-step return gets the telescoped sum of its m one-step terms.
    pub fn shape_links(
        &mut self,
        replay: &Replay,
        r_comm: f32,
        (w, margin): (f32, f32),
        gamma: f32,
    ) {
        let n = self.n;
        let (mut before, mut after) = (vec![0f32; n], vec![0f32; n]);
        for (r, &s) in self.idx.iter().enumerate() {
            let boot = if self.disc.is_empty() {
                s
            } else {
                self.last[r]
            };
            let g = self.discount(r * n, gamma) * (1.0 - self.done[r]);
            replay.link_ramp(s, false, r_comm, margin, &mut before);
            replay.link_ramp(boot, true, r_comm, margin, &mut after);
            for i in 0..n {
                self.rew[r * n + i] += w * (before[i] - g * after[i]);
            }
        }
    }

    /// The bootstrap discount of agent `b`'s target (`gamma` for one-step batches).
    #[inline]
    pub fn discount(&self, b: usize, gamma: f32) -> f32 {
        if self.disc.is_empty() {
            gamma
        } else {
            self.disc[b / self.n]
        }
    }

    /// Agents in the batch.
    pub fn agents(&self) -> usize {
        self.rew.len()
    }

    /// Done flag of agent `b`.
    #[inline]
    pub fn done_agent(&self, b: usize) -> f32 {
        self.done[b / self.n]
    }

    /// Slots in the batch.
    pub fn slots(&self) -> usize {
        self.done.len()
    }

    /// UAVs per slot.
    pub fn uavs(&self) -> usize {
        self.n
    }

    /// Whether `obs` and `next` hold the batch's observations (not left to the device).
    pub fn has_host_obs(&self) -> bool {
        self.obs.envs == self.slots() && self.next.envs == self.slots()
    }

    /// An error unless [`Batch::has_host_obs`]: a host pass must not read a batch sampled for
    /// the device's observations.
    pub fn require_host_obs(&self) -> Result<(), crate::train::UpdateError> {
        match self.has_host_obs() {
            true => Ok(()),
            false => Err(crate::train::UpdateError::Other(
                "the batch was sampled for device-built observations (Batch::device_obs) but \
                 the update runs on the host"
                    .into(),
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::env::EnvBatch;

    /// The shaping of an m-step return is the discounted sum of its m one-step shapings (the
    /// potentials telescope), and a target that ends the episode has no potential after it.
    #[test]
    fn link_shaping_telescopes_over_n_step_returns_and_stops_at_the_episode_end() {
        let s: Vec<String> = ["env.num_uavs=3", "env.num_pois=25", "env.slots=8"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        // A small comm range, so the UAVs' random walk crosses the ramp.
        let mut c = Config::load(None, &s).unwrap();
        c.env.comm_range_m = 60.0;
        let p = Params::new(&c);
        let (envs, n) = (2, 3);
        let mut env = EnvBatch::new(&c, envs);
        env.reset(&[7, 8]);
        let cap = envs * 8;
        let mut r =
            Replay::with_bytes(3, 25, (Replay::bytes_per_slot(3, 25) * cap) as u64, envs).unwrap();
        let mut pol = crate::policy::baseline("random").unwrap();
        pol.reset(&env);
        let mut a = vec![0f32; envs * n * 2];
        for _ in 0..8 {
            pol.act(&env, &mut a);
            let base = r.begin_slot(&env);
            env.step(&a);
            r.end_slot(&env, base, &a);
        }
        let (g, w, margin, rc) = (0.9f32, 1.5f32, 0.5f32, 60.0f32);
        // One-step shaped rewards of every record (record of slot t, env e: t * envs + e).
        let all: Vec<usize> = (0..cap).collect();
        let mut one = Batch::default();
        one.load(&r, &p, &all);
        one.idx = all.clone();
        let raw = one.rew.clone();
        one.shape_links(&r, rc, (w, margin), g);
        assert!(
            one.rew.iter().zip(&raw).any(|(a, b)| (a - b).abs() > 1e-3),
            "the walk never reached the ramp"
        );
        // Record by record against the potentials themselves.
        let (mut b, mut f) = (vec![0f32; n], vec![0f32; n]);
        for (rec, &done) in all.iter().zip(&one.done) {
            r.link_ramp(*rec, false, rc, margin, &mut b);
            r.link_ramp(*rec, true, rc, margin, &mut f);
            for i in 0..n {
                let want = raw[rec * n + i] + w * (b[i] - g * (1.0 - done) * f[i]);
                assert!((one.rew[rec * n + i] - want).abs() < 1e-6);
            }
        }
        // m-step returns from slot 3 (3 steps, not done) and slot 6 (the episode ends at 7).
        for (slot, steps, want_m) in [(3usize, 3usize, 3usize), (6, 5, 2)] {
            for e in 0..envs {
                let idx = [slot * envs + e];
                let mut nb = Batch::default();
                nb.load(&r, &p, &idx);
                nb.idx = idx.to_vec();
                r.n_step(
                    &idx,
                    envs,
                    steps,
                    g,
                    &mut nb.rew,
                    &mut nb.done,
                    &mut nb.disc,
                    &mut nb.last,
                );
                nb.shape_links(&r, rc, (w, margin), g);
                assert_eq!(nb.disc[0], g.powi(want_m as i32));
                for i in 0..n {
                    let want: f32 = (0..want_m)
                        .map(|j| g.powi(j as i32) * one.rew[((slot + j) * envs + e) * n + i])
                        .sum();
                    let got = nb.rew[i];
                    assert!(
                        (got - want).abs() < 1e-5,
                        "slot {slot} env {e} uav {i}: {got} vs {want}"
                    );
                }
            }
        }
    }
}
