// trpo_cg.wgsl — TRPO's conjugate gradient on the device (src/gpu/nn_trpo.rs
// `FusedTrpo::surrogate_cg`): the loop of `train::trpo::update` recorded unrolled in one
// submission, the Fisher-vector products' network passes between these kernels. CPU twins, same
// names, same loop and summation order: src/train/trpo_cg.rs. reduce.wgsl (prepended) has
// `tree`, `index` and the workgroup sizes.
//
// `vecs` packs the loop's vectors, `[9 + cands, n]` (n = the actor's parameters): X the
// solution, R the residual, D the direction, FV a product `F v`, THETA the parameters, PTS the
// two trial points `theta +- h v`, GRADS their KL gradients, CANDS on the line search's
// candidates. `sc` holds the scalars: rr = r'r, the "active" flag (1 until `rr < 1e-12` stops
// the loop: the later iterations leave x, r and d alone), h = 1e-2 / |v|, alpha, beta,
// shs = x'Fx and the step's scale. Everything is f32 (WGSL has no f64: the CPU path sums its
// dot products in f64). Every sum is one workgroup's (64 threads, the size every shader here
// uses): thread t adds the terms t, t + 64, ... in order, then a fixed tree halves the 64
// partial sums (no atomics), so the same inputs give the same bits.
//
// cg_init:   rr = r'r, active = 1 (x = 0, r = d = g uploaded).
// cg_norm:   active = 0 if (gated and rr < 1e-12); h = 1e-2 / max(|v|, 1e-12), v = slot P.v.
// cg_points: pts[0] = theta + h v, pts[1] = theta - h v.
// cg_kl_mu:  dL/dmu of the mean KL(old || new) at trial point k, new means `mu` (the actor's
//            output), old `mu_old`: (mu - mu_old) / v2 / B, v2 = exp(ls_k)^2 read from the
//            point (train::trpo::kl_mu_grad's expression).
// cg_kl_ls:  the KL gradient's log-std part at point k, sum over agents of (1 - q) / B,
//            q = (exp(ls_old)^2 + diff^2) / v2 (train::trpo::kl_ls_grad), written into the
//            point's gradient (the backward leaves log_std out).
// cg_fv:     fv = (grads[0] - grads[1]) / 2h + damping v.
// cg_alpha:  alpha = rr / max(d'fv, 1e-12) (if active).
// cg_step:   x += alpha d, r -= alpha fv (if active).
// cg_beta:   beta = r'r / rr, rr = r'r (if active).
// cg_dir:    d = r + beta d (if active).
// cg_shs:    shs = max(x'fv, 1e-12), fv = F x; scale = sqrt(2 max_kl / shs), the step's size.
// cg_cands:  the line search's candidates theta + scale 0.5^c x, c < P.cands, in the slots
//            from CANDS on.

struct CgParams {
    n: u32,
    ls: u32,
    agents: u32,
    k: u32,
    v: u32,
    gated: u32,
    damping: f32,
    max_kl: f32,
    cands: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

@group(0) @binding(0) var<uniform> P: CgParams;
@group(0) @binding(1) var<storage, read_write> vecs: array<f32>;
@group(0) @binding(2) var<storage, read_write> sc: array<f32>;
@group(0) @binding(3) var<storage, read> mu: array<f32>;
@group(0) @binding(4) var<storage, read> mu_old: array<f32>;
@group(0) @binding(5) var<storage, read_write> dmu: array<f32>;

const X: u32 = 0u;
const R: u32 = 1u;
const D: u32 = 2u;
const FV: u32 = 3u;
const THETA: u32 = 4u;
const PTS: u32 = 5u;
const GRADS: u32 = 7u;
const CANDS: u32 = 9u;

const RR: u32 = 0u;
const ACTIVE: u32 = 1u;
const H: u32 = 2u;
const ALPHA: u32 = 3u;
const BETA: u32 = 4u;
const SHS: u32 = 5u;
const SCALE: u32 = 6u;

fn at(slot: u32, i: u32) -> u32 {
    return slot * P.n + i;
}

fn dot(t: u32, a: u32, b: u32) -> f32 {
    var acc = 0.0;
    for (var i = t; i < P.n; i += RW) {
        acc += vecs[at(a, i)] * vecs[at(b, i)];
    }
    return tree(t, acc);
}

fn running() -> bool {
    return P.gated == 0u || sc[ACTIVE] > 0.0;
}

@compute @workgroup_size(64)
fn cg_init(@builtin(local_invocation_index) t: u32) {
    let rr = dot(t, R, R);
    if (t == 0u) {
        sc[RR] = rr;
        sc[ACTIVE] = 1.0;
    }
}

@compute @workgroup_size(64)
fn cg_norm(@builtin(local_invocation_index) t: u32) {
    let vv = dot(t, P.v, P.v);
    if (t == 0u) {
        if (P.gated != 0u && sc[RR] < 1e-12) {
            sc[ACTIVE] = 0.0;
        }
        sc[H] = 1e-2 / max(sqrt(vv), 1e-12);
    }
}

@compute @workgroup_size(64)
fn cg_points(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = index(gid, nwg);
    if (i >= P.n) {
        return;
    }
    let hv = sc[H] * vecs[at(P.v, i)];
    let th = vecs[at(THETA, i)];
    vecs[at(PTS, i)] = th + hv;
    vecs[at(PTS + 1u, i)] = th - hv;
}

@compute @workgroup_size(64)
fn cg_kl_mu(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = index(gid, nwg);
    if (i >= P.agents) {
        return;
    }
    let b = f32(P.agents);
    for (var j = 0u; j < 2u; j++) {
        let s = exp(vecs[at(PTS + P.k, P.ls + j)]);
        let v2 = s * s;
        let q = 2u * i + j;
        dmu[q] = (mu[q] - mu_old[q]) / v2 / b;
    }
}

@compute @workgroup_size(64)
fn cg_kl_ls(@builtin(local_invocation_index) t: u32) {
    let b = f32(P.agents);
    for (var j = 0u; j < 2u; j++) {
        let sn = exp(vecs[at(PTS + P.k, P.ls + j)]);
        let v2 = sn * sn;
        let so = exp(vecs[at(THETA, P.ls + j)]);
        var acc = 0.0;
        for (var a = t; a < P.agents; a += RW) {
            let diff = mu[2u * a + j] - mu_old[2u * a + j];
            let q = (so * so + diff * diff) / v2;
            acc += (1.0 - q) / b;
        }
        let dls = tree(t, acc);
        if (t == 0u) {
            vecs[at(GRADS + P.k, P.ls + j)] = dls;
        }
    }
}

@compute @workgroup_size(64)
fn cg_fv(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = index(gid, nwg);
    if (i >= P.n) {
        return;
    }
    let h = sc[H];
    let dg = vecs[at(GRADS, i)] - vecs[at(GRADS + 1u, i)];
    vecs[at(FV, i)] = dg / (2.0 * h) + P.damping * vecs[at(P.v, i)];
}

@compute @workgroup_size(64)
fn cg_alpha(@builtin(local_invocation_index) t: u32) {
    let dfv = dot(t, D, FV);
    if (t == 0u && running()) {
        sc[ALPHA] = sc[RR] / max(dfv, 1e-12);
    }
}

@compute @workgroup_size(64)
fn cg_step(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = index(gid, nwg);
    if (i >= P.n || !running()) {
        return;
    }
    let a = sc[ALPHA];
    vecs[at(X, i)] += a * vecs[at(D, i)];
    vecs[at(R, i)] -= a * vecs[at(FV, i)];
}

@compute @workgroup_size(64)
fn cg_beta(@builtin(local_invocation_index) t: u32) {
    let rr2 = dot(t, R, R);
    if (t == 0u && running()) {
        sc[BETA] = rr2 / sc[RR];
        sc[RR] = rr2;
    }
}

@compute @workgroup_size(64)
fn cg_dir(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = index(gid, nwg);
    if (i >= P.n || !running()) {
        return;
    }
    vecs[at(D, i)] = vecs[at(R, i)] + sc[BETA] * vecs[at(D, i)];
}

@compute @workgroup_size(64)
fn cg_shs(@builtin(local_invocation_index) t: u32) {
    let xfv = dot(t, X, FV);
    if (t == 0u) {
        let shs = max(xfv, 1e-12);
        sc[SHS] = shs;
        sc[SCALE] = sqrt(2.0 * P.max_kl / shs);
    }
}

@compute @workgroup_size(64)
fn cg_cands(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let q = index(gid, nwg);
    if (q >= P.n * P.cands) {
        return;
    }
    let c = q / P.n;
    let i = q % P.n;
    // scale 0.5^c by halving: exact, as the host's `0.5f32.powi(c)`.
    var f = sc[SCALE];
    for (var j = 0u; j < c; j++) {
        f = f * 0.5;
    }
    vecs[at(CANDS + c, i)] = vecs[at(THETA, i)] + f * vecs[at(X, i)];
}
