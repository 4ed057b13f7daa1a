// observe_env.wgsl — observations of the current state (docs/MODEL.md layout). Twin:
// env::observe_env, whose loop over UAVs is `observe_uav` (one thread per env: every UAV's self
// and neighbour features and neighbour-mask bits) and whose loop over PoIs is `observe_poi` (one
// thread per env and word of 32 PoIs: their features and, per UAV, their mask bits). The masks
// are bit-packed as the attention kernels read them (gpu::buffers::pack_mask;
// `GpuEnv::download_obs` unpacks them to the CPU's f32 layout): one store per 32 entities
// instead of one per entity, the cost that dominated this kernel on lavapipe
// (docs/lab/2026-12-17-bit-packed-masks-in-range-link-maths.md).
// Prepended by env_common.wgsl.

@group(0) @binding(0) var<uniform> P: Params;
// read_write for the ERR_MAXN flag only.
@group(0) @binding(1) var<storage, read_write> ctrl: array<u32>;
@group(0) @binding(2) var<storage, read> uav_f: array<f32>;
@group(0) @binding(3) var<storage, read> uav_u: array<u32>;
// [E, K] of vec2, interleaved (env_bindings.wgsl).
@group(0) @binding(4) var<storage, read> poi_f: array<vec2<f32>>;
@group(0) @binding(5) var<storage, read> poi_u: array<vec2<u32>>;
// [E*N, 5]
@group(0) @binding(6) var<storage, read_write> self_feat: array<f32>;
// [E*N, M, 5], M = max(N - 1, 1)
@group(0) @binding(7) var<storage, read_write> nbr_feat: array<f32>;
// [E*N, ceil(M / 32)] bits, M = max(N - 1, 1)
@group(0) @binding(8) var<storage, read_write> nbr_mask: array<u32>;
// [E, K, 4]: one vec4 per PoI (one store instead of four)
@group(0) @binding(9) var<storage, read_write> poi_feat: array<vec4<f32>>;
// [E*N, ceil(K / 32)] bits
@group(0) @binding(10) var<storage, read_write> poi_mask: array<u32>;
// [E, N] (x, y) of the UAVs alive after the last slot, FAR otherwise (env_bindings.wgsl).
@group(0) @binding(11) var<storage, read> uav_live: array<vec2<f32>>;

// This dispatch observes envs env0 .. env0 + envs; bindings 6-10 are windows starting at env0
// (so their indices are tile-local), the state bindings are whole (global indices). t_env = 1:
// each env has its own slot index (a replay batch, `GpuEnv::replay_batch`), else the batch's.
struct ObsTile {
    env0: u32, envs: u32, t_env: u32, pad1: u32,
}
@group(0) @binding(12) var<uniform> T: ObsTile;

// The slot index of (global) env e.
fn slot_t(e: u32) -> u32 {
    if (T.t_env != 0u) {
        return ctrl[CTRL_T_ENV + e];
    }
    return ctrl[CTRL_T];
}

fn uf(plane: u32, i: u32) -> u32 { return plane * P.envs * P.n + i; }

// N of the batch (`gpu::poi_links::constants`): the per-env arrays of `observe_uav` have
// constant size and its loops constant trip counts, so they unroll and stay in registers.
const MAXN: u32 = 0u; // @specialise

@compute @workgroup_size(64)
fn observe_uav(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    // One thread per env: each UAV's features are loaded once and written into its own row and
    // into the other UAVs' neighbour rows (a thread per UAV loaded every neighbour again: N
    // times the loads). el: tile-local env (output windows); e = T.env0 + el: global (state).
    let el = linear_id(gid, nwg);
    if (el >= T.envs) {
        return;
    }
    if (MAXN != P.n) {
        ctrl[CTRL_ERROR] = ERR_MAXN;
        return;
    }
    let n = MAXN;
    let e = T.env0 + el;
    let nb = max(n, 2u) - 1u;
    let words = (nb + 31u) / 32u;
    let inv_l = 1.0 / P.side;
    let tf = f32(slot_t(e)) / f32(P.slots);
    var f: array<vec4<f32>, MAXN>;
    var live: array<vec2<f32>, MAXN>;
    var alive: array<bool, MAXN>;
    for (var j = 0u; j < n; j++) {
        let u = e * n + j;
        let en = uav_f[uf(UF_ENERGY, u)];
        f[j] = vec4<f32>(
            en / P.e_max,
            uav_f[uf(UF_X, u)] * inv_l,
            uav_f[uf(UF_Y, u)] * inv_l,
            f32(uav_u[uf(UU_CHI, u)]),
        );
        alive[j] = en > 0.0;
        // Not alive: FAR, out of range.
        live[j] = uav_live[u];
    }
    for (var i = 0u; i < n; i++) {
        let idx = el * n + i;
        let o = idx * 5u;
        self_feat[o] = f[i].x;
        self_feat[o + 1u] = f[i].y;
        self_feat[o + 2u] = f[i].z;
        self_feat[o + 3u] = f[i].w;
        self_feat[o + 4u] = tf;
        var bits = 0u;
        for (var sl = 0u; sl < nb; sl++) {
            let j = select(sl + 1u, sl, sl < i);
            let ob = (idx * nb + sl) * 5u;
            if (j >= n) {
                for (var q = 0u; q < 5u; q++) {
                    nbr_feat[ob + q] = 0.0;
                }
            } else {
                nbr_feat[ob] = f[j].x;
                nbr_feat[ob + 1u] = f[j].y;
                nbr_feat[ob + 2u] = f[j].z;
                nbr_feat[ob + 3u] = f[j].w;
                nbr_feat[ob + 4u] = tf;
                let dx = live[j].x - live[i].x;
                let dy = live[j].y - live[i].y;
                if (alive[i] && dx * dx + dy * dy <= P.r_comm2) {
                    bits |= 1u << (sl % 32u);
                }
            }
            if (sl % 32u == 31u || sl + 1u == nb) {
                nbr_mask[idx * words + sl / 32u] = bits;
                bits = 0u;
            }
        }
    }
}

// PoIs per `observe_poi` thread: one mask word.
const OPT: u32 = 32u;

@compute @workgroup_size(64)
fn observe_poi(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    // One thread per word of OPT consecutive PoIs of an env of the tile. Indices of the outputs
    // are tile-local, g = T.env0 * K + idx is global (state).
    let words = (P.k + OPT - 1u) / OPT;
    let tid = linear_id(gid, nwg);
    if (tid >= T.envs * words) {
        return;
    }
    let el = tid / words;
    let w = tid - el * words;
    let k0 = w * OPT;
    let t = slot_t(T.env0 + el);
    let inv_l = 1.0 / P.side;
    let inv_t = select(0.0, 1.0 / f32(t), t > 0u);
    let inv_n = 1.0 / f32(P.n);
    // Constant trip counts, no early exit (unrolled: qx, qy stay in registers).
    var qx: array<f32, OPT>;
    var qy: array<f32, OPT>;
    for (var r = 0u; r < OPT; r++) {
        let kk = k0 + r;
        qx[r] = 0.0;
        qy[r] = 0.0;
        if (kk < P.k) {
            let idx = el * P.k + kk;
            let g = T.env0 * P.k + idx;
            let q = poi_f[g];
            let pu = poi_u[g];
            qx[r] = q[PF_X];
            qy[r] = q[PF_Y];
            poi_feat[idx] = vec4<f32>(
                qx[r] * inv_l,
                qy[r] * inv_l,
                f32(pu[PU_COV]) * inv_t,
                f32(pu[PU_NTK]) * inv_n,
            );
        }
    }
    // Each UAV's word of these PoIs' mask bits (none past K). A UAV not alive sits at FAR (out
    // of range).
    for (var i = 0u; i < P.n; i++) {
        let q = uav_live[(T.env0 + el) * P.n + i];
        var bits = 0u;
        for (var r = 0u; r < OPT; r++) {
            let dx = qx[r] - q.x;
            let dy = qy[r] - q.y;
            let seen = k0 + r < P.k && dx * dx + dy * dy <= P.r_comm2;
            bits |= select(0u, 1u << r, seen);
        }
        poi_mask[(el * P.n + i) * words + w] = bits;
    }
}
