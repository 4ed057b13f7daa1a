//! Physics against values worked by hand from the formulas of DESIGN.md section 1 (the working is
//! written next to each assert; numbers were computed in f64 from the formulas, independently of
//! this crate).

use acp_gpu::config::Config;
use acp_gpu::env::physics::{self, ChannelConsts, EnergyConsts};
use acp_gpu::env::{EnvBatch, Params};

fn cfg(sets: &[&str]) -> Config {
    let s: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Config::load(None, &s).expect("test config")
}

fn consts(c: &Config) -> (ChannelConsts, EnergyConsts) {
    let p = Params::new(c);
    (p.chan, p.energy)
}

fn close(a: f32, b: f64, rel: f64) -> bool {
    ((a as f64 - b) / b).abs() <= rel
}

#[test]
fn propulsion_power_matches_table_i() {
    let (_, e) = consts(&Config::default());
    // P_F(0) = P0 + P_i = 79.86 + 88.63 = 168.49 W (hover, P_H).
    let p0 = physics::propulsion_power(0.0, &e);
    assert!((p0 - 168.49).abs() < 0.01, "P_F(0) = {p0}");
    // P_F(10): 79.86 (1 + 300/14400) = 81.5238; x = 100 / (2 * 4.03^2) = 3.07865,
    // 88.63 sqrt(1 / (sqrt(1 + x^2) + x)) = 88.63 * 0.397916 = 35.2673;
    // 0.5 * 0.6 * 1.225 * 0.05 * 0.503 * 1000 = 9.2426; sum = 126.034 W.
    let p10 = physics::propulsion_power(10.0, &e);
    assert!((p10 - 126.03).abs() < 0.01, "P_F(10) = {p10}");
    // Tolerance 0.01 W: f32 rounding is ~1e-5 W here; the Table I figures have two decimals.
}

#[test]
fn los_probability_and_breakpoint() {
    let (c, _) = consts(&Config::default());
    // d1 = 294.05 log10(200) - 432.94 = 294.05 * 2.30103 - 432.94 = 243.678 m;
    // p1 = 233.98 * 2.30103 - 0.95 = 537.445 m.
    assert!((c.d1 - 243.678).abs() < 1e-3, "d1 = {}", c.d1);
    assert!((c.p1 - 537.445).abs() < 1e-3, "p1 = {}", c.p1);
    for d2 in [0.0, 100.0, 243.6] {
        assert_eq!(physics::plos(d2, c.d1, c.p1), 1.0, "PLoS({d2})");
    }
    // PLoS(250) = 243.678/250 + exp(-250/537.445) (1 - 243.678/250)
    //           = 0.974711 + 0.628047 * 0.025289 = 0.990593.
    assert!(close(physics::plos(250.0, c.d1, c.p1), 0.990593, 1e-5));
    // The common bug (1 - d1/d2 inside the exponent) would give 0.974711 + exp(-250/537.445 * ...)
    // far from this value; PLoS(300) = 0.812259 + 0.572 * 0.187741 = 0.919692.
    assert!(close(physics::plos(300.0, c.d1, c.p1), 0.919692, 1e-5));
}

#[test]
fn link_budget_at_250_and_300_m() {
    let (c, _) = consts(&Config::default());
    // 250 m horizontal: d = sqrt(250^2 + 200^2) = 320.156 m, log10 d = 2.505362.
    // PL_LoS = 30.9 + (22.25 - 0.5 * 2.30103) * 2.505362 + 20 log10 2 = 89.7824 dB,
    // PL_NLoS = max(PL_LoS, 32.4 + (43.2 - 7.6 * 2.30103) * 2.505362 + 6.0206) = 102.8389 dB.
    let l = physics::link(250.0 * 250.0, &c);
    assert!(close(l.g_los, 1.051369e-9, 2e-5), "g_LoS {}", l.g_los);
    assert!(close(l.g_nlos, 5.201281e-11, 2e-5), "g_NLoS {}", l.g_nlos);
    // Alone: C_LoS = log2(1 + 2.10274e-10 / 1e-8) = 0.0300216, C_NLoS = 0.0015000,
    // R = 0.990593 * 0.0300216 + 0.009407 * 0.0015 = 0.0297533 bit/s/Hz,
    // D = 50000 / (20e6 * 0.0297533) = 0.084024 s < 0.1 s: active.
    let r = physics::rate(&l, 0.0, &c);
    assert!(close(r, 0.0297533, 1e-4), "R(250) = {r}");
    let d = physics::delay(r, &c);
    assert!(close(d, 0.084024, 1e-4), "D(250) = {d}");
    assert!(physics::is_active(d, &c));
    // 300 m: d = 360.555 m, PL_LoS = 90.8714 dB, PLoS = 0.919692, R = 0.0216255,
    // D = 0.115605 s > 0.1 s: not active even where 300 m is inside the coverage range.
    let l = physics::link(300.0 * 300.0, &c);
    let d = physics::delay(physics::rate(&l, 0.0, &c), &c);
    assert!(close(d, 0.115605, 1e-4), "D(300) = {d}");
    assert!(!physics::is_active(d, &c));
}

/// One PoI at the centre (500, 500) of the paper's area, UAVs placed by hand, hovering.
fn one_poi_env(sets: &[&str], uavs: &[(f32, f32)]) -> EnvBatch {
    let mut s = vec!["env.num_pois=1"];
    let n = format!("env.num_uavs={}", uavs.len());
    s.push(&n);
    s.extend_from_slice(sets);
    let c = cfg(&s);
    let mut env = EnvBatch::new(&c, 1);
    env.reset(&[0]);
    assert_eq!((env.poi_x[0], env.poi_y[0]), (500.0, 500.0));
    for (i, &(x, y)) in uavs.iter().enumerate() {
        env.x[i] = x;
        env.y[i] = y;
    }
    env
}

/// Hover: a0 = -1 is v = 0.
fn hover(env: &mut EnvBatch) {
    let a: Vec<f32> = (0..env.n()).flat_map(|_| [-1.0, 0.0]).collect();
    env.step(&a);
}

#[test]
fn links_in_the_environment_at_250_and_300_m() {
    // 250 m: in coverage (r_cov = 250) and D = 0.084 s: active.
    let mut env = one_poi_env(&[], &[(750.0, 500.0)]);
    hover(&mut env);
    assert_eq!(env.n_tk[0], 1);
    // 300 m: outside r_cov = 250, so not in U_k: not active.
    let mut env = one_poi_env(&[], &[(800.0, 500.0)]);
    hover(&mut env);
    assert_eq!(env.n_tk[0], 0);
    // 300 m with r_cov = 400: in U_k, but D = 0.1156 s > D0: still not active.
    let mut env = one_poi_env(&["env.coverage_range_m=400"], &[(800.0, 500.0)]);
    hover(&mut env);
    assert_eq!(env.n_tk[0], 0);
    // ... and a packet of 40 000 bit makes it active: D = 40000 / (20e6 * 0.0216255) = 0.0925 s.
    let mut env = one_poi_env(
        &["env.coverage_range_m=400", "env.packet_bits=40000"],
        &[(800.0, 500.0)],
    );
    hover(&mut env);
    assert_eq!(env.n_tk[0], 1);
}

#[test]
fn interference_of_a_second_uav_breaks_a_marginal_link() {
    // Link A at 272 m horizontal, r_cov = 300: alone D = 0.096854 s < 0.1 (active).
    let mut env = one_poi_env(&["env.coverage_range_m=300"], &[(772.0, 500.0)]);
    hover(&mut env);
    assert_eq!(env.active[0], 1, "A alone");
    // UAV B right above the PoI adds I = P_T g_LoS(200 m) = 0.2 * 2.83717e-9 = 5.67434e-10 W to A's
    // link: D_A = 0.102299 s > 0.1, inactive. B's own link (200 m, I from A = 1.55e-10 W) stays
    // active with D = 0.0318 s. So n_tk = 1, from B.
    let mut env = one_poi_env(
        &["env.coverage_range_m=300"],
        &[(772.0, 500.0), (500.0, 500.0)],
    );
    hover(&mut env);
    assert_eq!(
        (env.active[0], env.active[1]),
        (0, 1),
        "A loses its link to B's interference"
    );
    assert_eq!(env.n_tk[0], 1);
    // A grounded B neither covers nor interferes.
    let mut env = one_poi_env(
        &["env.coverage_range_m=300"],
        &[(772.0, 500.0), (500.0, 500.0)],
    );
    env.energy[1] = 0.0;
    hover(&mut env);
    assert_eq!((env.active[0], env.active[1]), (1, 0));
}

#[test]
fn energy_of_one_slot_against_the_hand_formula() {
    // Two UAVs hovering 100 m either side of the PoI: each has load 1 and one neighbour.
    // bill = P_F(0) dt_fly + (P_H + 1 * P_T) dt_tx + 1 * P_T (5 + 25) + P_c (5 + 25)
    //      = 168.49 * 5 + 168.69 * 25 + 0.2 * 30 + 30 * 30 = 842.45 + 4217.25 + 6 + 900 = 5965.70 J.
    let mut env = one_poi_env(&[], &[(400.0, 500.0), (600.0, 500.0)]);
    hover(&mut env);
    assert_eq!((env.load[0], env.nbrs[0]), (1, 1));
    for i in 0..2 {
        assert!(
            (env.energy_used[i] - 5965.70).abs() < 0.05,
            "used {}",
            env.energy_used[i]
        );
        assert!(
            (env.energy[i] - (3.6e6 - 5965.70)).abs() < 0.5,
            "left {}",
            env.energy[i]
        );
    }
    // Flying at 10 m/s instead of hovering: P_F(10) dt_fly replaces P_F(0) dt_fly:
    // 5965.70 - 842.45 + 126.034 * 5 = 5753.42 J (the UAV ends 50 m further, still load 1, m 1).
    let mut env = one_poi_env(&[], &[(400.0, 500.0), (600.0, 500.0)]);
    // v = 10: a0 = 2 * 10 / 25 - 1 = -0.2; heading +y (a1 = 0.5).
    env.step(&[-0.2, 0.5, -1.0, 0.0]);
    assert!((env.y[0] - 550.0).abs() < 1e-3);
    assert!(
        (env.energy_used[0] - 5753.42).abs() < 0.05,
        "used {}",
        env.energy_used[0]
    );
}

#[test]
fn grounding_at_zero_energy() {
    // Battery of 1000 J: the first slot's bill (~5960 J) empties it. The UAV is charged what was
    // left, flagged depleted (penalty p), the episode fails; afterwards it neither moves nor covers.
    let mut env = one_poi_env(&["env.e_max_j=1000"], &[(500.0, 500.0)]);
    hover(&mut env);
    assert_eq!(env.depleted[0], 1);
    assert_eq!(env.energy[0], 0.0);
    assert_eq!(env.energy_used[0], 1000.0);
    assert_eq!(env.n_tk[0], 1, "it still covered in the slot it depleted");
    // reward = f_t * share / K - p * depleted = 1 * 1 / 1 - 1 = 0.
    assert!(env.reward[0].abs() < 1e-6, "reward {}", env.reward[0]);
    env.step(&[1.0, 0.0]); // full speed: must not move
    assert_eq!((env.x[0], env.y[0]), (500.0, 500.0));
    assert_eq!(env.n_tk[0], 0);
    assert_eq!(env.depleted[0], 0);
    assert_eq!(env.reward[0], 0.0);
    assert_eq!(env.energy_used[0], 1000.0);
    let m = env.metrics(0);
    assert!(m.failed);
    assert_eq!(m.depleted, 1);
}

#[test]
fn border_clamping_sets_chi_and_charges_the_commanded_speed() {
    // From (10, 500) heading -x at 25 m/s: 125 m would end at x = -115, clamped to 0.
    let mut env = one_poi_env(&[], &[(10.0, 500.0)]);
    env.step(&[1.0, -1.0]); // v = 25, omega = -pi
    assert_eq!(env.x[0], 0.0);
    assert!((env.y[0] - 500.0).abs() < 1e-3);
    assert_eq!(env.chi[0], 1);
    // Energy at the commanded 25 m/s: P_F(25) = 79.86 * 1.130208 + 88.63 * 0.161216 + 144.416
    // = 90.2584 + 14.2886 + 144.4161 = 248.963 W; bill = 248.963 * 5 + 168.49 * 25 + 30 * 30
    // = 1244.82 + 4212.25 + 900 = 6357.07 J (no PoI in range: load 0; N = 1: m = 0).
    assert!(
        (env.energy_used[0] - 6357.07).abs() < 0.1,
        "used {}",
        env.energy_used[0]
    );
    // Reward: nothing covered (f = 0) and the border penalty p = 1.
    assert!((env.reward[0] + 1.0).abs() < 1e-6);
    assert_eq!(env.metrics(0).out_of_area, 1);
    // N = 1 never counts as lost.
    assert!(!env.metrics(0).failed);
}

#[test]
fn loss_of_connection_is_penalised_and_fails_the_episode() {
    // 600 m apart > r_comm = 500 m: both lost.
    let mut env = one_poi_env(&[], &[(200.0, 500.0), (800.0, 500.0)]);
    hover(&mut env);
    assert_eq!((env.lost[0], env.lost[1]), (1, 1));
    assert_eq!(env.nbrs[0], 0);
    for i in 0..2 {
        assert!(
            (env.reward[i] + 1.0).abs() < 1e-6,
            "reward {}",
            env.reward[i]
        );
    }
    let m = env.metrics(0);
    assert!(m.failed);
    assert_eq!(m.lost, 2);
    // 400 m apart: connected.
    let mut env = one_poi_env(&[], &[(300.0, 500.0), (700.0, 500.0)]);
    hover(&mut env);
    assert_eq!((env.lost[0], env.lost[1]), (0, 0));
    assert!(!env.metrics(0).failed);
}

#[test]
fn reward_shares_a_poi_between_its_covering_uavs() {
    // Two UAVs 50 m from the only PoI: n_tk = 2, each gets 1/2; f_t = 1 (K = 1), so
    // r_i = 1 * (1/2) / 1 = 0.5 each.
    let mut env = one_poi_env(&[], &[(450.0, 500.0), (550.0, 500.0)]);
    hover(&mut env);
    assert_eq!(env.n_tk[0], 2);
    for i in 0..2 {
        assert!(
            (env.reward[i] - 0.5).abs() < 1e-6,
            "reward {}",
            env.reward[i]
        );
    }
}

#[test]
fn acs_and_fairness_of_hand_made_histories() {
    // K = 4 after T = 4 slots with counts [4, 2, 2, 0]: c = [1, .5, .5, 0],
    // ACS = 2 / 4 = 0.5, f = 2^2 / (4 * (1 + .25 + .25)) = 4 / 6 = 0.666667.
    let c = cfg(&["env.num_pois=4", "env.num_uavs=1", "env.slots=4"]);
    let mut env = EnvBatch::new(&c, 1);
    env.reset(&[0]);
    env.t = 4;
    env.cov_count.copy_from_slice(&[4, 2, 2, 0]);
    let m = env.metrics(0);
    assert!((m.acs - 0.5).abs() < 1e-6);
    assert!((m.fairness - 2.0 / 3.0).abs() < 1e-6);
    // Equal coverage is perfectly fair: [1, 1, 1, 1] of 4: ACS 0.25, f = 16 / (4 * 4) = 1.
    env.cov_count.copy_from_slice(&[1, 1, 1, 1]);
    let m = env.metrics(0);
    assert!((m.acs - 0.25).abs() < 1e-6 && (m.fairness - 1.0).abs() < 1e-6);
    // One PoI only: f = 1 / K = 0.25.
    env.cov_count.copy_from_slice(&[3, 0, 0, 0]);
    assert!((env.metrics(0).fairness - 0.25).abs() < 1e-6);
    // Nothing covered: fairness is defined as 0, not NaN.
    env.cov_count.copy_from_slice(&[0, 0, 0, 0]);
    let m = env.metrics(0);
    assert_eq!((m.acs, m.fairness), (0.0, 0.0));
    assert_eq!(physics::fairness_from_sums(0, 0, 4), 0.0);
}

#[test]
fn coverage_history_accumulates_over_slots() {
    // A UAV hovering over the PoI for 3 slots, then flying 25 m/s away (x from 500 to 875 after
    // 3 slots: 375 m > r_cov) for 3 slots: covered in slots 1-4 (after slot 4 it is 125 m away).
    let mut env = one_poi_env(&["env.slots=6"], &[(500.0, 500.0)]);
    for _ in 0..3 {
        hover(&mut env);
    }
    for _ in 0..3 {
        env.step(&[1.0, 0.0]);
    }
    // Slot 4 at 625 (125 m): covered; slot 5 at 750 (250 m, D = 0.084): covered; slot 6 at 875: not.
    assert_eq!(env.cov_count[0], 5);
    let m = env.metrics(0);
    assert!((m.acs - 5.0 / 6.0).abs() < 1e-6);
    assert!((m.fairness - 1.0).abs() < 1e-6);
}
