//! `shaders/poi_links.wgsl` against its CPU twin `env::poi_links` on seeded random states:
//! per-link delays within a relative tolerance, the coverage sets exactly, `active` and `n_tk`
//! exactly except at near-ties with D0 (counted and bounded).

mod common;
use acp_gpu::env::physics;
use acp_gpu::env::EnvBatch;
use acp_gpu::gpu::{GpuEnv, Part, Stage};
use common::*;

/// Relative tolerance of a link delay: D = l / (B R), R a PLoS-weighted sum of log2(1 + SINR)
/// with gains from exp2 and PLoS from exp. WGSL allows exp/exp2/log2 a few ULP (~1e-6 relative
/// after the sums); 1e-4 leaves margin for an SINR near 0 where log2(1 + x) amplifies error.
const DELAY_REL: f32 = 1e-4;
/// A link whose CPU delay is within this relative distance of D0 may flip (a tie): equal to
/// DELAY_REL, since a delay allowed to be off by that much may land on either side of D0.
const TIE_REL: f32 = 1e-4;

/// CPU per-link delays `[E, K, N]` (-1 = not in range), the same loops as `env::poi_links`.
fn cpu_delays(b: &EnvBatch) -> Vec<f32> {
    let (n, k) = (b.n(), b.k());
    let c = &b.p.chan;
    let mut out = vec![-1f32; b.envs * k * n];
    for e in 0..b.envs {
        for kk in 0..k {
            let (qx, qy) = (b.poi_x[e * k + kk], b.poi_y[e * k + kk]);
            let mut lk = vec![physics::Link::default(); n];
            let mut rx = vec![0f32; n];
            let mut inr = vec![false; n];
            for i in 0..n {
                let dx = b.x[e * n + i] - qx;
                let dy = b.y[e * n + i] - qy;
                let dh2 = dx * dx + dy * dy;
                inr[i] = b.energy[e * n + i] > 0.0 && dh2 <= c.r_cov2;
                if inr[i] {
                    lk[i] = physics::link(dh2, c);
                    rx[i] = physics::mean_rx_power(&lk[i], c.p_t);
                }
            }
            for i in 0..n {
                if inr[i] {
                    let mut interf = 0f32;
                    for j in 0..n {
                        if j != i && inr[j] {
                            interf += rx[j];
                        }
                    }
                    out[(e * k + kk) * n + i] = physics::delay(physics::rate(&lk[i], interf, c), c);
                }
            }
        }
    }
    out
}

#[test]
fn poi_links_matches_cpu() {
    let Some(ctx) = gpu("poi_links_matches_cpu") else {
        return;
    };
    let (mut ties, mut links_in_range, mut active_links) = (0usize, 0usize, 0usize);
    let (mut max_rel, mut flips) = (0f32, 0usize);
    for (case, &(envs, n, k)) in sizes().iter().enumerate() {
        let mut cpu = random_state(n, k, envs, 20 + case as u64);
        if case % 2 == 1 {
            // With the paper's 50 kbit packets almost every covered link meets D0; scale the
            // packet so the median delay sits at D0 and the threshold decides half the links.
            let mut d: Vec<f32> = cpu_delays(&cpu).into_iter().filter(|&d| d >= 0.0).collect();
            if !d.is_empty() {
                d.sort_by(f32::total_cmp);
                let mut cfg = cpu.p.cfg.clone();
                cfg.env.packet_bits *= cfg.env.delay_threshold_s / d[d.len() / 2];
                cpu = random_state_cfg(&cfg, envs, 20 + case as u64);
            }
        }
        // Inputs to the stage (random_state already ran the CPU poi_links once; clear its outputs
        // on the device side so a kernel that writes nothing cannot pass).
        let mut g = GpuEnv::with_options(&ctx, &cpu.p.cfg, envs, true).unwrap();
        g.host = cpu.clone();
        g.host.n_tk.fill(u32::MAX);
        g.host.active.fill(1);
        g.upload_state();
        g.run_stage(Stage::PoiLinks).unwrap();
        g.download(&[Part::Pois, Part::Active]).unwrap();
        let gd = g.download_link_delays().unwrap();
        for e in 0..envs {
            with_view(&mut cpu, e, acp_gpu::env::poi_links);
        }
        let cd = cpu_delays(&cpu);
        let d0 = cpu.p.chan.d0;
        let what = format!("E={envs} N={n} K={k}");
        let mut tie_pois = vec![false; envs * k];
        for l in 0..cd.len() {
            let (c, gv) = (cd[l], gd[l]);
            // Coverage set: exact (one squared distance against r_cov^2).
            assert_eq!(c < 0.0, gv < 0.0, "{what}: in-range differs at link {l}");
            if c < 0.0 {
                continue;
            }
            links_in_range += 1;
            assert!(
                close(gv, c, DELAY_REL, 0.0),
                "{what}: delay at link {l}: gpu {gv} cpu {c}"
            );
            max_rel = max_rel.max((gv - c).abs() / c);
            let tie = (c - d0).abs() <= TIE_REL * d0;
            if tie {
                ties += 1;
                tie_pois[l / n] = true;
            }
            let ga = g.host.active[l];
            let ca = cpu.active[l];
            active_links += ca as usize;
            flips += usize::from(ga != ca);
            if !tie {
                assert_eq!(ga, ca, "{what}: active at link {l} (delay {c}, D0 {d0})");
            }
        }
        for pk in 0..envs * k {
            if !tie_pois[pk] {
                assert_eq!(g.host.n_tk[pk], cpu.n_tk[pk], "{what}: n_tk of PoI {pk}");
            }
        }
        // Idle links (out of range or dead UAV) are inactive on both.
        assert_exact(
            &format!("{what}: inactive links"),
            &cd.iter()
                .zip(&g.host.active)
                .map(|(&c, &a)| if c < 0.0 { a } else { 0 })
                .collect::<Vec<_>>(),
            &vec![0; cd.len()],
        );
    }
    eprintln!(
        "poi_links: {links_in_range} links in range, {active_links} active, {ties} ties within \
         {TIE_REL} of D0, {flips} flipped; max relative delay error {max_rel:e}"
    );
    assert!(
        links_in_range > 1000,
        "the random states must exercise links"
    );
    // Both outcomes of the D0 test must occur often.
    assert!(
        active_links > links_in_range / 4 && active_links < links_in_range * 9 / 10,
        "{active_links} of {links_in_range} in-range links active"
    );
    assert!(
        ties * 1000 <= links_in_range,
        "{ties} ties is more than 0.1% of links"
    );
}
