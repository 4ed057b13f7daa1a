//! Replay buffer of whole slots (all UAVs of one env in one slot), stored compactly: the per-env
//! state a slot's observations are rebuilt from (UAV x, y, energy, chi; per-PoI coverage counts
//! and n_tk; slot index; episode seed, from which the PoI layout is re-drawn), never padded
//! per-agent observations. Observations of a sampled batch are rebuilt with the environment's own
//! `observe_env`, so they cannot drift from what the policy saw.
//!
//! Bytes per slot: `2 * (16 N + 3 K) + 12 N + 13` (877 B at N = 6, K = 100), against
//! `2 * 4 * (5 + 30 + 5 + 400 + 100) * N ≈ 26 kB` for padded observations.

use crate::env::{layout, observe_env, slot_state::SlotBatch, EnvBatch, ObsBatch, Params};
use crate::train::rng::SplitMix64;
use std::io::{Read, Write};
use std::path::Path;

/// Errors of the replay buffer.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("train.replay_bytes = {bytes} holds {slots} slots, fewer than one slot of all {envs} envs; raise it to at least {need}")]
    TooSmall {
        bytes: u64,
        slots: usize,
        envs: usize,
        need: u64,
    },
    #[error("replay file `{path}`: {reason}")]
    File { path: String, reason: String },
    #[error("replay: {0}")]
    Shape(String),
}

pub use crate::env::slot_state::SlotState;

/// One decoded replay slot (see [`Replay::slot`]): UAV `[x, y, energy, chi]` per UAV before and
/// after, coverage counts and `n_tk` per PoI before and after, and the rest.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplaySlot {
    pub uav: Vec<f32>,
    pub uav_next: Vec<f32>,
    pub cov: Vec<u16>,
    pub cov_next: Vec<u16>,
    pub ntk: Vec<u8>,
    pub ntk_next: Vec<u8>,
    pub t: u32,
    pub act: Vec<f32>,
    pub rew: Vec<f32>,
    pub seed: u64,
    pub done: bool,
}

/// UAV fields stored per UAV: x, y, energy, chi.
const UAV_F: usize = 4;

/// The buffer; a ring over slots.
#[derive(Debug, Clone, PartialEq)]
pub struct Replay {
    pub n: usize,
    pub k: usize,
    pub cap: usize,
    /// Valid slots.
    pub len: usize,
    /// Next slot to write.
    pub head: usize,
    uav: Vec<f32>,
    uav_next: Vec<f32>,
    cov: Vec<u16>,
    cov_next: Vec<u16>,
    ntk: Vec<u8>,
    ntk_next: Vec<u8>,
    t: Vec<u32>,
    act: Vec<f32>,
    rew: Vec<f32>,
    seed: Vec<u64>,
    done: Vec<u8>,
}

impl Replay {
    pub fn bytes_per_slot(n: usize, k: usize) -> usize {
        2 * (UAV_F * 4 * n + 3 * k) + 12 * n + 13
    }

    /// The error [`Replay::with_bytes`] would give, without allocating (checked before a run
    /// writes anything); else the capacity in slots.
    pub fn check_bytes(n: usize, k: usize, bytes: u64, envs: usize) -> Result<usize, ReplayError> {
        let per = Self::bytes_per_slot(n, k) as u64;
        let cap = (bytes / per) as usize;
        if cap < envs {
            return Err(ReplayError::TooSmall {
                bytes,
                slots: cap,
                envs,
                need: per * envs as u64,
            });
        }
        Ok(cap)
    }

    /// A buffer of at most `bytes` bytes, for batches of `envs` envs.
    pub fn with_bytes(n: usize, k: usize, bytes: u64, envs: usize) -> Result<Self, ReplayError> {
        let cap = Self::check_bytes(n, k, bytes, envs)?;
        Ok(Self {
            n,
            k,
            cap,
            len: 0,
            head: 0,
            uav: vec![0.0; cap * n * UAV_F],
            uav_next: vec![0.0; cap * n * UAV_F],
            cov: vec![0; cap * k],
            cov_next: vec![0; cap * k],
            ntk: vec![0; cap * k],
            ntk_next: vec![0; cap * k],
            t: vec![0; cap],
            act: vec![0.0; cap * n * 2],
            rew: vec![0.0; cap * n],
            seed: vec![0; cap],
            done: vec![0; cap],
        })
    }

    /// The newest `count` records (at most `len`), oldest first: what the last rollout wrote.
    pub fn newest(&self, count: usize) -> Vec<usize> {
        let c = count.min(self.len);
        (0..c)
            .map(|i| (self.head + self.cap - c + i) % self.cap)
            .collect()
    }

    /// Memory held, in bytes.
    pub fn bytes(&self) -> usize {
        self.cap * Self::bytes_per_slot(self.n, self.k)
    }

    fn write_state(st: &SlotState, e: usize, uav: &mut [f32], cov: &mut [u16], ntk: &mut [u8]) {
        let (n, k) = (uav.len() / UAV_F, cov.len());
        for i in 0..n {
            let b = e * n + i;
            uav[i * UAV_F..(i + 1) * UAV_F].copy_from_slice(&[
                st.x[b],
                st.y[b],
                st.energy[b],
                st.chi[b] as f32,
            ]);
        }
        for kk in 0..k {
            cov[kk] = st.cov_count[e * k + kk] as u16;
            ntk[kk] = st.n_tk[e * k + kk] as u8;
        }
    }

    /// Records the state of every env before a step; returns the first ring slot used. Call
    /// [`Replay::end_slot`] after the step with the same base.
    pub fn begin_slot(&mut self, env: &EnvBatch) -> usize {
        let base = self.head;
        self.write_before(&SlotState::of(env), &env.seeds);
        base
    }

    fn write_before(&mut self, st: &SlotState, seeds: &[u64]) {
        let (n, k) = (self.n, self.k);
        for (e, &seed) in seeds.iter().enumerate() {
            let s = (self.head + e) % self.cap;
            Self::write_state(
                st,
                e,
                &mut self.uav[s * n * UAV_F..(s + 1) * n * UAV_F],
                &mut self.cov[s * k..(s + 1) * k],
                &mut self.ntk[s * k..(s + 1) * k],
            );
            self.t[s] = st.t;
            self.seed[s] = seed;
        }
    }

    /// Records actions, rewards and the next state of the slot begun at `base`.
    pub fn end_slot(&mut self, env: &EnvBatch, base: usize, actions: &[f32]) {
        let done = env.t == env.p.slots;
        self.head = base;
        self.write_after(&SlotState::of(env), env.envs, actions, &env.reward, done);
    }

    fn write_after(
        &mut self,
        st: &SlotState,
        envs: usize,
        actions: &[f32],
        rewards: &[f32],
        done: bool,
    ) {
        let (n, k) = (self.n, self.k);
        let base = self.head;
        for e in 0..envs {
            let s = (base + e) % self.cap;
            Self::write_state(
                st,
                e,
                &mut self.uav_next[s * n * UAV_F..(s + 1) * n * UAV_F],
                &mut self.cov_next[s * k..(s + 1) * k],
                &mut self.ntk_next[s * k..(s + 1) * k],
            );
            self.act[s * n * 2..(s + 1) * n * 2]
                .copy_from_slice(&actions[e * n * 2..(e + 1) * n * 2]);
            self.rew[s * n..(s + 1) * n].copy_from_slice(&rewards[e * n..(e + 1) * n]);
            self.done[s] = u8::from(done);
        }
        self.head = (base + envs) % self.cap;
        self.len = (self.len + envs).min(self.cap);
    }

    /// Records one slot of every env from plain arrays (what the GPU rollout downloads once
    /// per rollout): the state before and after the step, the envs' episode seeds, actions
    /// `[E, N, 2]`, rewards `[E, N]` and whether the step ended the episode. For the same
    /// states this writes the same bytes as [`Replay::begin_slot`] + [`Replay::end_slot`]
    /// (`tests/train_gpu.rs`). Returns the first ring slot used.
    pub fn push_slot(
        &mut self,
        before: &SlotState,
        after: &SlotState,
        seeds: &[u64],
        actions: &[f32],
        rewards: &[f32],
        done: bool,
    ) -> Result<usize, ReplayError> {
        let (n, k, envs) = (self.n, self.k, seeds.len());
        let ok = envs <= self.cap
            && before.fits(envs, n, k)
            && after.fits(envs, n, k)
            && actions.len() == envs * n * 2
            && rewards.len() == envs * n;
        if !ok {
            return Err(ReplayError::Shape(format!(
                "push_slot: {envs} envs of N = {n}, K = {k} (capacity {}), {} actions, {} rewards",
                self.cap,
                actions.len(),
                rewards.len()
            )));
        }
        let base = self.head;
        self.write_before(before, seeds);
        self.write_after(after, envs, actions, rewards, done);
        Ok(base)
    }

    /// One stored slot, decoded (tests and tools compare buffers with this).
    pub fn slot(&self, s: usize) -> Option<ReplaySlot> {
        if s >= self.cap {
            return None;
        }
        let (n, k) = (self.n, self.k);
        Some(ReplaySlot {
            uav: self.uav[s * n * UAV_F..(s + 1) * n * UAV_F].to_vec(),
            uav_next: self.uav_next[s * n * UAV_F..(s + 1) * n * UAV_F].to_vec(),
            cov: self.cov[s * k..(s + 1) * k].to_vec(),
            cov_next: self.cov_next[s * k..(s + 1) * k].to_vec(),
            ntk: self.ntk[s * k..(s + 1) * k].to_vec(),
            ntk_next: self.ntk_next[s * k..(s + 1) * k].to_vec(),
            t: self.t[s],
            act: self.act[s * n * 2..(s + 1) * n * 2].to_vec(),
            rew: self.rew[s * n..(s + 1) * n].to_vec(),
            seed: self.seed[s],
            done: self.done[s] != 0,
        })
    }

    /// `count` slot indices drawn uniformly (with replacement) from the valid slots.
    pub fn sample(&self, rng: &mut SplitMix64, count: usize, idx: &mut Vec<usize>) {
        idx.clear();
        // Valid slots are the `len` slots before `head` (the ring is full once len == cap).
        let start = (self.head + self.cap - self.len) % self.cap;
        for _ in 0..count {
            idx.push((start + rng.below(self.len as u64) as usize) % self.cap);
        }
    }

    /// Rebuilds the observations of the sampled slots (`next` = of the state after the slot)
    /// into `obs` (`envs = idx.len()`), with the environment's own `observe_env`.
    pub fn build_obs(
        &self,
        p: &Params,
        idx: &[usize],
        next: bool,
        obs: &mut ObsBatch,
        scratch: &mut ObsScratch,
    ) {
        let (n, k) = (self.n, self.k);
        assert!(
            obs.envs == idx.len() && obs.n == n && obs.k == k,
            "ObsBatch shape"
        );
        scratch.ensure(n, k);
        let nb = crate::env::nbr_slots(n);
        for (r, &s) in idx.iter().enumerate() {
            let sc = &mut *scratch;
            let uav = (&mut sc.x[..], &mut sc.y[..], &mut sc.e[..], &mut sc.chi[..]);
            self.unpack(s, next, uav, (&mut sc.cov[..], &mut sc.ntk[..]));
            self.layout_into(p, s, scratch);
            let t = self.t[s] + u32::from(next);
            observe_env(
                p,
                t,
                &scratch.x,
                &scratch.y,
                &scratch.e,
                &scratch.chi,
                &scratch.px,
                &scratch.py,
                &scratch.cov,
                &scratch.ntk,
                &mut obs.self_feat[r * n * 5..(r + 1) * n * 5],
                &mut obs.nbr_feat[r * n * nb * 5..(r + 1) * n * nb * 5],
                &mut obs.nbr_mask[r * n * nb..(r + 1) * n * nb],
                &mut obs.poi_feat[r * k * 4..(r + 1) * k * 4],
                &mut obs.poi_mask[r * n * k..(r + 1) * n * k],
            );
        }
    }

    /// The compact states of the sampled slots for observing them on the device
    /// ([`SlotBatch`], `gpu::GpuEnv::upload_slots`): envs `0..S` the states before slots `idx`,
    /// envs `S..2S` the states after slots `next_idx` (`S = idx.len() = next_idx.len()`), each
    /// with its slot index and its episode's PoI layout, exactly what [`Replay::build_obs`] hands
    /// `observe_env` for the same slots.
    pub fn slot_batch(
        &self,
        p: &Params,
        (idx, next_idx): (&[usize], &[usize]),
        out: &mut SlotBatch,
        scratch: &mut ObsScratch,
    ) -> Result<(), ReplayError> {
        let (n, k, s) = (self.n, self.k, idx.len());
        if next_idx.len() != s || idx.iter().chain(next_idx).any(|&i| i >= self.cap) {
            return Err(ReplayError::Shape(format!(
                "slot_batch: {} next slots for {s} slots, capacity {}",
                next_idx.len(),
                self.cap
            )));
        }
        out.ensure(2 * s, n, k);
        scratch.ensure(n, k);
        for (r, next) in (0..2 * s).map(|r| (r, r >= s)) {
            let slot = if next { next_idx[r - s] } else { idx[r] };
            let (un, uk) = (r * n..(r + 1) * n, r * k..(r + 1) * k);
            let uav = (
                &mut out.x[un.clone()],
                &mut out.y[un.clone()],
                &mut out.energy[un.clone()],
                &mut out.chi[un],
            );
            let poi = (&mut out.cov_count[uk.clone()], &mut out.n_tk[uk]);
            self.unpack(slot, next, uav, poi);
            self.layout_into(p, slot, scratch);
            out.poi_x[r * k..(r + 1) * k].copy_from_slice(&scratch.px);
            out.poi_y[r * k..(r + 1) * k].copy_from_slice(&scratch.py);
            out.t[r] = self.t[slot] + u32::from(next);
        }
        Ok(())
    }

    /// Slot `s`'s state before it (`next`: after it) into `[N]` UAV arrays (x, y, energy, chi)
    /// and `[K]` PoI arrays (coverage counts, `n_tk`): what [`Replay::build_obs`] and
    /// [`Replay::slot_batch`] hand `observe_env`.
    fn unpack(
        &self,
        s: usize,
        next: bool,
        (x, y, e, chi): (&mut [f32], &mut [f32], &mut [f32], &mut [u32]),
        (cov_out, ntk_out): (&mut [u32], &mut [u32]),
    ) {
        let (n, k) = (self.n, self.k);
        let (uav, cov, ntk) = if next {
            (&self.uav_next, &self.cov_next, &self.ntk_next)
        } else {
            (&self.uav, &self.cov, &self.ntk)
        };
        let u = &uav[s * n * UAV_F..(s + 1) * n * UAV_F];
        for i in 0..n {
            x[i] = u[i * UAV_F];
            y[i] = u[i * UAV_F + 1];
            e[i] = u[i * UAV_F + 2];
            chi[i] = u[i * UAV_F + 3] as u32;
        }
        for kk in 0..k {
            cov_out[kk] = cov[s * k + kk] as u32;
            ntk_out[kk] = ntk[s * k + kk] as u32;
        }
    }

    /// Draws slot `s`'s PoI layout into `scratch` unless it holds it already.
    fn layout_into(&self, p: &Params, s: usize, scratch: &mut ObsScratch) {
        let ec = &p.cfg.env;
        // The grid does not depend on the seed: drawn once. Random layouts: per episode seed.
        let grid = ec.layout == crate::config::Layout::Grid;
        let stale = if grid {
            !scratch.layout_fixed
        } else {
            scratch.layout_seed != Some(self.seed[s])
        };
        if stale {
            layout::place_pois(
                ec.layout,
                p.side,
                ec.clusters,
                ec.cluster_sigma_m,
                self.seed[s],
                &mut scratch.px,
                &mut scratch.py,
            );
            scratch.layout_seed = Some(self.seed[s]);
            scratch.layout_fixed = grid;
        }
    }

    /// `train.link_shaping`'s ramp of slot `s`'s state before it (`next`: after it), per UAV
    /// into `out` `[N]`: `min(1, max(0, d / r_comm - margin))`, `d` the distance to the nearest
    /// other UAV alive (energy > 0, as the env counts neighbours), 0 for a UAV not alive or
    /// alone in the scenario, 1 for one whose every other UAV is down (the env counts it lost).
    pub fn link_ramp(&self, s: usize, next: bool, r_comm: f32, margin: f32, out: &mut [f32]) {
        let n = self.n;
        let uav = if next { &self.uav_next } else { &self.uav };
        let u = &uav[s * n * UAV_F..(s + 1) * n * UAV_F];
        let (x, y, e) = (
            |i: usize| u[i * UAV_F],
            |i: usize| u[i * UAV_F + 1],
            |i: usize| u[i * UAV_F + 2],
        );
        for (i, o) in out.iter_mut().enumerate().take(n) {
            *o = 0.0;
            if n < 2 || e(i) <= 0.0 {
                continue;
            }
            let d2 = (0..n)
                .filter(|&j| j != i && e(j) > 0.0)
                .map(|j| (x(j) - x(i)).powi(2) + (y(j) - y(i)).powi(2))
                .fold(f32::INFINITY, f32::min);
            *o = (d2.sqrt() / r_comm - margin).clamp(0.0, 1.0);
        }
    }

    /// Actions `[S, N, 2]`, rewards `[S, N]` and done flags `[S]` of the sampled slots.
    pub fn gather(
        &self,
        idx: &[usize],
        act: &mut Vec<f32>,
        rew: &mut Vec<f32>,
        done: &mut Vec<f32>,
    ) {
        let n = self.n;
        act.clear();
        rew.clear();
        done.clear();
        for &s in idx {
            act.extend_from_slice(&self.act[s * n * 2..(s + 1) * n * 2]);
            rew.extend_from_slice(&self.rew[s * n..(s + 1) * n]);
            done.push(self.done[s] as f32);
        }
    }

    /// n-step returns of the sampled records `idx` (a ring of `envs` records per slot, so the
    /// next slot of the env of record `s` is `s + envs`): per agent `sum_{j<m} gamma^j r_j`,
    /// following the env for up to `steps` slots and stopping at the episode's end or at the
    /// newest record. Writes the rewards `[S * N]`, the done flag and the bootstrap discount
    /// `gamma^m` of each record, and the last record followed (its `next` state is the
    /// bootstrap state). `steps == 1` gives `gather`'s rewards and done flags.
    #[allow(clippy::too_many_arguments)]
    pub fn n_step(
        &self,
        idx: &[usize],
        envs: usize,
        steps: usize,
        gamma: f32,
        rew: &mut Vec<f32>,
        done: &mut Vec<f32>,
        disc: &mut Vec<f32>,
        last: &mut Vec<usize>,
    ) {
        let n = self.n;
        rew.clear();
        done.clear();
        disc.clear();
        last.clear();
        for &s in idx {
            let at = rew.len();
            rew.extend_from_slice(&self.rew[s * n..(s + 1) * n]);
            let (mut cur, mut g) = (s, gamma);
            for _ in 1..steps {
                // Records written after `cur`; the env's next slot exists once `envs` have been.
                let newer = (self.head + self.cap - 1 - cur) % self.cap;
                if self.done[cur] != 0 || newer < envs {
                    break;
                }
                cur = (cur + envs) % self.cap;
                for (acc, &r) in rew[at..].iter_mut().zip(&self.rew[cur * n..(cur + 1) * n]) {
                    *acc += g * r;
                }
                g *= gamma;
            }
            done.push(self.done[cur] as f32);
            disc.push(g);
            last.push(cur);
        }
    }

    /// Writes the buffer to `path` (atomic): a header (magic, N, K, capacity, len, head, CRC32
    /// of the payload), then the filled slots `0..len` of each array, little-endian. A ring that
    /// has not wrapped holds its slots at `0..len`, so a tiny run writes its few slots, not the
    /// whole `train.replay_bytes`.
    pub fn save(&self, path: &Path) -> Result<(), ReplayError> {
        let ferr = |e: &dyn std::fmt::Display| ReplayError::File {
            path: path.display().to_string(),
            reason: e.to_string(),
        };
        let mut crc = crc32fast::Hasher::new();
        let payload: Vec<&[u8]> = self
            .arrays()
            .map(|a| &a[..self.filled_bytes(a.len())])
            .to_vec();
        for p in &payload {
            crc.update(p);
        }
        let mut f = crate::report::AtomicFile::create(path).map_err(|e| ferr(&e))?;
        let w = f.writer();
        let hdr = [
            MAGIC,
            self.n as u64,
            self.k as u64,
            self.cap as u64,
            self.len as u64,
            self.head as u64,
            crc.finalize() as u64,
        ];
        let mut res = w.write_all(bytemuck::cast_slice(&hdr));
        for bytes in payload {
            if res.is_ok() {
                res = w.write_all(bytes);
            }
        }
        res.map_err(|e| ferr(&e))?;
        f.commit().map_err(|e| ferr(&e))
    }

    /// The bytes of slots `0..len` of an array of `total` bytes (`cap` slots).
    fn filled_bytes(&self, total: usize) -> usize {
        total / self.cap.max(1) * self.len
    }

    fn arrays(&self) -> [&[u8]; 11] {
        [
            bytemuck::cast_slice(&self.uav),
            bytemuck::cast_slice(&self.uav_next),
            bytemuck::cast_slice(&self.cov),
            bytemuck::cast_slice(&self.cov_next),
            &self.ntk,
            &self.ntk_next,
            bytemuck::cast_slice(&self.t),
            bytemuck::cast_slice(&self.act),
            bytemuck::cast_slice(&self.rew),
            bytemuck::cast_slice(&self.seed),
            &self.done,
        ]
    }

    fn arrays_mut(&mut self) -> [&mut [u8]; 11] {
        [
            bytemuck::cast_slice_mut(&mut self.uav),
            bytemuck::cast_slice_mut(&mut self.uav_next),
            bytemuck::cast_slice_mut(&mut self.cov),
            bytemuck::cast_slice_mut(&mut self.cov_next),
            &mut self.ntk,
            &mut self.ntk_next,
            bytemuck::cast_slice_mut(&mut self.t),
            bytemuck::cast_slice_mut(&mut self.act),
            bytemuck::cast_slice_mut(&mut self.rew),
            bytemuck::cast_slice_mut(&mut self.seed),
            &mut self.done,
        ]
    }

    /// Reads a buffer written by [`Replay::save`]; it must match `n`, `k` and the capacity, and
    /// its payload its checksum.
    pub fn load(
        path: &Path,
        n: usize,
        k: usize,
        bytes: u64,
        envs: usize,
    ) -> Result<Self, ReplayError> {
        let ferr = |r: String| ReplayError::File {
            path: path.display().to_string(),
            reason: r,
        };
        let mut file = std::fs::File::open(path).map_err(|e| ferr(e.to_string()))?;
        let mut hdr = [0u64; 7];
        file.read_exact(bytemuck::cast_slice_mut(&mut hdr))
            .map_err(|e| ferr(format!("header: {e}")))?;
        if hdr[0] == MAGIC_V1 {
            return Err(ferr(
                "an older replay format (no checksum); start the run afresh".into(),
            ));
        }
        if hdr[0] != MAGIC {
            return Err(ferr("not an acp-gpu replay file".into()));
        }
        let cap = Self::check_bytes(n, k, bytes, envs)?;
        if (hdr[1], hdr[2], hdr[3]) != (n as u64, k as u64, cap as u64) {
            return Err(ferr(format!(
                "made for N = {}, K = {}, {} slots; this run has N = {n}, K = {k}, {cap} slots",
                hdr[1], hdr[2], hdr[3]
            )));
        }
        // Only a full ring may have wrapped; one that has not keeps `head == len`.
        let (len, head) = (hdr[4], hdr[5]);
        if len > hdr[3] || head >= hdr[3].max(1) || (len < hdr[3] && head != len) {
            return Err(ferr("corrupt header".into()));
        }
        let mut r = Self::with_bytes(n, k, bytes, envs)?;
        r.len = len as usize;
        r.head = head as usize;
        let per_slot: Vec<usize> = r.arrays().map(|a| a.len() / cap).to_vec();
        let mut crc = crc32fast::Hasher::new();
        for (a, per) in r.arrays_mut().into_iter().zip(per_slot) {
            let buf = &mut a[..per * len as usize];
            file.read_exact(buf)
                .map_err(|e| ferr(format!("truncated: {e}")))?;
            crc.update(buf);
        }
        let mut extra = [0u8; 1];
        if file.read(&mut extra).map_err(|e| ferr(e.to_string()))? != 0 {
            return Err(ferr("trailing bytes".into()));
        }
        if crc.finalize() as u64 != hdr[6] {
            return Err(ferr("checksum mismatch: the payload is corrupt".into()));
        }
        Ok(r)
    }
}

const MAGIC: u64 = 0x3230_5950_4c52_4341; // "ACRLPY02"
const MAGIC_V1: u64 = 0x3130_5950_4c52_4341; // "ACRLPY01": no checksum, the whole ring

/// Per-call scratch of [`Replay::build_obs`] (one sampled env's state, unpacked).
#[derive(Debug, Default)]
pub struct ObsScratch {
    x: Vec<f32>,
    y: Vec<f32>,
    e: Vec<f32>,
    chi: Vec<u32>,
    cov: Vec<u32>,
    ntk: Vec<u32>,
    px: Vec<f32>,
    py: Vec<f32>,
    layout_seed: Option<u64>,
    layout_fixed: bool,
}

impl ObsScratch {
    fn ensure(&mut self, n: usize, k: usize) {
        if self.x.len() != n || self.cov.len() != k {
            *self = Self {
                x: vec![0.0; n],
                y: vec![0.0; n],
                e: vec![0.0; n],
                chi: vec![0; n],
                cov: vec![0; k],
                ntk: vec![0; k],
                px: vec![0.0; k],
                py: vec![0.0; k],
                layout_seed: None,
                layout_fixed: false,
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    fn cfg() -> Config {
        let s: Vec<String> = [
            "env.num_uavs=3",
            "env.num_pois=25",
            "env.slots=8",
            "env.layout=uniform",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        Config::load(None, &s).unwrap()
    }

    #[test]
    fn capacity_comes_from_bytes_and_too_small_is_an_error() {
        let per = Replay::bytes_per_slot(3, 25);
        // 2 (16*3 + 3*25) + 12*3 + 13 = 2 * 123 + 49 = 295 bytes.
        assert_eq!(per, 295);
        let r = Replay::with_bytes(3, 25, (per * 10 + 7) as u64, 4).unwrap();
        assert_eq!(r.cap, 10);
        assert!(r.bytes() <= per * 10 + 7);
        let e = Replay::with_bytes(3, 25, (per * 3) as u64, 4)
            .unwrap_err()
            .to_string();
        assert!(e.contains("885"), "{e}");
    }

    #[test]
    fn ring_wraps_samples_only_valid_slots_and_rebuilds_the_env_observations() {
        let c = cfg();
        let p = Params::new(&c);
        let mut env = EnvBatch::new(&c, 4);
        env.reset(&[10, 11, 12, 13]);
        // Room for 2.5 slots of 4 envs: the ring wraps within the episode.
        let mut r =
            Replay::with_bytes(3, 25, (Replay::bytes_per_slot(3, 25) * 10) as u64, 4).unwrap();
        let mut rng = SplitMix64::new(3);
        let mut obs_env = ObsBatch::new(4, 3, 25);
        let mut pol = crate::policy::baseline("random").unwrap();
        pol.reset(&env);
        let mut a = vec![0f32; 4 * 3 * 2];
        let mut scratch = ObsScratch::default();
        let mut idx = Vec::new();
        for slot in 0..5 {
            pol.act(&env, &mut a);
            env.observe(&mut obs_env);
            let base = r.begin_slot(&env);
            env.step(&a);
            r.end_slot(&env, base, &a);
            assert_eq!(r.len, ((slot + 1) * 4).min(10));
            // The slot just written rebuilds exactly the observation the env gave before the step.
            let mine: Vec<usize> = (0..4).map(|e| (base + e) % r.cap).collect();
            let mut rebuilt = ObsBatch::new(4, 3, 25);
            r.build_obs(&p, &mine, false, &mut rebuilt, &mut scratch);
            assert_eq!(rebuilt.self_feat, obs_env.self_feat, "slot {slot}");
            assert_eq!(rebuilt.poi_feat, obs_env.poi_feat);
            assert_eq!(rebuilt.poi_mask, obs_env.poi_mask);
            assert_eq!(rebuilt.nbr_feat, obs_env.nbr_feat);
            // ... and the next state matches the env after the step.
            env.observe(&mut obs_env);
            r.build_obs(&p, &mine, true, &mut rebuilt, &mut scratch);
            assert_eq!(rebuilt.self_feat, obs_env.self_feat);
            assert_eq!(rebuilt.poi_feat, obs_env.poi_feat);
            let (mut ga, mut gr, mut gd) = (Vec::new(), Vec::new(), Vec::new());
            r.gather(&mine, &mut ga, &mut gr, &mut gd);
            assert_eq!(ga, a);
            assert_eq!(gr, env.reward);
        }
        // Sampling covers the 10 valid slots, and nothing else.
        let mut seen = [0u32; 10];
        for _ in 0..200 {
            r.sample(&mut rng, 16, &mut idx);
            for &i in &idx {
                seen[i] += 1;
            }
        }
        assert!(seen.iter().all(|&c| c > 0), "{seen:?}");
    }

    #[test]
    fn the_link_ramp_by_hand() {
        // 3 UAVs in slot 0 of a one-env ring; r_comm 500 m, margin 0.8 (the ramp starts at 400 m).
        let c = cfg();
        let mut env = EnvBatch::new(&c, 1);
        env.reset(&[5]);
        let mut r =
            Replay::with_bytes(3, 25, (Replay::bytes_per_slot(3, 25) * 2) as u64, 1).unwrap();
        let base = r.begin_slot(&env);
        env.step(&[0.0; 6]);
        r.end_slot(&env, base, &[0.0; 6]);
        let mut out = [9f32; 3];
        let put = |r: &mut Replay, xy: [(f32, f32); 3], e: [f32; 3]| {
            for i in 0..3 {
                r.uav[i * UAV_F..i * UAV_F + 3].copy_from_slice(&[xy[i].0, xy[i].1, e[i]]);
            }
        };
        // 0 and 1 are 450 m apart, 2 is 1 000 m from 0 and sqrt(550^2 + 0) from 1.
        put(&mut r, [(0.0, 0.0), (450.0, 0.0), (1000.0, 0.0)], [1.0; 3]);
        r.link_ramp(0, false, 500.0, 0.8, &mut out);
        let want = [
            450.0 / 500.0 - 0.8,
            450.0 / 500.0 - 0.8,
            550.0 / 500.0 - 0.8,
        ];
        for i in 0..3 {
            assert!((out[i] - want[i]).abs() < 1e-6, "{i}: {out:?} vs {want:?}");
        }
        // UAV 1 down: 0's nearest alive is 2 at 1 000 m (ramp capped at 1), 1 itself gets 0.
        put(
            &mut r,
            [(0.0, 0.0), (450.0, 0.0), (1000.0, 0.0)],
            [1.0, 0.0, 1.0],
        );
        r.link_ramp(0, false, 500.0, 0.8, &mut out);
        assert_eq!(out, [1.0, 0.0, 1.0]);
        // Only UAV 0 alive: lost in the env's count, so the ramp's top; close together: 0.
        put(
            &mut r,
            [(0.0, 0.0), (10.0, 0.0), (20.0, 0.0)],
            [1.0, 0.0, 0.0],
        );
        r.link_ramp(0, false, 500.0, 0.8, &mut out);
        assert_eq!(out, [1.0, 0.0, 0.0]);
        put(&mut r, [(0.0, 0.0), (10.0, 0.0), (20.0, 0.0)], [1.0; 3]);
        r.link_ramp(0, false, 500.0, 0.8, &mut out);
        assert_eq!(out, [0.0; 3]);
        // The state after the slot is read from its own arrays (what the env left).
        r.link_ramp(0, true, 500.0, 0.8, &mut out);
        let (x, y) = (&env.x, &env.y);
        let d01 = ((x[1] - x[0]).powi(2) + (y[1] - y[0]).powi(2)).sqrt();
        let d02 = ((x[2] - x[0]).powi(2) + (y[2] - y[0]).powi(2)).sqrt();
        let want0 = (d01.min(d02) / 500.0 - 0.8).clamp(0.0, 1.0);
        assert!((out[0] - want0).abs() < 1e-6, "{} vs {want0}", out[0]);
    }

    #[test]
    fn n_step_returns_follow_the_env_and_stop_at_the_episode_end_and_the_newest_slot() {
        // 2 envs, 8-slot episodes, 10 slots played (one whole episode and 2 slots of the next)
        // into a ring of 16 records = 8 slots: it wraps, slots 0 and 1 are overwritten.
        let c = cfg();
        let mut env = EnvBatch::new(&c, 2);
        env.reset(&[1, 2]);
        let mut r =
            Replay::with_bytes(3, 25, (Replay::bytes_per_slot(3, 25) * 16) as u64, 2).unwrap();
        let mut pol = crate::policy::baseline("random").unwrap();
        pol.reset(&env);
        let mut a = vec![0f32; 2 * 3 * 2];
        // rewards[slot][env * 3 + uav], as the env paid them.
        let mut paid: Vec<Vec<f32>> = Vec::new();
        let mut first = Vec::new();
        for slot in 0..10 {
            if slot == 8 {
                env.reset(&[3, 4]);
                pol.reset(&env);
            }
            pol.act(&env, &mut a);
            let base = r.begin_slot(&env);
            env.step(&a);
            r.end_slot(&env, base, &a);
            paid.push(env.reward.clone());
            first.push(base);
        }
        assert!(paid.iter().flatten().any(|&x| x != 0.0));
        let g = 0.5f32;
        let (mut rew, mut done, mut disc, mut last) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        // Env 1 at slot 3, 3 steps: slots 3, 4, 5.
        let rec = |slot: usize, e: usize| (first[slot] + e) % r.cap;
        r.n_step(
            &[rec(3, 1)],
            2,
            3,
            g,
            &mut rew,
            &mut done,
            &mut disc,
            &mut last,
        );
        for i in 0..3 {
            let want = paid[3][3 + i] + g * paid[4][3 + i] + g * g * paid[5][3 + i];
            assert!((rew[i] - want).abs() < 1e-6, "{i}: {} vs {want}", rew[i]);
        }
        assert_eq!((done[0], disc[0], last[0]), (0.0, g * g * g, rec(5, 1)));
        // Env 0 at slot 6, 5 steps: the episode ends at slot 7 (done, 2 steps).
        r.n_step(
            &[rec(6, 0)],
            2,
            5,
            g,
            &mut rew,
            &mut done,
            &mut disc,
            &mut last,
        );
        assert!((rew[0] - (paid[6][0] + g * paid[7][0])).abs() < 1e-6);
        assert_eq!((done[0], disc[0], last[0]), (1.0, g * g, rec(7, 0)));
        // Env 0 at slot 8 (the new episode), 5 steps: the newest slot is 9 (2 steps, not done).
        r.n_step(
            &[rec(8, 0)],
            2,
            5,
            g,
            &mut rew,
            &mut done,
            &mut disc,
            &mut last,
        );
        assert!((rew[0] - (paid[8][0] + g * paid[9][0])).abs() < 1e-6);
        assert_eq!((done[0], disc[0], last[0]), (0.0, g * g, rec(9, 0)));
        // One step is gather's reward and done.
        let (mut ga, mut gr, mut gd) = (Vec::new(), Vec::new(), Vec::new());
        let idx = [rec(4, 0), rec(7, 1), rec(9, 1)];
        r.gather(&idx, &mut ga, &mut gr, &mut gd);
        r.n_step(&idx, 2, 1, g, &mut rew, &mut done, &mut disc, &mut last);
        assert_eq!((rew, done, last.to_vec()), (gr, gd, idx.to_vec()));
        assert_eq!(disc, vec![g; 3]);
    }

    #[test]
    fn save_load_round_trip_and_corruption() {
        let c = cfg();
        let mut env = EnvBatch::new(&c, 2);
        env.reset(&[1, 2]);
        let mut r = Replay::with_bytes(3, 25, 100_000, 2).unwrap();
        let a = vec![0.3f32; 12];
        for _ in 0..3 {
            let b = r.begin_slot(&env);
            env.step(&a);
            r.end_slot(&env, b, &a);
        }
        let dir = std::env::temp_dir().join(format!("acp-replay-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("r.bin");
        r.save(&f).unwrap();
        let back = Replay::load(&f, 3, 25, 100_000, 2).unwrap();
        assert_eq!(back, r);
        // Wrong scenario, truncation and garbage are errors, not panics.
        assert!(Replay::load(&f, 4, 25, 100_000, 2)
            .unwrap_err()
            .to_string()
            .contains("N = 3"));
        let bytes = std::fs::read(&f).unwrap();
        std::fs::write(&f, &bytes[..bytes.len() - 10]).unwrap();
        assert!(Replay::load(&f, 3, 25, 100_000, 2)
            .unwrap_err()
            .to_string()
            .contains("truncated"));
        std::fs::write(&f, b"hello").unwrap();
        assert!(Replay::load(&f, 3, 25, 100_000, 2).is_err());
        // Only the 6 filled slots are written: header + 6 x 295 B, not the 338-slot ring.
        r.save(&f).unwrap();
        let bytes = std::fs::read(&f).unwrap();
        assert_eq!(bytes.len(), 7 * 8 + 6 * Replay::bytes_per_slot(3, 25));
        // One flipped payload byte (header intact) is refused by the checksum.
        let mut bad = bytes.clone();
        bad[7 * 8 + 100] ^= 0x40;
        std::fs::write(&f, &bad).unwrap();
        assert!(Replay::load(&f, 3, 25, 100_000, 2)
            .unwrap_err()
            .to_string()
            .contains("checksum"));
        // A header whose head is not where an unwrapped ring ends is refused.
        let mut bad = bytes.clone();
        bad[5 * 8] = 1;
        std::fs::write(&f, &bad).unwrap();
        assert!(Replay::load(&f, 3, 25, 100_000, 2)
            .unwrap_err()
            .to_string()
            .contains("corrupt header"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
