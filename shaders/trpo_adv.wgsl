// trpo_adv.wgsl — TRPO's advantages and surrogate gradient w.r.t. the means on the device
// (src/gpu/nn_trpo.rs `FusedTrpo::rollout_adv`), between the rollout's forward passes and the
// surrogate's backward, so that the host needs no readback of the rollout. CPU twins, same
// names, same loops and summation order: src/train/trpo_adv.rs. reduce.wgsl (prepended) has
// `tree`, `index` and the workgroup sizes.
//
// `inp` packs the rollout's rewards [A] (A = slots * envs * n agents, record-major: agent
// (s * envs + e) * n + i), done flags [slots * envs] and actions [A, 2]; `out` packs the
// normalised advantages [A], the value targets (returns) [A], 4 scalars (the advantages' mean
// and standard deviation, the surrogate gradient's two log-std entries) and the raw advantages
// [A]: what the host reads back first, so one read from offset 0 of 2A + 4 values takes it. All
// f32 (WGSL has no f64: the CPU path's normalisation sums in f64). Every sum is one
// workgroup's (reduce.wgsl's `tree`), so the same inputs give the same bits.
//
// adv_gae:   one thread per (env, agent) column, backwards over the slots: GAE(lambda),
//            delta = r + gamma nd v' - v, g = delta + gamma lambda nd g (train::onpolicy::gae's
//            expression), the returns g + v.
// adv_stats: mean = sum(adv) / A, var = sum((adv - mean)^2) / A, sd = max(sqrt(var), 1e-8).
// adv_norm:  advn = (adv - mean) / sd.
// sur_mu:    dL/dmu = advn z / sig / A, z = (act - mu) / sig (sig = exp(log_std), Rust's exp,
//            from the host, as the CPU path's expression).
// sur_ls:    the surrogate gradient's log-std part, sum over agents of advn (z^2 - 1) / A.

struct AdvParams {
    envs: u32,
    n: u32,
    slots: u32,
    agents: u32,
    gamma: f32,
    lambda: f32,
    sig0: f32,
    sig1: f32,
}

@group(0) @binding(0) var<uniform> P: AdvParams;
@group(0) @binding(1) var<storage, read> v: array<f32>;
@group(0) @binding(2) var<storage, read> v_last: array<f32>;
@group(0) @binding(3) var<storage, read> mu: array<f32>;
@group(0) @binding(4) var<storage, read> inp: array<f32>;
@group(0) @binding(5) var<storage, read_write> out: array<f32>;
@group(0) @binding(6) var<storage, read_write> dmu: array<f32>;

// The scalars of `out` (after the normalised advantages and the returns).
const MEAN: u32 = 0u;
const SD: u32 = 1u;
const DLS: u32 = 2u;

fn rew(a: u32) -> f32 {
    return inp[a];
}

fn done(r: u32) -> f32 {
    return inp[P.agents + r];
}

fn act(q: u32) -> f32 {
    return inp[P.agents + P.slots * P.envs + q];
}

fn advn_at(a: u32) -> u32 {
    return a;
}

fn ret_at(a: u32) -> u32 {
    return P.agents + a;
}

fn sc_at(s: u32) -> u32 {
    return 2u * P.agents + s;
}

fn adv_at(a: u32) -> u32 {
    return 2u * P.agents + 4u + a;
}

fn sig(j: u32) -> f32 {
    return select(P.sig1, P.sig0, j == 0u);
}

@compute @workgroup_size(64)
fn adv_gae(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let c = index(gid, nwg);
    if (c >= P.envs * P.n) {
        return;
    }
    let e = c / P.n;
    let i = c % P.n;
    var g = 0.0;
    for (var k = 0u; k < P.slots; k++) {
        let s = P.slots - 1u - k;
        let r = s * P.envs + e;
        let a = r * P.n + i;
        let nd = 1.0 - done(r);
        var v_next = v_last[c];
        if (s + 1u < P.slots) {
            v_next = v[((s + 1u) * P.envs + e) * P.n + i];
        }
        let delta = rew(a) + P.gamma * nd * v_next - v[a];
        g = delta + P.gamma * P.lambda * nd * g;
        out[adv_at(a)] = g;
        out[ret_at(a)] = g + v[a];
    }
}

@compute @workgroup_size(64)
fn adv_stats(@builtin(local_invocation_index) t: u32) {
    let b = f32(P.agents);
    var acc = 0.0;
    for (var a = t; a < P.agents; a += RW) {
        acc += out[adv_at(a)];
    }
    let m = tree(t, acc) / b;
    var acc2 = 0.0;
    for (var a = t; a < P.agents; a += RW) {
        let d = out[adv_at(a)] - m;
        acc2 += d * d;
    }
    let vr = tree(t, acc2) / b;
    if (t == 0u) {
        out[sc_at(MEAN)] = m;
        out[sc_at(SD)] = max(sqrt(vr), 1e-8);
    }
}

@compute @workgroup_size(64)
fn adv_norm(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let a = index(gid, nwg);
    if (a >= P.agents) {
        return;
    }
    out[advn_at(a)] = (out[adv_at(a)] - out[sc_at(MEAN)]) / out[sc_at(SD)];
}

@compute @workgroup_size(64)
fn sur_mu(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let a = index(gid, nwg);
    if (a >= P.agents) {
        return;
    }
    let b = f32(P.agents);
    let adv = out[advn_at(a)];
    for (var j = 0u; j < 2u; j++) {
        let q = 2u * a + j;
        let z = (act(q) - mu[q]) / sig(j);
        dmu[q] = adv * z / sig(j) / b;
    }
}

@compute @workgroup_size(64)
fn sur_ls(@builtin(local_invocation_index) t: u32) {
    let b = f32(P.agents);
    for (var j = 0u; j < 2u; j++) {
        var acc = 0.0;
        for (var a = t; a < P.agents; a += RW) {
            let q = 2u * a + j;
            let z = (act(q) - mu[q]) / sig(j);
            acc += out[advn_at(a)] * (z * z - 1.0) / b;
        }
        let dls = tree(t, acc);
        if (t == 0u) {
            out[sc_at(DLS + j)] = dls;
        }
    }
}
