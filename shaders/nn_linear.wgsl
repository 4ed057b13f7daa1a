// nn_linear.wgsl — one batched linear layer of the networks (src/nn), forward and backward, one
// thread per output element. Weights `[out, in]` as in the checkpoints. Twins, same loops:
// nn::linear::{linear_fwd, act_bwd, linear_bwd_input, linear_bwd_weight}.
// Weight gradients are reduced over the batch by one thread per weight walking the agents in
// order: no atomics, so the result is deterministic.

struct LinParams {
    b: u32,
    inp: u32,
    out: u32,
    act: u32,
}

@group(0) @binding(0) var<uniform> L: LinParams;
// [B, in]
@group(0) @binding(1) var<storage, read> x: array<f32>;
// [out, in]
@group(0) @binding(2) var<storage, read> w: array<f32>;
// [out]
@group(0) @binding(3) var<storage, read> bias: array<f32>;
// [B, out]: activations
@group(0) @binding(4) var<storage, read_write> y: array<f32>;
// [B, out]: dL/dy, turned into dL/dpre in place by act_bwd
@group(0) @binding(5) var<storage, read_write> dy: array<f32>;
// [B, in]
@group(0) @binding(6) var<storage, read_write> dx: array<f32>;
// [out * in + out]: dL/dW then dL/db, summed over the batch
@group(0) @binding(7) var<storage, read_write> dw: array<f32>;

const WG: u32 = 64u;
const ACT_NONE: u32 = 0u;
const ACT_RELU: u32 = 1u;
const ACT_TANH: u32 = 2u;

fn lin_id(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * WG;
}

@compute @workgroup_size(64)
fn linear_fwd(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = lin_id(gid, nwg);
    if (idx >= L.b * L.out) {
        return;
    }
    let b = idx / L.out;
    let o = idx % L.out;
    var s = bias[o];
    for (var i = 0u; i < L.inp; i++) {
        s += w[o * L.inp + i] * x[b * L.inp + i];
    }
    if (L.act == ACT_RELU) {
        s = max(s, 0.0);
    } else if (L.act == ACT_TANH) {
        s = tanh(s);
    }
    y[idx] = s;
}

// dy *= act'(pre), from the activation output y (relu: y > 0; tanh: 1 - y^2).
@compute @workgroup_size(64)
fn act_bwd(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = lin_id(gid, nwg);
    if (idx >= L.b * L.out) {
        return;
    }
    let v = y[idx];
    if (L.act == ACT_RELU) {
        if (v <= 0.0) {
            dy[idx] = 0.0;
        }
    } else if (L.act == ACT_TANH) {
        dy[idx] = dy[idx] * (1.0 - v * v);
    }
}

@compute @workgroup_size(64)
fn linear_bwd_input(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = lin_id(gid, nwg);
    if (idx >= L.b * L.inp) {
        return;
    }
    let b = idx / L.inp;
    let i = idx % L.inp;
    var s = 0.0;
    for (var o = 0u; o < L.out; o++) {
        s += dy[b * L.out + o] * w[o * L.inp + i];
    }
    dx[idx] = s;
}

@compute @workgroup_size(64)
fn linear_bwd_weight(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = lin_id(gid, nwg);
    let nw = L.out * L.inp;
    if (idx >= nw + L.out) {
        return;
    }
    var s = 0.0;
    if (idx < nw) {
        let o = idx / L.inp;
        let i = idx % L.inp;
        for (var b = 0u; b < L.b; b++) {
            s += dy[b * L.out + o] * x[b * L.inp + i];
        }
    } else {
        let o = idx - nw;
        for (var b = 0u; b < L.b; b++) {
            s += dy[b * L.out + o];
        }
    }
    dw[idx] = s;
}
