//! [`GpuEnv`]: the batched environment kept on the device. State lives in storage buffers as
//! planes of the CPU struct of arrays (layout in docs/GPU.md); a slot is four dispatches
//! (`move_uavs`, `poi_links`, `uav_energy`, `coverage_reward`) in one submission; host <-> device
//! copies happen only when the caller asks and are counted in [`Transfers`].
//!
//! A host mirror ([`GpuEnv::host`], an [`EnvBatch`]) holds what was last uploaded or read back:
//! `reset` runs on the CPU (PoI/UAV placement from the seeds, identical on both paths) and is
//! uploaded; [`GpuEnv::download`] refreshes the parts the caller names, and the CPU code
//! ([`EnvBatch::metrics`]) turns them into [`EpisodeMetrics`], so both backends report alike.

use super::buffers::{self, mask_words, Transfers};
use super::{
    coverage_reward, move_uavs, observe_env, poi_links, random_actions, uav_energy, Binding,
    GpuContext, GpuError, Kernel,
};
use crate::config::Config;
use crate::env::slot_state::SlotBatch;
use crate::env::{nbr_slots, EnvBatch, EpisodeMetrics, ObsBatch, POI_FEAT, UAV_FEAT};
use std::sync::Arc;

/// The bindings of every step shader (`shaders/env_bindings.wgsl`), in binding order.
pub const ENV_BINDINGS: &[Binding] = &[
    Binding::uniform("P"),
    Binding::read_write("ctrl"),
    Binding::read_write("actions"),
    Binding::read_write("uav_f"),
    Binding::read_write("uav_u"),
    Binding::read("poi_f"),
    Binding::read_write("poi_u"),
    Binding::read_write("act_bits"),
    Binding::read_write("env_f"),
    Binding::read_write("env_u"),
    Binding::read_write("dbg"),
    Binding::read_write("uav_live"),
];

/// Plane indices of the state buffers, read at compile time from the `UF_*`, `UU_*`, ...
/// constants of `shaders/env_common.wgsl` (the one source; a renamed or missing constant fails
/// the build).
pub mod plane {
    use super::super::kernel::wgsl_u32;
    const SRC: &str = include_str!("../../shaders/env_common.wgsl");
    pub const UF_X: usize = wgsl_u32(SRC, "UF_X");
    pub const UF_Y: usize = wgsl_u32(SRC, "UF_Y");
    pub const UF_ENERGY: usize = wgsl_u32(SRC, "UF_ENERGY");
    pub const UF_V: usize = wgsl_u32(SRC, "UF_V");
    pub const UF_OMEGA: usize = wgsl_u32(SRC, "UF_OMEGA");
    pub const UF_SHARE: usize = wgsl_u32(SRC, "UF_SHARE");
    pub const UF_REWARD: usize = wgsl_u32(SRC, "UF_REWARD");
    pub const UF_USED: usize = wgsl_u32(SRC, "UF_USED");
    pub const UF_PLANES: usize = wgsl_u32(SRC, "UF_PLANES");
    pub const UU_CHI: usize = wgsl_u32(SRC, "UU_CHI");
    pub const UU_LOST: usize = wgsl_u32(SRC, "UU_LOST");
    pub const UU_DEPLETED: usize = wgsl_u32(SRC, "UU_DEPLETED");
    pub const UU_LOAD: usize = wgsl_u32(SRC, "UU_LOAD");
    pub const UU_NBRS: usize = wgsl_u32(SRC, "UU_NBRS");
    pub const UU_ALIVE: usize = wgsl_u32(SRC, "UU_ALIVE");
    pub const UU_PLANES: usize = wgsl_u32(SRC, "UU_PLANES");
    pub const PF_X: usize = wgsl_u32(SRC, "PF_X");
    pub const PF_Y: usize = wgsl_u32(SRC, "PF_Y");
    pub const PF_PLANES: usize = wgsl_u32(SRC, "PF_PLANES");
    pub const PU_NTK: usize = wgsl_u32(SRC, "PU_NTK");
    pub const PU_COV: usize = wgsl_u32(SRC, "PU_COV");
    pub const PU_PLANES: usize = wgsl_u32(SRC, "PU_PLANES");
    pub const EF_FAIR: usize = wgsl_u32(SRC, "EF_FAIR");
    pub const EF_RET: usize = wgsl_u32(SRC, "EF_RET");
    pub const EF_PLANES: usize = wgsl_u32(SRC, "EF_PLANES");
    pub const EU_OOB: usize = wgsl_u32(SRC, "EU_OOB");
    pub const EU_LOST: usize = wgsl_u32(SRC, "EU_LOST");
    pub const EU_DEPLETED: usize = wgsl_u32(SRC, "EU_DEPLETED");
    pub const EU_PLANES: usize = wgsl_u32(SRC, "EU_PLANES");
    pub const CTRL_T: usize = wgsl_u32(SRC, "CTRL_T");
    pub const CTRL_ERROR: usize = wgsl_u32(SRC, "CTRL_ERROR");
    pub const CTRL_T_ENV: usize = wgsl_u32(SRC, "CTRL_T_ENV");
    pub const ERR_MAXN: usize = wgsl_u32(SRC, "ERR_MAXN");
}
use plane::*;

/// `FAR` of `shaders/env_common.wgsl`: the `uav_live` position of a UAV that is not alive.
const FAR: f32 = 3.0e38;

/// Batch sizes every wrapper needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dims {
    pub envs: usize,
    pub n: usize,
    pub k: usize,
    /// u32 words per (env, PoI) active mask: `ceil(N / 32)`.
    pub words: usize,
}

super::kernel::uniform_struct! {
    /// The uniform of every env shader (`struct Params` in `shaders/env_common.wgsl`; naga
    /// checks names, offsets and types against [`GpuParams::LAYOUT`] when a kernel is built).
    pub struct GpuParams {
        pub envs: u32,
        pub n: u32,
        pub k: u32,
        pub words: u32,
        pub slots: u32,
        pub pad1: u32,
        pub seed_lo: u32,
        pub seed_hi: u32,
        pub side: f32,
        pub dt_fly: f32,
        pub v_max: f32,
        pub r_comm2: f32,
        pub e_max: f32,
        pub penalty: f32,
        pub h2: f32,
        pub d1: f32,
        pub p1: f32,
        pub los_a: f32,
        pub los_b: f32,
        pub nlos_a: f32,
        pub nlos_b: f32,
        pub p_t: f32,
        pub noise: f32,
        pub r_cov2: f32,
        pub bits: f32,
        pub bandwidth: f32,
        pub d0: f32,
        pub p0: f32,
        pub pi_w: f32,
        pub u_tip2: f32,
        pub two_v02: f32,
        pub drag: f32,
        pub p_hover: f32,
        pub p_c: f32,
        pub dt_tx: f32,
        pub pad0: f32,
    }
}

impl GpuParams {
    fn new(b: &EnvBatch, d: &Dims, seed: u64) -> Self {
        let p = &b.p;
        let c = &p.chan;
        let e = &p.energy;
        Self {
            envs: d.envs as u32,
            n: d.n as u32,
            k: d.k as u32,
            words: d.words as u32,
            slots: p.slots,
            pad1: 0,
            seed_lo: seed as u32,
            seed_hi: (seed >> 32) as u32,
            side: p.side,
            dt_fly: p.dt_fly,
            v_max: p.v_max,
            r_comm2: p.r_comm2,
            e_max: p.e_max,
            penalty: p.penalty,
            h2: c.h2,
            d1: c.d1,
            p1: c.p1,
            los_a: c.los_a,
            los_b: c.los_b,
            nlos_a: c.nlos_a,
            nlos_b: c.nlos_b,
            p_t: c.p_t,
            noise: c.noise,
            r_cov2: c.r_cov2,
            bits: c.bits,
            bandwidth: c.bandwidth,
            d0: c.d0,
            p0: e.p0,
            pi_w: e.pi,
            u_tip2: e.u_tip2,
            two_v02: e.two_v02,
            drag: e.drag,
            p_hover: e.p_hover,
            p_c: e.p_c,
            dt_tx: e.dt_tx,
            pad0: 0.0,
        }
    }
}

/// One kernel of a slot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    RandomActions,
    MoveUavs,
    PoiLinks,
    UavEnergy,
    CoverageReward,
    /// `observe_env` (both entry points); its buffers are allocated by [`GpuEnv::observe`].
    Observe,
}

impl Stage {
    /// The four stages of a slot, in order.
    pub const SLOT: [Stage; 4] = [
        Stage::MoveUavs,
        Stage::PoiLinks,
        Stage::UavEnergy,
        Stage::CoverageReward,
    ];
    fn index(self) -> usize {
        self as usize
    }

    /// The kernel's name (its shader stem), for per-stage timings.
    pub fn name(self) -> &'static str {
        match self {
            Stage::RandomActions => "random_actions",
            Stage::MoveUavs => "move_uavs",
            Stage::PoiLinks => "poi_links",
            Stage::UavEnergy => "uav_energy",
            Stage::CoverageReward => "coverage_reward",
            Stage::Observe => "observe_env",
        }
    }
}

/// Which parts of the state [`GpuEnv::download`] reads back into the host mirror.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    /// All `[E, N]` arrays (positions, energies, actions taken, flags, rewards, ...).
    Uavs,
    /// `n_tk` and `cov_count` (`[E, K]`).
    Pois,
    /// The active-link bits, unpacked into `active` (`[E, K, N]`).
    Active,
    /// The `[E]` episode accumulators (fairness, return, counters).
    Episode,
}

/// One tile of `observe_env`: envs `env0 .. env0 + envs`, its uniform and its bind group of
/// windows into the observation buffers.
struct ObsTileBind {
    envs: usize,
    /// Kept with the bind group that refers to it.
    _uniform: wgpu::Buffer,
    bind: wgpu::BindGroup,
}

struct Obs {
    bufs: [wgpu::Buffer; 5],
    tiles: Vec<ObsTileBind>,
    k_uav: Arc<Kernel>,
    k_poi: Arc<Kernel>,
}

/// The environment batch on the device. See the module doc.
pub struct GpuEnv {
    ctx: GpuContext,
    /// Host mirror: what was last uploaded or downloaded (see [`GpuEnv::download`]).
    pub host: EnvBatch,
    pub dims: Dims,
    params: GpuParams,
    params_buf: wgpu::Buffer,
    ctrl: wgpu::Buffer,
    actions: wgpu::Buffer,
    uav_f: wgpu::Buffer,
    uav_u: wgpu::Buffer,
    poi_f: wgpu::Buffer,
    poi_u: wgpu::Buffer,
    act_bits: wgpu::Buffer,
    env_f: wgpu::Buffer,
    env_u: wgpu::Buffer,
    dbg: wgpu::Buffer,
    /// `[E, N]` vec2: position of each alive UAV, `FAR` otherwise (`shaders/env_bindings.wgsl`).
    uav_live: wgpu::Buffer,
    kernels: Vec<(Arc<Kernel>, wgpu::BindGroup)>,
    obs: Option<Obs>,
    /// A replay batch ([`GpuEnv::replay_batch`]): each env's slot index at
    /// `ctrl[CTRL_T_ENV + e]`, read by `observe_env`.
    t_env: bool,
    /// Built with `debug_links` (`poi_links` specialised to write every link's delay).
    debug_links: bool,
    /// The PoI layouts last uploaded by [`GpuEnv::upload_slots`] (`[E, K]` x, then y): a batch
    /// with the same (every batch of a grid layout) does not upload them again.
    slot_layout: Option<(Vec<f32>, Vec<f32>)>,
    /// Binding limit the observation tiles are sized for (the adapter's unless a test lowers it
    /// with [`GpuEnv::set_obs_binding_limit`]).
    obs_binding_limit: Option<u64>,
    transfers: Transfers,
}

/// Whether a batch of `d` fits the device: every buffer within one storage binding (the error
/// names the largest batch that fits) and every plane index within u32.
fn check_fits(ctx: &GpuContext, d: &Dims, debug_links: bool) -> Result<(), GpuError> {
    let (e64, n64, k64) = (d.envs as u64, d.n as u64, d.k as u64);
    let w64 = d.words as u64;
    let checks: [(&str, u64); 9] = [
        ("uav f32 planes [8, E, N]", UF_PLANES as u64 * n64 * 4),
        ("uav u32 planes [6, E, N]", UU_PLANES as u64 * n64 * 4),
        ("actions [E, N, 2]", n64 * 8),
        ("live UAV positions [E, N, 2]", n64 * 8),
        ("PoI positions [E, K, 2]", PF_PLANES as u64 * k64 * 4),
        ("PoI counters [E, K, 2]", PU_PLANES as u64 * k64 * 4),
        ("active bits [E, K, ceil(N/32)]", k64 * w64 * 4),
        ("env accumulators [3, E]", 12),
        (
            "link-delay debug buffer [E, K, N]",
            if debug_links { k64 * n64 * 4 } else { 0 },
        ),
    ];
    // The largest batch every buffer allows, so the error names one number that works.
    let (limit, max) = ctx.binding_limit();
    let fits = checks
        .iter()
        .filter(|c| c.1 > 0)
        .map(|c| max / c.1)
        .min()
        .unwrap_or(u64::MAX);
    if let Some((what, per_env)) = checks.iter().find(|c| c.1 * e64 > max) {
        return Err(GpuError::Limit {
            what: format!("{what} ({} bytes for {} envs)", per_env * e64, d.envs),
            limit,
            max,
            fits: format!("at most {fits} envs fit with N = {}, K = {}", d.n, d.k),
        });
    }
    // Shader indices are u32: the largest plane index must fit.
    let largest = (UF_PLANES as u64 * n64).max(PU_PLANES as u64 * k64) * e64;
    if largest >= u32::MAX as u64 {
        return Err(GpuError::Limit {
            what: format!("{largest} state elements"),
            limit: "u32 shader indices",
            max: u32::MAX as u64,
            fits: format!(
                "at most {} envs",
                u32::MAX as u64 / (UF_PLANES as u64 * n64).max(PU_PLANES as u64 * k64)
            ),
        });
    }
    Ok(())
}

impl GpuEnv {
    /// `envs` environments of `cfg` on `ctx`. Checks every buffer and dispatch against the
    /// device limits first and names the limit and the largest batch that fits.
    pub fn new(ctx: &GpuContext, cfg: &Config, envs: usize) -> Result<Self, GpuError> {
        Self::with_options(ctx, cfg, envs, false)
    }

    /// As [`GpuEnv::new`]; with `debug_links`, `poi_links` also writes every link's delay (an
    /// `[E, K, N]` buffer, for the equivalence tests).
    pub fn with_options(
        ctx: &GpuContext,
        cfg: &Config,
        envs: usize,
        debug_links: bool,
    ) -> Result<Self, GpuError> {
        Self::build(ctx, cfg, envs, debug_links, false)
    }

    /// A batch of `envs` sampled replay slots of `cfg`'s scenario, to be observed, not stepped:
    /// [`GpuEnv::upload_slots`] writes their states (each env at its own slot index and PoI
    /// layout) and [`GpuEnv::observe`] / `Stage::Observe` observes them with the env's own
    /// `observe_env` (the learner's minibatch observations on the device, `train::algo::common::fused_q`).
    pub fn replay_batch(ctx: &GpuContext, cfg: &Config, envs: usize) -> Result<Self, GpuError> {
        Self::build(ctx, cfg, envs, false, true)
    }

    fn build(
        ctx: &GpuContext,
        cfg: &Config,
        envs: usize,
        debug_links: bool,
        t_env: bool,
    ) -> Result<Self, GpuError> {
        if envs == 0 {
            return Err(GpuError::Invalid {
                what: "envs".into(),
                reason: "must be >= 1".into(),
            });
        }
        // Sizes first: the host mirror of a batch that cannot fit must not be allocated.
        let (n, k) = (cfg.env.num_uavs as usize, cfg.env.num_pois as usize);
        let d = Dims {
            envs,
            n,
            k,
            words: n.div_ceil(32),
        };
        check_fits(ctx, &d, debug_links)?;
        let (e64, n64, k64) = (envs as u64, n as u64, k as u64);
        let w64 = d.words as u64;
        let host = EnvBatch::new(cfg, envs);
        let params = GpuParams::new(&host, &d, 0);
        let st = |label: &str, bytes: u64| buffers::storage(ctx, label, bytes);
        let params_buf = buffers::uniform(ctx, "params", std::mem::size_of::<GpuParams>() as u64);
        let mut env = Self {
            ctx: ctx.clone(),
            dims: d,
            params,
            params_buf,
            ctrl: st(
                "ctrl",
                4 * (CTRL_T_ENV as u64 + if t_env { e64 } else { 0 }),
            ),
            actions: st("actions", e64 * n64 * 8),
            uav_f: st("uav_f", UF_PLANES as u64 * e64 * n64 * 4),
            uav_u: st("uav_u", UU_PLANES as u64 * e64 * n64 * 4),
            poi_f: st("poi_f", PF_PLANES as u64 * e64 * k64 * 4),
            poi_u: st("poi_u", PU_PLANES as u64 * e64 * k64 * 4),
            act_bits: st("act_bits", e64 * k64 * w64 * 4),
            env_f: st("env_f", EF_PLANES as u64 * e64 * 4),
            env_u: st("env_u", EU_PLANES as u64 * e64 * 4),
            dbg: st("dbg", if debug_links { e64 * k64 * n64 * 4 } else { 4 }),
            uav_live: st("uav_live", e64 * n64 * 8),
            host,
            kernels: Vec::new(),
            obs: None,
            t_env,
            debug_links,
            slot_layout: None,
            obs_binding_limit: None,
            transfers: Transfers::default(),
        };
        env.write_params();
        env.kernels = env.step_kernels(debug_links)?;
        Ok(env)
    }

    /// The step's kernels (random actions, moves, links, energy, coverage and reward), each
    /// specialised, checked against the device's grid limits and bound to the env's buffers.
    fn step_kernels(
        &self,
        debug_links: bool,
    ) -> Result<Vec<(Arc<Kernel>, wgpu::BindGroup)>, GpuError> {
        let (ctx, d) = (&self.ctx, &self.dims);
        let mut kernels = Vec::new();
        let shaders = [
            (
                &random_actions::SHADER,
                random_actions::ENTRY,
                random_actions::threads(d),
            ),
            (&move_uavs::SHADER, move_uavs::ENTRY, move_uavs::threads(d)),
            (&poi_links::SHADER, poi_links::ENTRY, poi_links::threads(d)),
            (
                &uav_energy::SHADER,
                uav_energy::ENTRY,
                uav_energy::threads(d),
            ),
            (
                &coverage_reward::SHADER,
                coverage_reward::ENTRY,
                coverage_reward::threads(d),
            ),
        ];
        // N-sized scratch arrays (see poi_links::constants).
        let (links, maxn) = (
            poi_links::link_constants(d, debug_links),
            poi_links::constants(d),
        );
        for (shader, entry, threads) in shaders {
            let consts: &[(&str, u32)] = match entry {
                poi_links::ENTRY => &links,
                uav_energy::ENTRY => &maxn,
                _ => &[],
            };
            let k = ctx.kernel_specialised(shader, entry, consts)?;
            k.grid(ctx, threads)?;
            let bind = k.bind_group(
                ctx,
                &[
                    &self.params_buf,
                    &self.ctrl,
                    &self.actions,
                    &self.uav_f,
                    &self.uav_u,
                    &self.poi_f,
                    &self.poi_u,
                    &self.act_bits,
                    &self.env_f,
                    &self.env_u,
                    &self.dbg,
                    &self.uav_live,
                ],
            );
            kernels.push((k, bind));
        }
        Ok(kernels)
    }

    pub fn context(&self) -> &GpuContext {
        &self.ctx
    }

    /// Host <-> device traffic so far.
    pub fn transfers(&self) -> Transfers {
        self.transfers
    }

    /// Slots played in the current episode.
    pub fn t(&self) -> u32 {
        self.host.t
    }

    fn write_params(&mut self) {
        buffers::upload(
            &self.ctx,
            &self.params_buf,
            0,
            std::slice::from_ref(&self.params),
            &mut self.transfers,
        );
    }

    /// The eq. 8 penalty weight of the slots played from now on (the host mirror's too); a
    /// weight equal to the current one uploads nothing.
    pub fn set_penalty(&mut self, penalty: f32) {
        self.host.p.penalty = penalty;
        if self.params.penalty.to_bits() != penalty.to_bits() {
            self.params.penalty = penalty;
            self.write_params();
        }
    }

    /// Seed of the on-device random policy (`Stage::RandomActions`).
    pub fn set_action_seed(&mut self, seed: u64) {
        self.params.seed_lo = seed as u32;
        self.params.seed_hi = (seed >> 32) as u32;
        self.write_params();
    }

    /// New episode in every env (placement on the CPU, then one upload of the whole state).
    pub fn reset(&mut self, seeds: &[u64]) -> Result<(), GpuError> {
        if seeds.len() != self.dims.envs {
            return Err(GpuError::Invalid {
                what: "reset".into(),
                reason: format!("{} seeds for {} envs", seeds.len(), self.dims.envs),
            });
        }
        self.host.reset(seeds);
        self.upload_state();
        Ok(())
    }

    /// Uploads the whole host mirror (tests set arbitrary states this way). `alive` is derived
    /// from the energies, as `move_uavs` would.
    pub fn upload_state(&mut self) {
        // It overwrites the PoI positions.
        self.slot_layout = None;
        let h = &self.host;
        let (en, e) = (
            (self.dims.envs * self.dims.n) as u64 * 4,
            self.dims.envs as u64 * 4,
        );
        let alive: Vec<u32> = h.energy.iter().map(|&x| u32::from(x > 0.0)).collect();
        let live = live_positions(&h.x, &h.y, &h.energy);
        let t = &mut self.transfers;
        let c = &self.ctx;
        for (pl, v) in [
            (UF_X, &h.x),
            (UF_Y, &h.y),
            (UF_ENERGY, &h.energy),
            (UF_V, &h.v),
            (UF_OMEGA, &h.omega),
            (UF_SHARE, &h.share),
            (UF_REWARD, &h.reward),
            (UF_USED, &h.energy_used),
        ] {
            buffers::upload(c, &self.uav_f, pl as u64 * en, v, t);
        }
        for (pl, v) in [
            (UU_CHI, &h.chi),
            (UU_LOST, &h.lost),
            (UU_DEPLETED, &h.depleted),
            (UU_LOAD, &h.load),
            (UU_NBRS, &h.nbrs),
            (UU_ALIVE, &alive),
        ] {
            buffers::upload(c, &self.uav_u, pl as u64 * en, v, t);
        }
        buffers::upload(c, &self.uav_live, 0, &live, t);
        buffers::upload(c, &self.poi_f, 0, &poi_positions(&h.poi_x, &h.poi_y), t);
        buffers::upload(c, &self.poi_u, 0, &poi_counters(&h.n_tk, &h.cov_count), t);
        let bits = pack_active(&h.active, &self.dims);
        buffers::upload(c, &self.act_bits, 0, &bits, t);
        buffers::upload(c, &self.env_f, 0, &h.fairness_t, t);
        buffers::upload(c, &self.env_f, e, &h.ep_return, t);
        buffers::upload(c, &self.env_u, 0, &h.ep_out_of_area, t);
        buffers::upload(c, &self.env_u, e, &h.ep_lost, t);
        buffers::upload(c, &self.env_u, 2 * e, &h.ep_depleted, t);
        buffers::upload(c, &self.ctrl, 0, &[h.t, 0, 0, 0], t);
    }

    /// Uploads the states of a batch of sampled slots into a [`GpuEnv::replay_batch`] (what
    /// `observe_env` reads: positions, energies, `chi`, the live positions derived from them as
    /// `move_uavs` would, PoI layouts, counts and each env's slot index: 8 uploads,
    /// `4 E (1 + 6 N + 4 K)` bytes, or 7 uploads and `8 E K` bytes less when the PoI
    /// layouts are those already on the device, as they always are with a grid layout). The host
    /// mirror and [`GpuEnv::reset`]'s state are not touched.
    pub fn upload_slots(&mut self, s: &SlotBatch) -> Result<(), GpuError> {
        let d = self.dims;
        let bad = |reason: String| GpuError::Invalid {
            what: "upload_slots".into(),
            reason,
        };
        if !self.t_env {
            return Err(bad("the env was not built by GpuEnv::replay_batch".into()));
        }
        if (s.envs, s.n, s.k) != (d.envs, d.n, d.k) || !s.is_consistent() {
            return Err(bad(format!(
                "a batch of {} envs of N = {}, K = {} (arrays consistent: {}) for {} envs of N = {}, K = {}",
                s.envs,
                s.n,
                s.k,
                s.is_consistent(),
                d.envs,
                d.n,
                d.k
            )));
        }
        let live = live_positions(&s.x, &s.y, &s.energy);
        let en = (d.envs * d.n) as u64 * 4;
        let (c, t) = (&self.ctx, &mut self.transfers);
        for (pl, v) in [(UF_X, &s.x), (UF_Y, &s.y), (UF_ENERGY, &s.energy)] {
            buffers::upload(c, &self.uav_f, pl as u64 * en, v, t);
        }
        buffers::upload(c, &self.uav_u, UU_CHI as u64 * en, &s.chi, t);
        buffers::upload(c, &self.uav_live, 0, &live, t);
        let same = |l: &(Vec<f32>, Vec<f32>)| l.0 == s.poi_x && l.1 == s.poi_y;
        if !self.slot_layout.as_ref().is_some_and(same) {
            buffers::upload(c, &self.poi_f, 0, &poi_positions(&s.poi_x, &s.poi_y), t);
            self.slot_layout = Some((s.poi_x.clone(), s.poi_y.clone()));
        }
        buffers::upload(c, &self.poi_u, 0, &poi_counters(&s.n_tk, &s.cov_count), t);
        buffers::upload(c, &self.ctrl, CTRL_T_ENV as u64 * 4, &s.t, t);
        Ok(())
    }

    /// Uploads `[E, N, 2]` actions for the next slot.
    pub fn upload_actions(&mut self, actions: &[f32]) -> Result<(), GpuError> {
        let want = self.dims.envs * self.dims.n * 2;
        if actions.len() != want {
            return Err(GpuError::Invalid {
                what: "actions".into(),
                reason: format!("{} values, expected [E, N, 2] = {want}", actions.len()),
            });
        }
        buffers::upload(&self.ctx, &self.actions, 0, actions, &mut self.transfers);
        Ok(())
    }

    fn threads(&self, s: Stage) -> u64 {
        let d = &self.dims;
        match s {
            Stage::RandomActions => random_actions::threads(d),
            Stage::MoveUavs => move_uavs::threads(d),
            Stage::PoiLinks => poi_links::threads(d),
            Stage::UavEnergy => uav_energy::threads(d),
            Stage::CoverageReward => coverage_reward::threads(d),
            Stage::Observe => 0,
        }
    }

    /// Records and submits `stages` in one compute pass (wgpu orders the dispatches and puts
    /// the storage barriers between them); each `CoverageReward` in it is one slot played.
    fn submit(&mut self, stages: &[Stage]) -> Result<(), GpuError> {
        let mut enc = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("env step"),
            });
        self.record_stages(&mut enc, stages)?;
        self.ctx.queue.submit([enc.finish()]);
        self.transfers.submissions += 1;
        Ok(())
    }

    /// Records `stages` as one compute pass into `enc`, for callers that compose the env with
    /// other device work in one submission (the GPU rollout); the caller submits `enc`. The
    /// host clock ([`GpuEnv::t`]) advances by the slots recorded.
    pub fn record_stages(
        &mut self,
        enc: &mut wgpu::CommandEncoder,
        stages: &[Stage],
    ) -> Result<(), GpuError> {
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("env step"),
                timestamp_writes: None,
            });
            for &s in stages {
                if s == Stage::Observe {
                    let Some(o) = &self.obs else {
                        return Err(GpuError::Invalid {
                            what: "Stage::Observe".into(),
                            reason: "call observe() or prepare_observe() once first (it allocates the buffers)".into(),
                        });
                    };
                    let d = &self.dims;
                    for t in &o.tiles {
                        let tu = observe_env::threads_uav(t.envs);
                        o.k_uav.dispatch(&self.ctx, &mut pass, &t.bind, tu)?;
                    }
                    for t in &o.tiles {
                        let tp = observe_env::threads_poi(t.envs, d);
                        o.k_poi.dispatch(&self.ctx, &mut pass, &t.bind, tp)?;
                    }
                    continue;
                }
                let (k, bg) = &self.kernels[s.index()];
                k.dispatch(&self.ctx, &mut pass, bg, self.threads(s))?;
            }
        }
        let slots = stages
            .iter()
            .filter(|&&s| s == Stage::CoverageReward)
            .count() as u32;
        self.host.t += slots;
        Ok(())
    }

    /// The `[E, N, 2]` action buffer the next slot's `move_uavs` reads.
    pub fn actions_buffer(&self) -> &wgpu::Buffer {
        &self.actions
    }

    /// Bytes of one [`GpuEnv::record_snapshot`]: `4 E N + 2 E K` words.
    pub fn snapshot_bytes(&self) -> u64 {
        let d = &self.dims;
        (4 * d.envs * d.n + 2 * d.envs * d.k) as u64 * 4
    }

    /// Records copies of the state a replay slot stores into `dst` at byte `offset`: f32
    /// `x, y, energy` (`[E, N]` each), then u32 `chi` (`[E, N]`), then the PoI counters as the
    /// device keeps them, `[E, K, 2]` pairs (`PU_NTK`, `PU_COV`; [`poi_counters_into`] splits
    /// them); [`GpuEnv::snapshot_bytes`] bytes in all.
    pub fn record_snapshot(&self, enc: &mut wgpu::CommandEncoder, dst: &wgpu::Buffer, offset: u64) {
        let d = &self.dims;
        let (en, ek) = ((d.envs * d.n) as u64 * 4, (d.envs * d.k) as u64 * 4);
        let mut at = offset;
        for (buf, plane, len) in [
            (&self.uav_f, UF_X, en),
            (&self.uav_f, UF_Y, en),
            (&self.uav_f, UF_ENERGY, en),
            (&self.uav_u, UU_CHI, en),
            (&self.poi_u, 0, PU_PLANES as u64 * ek),
        ] {
            enc.copy_buffer_to_buffer(buf, plane as u64 * len, dst, at, len);
            at += len;
        }
    }

    /// Bytes of one [`GpuEnv::record_slot_outputs`]: `3 E N` f32.
    pub fn slot_output_bytes(&self) -> u64 {
        (3 * self.dims.envs * self.dims.n) as u64 * 4
    }

    /// Records copies of the last slot's actions (`[E, N, 2]`) and rewards (`[E, N]`) into
    /// `dst` at byte `offset`.
    pub fn record_slot_outputs(
        &self,
        enc: &mut wgpu::CommandEncoder,
        dst: &wgpu::Buffer,
        offset: u64,
    ) {
        let en = (self.dims.envs * self.dims.n) as u64 * 4;
        enc.copy_buffer_to_buffer(&self.actions, 0, dst, offset, 2 * en);
        enc.copy_buffer_to_buffer(&self.uav_f, UF_REWARD as u64 * en, dst, offset + 2 * en, en);
    }

    /// Counts a submission made by a caller of [`GpuEnv::record_stages`].
    pub fn count_submission(&mut self) {
        self.transfers.submissions += 1;
    }

    /// Runs one stage alone (tests compare each kernel with its CPU twin this way).
    pub fn run_stage(&mut self, s: Stage) -> Result<(), GpuError> {
        self.submit(&[s])
    }

    /// Any sequence of stages in one submission (e.g. several slots of the on-device random
    /// policy with observations: what the benchmark times).
    pub fn run_stages(&mut self, stages: &[Stage]) -> Result<(), GpuError> {
        self.submit(stages)
    }

    /// One slot with `actions` (`[E, N, 2]`): one upload, one submission, no readback.
    pub fn step(&mut self, actions: &[f32]) -> Result<(), GpuError> {
        self.upload_actions(actions)?;
        self.submit(&Stage::SLOT)
    }

    /// `slots` slots of the on-device random policy in one submission, no transfer at all.
    pub fn step_random(&mut self, slots: usize) -> Result<(), GpuError> {
        let mut stages = Vec::with_capacity(slots * 5);
        for _ in 0..slots {
            stages.push(Stage::RandomActions);
            stages.extend_from_slice(&Stage::SLOT);
        }
        self.submit(&stages)
    }

    /// Blocks until the submitted work is done.
    pub fn wait(&self) -> Result<(), GpuError> {
        self.ctx.wait()
    }

    /// Reads `parts` of the device state back into [`GpuEnv::host`] (one submission, counted).
    pub fn download(&mut self, parts: &[Part]) -> Result<(), GpuError> {
        let d = self.dims;
        let (en, ek, e) = (d.envs * d.n, d.envs * d.k, d.envs);
        let mut uf = vec![
            0f32;
            if parts.contains(&Part::Uavs) {
                UF_PLANES * en
            } else {
                0
            }
        ];
        let mut uu = vec![
            0u32;
            if parts.contains(&Part::Uavs) {
                UU_PLANES * en
            } else {
                0
            }
        ];
        let mut pu = vec![
            0u32;
            if parts.contains(&Part::Pois) {
                PU_PLANES * ek
            } else {
                0
            }
        ];
        let mut ab = vec![
            0u32;
            if parts.contains(&Part::Active) {
                ek * d.words
            } else {
                0
            }
        ];
        let ep = parts.contains(&Part::Episode);
        let mut efv = vec![0f32; if ep { EF_PLANES * e } else { 0 }];
        let mut euv = vec![0u32; if ep { EU_PLANES * e } else { 0 }];
        let mut ctrl = [0u32; 4];
        {
            let mut list: Vec<(&wgpu::Buffer, u64, &mut [u8])> = vec![
                (&self.uav_f, 0, bytemuck::cast_slice_mut(&mut uf)),
                (&self.uav_u, 0, bytemuck::cast_slice_mut(&mut uu)),
                (&self.poi_u, 0, bytemuck::cast_slice_mut(&mut pu)),
                (&self.act_bits, 0, bytemuck::cast_slice_mut(&mut ab)),
                (&self.env_f, 0, bytemuck::cast_slice_mut(&mut efv)),
                (&self.env_u, 0, bytemuck::cast_slice_mut(&mut euv)),
                (&self.ctrl, 0, bytemuck::cast_slice_mut(&mut ctrl)),
            ];
            let bytes: u64 = list.iter().map(|p| p.2.len() as u64).sum();
            buffers::read_many(&self.ctx, &mut list)?;
            self.transfers.readbacks += 1;
            self.transfers.readback_bytes += bytes;
            self.transfers.submissions += 1;
        }
        if ctrl[CTRL_ERROR] != 0 {
            return Err(GpuError::Shader {
                shader: "poi_links".into(),
                reason: format!(
                    "the kernel flagged error {} (ERR_MAXN = {ERR_MAXN}: specialised for another N \
                     than the batch's {}); its outputs are not valid",
                    ctrl[CTRL_ERROR], self.dims.n
                ),
            });
        }
        let h = &mut self.host;
        h.t = ctrl[CTRL_T];
        if !uf.is_empty() {
            let p = |i: usize| &uf[i * en..(i + 1) * en];
            h.x.copy_from_slice(p(UF_X));
            h.y.copy_from_slice(p(UF_Y));
            h.energy.copy_from_slice(p(UF_ENERGY));
            h.v.copy_from_slice(p(UF_V));
            h.omega.copy_from_slice(p(UF_OMEGA));
            h.share.copy_from_slice(p(UF_SHARE));
            h.reward.copy_from_slice(p(UF_REWARD));
            h.energy_used.copy_from_slice(p(UF_USED));
            let q = |i: usize| &uu[i * en..(i + 1) * en];
            h.chi.copy_from_slice(q(UU_CHI));
            h.lost.copy_from_slice(q(UU_LOST));
            h.depleted.copy_from_slice(q(UU_DEPLETED));
            h.load.copy_from_slice(q(UU_LOAD));
            h.nbrs.copy_from_slice(q(UU_NBRS));
        }
        if !pu.is_empty() {
            poi_counters_into(&pu, &mut h.n_tk, &mut h.cov_count);
        }
        if !ab.is_empty() {
            unpack_active(&ab, &d, &mut h.active);
        }
        if ep {
            h.fairness_t.copy_from_slice(&efv[..e]);
            h.ep_return.copy_from_slice(&efv[e..2 * e]);
            h.ep_out_of_area.copy_from_slice(&euv[..e]);
            h.ep_lost.copy_from_slice(&euv[e..2 * e]);
            h.ep_depleted.copy_from_slice(&euv[2 * e..3 * e]);
        }
        Ok(())
    }

    /// Reads back the `[E, N, 2]` actions buffer (what the on-device policy drew).
    pub fn download_actions(&mut self, out: &mut [f32]) -> Result<(), GpuError> {
        let want = self.dims.envs * self.dims.n * 2;
        if out.len() != want {
            return Err(GpuError::Invalid {
                what: "download_actions".into(),
                reason: format!("{} values, expected [E, N, 2] = {want}", out.len()),
            });
        }
        buffers::read_into(&self.ctx, &self.actions, 0, out)?;
        self.transfers.readbacks += 1;
        self.transfers.readback_bytes += want as u64 * 4;
        Ok(())
    }

    /// Episode metrics of every env (reads back the `[E, N]`, `[E, K]` counters and the `[E]`
    /// accumulators once).
    pub fn metrics(&mut self) -> Result<Vec<EpisodeMetrics>, GpuError> {
        self.download(&[Part::Uavs, Part::Pois, Part::Episode])?;
        Ok((0..self.dims.envs).map(|e| self.host.metrics(e)).collect())
    }

    /// The `[E, K, N]` link delays of the last `poi_links` (`-1` = not in range); needs
    /// `debug_links` at construction.
    pub fn download_link_delays(&mut self) -> Result<Vec<f32>, GpuError> {
        if !self.debug_links {
            return Err(GpuError::Invalid {
                what: "download_link_delays".into(),
                reason: "the env was built without debug_links".into(),
            });
        }
        let d = self.dims;
        let mut out = vec![0f32; d.envs * d.k * d.n];
        buffers::read_into(&self.ctx, &self.dbg, 0, &mut out)?;
        self.transfers.readbacks += 1;
        self.transfers.readback_bytes += out.len() as u64 * 4;
        Ok(out)
    }

    /// Builds the observations of the current state on the device (buffers allocated on first
    /// use; their sizes are checked against the limits). Batches whose observation arrays
    /// exceed one storage binding are observed in tiles ([`GpuEnv::obs_tiles`]).
    pub fn observe(&mut self) -> Result<(), GpuError> {
        if self.obs.is_none() {
            self.obs = Some(self.make_obs(true)?);
        }
        self.submit(&[Stage::Observe])
    }

    /// Allocates the observation buffers without running anything, so `Stage::Observe` can be
    /// recorded and [`GpuEnv::obs_buffers`] bound by device consumers. Those bind each buffer
    /// whole, so here each must fit one storage binding (a limit error names the largest batch
    /// that fits); [`GpuEnv::observe`] alone tiles.
    pub fn prepare_observe(&mut self) -> Result<(), GpuError> {
        if self.obs.is_none() {
            self.obs = Some(self.make_obs(false)?);
        }
        Ok(())
    }

    /// The device observation buffers `[self_feat, nbr_feat, nbr_mask, poi_feat, poi_mask]`
    /// (docs/MODEL.md layout), for kernels that consume them on the device; `None` before the
    /// first [`GpuEnv::observe`].
    pub fn obs_buffers(&self) -> Option<&[wgpu::Buffer; 5]> {
        self.obs.as_ref().map(|o| &o.bufs)
    }

    /// Reads the observations of the last [`GpuEnv::observe`] into `obs`.
    pub fn download_obs(&mut self, obs: &mut ObsBatch) -> Result<(), GpuError> {
        let d = self.dims;
        if obs.envs != d.envs || obs.n != d.n || obs.k != d.k {
            return Err(GpuError::Invalid {
                what: "download_obs".into(),
                reason: "ObsBatch shape differs from the env batch".into(),
            });
        }
        let Some(o) = &self.obs else {
            return Err(GpuError::Invalid {
                what: "download_obs".into(),
                reason: "call observe() first".into(),
            });
        };
        // The masks are bit-packed on the device (the attention kernels' layout): read the
        // words, then unpack them to the f32 layout of `ObsBatch`.
        let nb = nbr_slots(d.n);
        let mut nbr_bits = vec![0u32; d.envs * d.n * mask_words(nb)];
        let mut poi_bits = vec![0u32; d.envs * d.n * mask_words(d.k)];
        let mut list: Vec<(&wgpu::Buffer, u64, &mut [u8])> = vec![
            (&o.bufs[0], 0, bytemuck::cast_slice_mut(&mut obs.self_feat)),
            (&o.bufs[1], 0, bytemuck::cast_slice_mut(&mut obs.nbr_feat)),
            (&o.bufs[2], 0, bytemuck::cast_slice_mut(&mut nbr_bits)),
            (&o.bufs[3], 0, bytemuck::cast_slice_mut(&mut obs.poi_feat)),
            (&o.bufs[4], 0, bytemuck::cast_slice_mut(&mut poi_bits)),
        ];
        let bytes: u64 = list.iter().map(|p| p.2.len() as u64).sum();
        buffers::read_many(&self.ctx, &mut list)?;
        buffers::unpack_mask(&nbr_bits, nb, &mut obs.nbr_mask);
        buffers::unpack_mask(&poi_bits, d.k, &mut obs.poi_mask);
        self.transfers.readbacks += 1;
        self.transfers.readback_bytes += bytes;
        self.transfers.submissions += 1;
        Ok(())
    }

    /// Sizes the observation tiles for a binding limit of `bytes` instead of the adapter's
    /// (tests force tiling at small batch sizes this way); call before the first observe.
    pub fn set_obs_binding_limit(&mut self, bytes: u64) -> Result<(), GpuError> {
        if self.obs.is_some() {
            return Err(GpuError::Invalid {
                what: "set_obs_binding_limit".into(),
                reason: "the observation buffers are already allocated".into(),
            });
        }
        self.obs_binding_limit = Some(bytes);
        Ok(())
    }

    /// Observation tiles: `(env0, envs)` of each `observe_env` dispatch pair (one tile when
    /// everything fits one binding); empty before the first observe.
    pub fn obs_tiles(&self) -> Vec<(usize, usize)> {
        let Some(o) = &self.obs else {
            return Vec::new();
        };
        let mut at = 0;
        o.tiles
            .iter()
            .map(|t| {
                at += t.envs;
                (at - t.envs, t.envs)
            })
            .collect()
    }

    fn make_obs(&self, tiled: bool) -> Result<Obs, GpuError> {
        let d = self.dims;
        let nb = nbr_slots(d.n) as u64;
        let (e64, n64, k64) = (d.envs as u64, d.n as u64, d.k as u64);
        let sizes = [
            ("obs self_feat [E*N, 5]", n64 * UAV_FEAT as u64 * 4),
            ("obs nbr_feat [E*N, M, 5]", n64 * nb * UAV_FEAT as u64 * 4),
            (
                "obs nbr_mask [E*N, ceil(M/32)] bits",
                n64 * mask_words(nb as usize) as u64 * 4,
            ),
            ("obs poi_feat [E, K, 4]", k64 * POI_FEAT as u64 * 4),
            (
                "obs poi_mask [E*N, ceil(K/32)] bits",
                n64 * mask_words(d.k) as u64 * 4,
            ),
        ];
        // Each array is one buffer (bounded by max_buffer_size), bound per tile as a window
        // (bounded by the binding limit).
        let l = &self.ctx.limits;
        for (what, per_env) in sizes {
            if per_env * e64 > l.max_buffer_size {
                return Err(GpuError::Limit {
                    what: format!("{what} ({} bytes)", per_env * e64),
                    limit: "max_buffer_size",
                    max: l.max_buffer_size,
                    fits: format!("at most {} envs", l.max_buffer_size / per_env.max(1)),
                });
            }
        }
        if !tiled {
            for (what, per_env) in sizes {
                self.ctx
                    .check_binding(what, per_env * e64, per_env, "envs")?;
            }
        }
        let limit = self
            .obs_binding_limit
            .unwrap_or(l.max_storage_buffer_binding_size);
        let per_env = sizes.map(|s| s.1);
        let Some(te) = observe_env::tile_envs(d.envs, &per_env, limit) else {
            let (what, pe) = sizes
                .iter()
                .max_by_key(|s| s.1)
                .copied()
                .unwrap_or(sizes[0]);
            return Err(GpuError::Limit {
                what: format!("a tile of 64 envs of {what} ({} bytes)", 64 * pe),
                limit: "max_storage_buffer_binding_size",
                max: limit,
                fits: format!("observation tiles need 64 envs; at most {} fit", limit / pe),
            });
        };
        let bufs = sizes.map(|(what, per_env)| buffers::storage(&self.ctx, what, per_env * e64));
        // The module is specialised to N as a whole (`observe_uav`'s per-env arrays).
        let consts = poi_links::constants(&d);
        let k_uav =
            self.ctx
                .kernel_specialised(&observe_env::SHADER, observe_env::ENTRY_UAV, &consts)?;
        let k_poi =
            self.ctx
                .kernel_specialised(&observe_env::SHADER, observe_env::ENTRY_POI, &consts)?;
        let mut tiles = Vec::new();
        let mut env0 = 0;
        while env0 < d.envs {
            let envs = te.min(d.envs - env0);
            k_uav.grid(&self.ctx, observe_env::threads_uav(envs))?;
            k_poi.grid(&self.ctx, observe_env::threads_poi(envs, &d))?;
            let tile = observe_env::ObsTile {
                env0: env0 as u32,
                envs: envs as u32,
                t_env: u32::from(self.t_env),
                pad1: 0,
            };
            let uniform = buffers::uniform(
                &self.ctx,
                "obs tile",
                std::mem::size_of::<observe_env::ObsTile>() as u64,
            );
            // Written once at allocation; not a per-step transfer (the counters track those).
            self.ctx
                .queue
                .write_buffer(&uniform, 0, bytemuck::bytes_of(&tile));
            let win = |i: usize| {
                let pe = per_env[i];
                (&bufs[i], env0 as u64 * pe, Some(envs as u64 * pe))
            };
            let bind = k_uav.bind_group_windows(
                &self.ctx,
                &[
                    (&self.params_buf, 0, None),
                    (&self.ctrl, 0, None),
                    (&self.uav_f, 0, None),
                    (&self.uav_u, 0, None),
                    (&self.poi_f, 0, None),
                    (&self.poi_u, 0, None),
                    win(0),
                    win(1),
                    win(2),
                    win(3),
                    win(4),
                    (&self.uav_live, 0, None),
                    (&uniform, 0, None),
                ],
            );
            tiles.push(ObsTileBind {
                envs,
                _uniform: uniform,
                bind,
            });
            env0 += envs;
        }
        Ok(Obs {
            bufs,
            tiles,
            k_uav,
            k_poi,
        })
    }
}

/// The `uav_live` plane of UAVs at `x`, `y` with `energy`: the position of each alive one,
/// `FAR` otherwise (what `move_uavs` and `uav_energy` write).
/// `poi_f` as the device keeps it: `[E, K]` pairs, component `PF_X` the x coordinate and
/// `PF_Y` the y coordinate.
fn poi_positions(x: &[f32], y: &[f32]) -> Vec<f32> {
    let mut planes: [&[f32]; 2] = [&[], &[]];
    planes[PF_X] = x;
    planes[PF_Y] = y;
    buffers::interleave2(planes)
}

/// `poi_u` as the device keeps it: `[E, K]` pairs, component `PU_NTK` and `PU_COV`.
fn poi_counters(n_tk: &[u32], cov_count: &[u32]) -> Vec<u32> {
    let mut planes: [&[u32]; 2] = [&[], &[]];
    planes[PU_NTK] = n_tk;
    planes[PU_COV] = cov_count;
    buffers::interleave2(planes)
}

/// Splits the device's `[E, K]` PoI counter pairs (`poi_u`, or the tail of a
/// [`GpuEnv::record_snapshot`]) into `n_tk` and `cov_count`.
pub fn poi_counters_into(pairs: &[u32], n_tk: &mut [u32], cov_count: &mut [u32]) {
    for ((p, n), c) in pairs.chunks_exact(2).zip(n_tk).zip(cov_count) {
        *n = p[PU_NTK];
        *c = p[PU_COV];
    }
}

fn live_positions(x: &[f32], y: &[f32], energy: &[f32]) -> Vec<[f32; 2]> {
    x.iter()
        .zip(y)
        .zip(energy)
        .map(|((&x, &y), &e)| if e > 0.0 { [x, y] } else { [FAR, FAR] })
        .collect()
}

/// `[E, K, N]` 0/1 to `[E, K, ceil(N/32)]` bit words.
pub fn pack_active(active: &[u32], d: &Dims) -> Vec<u32> {
    debug_assert_eq!(d.words, mask_words(d.n));
    buffers::pack_rows(active, d.n, |&a| a != 0)
}

/// Inverse of [`pack_active`].
pub fn unpack_active(bits: &[u32], d: &Dims, active: &mut [u32]) {
    buffers::unpack_rows(bits, d.n, active, 1, 0);
}
