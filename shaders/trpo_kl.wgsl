// trpo_kl.wgsl — the output gradient of TRPO's KL term on the device (src/gpu/nn_trpo.rs), one
// thread per agent, between the actor's forward and backward passes of a Fisher-vector product.
// Twin, same expression: train::trpo::kl_mu_grad.
//
// kl_mu_grad: d[2i + j] = (mu[2i + j] - mu_old[2i + j]) / v2[j] / B, the gradient w.r.t. the
//             new policy's mean of the mean KL(old || new) over the B agents, v2 = exp(2 ls_new)
//             computed on the host (Rust's exp, as the CPU path's, so the same means give the
//             same gradient); the log-std part is summed on the host from the means read back.

struct KlParams {
    agents: u32,
    pad: u32,
    v2_0: f32,
    v2_1: f32,
}

@group(0) @binding(0) var<uniform> P: KlParams;
@group(0) @binding(1) var<storage, read> mu: array<f32>;
@group(0) @binding(2) var<storage, read> mu_old: array<f32>;
@group(0) @binding(3) var<storage, read_write> d: array<f32>;

const WG: u32 = 64u;

@compute @workgroup_size(64)
fn kl_mu_grad(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i >= P.agents) {
        return;
    }
    let b = f32(P.agents);
    let v2 = vec2<f32>(P.v2_0, P.v2_1);
    for (var j = 0u; j < 2u; j++) {
        let k = 2u * i + j;
        d[k] = (mu[k] - mu_old[k]) / v2[j] / b;
    }
}
