// uav_energy.wgsl — stage 3, one thread per env (its N UAVs in turn). Twin: env::uav_energy.
// Load |K_i|, reward share, neighbours m_i, lost, slot energy, depleted. One pass over the env's
// PoIs serves all its UAVs: each active-bit word and n_tk is loaded once, not once per UAV (a
// thread per UAV loaded them N times); every UAV's share still sums its PoIs in index order, as
// the CPU does. Neighbours use the start-of-slot `alive` snapshot of move_uavs, read before any
// energy changes (the CPU twin runs its energy loop after the count loop).

// N of the batch: size of the per-UAV accumulators. 0 here, which no array accepts, and
// gpu::kernel::specialise refuses to build a module that leaves it unset.
const MAXN: u32 = 0u; // @specialise

@compute @workgroup_size(64)
fn uav_energy(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let e = linear_id(gid, nwg);
    if (e >= P.envs) {
        return;
    }
    if (MAXN != P.n) {
        ctrl[CTRL_ERROR] = ERR_MAXN;
        return;
    }
    let n = MAXN;
    let words = (MAXN + 31u) / 32u;
    var load: array<u32, MAXN>;
    var share: array<f32, MAXN>;
    for (var i = 0u; i < n; i++) {
        load[i] = 0u;
        share[i] = 0.0;
    }
    for (var k = 0u; k < P.k; k++) {
        let pk = e * P.k + k;
        // n_tk is the number of active bits (poi_links counts the same bits): counted from the
        // words loaded anyway instead of loading the n_tk plane too (one load per PoI less).
        var w: array<u32, (MAXN + 31u) / 32u>;
        var ntk = 0u;
        for (var q = 0u; q < words; q++) {
            w[q] = act_bits[pk * words + q];
            ntk += countOneBits(w[q]);
        }
        // Used only where a link is active, so n_tk >= 1 there (the max keeps 1/0 out).
        let inv = 1.0 / f32(max(ntk, 1u));
        // Constant trip count, no early exit: unrolled, so load and share stay in registers.
        // Adding +0.0 for an inactive link leaves the share bit for bit as the CPU's skip.
        for (var i = 0u; i < n; i++) {
            let a = (w[i / 32u] >> (i % 32u)) & 1u;
            load[i] += a;
            share[i] += select(0.0, inv, a != 0u);
        }
    }
    var x: array<f32, MAXN>;
    var y: array<f32, MAXN>;
    var alive: array<bool, MAXN>;
    for (var i = 0u; i < n; i++) {
        let u = e * n + i;
        x[i] = uav_f[uf(UF_X, u)];
        y[i] = uav_f[uf(UF_Y, u)];
        alive[i] = uav_u[uf(UU_ALIVE, u)] != 0u;
    }
    for (var i = 0u; i < n; i++) {
        let idx = e * n + i;
        var m = 0u;
        if (alive[i]) {
            for (var j = 0u; j < n; j++) {
                if (j != i && alive[j]) {
                    let dx = x[j] - x[i];
                    let dy = y[j] - y[i];
                    if (dx * dx + dy * dy <= P.r_comm2) {
                        m += 1u;
                    }
                }
            }
        }
        uav_u[uf(UU_LOAD, idx)] = load[i];
        uav_f[uf(UF_SHARE, idx)] = share[i];
        uav_u[uf(UU_NBRS, idx)] = m;
        uav_u[uf(UU_LOST, idx)] = select(0u, 1u, alive[i] && n > 1u && m == 0u);
        var depleted = 0u;
        let en = uav_f[uf(UF_ENERGY, idx)];
        var left = en;
        if (en > 0.0) {
            let bill = slot_energy(uav_f[uf(UF_V, idx)], load[i], m, P);
            if (bill >= en) {
                uav_f[uf(UF_USED, idx)] += en;
                left = 0.0;
                depleted = 1u;
            } else {
                uav_f[uf(UF_USED, idx)] += bill;
                left = en - bill;
            }
            uav_f[uf(UF_ENERGY, idx)] = left;
        }
        uav_u[uf(UU_DEPLETED, idx)] = depleted;
        // Liveness after the bill, for the next observations (move_uavs rewrites it next slot).
        uav_live[idx] = select(vec2<f32>(FAR, FAR), vec2<f32>(x[i], y[i]), left > 0.0);
    }
}
