//! The connectivity safety layer end to end: `eval --safety on|off` for the baselines, a PPO run
//! with `train.safety` (on by default: the layer in its rollouts, evaluations and closing table, recorded
//! in `best.safetensors`' metadata and applied by `eval` from there), determinism, bad values.
//! On ci-small at a 200 m link range, where the heuristics lose links without the layer.

mod common;

use common::cli::{assert_user_error, bin, log_lines, ok, run, without_time, FAST};
use std::path::{Path, PathBuf};

fn tmp(name: &str) -> PathBuf {
    common::cli::tmp("safety", name)
}

const RANGE: &str = "env.comm_range_m=200";

fn eval(policy: &str, safety: Option<&str>, out: &Path) -> serde_json::Value {
    let mut a = vec![
        "eval",
        "--config",
        "configs/ci-small.toml",
        "--set",
        RANGE,
        "--policy",
        policy,
        "--episodes",
        "4",
        "--seed",
        "11",
        "--no-trajectory",
        "--backend",
        "cpu",
        "--out",
        out.to_str().unwrap(),
    ];
    if let Some(s) = safety {
        a.extend(["--safety", s]);
    }
    ok(&run(&a));
    serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap()
}

fn lost(m: &serde_json::Value) -> u64 {
    let eps = m["episodes"].as_array().unwrap();
    eps.iter().map(|e| e["lost"].as_u64().unwrap()).sum()
}

#[test]
fn the_layer_keeps_every_baseline_connected_and_counts_its_corrections() {
    let mut lost_without = 0;
    for pol in ["acs-first", "f-first", "random"] {
        let off = eval(pol, None, &tmp(&format!("{pol}-off")));
        assert!(off.get("safety").is_none(), "{pol}: off by default");
        assert_eq!(off, eval(pol, Some("off"), &tmp(&format!("{pol}-off2"))));
        lost_without += lost(&off);
        let on = eval(pol, Some("on"), &tmp(&format!("{pol}-on")));
        assert_eq!(lost(&on), 0, "{pol}: a link lost behind the layer");
        assert_eq!(on["safety"]["margin_slots"], 1.0);
        let per_ep = on["safety"]["interventions_per_episode"].as_f64().unwrap();
        // At most every UAV-slot (3 UAVs x 32 slots); more than none where links were lost.
        assert!((0.0..=96.0).contains(&per_ep), "{pol}: {per_ep}");
        if lost(&off) > 0 {
            assert!(
                per_ep > 0.0,
                "{pol} lost links without the layer, which never acted"
            );
        }
    }
    // Otherwise the test would show nothing.
    assert!(lost_without > 0, "no baseline loses a link at this range");
}

fn train_safe(out: &Path, sets: &[&str]) -> String {
    let mut a: Vec<&str> = vec!["train", "--iterations", "4", "--backend", "cpu"];
    a.extend_from_slice(FAST);
    a.extend(["--set", RANGE]);
    for s in sets {
        a.extend(["--set", s]);
    }
    a.extend(["--out", out.to_str().unwrap()]);
    ok(&run(&a))
}

#[test]
fn a_run_with_the_layer_records_it_and_eval_applies_it_from_the_checkpoint() {
    let (a, b, plain) = (tmp("train-a"), tmp("train-b"), tmp("train-plain"));
    // The default: the layer on, at a margin of one slot's move.
    let printed = train_safe(&a, &[]);
    let config = std::fs::read_to_string(a.join("config.toml")).unwrap();
    assert!(config.contains("safety = true"), "{config}");
    assert!(config.contains("safety_margin_slots = 1.0"), "{config}");
    // The closing table shows every policy with and without the layer.
    for row in [
        "trained ",
        "trained-no-safety ",
        "acs-first+safety ",
        "acs-first ",
        "f-first+safety ",
        "random+safety ",
    ] {
        assert!(
            printed.lines().any(|l| l.starts_with(row)),
            "{row}: {printed}"
        );
    }
    let best = a.join("best.safetensors");
    let meta = acp_gpu::nn::checkpoint::read_meta(&best).unwrap();
    assert_eq!(meta.safety_margin_slots, Some(1.0));
    // eval applies what the checkpoint carries; --safety off flies the bare actor.
    let with = eval(best.to_str().unwrap(), None, &tmp("best-on"));
    assert_eq!(with["safety"]["margin_slots"], 1.0);
    assert_eq!(lost(&with), 0);
    let bare = eval(best.to_str().unwrap(), Some("off"), &tmp("best-off"));
    assert!(bare.get("safety").is_none());
    // Same seed, same backend: the same run.
    train_safe(&b, &["train.safety=true", "train.safety_margin_slots=1"]);
    let (la, lb) = (without_time(&log_lines(&a)), without_time(&log_lines(&b)));
    assert_eq!(la, lb);
    assert_eq!(
        std::fs::read(&best).unwrap(),
        std::fs::read(b.join("best.safetensors")).unwrap()
    );
    // The layer is in the loop: without it the same seed trains otherwise.
    train_safe(&plain, &["train.safety=false"]);
    let lp = without_time(&log_lines(&plain));
    assert_ne!(la, lp, "the layer changed nothing in training");
    let meta = acp_gpu::nn::checkpoint::read_meta(&plain.join("best.safetensors")).unwrap();
    assert_eq!(meta.safety_margin_slots, None);
    for d in [a, b, plain] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// `train --config configs/ci-small.toml --set SET --out OUT` (refused before anything runs).
fn train_with(set: &str, out: &Path) -> std::process::Output {
    bin()
        .args(["train", "--config", "configs/ci-small.toml", "--set", set])
        .args(["--out", out.to_str().unwrap()])
        .output()
        .unwrap()
}

#[test]
fn bad_safety_values_are_one_line_errors() {
    for v in ["-1", "4.5", "nan", "\"on\""] {
        let out = tmp("bad");
        let o = train_with(&format!("train.safety_margin_slots={v}"), &out);
        assert_user_error(&o, "train.safety_margin_slots");
        assert!(!out.join("config.toml").exists(), "{v}: wrote a run");
    }
    let o = bin()
        .args([
            "eval",
            "--config",
            "configs/ci-small.toml",
            "--policy",
            "f-first",
            "--safety",
            "maybe",
            "--out",
            tmp("bad-eval").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    // The key of the first release of the layer names its successors.
    let out = tmp("renamed");
    let o = train_with("train.safety_layer=1", &out);
    assert_user_error(&o, "`train.safety_layer`: renamed: use train.safety");
    assert!(!out.join("config.toml").exists());
}
