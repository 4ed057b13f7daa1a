//! Shared helpers of the end-to-end CLI tests: the binary, temporary run directories, the fast
//! ci-small training arguments and log comparison.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `acp-gpu` binary, without an inherited `ACP_BACKEND`.
pub fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_acp-gpu"));
    c.env_remove("ACP_BACKEND");
    c
}

pub fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("run acp-gpu")
}

/// A fresh (removed, not created) directory under the temp dir, unique per test binary.
pub fn tmp(prefix: &str, name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("acp-{prefix}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A path as `&str` (test paths are UTF-8).
pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Both streams of a run, for assertion messages.
pub fn out_text(o: &Output) -> String {
    format!(
        "stdout: {}\nstderr: {}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// Asserts success and returns stdout.
pub fn ok(o: &Output) -> String {
    assert!(
        o.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).to_string()
}

/// `eval` of `policy` on ci-small (cpu backend) for `episodes` episodes into `out`.
pub fn ci_eval(policy: &str, episodes: &str, out: &Path) -> Vec<String> {
    let a = [
        "eval",
        "--config",
        "configs/ci-small.toml",
        "--backend",
        "cpu",
        "--policy",
        policy,
        "--episodes",
        episodes,
        "--out",
        s(out),
    ];
    a.iter().map(|s| s.to_string()).collect()
}

/// Small and fast: ci-small (3 UAVs, 25 PoIs, 32 slots), 4 envs, few pre-training epochs, updates
/// from the first iteration.
pub const FAST: &[&str] = &[
    "--config",
    "configs/ci-small.toml",
    "--envs",
    "4",
    "--set",
    "train.bc_max_epochs=2",
    "--set",
    "train.bc_dagger_rounds=4",
    "--set",
    "train.warmup_slots=64",
    "--set",
    "train.eval_every=2",
    "--set",
    "train.eval_episodes=2",
    "--set",
    "train.batch_slots=16",
    "--set",
    "train.updates_per_iter=2",
    "--set",
    "train.actor_delay_iters=1",
    "--set",
    "train.replay_bytes=4000000",
];

/// The lines of `dir/log.jsonl`.
pub fn log_lines(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("log.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// Log lines without wall-clock fields (`time/*`), which differ between runs by nature.
pub fn without_time(lines: &[serde_json::Value]) -> Vec<serde_json::Value> {
    lines
        .iter()
        .map(|v| {
            let mut m = v.as_object().unwrap().clone();
            m.retain(|k, _| !k.starts_with("time/"));
            serde_json::Value::Object(m)
        })
        .collect()
}

/// Exit 2 with one `error:` line that names `needle`, and no panic.
pub fn assert_user_error(o: &Output, needle: &str) {
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{}", out_text(o));
    assert!(!e.contains("panicked"), "panic: {e}");
    let lines: Vec<&str> = e.lines().filter(|l| l.starts_with("error")).collect();
    assert_eq!(lines.len(), 1, "one error line: {e}");
    assert!(lines[0].contains(needle), "`{needle}` not in: {e}");
}

/// `eval` of `policy` on ci-small on the CPU: `episodes` episodes from `seed` into `out`, with
/// `extra` arguments; asserts success.
pub fn eval_small(policy: &str, episodes: u32, seed: u64, out: &Path, extra: &[&str]) {
    let (e, sd) = (episodes.to_string(), seed.to_string());
    let mut a = vec![
        "eval",
        "--config",
        "configs/ci-small.toml",
        "--policy",
        policy,
    ];
    a.extend([
        "--episodes",
        &e,
        "--seed",
        &sd,
        "--out",
        s(out),
        "--backend",
        "cpu",
    ]);
    a.extend_from_slice(extra);
    ok(&run(&a));
}
