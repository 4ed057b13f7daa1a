// uav_energy.wgsl — stage 3, one thread per UAV (e, i). Twin: env::uav_energy.
// Load |K_i|, reward share, neighbours m_i, lost, slot energy, depleted. Other UAVs' liveness
// comes from the `alive` snapshot of move_uavs, so this thread may update its own energy while
// the others still count it as alive (the CPU twin runs the energy loop after the count loop).

@compute @workgroup_size(64)
fn uav_energy(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = linear_id(gid, nwg);
    if (idx >= P.envs * P.n) {
        return;
    }
    let n = P.n;
    let e = idx / n;
    let i = idx - e * n;
    let alive = uav_u[uf(UU_ALIVE, idx)] != 0u;
    var load = 0u;
    var share = 0.0;
    let word = i / 32u;
    let bit = i % 32u;
    for (var k = 0u; k < P.k; k++) {
        let pk = e * P.k + k;
        if (((act_bits[pk * P.words + word] >> bit) & 1u) != 0u) {
            load += 1u;
            share += 1.0 / f32(poi_u[pf(PU_NTK, pk)]);
        }
    }
    var m = 0u;
    if (alive) {
        let xi = uav_f[uf(UF_X, idx)];
        let yi = uav_f[uf(UF_Y, idx)];
        for (var j = 0u; j < n; j++) {
            let u = e * n + j;
            if (j != i && uav_u[uf(UU_ALIVE, u)] != 0u) {
                let dx = uav_f[uf(UF_X, u)] - xi;
                let dy = uav_f[uf(UF_Y, u)] - yi;
                if (dx * dx + dy * dy <= P.r_comm2) {
                    m += 1u;
                }
            }
        }
    }
    uav_u[uf(UU_LOAD, idx)] = load;
    uav_f[uf(UF_SHARE, idx)] = share;
    uav_u[uf(UU_NBRS, idx)] = m;
    uav_u[uf(UU_LOST, idx)] = select(0u, 1u, alive && n > 1u && m == 0u);
    uav_u[uf(UU_DEPLETED, idx)] = 0u;
    let en = uav_f[uf(UF_ENERGY, idx)];
    if (en > 0.0) {
        let bill = slot_energy(uav_f[uf(UF_V, idx)], load, m, P);
        if (bill >= en) {
            uav_f[uf(UF_USED, idx)] += en;
            uav_f[uf(UF_ENERGY, idx)] = 0.0;
            uav_u[uf(UU_DEPLETED, idx)] = 1u;
        } else {
            uav_f[uf(UF_USED, idx)] += bill;
            uav_f[uf(UF_ENERGY, idx)] = en - bill;
        }
    }
}
