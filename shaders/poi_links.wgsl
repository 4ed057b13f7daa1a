// poi_links.wgsl — stage 2, one thread per PoI (e, k). Twin: env::poi_links.
// The coverage set U_k, interference, SINR, rate, delay, active bits and n_tk. Only alive UAVs
// within r_cov take part. Interference is the sum of the others in index order (not total - own,
// which cancels when one link dominates), exactly as the CPU twin sums.

@compute @workgroup_size(64)
fn poi_links(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = linear_id(gid, nwg);
    if (idx >= P.envs * P.k) {
        return;
    }
    let c = P;
    // The wrapper specialises MAXN to the batch's N, so these loops have constant trip counts
    // (unrolled, scratch arrays in registers). An unspecialised module must not run.
    if (MAXN != P.n) {
        return;
    }
    let n = MAXN;
    let words = (MAXN + 31u) / 32u;
    let e = idx / P.k;
    let qx = poi_f[pf(PF_X, idx)];
    let qy = poi_f[pf(PF_Y, idx)];
    var lk: array<Link, MAXN>;
    var rx: array<f32, MAXN>;
    var inr: array<bool, MAXN>;
    for (var i = 0u; i < n; i++) {
        let u = e * n + i;
        let dx = uav_f[uf(UF_X, u)] - qx;
        let dy = uav_f[uf(UF_Y, u)] - qy;
        let dh2 = dx * dx + dy * dy;
        inr[i] = uav_u[uf(UU_ALIVE, u)] != 0u && dh2 <= c.r_cov2;
        if (inr[i]) {
            lk[i] = link(dh2, c);
            rx[i] = mean_rx_power(lk[i], c.p_t);
        }
    }
    var count = 0u;
    for (var w = 0u; w < words; w++) {
        var bits = 0u;
        for (var b = 0u; b < 32u; b++) {
            let i = w * 32u + b;
            if (i >= n) {
                break;
            }
            var a = 0u;
            var d = -1.0;
            if (inr[i]) {
                var interf = 0.0;
                for (var j = 0u; j < n; j++) {
                    if (j != i && inr[j]) {
                        interf += rx[j];
                    }
                }
                let r = rate(lk[i], interf, c);
                d = delay(r, c);
                a = select(0u, 1u, d < c.d0);
            }
            if (P.debug_links != 0u) {
                dbg[idx * n + i] = d;
            }
            bits |= a << b;
            count += a;
        }
        act_bits[idx * words + w] = bits;
    }
    poi_u[pf(PU_NTK, idx)] = count;
}
