// nn_attention.wgsl — masked multi-head attention of the networks (src/nn/attention.rs) for one
// entity type, forward and backward, evaluated in entity-feature space like the CPU path:
// score_hj = (W_kh^T q_h * scale) . e_j, a = softmax over valid j, ebar_h = sum_j a_hj e_j,
// o_h = W_vh ebar_h + b_vh, att = W_o o + b_o, att = 0 when no entity is valid.
// Twins, same loops: nn::attention::{attn_fwd, attn_bwd_agent, attn_bwd_weight}.
//
// Parameter block `wp` (the order of the checkpoint tensors): W_k [D, de], b_k [D], W_v [D, de],
// b_v [D], W_o [D, D], b_o [D]; `dw` has the same layout. Per-agent cache: ebar [H, de], o [D],
// alpha [H, n], valid flag; per-agent tmp: do [D], scale * dqk [H, de].

struct AttnParams {
    b: u32,
    // agents per env (entities stored once per env when `per_env` = 1)
    n_uav: u32,
    n: u32,
    de: u32,
    d: u32,
    heads: u32,
    dh: u32,
    per_env: u32,
    scale: f32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

@group(0) @binding(0) var<uniform> A: AttnParams;
@group(0) @binding(1) var<storage, read> ent: array<f32>;
// Bit-packed `[B, ceil(n / 32)]`: bit j % 32 of word j / 32 is entity j (gpu::buffers::pack_mask).
@group(0) @binding(2) var<storage, read> mask: array<u32>;
@group(0) @binding(3) var<storage, read> q: array<f32>;
@group(0) @binding(4) var<storage, read> wp: array<f32>;
@group(0) @binding(5) var<storage, read> datt: array<f32>;
@group(0) @binding(6) var<storage, read_write> att: array<f32>;
@group(0) @binding(7) var<storage, read_write> cache: array<f32>;
@group(0) @binding(8) var<storage, read_write> dq: array<f32>;
@group(0) @binding(9) var<storage, read_write> tmp: array<f32>;
@group(0) @binding(10) var<storage, read_write> dw: array<f32>;

const WG: u32 = 64u;
const MAX_HEADS: u32 = 8u;
// Token features: 4 (PoIs), 5 (neighbours), 7 (neighbours with their actions, a critic with
// `train.critic_nbr_actions`).
const MAX_DE: u32 = 7u;

fn att_id(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * WG;
}

// Entity j of agent b is valid (its mask bit is set; the CPU's `mask > 0.5`).
fn valid(b: u32, j: u32) -> bool {
    let w = (A.n + 31u) / 32u;
    return ((mask[b * w + j / 32u] >> (j % 32u)) & 1u) != 0u;
}

fn cache_stride() -> u32 {
    return A.heads * A.de + A.d + A.heads * A.n + 1u;
}

fn ent_base(b: u32) -> u32 {
    if (A.per_env == 1u) {
        return (b / A.n_uav) * A.n * A.de;
    }
    return b * A.n * A.de;
}

// Offsets in the parameter block.
fn o_wk() -> u32 { return 0u; }
fn o_wv() -> u32 { return A.d * A.de + A.d; }
fn o_bv() -> u32 { return 2u * A.d * A.de + A.d; }
fn o_wo() -> u32 { return 2u * A.d * A.de + 2u * A.d; }
fn o_bo() -> u32 { return 2u * A.d * A.de + 2u * A.d + A.d * A.d; }

@compute @workgroup_size(64)
fn attn_fwd(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let b = att_id(gid, nwg);
    if (b >= A.b) {
        return;
    }
    let n = A.n;
    let de = A.de;
    let d = A.d;
    let cs = cache_stride();
    let c0 = b * cs;
    let c_o = c0 + A.heads * de;
    let c_al = c_o + d;
    let eb = ent_base(b);
    var seen = false;
    for (var j = 0u; j < n; j++) {
        if (valid(b, j)) {
            seen = true;
        }
    }
    for (var j = 0u; j < cs; j++) {
        cache[c0 + j] = 0.0;
    }
    if (!seen) {
        for (var i = 0u; i < d; i++) {
            att[b * d + i] = 0.0;
        }
        return;
    }
    cache[c0 + cs - 1u] = 1.0;
    var qk: array<f32, MAX_HEADS * MAX_DE>;
    for (var i = 0u; i < MAX_HEADS * MAX_DE; i++) {
        qk[i] = 0.0;
    }
    for (var h = 0u; h < A.heads; h++) {
        for (var r = 0u; r < A.dh; r++) {
            let row = h * A.dh + r;
            let a = q[b * d + row] * A.scale;
            for (var f = 0u; f < de; f++) {
                qk[h * de + f] += a * wp[o_wk() + row * de + f];
            }
        }
    }
    var smax: array<f32, MAX_HEADS>;
    for (var h = 0u; h < MAX_HEADS; h++) {
        smax[h] = -3.0e38;
    }
    for (var j = 0u; j < n; j++) {
        if (valid(b, j)) {
            for (var h = 0u; h < A.heads; h++) {
                var s = 0.0;
                for (var f = 0u; f < de; f++) {
                    s += qk[h * de + f] * ent[eb + j * de + f];
                }
                cache[c_al + h * n + j] = s;
                smax[h] = max(smax[h], s);
            }
        }
    }
    for (var h = 0u; h < A.heads; h++) {
        var sum = 0.0;
        for (var j = 0u; j < n; j++) {
            if (valid(b, j)) {
                let w = exp(cache[c_al + h * n + j] - smax[h]);
                cache[c_al + h * n + j] = w;
                sum += w;
            }
        }
        let inv = 1.0 / sum;
        for (var j = 0u; j < n; j++) {
            if (valid(b, j)) {
                let a = cache[c_al + h * n + j] * inv;
                cache[c_al + h * n + j] = a;
                for (var f = 0u; f < de; f++) {
                    cache[c0 + h * de + f] += a * ent[eb + j * de + f];
                }
            }
        }
    }
    for (var h = 0u; h < A.heads; h++) {
        for (var r = 0u; r < A.dh; r++) {
            let row = h * A.dh + r;
            var s = wp[o_bv() + row];
            for (var f = 0u; f < de; f++) {
                s += cache[c0 + h * de + f] * wp[o_wv() + row * de + f];
            }
            cache[c_o + row] = s;
        }
    }
    for (var o = 0u; o < d; o++) {
        var s = wp[o_bo() + o];
        for (var i = 0u; i < d; i++) {
            s += cache[c_o + i] * wp[o_wo() + o * d + i];
        }
        att[b * d + o] = s;
    }
}

// Per-agent part of the backward: do = W_o^T datt, the softmax backward, scale * dqk and
// dq = d att / d q. Agents with no valid entity get zeros.
@compute @workgroup_size(64)
fn attn_bwd_agent(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let b = att_id(gid, nwg);
    if (b >= A.b) {
        return;
    }
    let n = A.n;
    let de = A.de;
    let d = A.d;
    let cs = cache_stride();
    let c0 = b * cs;
    let c_al = c0 + A.heads * de + d;
    let ts = d + A.heads * de;
    let t0 = b * ts;
    let eb = ent_base(b);
    for (var i = 0u; i < ts; i++) {
        tmp[t0 + i] = 0.0;
    }
    for (var i = 0u; i < d; i++) {
        dq[b * d + i] = 0.0;
    }
    if (cache[c0 + cs - 1u] < 0.5) {
        return;
    }
    for (var o = 0u; o < d; o++) {
        let g = datt[b * d + o];
        for (var i = 0u; i < d; i++) {
            tmp[t0 + i] += g * wp[o_wo() + o * d + i];
        }
    }
    for (var h = 0u; h < A.heads; h++) {
        var deb: array<f32, MAX_DE>;
        var dqk: array<f32, MAX_DE>;
        for (var f = 0u; f < MAX_DE; f++) {
            deb[f] = 0.0;
            dqk[f] = 0.0;
        }
        for (var r = 0u; r < A.dh; r++) {
            let row = h * A.dh + r;
            for (var f = 0u; f < de; f++) {
                deb[f] += tmp[t0 + row] * wp[o_wv() + row * de + f];
            }
        }
        var mu = 0.0;
        for (var f = 0u; f < de; f++) {
            mu += deb[f] * cache[c0 + h * de + f];
        }
        for (var j = 0u; j < n; j++) {
            if (valid(b, j)) {
                var g = 0.0;
                for (var f = 0u; f < de; f++) {
                    g += deb[f] * ent[eb + j * de + f];
                }
                let t = cache[c_al + h * n + j] * (g - mu);
                for (var f = 0u; f < de; f++) {
                    dqk[f] += t * ent[eb + j * de + f];
                }
            }
        }
        for (var f = 0u; f < de; f++) {
            let g = A.scale * dqk[f];
            tmp[t0 + d + h * de + f] = g;
            for (var r = 0u; r < A.dh; r++) {
                let row = h * A.dh + r;
                dq[b * d + row] += g * wp[o_wk() + row * de + f];
            }
        }
    }
}

// Parameter gradients, one thread per element of the parameter block, agents summed in order.
@compute @workgroup_size(64)
fn attn_bwd_weight(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = att_id(gid, nwg);
    let d = A.d;
    let de = A.de;
    let total = o_bo() + d;
    if (idx >= total) {
        return;
    }
    let cs = cache_stride();
    let ts = d + A.heads * de;
    var s = 0.0;
    if (idx < d * de) {
        // W_k[row, f] = sum_b q[b, row] * (scale dqk)[b, h, f]
        let row = idx / de;
        let f = idx % de;
        let h = row / A.dh;
        for (var b = 0u; b < A.b; b++) {
            s += tmp[b * ts + d + h * de + f] * q[b * d + row];
        }
    } else if (idx < o_wv()) {
        // b_k: cancels in the softmax, gradient exactly 0.
        s = 0.0;
    } else if (idx < o_bv()) {
        let k = idx - o_wv();
        let row = k / de;
        let f = k % de;
        let h = row / A.dh;
        for (var b = 0u; b < A.b; b++) {
            s += tmp[b * ts + row] * cache[b * cs + h * de + f];
        }
    } else if (idx < o_wo()) {
        let row = idx - o_bv();
        for (var b = 0u; b < A.b; b++) {
            s += tmp[b * ts + row];
        }
    } else if (idx < o_bo()) {
        let k = idx - o_wo();
        let o = k / d;
        let i = k % d;
        for (var b = 0u; b < A.b; b++) {
            s += datt[b * d + o] * cache[b * cs + A.heads * de + i];
        }
    } else {
        let o = idx - o_bo();
        for (var b = 0u; b < A.b; b++) {
            // Agents that saw nothing have a constant 0 output: no b_o gradient.
            s += datt[b * d + o] * cache[b * cs + cs - 1u];
        }
    }
    dw[idx] = s;
}
