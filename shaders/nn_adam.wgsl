// nn_adam.wgsl — Adam (Kingma & Ba 2015) over a flat parameter vector on the device, with
// gradient clipping by global L2 norm (PyTorch `clip_grad_norm_`) and optional decoupled weight
// decay: the optimiser of the fused updates (src/gpu/nn_fused.rs). Twin, same expressions:
// nn::adam::{clip_grad_norm, Adam::step} (the bias corrections and the step size are computed on
// the host in f64 as the twin does, and passed in A).
//
// grad_norm: one workgroup; thread i sums g[j]^2 over j = i, i + 64, ... in index order, then
//            a fixed tree over the 64 partial sums: a deterministic reduction (the twin sums in
//            f64 in index order, so the two norms differ by f32 rounding).
// adam_step: one thread per parameter: the clip factor from the norm, the moments, the step.

struct AdamParams {
    n: u32,
    clip: u32,
    wd: u32,
    pad: u32,
    max_norm: f32,
    b1: f32,
    b2: f32,
    ob1: f32,
    ob2: f32,
    step: f32,
    inv_bc2: f32,
    eps: f32,
    decay: f32,
    pad1: f32,
    pad2: f32,
    pad3: f32,
}

@group(0) @binding(0) var<uniform> A: AdamParams;
@group(0) @binding(1) var<storage, read_write> g: array<f32>;
@group(0) @binding(2) var<storage, read_write> p: array<f32>;
@group(0) @binding(3) var<storage, read_write> m: array<f32>;
@group(0) @binding(4) var<storage, read_write> v: array<f32>;
@group(0) @binding(5) var<storage, read_write> norm: array<f32>;

const WG: u32 = 64u;
const RED: u32 = 64u;

var<workgroup> part: array<f32, 64>;

@compute @workgroup_size(64)
fn grad_norm(@builtin(local_invocation_index) li: u32) {
    var s = 0.0;
    for (var j = li; j < A.n; j += RED) {
        s += g[j] * g[j];
    }
    part[li] = s;
    workgroupBarrier();
    for (var stride = RED / 2u; stride > 0u; stride /= 2u) {
        if (li < stride) {
            part[li] += part[li + stride];
        }
        workgroupBarrier();
    }
    if (li == 0u) {
        norm[0] = sqrt(part[0]);
    }
}

@compute @workgroup_size(64)
fn adam_step(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i >= A.n) {
        return;
    }
    var gi = g[i];
    if (A.clip != 0u) {
        let coef = A.max_norm / (norm[0] + 1e-6);
        if (coef < 1.0) {
            gi *= coef;
            g[i] = gi;
        }
    }
    let mi = A.b1 * m[i] + A.ob1 * gi;
    let vi = A.b2 * v[i] + A.ob2 * gi * gi;
    m[i] = mi;
    v[i] = vi;
    var pi = p[i];
    if (A.wd != 0u) {
        pi *= A.decay;
    }
    p[i] = pi - A.step * mi / (sqrt(vi * A.inv_bc2) + A.eps);
}
