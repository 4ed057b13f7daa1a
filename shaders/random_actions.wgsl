// random_actions.wgsl — the `random` policy on the device, one thread per action component, so a
// benchmark or a rollout needs no per-step upload. Twin: gpu::random_actions::random_action
// (integer hash, exact on both paths). Uses the slot clock ctrl[0], so every slot differs.

fn pcg(v: u32) -> u32 {
    let s = v * 747796405u + 2891336453u;
    let w = ((s >> ((s >> 28u) + 4u)) ^ s) * 277803737u;
    return (w >> 22u) ^ w;
}

@compute @workgroup_size(64)
fn random_actions(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = linear_id(gid, nwg);
    if (idx >= P.envs * P.n * 2u) {
        return;
    }
    let h = pcg(idx ^ pcg(P.seed_lo ^ pcg(ctrl[CTRL_T] ^ pcg(P.seed_hi))));
    // 24 random bits: exactly representable, uniform in [-1, 1).
    actions[idx] = f32(h >> 8u) * (2.0 / 16777216.0) - 1.0;
}
