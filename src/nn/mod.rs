//! The T-MARL networks on the CPU reference path (DESIGN.md section 3): masked multi-head
//! attention encoder, actor, critic and the `mlp` ablation, with hand-written forward and
//! backward passes, Adam, and safetensors checkpoints.
//!
//! Layout of the API:
//! - a [`Net`] is the *shape* of a network (config, parameter table, layer offsets); its
//!   parameters live in a plain `Vec<T>` owned by the caller (so target networks are a
//!   `clone()` and Adam works on flat slices);
//! - [`Workspace`] holds every buffer a pass needs, allocated once per batch size;
//! - all maths is generic over [`Real`] so the tests run the *same* code in f64 against finite
//!   differences, while training runs it in f32.
//!
//! Exact formulas, tensor names and shapes: `docs/MODEL.md`, section "Networks".

pub mod adam;
pub mod attention;
pub mod backend;
pub mod bench;
pub mod checkpoint;
pub mod dump;
pub mod gemm;
pub mod linear;
pub mod model;
pub mod params;
pub mod roofline;

#[cfg(test)]
mod tests;

use std::fmt::Debug;
use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

pub use adam::{clip_grad_norm, Adam, AdamConfig};
pub use backend::NetPasses;
pub use checkpoint::{
    config_hash, load_checkpoint, save_checkpoint, CheckpointError, CheckpointMeta,
};
pub use model::{AttentionMap, Net, NetKind, Workspace, ACT_DIM};
pub use params::{ParamEntry, ParamTable};

use crate::env::{nbr_slots, ObsBatch, POI_FEAT, UAV_FEAT};

/// The scalar type of the networks: `f32` for training, `f64` for the gradient tests.
pub trait Real:
    Copy
    + Send
    + Sync
    + Default
    + PartialOrd
    + Debug
    + 'static
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
{
    const ZERO: Self;
    const ONE: Self;
    fn from_f64(x: f64) -> Self;
    fn to_f64(self) -> f64;
    fn exp(self) -> Self;
    /// `exp` without branches or calls, so that a loop of it vectorises (the attention's
    /// softmax over every entity slot). f32: Cody-Waite reduction and the degree-6 Cephes
    /// polynomial, within 2 ulp of `exp` on `[-80, 88]`; inputs are clamped to it, so that the
    /// result is never subnormal (`exp(-80)` ~ 1.8e-35: arithmetic on subnormals is many times
    /// slower, and masked slots, which the caller zeroes after, all land there). f64 (the
    /// tests' precision): `exp` itself.
    fn exp_fast(self) -> Self;
    fn tanh(self) -> Self;
    fn sqrt(self) -> Self;
    /// `C = beta C + A B` through `matrixmultiply` (`[m, k, n]`, strides `[row, col]` of A and
    /// B, C's row stride with unit column stride). Use [`gemm::gemm`], which checks the views.
    ///
    /// # Safety
    /// Every element of the three strided views must lie inside its allocation, and C's must
    /// not alias each other or A's and B's.
    #[allow(clippy::too_many_arguments)]
    unsafe fn gemm_raw(
        mkn: [usize; 3],
        a: *const Self,
        sa: [isize; 2],
        b: *const Self,
        sb: [isize; 2],
        beta: Self,
        c: *mut Self,
        rsc: isize,
    );
}

/// [`Real::exp_fast`] of f32: `exp(x) = 2^k exp(r)`, `k = round(x / ln 2)`, `r = x - k ln 2`
/// (ln 2 split in two for an exact product), `exp(r)` by Cephes' `expf` polynomial.
#[inline(always)]
pub fn exp_f32(x: f32) -> f32 {
    let x = x.clamp(-80.0, 88.0);
    let k = (x * std::f32::consts::LOG2_E + 0.5).floor();
    let r = x - k * 0.693_359_4 - k * -2.121_944_4e-4;
    let mut p = 1.987_569_1e-4f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 5.0e-1;
    let e = p * r * r + r + 1.0;
    // 2^k from the bits: `k + 127` (an integer in [2, 254]) lands in the low mantissa bits of
    // `2^23 + k + 127`, with no float-to-int conversion (Rust's is saturating, and branches).
    let biased = (k + (127.0 + 8_388_608.0)).to_bits() - 0x4b00_0000;
    e * f32::from_bits(biased << 23)
}

impl Real for f32 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        x as f32
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self as f64
    }
    #[inline(always)]
    fn exp(self) -> Self {
        f32::exp(self)
    }
    #[inline(always)]
    fn exp_fast(self) -> Self {
        exp_f32(self)
    }
    #[inline(always)]
    fn tanh(self) -> Self {
        f32::tanh(self)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    unsafe fn gemm_raw(
        [m, k, n]: [usize; 3],
        a: *const Self,
        sa: [isize; 2],
        b: *const Self,
        sb: [isize; 2],
        beta: Self,
        c: *mut Self,
        rsc: isize,
    ) {
        // SAFETY: forwarded from the caller's contract.
        unsafe {
            matrixmultiply::sgemm(
                m, k, n, 1.0, a, sa[0], sa[1], b, sb[0], sb[1], beta, c, rsc, 1,
            )
        }
    }
}

impl Real for f64 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        x
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn exp(self) -> Self {
        f64::exp(self)
    }
    #[inline(always)]
    fn exp_fast(self) -> Self {
        f64::exp(self)
    }
    #[inline(always)]
    fn tanh(self) -> Self {
        f64::tanh(self)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    unsafe fn gemm_raw(
        [m, k, n]: [usize; 3],
        a: *const Self,
        sa: [isize; 2],
        b: *const Self,
        sb: [isize; 2],
        beta: Self,
        c: *mut Self,
        rsc: isize,
    ) {
        // SAFETY: forwarded from the caller's contract.
        unsafe {
            matrixmultiply::dgemm(
                m, k, n, 1.0, a, sa[0], sa[1], b, sb[0], sb[1], beta, c, rsc, 1,
            )
        }
    }
}

/// Encoder architecture: the T-MARL attention encoder or the flattened-observation ablation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Arch {
    Transformer,
    Mlp,
}

impl Arch {
    pub fn name(self) -> &'static str {
        match self {
            Arch::Transformer => "transformer",
            Arch::Mlp => "mlp",
        }
    }
}

impl std::str::FromStr for Arch {
    type Err = NnError;
    fn from_str(s: &str) -> Result<Self, NnError> {
        match s {
            "transformer" => Ok(Arch::Transformer),
            "mlp" => Ok(Arch::Mlp),
            other => Err(NnError::Arch(other.to_string())),
        }
    }
}

/// The widest `d_model` / `hidden` taken (DESIGN.md uses 32).
pub const MAX_WIDTH: usize = 1024;
/// The most weights one layer may have (1 GiB of f32).
pub const MAX_LAYER_PARAMS: usize = 1 << 28;

/// Sizes of a network. The entity counts are the padded maxima of the observation layout.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NetConfig {
    /// Encoder architecture.
    pub arch: Arch,
    /// UAVs per env N (neighbour slots are `max(N-1, 1)`).
    pub n_uavs: usize,
    /// PoI slots K.
    pub pois: usize,
    /// Attention width (DESIGN.md: 32).
    pub d_model: usize,
    /// Attention heads (DESIGN.md: 2 heads of 16).
    pub heads: usize,
    /// Hidden width of the actor/critic heads and of the `mlp` encoder (DESIGN.md: 32).
    pub hidden: usize,
    /// Actor only: add a state-independent `actor.log_std` parameter vector (SAC, TRPO).
    pub log_std: bool,
    /// Q critic only: each neighbour token carries that UAV's action after its 5 features
    /// (`[M, 5 + 2]`, MADDPG's critic input, `train.critic_nbr_actions`); absent in older
    /// checkpoints, read as false.
    #[serde(default)]
    pub nbr_actions: bool,
}

impl NetConfig {
    /// DESIGN.md section 3 sizes for `n_uavs` UAVs and `pois` PoIs.
    pub fn paper(arch: Arch, n_uavs: usize, pois: usize) -> Self {
        Self {
            arch,
            n_uavs,
            pois,
            d_model: 32,
            heads: 2,
            hidden: 32,
            log_std: false,
            nbr_actions: false,
        }
    }

    /// Features of one neighbour token: 5, plus the neighbour's action with
    /// [`NetConfig::nbr_actions`].
    pub fn nbr_dim(&self) -> usize {
        if self.nbr_actions {
            UAV_FEAT + ACT_DIM
        } else {
            UAV_FEAT
        }
    }

    /// Neighbour slots M.
    pub fn nbr_slots(&self) -> usize {
        nbr_slots(self.n_uavs)
    }

    /// Length of the flattened observation of the `mlp` encoder: `5 + 5M + 4K` (`5 + 7M + 4K`
    /// with neighbour actions).
    pub fn flat_obs_len(&self) -> usize {
        UAV_FEAT + self.nbr_dim() * self.nbr_slots() + POI_FEAT * self.pois
    }

    fn validate(&self) -> Result<(), NnError> {
        if self.n_uavs == 0 || self.pois == 0 || self.hidden == 0 || self.heads == 0 {
            return Err(NnError::Config(
                "n_uavs, pois, hidden and heads must be > 0".into(),
            ));
        }
        if self.d_model == 0 || !self.d_model.is_multiple_of(self.heads) {
            return Err(NnError::Config(format!(
                "d_model {} must be a positive multiple of heads {}",
                self.d_model, self.heads
            )));
        }
        // Bounds before anything is allocated: a checkpoint header claiming d_model = 2^40
        // aborted on allocation instead of being refused.
        for (key, v, max) in [
            ("n_uavs", self.n_uavs, crate::env::MAX_UAVS),
            ("pois", self.pois, 1_000_000),
            ("d_model", self.d_model, MAX_WIDTH),
            ("hidden", self.hidden, MAX_WIDTH),
        ] {
            if v > max {
                return Err(NnError::Config(format!("{key} = {v}: at most {max}")));
            }
        }
        if self.arch == Arch::Mlp && self.flat_obs_len() * self.hidden > MAX_LAYER_PARAMS {
            return Err(NnError::Config(format!(
                "mlp encoder of {} inputs x hidden {}: more than {MAX_LAYER_PARAMS} weights",
                self.flat_obs_len(),
                self.hidden
            )));
        }
        Ok(())
    }
}

/// Errors of the network module.
#[derive(Debug, thiserror::Error)]
pub enum NnError {
    #[error("unknown architecture `{0}` (expected transformer or mlp)")]
    Arch(String),
    #[error("network config: {0}")]
    Config(String),
    #[error("buffer `{name}`: expected {expected} values, got {got}")]
    Shape {
        name: &'static str,
        expected: usize,
        got: usize,
    },
    // Transparent: a "checkpoint: {0}" message with `#[from]` printed the error twice under
    // anyhow's `{:#}` (once as the message, once as its source).
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("{path}: {reason}")]
    Io { path: String, reason: String },
    /// A network pass on the device failed (`--backend gpu`).
    #[error("device network: {0}")]
    Device(String),
}

/// A borrowed observation batch in the layout of `docs/MODEL.md` (agent `b = e * n + i`).
#[derive(Debug, Clone, Copy)]
pub struct ObsRef<'a, T> {
    pub envs: usize,
    pub n: usize,
    pub m: usize,
    pub k: usize,
    /// Features per neighbour token `D`: 5, or 7 with the neighbours' actions appended
    /// ([`NetConfig::nbr_actions`]).
    pub nbr_dim: usize,
    /// `[B, 5]`
    pub self_feat: &'a [T],
    /// `[B, M, D]`
    pub nbr_feat: &'a [T],
    /// `[B, M]`, 1 valid / 0 padding
    pub nbr_mask: &'a [T],
    /// `[E, K, 4]`, shared by the N agents of an env
    pub poi_feat: &'a [T],
    /// `[B, K]`
    pub poi_mask: &'a [T],
}

impl<'a> From<&'a ObsBatch> for ObsRef<'a, f32> {
    fn from(o: &'a ObsBatch) -> Self {
        ObsRef {
            envs: o.envs,
            n: o.n,
            m: nbr_slots(o.n),
            k: o.k,
            nbr_dim: UAV_FEAT,
            self_feat: &o.self_feat,
            nbr_feat: &o.nbr_feat,
            nbr_mask: &o.nbr_mask,
            poi_feat: &o.poi_feat,
            poi_mask: &o.poi_mask,
        }
    }
}

impl<T> ObsRef<'_, T> {
    /// Number of agents B.
    pub fn agents(&self) -> usize {
        self.envs * self.n
    }

    /// Checks every buffer length against the declared sizes.
    pub fn check(&self) -> Result<(), NnError> {
        let b = self.agents();
        let want = [
            ("self_feat", self.self_feat.len(), b * UAV_FEAT),
            ("nbr_feat", self.nbr_feat.len(), b * self.m * self.nbr_dim),
            ("nbr_mask", self.nbr_mask.len(), b * self.m),
            (
                "poi_feat",
                self.poi_feat.len(),
                self.envs * self.k * POI_FEAT,
            ),
            ("poi_mask", self.poi_mask.len(), b * self.k),
        ];
        for (name, got, expected) in want {
            if got != expected {
                return Err(NnError::Shape {
                    name,
                    expected,
                    got,
                });
            }
        }
        Ok(())
    }
}

/// An owned observation batch of any scalar type (tests, dumps, benches).
#[derive(Debug, Clone, PartialEq)]
pub struct Obs<T> {
    pub envs: usize,
    pub n: usize,
    pub m: usize,
    pub k: usize,
    /// Features per neighbour token (5; 7 for a critic with `nbr_actions`).
    pub nbr_dim: usize,
    pub self_feat: Vec<T>,
    pub nbr_feat: Vec<T>,
    pub nbr_mask: Vec<T>,
    pub poi_feat: Vec<T>,
    pub poi_mask: Vec<T>,
}

impl<T: Real> Obs<T> {
    /// A batch of `envs * n` agents with `k` PoI slots, all zero (every entity masked).
    pub fn zeros(envs: usize, n: usize, k: usize) -> Self {
        let m = nbr_slots(n);
        let b = envs * n;
        Self {
            envs,
            n,
            m,
            k,
            nbr_dim: UAV_FEAT,
            self_feat: vec![T::ZERO; b * UAV_FEAT],
            nbr_feat: vec![T::ZERO; b * m * UAV_FEAT],
            nbr_mask: vec![T::ZERO; b * m],
            poi_feat: vec![T::ZERO; envs * k * POI_FEAT],
            poi_mask: vec![T::ZERO; b * k],
        }
    }

    pub fn view(&self) -> ObsRef<'_, T> {
        ObsRef {
            envs: self.envs,
            n: self.n,
            m: self.m,
            k: self.k,
            nbr_dim: self.nbr_dim,
            self_feat: &self.self_feat,
            nbr_feat: &self.nbr_feat,
            nbr_mask: &self.nbr_mask,
            poi_feat: &self.poi_feat,
            poi_mask: &self.poi_mask,
        }
    }

    /// Seeded random features in `[0, 1)` everywhere (padding too, so a network that reads
    /// masked entries is caught) and masks valid with probability `p_valid`.
    pub fn random(envs: usize, n: usize, k: usize, p_valid: f64, rng: &mut impl rand::Rng) -> Self {
        let mut o = Self::zeros(envs, n, k);
        for v in o
            .self_feat
            .iter_mut()
            .chain(o.nbr_feat.iter_mut())
            .chain(o.poi_feat.iter_mut())
        {
            *v = T::from_f64(rng.random::<f64>());
        }
        for v in o.nbr_mask.iter_mut().chain(o.poi_mask.iter_mut()) {
            *v = if rng.random::<f64>() < p_valid {
                T::ONE
            } else {
                T::ZERO
            };
        }
        o
    }

    /// Converts to another scalar type (exactly, for f32 -> f64).
    pub fn cast<U: Real>(&self) -> Obs<U> {
        Obs::<U>::from_view(self.view())
    }

    /// An owned copy of `o` in this scalar type (exactly, for f32 -> f64).
    pub fn from_view<S: Real>(o: ObsRef<'_, S>) -> Self {
        let c = |v: &[S]| v.iter().map(|x| T::from_f64(x.to_f64())).collect();
        Obs {
            envs: o.envs,
            n: o.n,
            m: o.m,
            k: o.k,
            nbr_dim: o.nbr_dim,
            self_feat: c(o.self_feat),
            nbr_feat: c(o.nbr_feat),
            nbr_mask: c(o.nbr_mask),
            poi_feat: c(o.poi_feat),
            poi_mask: c(o.poi_mask),
        }
    }
}
