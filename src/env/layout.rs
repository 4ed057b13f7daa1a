//! PoI placement and start positions, drawn from an episode seed only (so an episode is the same
//! whether it runs alone or inside a batch).

use crate::config::Layout;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Stream ids mixed into an episode seed, so layout, start and policy draws never share a stream.
pub const STREAM_LAYOUT: u64 = 0x4c41_594f_5554;
pub const STREAM_START: u64 = 0x0053_5441_5254;
pub const STREAM_POLICY: u64 = 0x504f_4c49_4359;

/// The RNG of one stream of one episode (SplitMix64 of seed and stream feeds `StdRng`).
pub fn episode_rng(seed: u64, stream: u64) -> StdRng {
    let mut z = seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    StdRng::seed_from_u64(z ^ (z >> 31))
}

/// Writes the K PoI positions of one episode into `xs`, `ys`.
#[allow(clippy::too_many_arguments)]
pub fn place_pois(
    layout: Layout,
    side: f32,
    clusters: u32,
    sigma: f32,
    seed: u64,
    xs: &mut [f32],
    ys: &mut [f32],
) {
    let k = xs.len();
    match layout {
        Layout::Grid => {
            // Validated to be a perfect square.
            let g = (k as f64).sqrt().round() as usize;
            let cell = side / g as f32;
            for idx in 0..k {
                let (r, c) = (idx / g, idx % g);
                xs[idx] = (c as f32 + 0.5) * cell;
                ys[idx] = (r as f32 + 0.5) * cell;
            }
        }
        Layout::Uniform => {
            let mut rng = episode_rng(seed, STREAM_LAYOUT);
            for idx in 0..k {
                xs[idx] = rng.random::<f32>() * side;
                ys[idx] = rng.random::<f32>() * side;
            }
        }
        Layout::Clustered => {
            let mut rng = episode_rng(seed, STREAM_LAYOUT);
            let nc = clusters.max(1) as usize;
            // Centres keep one sigma from the border so clusters are not cut in half.
            let margin = sigma.min(side * 0.25);
            let mut cx = [0f32; 64];
            let mut cy = [0f32; 64];
            let ncu = nc.min(64);
            for c in 0..ncu {
                cx[c] = margin + rng.random::<f32>() * (side - 2.0 * margin);
                cy[c] = margin + rng.random::<f32>() * (side - 2.0 * margin);
            }
            for idx in 0..k {
                let c = idx % ncu;
                let (gx, gy) = gaussian_pair(&mut rng);
                xs[idx] = (cx[c] + sigma * gx).clamp(0.0, side);
                ys[idx] = (cy[c] + sigma * gy).clamp(0.0, side);
            }
        }
    }
}

/// Two independent standard normal draws (Box-Muller).
fn gaussian_pair(rng: &mut StdRng) -> (f32, f32) {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2: f64 = rng.random::<f64>();
    let r = (-2.0 * u1.ln()).sqrt();
    let a = std::f64::consts::TAU * u2;
    ((r * a.cos()) as f32, (r * a.sin()) as f32)
}

/// Start positions of the N UAVs: uniform in `[0, spread]^2` at the access-point corner.
pub fn place_uavs(spread: f32, side: f32, seed: u64, xs: &mut [f32], ys: &mut [f32]) {
    let mut rng = episode_rng(seed, STREAM_START);
    let s = spread.min(side);
    for i in 0..xs.len() {
        xs[i] = rng.random::<f32>() * s;
        ys[i] = rng.random::<f32>() * s;
    }
}
