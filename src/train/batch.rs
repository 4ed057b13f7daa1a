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
    /// (`train::ddpg::device_obs_applies`).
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
