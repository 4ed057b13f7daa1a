// env_common.wgsl — prelude of every environment shader (prepended by the Rust wrappers; not a
// shader on its own). The uniform `Params` (twin: `gpu::env::GpuParams`, whose field names,
// offsets and types naga checks against this struct whenever a kernel is built), the state
// plane indices (the one source: `gpu::env::plane` reads them from this file at compile time)
// and the physics functions, line by line the same as src/env/physics.rs.
// log10(x) = log2(x) * LOG10_2 on both paths (WGSL has no log10).

const WG: u32 = 64u;
const PI: f32 = 3.14159265358979323846;
const LOG10_2: f32 = 0.30102999566398120;
const LOG2_10: f32 = 3.32192809488736234;

struct Params {
    envs: u32, n: u32, k: u32, words: u32,
    slots: u32, pad1: u32, seed_lo: u32, seed_hi: u32,
    side: f32, dt_fly: f32, v_max: f32, r_comm2: f32,
    e_max: f32, penalty: f32, h2: f32, d1: f32,
    p1: f32, los_a: f32, los_b: f32, nlos_a: f32,
    nlos_b: f32, p_t: f32, noise: f32, r_cov2: f32,
    bits: f32, bandwidth: f32, d0: f32, p0: f32,
    pi_w: f32, u_tip2: f32, two_v02: f32, drag: f32,
    p_hover: f32, p_c: f32, dt_tx: f32, pad0: f32,
}

// Planes of uav_f / uav_u ([plane][E*N]) and env_f / env_u ([plane][E]); each *_PLANES is the
// plane count of its buffer. poi_f / poi_u are interleaved instead, [E*K] of vec2 (PF_* / PU_*
// are the components, *_PLANES their count): a PoI's position, or its n_tk and coverage count,
// is one load (every per-lane memory operation costs on lavapipe; docs/GPU.md, "What costs on
// lavapipe").
const UF_X: u32 = 0u;
const UF_Y: u32 = 1u;
const UF_ENERGY: u32 = 2u;
const UF_V: u32 = 3u;
const UF_OMEGA: u32 = 4u;
const UF_SHARE: u32 = 5u;
const UF_REWARD: u32 = 6u;
const UF_USED: u32 = 7u;
const UF_PLANES: u32 = 8u;
const UU_CHI: u32 = 0u;
const UU_LOST: u32 = 1u;
const UU_DEPLETED: u32 = 2u;
const UU_LOAD: u32 = 3u;
const UU_NBRS: u32 = 4u;
const UU_ALIVE: u32 = 5u;
const UU_PLANES: u32 = 6u;
const PF_X: u32 = 0u;
const PF_Y: u32 = 1u;
const PF_PLANES: u32 = 2u;
const PU_NTK: u32 = 0u;
const PU_COV: u32 = 1u;
const PU_PLANES: u32 = 2u;
const EF_FAIR: u32 = 0u;
const EF_RET: u32 = 1u;
const EF_PLANES: u32 = 2u;
const EU_OOB: u32 = 0u;
const EU_LOST: u32 = 1u;
const EU_DEPLETED: u32 = 2u;
const EU_PLANES: u32 = 3u;
// ctrl[CTRL_T] = slots played; ctrl[CTRL_ERROR] != 0: a kernel found itself misconfigured
// (ERR_MAXN: poi_links, uav_energy or observe_env specialised for another N);
// GpuEnv::download reports it as an error.
const CTRL_T: u32 = 0u;
const CTRL_ERROR: u32 = 1u;
// A replay batch (the learner's sampled slots, each at its own slot of its own episode) keeps
// env e's slot index at ctrl[CTRL_T_ENV + e]; `observe_env` reads it there when its tile says so.
const CTRL_T_ENV: u32 = 4u;
const ERR_MAXN: u32 = 1u;

// Position in `uav_live` of a UAV that is not alive: every squared distance from it overflows to
// +inf, so no range test (r_cov, r_comm: finite, config-checked) passes and no flag is needed.
const FAR: f32 = 3.0e38;

// Linear thread index of a dispatch folded into 2D (see gpu::kernel).
fn linear_id(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * WG;
}

fn log10_(x: f32) -> f32 {
    return log2(x) * LOG10_2;
}

struct Link {
    plos: f32,
    g_los: f32,
    g_nlos: f32,
}

fn plos(d2: f32, d1: f32, p1: f32) -> f32 {
    if (d2 <= d1) {
        return 1.0;
    }
    return d1 / d2 + exp(-d2 / p1) * (1.0 - d1 / d2);
}

fn gain_from_db(pl_db: f32) -> f32 {
    return exp2(-0.1 * LOG2_10 * pl_db);
}

fn link(dh2: f32, c: Params) -> Link {
    let d2 = sqrt(dh2);
    let log_d = 0.5 * log10_(dh2 + c.h2);
    let pl_los = c.los_a + c.los_b * log_d;
    let pl_nlos = max(pl_los, c.nlos_a + c.nlos_b * log_d);
    return Link(plos(d2, c.d1, c.p1), gain_from_db(pl_los), gain_from_db(pl_nlos));
}

fn mean_rx_power(l: Link, p_t: f32) -> f32 {
    return p_t * (l.plos * l.g_los + (1.0 - l.plos) * l.g_nlos);
}

fn rate(l: Link, i_w: f32, c: Params) -> f32 {
    let den = i_w + c.noise;
    let c_los = log2(1.0 + c.p_t * l.g_los / den);
    let c_nlos = log2(1.0 + c.p_t * l.g_nlos / den);
    return l.plos * c_los + (1.0 - l.plos) * c_nlos;
}

fn delay(r: f32, c: Params) -> f32 {
    return c.bits / (c.bandwidth * r);
}

fn propulsion_power(v: f32, c: Params) -> f32 {
    let v2 = v * v;
    let x = v2 / c.two_v02;
    return c.p0 * (1.0 + 3.0 * v2 / c.u_tip2)
        + c.pi_w * sqrt(1.0 / (sqrt(1.0 + x * x) + x))
        + c.drag * v2 * v;
}

fn slot_energy(v: f32, load: u32, neighbours: u32, c: Params) -> f32 {
    let slot = c.dt_fly + c.dt_tx;
    return propulsion_power(v, c) * c.dt_fly
        + (c.p_hover + f32(load) * c.p_t) * c.dt_tx
        + f32(neighbours) * c.p_t * slot
        + c.p_c * slot;
}

fn fairness_from_sums(sum: u32, sum_sq: u32, k: u32) -> f32 {
    if (sum == 0u) {
        return 0.0;
    }
    let s = f32(sum);
    return s * s / (f32(k) * f32(sum_sq));
}
