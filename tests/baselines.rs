//! Each baseline behaves as DESIGN.md section 2 describes, asserted from whole runs on the paper
//! config (regular grid) with fixed evaluation seeds.

use acp_gpu::config::Config;
use acp_gpu::env::{EnvBatch, EpisodeMetrics};
use acp_gpu::policy::{self, f_first::sector_path};
use acp_gpu::report::mean_metrics;

struct Run {
    eps: Vec<EpisodeMetrics>,
    /// PoIs covered at least once, per episode.
    distinct: Vec<usize>,
    max_speed: f32,
}

fn run(c: &Config, pol: &str, episodes: usize) -> Run {
    let seeds: Vec<u64> = (500..500 + episodes as u64).collect();
    let mut env = EnvBatch::new(c, episodes);
    env.reset(&seeds);
    let mut p = policy::baseline(pol).unwrap();
    p.reset(&env);
    let mut a = vec![0.0; episodes * env.n() * 2];
    let mut max_speed = 0f32;
    for _ in 0..c.env.slots {
        p.act(&env, &mut a);
        env.step(&a);
        max_speed = env.v.iter().fold(max_speed, |m, &v| m.max(v));
    }
    let k = env.k();
    Run {
        eps: (0..episodes).map(|e| env.metrics(e)).collect(),
        distinct: (0..episodes)
            .map(|e| {
                env.cov_count[e * k..(e + 1) * k]
                    .iter()
                    .filter(|&&c| c > 0)
                    .count()
            })
            .collect(),
        max_speed,
    }
}

fn mean(v: &[usize]) -> f32 {
    v.iter().sum::<usize>() as f32 / v.len() as f32
}

#[test]
fn baselines_compare_as_measured_on_the_paper_grid() {
    let c = Config::load(Some(std::path::Path::new("configs/paper.toml")), &[]).unwrap();
    let acs = run(&c, "acs-first", 8);
    let ff = run(&c, "f-first", 8);
    let rnd = run(&c, "random", 8);
    let (ma, mf, mr) = (
        mean_metrics(&acs.eps),
        mean_metrics(&ff.eps),
        mean_metrics(&rnd.eps),
    );
    println!("acs-first {ma:?} distinct {:?}", acs.distinct);
    println!("f-first   {mf:?} distinct {:?}", ff.distinct);
    println!("random    {mr:?} distinct {:?}", rnd.distinct);
    // Experts fly at cruise speed (10 m/s), never faster; random uses the whole range.
    assert!(acs.max_speed <= 10.0 + 1e-3 && ff.max_speed <= 10.0 + 1e-3);
    assert!(rnd.max_speed > 20.0);
    // acs-first flies towards PoIs inside the area: it never hits the border; random often does.
    assert_eq!(ma.out_of_area, 0.0);
    assert_eq!(mf.out_of_area, 0.0);
    assert!(mr.out_of_area > 50.0);
    // f-first's sweep reaches more distinct PoIs than acs-first's uncoordinated chase (which
    // piles UAVs onto the same targets) and covers more fairly.
    assert!(mean(&ff.distinct) > mean(&acs.distinct) + 10.0);
    assert!(mf.fairness > ma.fairness);
    // On the eq. 8 return (coverage share minus penalties) acs-first beats random: random pays
    // for border hits and lost links.
    assert!(
        ma.ret > mr.ret,
        "acs-first return {} vs random {}",
        ma.ret,
        mr.ret
    );
}

#[test]
fn astar_plans_better_than_the_greedy_expert() {
    // A-Star simulates ahead with the true model; on a small scenario it beats acs-first on ACS.
    let c = Config::load(Some(std::path::Path::new("configs/ci-small.toml")), &[]).unwrap();
    let acs = mean_metrics(&run(&c, "acs-first", 4).eps);
    let ast = mean_metrics(&run(&c, "astar", 4).eps);
    println!("ci-small acs-first {acs:?}\nastar {ast:?}");
    assert!(ast.acs > acs.acs);
    assert!(ast.ret > acs.ret);
}

#[test]
fn f_first_sectors_split_the_quarter_disc() {
    // N sectors of angle pi/(2N); every waypoint of sector i lies in the area and in its sector.
    let n = 6;
    for i in 0..n {
        let path = sector_path(i, n, 1000.0, 350.0);
        assert!(path.len() > 10);
        let (lo, hi) = (
            std::f32::consts::FRAC_PI_2 * i as f32 / n as f32,
            std::f32::consts::FRAC_PI_2 * (i + 1) as f32 / n as f32,
        );
        for &(x, y) in &path {
            assert!((0.0..=1000.0).contains(&x) && (0.0..=1000.0).contains(&y));
            let th = y.atan2(x);
            assert!(th >= lo - 1e-4 && th <= hi + 1e-4, "sector {i}: {th}");
        }
        // Consecutive waypoints are at most one slot's flight (50 m) apart along an arc, or
        // one arc step (350 m) apart when moving outwards.
        for w in path.windows(2) {
            let d = ((w[1].0 - w[0].0).powi(2) + (w[1].1 - w[0].1).powi(2)).sqrt();
            assert!(d <= 40.0 + 1e-3 || (d - 350.0).abs() < 60.0, "step {d}");
        }
    }
}
