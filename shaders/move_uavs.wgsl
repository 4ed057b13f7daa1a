// move_uavs.wgsl — stage 1, one thread per UAV (e, i). Twin: env::move_uavs.
// Decode the action, move for dt_fly, clamp to the area, flag chi. A grounded UAV does not move.
// Also snapshots `alive` (energy > 0 at the start of the slot): the later stages read other
// UAVs' liveness from it while uav_energy updates energies in parallel (the CPU twin gets the
// same by splitting its loop).

@compute @workgroup_size(64)
fn move_uavs(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = linear_id(gid, nwg);
    if (idx >= P.envs * P.n) {
        return;
    }
    let a0 = clamp(actions[2u * idx], -1.0, 1.0);
    let a1 = clamp(actions[2u * idx + 1u], -1.0, 1.0);
    let v = (a0 + 1.0) * 0.5 * P.v_max;
    let w = a1 * PI;
    if (uav_f[uf(UF_ENERGY, idx)] <= 0.0) {
        uav_f[uf(UF_V, idx)] = 0.0;
        uav_f[uf(UF_OMEGA, idx)] = 0.0;
        uav_u[uf(UU_CHI, idx)] = 0u;
        uav_u[uf(UU_ALIVE, idx)] = 0u;
        uav_live[idx] = vec2<f32>(FAR, FAR);
        return;
    }
    uav_u[uf(UU_ALIVE, idx)] = 1u;
    uav_f[uf(UF_V, idx)] = v;
    uav_f[uf(UF_OMEGA, idx)] = w;
    let nx = uav_f[uf(UF_X, idx)] + v * P.dt_fly * cos(w);
    let ny = uav_f[uf(UF_Y, idx)] + v * P.dt_fly * sin(w);
    let cx = clamp(nx, 0.0, P.side);
    let cy = clamp(ny, 0.0, P.side);
    uav_u[uf(UU_CHI, idx)] = select(0u, 1u, cx != nx || cy != ny);
    uav_f[uf(UF_X, idx)] = cx;
    uav_f[uf(UF_Y, idx)] = cy;
    uav_live[idx] = vec2<f32>(cx, cy);
}
