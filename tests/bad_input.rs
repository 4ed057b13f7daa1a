//! Inputs that used to hang, panic, abort or write garbage (issue 11, cases 6, 9-11; issue 39,
//! families 1, 2 and 7): each is now one error line and exit 2, in bounded time. Ends with a
//! property test over config values: whatever a `--set` says, `eval` (of any baseline) and
//! `train` exit 0 or 2 under `--max-memory`, never panic, hang or take more memory than it.

mod common;

use common::cli::{assert_user_error, bin, out_text, s, FAST};
use proptest::prelude::*;
use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::{Duration, Instant};

fn tmp(name: &str) -> PathBuf {
    common::cli::tmp("bad", name)
}

/// Runs acp-gpu, killing it (and failing the test) after `limit`: a hang is a bug here.
fn run_bounded<A: AsRef<std::ffi::OsStr> + std::fmt::Debug>(args: &[A], limit: Duration) -> Output {
    let mut c = bin()
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("run acp-gpu");
    let t0 = Instant::now();
    while c.try_wait().unwrap().is_none() {
        if t0.elapsed() > limit {
            let _ = c.kill();
            let _ = c.wait();
            panic!("hung (killed after {limit:?}): {args:?}");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    c.wait_with_output().unwrap()
}

const LIMIT: Duration = Duration::from_secs(30);

use common::cli::ci_eval as eval;

#[test]
fn huge_counts_sizes_and_derived_values_are_refused_naming_the_key() {
    let out = tmp("sets");
    for (set, key) in [
        ("train.eval_episodes=4294967295", "train.eval_episodes"),
        (
            "train.expert_acs_episodes=4294967295",
            "train.expert_acs_episodes",
        ),
        (
            "train.expert_ff_episodes=4294967295",
            "train.expert_ff_episodes",
        ),
        ("train.replay_bytes=1000000000000000", "train.replay_bytes"),
        ("env.cell_m=3e38", "env.cell_m"),
        ("env.u_tip=1e-40", "env.u_tip"),
        ("env.v0=1e-40", "env.v0"),
        ("env.tx_power_w=3e38", "env.tx_power_w"),
        ("env.p_c_w=3e38", "env.p_c_w"),
        ("env.rho=3e38", "env.rho"),
        ("train.init_log_std=nan", "train.init_log_std"),
        ("train.init_log_std=inf", "train.init_log_std"),
        ("train.init_log_std=-inf", "train.init_log_std"),
        // Issue 39, family 7: these ran "successfully", every update rolled back.
        ("train.ppo_lr=1e30", "train.ppo_lr"),
        ("train.init_log_std=1e30", "train.init_log_std"),
        ("train.init_log_std=-1e30", "train.init_log_std"),
        ("train.critic_lr=1e38", "train.critic_lr"),
        ("train.grad_clip=1e38", "train.grad_clip"),
        ("train.noise_std=1e30", "train.noise_std"),
        ("train.max_nan_rollbacks=0", "train.max_nan_rollbacks"),
    ] {
        let mut a = vec!["train", "--iterations", "2", "--backend", "cpu"];
        a.extend_from_slice(FAST);
        a.extend_from_slice(&["--set", set, "--out", s(&out)]);
        assert_user_error(&run_bounded(&a, LIMIT), key);
        assert!(
            !out.exists(),
            "{set}: a refused run created {}",
            out.display()
        );
    }
    let mut a = vec!["train", "--iterations", "2", "--backend", "cpu"];
    a.extend_from_slice(&["--config", "configs/ci-small.toml", "--envs", "2"]);
    a.extend_from_slice(&["--set", "train.checkpoint_every=4294967295"]);
    a.extend_from_slice(&["--set", "train.bc_max_epochs=1", "--out", s(&out)]);
    let o = run_bounded(&a, LIMIT);
    assert!(
        o.status.success(),
        "checkpoint_every = u32::MAX: {}",
        out_text(&o)
    );
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn huge_eval_episodes_and_nn_dump_batches_are_refused() {
    let out = tmp("counts");
    for n in ["18446744073709551615", "4294967295"] {
        assert_user_error(&run_bounded(&eval("random", n, &out), LIMIT), "--episodes");
    }
    let a = [
        "nn",
        "dump",
        "--backend",
        "cpu",
        "--batch",
        "4611686018427387903",
        "--out",
        s(&out),
    ];
    assert_user_error(&run_bounded(&a, LIMIT), "--batch");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_checkpoint_claiming_a_huge_network_is_refused_not_allocated() {
    use acp_gpu::nn::checkpoint::{read_tensors, write_tensors};
    let d = tmp("bignet");
    std::fs::create_dir_all(&d).unwrap();
    let good = std::path::Path::new("docs/checkpoints/trpo-trans-s0.safetensors");
    let (tensors, mut meta) = read_tensors(good).unwrap();
    let net = meta["net_config"].replace("\"d_model\":32", "\"d_model\":1099511627776");
    assert_ne!(net, meta["net_config"]);
    meta.insert("net_config".into(), net);
    let t: Vec<(String, Vec<usize>, &[f32])> = tensors
        .iter()
        .map(|(n, (sh, v))| (n.clone(), sh.clone(), v.as_slice()))
        .collect();
    let bad = d.join("big.safetensors");
    let eval_out = d.join("out");
    write_tensors(&bad, &t, Some(meta)).unwrap();
    let a = eval(s(&bad), "1", &eval_out);
    assert_user_error(&run_bounded(&a, LIMIT), "d_model");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn plot_and_render_refuse_absurd_values_instead_of_looping() {
    let d = tmp("plot");
    std::fs::create_dir_all(&d).unwrap();
    let log = d.join("log.jsonl");
    std::fs::write(
        &log,
        "{\"iteration\":0,\"phase\":\"rl\",\"charts/x\":1.7e308}\n{\"iteration\":1,\"phase\":\"rl\",\"charts/x\":-1.7e308}\n",
    )
    .unwrap();
    let svg = d.join("f.svg");
    assert_user_error(
        &run_bounded(&["plot", s(&log), "--out", s(&svg)], LIMIT),
        "charts/x",
    );
    let csv = d.join("results.csv");
    std::fs::write(
        &csv,
        "method,env.num_uavs,runs_done,acs_mean,acs_std,fairness_mean,fairness_std\nrandom,3,1,inf,0,0.5,0\n",
    )
    .unwrap();
    assert_user_error(
        &run_bounded(&["plot", s(&csv), "--out", s(&svg)], LIMIT),
        "acs_mean",
    );
    // An eval directory whose recorded config has an absurd area (hand-edited or from an older
    // acp-gpu): render refuses it.
    let run = d.join("run");
    let o = run_bounded(&eval("random", "1", &run), LIMIT);
    assert!(o.status.success(), "{}", out_text(&o));
    let m = std::fs::read_to_string(run.join("metrics.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&m).unwrap();
    v["config"]["env"]["cell_m"] = serde_json::json!(3e38);
    std::fs::write(run.join("metrics.json"), v.to_string()).unwrap();
    assert_user_error(
        &run_bounded(&["render", s(&run), "--out", s(&svg)], LIMIT),
        "env.cell_m",
    );
    // A trajectory with a non-finite or far-away coordinate (the config intact): refused.
    let o = run_bounded(&eval("random", "1", &run), LIMIT);
    assert!(o.status.success(), "{}", out_text(&o));
    let traj = std::fs::read_to_string(run.join("trajectory.jsonl")).unwrap();
    let x = traj
        .split("\"x\":")
        .nth(1)
        .unwrap()
        .split(',')
        .next()
        .unwrap()
        .to_string();
    for bad in ["1e38", "-3e30"] {
        let t = traj.replacen(&format!("\"x\":{x},"), &format!("\"x\":{bad},"), 1);
        assert_ne!(t, traj);
        std::fs::write(run.join("trajectory.jsonl"), t).unwrap();
        assert_user_error(
            &run_bounded(&["render", s(&run), "--out", s(&svg)], LIMIT),
            "outside the",
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// Numeric config keys and values a user might type, typical and absurd.
fn key() -> impl Strategy<Value = &'static str> {
    prop::sample::select(vec![
        "env.cells",
        "env.cell_m",
        "env.num_pois",
        "env.num_uavs",
        "env.slots",
        "env.height_m",
        "env.v_max",
        "env.u_tip",
        "env.v0",
        "env.coverage_range_m",
        "env.comm_range_m",
        "env.tx_power_w",
        "env.noise_w",
        "env.dt_fly_s",
        "env.e_max_j",
        "env.clusters",
        "train.eval_episodes",
        "train.expert_acs_episodes",
        "train.replay_bytes",
        "train.checkpoint_every",
        "train.rollout_slots",
        "train.init_log_std",
        "train.batch_slots",
        "train.gamma",
        // Issue 39: baseline discretisations and search budgets, learning rates, the stop.
        "baseline.sweep_arc_step_m",
        "baseline.astar_budget",
        "baseline.astar_depth",
        "baseline.astar_headings",
        "baseline.cruise_speed",
        "train.ppo_lr",
        "train.critic_lr",
        "train.noise_std",
        "train.max_nan_rollbacks",
        "train.replay_bytes",
        "train.rollout_slots",
    ])
}

/// The memory limit the property tests run under, and what a process may take beyond it (the
/// program itself: code, networks, the allocator's slack; not in the estimate).
const MAX_MEMORY: u64 = 256 << 20;
const OVERHEAD: u64 = 256 << 20;

/// The largest peak resident set of any child of this test process so far (Linux: KiB).
fn children_max_rss() -> u64 {
    // SAFETY: getrusage fills the struct it is given.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    assert_eq!(unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut u) }, 0);
    u.ru_maxrss as u64 * 1024
}

fn value() -> impl Strategy<Value = String> {
    prop_oneof![
        prop::sample::select(vec![
            "0",
            "-1",
            "1",
            "2",
            "1e-40",
            "1e-6",
            "3e38",
            "1e300",
            "nan",
            "inf",
            "-inf",
            "4294967295",
            "18446744073709551615",
            "9223372036854775807",
            "0.5",
        ])
        .prop_map(str::to_string),
        (1u32..64).prop_map(|v| v.to_string()),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, failure_persistence: None, ..ProptestConfig::default() })]

    /// Any `--set KEY=VALUE` gives exit 0 or a one-line exit 2: never a panic, an abort or a
    /// hang, and never a NaN in the metrics written.
    #[test]
    fn any_config_value_exits_0_or_2_without_panic(
        k in key(),
        v in value(),
        train in any::<bool>(),
        policy in prop::sample::select(vec!["acs-first", "f-first", "astar", "random"]),
    ) {
        let out = tmp("prop");
        let set = format!("{k}={v}");
        let mut a: Vec<&str> = if train {
            vec!["train", "--iterations", "1", "--backend", "cpu", "--config", "configs/ci-small.toml",
                 "--envs", "2", "--set", "train.bc_max_epochs=1", "--set", "train.eval_episodes=1",
                 "--set", "train.expert_acs_episodes=1", "--set", "train.expert_ff_episodes=0"]
        } else {
            vec!["eval", "--backend", "cpu", "--config", "configs/ci-small.toml", "--policy",
                 policy, "--episodes", "1", "--no-trajectory"]
        };
        let mm = MAX_MEMORY.to_string();
        a.extend_from_slice(&["--max-memory", &mm, "--set", &set, "--out", s(&out)]);
        let o = run_bounded(&a, Duration::from_secs(120));
        let e = String::from_utf8_lossy(&o.stderr).to_string();
        prop_assert!(!e.contains("panicked"), "{set}: {e}");
        prop_assert!(matches!(o.status.code(), Some(0) | Some(2)), "{set}: {}", out_text(&o));
        if o.status.code() == Some(2) {
            prop_assert_eq!(e.lines().filter(|l| l.starts_with("error")).count(), 1, "{}", e);
        } else if !train {
            let m = std::fs::read_to_string(out.join("metrics.json")).unwrap();
            prop_assert!(!m.contains("null") && !m.contains("NaN"), "{set}: {m}");
        }
        // Within the budget: the largest child so far (every child must stay under it).
        let rss = children_max_rss();
        prop_assert!(rss <= MAX_MEMORY + OVERHEAD, "{set}: a child peaked at {rss} B");
        let _ = std::fs::remove_dir_all(&out);
    }
}

/// A finished tiny run (4 iterations, checkpoint at 4) to corrupt copies of.
fn base_run() -> &'static PathBuf {
    static RUN: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    RUN.get_or_init(|| {
        let d = tmp("ckpt-base");
        let o = run_bounded(&train(&d, "4", false), LIMIT);
        assert!(o.status.success(), "{}", out_text(&o));
        d
    })
}

fn train(out: &Path, iters: &str, resume: bool) -> Vec<String> {
    let mut a: Vec<String> = ["train", "--iterations", iters, "--backend", "cpu"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    a.extend(FAST.iter().map(|s| s.to_string()));
    a.extend(["--set".into(), "train.checkpoint_every=4".into()]);
    a.extend([
        if resume { "--resume" } else { "--out" }.into(),
        s(out).into(),
    ]);
    a
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 32, failure_persistence: None, ..ProptestConfig::default() })]

    /// A checkpoint or replay file with bytes overwritten anywhere (header included) or cut
    /// short: `--resume` continues (exit 0: the change was harmless) or refuses in one line
    /// (exit 2), never panics.
    #[test]
    fn any_damaged_checkpoint_or_replay_resumes_or_is_refused_without_panic(
        replay in any::<bool>(), at in 0.0f64..1.0, len in 1usize..64, byte in any::<u8>(), cut in any::<bool>()
    ) {
        let base = base_run();
        let d = tmp("ckpt-damaged");
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(d.join("checkpoints")).unwrap();
        for f in ["config.toml", "log.jsonl", "best.safetensors", "checkpoints/iter-000004.safetensors", "checkpoints/replay-000004.bin"] {
            std::fs::copy(base.join(f), d.join(f)).unwrap();
        }
        let victim = d.join(if replay { "checkpoints/replay-000004.bin" } else { "checkpoints/iter-000004.safetensors" });
        let mut b = std::fs::read(&victim).unwrap();
        let i = ((b.len() as f64 * at) as usize).min(b.len() - 1);
        if cut {
            b.truncate(i);
        } else {
            let end = (i + len).min(b.len());
            for x in &mut b[i..end] {
                *x = byte;
            }
        }
        std::fs::write(&victim, &b).unwrap();
        let o = run_bounded(&train(&d, "6", true), LIMIT);
        let e = String::from_utf8_lossy(&o.stderr).to_string();
        prop_assert!(!e.contains("panicked"), "{e}");
        prop_assert!(matches!(o.status.code(), Some(0) | Some(2)), "{}", out_text(&o));
        if o.status.code() == Some(2) {
            prop_assert_eq!(e.lines().filter(|l| l.starts_with("error")).count(), 1, "{}", e);
        }
        let _ = std::fs::remove_dir_all(&d);
    }
}

/// Issue 39, family 2: an endless input (`/dev/zero`) as a config, a sweep file, a log, a
/// results table, an eval's metrics or trajectory, or an actor is an error past the bound of
/// its kind, in bounded time, not a hang or an aborted allocation.
#[cfg(target_os = "linux")]
#[test]
fn endless_input_files_are_refused_past_their_bound() {
    let z = "/dev/zero";
    let d = tmp("zero");
    std::fs::create_dir_all(&d).unwrap();
    let svg = d.join("f.svg");
    let out = d.join("out");
    let mut e = eval("random", "1", &out);
    e[2] = z.into();
    assert_user_error(&run_bounded(&e, LIMIT), "larger than");
    assert_user_error(
        &run_bounded(&["sweep", z, "--out", s(&out), "--list"], LIMIT),
        "larger than",
    );
    assert_user_error(
        &run_bounded(&["plot", z, "--out", s(&svg)], LIMIT),
        "longer than",
    );
    let actor = d.join("zero.safetensors");
    std::os::unix::fs::symlink(z, &actor).unwrap();
    assert_user_error(
        &run_bounded(&eval(s(&actor), "1", &out), LIMIT),
        "larger than",
    );
    // An eval directory whose files are endless.
    let run = d.join("run");
    let o = run_bounded(&eval("random", "1", &run), LIMIT);
    assert!(o.status.success(), "{}", out_text(&o));
    let traj = run.join("trajectory.jsonl");
    std::fs::remove_file(&traj).unwrap();
    std::os::unix::fs::symlink(z, &traj).unwrap();
    assert_user_error(
        &run_bounded(&["render", s(&run), "--out", s(&svg)], LIMIT),
        "longer than",
    );
    let metrics = run.join("metrics.json");
    std::fs::remove_file(&metrics).unwrap();
    std::os::unix::fs::symlink(z, &metrics).unwrap();
    assert_user_error(
        &run_bounded(&["render", s(&run), "--out", s(&svg)], LIMIT),
        "larger than",
    );
    let _ = std::fs::remove_dir_all(&d);
}

/// Issue 39, family 1: sizes that follow from the config or the command line are estimated
/// and checked against `--max-memory` before anything is allocated; the error names the key.
/// (A tiny f-first arc step used to allocate until the OOM killer came; the largest `--envs`
/// validation took aborted; a huge step spun.)
#[test]
fn the_memory_budget_refuses_what_would_not_fit_naming_the_key() {
    let out = tmp("budget");
    let mut a = eval("f-first", "1", &out);
    a.extend(["--set".into(), "baseline.sweep_arc_step_m=1e-6".into()]);
    assert_user_error(
        &run_bounded(&a, LIMIT),
        "`baseline.sweep_arc_step_m` (f-first's sweep paths)",
    );
    let mut a = eval("acs-first", "64", &out);
    a.extend(["--max-memory".into(), "64K".into()]);
    assert_user_error(
        &run_bounded(&a, LIMIT),
        "the memory limit of 65536 B (--max-memory)",
    );
    assert!(!out.exists(), "a refused eval created its directory");
    let mut t = vec![
        "train",
        "--iterations",
        "1",
        "--backend",
        "cpu",
        "--envs",
        "16777216",
    ];
    t.extend_from_slice(&["--out", s(&out)]);
    assert_user_error(
        &run_bounded(&t, LIMIT),
        "memory: the command needs an estimated",
    );
    // PPO's update observes the whole rollout and keeps every agent's activations: 4 096 envs
    // of 24 UAVs and 400 PoIs need ~31 GB there (the OOM killer ended such a `bench train` on a
    // 24 GB machine before the update was counted).
    let b = [
        "bench",
        "train",
        "--backend",
        "cpu",
        "--envs",
        "4096",
        "--set",
        "env.num_uavs=24",
        "--set",
        "env.num_pois=400",
        "--max-memory",
        "24G",
    ];
    assert_user_error(
        &run_bounded(&b, LIMIT),
        "`train.rollout_slots` (the update's rollout observations and activations)",
    );
    assert_user_error(
        &run_bounded(
            &[
                "eval",
                "--policy",
                "random",
                "--max-memory",
                "lots",
                "--out",
                s(&out),
            ],
            LIMIT,
        ),
        "--max-memory",
    );
    // A huge step is one arc: f-first runs, in bounded time.
    let mut a = eval("f-first", "1", &out);
    a.extend(["--set".into(), "baseline.sweep_arc_step_m=3e38".into()]);
    let o = run_bounded(&a, LIMIT);
    assert!(o.status.success(), "{}", out_text(&o));
    let _ = std::fs::remove_dir_all(&out);
}

/// Issue 39, family 4: a flipped bit anywhere in an actor's tensor data (an actor file used to
/// be evaluated silently; only training checkpoints had a checksum), in the checksum itself, or
/// a file without one, is refused by `eval` in one line; the shipped actors carry theirs.
#[test]
fn a_flipped_bit_in_an_actor_or_a_missing_checksum_is_refused() {
    let d = tmp("flip");
    std::fs::create_dir_all(&d).unwrap();
    let good = std::fs::read("docs/checkpoints/trpo-trans-s0.safetensors").unwrap();
    let n = u64::from_le_bytes(good[..8].try_into().unwrap()) as usize;
    let data = 8 + n;
    let bad = d.join("bad.safetensors");
    let out = d.join("out");
    for k in 0..12 {
        let mut b = good.clone();
        let at = data + (good.len() - data - 1) * k / 11;
        b[at] ^= 1 << (k % 8);
        std::fs::write(&bad, &b).unwrap();
        assert_user_error(&run_bounded(&eval(s(&bad), "1", &out), LIMIT), "checksum");
    }
    // The digest itself changed (the header still valid JSON).
    let header = std::str::from_utf8(&good[8..data]).unwrap();
    let at = header.find("\"data_sha256\":\"").unwrap() + 15;
    let mut b = good.clone();
    b[8 + at] = if b[8 + at] == b'0' { b'1' } else { b'0' };
    std::fs::write(&bad, &b).unwrap();
    assert_user_error(&run_bounded(&eval(s(&bad), "1", &out), LIMIT), "checksum");
    // No digest at all: as an older acp-gpu wrote it.
    let mut v: serde_json::Value = serde_json::from_str(header).unwrap();
    v["__metadata__"]
        .as_object_mut()
        .unwrap()
        .remove("data_sha256");
    let mut h = serde_json::to_vec(&v).unwrap();
    while !h.len().is_multiple_of(8) {
        h.push(b' ');
    }
    let mut b = (h.len() as u64).to_le_bytes().to_vec();
    b.extend_from_slice(&h);
    b.extend_from_slice(&good[data..]);
    std::fs::write(&bad, &b).unwrap();
    assert_user_error(
        &run_bounded(&eval(s(&bad), "1", &out), LIMIT),
        "no `data_sha256` in its metadata",
    );
    assert!(!out.exists(), "a refused eval created its directory");
    let o = run_bounded(
        &eval("docs/checkpoints/trpo-trans-s0.safetensors", "1", &out),
        LIMIT,
    );
    assert!(o.status.success(), "{}", out_text(&o));
    let _ = std::fs::remove_dir_all(&d);
}

/// A copy of the finished tiny run of [`base_run`] in a fresh directory.
fn copy_base_run(name: &str) -> PathBuf {
    let base = base_run();
    let d = tmp(name);
    std::fs::create_dir_all(d.join("checkpoints")).unwrap();
    for f in [
        "config.toml",
        "log.jsonl",
        "best.safetensors",
        "checkpoints/iter-000004.safetensors",
        "checkpoints/replay-000004.bin",
    ] {
        std::fs::copy(base.join(f), d.join(f)).unwrap();
    }
    d
}

/// Issue 39, family 4: `--resume` verifies log.jsonl (it used to carry a corrupted line into
/// the final log, which `plot` then refused): a damaged tail after the checkpoint is cut with
/// a warning; damage before it, or RL iterations out of sequence, refuse the resume.
#[test]
fn resume_cuts_a_damaged_log_tail_and_refuses_damage_before_the_checkpoint() {
    let d = copy_base_run("log-tail");
    let log = d.join("log.jsonl");
    let text = std::fs::read_to_string(&log).unwrap();
    let n = text.lines().count();
    std::fs::write(
        &log,
        format!("{text}{{\"iteration\":4,\"phase\":\"rl\",\"cha\n\0\0garbage\n"),
    )
    .unwrap();
    let o = run_bounded(&train(&d, "6", true), LIMIT);
    assert!(o.status.success(), "{}", out_text(&o));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains(&format!(
            "warning: log.jsonl: line {} after the checkpoint's iteration 4 is damaged",
            n + 1
        )),
        "{e}"
    );
    let lines = common::cli::log_lines(&d);
    let rl: Vec<u64> = lines
        .iter()
        .filter(|l| l["phase"] == "rl")
        .map(|l| l["iteration"].as_u64().unwrap())
        .collect();
    assert_eq!(rl, (0..6).collect::<Vec<u64>>());
    let svg = d.join("f.svg");
    let o = run_bounded(&["plot", s(&log), "--out", s(&svg)], LIMIT);
    assert!(o.status.success(), "{}", out_text(&o));
    let _ = std::fs::remove_dir_all(&d);

    // Before the checkpoint: a damaged line, a line of another iteration. Nothing changes.
    let rl_line = |t: &str, i: u32| {
        t.lines()
            .find(|l| l.contains("\"phase\":\"rl\"") && l.contains(&format!("\"iteration\":{i},")))
            .unwrap()
            .to_string()
    };
    for (case, needle) in [
        (
            "junk",
            "(before the checkpoint's iteration 4) is damaged: not a JSON object",
        ),
        (
            "order",
            "RL line of iteration 7 where the checkpoint at iteration 4 expects iteration 2",
        ),
        ("cut", "log.jsonl holds 3 RL lines, not iterations 0..4"),
    ] {
        let d = copy_base_run("log-bad");
        let log = d.join("log.jsonl");
        let text = std::fs::read_to_string(&log).unwrap();
        let l2 = rl_line(&text, 2);
        let t = match case {
            "junk" => text.replace(&l2, &l2[..l2.len() / 2]),
            "order" => text.replace(&l2, &l2.replace("\"iteration\":2,", "\"iteration\":7,")),
            _ => text.replace(&format!("{}\n", rl_line(&text, 3)), ""),
        };
        assert_ne!(t, text);
        std::fs::write(&log, &t).unwrap();
        assert_user_error(&run_bounded(&train(&d, "6", true), LIMIT), needle);
        assert_eq!(
            std::fs::read_to_string(&log).unwrap(),
            t,
            "{case}: the log changed"
        );
        let _ = std::fs::remove_dir_all(&d);
    }
}
