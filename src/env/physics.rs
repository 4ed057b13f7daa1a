//! The per-link channel maths (3GPP TR 36.777 UMi-AV) and the rotary-wing energy model, as small
//! pure `f32` functions, one place each. The WGSL twins in `shaders/` mirror these line by line;
//! change both or neither.
//!
//! WGSL has no `log10`, so both paths use `log2(x) * LOG10_2`.

/// `log10(2)`: `log10(x) = log2(x) * LOG10_2` on both backends (WGSL: `0.30102999566398120`).
pub const LOG10_2: f32 = std::f32::consts::LOG10_2;
/// `log2(10)`: `10^y = exp2(y * LOG2_10)`.
pub const LOG2_10: f32 = std::f32::consts::LOG2_10;

/// `log10` as the shaders compute it.
#[inline(always)]
pub fn log10(x: f32) -> f32 {
    x.log2() * LOG10_2
}

/// Constants of the channel that depend only on the config (height, frequency, powers), computed
/// once per batch. Field names match the WGSL `Params` struct.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChannelConsts {
    /// `h^2`.
    pub h2: f32,
    /// `d1 = max(294.05 log10 h - 432.94, 18)`.
    pub d1: f32,
    /// `p1 = 233.98 log10 h - 0.95`.
    pub p1: f32,
    /// `30.9 + 20 log10 fc`.
    pub los_a: f32,
    /// `22.25 - 0.5 log10 h`.
    pub los_b: f32,
    /// `32.4 + 20 log10 fc`.
    pub nlos_a: f32,
    /// `43.2 - 7.6 log10 h`.
    pub nlos_b: f32,
    /// Transmit power `P_T`.
    pub p_t: f32,
    /// Noise power `N_s`.
    pub noise: f32,
    /// `r_cov^2` (horizontal).
    pub r_cov2: f32,
    /// Packet size `l`, bits.
    pub bits: f32,
    /// Bandwidth `B`, Hz.
    pub bandwidth: f32,
    /// Delay threshold `D0`, seconds.
    pub d0: f32,
}

impl ChannelConsts {
    pub fn new(
        h: f32,
        fc_ghz: f32,
        p_t: f32,
        noise: f32,
        r_cov: f32,
        bits: f32,
        bw: f32,
        d0: f32,
    ) -> Self {
        let lh = log10(h);
        let lf = log10(fc_ghz);
        Self {
            h2: h * h,
            d1: (294.05 * lh - 432.94).max(18.0),
            p1: 233.98 * lh - 0.95,
            los_a: 30.9 + 20.0 * lf,
            los_b: 22.25 - 0.5 * lh,
            nlos_a: 32.4 + 20.0 * lf,
            nlos_b: 43.2 - 7.6 * lh,
            p_t,
            noise,
            r_cov2: r_cov * r_cov,
            bits,
            bandwidth: bw,
            d0,
        }
    }
}

/// LoS probability at horizontal distance `d2` (TR 36.777 Table B-1, UMi-AV). Note the bracket:
/// `exp(-d2/p1) * (1 - d1/d2)`.
#[inline(always)]
pub fn plos(d2: f32, d1: f32, p1: f32) -> f32 {
    if d2 <= d1 {
        1.0
    } else {
        d1 / d2 + (-d2 / p1).exp() * (1.0 - d1 / d2)
    }
}

/// Linear gain `10^(-PL/10)` of a path loss in dB.
#[inline(always)]
pub fn gain_from_db(pl_db: f32) -> f32 {
    (-0.1 * LOG2_10 * pl_db).exp2()
}

/// The quantities of one UAV-PoI link that do not depend on other UAVs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Link {
    /// LoS probability.
    pub plos: f32,
    /// LoS gain `10^(-PL_LoS/10)`.
    pub g_los: f32,
    /// NLoS gain `10^(-PL_NLoS/10)`.
    pub g_nlos: f32,
}

/// Path losses and gains of a link at horizontal squared distance `dh2` (the 3D distance is
/// `sqrt(dh2 + h^2)`; `log10 d = 0.5 log10 d^2` saves a square root).
#[inline(always)]
pub fn link(dh2: f32, c: &ChannelConsts) -> Link {
    let d2 = dh2.sqrt();
    let log_d = 0.5 * log10(dh2 + c.h2);
    let pl_los = c.los_a + c.los_b * log_d;
    let pl_nlos = pl_los.max(c.nlos_a + c.nlos_b * log_d);
    Link {
        plos: plos(d2, c.d1, c.p1),
        g_los: gain_from_db(pl_los),
        g_nlos: gain_from_db(pl_nlos),
    }
}

/// Mean received power of a link, `P_T (PLoS g_LoS + (1 - PLoS) g_NLoS)`: what it adds to the
/// interference of the other links to the same PoI.
#[inline(always)]
pub fn mean_rx_power(l: &Link, p_t: f32) -> f32 {
    p_t * (l.plos * l.g_los + (1.0 - l.plos) * l.g_nlos)
}

/// Achievable rate `R = PLoS C_LoS + (1 - PLoS) C_NLoS` in bit/s/Hz under interference `i_w`.
#[inline(always)]
pub fn rate(l: &Link, i_w: f32, c: &ChannelConsts) -> f32 {
    let den = i_w + c.noise;
    let c_los = (1.0 + c.p_t * l.g_los / den).log2();
    let c_nlos = (1.0 + c.p_t * l.g_nlos / den).log2();
    l.plos * c_los + (1.0 - l.plos) * c_nlos
}

/// Transmission delay `D = l / (B R)`; infinite for a zero rate.
#[inline(always)]
pub fn delay(r: f32, c: &ChannelConsts) -> f32 {
    c.bits / (c.bandwidth * r)
}

/// A covered link is active when its delay is under the threshold.
#[inline(always)]
pub fn is_active(d: f32, c: &ChannelConsts) -> bool {
    d < c.d0
}

/// Constants of the rotary-wing energy model (Zeng, Xu, Zhang 2019) and the slot bill.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnergyConsts {
    pub p0: f32,
    pub pi: f32,
    /// `U_tip^2`.
    pub u_tip2: f32,
    /// `2 v0^2`.
    pub two_v02: f32,
    /// `0.5 d0 rho s A`.
    pub drag: f32,
    /// Hover power `P_H = P_F(0)`.
    pub p_hover: f32,
    pub p_t: f32,
    pub p_c: f32,
    pub dt_fly: f32,
    pub dt_tx: f32,
}

impl EnergyConsts {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        p0: f32,
        pi: f32,
        u_tip: f32,
        v0: f32,
        d0: f32,
        rho: f32,
        s: f32,
        a: f32,
        p_t: f32,
        p_c: f32,
        dt_fly: f32,
        dt_tx: f32,
    ) -> Self {
        let mut e = Self {
            p0,
            pi,
            u_tip2: u_tip * u_tip,
            two_v02: 2.0 * v0 * v0,
            drag: 0.5 * d0 * rho * s * a,
            p_hover: 0.0,
            p_t,
            p_c,
            dt_fly,
            dt_tx,
        };
        e.p_hover = propulsion_power(0.0, &e);
        e
    }
}

/// Propulsion power `P_F(v) = P0 (1 + 3v^2/U_tip^2) + P_i sqrt(1/(sqrt(1+x^2) + x)) + 0.5 d0 rho s A v^3`
/// with `x = v^2 / (2 v0^2)`: the cancellation-free form of `sqrt(sqrt(1 + x^2) - x)`.
#[inline(always)]
pub fn propulsion_power(v: f32, e: &EnergyConsts) -> f32 {
    let v2 = v * v;
    let x = v2 / e.two_v02;
    e.p0 * (1.0 + 3.0 * v2 / e.u_tip2)
        + e.pi * (1.0 / ((1.0 + x * x).sqrt() + x)).sqrt()
        + e.drag * v2 * v
}

/// Energy of one slot: `P_F(v) dt_fly + (P_H + |K_i| P_T) dt_tx + m_i P_T (dt_fly + dt_tx) + P_c (dt_fly + dt_tx)`.
#[inline(always)]
pub fn slot_energy(v: f32, load: u32, neighbours: u32, e: &EnergyConsts) -> f32 {
    let slot = e.dt_fly + e.dt_tx;
    propulsion_power(v, e) * e.dt_fly
        + (e.p_hover + load as f32 * e.p_t) * e.dt_tx
        + neighbours as f32 * e.p_t * slot
        + e.p_c * slot
}

/// Jain fairness of coverage counts, `(sum n)^2 / (K sum n^2)` (scale-free, so counts stand in for
/// `c_k(t) = n_k / t`); 0 when nothing was covered. Integer sums are exact on both backends.
#[inline(always)]
pub fn fairness_from_sums(sum: u32, sum_sq: u32, k: u32) -> f32 {
    if sum == 0 {
        0.0
    } else {
        let s = sum as f32;
        s * s / (k as f32 * sum_sq as f32)
    }
}
