//! The ACP environment on the CPU reference path: E environments stepped at once, state as a
//! struct of arrays shaped `[envs, uavs]`, `[envs, pois]` and `[envs, pois, uavs]`.
//!
//! A slot runs the same stages as the GPU kernels, in this order (each stage is a function named
//! after its shader): `move_uavs` (move, clamp, `chi`) -> `poi_links` (per PoI: coverage set,
//! interference, SINR, rate, delay, `active`, `n_tk`) -> `uav_energy` (per UAV: load, reward share,
//! neighbours, energy, `lost`, `depleted`) -> `coverage_reward` (per env: coverage counts,
//! fairness `f_t`, rewards, episode accumulators). `observe` builds the masked observations.
//!
//! Environments are independent: each one's episode depends only on its own episode seed, and
//! envs are spread over threads with rayon without changing any result.

pub mod layout;
pub mod physics;
pub mod slot_state;

use crate::config::Config;
use physics::{ChannelConsts, EnergyConsts};
use rayon::prelude::*;

/// Features per UAV in an observation (`e/E_max, x/L, y/L, chi, t/T`).
pub const UAV_FEAT: usize = 5;
/// Features per PoI in an observation (`x/L, y/L, c_k(t), n_tk/N`).
pub const POI_FEAT: usize = 4;
/// Neighbour slots per agent: `max(N - 1, 1)` (with N = 1 one always-masked slot, so no tensor
/// has a zero dimension).
pub fn nbr_slots(n: usize) -> usize {
    n.saturating_sub(1).max(1)
}

/// Largest supported N (fixed-size per-PoI scratch, also the GPU workgroup-local arrays).
pub const MAX_UAVS: usize = 64;

/// Everything a step needs that is derived from the config, computed once.
#[derive(Debug, Clone)]
pub struct Params {
    pub n: usize,
    pub k: usize,
    pub slots: u32,
    /// Area side `L`.
    pub side: f32,
    pub dt_fly: f32,
    pub v_max: f32,
    pub r_comm2: f32,
    pub e_max: f32,
    pub penalty: f32,
    pub chan: ChannelConsts,
    pub energy: EnergyConsts,
    pub cfg: Config,
}

impl Params {
    pub fn new(cfg: &Config) -> Self {
        let e = &cfg.env;
        Self {
            n: e.num_uavs as usize,
            k: e.num_pois as usize,
            slots: e.slots,
            side: e.cells as f32 * e.cell_m,
            dt_fly: e.dt_fly_s,
            v_max: e.v_max,
            r_comm2: e.comm_range_m * e.comm_range_m,
            e_max: e.e_max_j,
            penalty: e.penalty,
            chan: ChannelConsts::new(
                e.height_m,
                e.fc_ghz,
                e.tx_power_w,
                e.noise_w,
                e.coverage_range_m,
                e.packet_bits,
                e.bandwidth_hz,
                e.delay_threshold_s,
            ),
            energy: EnergyConsts::new(
                e.p0_w,
                e.pi_w,
                e.u_tip,
                e.v0,
                e.d0,
                e.rho,
                e.solidity,
                e.disc_area,
                e.tx_power_w,
                e.p_c_w,
                e.dt_fly_s,
                e.dt_tx_s,
            ),
            cfg: cfg.clone(),
        }
    }

    /// Network action `a in [-1,1]^2` to speed and heading (DESIGN.md section 1).
    #[inline]
    pub fn decode_action(&self, a0: f32, a1: f32) -> (f32, f32) {
        let a0 = a0.clamp(-1.0, 1.0);
        let a1 = a1.clamp(-1.0, 1.0);
        ((a0 + 1.0) * 0.5 * self.v_max, a1 * std::f32::consts::PI)
    }

    /// Speed and heading to a network action (inverse of [`Params::decode_action`]).
    #[inline]
    pub fn encode_action(&self, v: f32, omega: f32) -> (f32, f32) {
        let mut w = omega;
        if !(-std::f32::consts::PI..std::f32::consts::PI).contains(&w) {
            w = (w + std::f32::consts::PI).rem_euclid(std::f32::consts::TAU) - std::f32::consts::PI;
        }
        (
            (2.0 * v / self.v_max - 1.0).clamp(-1.0, 1.0),
            w / std::f32::consts::PI,
        )
    }
}

/// The whole batch state. Public arrays so the GPU path, policies and tests can read them.
#[derive(Debug, Clone)]
pub struct EnvBatch {
    pub p: Params,
    pub envs: usize,
    /// Slots played in the current episode (the same for all envs: lock-step).
    pub t: u32,
    /// `[E]` episode seeds.
    pub seeds: Vec<u64>,
    // ---- [E, K] ----
    pub poi_x: Vec<f32>,
    pub poi_y: Vec<f32>,
    /// Active links to PoI k in the last slot.
    pub n_tk: Vec<u32>,
    /// Slots in which PoI k was covered so far (`c_k(t) = cov_count / t`).
    pub cov_count: Vec<u32>,
    // ---- [E, K, N] ----
    /// 1 when link (i, k) was active in the last slot.
    pub active: Vec<u32>,
    // ---- [E, N] ----
    pub x: Vec<f32>,
    pub y: Vec<f32>,
    pub energy: Vec<f32>,
    /// Commanded speed and heading of the last slot.
    pub v: Vec<f32>,
    pub omega: Vec<f32>,
    pub chi: Vec<u32>,
    pub lost: Vec<u32>,
    pub depleted: Vec<u32>,
    /// `|K_i|` of the last slot.
    pub load: Vec<u32>,
    /// Alive neighbours within `r_comm` in the last slot (`m_i`).
    pub nbrs: Vec<u32>,
    /// `sum over k in K_i of 1 / n_tk` of the last slot.
    pub share: Vec<f32>,
    /// Reward of the last slot.
    pub reward: Vec<f32>,
    /// Energy drawn so far this episode.
    pub energy_used: Vec<f32>,
    // ---- [E] episode accumulators ----
    /// Fairness `f_t` after the last slot.
    pub fairness_t: Vec<f32>,
    pub ep_return: Vec<f32>,
    pub ep_out_of_area: Vec<u32>,
    pub ep_lost: Vec<u32>,
    pub ep_depleted: Vec<u32>,
}

/// Metrics of one finished (or running) episode of one env.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeMetrics {
    pub seed: u64,
    pub acs: f32,
    pub fairness: f32,
    pub energy_used_j: Vec<f32>,
    pub failed: bool,
    /// UAV-slots clamped at the border.
    pub out_of_area: u32,
    /// UAV-slots without a neighbour within `r_comm`.
    pub lost: u32,
    /// UAVs whose battery ran out.
    pub depleted: u32,
    /// Undiscounted sum over slots and UAVs of the eq. 8 reward.
    #[serde(rename = "return")]
    pub ret: f32,
}

/// Caller-owned observation buffers (layout in docs/MODEL.md).
#[derive(Debug, Clone, Default)]
pub struct ObsBatch {
    pub envs: usize,
    pub n: usize,
    pub k: usize,
    /// `[E*N, 5]`
    pub self_feat: Vec<f32>,
    /// `[E*N, max(N-1,1), 5]`
    pub nbr_feat: Vec<f32>,
    /// `[E*N, max(N-1,1)]`
    pub nbr_mask: Vec<f32>,
    /// `[E, K, 4]`
    pub poi_feat: Vec<f32>,
    /// `[E*N, K]`
    pub poi_mask: Vec<f32>,
}

impl ObsBatch {
    pub fn new(envs: usize, n: usize, k: usize) -> Self {
        let b = envs * n;
        let nb = nbr_slots(n);
        Self {
            envs,
            n,
            k,
            self_feat: vec![0.0; b * UAV_FEAT],
            nbr_feat: vec![0.0; b * nb * UAV_FEAT],
            nbr_mask: vec![0.0; b * nb],
            poi_feat: vec![0.0; envs * k * POI_FEAT],
            poi_mask: vec![0.0; b * k],
        }
    }
}

impl ObsBatch {
    /// The global state of a centralised value function (MAPPO's agent-specific global state):
    /// the same features with every other UAV and every PoI visible, whatever the distance or
    /// battery (`observe_env` writes their features for all and encodes locality in the masks
    /// alone). The padding slot of N = 1 stays masked.
    pub fn globalized(&self) -> ObsBatch {
        let mut g = ObsBatch::default();
        g.globalize_from(self);
        g
    }

    /// [`ObsBatch::globalized`] into `self`, reusing its buffers.
    pub fn globalize_from(&mut self, src: &ObsBatch) {
        (self.envs, self.n, self.k) = (src.envs, src.n, src.k);
        self.self_feat.clone_from(&src.self_feat);
        self.nbr_feat.clone_from(&src.nbr_feat);
        self.poi_feat.clone_from(&src.poi_feat);
        self.nbr_mask.clear();
        self.nbr_mask
            .resize(src.nbr_mask.len(), if src.n > 1 { 1.0 } else { 0.0 });
        self.poi_mask.clear();
        self.poi_mask.resize(src.poi_mask.len(), 1.0);
    }
}

/// Mutable view of one env's slices (what one GPU workgroup row sees).
pub struct EnvView<'a> {
    pub poi_x: &'a [f32],
    pub poi_y: &'a [f32],
    pub n_tk: &'a mut [u32],
    pub cov_count: &'a mut [u32],
    pub active: &'a mut [u32],
    pub x: &'a mut [f32],
    pub y: &'a mut [f32],
    pub energy: &'a mut [f32],
    pub v: &'a mut [f32],
    pub omega: &'a mut [f32],
    pub chi: &'a mut [u32],
    pub lost: &'a mut [u32],
    pub depleted: &'a mut [u32],
    pub load: &'a mut [u32],
    pub nbrs: &'a mut [u32],
    pub share: &'a mut [f32],
    pub reward: &'a mut [f32],
    pub energy_used: &'a mut [f32],
    pub fairness_t: &'a mut f32,
    pub ep_return: &'a mut f32,
    pub ep_out_of_area: &'a mut u32,
    pub ep_lost: &'a mut u32,
    pub ep_depleted: &'a mut u32,
}

/// Below this many envs a step runs on the calling thread (rayon overhead would dominate).
const PAR_MIN_ENVS: usize = 8;

impl EnvBatch {
    /// A batch of `envs` environments; call [`EnvBatch::reset`] before stepping.
    pub fn new(cfg: &Config, envs: usize) -> Self {
        let p = Params::new(cfg);
        let (n, k) = (p.n, p.k);
        let en = envs * n;
        let ek = envs * k;
        Self {
            p,
            envs,
            t: 0,
            seeds: vec![0; envs],
            poi_x: vec![0.0; ek],
            poi_y: vec![0.0; ek],
            n_tk: vec![0; ek],
            cov_count: vec![0; ek],
            active: vec![0; ek * n],
            x: vec![0.0; en],
            y: vec![0.0; en],
            energy: vec![0.0; en],
            v: vec![0.0; en],
            omega: vec![0.0; en],
            chi: vec![0; en],
            lost: vec![0; en],
            depleted: vec![0; en],
            load: vec![0; en],
            nbrs: vec![0; en],
            share: vec![0.0; en],
            reward: vec![0.0; en],
            energy_used: vec![0.0; en],
            fairness_t: vec![0.0; envs],
            ep_return: vec![0.0; envs],
            ep_out_of_area: vec![0; envs],
            ep_lost: vec![0; envs],
            ep_depleted: vec![0; envs],
        }
    }

    pub fn n(&self) -> usize {
        self.p.n
    }
    pub fn k(&self) -> usize {
        self.p.k
    }

    /// Starts a new episode in every env, env `e` from episode seed `seeds[e]`.
    pub fn reset(&mut self, seeds: &[u64]) {
        assert_eq!(seeds.len(), self.envs, "one seed per env");
        let (n, k) = (self.p.n, self.p.k);
        let ec = &self.p.cfg.env;
        self.t = 0;
        self.seeds.copy_from_slice(seeds);
        for e in 0..self.envs {
            layout::place_pois(
                ec.layout,
                self.p.side,
                ec.clusters,
                ec.cluster_sigma_m,
                seeds[e],
                &mut self.poi_x[e * k..(e + 1) * k],
                &mut self.poi_y[e * k..(e + 1) * k],
            );
            layout::place_uavs(
                ec.start_spread_m,
                self.p.side,
                seeds[e],
                &mut self.x[e * n..(e + 1) * n],
                &mut self.y[e * n..(e + 1) * n],
            );
        }
        self.energy.fill(self.p.e_max);
        for a in [
            &mut self.n_tk,
            &mut self.cov_count,
            &mut self.active,
            &mut self.chi,
        ] {
            a.fill(0);
        }
        for a in [
            &mut self.lost,
            &mut self.depleted,
            &mut self.load,
            &mut self.nbrs,
        ] {
            a.fill(0);
        }
        for a in [
            &mut self.v,
            &mut self.omega,
            &mut self.share,
            &mut self.reward,
            &mut self.energy_used,
        ] {
            a.fill(0.0);
        }
        self.fairness_t.fill(0.0);
        self.ep_return.fill(0.0);
        self.ep_out_of_area.fill(0);
        self.ep_lost.fill(0);
        self.ep_depleted.fill(0);
    }

    /// Plays one slot in every env. `actions` is `[E, N, 2]` in `[-1, 1]` (network space).
    /// Rewards of the slot are in `self.reward` afterwards. No allocation.
    pub fn step(&mut self, actions: &[f32]) {
        let (n, k) = (self.p.n, self.p.k);
        assert_eq!(
            actions.len(),
            self.envs * n * 2,
            "actions must be [E, N, 2]"
        );
        self.t += 1;
        let t = self.t;
        let p = &self.p;
        let views = (
            (
                self.poi_x.par_chunks(k),
                self.poi_y.par_chunks(k),
                self.n_tk.par_chunks_mut(k),
                self.cov_count.par_chunks_mut(k),
                self.active.par_chunks_mut(k * n),
                actions.par_chunks(n * 2),
            ),
            (
                self.x.par_chunks_mut(n),
                self.y.par_chunks_mut(n),
                self.energy.par_chunks_mut(n),
                self.v.par_chunks_mut(n),
                self.omega.par_chunks_mut(n),
                self.chi.par_chunks_mut(n),
                self.lost.par_chunks_mut(n),
                self.depleted.par_chunks_mut(n),
                self.load.par_chunks_mut(n),
                self.nbrs.par_chunks_mut(n),
                self.share.par_chunks_mut(n),
                self.reward.par_chunks_mut(n),
            ),
            (
                self.energy_used.par_chunks_mut(n),
                self.fairness_t.par_iter_mut(),
                self.ep_return.par_iter_mut(),
                self.ep_out_of_area.par_iter_mut(),
                self.ep_lost.par_iter_mut(),
                self.ep_depleted.par_iter_mut(),
            ),
        );
        let body = |(
            (px, py, ntk, cov, act, a),
            (x, y, en, v, om, chi, lost, dep, load, nb, sh, rw),
            (used, ft, ret, oob, lst, dpl),
        )| {
            let mut view = EnvView {
                poi_x: px,
                poi_y: py,
                n_tk: ntk,
                cov_count: cov,
                active: act,
                x,
                y,
                energy: en,
                v,
                omega: om,
                chi,
                lost,
                depleted: dep,
                load,
                nbrs: nb,
                share: sh,
                reward: rw,
                energy_used: used,
                fairness_t: ft,
                ep_return: ret,
                ep_out_of_area: oob,
                ep_lost: lst,
                ep_depleted: dpl,
            };
            step_env(p, &mut view, a, t);
        };
        if self.envs < PAR_MIN_ENVS {
            views
                .into_par_iter()
                .with_min_len(usize::MAX)
                .for_each(body);
        } else {
            views.into_par_iter().with_min_len(4).for_each(body);
        }
    }

    /// Stages 2-4 of one slot of env `e` whose move is already known: hover positions,
    /// commanded speed and heading and border flags as `trajectory.jsonl` records them. The
    /// links, losses, energy and rewards of a recorded episode then come from the very functions
    /// that produced it (`acp-gpu view`), not from a second copy of the physics. Advances `t`,
    /// which is shared by the batch: meant for a batch of one env.
    pub fn replay_slot(
        &mut self,
        e: usize,
        x: &[f32],
        y: &[f32],
        v: &[f32],
        omega: &[f32],
        chi: &[u32],
    ) {
        let (n, k) = (self.p.n, self.p.k);
        let (r, rk, rkn) = (
            e * n..(e + 1) * n,
            e * k..(e + 1) * k,
            e * k * n..(e + 1) * k * n,
        );
        self.x[r.clone()].copy_from_slice(x);
        self.y[r.clone()].copy_from_slice(y);
        self.v[r.clone()].copy_from_slice(v);
        self.omega[r.clone()].copy_from_slice(omega);
        self.chi[r.clone()].copy_from_slice(chi);
        self.t += 1;
        let mut s = EnvView {
            poi_x: &self.poi_x[rk.clone()],
            poi_y: &self.poi_y[rk.clone()],
            n_tk: &mut self.n_tk[rk.clone()],
            cov_count: &mut self.cov_count[rk],
            active: &mut self.active[rkn],
            x: &mut self.x[r.clone()],
            y: &mut self.y[r.clone()],
            energy: &mut self.energy[r.clone()],
            v: &mut self.v[r.clone()],
            omega: &mut self.omega[r.clone()],
            chi: &mut self.chi[r.clone()],
            lost: &mut self.lost[r.clone()],
            depleted: &mut self.depleted[r.clone()],
            load: &mut self.load[r.clone()],
            nbrs: &mut self.nbrs[r.clone()],
            share: &mut self.share[r.clone()],
            reward: &mut self.reward[r.clone()],
            energy_used: &mut self.energy_used[r],
            fairness_t: &mut self.fairness_t[e],
            ep_return: &mut self.ep_return[e],
            ep_out_of_area: &mut self.ep_out_of_area[e],
            ep_lost: &mut self.ep_lost[e],
            ep_depleted: &mut self.ep_depleted[e],
        };
        poi_links(&self.p, &mut s);
        uav_energy(&self.p, &mut s);
        coverage_reward(&self.p, &mut s, self.t);
    }

    /// Writes the observations of the current state (after `reset` or a `step`) into `obs`.
    pub fn observe(&self, obs: &mut ObsBatch) {
        let (n, k) = (self.p.n, self.p.k);
        assert!(
            obs.envs == self.envs && obs.n == n && obs.k == k,
            "ObsBatch shape mismatch"
        );
        let nb = nbr_slots(n);
        let p = &self.p;
        let t = self.t;
        let it = (
            obs.self_feat.par_chunks_mut(n * UAV_FEAT),
            obs.nbr_feat.par_chunks_mut(n * nb * UAV_FEAT),
            obs.nbr_mask.par_chunks_mut(n * nb),
            obs.poi_feat.par_chunks_mut(k * POI_FEAT),
            obs.poi_mask.par_chunks_mut(n * k),
            rayon::iter::IntoParallelIterator::into_par_iter(0..self.envs),
        );
        it.into_par_iter()
            .with_min_len(if self.envs < PAR_MIN_ENVS {
                usize::MAX
            } else {
                4
            })
            .for_each(|(sf, nf, nm, pf, pm, e)| {
                let r = e * n..(e + 1) * n;
                let rk = e * k..(e + 1) * k;
                observe_env(
                    p,
                    t,
                    &self.x[r.clone()],
                    &self.y[r.clone()],
                    &self.energy[r.clone()],
                    &self.chi[r],
                    &self.poi_x[rk.clone()],
                    &self.poi_y[rk.clone()],
                    &self.cov_count[rk.clone()],
                    &self.n_tk[rk],
                    sf,
                    nf,
                    nm,
                    pf,
                    pm,
                );
            });
    }

    /// Metrics of env `e`'s episode so far (final once `t == T`).
    pub fn metrics(&self, e: usize) -> EpisodeMetrics {
        let (n, k) = (self.p.n, self.p.k);
        let cov = &self.cov_count[e * k..(e + 1) * k];
        let t = self.t.max(1) as f32;
        let acs = cov.iter().map(|&c| c as f32).sum::<f32>() / (k as f32 * t);
        let (s, ss) = cov_sums(cov);
        EpisodeMetrics {
            seed: self.seeds[e],
            acs,
            fairness: physics::fairness_from_sums(s, ss, k as u32),
            energy_used_j: self.energy_used[e * n..(e + 1) * n].to_vec(),
            failed: self.ep_lost[e] > 0 || self.ep_depleted[e] > 0,
            out_of_area: self.ep_out_of_area[e],
            lost: self.ep_lost[e],
            depleted: self.ep_depleted[e],
            ret: self.ep_return[e],
        }
    }

    /// Copies env `src_e` of `other` (same config) into env `dst_e` of `self` (used by planners
    /// that simulate ahead on a scratch batch).
    pub fn copy_env_from(&mut self, dst_e: usize, other: &EnvBatch, src_e: usize) {
        let (n, k) = (self.p.n, self.p.k);
        self.t = other.t;
        self.seeds[dst_e] = other.seeds[src_e];
        macro_rules! cp {
            ($w:expr, $($f:ident),*) => {$(
                self.$f[dst_e * $w..(dst_e + 1) * $w].copy_from_slice(&other.$f[src_e * $w..(src_e + 1) * $w]);
            )*};
        }
        cp!(k, poi_x, poi_y, n_tk, cov_count);
        cp!(k * n, active);
        cp!(
            n,
            x,
            y,
            energy,
            v,
            omega,
            chi,
            lost,
            depleted,
            load,
            nbrs,
            share,
            reward,
            energy_used
        );
        cp!(
            1,
            fairness_t,
            ep_return,
            ep_out_of_area,
            ep_lost,
            ep_depleted
        );
    }
}

/// `(sum n_k, sum n_k^2)` of coverage counts.
pub fn cov_sums(cov: &[u32]) -> (u32, u32) {
    let mut s = 0u32;
    let mut ss = 0u32;
    for &c in cov {
        s += c;
        ss += c * c;
    }
    (s, ss)
}

/// One slot of one env: the four stages in order.
pub fn step_env(p: &Params, s: &mut EnvView, actions: &[f32], t: u32) {
    move_uavs(p, s, actions);
    poi_links(p, s);
    uav_energy(p, s);
    coverage_reward(p, s, t);
}

/// Stage 1 (per UAV): decode the action, move for `dt_fly`, clamp to the area and flag `chi`.
/// A grounded UAV (no energy) does not move.
pub fn move_uavs(p: &Params, s: &mut EnvView, actions: &[f32]) {
    for i in 0..p.n {
        let (v, w) = p.decode_action(actions[2 * i], actions[2 * i + 1]);
        if s.energy[i] <= 0.0 {
            s.v[i] = 0.0;
            s.omega[i] = 0.0;
            s.chi[i] = 0;
            continue;
        }
        s.v[i] = v;
        s.omega[i] = w;
        let nx = s.x[i] + v * p.dt_fly * w.cos();
        let ny = s.y[i] + v * p.dt_fly * w.sin();
        let cx = nx.clamp(0.0, p.side);
        let cy = ny.clamp(0.0, p.side);
        s.chi[i] = u32::from(cx != nx || cy != ny);
        s.x[i] = cx;
        s.y[i] = cy;
    }
}

/// Stage 2 (per PoI): the coverage set `U_k`, interference, SINR, rate, delay, `active[k, i]` and
/// `n_tk`. Only alive UAVs within `r_cov` take part (the rest neither cover nor interfere).
pub fn poi_links(p: &Params, s: &mut EnvView) {
    let n = p.n;
    let c = &p.chan;
    let mut lk = [physics::Link::default(); MAX_UAVS];
    let mut rx = [0f32; MAX_UAVS];
    let mut inr = [false; MAX_UAVS];
    for k in 0..p.k {
        let (qx, qy) = (s.poi_x[k], s.poi_y[k]);
        for i in 0..n {
            let dx = s.x[i] - qx;
            let dy = s.y[i] - qy;
            let dh2 = dx * dx + dy * dy;
            inr[i] = s.energy[i] > 0.0 && dh2 <= c.r_cov2;
            if inr[i] {
                lk[i] = physics::link(dh2, c);
                rx[i] = physics::mean_rx_power(&lk[i], c.p_t);
            }
        }
        let act = &mut s.active[k * n..(k + 1) * n];
        let mut count = 0u32;
        for i in 0..n {
            let mut a = 0u32;
            if inr[i] {
                // Sum of the others, in index order (the GPU sums the same way): not `total - own`,
                // which would cancel when one link dominates.
                let mut interf = 0f32;
                for j in 0..n {
                    if j != i && inr[j] {
                        interf += rx[j];
                    }
                }
                let r = physics::rate(&lk[i], interf, c);
                a = u32::from(physics::is_active(physics::delay(r, c), c));
            }
            act[i] = a;
            count += a;
        }
        s.n_tk[k] = count;
    }
}

/// Stage 3 (per env, its UAVs in turn, as the shader): load `|K_i|`, reward share, neighbours
/// `m_i`, slot energy, `lost`, `depleted`. Neighbours and energy use the alive set at the start of the slot.
pub fn uav_energy(p: &Params, s: &mut EnvView) {
    let n = p.n;
    // One pass over the env's PoIs serves all its UAVs, as in the shader; each UAV's share still
    // sums its PoIs in index order.
    for i in 0..n {
        s.load[i] = 0;
        s.share[i] = 0.0;
    }
    for k in 0..p.k {
        for i in 0..n {
            if s.active[k * n + i] != 0 {
                s.load[i] += 1;
                s.share[i] += 1.0 / s.n_tk[k] as f32;
            }
        }
    }
    for i in 0..n {
        let alive = s.energy[i] > 0.0;
        let mut m = 0u32;
        if alive {
            for j in 0..n {
                if j != i && s.energy[j] > 0.0 {
                    let dx = s.x[j] - s.x[i];
                    let dy = s.y[j] - s.y[i];
                    if dx * dx + dy * dy <= p.r_comm2 {
                        m += 1;
                    }
                }
            }
        }
        s.nbrs[i] = m;
        s.lost[i] = u32::from(alive && n > 1 && m == 0);
    }
    // Energy after all neighbour counts, so a UAV depleting now still counted as alive above.
    for i in 0..n {
        s.depleted[i] = 0;
        if s.energy[i] > 0.0 {
            let bill = physics::slot_energy(s.v[i], s.load[i], s.nbrs[i], &p.energy);
            if bill >= s.energy[i] {
                s.energy_used[i] += s.energy[i];
                s.energy[i] = 0.0;
                s.depleted[i] = 1;
            } else {
                s.energy_used[i] += bill;
                s.energy[i] -= bill;
            }
        }
    }
}

/// Stage 4 (per env): coverage counts, fairness `f_t`, eq. 8 rewards and episode accumulators.
/// Only UAVs alive at the start of the slot earn or lose anything (a depleting UAV is alive then).
pub fn coverage_reward(p: &Params, s: &mut EnvView, _t: u32) {
    for k in 0..p.k {
        s.cov_count[k] += u32::from(s.n_tk[k] > 0);
    }
    let (sum, sum_sq) = cov_sums(s.cov_count);
    let f = physics::fairness_from_sums(sum, sum_sq, p.k as u32);
    *s.fairness_t = f;
    let kf = p.k as f32;
    let mut team = 0f32;
    for i in 0..p.n {
        let was_alive = s.energy[i] > 0.0 || s.depleted[i] != 0;
        let r = if was_alive {
            let pen = (s.chi[i] + s.lost[i] + s.depleted[i]) as f32;
            f * s.share[i] / kf - p.penalty * pen
        } else {
            0.0
        };
        s.reward[i] = r;
        team += r;
        *s.ep_out_of_area += s.chi[i];
        *s.ep_lost += s.lost[i];
        *s.ep_depleted += s.depleted[i];
    }
    *s.ep_return += team;
}

/// Observations of one env (per UAV rows; PoI features once per env).
#[allow(clippy::too_many_arguments)]
pub fn observe_env(
    p: &Params,
    t: u32,
    x: &[f32],
    y: &[f32],
    energy: &[f32],
    chi: &[u32],
    poi_x: &[f32],
    poi_y: &[f32],
    cov_count: &[u32],
    n_tk: &[u32],
    self_feat: &mut [f32],
    nbr_feat: &mut [f32],
    nbr_mask: &mut [f32],
    poi_feat: &mut [f32],
    poi_mask: &mut [f32],
) {
    let (n, k) = (p.n, p.k);
    let nb = nbr_slots(n);
    let inv_l = 1.0 / p.side;
    let tf = t as f32 / p.slots as f32;
    let inv_t = if t > 0 { 1.0 / t as f32 } else { 0.0 };
    let inv_n = 1.0 / n as f32;
    let feat = |j: usize, out: &mut [f32]| {
        out[0] = energy[j] / p.e_max;
        out[1] = x[j] * inv_l;
        out[2] = y[j] * inv_l;
        out[3] = chi[j] as f32;
        out[4] = tf;
    };
    for i in 0..n {
        feat(i, &mut self_feat[i * UAV_FEAT..(i + 1) * UAV_FEAT]);
        let alive_i = energy[i] > 0.0;
        for sl in 0..nb {
            let j = if sl < i { sl } else { sl + 1 };
            let o = (i * nb + sl) * UAV_FEAT;
            if j >= n {
                // N = 1: the one padding slot stays zero and masked.
                nbr_feat[o..o + UAV_FEAT].fill(0.0);
                nbr_mask[i * nb + sl] = 0.0;
                continue;
            }
            feat(j, &mut nbr_feat[o..o + UAV_FEAT]);
            let dx = x[j] - x[i];
            let dy = y[j] - y[i];
            let ok = alive_i && energy[j] > 0.0 && dx * dx + dy * dy <= p.r_comm2;
            nbr_mask[i * nb + sl] = if ok { 1.0 } else { 0.0 };
        }
    }
    for kk in 0..k {
        let o = kk * POI_FEAT;
        poi_feat[o] = poi_x[kk] * inv_l;
        poi_feat[o + 1] = poi_y[kk] * inv_l;
        poi_feat[o + 2] = cov_count[kk] as f32 * inv_t;
        poi_feat[o + 3] = n_tk[kk] as f32 * inv_n;
        // The mask column of PoI k (the shader's thread per PoI writes it, coalesced).
        for i in 0..n {
            let dx = poi_x[kk] - x[i];
            let dy = poi_y[kk] - y[i];
            let alive_i = energy[i] > 0.0;
            poi_mask[i * k + kk] = if alive_i && dx * dx + dy * dy <= p.r_comm2 {
                1.0
            } else {
                0.0
            };
        }
    }
}
