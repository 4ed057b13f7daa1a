// observe_env.wgsl — observations of the current state (docs/MODEL.md layout). Twin:
// env::observe_env, whose loop over UAVs is `observe_uav` (one thread per (e, i): self and
// neighbour features) and whose loop over PoIs is `observe_poi` (one thread per (e, k): PoI
// features and that PoI's mask column, so writes are coalesced). Prepended by env_common.wgsl.

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> ctrl: array<u32>;
@group(0) @binding(2) var<storage, read> uav_f: array<f32>;
@group(0) @binding(3) var<storage, read> uav_u: array<u32>;
@group(0) @binding(4) var<storage, read> poi_f: array<f32>;
@group(0) @binding(5) var<storage, read> poi_u: array<u32>;
// [E*N, 5]
@group(0) @binding(6) var<storage, read_write> self_feat: array<f32>;
// [E*N, M, 5], M = max(N - 1, 1)
@group(0) @binding(7) var<storage, read_write> nbr_feat: array<f32>;
// [E*N, M]
@group(0) @binding(8) var<storage, read_write> nbr_mask: array<f32>;
// [E, K, 4]
@group(0) @binding(9) var<storage, read_write> poi_feat: array<f32>;
// [E*N, K]
@group(0) @binding(10) var<storage, read_write> poi_mask: array<f32>;

fn uf(plane: u32, i: u32) -> u32 { return plane * P.envs * P.n + i; }
fn pf(plane: u32, i: u32) -> u32 { return plane * P.envs * P.k + i; }

fn write_feat(u: u32, tf: f32, inv_l: f32, o: u32, is_self: bool) {
    let v0 = uav_f[uf(UF_ENERGY, u)] / P.e_max;
    let v1 = uav_f[uf(UF_X, u)] * inv_l;
    let v2 = uav_f[uf(UF_Y, u)] * inv_l;
    let v3 = f32(uav_u[uf(UU_CHI, u)]);
    if (is_self) {
        self_feat[o] = v0;
        self_feat[o + 1u] = v1;
        self_feat[o + 2u] = v2;
        self_feat[o + 3u] = v3;
        self_feat[o + 4u] = tf;
    } else {
        nbr_feat[o] = v0;
        nbr_feat[o + 1u] = v1;
        nbr_feat[o + 2u] = v2;
        nbr_feat[o + 3u] = v3;
        nbr_feat[o + 4u] = tf;
    }
}

@compute @workgroup_size(64)
fn observe_uav(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = linear_id(gid, nwg);
    if (idx >= P.envs * P.n) {
        return;
    }
    let n = P.n;
    let k = P.k;
    let e = idx / n;
    let i = idx - e * n;
    let nb = max(n, 2u) - 1u;
    let inv_l = 1.0 / P.side;
    let tf = f32(ctrl[0]) / f32(P.slots);
    write_feat(idx, tf, inv_l, idx * 5u, true);
    let alive_i = uav_f[uf(UF_ENERGY, idx)] > 0.0;
    let xi = uav_f[uf(UF_X, idx)];
    let yi = uav_f[uf(UF_Y, idx)];
    for (var sl = 0u; sl < nb; sl++) {
        let j = select(sl + 1u, sl, sl < i);
        let o = (idx * nb + sl) * 5u;
        if (j >= n) {
            for (var q = 0u; q < 5u; q++) {
                nbr_feat[o + q] = 0.0;
            }
            nbr_mask[idx * nb + sl] = 0.0;
            continue;
        }
        let u = e * n + j;
        write_feat(u, tf, inv_l, o, false);
        let dx = uav_f[uf(UF_X, u)] - xi;
        let dy = uav_f[uf(UF_Y, u)] - yi;
        let ok = alive_i && uav_f[uf(UF_ENERGY, u)] > 0.0 && dx * dx + dy * dy <= P.r_comm2;
        nbr_mask[idx * nb + sl] = select(0.0, 1.0, ok);
    }
}

@compute @workgroup_size(64)
fn observe_poi(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = linear_id(gid, nwg);
    if (idx >= P.envs * P.k) {
        return;
    }
    let t = ctrl[0];
    let inv_l = 1.0 / P.side;
    let inv_t = select(0.0, 1.0 / f32(t), t > 0u);
    let inv_n = 1.0 / f32(P.n);
    let o = idx * 4u;
    poi_feat[o] = poi_f[pf(PF_X, idx)] * inv_l;
    poi_feat[o + 1u] = poi_f[pf(PF_Y, idx)] * inv_l;
    poi_feat[o + 2u] = f32(poi_u[pf(PU_COV, idx)]) * inv_t;
    poi_feat[o + 3u] = f32(poi_u[pf(PU_NTK, idx)]) * inv_n;
    // The PoI-mask column of this PoI: neighbouring threads write neighbouring words.
    let e = idx / P.k;
    let kk = idx - e * P.k;
    let qx = poi_f[pf(PF_X, idx)];
    let qy = poi_f[pf(PF_Y, idx)];
    for (var i = 0u; i < P.n; i++) {
        let u = e * P.n + i;
        let dx = qx - uav_f[uf(UF_X, u)];
        let dy = qy - uav_f[uf(UF_Y, u)];
        let alive_i = uav_f[uf(UF_ENERGY, u)] > 0.0;
        poi_mask[u * P.k + kk] = select(0.0, 1.0, alive_i && dx * dx + dy * dy <= P.r_comm2);
    }
}
