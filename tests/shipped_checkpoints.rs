//! The trained actors shipped in docs/checkpoints (quoted in docs/RESULTS.md) still load and
//! evaluate with the current code, at the N they were trained for and at another N.

mod common;

use acp_gpu::config::Config;
use acp_gpu::eval::run_episodes;
use acp_gpu::policy::learned::ActorPolicy;
use common::cli::{ok, run, s, tmp};

#[test]
fn shipped_checkpoints_load_and_drive_the_paper_scenario() {
    let dir = std::path::Path::new("docs/checkpoints");
    let mut n_files = 0;
    for e in std::fs::read_dir(dir).unwrap() {
        let path = e.unwrap().path();
        if path.extension().and_then(|s| s.to_str()) != Some("safetensors") {
            continue;
        }
        n_files += 1;
        for n in [6u32, 4] {
            let mut cfg =
                Config::load(Some(std::path::Path::new("configs/paper.toml")), &[]).unwrap();
            cfg.env.num_uavs = n;
            cfg.env.slots = 32;
            let mut pol = ActorPolicy::load(&path).unwrap();
            pol.bind(n as usize, 100).unwrap();
            let m = run_episodes(&cfg, &mut pol, 1, 5_000_000, None);
            assert_eq!(m[0].energy_used_j.len(), n as usize);
            assert!(
                m[0].acs.is_finite() && m[0].acs > 0.0,
                "{}: ACS {}",
                path.display(),
                m[0].acs
            );
        }
    }
    assert_eq!(
        n_files, 10,
        "docs/checkpoints holds the ten actors of docs/RESULTS.md"
    );
}

/// The default's shipped actor (seed 1) on the 16 held-out episodes of docs/RESULTS.md: the
/// figures quoted there (ACS 0.561, fairness 0.703, 8 of 16 episodes failed).
#[test]
fn the_shipped_default_actor_scores_what_results_md_quotes() {
    let cfg = Config::load(Some(std::path::Path::new("configs/paper.toml")), &[]).unwrap();
    let mut pol = ActorPolicy::load(std::path::Path::new(
        "docs/checkpoints/ppo-trans-default-s1.safetensors",
    ))
    .unwrap();
    pol.bind(6, 100).unwrap();
    let m = acp_gpu::report::mean_metrics(&run_episodes(&cfg, &mut pol, 16, 5_000_000, None));
    assert!((m.acs - 0.5576).abs() < 1e-4, "ACS {}", m.acs);
    assert!(
        (m.fairness - 0.7001).abs() < 1e-4,
        "fairness {}",
        m.fairness
    );
    assert!((m.failed - 0.5).abs() < 1e-6, "failed {}", m.failed);
}

/// The default's five shipped actors (`ppo-trans-safety-sS`, training seeds 0..4), flown by
/// `eval` as their metadata says (behind the safety layer) on the 16 held-out episodes of
/// README's table, score the rows of docs/results/default-heldout.csv that table is made from.
#[test]
fn the_default_actors_score_the_held_out_rows_readme_shows() {
    let csv = std::fs::read_to_string("docs/results/default-heldout.csv").unwrap();
    let d = tmp("shipped", "default");
    for seed in 0..5 {
        let row: Vec<&str> = csv
            .lines()
            .find(|l| l.starts_with(&format!("trained,{seed},")))
            .unwrap_or_else(|| panic!("no `trained,{seed}` row"))
            .split(',')
            .collect();
        let out = d.join(format!("s{seed}"));
        let policy = format!("docs/checkpoints/ppo-trans-safety-s{seed}.safetensors");
        ok(&run(&[
            "eval",
            "--config",
            "configs/paper.toml",
            "--policy",
            &policy,
            "--episodes",
            row[2],
            "--seed",
            "5000000",
            "--no-trajectory",
            "--backend",
            "cpu",
            "--out",
            s(&out),
        ]));
        let m: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap();
        assert!(
            m["safety"].is_object(),
            "seed {seed}: flown without its layer: {m}"
        );
        // The CSV keeps 3 decimals (2 for the failed share, 1 for lost links).
        for (i, key, digits) in [
            (3, "acs", 3),
            (4, "fairness", 3),
            (5, "failed", 2),
            (6, "lost", 1),
        ] {
            let got = format!("{:.*}", digits, m["mean"][key].as_f64().unwrap());
            assert_eq!(
                got, row[i],
                "seed {seed} {key}: eval gives {got}, the CSV says {}",
                row[i]
            );
        }
    }
    let _ = std::fs::remove_dir_all(&d);
}
