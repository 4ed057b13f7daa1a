// rollout_actions.wgsl — the exploration step of a rollout on the device, one thread per action
// component: `actions` holds this slot's pre-scaled exploration noise (copied from the
// rollout's noise buffer, drawn on the host from the trainer's SplitMix64 stream), and becomes
// `mean + noise`, clamped to [-1, 1] for DDPG/TD3. Twin: train::agent::rollout_actions (same
// two operations; f32 addition is correctly rounded in WGSL, so the twins agree bit for bit).

struct RollParams {
    count: u32,
    clamp: u32,
    pad0: u32,
    pad1: u32,
}

@group(0) @binding(0) var<uniform> R: RollParams;
@group(0) @binding(1) var<storage, read> mean: array<f32>;
@group(0) @binding(2) var<storage, read_write> actions: array<f32>;

const WG: u32 = 64u;

@compute @workgroup_size(64)
fn rollout_actions(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = gid.x + gid.y * nwg.x * WG;
    if (idx >= R.count) {
        return;
    }
    let a = mean[idx] + actions[idx];
    if (R.clamp != 0u) {
        actions[idx] = clamp(a, -1.0, 1.0);
    } else {
        actions[idx] = a;
    }
}
