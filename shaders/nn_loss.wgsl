// nn_loss.wgsl — the elementwise losses that join the networks of a Q-learning update on the
// device (src/gpu/nn_fused.rs), one thread per agent: the TD target, the MSE gradient and a
// constant output gradient. Twins, same expressions: train::ddpg::{td_target, mse_grad, fill}.
//
// td_target: y[i] = r[i] + disc[s] * (1 - done[s]) * min(q2[i], q3[i]) with s = i / per_slot
//            (the agents of one replay slot share its discount and done flag; `twin` = 0 reads
//            q2 alone, the DDPG target; 1 the smaller of two target critics, TD3's; 2 SAC's
//            entropy-regularised `min(q2[i], q3[i]) - ent[i]`, ent = alpha log pi(a'|s') drawn
//            and summed on the host)
// mse_grad:  g[i] = 2 (q[i] - y[i]) / agents (dL/dq of mean (q - y)^2)
// fill:      g[i] = value (the DDPG actor's dL/dQ = -1 / B)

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
