// ppo_loss.wgsl — the per-agent losses of a PPO minibatch step on the device
// (src/gpu/nn_ppo.rs), one thread per agent, between the networks' forward and backward passes.
// Twins, same expressions in the same order: train::ppo::{surrogate_grads, value_grads}.
//
// surrogate:  the clipped surrogate -min(r A, clip(r, 1 - c, 1 + c) A) of agent i, r = exp(log
//             pi(a | mu, exp(ls)) - logp_old) (train::ppo::clipped_surrogate): its gradient
//             w.r.t. the actor's mean mu [B, 2] divided by B into `grad` (the actor's d_out),
//             and into `stats` [B, 5] (loss, approx_kl, clipped (0 / 1), d_ls0 / B, d_ls1 / B):
//             the host sums the stats and the log-std gradient over the agents in index order.
// value_grad: the value loss 0.5 e^2 with e = v - target (with value_clip > 0 the clipped
//             variant around `centre`, the larger of the two losses): dL/dv / B into `grad`,
//             e^2 into `stats` [B].

struct PpoParams {
    agents: u32,
    pad: u32,
    clip: f32,
    value_clip: f32,
    ls0: f32,
    ls1: f32,
    pad1: f32,
    pad2: f32,
}

@group(0) @binding(0) var<uniform> P: PpoParams;
// surrogate: mu [B, 2]; value_grad: v [B].
@group(0) @binding(1) var<storage, read> x: array<f32>;
// surrogate: the rollout's actions [B, 2]; value_grad: unused.
@group(0) @binding(2) var<storage, read> act: array<f32>;
// surrogate: logp_old [B]; value_grad: the targets [B].
@group(0) @binding(3) var<storage, read> y: array<f32>;
// surrogate: the normalised advantages [B]; value_grad: the clip centres [B].
@group(0) @binding(4) var<storage, read> z: array<f32>;
@group(0) @binding(5) var<storage, read_write> grad: array<f32>;
@group(0) @binding(6) var<storage, read_write> stats: array<f32>;

const WG: u32 = 64u;
const LN_2PI: f32 = 1.8378771;

fn ppo_id(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * WG;
}

@compute @workgroup_size(64)
fn surrogate(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = ppo_id(gid, nwg);
    if (i >= P.agents) {
        return;
    }
    let b = f32(P.agents);
    let ls = vec2<f32>(P.ls0, P.ls1);
    var lp = 0.0;
    for (var j = 0u; j < 2u; j++) {
        let zj = (act[2u * i + j] - x[2u * i + j]) / exp(ls[j]);
        lp += -0.5 * zj * zj - ls[j] - 0.5 * LN_2PI;
    }
    let lr = lp - y[i];
    let ratio = exp(lr);
    let adv = z[i];
    let s1 = ratio * adv;
    let s2 = clamp(ratio, 1.0 - P.clip, 1.0 + P.clip) * adv;
    let inside = abs(ratio - 1.0) <= P.clip;
    var d_mu = vec2<f32>(0.0, 0.0);
    var d_ls = vec2<f32>(0.0, 0.0);
    if (s1 <= s2 || inside) {
        for (var j = 0u; j < 2u; j++) {
            let sig = exp(ls[j]);
            let zj = (act[2u * i + j] - x[2u * i + j]) / sig;
            d_mu[j] = -s1 * zj / sig;
            d_ls[j] = -s1 * (zj * zj - 1.0);
        }
    }
    grad[2u * i] = d_mu[0] / b;
    grad[2u * i + 1u] = d_mu[1] / b;
    stats[5u * i] = -min(s1, s2);
    stats[5u * i + 1u] = (ratio - 1.0) - lr;
    stats[5u * i + 2u] = select(1.0, 0.0, inside);
    stats[5u * i + 3u] = d_ls[0] / b;
    stats[5u * i + 4u] = d_ls[1] / b;
}

@compute @workgroup_size(64)
fn value_grad(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = ppo_id(gid, nwg);
    if (i >= P.agents) {
        return;
    }
    let b = f32(P.agents);
    let o = x[i];
    let t = y[i];
    let e1 = o - t;
    if (P.value_clip > 0.0) {
        let c = z[i];
        let oc = c + clamp(o - c, -P.value_clip, P.value_clip);
        let e2 = oc - t;
        if (e2 * e2 > e1 * e1) {
            stats[i] = e2 * e2;
            let inside = abs(o - c) <= P.value_clip;
            grad[i] = select(0.0, e2 / b, inside);
            return;
        }
    }
    stats[i] = e1 * e1;
    grad[i] = e1 / b;
}
