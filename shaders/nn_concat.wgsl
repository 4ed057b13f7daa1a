// nn_concat.wgsl — the glue between the layers of the networks (src/nn/model.rs), one thread
// per element: z = concat(relu(zs), relu(att_uav), relu(att_poi), a) (the head input), its
// backward split with the ReLU mask, and the sum of the two attention query gradients.
// Twins, same loops: nn::linear::{concat_relu, split_relu_bwd, add2}.

struct CatParams {
    b: u32,
    d: u32,
    act_in: u32,
    pad: u32,
}

@group(0) @binding(0) var<uniform> C: CatParams;
@group(0) @binding(1) var<storage, read_write> p0: array<f32>;
@group(0) @binding(2) var<storage, read_write> p1: array<f32>;
@group(0) @binding(3) var<storage, read_write> p2: array<f32>;
@group(0) @binding(4) var<storage, read_write> p3: array<f32>;
@group(0) @binding(5) var<storage, read_write> z: array<f32>;
@group(0) @binding(6) var<storage, read_write> dz: array<f32>;

const WG: u32 = 64u;

fn cat_id(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * WG;
}

fn part(k: u32, i: u32) -> f32 {
    if (k == 0u) {
        return p0[i];
    } else if (k == 1u) {
        return p1[i];
    }
    return p2[i];
}

@compute @workgroup_size(64)
fn concat_relu(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = cat_id(gid, nwg);
    let w = 3u * C.d + C.act_in;
    if (idx >= C.b * w) {
        return;
    }
    let b = idx / w;
    let c = idx % w;
    if (c < 3u * C.d) {
        z[idx] = max(part(c / C.d, b * C.d + c % C.d), 0.0);
    } else {
        z[idx] = p3[b * C.act_in + c - 3u * C.d];
    }
}

// dL/dz -> (dzs, datt_uav, datt_poi) through the ReLU (z > 0), and dL/da for a Q critic.
@compute @workgroup_size(64)
fn split_relu_bwd(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = cat_id(gid, nwg);
    let w = 3u * C.d + C.act_in;
    if (idx >= C.b * w) {
        return;
    }
    let b = idx / w;
    let c = idx % w;
    var g = dz[idx];
    if (c < 3u * C.d) {
        if (z[idx] <= 0.0) {
            g = 0.0;
        }
        let i = b * C.d + c % C.d;
        let k = c / C.d;
        if (k == 0u) {
            p0[i] = g;
        } else if (k == 1u) {
            p1[i] = g;
        } else {
            p2[i] = g;
        }
    } else {
        p3[b * C.act_in + c - 3u * C.d] = g;
    }
}

// p0 = p1 + p2 over [B, d].
@compute @workgroup_size(64)
fn add2(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = cat_id(gid, nwg);
    if (idx >= C.b * C.d) {
        return;
    }
    p0[idx] = p1[idx] + p2[idx];
}
