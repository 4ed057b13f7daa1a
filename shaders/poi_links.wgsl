// poi_links.wgsl — stage 2, one thread per PPT consecutive PoIs of an env. Twin: env::poi_links.
// The coverage set U_k, interference, SINR, rate, delay, active bits and n_tk. Only alive UAVs
// within r_cov take part. Interference is the sum of the others in index order (not total - own,
// which cancels when one link dominates), exactly as the CPU twin sums.

// N of the batch: size of the per-thread scratch arrays. 0 here, which no array accepts, and
// gpu::kernel::specialise refuses to build a module that leaves it unset.
const MAXN: u32 = 0u; // @specialise

@compute @workgroup_size(64)
fn poi_links(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let chunks = (P.k + PPT - 1u) / PPT;
    let tid = linear_id(gid, nwg);
    if (tid >= P.envs * chunks) {
        return;
    }
    let c = P;
    // The wrapper specialises MAXN to the batch's N, so these loops have constant trip counts
    // (unrolled, scratch arrays in registers). A module specialised for another N flags the
    // error for GpuEnv to report instead of computing garbage.
    if (MAXN != P.n) {
        ctrl[CTRL_ERROR] = ERR_MAXN;
        return;
    }
    let n = MAXN;
    let words = (MAXN + 31u) / 32u;
    let e = tid / chunks;
    let k0 = (tid - e * chunks) * PPT;
    // A UAV that is not alive sits at FAR: out of range (the CPU's `alive && dh2 <= r_cov2`).
    var pos: array<vec2<f32>, MAXN>;
    for (var i = 0u; i < n; i++) {
        pos[i] = uav_live[e * n + i];
    }
    for (var r = 0u; r < PPT; r++) {
    let kk = k0 + r;
    if (kk >= P.k) {
        continue;
    }
    let idx = e * P.k + kk;
    let qx = poi_f[pf(PF_X, idx)];
    let qy = poi_f[pf(PF_Y, idx)];
    var lk: array<Link, MAXN>;
    var rx: array<f32, MAXN>;
    var inr: array<bool, MAXN>;
    for (var i = 0u; i < n; i++) {
        let q = pos[i];
        let dx = q.x - qx;
        let dy = q.y - qy;
        let dh2 = dx * dx + dy * dy;
        inr[i] = dh2 <= c.r_cov2;
        if (inr[i]) {
            lk[i] = link(dh2, c);
            rx[i] = mean_rx_power(lk[i], c.p_t);
        }
    }
    // Every loop below runs i, j over 0..MAXN with a constant trip count and no early exit, so it
    // unrolls and lk, rx, inr stay in registers (a loop the compiler cannot unroll indexes them
    // dynamically, which puts them in per-lane scratch memory: 2x slower on lavapipe).
    var count = 0u;
    var bits = 0u;
    for (var i = 0u; i < n; i++) {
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
        bits |= a << (i % 32u);
        count += a;
        if (i % 32u == 31u || i + 1u == n) {
            act_bits[idx * words + i / 32u] = bits;
            bits = 0u;
        }
    }
    poi_u[pf(PU_NTK, idx)] = count;
    }
}
