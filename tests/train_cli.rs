//! `acp-gpu train` end to end on tiny sizes: every algorithm x architecture x pre-training
//! combination, a learning test, resume after a stop and after `kill -9` equal to an
//! uninterrupted run, the NaN guard, and a trained checkpoint evaluated like a baseline (at other
//! N for the attention encoder).

mod common;

use common::cli::{assert_user_error, bin, log_lines, ok, run, without_time, FAST};
use std::path::{Path, PathBuf};

fn tmp(name: &str) -> PathBuf {
    common::cli::tmp("train", name)
}

/// `train --algo ALGO --iterations ITERS` on the FAST sizes with a checkpoint every 2
/// iterations, the extra `--set`s, and `--out OUT` (or `--resume OUT`).
fn train_args(algo: &str, iters: &str, sets: &[&str], out: &Path, resume: bool) -> Vec<String> {
    let mut a: Vec<String> = ["train", "--algo", algo, "--iterations", iters]
        .iter()
        .map(|s| s.to_string())
        .collect();
    a.extend(FAST.iter().map(|s| s.to_string()));
    a.extend(["--set", "train.checkpoint_every=2"].map(String::from));
    for s in sets {
        a.extend(["--set".to_string(), s.to_string()]);
    }
    a.push(if resume { "--resume" } else { "--out" }.into());
    a.push(out.to_str().unwrap().to_string());
    a
}

/// `train --algo ALGO --iterations ITERS` (FAST sizes) once per `--set` list, each into a fresh
/// directory: each run's log lines without `time/*` and its written OUT/config.toml, in order.
/// The directories are removed.
fn runs_of(
    algo: &str,
    iters: &str,
    tag: &str,
    variants: &[&[&str]],
) -> Vec<(Vec<serde_json::Value>, String)> {
    let mut out = Vec::new();
    for (i, sets) in variants.iter().enumerate() {
        let d = tmp(&format!("{tag}-{i}"));
        ok(&bin()
            .args(train_args(algo, iters, sets, &d, false))
            .output()
            .unwrap());
        let config = std::fs::read_to_string(d.join("config.toml")).unwrap();
        out.push((without_time(&log_lines(&d)), config));
        let _ = std::fs::remove_dir_all(&d);
    }
    out
}

/// A run's log lines before its RL phase: pre-training, the clone rounds, the start.
fn before_rl(l: &[serde_json::Value]) -> Vec<serde_json::Value> {
    l.iter().filter(|v| v["phase"] != "rl").cloned().collect()
}

/// `eval` of `policy` on the trainer's evaluation seeds (FAST: 2 episodes from 1 000 000) into
/// `out`; its metrics.json.
fn trainer_eval_seeds_metrics(policy: &Path, out: &Path) -> serde_json::Value {
    let e = [
        "eval",
        "--config",
        "configs/ci-small.toml",
        "--policy",
        policy.to_str().unwrap(),
        "--episodes",
        "2",
        "--seed",
        "1000000",
        "--no-trajectory",
        "--out",
        out.to_str().unwrap(),
    ];
    ok(&run(&e));
    serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap()
}

#[test]
fn every_algorithm_architecture_and_pretraining_runs() {
    for algo in ["ddpg", "td3", "sac", "trpo", "ppo"] {
        for arch in ["transformer", "mlp"] {
            for pre in ["on", "off"] {
                let out = tmp(&format!("smoke-{algo}-{arch}-{pre}"));
                let mut a = vec![
                    "train",
                    "--algo",
                    algo,
                    "--arch",
                    arch,
                    "--pretrain",
                    pre,
                    "--iterations",
                    "4",
                ];
                a.extend_from_slice(FAST);
                a.extend_from_slice(&["--out", out.to_str().unwrap()]);
                let s = ok(&run(&a));
                // The closing table: one line per policy.
                for p in ["trained", "acs-first", "f-first", "random"] {
                    let rows = s.lines().filter(|l| {
                        let mut w = l.split_whitespace();
                        w.next() == Some(p) && l.contains('±')
                    });
                    assert_eq!(rows.count(), 1, "{p}: {s}");
                }
                for f in ["config.toml", "log.jsonl", "best.safetensors"] {
                    assert!(out.join(f).exists(), "{algo} {arch} {pre}: {f}");
                }
                let lines = log_lines(&out);
                let rl: Vec<_> = lines.iter().filter(|l| l["phase"] == "rl").collect();
                assert_eq!(rl.len(), 4);
                assert_eq!(pre == "on", lines.iter().any(|l| l["phase"] == "pretrain"));
                // Evaluations happened and carry the chart keys.
                assert!(rl.iter().any(|l| l["charts/eval_acs"].is_number()));
                let ck: Vec<_> = std::fs::read_dir(out.join("checkpoints"))
                    .unwrap()
                    .collect();
                assert_eq!(ck.len(), 2, "one checkpoint and its replay file");
                let _ = std::fs::remove_dir_all(&out);
            }
        }
    }
}

#[test]
fn resume_after_a_stop_and_after_kill_9_equals_an_uninterrupted_run() {
    fn base(out: &Path, iters: &'static str) -> Vec<String> {
        let mut a: Vec<String> = ["train", "--algo", "ddpg", "--iterations", iters]
            .iter()
            .map(|s| s.to_string())
            .collect();
        a.extend(FAST.iter().map(|s| s.to_string()));
        a.extend(
            ["--set", "train.checkpoint_every=2", "--out"]
                .iter()
                .map(|s| s.to_string()),
        );
        a.push(out.to_str().unwrap().to_string());
        a
    }
    let run_s = |a: Vec<String>| bin().args(a).output().expect("run");
    let full = tmp("resume-full");
    ok(&run_s(base(&full, "8")));
    // Stopped after 4 iterations (a checkpoint), resumed to 8.
    let part = tmp("resume-part");
    ok(&run_s(base(&part, "4")));
    let mut r = vec!["train", "--algo", "ddpg", "--iterations", "8"];
    r.extend_from_slice(FAST);
    r.extend_from_slice(&[
        "--set",
        "train.checkpoint_every=2",
        "--resume",
        part.to_str().unwrap(),
    ]);
    ok(&run(&r));
    let (a, b) = (log_lines(&full), log_lines(&part));
    assert_eq!(without_time(&a), without_time(&b), "resumed log differs");
    assert_eq!(a.iter().filter(|l| l["phase"] == "rl").count(), 8);
    // Resuming with other arguments is refused.
    let mut bad = r.clone();
    bad[2] = "td3";
    let o = run(&bad);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("differs"));
    // A fresh run into an existing run directory is refused (it would destroy it).
    let o = run_s(base(&full, "8"));
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--resume"));

    // kill -9 in the middle of a longer run, then resume: same log as uninterrupted.
    let long_full = tmp("kill-full");
    ok(&run_s(base(&long_full, "200")));
    let killed = tmp("kill-part");
    let mut child = bin().args(base(&killed, "200")).spawn().unwrap();
    let t0 = std::time::Instant::now();
    loop {
        let n = std::fs::read_to_string(killed.join("log.jsonl"))
            .map(|s| s.lines().count())
            .unwrap_or(0);
        if n >= 12 || t0.elapsed().as_secs() > 60 {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let _ = child.kill(); // SIGKILL
    let _ = child.wait();
    let cut = log_lines(&killed)
        .iter()
        .filter(|l| l["phase"] == "rl")
        .count();
    assert!(
        cut < 200,
        "the kill came after the run had finished: the test proves nothing"
    );
    let mut r = vec!["train", "--algo", "ddpg", "--iterations", "200"];
    r.extend_from_slice(FAST);
    r.extend_from_slice(&[
        "--set",
        "train.checkpoint_every=2",
        "--resume",
        killed.to_str().unwrap(),
    ]);
    ok(&run(&r));
    assert_eq!(
        without_time(&log_lines(&long_full)),
        without_time(&log_lines(&killed))
    );
    for d in [full, part, long_full, killed] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn the_nan_guard_rolls_back_instead_of_writing_a_broken_checkpoint() {
    let out = tmp("nan");
    let mut a = vec![
        "train",
        "--algo",
        "ddpg",
        "--pretrain",
        "off",
        "--iterations",
        "4",
    ];
    a.extend_from_slice(FAST);
    a.extend_from_slice(&["--out", out.to_str().unwrap()]);
    // The updates of iterations 1 and 2 are made non-finite (a config in range cannot be relied
    // on to diverge in four iterations; an absurd one is refused at validation).
    let o = bin()
        .args(&a)
        .env("ACP_FAULT_NONFINITE", "1-2")
        .output()
        .unwrap();
    ok(&o);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("rolled back"), "{err}");
    let lines = log_lines(&out);
    let rb: u64 = lines
        .iter()
        .filter_map(|l| l["charts/nan_rollbacks"].as_u64())
        .sum();
    assert!(rb >= 1);
    assert!(lines.iter().any(|l| l["charts/nan_tensor"].is_string()));
    // Every saved tensor is finite (loading checks it) and the policy evaluates.
    let e = tmp("nan-eval");
    ok(&run(&[
        "eval",
        "--config",
        "configs/ci-small.toml",
        "--policy",
        out.join("best.safetensors").to_str().unwrap(),
        "--episodes",
        "1",
        "--out",
        e.to_str().unwrap(),
    ]));
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_dir_all(&e);
}

#[test]
fn training_that_cannot_learn_stops_with_exit_1_and_keeps_its_last_good_checkpoint() {
    let out = tmp("nan-stop");
    let mut a = vec!["train", "--algo", "ddpg", "--iterations", "40"];
    a.extend_from_slice(FAST);
    a.extend_from_slice(&[
        "--set",
        "train.max_nan_rollbacks=3",
        "--set",
        "train.checkpoint_every=2",
        "--out",
        out.to_str().unwrap(),
    ]);
    // Every update from iteration 4 on is non-finite: the third in a row (iteration 6) stops.
    let o = bin()
        .args(&a)
        .env("ACP_FAULT_NONFINITE", "4-")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    let last: Vec<&str> = err.lines().filter(|l| l.starts_with("error")).collect();
    assert_eq!(last.len(), 1, "{err}");
    assert!(
        last[0].contains("iteration 6: 3 updates in a row were non-finite")
            && last[0].contains("train.max_nan_rollbacks"),
        "{err}"
    );
    // The last checkpoint stays, loadable (finite: of the rolled-back, good parameters); none
    // after the stop. (The checkpoint after 6 iterations follows iteration 5's rollback.)
    let ck = |i: u32| out.join(format!("checkpoints/iter-{i:06}.safetensors"));
    assert!(ck(6).exists(), "{err}");
    assert!(!ck(8).exists());
    acp_gpu::nn::checkpoint::read_tensors(&ck(6)).unwrap();
    acp_gpu::nn::checkpoint::read_tensors(&out.join("best.safetensors")).unwrap();
    // Without the fault, the run resumes from its last checkpoint.
    let mut r = vec!["train", "--algo", "ddpg", "--iterations", "8"];
    r.extend_from_slice(FAST);
    r.extend_from_slice(&[
        "--set",
        "train.max_nan_rollbacks=3",
        "--set",
        "train.checkpoint_every=2",
        "--resume",
        out.to_str().unwrap(),
    ]);
    ok(&run(&r));
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_trained_checkpoint_is_evaluated_like_a_baseline_at_any_n() {
    let out = tmp("eval-ckpt");
    let mut a = vec!["train", "--iterations", "2"];
    a.extend_from_slice(FAST);
    a.extend_from_slice(&["--out", out.to_str().unwrap()]);
    ok(&run(&a));
    let best = out.join("best.safetensors");
    for n in ["3", "5", "8"] {
        let e = tmp(&format!("eval-n{n}"));
        let s = ok(&run(&[
            "eval",
            "--config",
            "configs/ci-small.toml",
            "--policy",
            best.to_str().unwrap(),
            "--episodes",
            "1",
            "--set",
            &format!("env.num_uavs={n}"),
            "--set",
            "env.num_pois=36",
            "--out",
            e.to_str().unwrap(),
        ]));
        assert!(s.contains("fairness") && s.contains(" ± "), "{s}");
        let m: serde_json::Value =
            serde_json::from_slice(&std::fs::read(e.join("metrics.json")).unwrap()).unwrap();
        assert_eq!(
            m["episodes"][0]["energy_used_j"].as_array().unwrap().len(),
            n.parse::<usize>().unwrap()
        );
        let _ = std::fs::remove_dir_all(&e);
    }
    // The mlp encoder has fixed input sizes: another N is a clear error, not a panic.
    let mo = tmp("eval-mlp");
    let mut a = vec![
        "train",
        "--iterations",
        "2",
        "--arch",
        "mlp",
        "--pretrain",
        "off",
    ];
    a.extend_from_slice(FAST);
    a.extend_from_slice(&["--out", mo.to_str().unwrap()]);
    ok(&run(&a));
    let e = tmp("eval-mlp-n5");
    let o = run(&[
        "eval",
        "--config",
        "configs/ci-small.toml",
        "--policy",
        mo.join("best.safetensors").to_str().unwrap(),
        "--set",
        "env.num_uavs=5",
        "--out",
        e.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("transformer") && !err.contains("panicked"),
        "{err}"
    );
    // A truncated checkpoint is refused with a message.
    let bytes = std::fs::read(&best).unwrap();
    let cut = out.join("cut.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let o = run(&[
        "eval",
        "--config",
        "configs/ci-small.toml",
        "--policy",
        cut.to_str().unwrap(),
        "--out",
        e.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("cut.safetensors"));
    for d in [out, mo, e] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn bad_train_arguments_are_one_line_errors() {
    let out = tmp("bad-args");
    for (args, needle) in [
        (vec!["--algo", "a2c"], "a2c"),
        (vec!["--set", "train.ppo_clip=nan"], "train.ppo_clip"),
        (vec!["--set", "train.ppo_epochs=0"], "train.ppo_epochs"),
        (vec!["--set", "train.gae_lambda=1.5"], "train.gae_lambda"),
        (
            vec!["--set", "train.ppo_value_norm=3"],
            "train.ppo_value_norm",
        ),
        (
            vec!["--set", "train.pretanh_penalty=-1"],
            "train.pretanh_penalty",
        ),
        (
            vec!["--set", "train.reward_scaling=1"],
            "train.reward_scaling",
        ),
        (
            vec!["--set", "train.expert_astar_episodes=-1"],
            "train.expert_astar_episodes",
        ),
        (vec!["--set", "train.obs_norm=1"], "train.obs_norm"),
        (vec!["--set", "train.crr=1"], "train.crr"),
        (vec!["--set", "train.crr=\"yes\""], "train.crr"),
        (
            vec!["--set", "train.critic_nbr_actions=1"],
            "train.critic_nbr_actions",
        ),
        (vec!["--set", "train.n_step=0"], "train.n_step"),
        (vec!["--set", "train.n_step=65"], "train.n_step"),
        (
            vec!["--set", "train.bc_select_by_eval=2"],
            "train.bc_select_by_eval",
        ),
        (
            vec!["--set", "train.ppo_slot_baseline=1"],
            "train.ppo_slot_baseline",
        ),
        (
            vec!["--set", "train.ppo_slot_baseline=\"on\""],
            "train.ppo_slot_baseline",
        ),
        (
            vec!["--set", "train.anchor_decay_iters=-1"],
            "train.anchor_decay_iters",
        ),
        (
            vec!["--set", "train.anchor_decay_iters=0.5"],
            "train.anchor_decay_iters",
        ),
        (
            vec!["--set", "train.ppo_failed_target=1.5"],
            "train.ppo_failed_target",
        ),
        (
            vec!["--set", "train.ppo_failed_target=-0.1"],
            "train.ppo_failed_target",
        ),
        (
            vec!["--set", "train.ppo_failed_target=nan"],
            "train.ppo_failed_target",
        ),
        (
            vec!["--set", "train.ppo_failed_target=\"half\""],
            "train.ppo_failed_target",
        ),
        (
            vec!["--set", "train.ppo_lambda_lr=0"],
            "train.ppo_lambda_lr",
        ),
        (
            vec!["--set", "train.ppo_link_cost=-1"],
            "train.ppo_link_cost",
        ),
        (
            vec!["--set", "train.ppo_link_cost=nan"],
            "train.ppo_link_cost",
        ),
        (
            vec!["--set", "train.ppo_lambda_lr=inf"],
            "train.ppo_lambda_lr",
        ),
        (
            vec!["--set", "train.ppo_lambda_lr=nan"],
            "train.ppo_lambda_lr",
        ),
        (vec!["--set", "train.best_by=score"], "train.best_by"),
        (vec!["--set", "train.best_by=1"], "train.best_by"),
        (vec!["--set", "train.best_by=nan"], "train.best_by"),
        (
            vec!["--set", "train.best_max_failed=1.5"],
            "train.best_max_failed",
        ),
        (
            vec!["--set", "train.best_max_failed=-0.1"],
            "train.best_max_failed",
        ),
        (
            vec!["--set", "train.best_max_failed=nan"],
            "train.best_max_failed",
        ),
        (
            vec!["--set", "train.best_max_failed=\"half\""],
            "train.best_max_failed",
        ),
        (
            vec!["--set", "train.ppo_value_warmup_iters=-1"],
            "train.ppo_value_warmup_iters",
        ),
        (
            vec!["--set", "train.ppo_value_warmup_iters=nan"],
            "train.ppo_value_warmup_iters",
        ),
        (
            vec!["--set", "train.ppo_penalty_scale=-0.5"],
            "train.ppo_penalty_scale",
        ),
        (
            vec!["--set", "train.ppo_penalty_scale=nan"],
            "train.ppo_penalty_scale",
        ),
        (
            vec!["--set", "train.ppo_penalty_scale=\"low\""],
            "train.ppo_penalty_scale",
        ),
        (
            vec!["--set", "train.offpolicy_penalty_scale=-1"],
            "train.offpolicy_penalty_scale",
        ),
        (
            vec!["--set", "train.offpolicy_penalty_scale=inf"],
            "train.offpolicy_penalty_scale",
        ),
        (
            vec!["--set", "train.offpolicy_penalty_scale=true"],
            "train.offpolicy_penalty_scale",
        ),
        (
            vec!["--set", "train.offpolicy_rl_penalty_scale=nan"],
            "train.offpolicy_rl_penalty_scale",
        ),
        (
            vec!["--set", "train.offpolicy_rl_penalty_scale=-0.5"],
            "train.offpolicy_rl_penalty_scale",
        ),
        (
            vec!["--set", "train.offpolicy_rl_penalty_scale=\"one\""],
            "train.offpolicy_rl_penalty_scale",
        ),
        (
            vec!["--set", "train.link_shaping=nan"],
            "train.link_shaping",
        ),
        (vec!["--set", "train.link_shaping=-1"], "train.link_shaping"),
        (
            vec!["--set", "train.link_shaping=\"strong\""],
            "train.link_shaping",
        ),
        (vec!["--set", "train.link_margin=1.5"], "train.link_margin"),
        (vec!["--set", "train.link_margin=nan"], "train.link_margin"),
        (
            vec!["--set", "train.central_value=2"],
            "train.central_value",
        ),
        (
            vec!["--set", "train.central_value=yes"],
            "train.central_value",
        ),
        (
            vec!["--set", "train.bc_select_seed=1000001"],
            "train.bc_select_seed",
        ),
        (
            vec!["--set", "train.bc_select_seed=-3"],
            "train.bc_select_seed",
        ),
        (
            vec!["--set", "train.bc_select_seed=2.5"],
            "train.bc_select_seed",
        ),
        (
            vec!["--init", "/nonexistent/a.safetensors"],
            "/nonexistent/a.safetensors",
        ),
        (vec!["--arch", "cnn"], "cnn"),
        (vec!["--pretrain", "maybe"], "maybe"),
        (
            vec!["--set", "train.rollout_slots=7"],
            "train.rollout_slots",
        ),
        (vec!["--set", "train.gamma=1.5"], "train.gamma"),
        // Used to panic with "capacity overflow" while sizing the env batch.
        (vec!["--envs", "18446744073709551615"], "--envs"),
        // Used to fail only after OUT/config.toml was written.
        (
            vec!["--algo", "ddpg", "--set", "train.replay_bytes=100"],
            "train.replay_bytes",
        ),
    ] {
        let mut a = vec![
            "train",
            "--config",
            "configs/ci-small.toml",
            "--iterations",
            "1",
            "--out",
            out.to_str().unwrap(),
        ];
        a.extend_from_slice(&args);
        let o = run(&a);
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains(needle) && !e.contains("panicked"), "{e}");
        assert!(!out.exists(), "{args:?} wrote into --out");
    }
    let o = run(&[
        "train",
        "--config",
        "configs/ci-small.toml",
        "--resume",
        "/nonexistent/run",
    ]);
    assert_eq!(o.status.code(), Some(2));
    // --resume on a directory that is not a run (or does not exist) creates nothing there.
    let not_run = tmp("not-a-run");
    std::fs::create_dir_all(&not_run).unwrap();
    std::fs::write(not_run.join("notes.txt"), "x").unwrap();
    let missing = not_run.join("missing");
    for dir in [&not_run, &missing] {
        let o = run(&[
            "train",
            "--config",
            "configs/ci-small.toml",
            "--resume",
            dir.to_str().unwrap(),
        ]);
        assert_eq!(o.status.code(), Some(2));
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(
            e.contains("not a training run") && !e.contains("panicked"),
            "{e}"
        );
    }
    let left: Vec<_> = std::fs::read_dir(&not_run)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(left, vec![std::ffi::OsString::from("notes.txt")]);
    let _ = std::fs::remove_dir_all(&not_run);
}

#[test]
fn bench_train_prints_json() {
    // (algo, agents per update): DDPG a replay batch (FAST has none: the default 128 slots x 3
    // UAVs), PPO a minibatch (4 envs x 16 slots / 4 minibatches x 3 UAVs).
    for (algo, agents) in [("ddpg", 384), ("ppo", 48)] {
        let o = run(&[
            "bench",
            "train",
            "--backend",
            "cpu",
            "--config",
            "configs/ci-small.toml",
            "--envs",
            "4",
            "--steps",
            "32",
            "--json",
            "--algo",
            algo,
        ]);
        let v: serde_json::Value = serde_json::from_str(ok(&o).trim()).unwrap();
        assert_eq!(v["bench"], "train");
        assert_eq!(v["algo"], algo);
        assert_eq!(v["iterations"], 2);
        assert_eq!(v["agents_per_update"], agents);
        assert!(v["env_steps_per_s"].as_f64().unwrap() > 0.0);
        assert!(v["updates_per_s"].as_f64().unwrap() > 0.0);
        assert_eq!(v["update_device"], "cpu");
        assert!(
            v["learner_updates_per_s"].as_f64().unwrap() >= v["updates_per_s"].as_f64().unwrap()
        );
        assert!(v["update_readbacks_per_update"].is_null(), "{v}");
        // The breakdown: every phase, then `other`, within the loop's wall time; the learner's
        // passes and the rollout's env step took time.
        let phases = v["phases"].as_array().unwrap();
        let names: Vec<&str> = phases
            .iter()
            .map(|p| p["phase"].as_str().unwrap())
            .collect();
        assert_eq!(
            names,
            [
                "rollout_env",
                "rollout_actor",
                "learner_forward",
                "learner_backward",
                "learner_fused",
                "optimiser",
                "advantage",
                "minibatch",
                "evaluation",
                "io",
                "other"
            ]
        );
        let secs = |name: &str| {
            phases[names.iter().position(|n| *n == name).unwrap()]["seconds"]
                .as_f64()
                .unwrap()
        };
        // The rollout is broken down for every algorithm, the update for PPO (the default);
        // the other algorithms' updates count as `other`.
        let timed: &[&str] = if algo == "ppo" {
            &[
                "rollout_env",
                "learner_forward",
                "learner_fused",
                "optimiser",
            ]
        } else {
            &["rollout_env", "rollout_actor"]
        };
        for name in timed {
            assert!(secs(name) > 0.0, "{name}: {v}");
        }
        let total: f64 = phases.iter().map(|p| p["share"].as_f64().unwrap()).sum();
        assert!(total <= 1.0 + 1e-9, "shares sum to {total}: {v}");
    }
    // `bench train` runs `train`'s default algorithm, PPO, and prints the table without --json.
    let o = run(&[
        "bench",
        "train",
        "--backend",
        "cpu",
        "--config",
        "configs/ci-small.toml",
        "--envs",
        "4",
        "--steps",
        "16",
    ]);
    let text = ok(&o);
    assert!(text.contains(", ppo)"), "{text}");
    assert!(text.contains("learner_backward"), "{text}");
    let o = run(&["bench", "train", "--algo", "a2c", "--envs", "4"]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn an_anchored_td3_run_logs_the_anchor_loss_has_distinct_twin_critics_and_resumes_exactly() {
    let args = |out: &Path, iters: &str, resume: bool| {
        train_args("td3", iters, &["train.anchor_weight=1.0"], out, resume)
    };
    let full = tmp("anchor-full");
    ok(&bin().args(args(&full, "6", false)).output().unwrap());
    let part = tmp("anchor-part");
    ok(&bin().args(args(&part, "2", false)).output().unwrap());
    ok(&bin().args(args(&part, "6", true)).output().unwrap());
    let (a, b) = (log_lines(&full), log_lines(&part));
    assert_eq!(without_time(&a), without_time(&b), "resumed log differs");
    // The anchor term is logged once the actor learns (actor_delay_iters = 1), and it is not
    // identically zero: the actor has moved away from the pre-trained one.
    let anchor: Vec<f64> = a
        .iter()
        .filter_map(|l| l["losses/anchor"].as_f64())
        .collect();
    assert!(!anchor.is_empty(), "no losses/anchor in the log");
    assert!(anchor.iter().all(|v| v.is_finite()) && anchor.iter().any(|&v| v > 0.0));
    // TD3's twin critics are pre-trained each from its own initialisation: they differ (a copy
    // would stay equal through RL and make min(Q1, Q2) = Q1).
    let rl: Vec<&serde_json::Value> = a.iter().filter(|l| l["phase"] == "rl").collect();
    assert!(rl
        .iter()
        .all(|l| l["losses/critic"].as_f64() != l["losses/critic2"].as_f64()));
    for d in [full, part] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// Two 6-iteration runs of `algo` with `sets` and one resumed from 2 to 6 give the same log
/// (apart from `time/*`): the first run's directory and log; the others are removed.
fn deterministic_and_resumes_exactly(
    name: &str,
    algo: &str,
    sets: &[&str],
) -> (std::path::PathBuf, Vec<serde_json::Value>) {
    let args = |out: &Path, iters: &str, resume: bool| train_args(algo, iters, sets, out, resume);
    let (full, again, part) = (
        tmp(&format!("{name}-full")),
        tmp(&format!("{name}-again")),
        tmp(&format!("{name}-part")),
    );
    ok(&bin().args(args(&full, "6", false)).output().unwrap());
    ok(&bin().args(args(&again, "6", false)).output().unwrap());
    ok(&bin().args(args(&part, "2", false)).output().unwrap());
    ok(&bin().args(args(&part, "6", true)).output().unwrap());
    let (a, b, c) = (log_lines(&full), log_lines(&again), log_lines(&part));
    assert_eq!(
        without_time(&a),
        without_time(&b),
        "{name}: same seed, different log"
    );
    assert_eq!(
        without_time(&a),
        without_time(&c),
        "{name}: resumed log differs"
    );
    for d in [again, part] {
        let _ = std::fs::remove_dir_all(d);
    }
    (full, a)
}

#[test]
fn a_crr_ddpg_run_is_deterministic_logs_its_filter_and_resumes_exactly() {
    let (full, a) = deterministic_and_resumes_exactly("crr", "ddpg", &["train.crr=true"]);
    // The filter keeps a share of each batch strictly between none and all, and its regression
    // loss is logged beside it.
    let kept: Vec<f64> = a
        .iter()
        .filter_map(|l| l["losses/crr_kept"].as_f64())
        .collect();
    assert!(!kept.is_empty(), "no losses/crr_kept in the log");
    assert!(kept.iter().all(|&k| k > 0.0 && k < 1.0), "{kept:?}");
    assert!(a
        .iter()
        .filter(|l| l["losses/crr_kept"].is_number())
        .all(|l| l["losses/anchor"]
            .as_f64()
            .is_some_and(|v| v.is_finite() && v >= 0.0)));
    let _ = std::fs::remove_dir_all(full);
}

#[test]
fn a_td3_run_whose_critics_read_their_neighbours_actions_is_deterministic_and_resumes_exactly() {
    // `train.critic_nbr_actions` (MADDPG's critic input): TD3 covers both critics.
    let (full, a) =
        deterministic_and_resumes_exactly("nbr", "td3", &["train.critic_nbr_actions=true"]);
    let plain = tmp("nbr-plain");
    ok(&bin()
        .args(train_args("td3", "6", &[], &plain, false))
        .output()
        .unwrap());
    assert_ne!(
        without_time(&a),
        without_time(&log_lines(&plain)),
        "the key changed nothing"
    );
    // Both critics' (and their targets') neighbour tokens have 7 features, the actor's 5.
    let (t, _) =
        acp_gpu::nn::checkpoint::read_tensors(&full.join("checkpoints/iter-000006.safetensors"))
            .unwrap();
    for (name, cols) in [
        ("critic.enc.uav.k.weight", 7),
        ("critic2.enc.uav.v.weight", 7),
        ("critic_target.enc.uav.k.weight", 7),
        ("actor.enc.uav.k.weight", 5),
    ] {
        assert_eq!(t.get(name).map(|x| x.0[1]), Some(cols), "{name}");
    }
    let cfg = std::fs::read_to_string(full.join("config.toml")).unwrap();
    assert!(cfg.contains("critic_nbr_actions = true"), "{cfg}");
    // `--init` from it into plain critics: a one-line error naming the key, nothing written.
    let init = tmp("nbr-init");
    let mut a = train_args("td3", "2", &[], &init, false);
    a.extend(
        [
            "--init",
            full.join("checkpoints/iter-000006.safetensors")
                .to_str()
                .unwrap(),
        ]
        .map(String::from),
    );
    let o = bin().args(&a).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.trim().lines().count() == 1 && err.contains("train.critic_nbr_actions"),
        "{err}"
    );
    assert!(!init.exists(), "--init's refusal wrote {}", init.display());
    for d in [full, plain] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// A 4-iteration `train` on the FAST sizes with `sets` and `extra` arguments: the `[train]`
/// table of its OUT/config.toml, its stderr and OUT (the caller removes it).
fn four_iterations(
    name: &str,
    algo: &str,
    sets: &[&str],
    extra: &[&str],
) -> (toml::Table, String, std::path::PathBuf) {
    let out = tmp(name);
    let mut a = train_args(algo, "4", sets, &out, false);
    a.extend(extra.iter().map(|s| s.to_string()));
    let o = bin().args(&a).output().unwrap();
    ok(&o);
    let text = std::fs::read_to_string(out.join("config.toml")).unwrap();
    let mut cfg: toml::Table = toml::from_str(&text).unwrap();
    let train = cfg.remove("train").unwrap().as_table().unwrap().clone();
    (train, String::from_utf8_lossy(&o.stderr).to_string(), out)
}

#[test]
fn sac_anchors_to_its_start_by_default_and_the_key_overrides_it() {
    // `train.anchor_weight`: 4 for SAC with a start to anchor to, 0 otherwise (the preset,
    // configs/algo/sac.toml); the weight used is written to OUT/config.toml (what a resume is
    // checked against).
    let run = |name: &str, algo: &str, sets: &[&str], extra: &[&str]| {
        let (train, stderr, out) = four_iterations(name, algo, sets, extra);
        let w = train["anchor_weight"].as_float().unwrap();
        let anchor = log_lines(&out)
            .iter()
            .filter_map(|l| l["losses/anchor"].as_f64())
            .fold(0.0, f64::max);
        let _ = std::fs::remove_dir_all(&out);
        (w, anchor, stderr)
    };
    let (w, anchor, _) = run("sac-anchor-default", "sac", &[], &[]);
    assert_eq!(w, 4.0);
    assert!(anchor > 0.0, "SAC's default logs no anchor loss");
    let (w, anchor, _) = run("sac-anchor-off", "sac", &["train.anchor_weight=0"], &[]);
    assert_eq!((w, anchor), (0.0, 0.0));
    let (w, _, _) = run("sac-anchor-2", "sac", &["train.anchor_weight=2"], &[]);
    assert_eq!(w, 2.0);
    // (DDPG's `losses/anchor` is TD3+BC's BC term, its default.)
    let (w, _, _) = run("ddpg-anchor-default", "ddpg", &[], &[]);
    assert_eq!(w, 0.0);
    // Nothing to anchor to without pre-training: 0, and no note about it.
    let (w, _, stderr) = run("sac-anchor-nopre", "sac", &[], &["--pretrain", "off"]);
    assert_eq!(w, 0.0);
    assert!(!stderr.contains("anchor"), "{stderr}");
}

/// The tensors of OUT's checkpoint at iteration 4 whose names start with one of `prefixes`
/// (at least one); OUT is removed.
fn tensors_at_4(out: &std::path::Path, prefixes: &[&str]) -> acp_gpu::nn::checkpoint::TensorMap {
    let path = out.join("checkpoints/iter-000004.safetensors");
    let (tensors, _) = acp_gpu::nn::checkpoint::read_tensors(&path).unwrap();
    let picked: acp_gpu::nn::checkpoint::TensorMap = tensors
        .into_iter()
        .filter(|(name, _)| prefixes.iter().any(|p| name.starts_with(p)))
        .collect();
    assert!(!picked.is_empty(), "no {prefixes:?} tensors");
    let _ = std::fs::remove_dir_all(out);
    picked
}

#[test]
fn td3_fine_tunes_its_local_critic_at_the_recipes_actor_rate_and_the_key_overrides_it() {
    // `train.actor_lr`: 1e-4 for every algorithm's preset (TD3's with its centralised critic
    // included); TD3's local critic fine-tunes at 3e-5 with the recipe
    // configs/recipes/td3-local-critic.toml (here as --set, the FAST runs' --config is
    // ci-small's). The rate used is written to OUT/config.toml, and the actor trains at it:
    // another rate moves the actor elsewhere.
    let run = |name: &str, algo: &str, sets: &[&str], extra: &[&str]| {
        let (train, _, out) = four_iterations(name, algo, sets, extra);
        let lr = train["actor_lr"].as_float().unwrap();
        (lr, tensors_at_4(&out, &["actor."]))
    };
    let text = std::fs::read_to_string("configs/recipes/td3-local-critic.toml").unwrap();
    let recipe: toml::Table = toml::from_str(&text).unwrap();
    let recipe: Vec<String> = recipe["train"]
        .as_table()
        .unwrap()
        .iter()
        .map(|(k, v)| format!("train.{k}={v}"))
        .collect();
    let recipe: Vec<&str> = recipe.iter().map(String::as_str).collect();
    let (fine, plain) = (3e-5, 1e-4);
    let (lr, local_fine) = run("td3-alr-recipe", "td3", &recipe, &[]);
    assert_eq!(lr, fine);
    let local = "train.central_value=false";
    let (lr, local_plain) = run("td3-alr-local", "td3", &[local], &[]);
    assert_eq!(lr, plain, "the local critic alone keeps the preset's rate");
    assert!(
        local_fine != local_plain,
        "the actor's rate changes nothing"
    );
    let set = format!("train.actor_lr={plain:e}");
    let (lr, same) = run("td3-alr-set", "td3", &[local, &set], &[]);
    assert_eq!(lr, plain);
    assert!(
        local_plain == same,
        "the preset's rate is not the run at {plain:e}"
    );
    // TD3's default (the centralised critic) and a start-less run: the plain rate.
    let (lr, _) = run("td3-alr-default", "td3", &[], &[]);
    assert_eq!(lr, plain, "td3's default");
    let (lr, _) = run("td3-alr-nopre", "td3", &[local], &["--pretrain", "off"]);
    assert_eq!(lr, plain, "--pretrain off");
    for algo in ["ddpg", "sac", "trpo", "ppo"] {
        let (lr, _) = run(&format!("{algo}-alr-default"), algo, &[], &[]);
        assert_eq!(lr, plain, "{algo}");
    }
}

#[test]
fn ddpg_and_td3_fine_tune_with_central_critics_by_default_and_the_key_overrides_it() {
    // `train.central_value`: on for DDPG and TD3 with a start to fine-tune, off otherwise (their
    // presets, configs/algo/); the value used is written to OUT/config.toml, and the critics learn with it:
    // the default run is the run that sets it, and the local critic moves elsewhere.
    let run = |name: &str, algo: &str, sets: &[&str], extra: &[&str]| {
        let (train, _, out) = four_iterations(name, algo, sets, extra);
        let central = train["central_value"].as_bool().unwrap();
        (
            central,
            tensors_at_4(&out, &["critic.", "critic2.", "value."]),
        )
    };
    for algo in ["ddpg", "td3"] {
        let (central, default) = run(&format!("{algo}-cv-default"), algo, &[], &[]);
        assert!(central, "{algo}");
        let on = ["train.central_value=true"];
        let (central, same) = run(&format!("{algo}-cv-on"), algo, &on, &[]);
        assert!(central, "{algo}");
        assert!(
            default == same,
            "{algo}: the default is not the central critic"
        );
        let off = ["train.central_value=false"];
        let (central, local) = run(&format!("{algo}-cv-off"), algo, &off, &[]);
        assert!(!central, "{algo}");
        assert!(
            default != local,
            "{algo}: the critic's view changes nothing"
        );
        // From scratch there is nothing to fine-tune: the paper's local critic.
        let (central, _) = run(
            &format!("{algo}-cv-nopre"),
            algo,
            &[],
            &["--pretrain", "off"],
        );
        assert!(!central, "{algo} --pretrain off");
    }
    for algo in ["sac", "ppo"] {
        assert!(
            !run(&format!("{algo}-cv-default"), algo, &[], &[]).0,
            "{algo}"
        );
    }
}

#[test]
fn a_resume_with_other_arguments_names_what_differs_and_changes_nothing() {
    // A run made at the actor rate 3e-5 (TD3's default from 2026-12-17 to 2026-12-24), resumed
    // without the `--set`: the error names the key with both values; another seed names `seed`.
    let out = tmp("resume-names-key");
    ok(&bin()
        .args(train_args(
            "td3",
            "4",
            &["train.actor_lr=3e-5"],
            &out,
            false,
        ))
        .output()
        .unwrap());
    let before = std::fs::read(out.join("checkpoints/iter-000004.safetensors")).unwrap();
    let o = bin()
        .args(train_args("td3", "8", &[], &out, true))
        .output()
        .unwrap();
    assert_user_error(&o, "`train.actor_lr` (now 0.0001, the run's 0.00003)");
    let mut a = train_args("td3", "8", &["train.actor_lr=3e-5"], &out, true);
    a.extend(["--seed", "7"].map(String::from));
    let o = bin().args(&a).output().unwrap();
    assert_user_error(&o, "`seed` (now 7, the run's 0)");
    let after = std::fs::read(out.join("checkpoints/iter-000004.safetensors")).unwrap();
    assert!(before == after, "a refused resume changed the checkpoint");
    assert!(!out.join("checkpoints/iter-000008.safetensors").exists());
    // A run stopped before its first checkpoint (none left) is refused the same way.
    for f in std::fs::read_dir(out.join("checkpoints")).unwrap() {
        std::fs::remove_file(f.unwrap().path()).unwrap();
    }
    let o = bin()
        .args(train_args("td3", "8", &[], &out, true))
        .output()
        .unwrap();
    assert_user_error(&o, "no checkpoint yet");
    assert_user_error(&o, "`train.actor_lr` (now 0.0001, the run's 0.00003)");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn reward_scaling_and_obs_norm_move_change_the_updates_and_resume_exactly() {
    for (key, chart, tag) in [
        ("train.reward_scaling=true", "charts/reward_scale", "rs"),
        ("train.obs_norm=true", "charts/obs_norm_mean_std", "on"),
    ] {
        normalisation_moves_changes_the_updates_and_resumes_exactly(key, chart, tag);
    }
}

fn normalisation_moves_changes_the_updates_and_resumes_exactly(key: &str, chart: &str, tag: &str) {
    for algo in ["ddpg", "ppo"] {
        let sets = [key, "train.ppo_anneal_lr=false"];
        let full = tmp(&format!("{tag}-full-{algo}"));
        ok(&bin()
            .args(train_args(algo, "6", &sets, &full, false))
            .output()
            .unwrap());
        let a = log_lines(&full);
        let f: Vec<f64> = a.iter().filter_map(|l| l[chart].as_f64()).collect();
        assert_eq!(f.len(), 6, "{algo}: no {chart} per iteration");
        assert!(f.iter().all(|&x| x > 0.0 && x.is_finite()), "{algo}: {f:?}");
        assert!(
            f.windows(2).any(|w| w[0] != w[1]),
            "{algo}: never moved {f:?}"
        );
        // The learner sees other rewards: its losses differ from an unscaled run's.
        let plain = tmp(&format!("{tag}-plain-{algo}"));
        let ps = ["train.ppo_anneal_lr=false"];
        ok(&bin()
            .args(train_args(algo, "6", &ps, &plain, false))
            .output()
            .unwrap());
        let key = if algo == "ddpg" {
            "losses/critic"
        } else {
            "losses/value"
        };
        let losses = |l: &[serde_json::Value]| -> Vec<f64> {
            l.iter().filter_map(|x| x[key].as_f64()).collect()
        };
        let p = log_lines(&plain);
        assert!(!losses(&a).is_empty(), "{algo}: no {key}");
        assert_ne!(losses(&a), losses(&p), "{algo}: {key} changed nothing");
        // Stopped at 2, resumed to 6: the statistics come back from the checkpoint.
        let part = tmp(&format!("{tag}-part-{algo}"));
        ok(&bin()
            .args(train_args(algo, "2", &sets, &part, false))
            .output()
            .unwrap());
        ok(&bin()
            .args(train_args(algo, "6", &sets, &part, true))
            .output()
            .unwrap());
        assert_eq!(
            without_time(&a),
            without_time(&log_lines(&part)),
            "{algo}: {key}: resumed log differs"
        );
        if tag == "on" {
            // Frozen at evaluation: the saved actor reads raw observations, and `eval` of the
            // final checkpoint (FAST: 2 episodes from 1 000 000) repeats the trainer's last
            // evaluation.
            let ck = std::fs::read_dir(full.join("checkpoints"))
                .unwrap()
                .flatten()
                .map(|e| e.path())
                .find(|p| p.extension().is_some_and(|x| x == "safetensors"))
                .unwrap();
            let ev = tmp(&format!("{tag}-eval-{algo}"));
            let m = trainer_eval_seeds_metrics(&ck, &ev);
            let last_eval = a
                .iter()
                .rev()
                .find(|l| l.get("charts/eval_return").is_some())
                .unwrap();
            // The trainer logs the failed fraction and the lost-link count of its evaluation
            // too: the same as `eval` reports for the same actor and seeds.
            for (key, field) in [
                ("charts/eval_return", "return"),
                ("charts/eval_failed", "failed"),
                ("charts/eval_lost", "lost"),
            ] {
                let last = last_eval[key].as_f64().unwrap();
                let x = m["mean"][field].as_f64().unwrap();
                assert_eq!(
                    x as f32, last as f32,
                    "{algo}: {key}: eval {x} vs trainer {last}"
                );
            }
            let _ = std::fs::remove_dir_all(ev);
        }
        // Resuming with the key flipped is refused (exit 2), the run left as it was.
        let o = bin()
            .args(train_args(
                algo,
                "8",
                &["train.ppo_anneal_lr=false"],
                &part,
                true,
            ))
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2), "{algo}: {key}: flipped resume");
        for d in [full, plain, part] {
            let _ = std::fs::remove_dir_all(d);
        }
    }
}

#[test]
fn a_ppo_run_is_deterministic_resumes_exactly_with_its_value_statistics_and_inits_from_a_checkpoint(
) {
    // Learning-rate annealing runs over --iterations, so a run stopped at 2 of 6 and one
    // started for 2 differ; the stop-and-resume part turns it off (a Ctrl-C'd run resumed with
    // its own --iterations keeps its schedule).
    let args = |out: &Path, iters: &str, resume: bool| {
        train_args("ppo", iters, &["train.ppo_anneal_lr=false"], out, resume)
    };
    // Same seed, same backend: the same log, value statistics and annealed rates included.
    let annealed = |out: &Path| train_args("ppo", "6", &[], out, false);
    let one = tmp("ppo-one");
    ok(&bin().args(annealed(&one)).output().unwrap());
    let again = tmp("ppo-again");
    ok(&bin().args(annealed(&again)).output().unwrap());
    let (a1, b1) = (log_lines(&one), log_lines(&again));
    assert_eq!(
        without_time(&a1),
        without_time(&b1),
        "same seed, different log"
    );
    // And the same files, byte for byte (the checkpoint header's keys are sorted).
    let files = |d: &Path| {
        let mut v: Vec<_> = std::fs::read_dir(d.join("checkpoints"))
            .unwrap()
            .flatten()
            .map(|e| format!("checkpoints/{}", e.file_name().to_string_lossy()))
            .collect();
        v.sort();
        v.push("best.safetensors".into());
        v
    };
    assert_eq!(files(&one), files(&again));
    for f in files(&one) {
        let same = std::fs::read(one.join(&f)).unwrap() == std::fs::read(again.join(&f)).unwrap();
        assert!(same, "same seed, different {f}");
    }
    let lrs: Vec<f64> = a1
        .iter()
        .filter_map(|l| l["charts/learning_rate"].as_f64())
        .collect();
    assert!(lrs.windows(2).all(|w| w[1] < w[0]), "not annealed: {lrs:?}");
    let full = tmp("ppo-full");
    ok(&bin().args(args(&full, "6", false)).output().unwrap());
    let a = log_lines(&full);
    // Stopped after 2 iterations, resumed to 6: the same log as the uninterrupted run. The
    // value normalisation moves every iteration, so a resume that lost it would differ.
    let part = tmp("ppo-part");
    ok(&bin().args(args(&part, "2", false)).output().unwrap());
    ok(&bin().args(args(&part, "6", true)).output().unwrap());
    let c = log_lines(&part);
    assert_eq!(without_time(&a), without_time(&c), "resumed log differs");
    let stds: Vec<f64> = a
        .iter()
        .filter_map(|l| l["charts/value_norm_std"].as_f64())
        .collect();
    assert_eq!(stds.len(), 6);
    assert!(
        stds.windows(2).any(|w| w[0] != w[1]),
        "value statistics never moved: {stds:?}"
    );
    for key in [
        "losses/policy",
        "losses/value",
        "losses/approx_kl",
        "losses/clipfrac",
    ] {
        assert!(a.iter().any(|l| l[key].is_number()), "no {key} in the log");
    }
    // --init from the run's last checkpoint (actor + value function): no pre-training, the
    // first log line is the loaded actor's evaluation, equal to the final one of the run it
    // came from (same actor, same evaluation seeds).
    let ck = std::fs::read_dir(full.join("checkpoints"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "safetensors"))
        .unwrap();
    let init = tmp("ppo-init");
    let mut ia = args(&init, "2", false);
    ia.push("--init".into());
    ia.push(ck.to_str().unwrap().into());
    let o = bin().args(&ia).output().unwrap();
    ok(&o);
    assert!(String::from_utf8_lossy(&o.stderr).contains("loaded actor, value"));
    let il = log_lines(&init);
    assert_eq!(il[0]["phase"], "init");
    assert!(!il.iter().any(|l| l["phase"] == "pretrain"));
    // The same actor on the trainer's evaluation seeds (FAST: 2 episodes from 1 000 000).
    let ev = tmp("ppo-init-eval");
    let m = trainer_eval_seeds_metrics(&ck, &ev);
    // metrics.json prints the f32 shortest, the log its f64 widening: equal as f32.
    let (x, y) = (
        m["mean"]["acs"].as_f64().unwrap(),
        il[0]["charts/eval_acs"].as_f64().unwrap(),
    );
    assert_eq!(x as f32, y as f32, "{x} vs {y}");
    // An actor of another architecture is refused in one line, before anything is written.
    let bad = tmp("ppo-init-bad");
    let mut ba = args(&bad, "2", false);
    ba.extend(["--arch", "mlp", "--init", ck.to_str().unwrap()].map(String::from));
    let o = bin().args(&ba).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--init"));
    for d in [one, full, again, part, init, ev, bad] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn the_best_dagger_round_is_kept_and_the_evaluated_start_is_the_first_best_actor() {
    // Three DAgger rounds judged on the trainer's evaluation episodes (`bc_select_seed =
    // eval_seed`; the default judges on episodes of their own,
    // `the_clone_pick_can_judge_on_episodes_of_its_own`); no RL evaluation in 2 iterations.
    let out = tmp("select-by-eval");
    let sets = [
        "train.bc_dagger_rounds=3",
        "train.bc_select_by_eval=true",
        "train.bc_select_seed=1000000",
        "train.eval_every=16",
    ];
    ok(&bin()
        .args(train_args("ppo", "2", &sets, &out, false))
        .output()
        .unwrap());
    let lines = log_lines(&out);
    let rounds: Vec<(u64, f64, f64)> = lines
        .iter()
        .filter_map(|l| {
            Some((
                l["charts/clone_round"].as_u64()?,
                l["charts/clone_acs"].as_f64()?,
                l["charts/clone_fairness"].as_f64()?,
            ))
        })
        .collect();
    assert_eq!(
        rounds.iter().map(|r| r.0).collect::<Vec<_>>(),
        vec![0, 1, 2, 3]
    );
    let best = rounds
        .iter()
        .fold(None::<(u64, f64, f64)>, |b, &r| match b {
            Some(b) if (b.1 as f32) * (b.2 as f32) >= (r.1 as f32) * (r.2 as f32) => Some(b),
            _ => Some(r),
        })
        .unwrap();
    let start = lines
        .iter()
        .find(|l| l["phase"] == "pretrain" && l["charts/eval_acs"].is_number())
        .unwrap();
    assert_eq!(
        start["charts/eval_acs"].as_f64().unwrap(),
        best.1,
        "{rounds:?}"
    );
    assert_eq!(start["charts/eval_fairness"].as_f64().unwrap(), best.2);
    // best.safetensors is the pre-trained actor (no RL evaluation ran): `eval` repeats it.
    assert!(!lines
        .iter()
        .any(|l| l["phase"] == "rl" && l["charts/eval_acs"].is_number()));
    let ev = tmp("select-by-eval-eval");
    let m = trainer_eval_seeds_metrics(&out.join("best.safetensors"), &ev);
    assert_eq!(m["mean"]["acs"].as_f64().unwrap() as f32, best.1 as f32);
    for d in [out, ev] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn best_by_return_keeps_the_evaluation_with_the_best_return() {
    // Seed 2, 8 PPO iterations on the FAST sizes: the best return (the evaluation after
    // iteration 3) and the best ACS x fairness (after 1) are different evaluations, so the two
    // picks must differ.
    let (by_ret, by_score) = (tmp("best-by-return"), tmp("best-by-score"));
    for (d, sets) in [(&by_ret, vec!["train.best_by=return"]), (&by_score, vec![])] {
        let mut a = train_args("ppo", "8", &sets, d, false);
        a.extend(["--seed".into(), "2".into()]);
        ok(&bin().args(&a).output().unwrap());
    }
    // The pick does not change training: the same log lines.
    let lines = log_lines(&by_ret);
    assert_eq!(without_time(&lines), without_time(&log_lines(&by_score)));
    // Candidates: the evaluated start, then every RL evaluation; a later one replaces the kept
    // one only when strictly better.
    let evals: Vec<(f32, f32)> = lines
        .iter()
        .filter_map(|l| {
            let (a, f, r) = (
                l["charts/eval_acs"].as_f64()? as f32,
                l["charts/eval_fairness"].as_f64()? as f32,
                l["charts/eval_return"].as_f64()? as f32,
            );
            Some((r, a * f))
        })
        .collect();
    assert!(evals.len() >= 5, "{evals:?}");
    let argmax = |key: fn(&(f32, f32)) -> f32| {
        let mut best = 0;
        for (i, e) in evals.iter().enumerate() {
            if key(e) > key(&evals[best]) {
                best = i;
            }
        }
        best
    };
    let (i_ret, i_score) = (argmax(|e| e.0), argmax(|e| e.1));
    assert_ne!(
        i_ret, i_score,
        "the scenario no longer tells the picks apart: {evals:?}"
    );
    for (d, i, tag) in [(&by_ret, i_ret, "ret"), (&by_score, i_score, "score")] {
        let ev = tmp(&format!("best-by-{tag}-eval"));
        let m = trainer_eval_seeds_metrics(&d.join("best.safetensors"), &ev);
        let (r, a, f) = (
            m["mean"]["return"].as_f64().unwrap() as f32,
            m["mean"]["acs"].as_f64().unwrap() as f32,
            m["mean"]["fairness"].as_f64().unwrap() as f32,
        );
        assert_eq!((r, a * f), evals[i], "{tag}: {evals:?}");
        let _ = std::fs::remove_dir_all(ev);
    }
    // The key is written only when it is not the default.
    let text = |d: &Path| std::fs::read_to_string(d.join("config.toml")).unwrap();
    assert!(text(&by_ret).contains("best_by = \"return\""));
    assert!(!text(&by_score).contains("best_by"));
    for d in [by_ret, by_score] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// `train.best_max_failed`: an evaluation whose failed fraction is within the limit beats every
/// one above it; on the same side the better score wins. The limit is taken from the free run's
/// own evaluations (their lowest failed fraction), so the two picks must differ; the pick does
/// not change training, and a run resumed halfway keeps the same `best.safetensors`.
#[test]
fn best_max_failed_keeps_the_best_evaluation_within_the_limit_and_resumes_exactly() {
    let (free, lim, part) = (tmp("maxfail-free"), tmp("maxfail-lim"), tmp("maxfail-part"));
    // At a 64 m link range some of 8 evaluation episodes fail and some do not (without the
    // safety layer, which keeps them all). Without annealing, so a run stopped at 4 of 8
    // iterations resumes to the same rates.
    const SCENE: [&str; 4] = [
        "train.safety=false",
        "env.comm_range_m=64",
        "train.eval_episodes=8",
        "train.ppo_anneal_lr=false",
    ];
    let run = |d: &Path, iters: &str, extra: &[&str], resume: bool| {
        let sets: Vec<&str> = SCENE.iter().chain(extra).copied().collect();
        let mut a = train_args("ppo", iters, &sets, d, resume);
        a.extend(["--seed".into(), "1".into()]);
        ok(&bin().args(&a).output().unwrap());
    };
    run(&free, "8", &[], false);
    // (return, ACS x fairness, failed) of the evaluated start and every RL evaluation.
    let evals: Vec<(f32, f32, f32)> = log_lines(&free)
        .iter()
        .filter_map(|l| {
            let g = |k: &str| l[k].as_f64().map(|v| v as f32);
            Some((
                g("charts/eval_return")?,
                g("charts/eval_acs")? * g("charts/eval_fairness")?,
                g("charts/eval_failed")?,
            ))
        })
        .collect();
    assert!(evals.len() >= 5, "{evals:?}");
    let limit = evals.iter().map(|e| e.2).fold(f32::INFINITY, f32::min);
    // The first strict maximum of the score among the candidates `ok` admits.
    let argmax = |ok: &dyn Fn(&(f32, f32, f32)) -> bool| {
        let mut best: Option<usize> = None;
        for (i, e) in evals.iter().enumerate() {
            if ok(e) && best.is_none_or(|b| e.1 > evals[b].1) {
                best = Some(i);
            }
        }
        best.unwrap()
    };
    let (i_free, i_lim) = (argmax(&|_| true), argmax(&|e| e.2 <= limit));
    assert_ne!(
        i_free, i_lim,
        "the scenario no longer tells the picks apart: {evals:?}"
    );
    let key = format!("train.best_max_failed={limit}");
    run(&lim, "8", &[&key], false);
    run(&part, "4", &[&key], false);
    run(&part, "8", &[&key], true);
    assert_eq!(
        without_time(&log_lines(&lim)),
        without_time(&log_lines(&free))
    );
    assert_eq!(
        without_time(&log_lines(&part)),
        without_time(&log_lines(&free))
    );
    for (d, i, tag) in [(&free, i_free, "free"), (&lim, i_lim, "lim")] {
        let ev = tmp(&format!("maxfail-{tag}-eval"));
        let policy = d.join("best.safetensors");
        let mut e: Vec<&str> = vec!["eval", "--config", "configs/ci-small.toml"];
        e.extend(["--set", SCENE[1], "--policy", policy.to_str().unwrap()]);
        e.extend(["--episodes", "8", "--seed", "1000000", "--no-trajectory"]);
        e.extend(["--out", ev.to_str().unwrap()]);
        ok(&bin().args(&e).output().unwrap());
        let m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(ev.join("metrics.json")).unwrap())
                .unwrap();
        let g = |k: &str| m["mean"][k].as_f64().unwrap() as f32;
        assert_eq!(
            (g("return"), g("acs") * g("fairness"), g("failed")),
            evals[i],
            "{tag}: {evals:?}"
        );
        let _ = std::fs::remove_dir_all(ev);
    }
    let bytes = |d: &Path| std::fs::read(d.join("best.safetensors")).unwrap();
    assert!(
        bytes(&part) == bytes(&lim),
        "the resumed run kept another actor"
    );
    let text = |d: &Path| std::fs::read_to_string(d.join("config.toml")).unwrap();
    assert!(text(&lim).contains(&format!("best_max_failed = {limit}")));
    assert!(!text(&free).contains("best_max_failed"));
    for d in [free, lim, part] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// Two 2-iteration PPO runs on the FAST sizes into `TAG-on` (with `on`) and `TAG-off` (with
/// `off`): their RL log lines and directories (the caller removes them).
fn ppo_pair(
    tag: &str,
    on: &[&str],
    off: &[&str],
) -> (
    Vec<serde_json::Value>,
    Vec<serde_json::Value>,
    PathBuf,
    PathBuf,
) {
    let (d_on, d_off) = (tmp(&format!("{tag}-on")), tmp(&format!("{tag}-off")));
    for (sets, d) in [(on, &d_on), (off, &d_off)] {
        ok(&bin()
            .args(train_args("ppo", "2", sets, d, false))
            .output()
            .unwrap());
    }
    let rl = |d: &Path| -> Vec<serde_json::Value> {
        log_lines(d)
            .into_iter()
            .filter(|l| l["phase"] == "rl")
            .collect()
    };
    (rl(&d_on), rl(&d_off), d_on, d_off)
}

#[test]
fn ppo_takes_the_anchor_term_when_asked() {
    let (a, b, on, off) = ppo_pair("ppo-anchor", &["train.anchor_weight=1"], &[]);
    // The actor moves away from its pre-trained start: the anchor loss is positive.
    let anchor: Vec<f64> = a
        .iter()
        .map(|l| l["losses/anchor"].as_f64().unwrap())
        .collect();
    assert_eq!(anchor.len(), 2);
    assert!(anchor[1] > 0.0 && anchor[1].is_finite(), "{anchor:?}");
    assert!(b.iter().all(|l| l.get("losses/anchor").is_none()));
    assert_ne!(
        a[1]["losses/policy"], b[1]["losses/policy"],
        "the anchor changed nothing"
    );
    for d in [on, off] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// `train.ppo_slot_baseline` changes the advantages the surrogate reads and nothing else: the
/// first iteration's value loss (the same rollout, the same minibatch order) is the default
/// run's to the digit, its policy loss is not.
#[test]
fn the_slot_baseline_changes_the_policy_step_alone() {
    let (a, b, on, off) = ppo_pair(
        "ppo-slot",
        &["train.ppo_slot_baseline=true"],
        &["train.ppo_slot_baseline=false"],
    );
    assert_eq!((a.len(), b.len()), (2, 2));
    assert_eq!(a[0]["losses/value"], b[0]["losses/value"]);
    assert_eq!(a[0]["charts/rollout_reward"], b[0]["charts/rollout_reward"]);
    assert_ne!(
        a[0]["losses/policy"], b[0]["losses/policy"],
        "the slot baseline changed nothing"
    );
    let cfg = std::fs::read_to_string(on.join("config.toml")).unwrap();
    assert!(cfg.contains("ppo_slot_baseline = true"), "{cfg}");
    for d in [on, off] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// `train.anchor_decay_iters` decays the anchor's weight: over 1 iteration, the first RL
/// iteration is the constant anchor's to the digit and the second has no anchor term left; the
/// key is written to the run's config (and left out at 0, so older runs resume).
#[test]
fn the_anchor_decays_to_nothing_over_its_iterations() {
    let (a, b, on, off) = ppo_pair(
        "ppo-anchor-decay",
        &["train.anchor_weight=1", "train.anchor_decay_iters=1"],
        &["train.anchor_weight=1"],
    );
    assert_eq!((a.len(), b.len()), (2, 2));
    for k in ["losses/policy", "losses/anchor", "losses/value"] {
        assert_eq!(a[0][k], b[0][k], "{k}");
    }
    assert!(a[1].get("losses/anchor").is_none(), "{}", a[1]);
    assert!(b[1]["losses/anchor"].as_f64().unwrap() > 0.0);
    assert_ne!(a[1]["losses/policy"], b[1]["losses/policy"]);
    let cfg = |d: &Path| std::fs::read_to_string(d.join("config.toml")).unwrap();
    assert!(cfg(&on).contains("anchor_decay_iters = 1"), "{}", cfg(&on));
    assert!(!cfg(&off).contains("anchor_decay_iters"), "{}", cfg(&off));
    for d in [on, off] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn ppo_learns_on_the_scaled_penalty_and_evaluates_on_the_envs() {
    learns_on_the_scaled_penalty("ppo", "train.ppo_penalty_scale");
}

#[test]
fn ddpg_learns_on_the_scaled_penalty_and_evaluates_on_the_envs() {
    learns_on_the_scaled_penalty("ddpg", "train.offpolicy_penalty_scale");
}

/// `train.offpolicy_rl_penalty_scale` changes the RL phase's reward and nothing before it: the
/// same pre-training, clone and start, other rollout rewards; set to the pre-training's scale it
/// is the default run (unset, the key is not written).
#[test]
fn the_rl_phase_penalty_scale_leaves_the_start_alone() {
    let r = runs_of(
        "ddpg",
        "4",
        "rlpen",
        &[
            &[],
            &["train.offpolicy_rl_penalty_scale=0.25"],
            &["train.offpolicy_rl_penalty_scale=1"],
        ],
    );
    let ((a, dflt), (b, _), (c, paper)) = (&r[0], &r[1], &r[2]);
    assert_eq!(a, b, "the explicit default changed the run");
    assert!(!dflt.contains("offpolicy_rl_penalty_scale"));
    assert!(paper.contains("offpolicy_rl_penalty_scale = 1"));
    // Pre-training (its losses, clone rounds and the start's evaluation) is the same run.
    assert!(before_rl(a).len() > 2, "{a:?}");
    assert_eq!(before_rl(a), before_rl(c), "the start moved");
    let rewards = |l: &[serde_json::Value]| -> Vec<f64> {
        l.iter()
            .filter_map(|v| v["charts/rollout_reward"].as_f64())
            .collect()
    };
    assert_eq!(rewards(a).len(), 4);
    assert_ne!(
        rewards(a),
        rewards(c),
        "the RL phase's reward did not change"
    );
}

/// The default (env.penalty 1, the algorithm's penalty scale 0.25) learns exactly what a run
/// with env.penalty 0.25 and no scale learns; its evaluations keep the env's penalty.
fn learns_on_the_scaled_penalty(algo: &str, key: &str) {
    let name = |s: &str| tmp(&format!("pen-{algo}-{s}"));
    let (dflt, env025, paper) = (name("default"), name("env025"), name("paper"));
    let go = |sets: &[&str], out: &Path| {
        ok(&bin()
            .args(train_args(algo, "4", sets, out, false))
            .output()
            .unwrap())
    };
    let unscaled = format!("{key}=1");
    go(&[], &dflt);
    go(&["env.penalty=0.25", &unscaled], &env025);
    go(&[&unscaled], &paper);
    let drop_returns = |lines: &[serde_json::Value]| -> Vec<serde_json::Value> {
        without_time(lines)
            .into_iter()
            .map(|mut v| {
                let m = v.as_object_mut().unwrap();
                m.retain(|k, _| k != "charts/eval_return" && k != "charts/clone_return");
                v
            })
            .collect()
    };
    let (a, b, c) = (log_lines(&dflt), log_lines(&env025), log_lines(&paper));
    // Rollouts, losses, clones and every evaluation's coverage: identical.
    assert_eq!(
        drop_returns(&a),
        drop_returns(&b),
        "the learner saw another reward"
    );
    let ck = |d: &Path| {
        let (t, _) =
            acp_gpu::nn::checkpoint::read_tensors(&d.join("checkpoints/iter-000004.safetensors"))
                .unwrap();
        t
    };
    assert_eq!(
        ck(&dflt),
        ck(&env025),
        "different networks after the same learning"
    );
    // The paper's reward (scale 1) is another learning problem: the rollout rewards differ.
    let rewards = |l: &[serde_json::Value]| -> Vec<f64> {
        l.iter()
            .filter_map(|v| v["charts/rollout_reward"].as_f64())
            .collect()
    };
    assert_eq!(rewards(&a).len(), 4);
    assert_ne!(rewards(&a), rewards(&c), "the scale changed nothing");
    // The evaluations are on the env's penalty: the last one equals `eval` of the final actor
    // (ci-small, p = 1) and is below the run's that evaluated the same actor at 0.25.
    let last = |l: &[serde_json::Value]| {
        l.iter()
            .rev()
            .find(|v| v["phase"] == "rl" && v["charts/eval_return"].is_number())
            .unwrap()
            .clone()
    };
    let (la, lb) = (last(&a), last(&b));
    let ev = name("eval");
    let m = trainer_eval_seeds_metrics(&dflt.join("checkpoints/iter-000004.safetensors"), &ev);
    let (x, y) = (
        m["mean"]["return"].as_f64().unwrap(),
        la["charts/eval_return"].as_f64().unwrap(),
    );
    assert_eq!(x as f32, y as f32, "{x} vs {y}");
    // The same actor, penalised (border crossings here) at 1 rather than 0.25: a lower return.
    assert!(
        la["charts/eval_return"].as_f64() < lb["charts/eval_return"].as_f64(),
        "{la} vs {lb}"
    );
    for d in [dflt, env025, paper, ev] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// `train.link_shaping` reshapes the RL phase's update and nothing before it: the same
/// pre-training, clone and start; 0 is the default run (unset, neither key is written).
#[test]
fn link_shaping_leaves_the_start_alone_and_changes_the_update() {
    // The small scenario's UAVs stay well within 500 m: the ramp starts at 25 m in the third.
    let r = runs_of(
        "ddpg",
        "4",
        "linkshape",
        &[
            &[],
            &["train.link_shaping=0"],
            &["train.link_shaping=1", "train.link_margin=0.05"],
        ],
    );
    let ((a, dflt), (b, _), (c, on)) = (&r[0], &r[1], &r[2]);
    assert_eq!(a, b, "link_shaping = 0 changed the run");
    assert!(!dflt.contains("link_"));
    assert!(on.contains("link_shaping = 1"));
    assert!(on.contains("link_margin = 0.05"));
    assert!(before_rl(a).len() > 2, "{a:?}");
    assert_eq!(before_rl(a), before_rl(c), "the start moved");
    let critic = |l: &[serde_json::Value]| -> Vec<f64> {
        l.iter()
            .filter_map(|v| v["losses/critic"].as_f64())
            .collect()
    };
    assert!(!critic(a).is_empty(), "{a:?}");
    assert_ne!(critic(a), critic(c), "the shaping did not reach the update");
}

/// `train.bc_select_seed` puts the clone pick's evaluations on episodes of their own: unset it
/// resolves to `eval_seed + 2 000 000` (written to OUT/config.toml), the clones are the same
/// whichever episodes judge them (every loss line is the same), each is judged where a run with
/// `train.eval_seed` there judges it, and the start's evaluation stays on the evaluation's
/// episodes. `= eval_seed` is the pick on the evaluation's own episodes (the default before
/// 2026-12-24): the start's line is then the picked candidate's.
#[test]
fn the_clone_pick_can_judge_on_episodes_of_its_own() {
    let r = runs_of(
        "ppo",
        "2",
        "bcsel",
        &[
            &[],
            &["train.bc_select_seed=1000000"],
            &["train.eval_seed=3000000", "train.bc_select_seed=3000000"],
        ],
    );
    let ((a, dflt), (b, same), (c, _)) = (&r[0], &r[1], &r[2]);
    assert!(dflt.contains("bc_select_seed = 3000000"), "{dflt}");
    assert!(same.contains("bc_select_seed = 1000000"), "{same}");
    let part = |l: &[serde_json::Value], clone: bool| -> Vec<serde_json::Value> {
        l.iter()
            .filter(|v| v["phase"] == "pretrain" && v.get("charts/clone_round").is_some() == clone)
            .cloned()
            .collect()
    };
    // The same cloning and DAgger rounds (the rounds follow the latest clone, not the pick).
    assert!(part(a, false).len() > 4, "{a:?}");
    assert_eq!(part(a, false), part(b, false));
    // Five candidates (the clone and 4 rounds), judged where `eval_seed = 3000000` judges them.
    assert_eq!(part(a, true).len(), 5);
    assert_eq!(part(a, true), part(c, true));
    assert_ne!(
        part(a, true),
        part(b, true),
        "the pick's episodes did not move"
    );
    let start = |l: &[serde_json::Value]| -> serde_json::Value {
        l.iter()
            .find(|v| v["phase"] == "pretrain" && v.get("charts/eval_acs").is_some())
            .cloned()
            .unwrap()
    };
    let score = |v: &serde_json::Value| {
        v["charts/clone_acs"].as_f64().unwrap() * v["charts/clone_fairness"].as_f64().unwrap()
    };
    let pick = |l: &[serde_json::Value]| -> serde_json::Value {
        let clones = part(l, true);
        let mut best = 0;
        for (i, v) in clones.iter().enumerate() {
            if score(v) > score(&clones[best]) {
                best = i;
            }
        }
        clones[best].clone()
    };
    // The start is evaluated on the evaluation's episodes: where the pick is the same clone,
    // its line is the default's; judged there too, it is the picked candidate's figures.
    if pick(a)["charts/clone_round"] == pick(b)["charts/clone_round"] {
        assert_eq!(start(a), start(b));
    } else {
        assert_ne!(start(a), start(b));
    }
    assert_eq!(start(b)["charts/eval_acs"], pick(b)["charts/clone_acs"]);
    assert_eq!(
        start(b)["charts/eval_fairness"],
        pick(b)["charts/clone_fairness"]
    );
    assert_ne!(
        start(a),
        start(c),
        "the start was evaluated on the pick's episodes"
    );
}

/// PPO's Lagrangian penalty (`train.ppo_failed_target`): on ci-small with a 30 m link range
/// every evaluation episode fails, so the scale rises after each evaluation by exactly
/// `lagrangian_step`, the next episode's rollouts are paid at it (the run equals the
/// fixed-scale run until the first change, and not after), the scale resumes from the
/// checkpoint (a run resumed at iteration 2 logs the same lines), and the keys are written only
/// when set.
#[test]
fn the_lagrangian_penalty_follows_the_failed_evaluations_and_resumes_exactly() {
    use acp_gpu::train::algo::ppo::lagrangian_step;
    let (target, step) = (0.5f32, 2.0f32);
    // Without annealing, so a run stopped at 2 of 6 iterations resumes to the same rates.
    let sets = [
        "env.comm_range_m=30",
        "train.ppo_anneal_lr=false",
        "train.ppo_failed_target=0.5",
        "train.ppo_lambda_lr=2",
    ];
    let (full, a) = deterministic_and_resumes_exactly("lagrangian", "ppo", &sets);
    let rl: Vec<&serde_json::Value> = a.iter().filter(|l| l["phase"] == "rl").collect();
    assert_eq!(rl.len(), 6);
    let scale = |l: &serde_json::Value| l["charts/penalty_scale"].as_f64().unwrap() as f32;
    assert_eq!(scale(rl[0]), 0.25, "it starts at train.ppo_penalty_scale");
    // ci-small: 2 iterations per episode, an evaluation after each episode.
    let mut want = 0.25f32;
    let mut rises = 0;
    for (i, l) in rl.iter().enumerate() {
        assert_eq!(scale(l), want, "iteration {i}: {rl:?}");
        if let Some(failed) = l["charts/eval_failed"].as_f64() {
            assert_eq!(failed, 1.0, "the 30 m scenario no longer fails: {l}");
            let next = lagrangian_step(want, failed as f32, target, step);
            rises += u32::from(next > want);
            want = next;
        }
    }
    assert_eq!(rises, 3, "{rl:?}");
    let text = std::fs::read_to_string(full.join("config.toml")).unwrap();
    assert!(text.contains("ppo_failed_target = 0.5") && text.contains("ppo_lambda_lr = 2"));
    // The same run with the scale fixed: identical until the first changed scale is played
    // (iteration 2), another reward after.
    let fixed = tmp("lagrangian-fixed");
    ok(&bin()
        .args(train_args("ppo", "6", &sets[..2], &fixed, false))
        .output()
        .unwrap());
    assert!(!std::fs::read_to_string(fixed.join("config.toml"))
        .unwrap()
        .contains("ppo_failed_target"));
    let b = log_lines(&fixed);
    let strip = |l: &[serde_json::Value]| -> Vec<serde_json::Value> {
        without_time(l)
            .into_iter()
            .map(|mut v| {
                v.as_object_mut().unwrap().remove("charts/penalty_scale");
                v
            })
            .collect()
    };
    let (sa, sb) = (strip(&a), strip(&b));
    let first_rl = sa.iter().position(|l| l["phase"] == "rl").unwrap();
    assert_eq!(
        sa[..first_rl + 2],
        sb[..first_rl + 2],
        "the start or episode 0 moved"
    );
    let reward = |l: &serde_json::Value| l["charts/rollout_reward"].as_f64().unwrap();
    assert!(
        reward(&sa[first_rl + 2]) < reward(&sb[first_rl + 2]),
        "the raised penalty was not paid: {} vs {}",
        sa[first_rl + 2],
        sb[first_rl + 2]
    );
    for d in [full, fixed] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// `train.ppo_link_cost` charges PPO's learner for UAVs near the end of their links and changes
/// nothing before the RL phase: the same pre-training, clone and start, the same first rollout
/// (the logged reward is eq. 8's), another first update; 0 turns it off, and PPO's preset
/// (configs/algo/ppo.toml) sets 1, written to the config.
#[test]
fn the_link_cost_reaches_the_ppo_update_and_leaves_the_start_alone() {
    // The small scenario's UAVs stay well within 500 m: the ramp starts at 25 m in the third.
    let r = runs_of(
        "ppo",
        "4",
        "linkcost",
        &[
            &["train.ppo_link_cost=0"],
            &[],
            &["train.ppo_link_cost=1", "train.link_margin=0.05"],
        ],
    );
    let ((a, off), (b, dflt), (c, on)) = (&r[0], &r[1], &r[2]);
    assert!(off.contains("ppo_link_cost = 0"), "{off}");
    assert!(
        dflt.contains("ppo_link_cost = 1") && !dflt.contains("link_margin"),
        "{dflt}"
    );
    // PPO's start is fine-tuned at log-std -2 (configs/algo/ppo.toml), the others at -1.
    assert!(dflt.contains("init_log_std = -2") && off.contains("init_log_std = -2"));
    assert!(on.contains("ppo_link_cost = 1") && on.contains("link_margin = 0.05"));
    assert!(before_rl(a).len() > 2, "{a:?}");
    assert_eq!(before_rl(a), before_rl(c), "the start moved");
    assert_eq!(before_rl(a), before_rl(b), "the default's start moved");
    let rl = |l: &[serde_json::Value]| -> Vec<serde_json::Value> {
        l.iter().filter(|v| v["phase"] == "rl").cloned().collect()
    };
    let (ra, rb, rc) = (rl(a), rl(b), rl(c));
    assert_eq!(
        ra[0]["charts/rollout_reward"],
        rc[0]["charts/rollout_reward"]
    );
    assert_ne!(
        ra[0]["losses/value"], rc[0]["losses/value"],
        "the cost did not reach the update"
    );
    assert!(ra[0]["charts/link_cost"].is_null());
    assert!(rb[0]["charts/link_cost"].is_number(), "{}", rb[0]);
    // Per agent-slot: positive, at most the weight (the ramp is at most 1).
    for v in &rc {
        let cost = v["charts/link_cost"].as_f64().unwrap();
        assert!(cost > 0.0 && cost <= 1.0, "{v}");
    }
}

/// `train.net_width`: a wider network trains, is written with its width (a larger file), and
/// `eval` flies it; unset, the config leaves the key out (the paper's 32); a width the
/// attention's 2 heads cannot split is a one-line error.
#[test]
fn a_wider_network_trains_and_is_evaluated() {
    let sizes: Vec<u64> = ["32", "48"]
        .iter()
        .map(|w| {
            let out = tmp(&format!("width-{w}"));
            let mut a = vec!["train", "--iterations", "2"];
            a.extend_from_slice(FAST);
            let set = format!("train.net_width={w}");
            if *w != "32" {
                a.extend_from_slice(&["--set", &set]);
            }
            a.extend_from_slice(&["--out", out.to_str().unwrap()]);
            ok(&run(&a));
            let cfg = std::fs::read_to_string(out.join("config.toml")).unwrap();
            assert_eq!(cfg.contains("net_width"), *w != "32", "{cfg}");
            let best = out.join("best.safetensors");
            let e = tmp(&format!("width-{w}-eval"));
            common::cli::eval_small(best.to_str().unwrap(), 1, 0, &e, &["--no-trajectory"]);
            assert!(e.join("metrics.json").exists());
            std::fs::metadata(&best).unwrap().len()
        })
        .collect();
    assert!(
        sizes[1] > 2 * sizes[0],
        "a 48-wide actor should hold over twice the 32-wide one's weights: {sizes:?}"
    );
    let mut a = vec!["train", "--iterations", "2"];
    a.extend_from_slice(FAST);
    let out = tmp("width-odd");
    a.extend_from_slice(&[
        "--set",
        "train.net_width=33",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_user_error(&run(&a), "train.net_width");
    assert!(!out.exists(), "a refused run wrote {}", out.display());
}
