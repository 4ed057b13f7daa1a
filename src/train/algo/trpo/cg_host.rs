//! CPU twins of `shaders/trpo_cg.wgsl` (TRPO's conjugate gradient on the device, recorded by
//! `train::algo::trpo::device::FusedTrpo::surrogate_cg`), same names, same buffer layout (the slots
//! and scalars of `gpu::trpo_cg`), same loops and summation order, written to be read beside
//! the shader. The CPU training path does not use them (it keeps its f64 loop in
//! `train::algo::trpo::update`); `tests/trpo_cg_matches_cpu.rs` checks each kernel against its twin.

use crate::gpu::trpo_cg::{
    CgParams, ACTIVE, ALPHA, BETA, CANDS, D, FV, GRADS, H, PTS, R, REDUCE_THREADS, RR, SCALE, SHS,
    THETA, X,
};

/// The shader's buffers on the host: `vecs` `[SLOTS + cands, n]`, `sc` `[SCALARS]`, the actor's output
/// means `mu` and the means at `theta` `mu_old` (`[agents, 2]` each), the output gradient `dmu`.
#[derive(Debug, Clone, PartialEq)]
pub struct CgHost {
    pub vecs: Vec<f32>,
    pub sc: Vec<f32>,
    pub mu: Vec<f32>,
    pub mu_old: Vec<f32>,
    pub dmu: Vec<f32>,
}

fn at(p: &CgParams, slot: usize, i: usize) -> usize {
    slot * p.n as usize + i
}

/// The shader's `tree` after each of its 64 threads summed its terms `t, t + 64, ..` in
/// order: `part[t] += part[t + s]` for `s = 32, 16, .., 1`.
pub fn fixed_order_sum(n: usize, term: impl Fn(usize) -> f32) -> f32 {
    let mut part = [0f32; REDUCE_THREADS];
    for (t, acc) in part.iter_mut().enumerate() {
        let mut i = t;
        while i < n {
            *acc += term(i);
            i += REDUCE_THREADS;
        }
    }
    let mut s = REDUCE_THREADS / 2;
    while s > 0 {
        for t in 0..s {
            part[t] += part[t + s];
        }
        s /= 2;
    }
    part[0]
}

fn dot(p: &CgParams, b: &CgHost, x: usize, y: usize) -> f32 {
    fixed_order_sum(p.n as usize, |i| b.vecs[at(p, x, i)] * b.vecs[at(p, y, i)])
}

fn active(p: &CgParams, b: &CgHost) -> bool {
    p.gated == 0 || b.sc[ACTIVE] > 0.0
}

pub fn cg_init(p: &CgParams, b: &mut CgHost) {
    b.sc[RR] = dot(p, b, R, R);
    b.sc[ACTIVE] = 1.0;
}

pub fn cg_norm(p: &CgParams, b: &mut CgHost) {
    let vv = dot(p, b, p.v as usize, p.v as usize);
    if p.gated != 0 && b.sc[RR] < 1e-12 {
        b.sc[ACTIVE] = 0.0;
    }
    b.sc[H] = 1e-2 / vv.sqrt().max(1e-12);
}

pub fn cg_points(p: &CgParams, b: &mut CgHost) {
    for i in 0..p.n as usize {
        let hv = b.sc[H] * b.vecs[at(p, p.v as usize, i)];
        let th = b.vecs[at(p, THETA, i)];
        b.vecs[at(p, PTS, i)] = th + hv;
        b.vecs[at(p, PTS + 1, i)] = th - hv;
    }
}

pub fn cg_kl_mu(p: &CgParams, b: &mut CgHost) {
    let bn = p.agents as f32;
    for i in 0..p.agents as usize {
        for j in 0..2 {
            let s = b.vecs[at(p, PTS + p.k as usize, p.ls as usize + j)].exp();
            let v2 = s * s;
            let q = 2 * i + j;
            b.dmu[q] = (b.mu[q] - b.mu_old[q]) / v2 / bn;
        }
    }
}

pub fn cg_kl_ls(p: &CgParams, b: &mut CgHost) {
    let bn = p.agents as f32;
    for j in 0..2 {
        let sn = b.vecs[at(p, PTS + p.k as usize, p.ls as usize + j)].exp();
        let v2 = sn * sn;
        let so = b.vecs[at(p, THETA, p.ls as usize + j)].exp();
        let dls = fixed_order_sum(p.agents as usize, |a| {
            let diff = b.mu[2 * a + j] - b.mu_old[2 * a + j];
            let q = (so * so + diff * diff) / v2;
            (1.0 - q) / bn
        });
        let g = at(p, GRADS + p.k as usize, p.ls as usize + j);
        b.vecs[g] = dls;
    }
}

pub fn cg_fv(p: &CgParams, b: &mut CgHost) {
    let h = b.sc[H];
    for i in 0..p.n as usize {
        let dg = b.vecs[at(p, GRADS, i)] - b.vecs[at(p, GRADS + 1, i)];
        b.vecs[at(p, FV, i)] = dg / (2.0 * h) + p.damping * b.vecs[at(p, p.v as usize, i)];
    }
}

pub fn cg_alpha(p: &CgParams, b: &mut CgHost) {
    let dfv = dot(p, b, D, FV);
    if active(p, b) {
        b.sc[ALPHA] = b.sc[RR] / dfv.max(1e-12);
    }
}

pub fn cg_step(p: &CgParams, b: &mut CgHost) {
    if !active(p, b) {
        return;
    }
    let a = b.sc[ALPHA];
    for i in 0..p.n as usize {
        b.vecs[at(p, X, i)] += a * b.vecs[at(p, D, i)];
        b.vecs[at(p, R, i)] -= a * b.vecs[at(p, FV, i)];
    }
}

pub fn cg_beta(p: &CgParams, b: &mut CgHost) {
    let rr2 = dot(p, b, R, R);
    if active(p, b) {
        b.sc[BETA] = rr2 / b.sc[RR];
        b.sc[RR] = rr2;
    }
}

pub fn cg_dir(p: &CgParams, b: &mut CgHost) {
    if !active(p, b) {
        return;
    }
    for i in 0..p.n as usize {
        b.vecs[at(p, D, i)] = b.vecs[at(p, R, i)] + b.sc[BETA] * b.vecs[at(p, D, i)];
    }
}

pub fn cg_shs(p: &CgParams, b: &mut CgHost) {
    let shs = dot(p, b, X, FV).max(1e-12);
    b.sc[SHS] = shs;
    b.sc[SCALE] = (2.0 * p.max_kl / shs).sqrt();
}

pub fn cg_cands(p: &CgParams, b: &mut CgHost) {
    let n = p.n as usize;
    for q in 0..n * p.cands as usize {
        let (c, i) = (q / n, q % n);
        let mut f = b.sc[SCALE];
        for _ in 0..c {
            f *= 0.5;
        }
        b.vecs[at(p, CANDS + c, i)] = b.vecs[at(p, THETA, i)] + f * b.vecs[at(p, X, i)];
    }
}

/// The twin of entry point `entry` (one of `gpu::trpo_cg::ENTRIES`).
pub fn run(entry: &str, p: &CgParams, b: &mut CgHost) -> Option<()> {
    let f: fn(&CgParams, &mut CgHost) = match entry {
        "cg_init" => cg_init,
        "cg_norm" => cg_norm,
        "cg_points" => cg_points,
        "cg_kl_mu" => cg_kl_mu,
        "cg_kl_ls" => cg_kl_ls,
        "cg_fv" => cg_fv,
        "cg_alpha" => cg_alpha,
        "cg_step" => cg_step,
        "cg_beta" => cg_beta,
        "cg_dir" => cg_dir,
        "cg_shs" => cg_shs,
        "cg_cands" => cg_cands,
        _ => return None,
    };
    f(p, b);
    Some(())
}
