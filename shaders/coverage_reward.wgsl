// coverage_reward.wgsl — stage 4, one thread per env. Twin: env::coverage_reward.
// Coverage counts, fairness f_t from integer sums (exact on both paths), eq. 8 rewards and the
// episode accumulators, in the CPU's order (team sum over i, then into the return). Thread 0
// also advances the slot clock read by observe_env and random_actions.

@compute @workgroup_size(64)
fn coverage_reward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let e = linear_id(gid, nwg);
    if (e >= P.envs) {
        return;
    }
    if (e == 0u) {
        ctrl[CTRL_T] += 1u;
    }
    var sum = 0u;
    var sum_sq = 0u;
    for (var k = 0u; k < P.k; k++) {
        let pk = e * P.k + k;
        let pu = poi_u[pk];
        let c = pu[PU_COV] + select(0u, 1u, pu[PU_NTK] > 0u);
        poi_u[pk][PU_COV] = c;
        sum += c;
        sum_sq += c * c;
    }
    let f = fairness_from_sums(sum, sum_sq, P.k);
    env_f[ef(EF_FAIR, e)] = f;
    let kf = f32(P.k);
    var team = 0.0;
    var oob = 0u;
    var lost = 0u;
    var depl = 0u;
    for (var i = 0u; i < P.n; i++) {
        let u = e * P.n + i;
        let chi = uav_u[uf(UU_CHI, u)];
        let ls = uav_u[uf(UU_LOST, u)];
        let dp = uav_u[uf(UU_DEPLETED, u)];
        let was_alive = uav_f[uf(UF_ENERGY, u)] > 0.0 || dp != 0u;
        var r = 0.0;
        if (was_alive) {
            let pen = f32(chi + ls + dp);
            r = f * uav_f[uf(UF_SHARE, u)] / kf - P.penalty * pen;
        }
        uav_f[uf(UF_REWARD, u)] = r;
        team += r;
        oob += chi;
        lost += ls;
        depl += dp;
    }
    env_u[ef(EU_OOB, e)] += oob;
    env_u[ef(EU_LOST, e)] += lost;
    env_u[ef(EU_DEPLETED, e)] += depl;
    env_f[ef(EF_RET, e)] += team;
}
