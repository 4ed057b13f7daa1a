// nn_loss.wgsl — the elementwise losses that join the networks of a Q-learning update on the
// device (src/gpu/nn_fused.rs), one thread per agent: the TD target, the MSE gradient, a
// constant output gradient and TD3+BC's two actor terms. Twins, same expressions and (for the
// one reduction) the same order: train::ddpg::{td_target, mse_grad, fill, td3bc_scale, bc_grad,
// pretanh_grad}.
//
// td_target: y[i] = r[i] + disc[s] * (1 - done[s]) * min(q2[i], q3[i]) with s = i / per_slot
//            (the agents of one replay slot share its discount and done flag; `twin` = 0 reads
//            q2 alone, the DDPG target; 1 the smaller of two target critics, TD3's; 2 SAC's
//            entropy-regularised `min(q2[i], q3[i]) - ent[i]`, ent = alpha log pi(a'|s') drawn
//            and summed on the host)
// mse_grad:  g[i] = 2 (q[i] - y[i]) / agents (dL/dq of mean (q - y)^2)
// fill:      g[i] = value (the DDPG actor's dL/dQ = -1 / B)
// td3bc_scale: g[i] = -lambda / B, lambda = value / max(mean_i |q[i]|, 1e-6) (TD3+BC's dL/dQ,
//            value = alpha; the mean summed by one thread in index order, the CPU twin's loop,
//            so the same q give the same lambda bit for bit; B is a few thousand at most)
// bc_grad:   g[j] += 2 (mu[j] - a[j]) / agents and aux[j] = (mu[j] - a[j])^2 over the
//            agents * per_slot action entries (TD3+BC's BC term mean_b |mu(s_b) - a_b|^2, its
//            gradient added to the actor's dL/dmu; `q` = mu, `r` = the replay's actions a,
//            per_slot = the action width; the host sums aux in index order for the log)
// pretanh_grad: g[j] += 2 beta u / (1 - m^2) / agents and aux[j] = u^2, m = mu[j] clamped to
//            +-(1 - 1e-6), u = atanh(m) as Rust's f32 atanh computes it (the pre-tanh penalty
//            beta mean_b |u_b|^2, beta = value; `q` = mu, per_slot = the action width)
// anchor_grad: the anchor term w mean_b l(mu_b, mu0_b) (`train.anchor_weight` = value; `q` = mu,
//            `r` = mu0, the pre-trained actor's means; the twin is train::pretrain::bc_loss_grad
//            with div = agents / w): speed entries (even j) aux[j] = e^2, g[j] += 2 e / div,
//            e = mu[j] - mu0[j]; heading entries (odd j) the circular loss aux[j] = 2 (1 -
//            cos(pi e)) / pi^2, g[j] += 2 sin(pi e) / pi / div (per_slot = the action width, 2)

struct LossParams {
    agents: u32,
    per_slot: u32,
    twin: u32,
    value: f32,
}

@group(0) @binding(0) var<uniform> P: LossParams;
@group(0) @binding(1) var<storage, read> q: array<f32>;
@group(0) @binding(2) var<storage, read> q3: array<f32>;
@group(0) @binding(3) var<storage, read> r: array<f32>;
@group(0) @binding(4) var<storage, read> disc: array<f32>;
@group(0) @binding(5) var<storage, read> done: array<f32>;
@group(0) @binding(6) var<storage, read_write> out: array<f32>;
@group(0) @binding(7) var<storage, read> ent: array<f32>;
@group(0) @binding(8) var<storage, read_write> aux: array<f32>;

const WG: u32 = 64u;

fn loss_id(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * WG;
}

// `q` = the target critic's q2 here.
@compute @workgroup_size(64)
fn td_target(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = loss_id(gid, nwg);
    if (i >= P.agents) {
        return;
    }
    let s = i / P.per_slot;
    var q2 = q[i];
    if (P.twin != 0u) {
        q2 = min(q2, q3[i]);
    }
    if (P.twin == 2u) {
        q2 = q2 - ent[i];
    }
    out[i] = r[i] + disc[s] * (1.0 - done[s]) * q2;
}

// `r` = the targets y here.
@compute @workgroup_size(64)
fn mse_grad(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = loss_id(gid, nwg);
    if (i >= P.agents) {
        return;
    }
    out[i] = 2.0 * (q[i] - r[i]) / f32(P.agents);
}

@compute @workgroup_size(64)
fn fill(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = loss_id(gid, nwg);
    if (i >= P.agents) {
        return;
    }
    out[i] = P.value;
}

var<workgroup> lambda_wg: f32;

// One workgroup: thread 0 sums |q| in index order (the CPU twin's loop), every thread then
// writes a strided share of the output.
@compute @workgroup_size(64)
fn td3bc_scale(@builtin(local_invocation_index) li: u32) {
    let bn = f32(P.agents);
    if (li == 0u) {
        var s = 0.0;
        for (var i = 0u; i < P.agents; i = i + 1u) {
            s = s + abs(q[i]);
        }
        lambda_wg = P.value / max(s / bn, 1e-6);
    }
    workgroupBarrier();
    let g = -lambda_wg / bn;
    for (var i = li; i < P.agents; i = i + WG) {
        out[i] = g;
    }
}

// `q` = mu, `r` = the replay's actions a, `out` = the actor's output gradient (added to).
@compute @workgroup_size(64)
fn bc_grad(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let j = loss_id(gid, nwg);
    if (j >= P.agents * P.per_slot) {
        return;
    }
    let e = q[j] - r[j];
    aux[j] = e * e;
    out[j] = out[j] + 2.0 * e / f32(P.agents);
}

// The f32 nearest 1 - 1e-6 (the CPU twin's clamp bound `1.0 - 1e-6` in f32), written out exactly.
const PRETANH_MAX: f32 = 0.999998986721038818359375;

// `q` = mu, `out` = the actor's output gradient (added to), `P.value` = beta.
@compute @workgroup_size(64)
fn pretanh_grad(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let j = loss_id(gid, nwg);
    if (j >= P.agents * P.per_slot) {
        return;
    }
    let m = clamp(q[j], -PRETANH_MAX, PRETANH_MAX);
    // Rust's f32 `atanh` (the twin's), written out: `0.5 ln_1p(2m / (1 - m))`. Near m = -1 its
    // `1 + y` cancels (exactly, y in (-1, -0.5)), so it is 0.4 % below the true atanh at the bound
    // -(1 - 1e-6); WGSL's `atanh` is accurate there and would disagree with the CPU path.
    let u = 0.5 * log(1.0 + 2.0 * m / (1.0 - m));
    aux[j] = u * u;
    out[j] = out[j] + 2.0 * P.value * u / (1.0 - m * m) / f32(P.agents);
}

// The f32 nearest pi (Rust's `std::f32::consts::PI`, the twin's).
const PI_F32: f32 = 3.1415927410125732421875;

// `q` = mu, `r` = the anchor actor's means mu0, `out` = the actor's output gradient (added to),
// `P.value` = the anchor weight.
@compute @workgroup_size(64)
fn anchor_grad(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let j = loss_id(gid, nwg);
    if (j >= P.agents * P.per_slot) {
        return;
    }
    let div = f32(P.agents) / P.value;
    let e = q[j] - r[j];
    if (j % 2u == 0u) {
        aux[j] = e * e;
        out[j] = out[j] + 2.0 * e / div;
    } else {
        let d = PI_F32 * e;
        aux[j] = 2.0 * (1.0 - cos(d)) / (PI_F32 * PI_F32);
        out[j] = out[j] + 2.0 * sin(d) / PI_F32 / div;
    }
}
