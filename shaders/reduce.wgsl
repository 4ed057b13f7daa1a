// reduce.wgsl — what the TRPO shaders (trpo_cg.wgsl, trpo_adv.wgsl) share, prepended to each:
// their fixed-order sums, one workgroup of RW = 64 threads (the size every shader here uses),
// thread t adding the terms t, t + 64, ... in order, then `tree` halving the 64 partial sums
// (no atomics: the same inputs give the same bits; CPU twin train::trpo_cg::fixed_order_sum),
// and `index`, a thread's linear index in a dispatch folded into a 2D grid (gpu::kernel).

const WG: u32 = 64u;
const RW: u32 = 64u;

var<workgroup> part: array<f32, 64>;

// The workgroup's sum of every thread's `acc`: part[t] += part[t + s] for s = 32, 16, .., 1.
fn tree(t: u32, acc: f32) -> f32 {
    part[t] = acc;
    workgroupBarrier();
    for (var s = RW / 2u; s > 0u; s = s / 2u) {
        if (t < s) {
            part[t] = part[t] + part[t + s];
        }
        workgroupBarrier();
    }
    let total = part[0];
    // A second sum in the same dispatch must not overwrite part[0] before every thread read it.
    workgroupBarrier();
    return total;
}

fn index(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * WG;
}
