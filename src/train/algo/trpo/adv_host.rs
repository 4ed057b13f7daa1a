//! CPU twins of `shaders/trpo_adv.wgsl` (TRPO's advantages and surrogate gradient w.r.t. the
//! means on the device, recorded by `train::algo::trpo::device::FusedTrpo::rollout_adv`), same names, same
//! buffer layout (`gpu::trpo_adv::AdvParams`), same loops and summation order, written to be
//! read beside the shader. The CPU training path does not use them (it keeps
//! `onpolicy::normalized`'s f64 sums and its sequential log-std sum in `train::algo::trpo::update`);
//! `tests/trpo_adv_matches_cpu.rs` checks each kernel against its twin.

use crate::gpu::trpo_adv::{AdvParams, DLS, MEAN, SCALARS, SD};
use crate::train::algo::common::onpolicy::gae;
use crate::train::algo::trpo::cg_host::fixed_order_sum;

/// The shader's buffers on the host: the value function on the rollout `v` `[A]` and on the
/// last observations `v_last` `[envs * n]`, the means `mu` `[A, 2]`, `inp` and `out` as
/// [`AdvParams`] lays them out, the output gradient `dmu` `[A, 2]`.
#[derive(Debug, Clone, PartialEq)]
pub struct AdvHost {
    pub v: Vec<f32>,
    pub v_last: Vec<f32>,
    pub mu: Vec<f32>,
    pub inp: Vec<f32>,
    pub out: Vec<f32>,
    pub dmu: Vec<f32>,
}

fn agents(p: &AdvParams) -> usize {
    p.agents as usize
}

fn sc_at(p: &AdvParams, s: usize) -> usize {
    2 * agents(p) + s
}

fn adv_at(p: &AdvParams, a: usize) -> usize {
    2 * agents(p) + SCALARS + a
}

fn act(p: &AdvParams, b: &AdvHost, q: usize) -> f32 {
    b.inp[agents(p) + (p.slots * p.envs) as usize + q]
}

fn sig(p: &AdvParams, j: usize) -> f32 {
    [p.sig0, p.sig1][j]
}

/// `onpolicy::gae` (one loop per (env, agent) column, as the shader's threads) and the
/// returns `adv + v`.
pub fn adv_gae(p: &AdvParams, b: &mut AdvHost) {
    let a = agents(p);
    let recs = (p.slots * p.envs) as usize;
    let (rew, done) = (&b.inp[..a], &b.inp[a..a + recs]);
    let (envs, n) = (p.envs as usize, p.n as usize);
    let adv = gae(&b.v, &b.v_last, rew, done, envs, n, p.gamma, p.lambda);
    for (i, g) in adv.into_iter().enumerate() {
        b.out[adv_at(p, i)] = g;
        b.out[a + i] = g + b.v[i];
    }
}

pub fn adv_stats(p: &AdvParams, b: &mut AdvHost) {
    let (a, bn) = (agents(p), p.agents as f32);
    let m = fixed_order_sum(a, |i| b.out[adv_at(p, i)]) / bn;
    let vr = fixed_order_sum(a, |i| {
        let d = b.out[adv_at(p, i)] - m;
        d * d
    }) / bn;
    b.out[sc_at(p, MEAN)] = m;
    b.out[sc_at(p, SD)] = vr.sqrt().max(1e-8);
}

pub fn adv_norm(p: &AdvParams, b: &mut AdvHost) {
    let (m, sd) = (b.out[sc_at(p, MEAN)], b.out[sc_at(p, SD)]);
    for i in 0..agents(p) {
        b.out[i] = (b.out[adv_at(p, i)] - m) / sd;
    }
}

pub fn sur_mu(p: &AdvParams, b: &mut AdvHost) {
    let bn = p.agents as f32;
    for q in 0..2 * agents(p) {
        let j = q % 2;
        let z = (act(p, b, q) - b.mu[q]) / sig(p, j);
        b.dmu[q] = b.out[q / 2] * z / sig(p, j) / bn;
    }
}

pub fn sur_ls(p: &AdvParams, b: &mut AdvHost) {
    let bn = p.agents as f32;
    for j in 0..2 {
        let dls = fixed_order_sum(agents(p), |a| {
            let q = 2 * a + j;
            let z = (act(p, b, q) - b.mu[q]) / sig(p, j);
            b.out[a] * (z * z - 1.0) / bn
        });
        b.out[sc_at(p, DLS + j)] = dls;
    }
}

/// The twin of entry point `entry` (`None` for an unknown name).
pub fn run(entry: &str, p: &AdvParams, b: &mut AdvHost) -> Option<()> {
    let f: fn(&AdvParams, &mut AdvHost) = match entry {
        "adv_gae" => adv_gae,
        "adv_stats" => adv_stats,
        "adv_norm" => adv_norm,
        "sur_mu" => sur_mu,
        "sur_ls" => sur_ls,
        _ => return None,
    };
    f(p, b);
    Some(())
}
