// poi_links.wgsl — stage 2, one thread per PPT consecutive PoIs of an env. Twin: env::poi_links.
// The coverage set U_k, interference, SINR, rate, delay, active bits and n_tk. Only alive UAVs
// within r_cov take part. Interference is the sum of the others in index order (not total - own,
// which cancels when one link dominates), exactly as the CPU twin sums.

// N of the batch: size of the per-thread scratch arrays. 0 here, which no array accepts, and
// gpu::kernel::specialise refuses to build a module that leaves it unset.
const MAXN: u32 = 0u; // @specialise
// 1: also write every link's delay into `dbg` (`GpuEnv::new_debug`, tests), 0: not. A constant,
// so the other kernels do not even test it: lavapipe runs a store under a false uniform flag as a
// per-lane loop of masked stores (N per PoI; 7 % of this kernel). 2, as unset, writes nothing.
const DEBUG_LINKS: u32 = 2u; // @specialise
// PoIs per thread (consecutive PoIs of one env): the env's UAV positions are loaded once per
// thread, not once per PoI (every component a lane loads or stores costs on lavapipe).
const PPT: u32 = 4u;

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
    let qxy = poi_f[idx];
    let qx = qxy[PF_X];
    let qy = qxy[PF_Y];
    var lk: array<Link, MAXN>;
    var rx: array<f32, MAXN>;
    var dh: array<f32, MAXN>;
    var inr: array<bool, MAXN>;
    // rank[i]: UAV i is the rank[i]-th in range (in index order); m: how many are.
    var rank: array<u32, MAXN>;
    var m = 0u;
    for (var i = 0u; i < n; i++) {
        let q = pos[i];
        let dx = q.x - qx;
        let dy = q.y - qy;
        dh[i] = dx * dx + dy * dy;
        inr[i] = dh[i] <= c.r_cov2;
        rank[i] = m;
        m += select(0u, 1u, inr[i]);
    }
    // The channel maths only for the m links in range: lavapipe runs both sides of a branch for
    // every lane, but leaves a loop once no lane has iterations left, so a loop over the
    // in-range links (the CPU twin's `alive && dh2 <= r_cov2` skip) does the maths max(m) times
    // per lane group instead of N times. Each pass picks its link's dh2 and writes its results
    // back with selects over constant indices, so every array stays in registers.
    for (var s = 0u; s < m; s++) {
        var d = 0.0;
        for (var i = 0u; i < n; i++) {
            d = select(d, dh[i], inr[i] && rank[i] == s);
        }
        let l = link(d, c);
        let p = mean_rx_power(l, c.p_t);
        for (var i = 0u; i < n; i++) {
            let here = inr[i] && rank[i] == s;
            lk[i] = Link(
                select(lk[i].plos, l.plos, here),
                select(lk[i].g_los, l.g_los, here),
                select(lk[i].g_nlos, l.g_nlos, here),
            );
            rx[i] = select(rx[i], p, here);
        }
    }
    // Interference of each link in range: the others in range, summed in index order.
    var interf: array<f32, MAXN>;
    for (var i = 0u; i < n; i++) {
        var sum = 0.0;
        for (var j = 0u; j < n; j++) {
            if (j != i && inr[j]) {
                sum += rx[j];
            }
        }
        interf[i] = sum;
    }
    // Rates and delays, again only for the links in range; -1 out of range.
    var dl: array<f32, MAXN>;
    for (var i = 0u; i < n; i++) {
        dl[i] = -1.0;
    }
    for (var s = 0u; s < m; s++) {
        var l = Link(0.0, 0.0, 0.0);
        var it = 0.0;
        for (var i = 0u; i < n; i++) {
            let here = inr[i] && rank[i] == s;
            l = Link(
                select(l.plos, lk[i].plos, here),
                select(l.g_los, lk[i].g_los, here),
                select(l.g_nlos, lk[i].g_nlos, here),
            );
            it = select(it, interf[i], here);
        }
        let dv = delay(rate(l, it, c), c);
        for (var i = 0u; i < n; i++) {
            dl[i] = select(dl[i], dv, inr[i] && rank[i] == s);
        }
    }
    var count = 0u;
    var bits = 0u;
    for (var i = 0u; i < n; i++) {
        let d = dl[i];
        let a = select(0u, 1u, inr[i] && d < c.d0);
        if (DEBUG_LINKS == 1u) {
            dbg[idx * n + i] = d;
        }
        bits |= a << (i % 32u);
        count += a;
        if (i % 32u == 31u || i + 1u == n) {
            act_bits[idx * words + i / 32u] = bits;
            bits = 0u;
        }
    }
    poi_u[idx][PU_NTK] = count;
    }
}
