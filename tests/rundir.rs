//! Run directories under concurrency, signals and injected faults: one writer per directory
//! (`OUT/.lock`), Ctrl-C that leaves a resumable run, and `eval` / `train` killed or failed at
//! each rename leaving the old result or the new one, never a mix (without the exchange: a
//! result its readers refuse until the command is run again).

mod common;

use common::cli::{bin, log_lines, out_text, s, without_time, FAST};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn tmp(name: &str) -> PathBuf {
    common::cli::tmp("rundir", name)
}

/// `train` on ci-small with the FAST settings, `iters` iterations, into (or resuming) `out`.
/// A tiny DDPG run (an off-policy replay ring: the replay-file sizes and rename counts below are
/// its; the default PPO's resume is checked in tests/train_cli.rs).
fn train_args(out: &Path, iters: u32, resume: bool) -> Vec<String> {
    let mut a: Vec<String> = ["train", "--algo", "ddpg", "--iterations"]
        .map(String::from)
        .to_vec();
    a.push(iters.to_string());
    a.extend(FAST.iter().map(|s| s.to_string()));
    for kv in ["--backend", "cpu", "--set", "train.checkpoint_every=4"] {
        a.push(kv.into());
    }
    a.push(if resume { "--resume" } else { "--out" }.into());
    a.push(s(out).into());
    a
}

fn eval_args(policy: &str, out: &Path) -> Vec<String> {
    [
        "eval",
        "--config",
        "configs/ci-small.toml",
        "--backend",
        "cpu",
        "--episodes",
        "2",
        "--policy",
        policy,
        "--out",
        s(out),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

fn output(args: &[String]) -> Output {
    bin().args(args).output().expect("run acp-gpu")
}

fn assert_exit(o: &Output, code: i32, needle: &str) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(code), "{}", out_text(o));
    assert!(err.contains(needle), "stderr lacks `{needle}`: {err}");
}

/// Holds `dir/.lock` as another acp-gpu process would.
fn hold_lock(dir: &Path) -> std::fs::File {
    std::fs::create_dir_all(dir).unwrap();
    let f = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(dir.join(".lock"))
        .unwrap();
    f.try_lock().unwrap();
    f
}

#[test]
fn a_locked_directory_is_refused_by_every_writer_with_exit_2() {
    let out = tmp("locked");
    let lock = hold_lock(&out);
    let cases: Vec<Vec<String>> = vec![
        eval_args("acs-first", &out),
        train_args(&out, 2, false),
        ["nn", "dump", "--backend", "cpu", "--out", s(&out)]
            .iter()
            .map(|s| s.to_string())
            .collect(),
        [
            "sweep",
            "configs/sweeps/uavs.toml",
            "--methods",
            "acs-first",
            "--backend",
            "cpu",
            "--out",
            s(&out),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect(),
    ];
    for a in &cases {
        let o = output(a);
        assert_exit(&o, 2, "is in use by another acp-gpu process");
        let lines = String::from_utf8_lossy(&o.stderr).lines().count();
        assert_eq!(lines, 1, "{}", out_text(&o));
        assert!(String::from_utf8_lossy(&o.stderr).contains(s(&out)));
    }
    // Nothing was written into the locked directory.
    let mut names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().to_string())
        .collect();
    names.sort();
    assert_eq!(names, [".lock"]);
    drop(lock);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn two_trains_started_at_once_into_one_directory_one_runs_the_other_exits_2() {
    let out = tmp("race");
    let a = train_args(&out, 64, false);
    let mut c1 = bin()
        .args(&a)
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut c2 = bin()
        .args(&a)
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let (r1, r2) = (c1.wait().unwrap(), c2.wait().unwrap());
    let codes = [r1.code(), r2.code()];
    assert!(
        codes.contains(&Some(0)) && codes.contains(&Some(2)),
        "exactly one run succeeds, the other exits 2: {codes:?}"
    );
    // The survivor's run is whole: it resumes (to more iterations) with exit 0.
    let o = output(&train_args(&out, 68, true));
    assert!(o.status.success(), "{}", out_text(&o));
    // And a second writer while the first one runs is refused naming the directory.
    let long = tmp("race-long");
    let mut c = bin()
        .args(train_args(&long, 4000, false))
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    wait_for(&long.join("config.toml"));
    let o = output(&train_args(&long, 4000, false));
    let _ = c.kill();
    let _ = c.wait();
    assert_exit(&o, 2, "is in use by another acp-gpu process");
    for d in [out, long] {
        let _ = std::fs::remove_dir_all(d);
    }
}

fn wait_for(p: &Path) {
    let t0 = Instant::now();
    while !p.exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "{} never appeared",
            p.display()
        );
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn sigint(pid: u32) {
    // SAFETY: kill(2) on a child's pid; no memory is involved.
    assert_eq!(unsafe { libc::kill(pid as i32, libc::SIGINT) }, 0);
}

/// The actor tensors of a best.safetensors (its header's key order is not deterministic).
fn best_tensors(dir: &Path) -> acp_gpu::nn::checkpoint::TensorMap {
    acp_gpu::nn::checkpoint::read_tensors(&dir.join("best.safetensors"))
        .unwrap()
        .0
}

#[test]
fn ctrl_c_stops_at_an_episode_boundary_with_exit_130_and_resumes_to_the_uninterrupted_result() {
    const ITERS: u32 = 400;
    let full = tmp("int-full");
    let o = output(&train_args(&full, ITERS, false));
    assert!(o.status.success(), "{}", out_text(&o));
    // One Ctrl-C: a checkpoint at an episode boundary (ci-small: 2 iterations), exit 130.
    // Twice in a row: exit 130 at once. Both resume to the uninterrupted run's log and actor.
    for twice in [false, true] {
        let part = tmp(if twice { "int-twice" } else { "int-once" });
        let c = bin()
            .args(train_args(&part, ITERS, false))
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        wait_for(&part.join("checkpoints/iter-000000.safetensors"));
        std::thread::sleep(Duration::from_millis(150));
        sigint(c.id());
        if twice {
            sigint(c.id());
        }
        let o = c.wait_with_output().unwrap();
        assert_eq!(o.status.code(), Some(130), "{}", out_text(&o));
        let rl = log_lines(&part)
            .iter()
            .filter(|l| l["phase"] == "rl")
            .count();
        assert!(
            rl < ITERS as usize,
            "the signal came after the run had finished: the test proves nothing"
        );
        if !twice {
            let err = String::from_utf8_lossy(&o.stderr);
            assert!(err.contains("interrupted"), "{err}");
            assert!(rl % 2 == 0, "stopped off an episode boundary: {rl}");
            let ck = part.join(format!("checkpoints/iter-{rl:06}.safetensors"));
            assert!(ck.exists(), "no checkpoint at the stop ({rl})");
            assert!(part.join("best.safetensors").exists());
        }
        let o = output(&train_args(&part, ITERS, true));
        assert!(o.status.success(), "{}", out_text(&o));
        assert_eq!(
            without_time(&log_lines(&full)),
            without_time(&log_lines(&part)),
            "twice: {twice}"
        );
        assert_eq!(best_tensors(&full), best_tensors(&part), "twice: {twice}");
        let _ = std::fs::remove_dir_all(part);
    }
    let _ = std::fs::remove_dir_all(full);
}

/// strace, or `None` with the reason printed where it may be missing (never under CI, where
/// `.ci/test.sh` installs it and sets ACP_REQUIRE_GPU).
fn strace(test: &str) -> Option<()> {
    let found = Command::new("strace")
        .arg("-V")
        .output()
        .is_ok_and(|o| o.status.success());
    if found {
        return Some(());
    }
    assert!(
        std::env::var_os("ACP_REQUIRE_GPU").is_none(),
        "{test}: strace is missing (bash .ci/test.sh installs it)"
    );
    eprintln!("{test}: skipped: strace is not installed (apt-get install strace)");
    None
}

/// Runs acp-gpu `args` under strace, failing (EIO) or SIGKILLing the `when`-th call of
/// `syscall`.
fn injected(args: &[String], syscall: &str, fault: &str, when: u32) -> Output {
    injected_env(args, syscall, fault, when, &[])
}

/// [`injected`] with the environment variables `env` set.
fn injected_env(
    args: &[String],
    syscall: &str,
    fault: &str,
    when: u32,
    env: &[(&str, &str)],
) -> Output {
    let spec = format!("inject={syscall}:{fault}:when={when}");
    Command::new("strace")
        .envs(env.iter().copied())
        .args([
            "-f",
            "-qq",
            "-o",
            "/dev/null",
            "-e",
            &format!("trace={syscall}"),
            "-e",
        ])
        .arg(spec)
        .arg(env!("CARGO_BIN_EXE_acp-gpu"))
        .args(args)
        .env_remove("ACP_BACKEND")
        .output()
        .expect("run strace")
}

fn read(p: &Path) -> Option<Vec<u8>> {
    std::fs::read(p).ok()
}

/// No temporary or stage directory of `dir` is left (checked after a later clean run).
fn assert_no_leftovers(dir: &Path) {
    let parent = dir.parent().unwrap();
    let name = dir.file_name().unwrap().to_string_lossy().to_string();
    for e in std::fs::read_dir(parent).unwrap().flatten() {
        let f = e.file_name().to_string_lossy().to_string();
        assert!(!f.starts_with(&format!(".{name}.stage-")), "left: {f}");
    }
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let f = e.file_name().to_string_lossy().to_string();
        assert!(!f.contains(".tmp"), "left: {f}");
    }
}

/// The files of an eval result, as on disk: `metrics.json`, `trajectory.jsonl`.
type Pair = (Option<Vec<u8>>, Option<Vec<u8>>);

fn eval_pair(d: &Path) -> Pair {
    (
        read(&d.join("metrics.json")),
        read(&d.join("trajectory.jsonl")),
    )
}

/// `eval` of `policy` into `out` with the environment variables `env` set.
fn eval_env(env: &[(&str, &str)], policy: &str, out: &Path) -> Output {
    bin()
        .envs(env.iter().copied())
        .args(eval_args(policy, out))
        .output()
        .expect("run acp-gpu")
}

/// Two eval results made cleanly into `PREFIX-old` (acs-first) and `PREFIX-new` (random).
fn old_and_new(prefix: &str) -> (PathBuf, PathBuf) {
    let (old, new) = (tmp(&format!("{prefix}-old")), tmp(&format!("{prefix}-new")));
    for (p, d) in [("acs-first", &old), ("random", &new)] {
        let o = output(&eval_args(p, d));
        assert!(o.status.success(), "{}", out_text(&o));
    }
    (old, new)
}

#[test]
fn eval_failed_or_killed_at_any_rename_leaves_the_old_result_or_the_new_one() {
    let Some(()) = strace("eval_failed_or_killed_at_any_rename") else {
        return;
    };
    let (old, new) = old_and_new("eval");
    let pair = eval_pair;
    let (want_old, want_new) = (pair(&old), pair(&new));
    let mut saw_old = 0;
    for syscall in ["renameat2", "rename"] {
        for fault in ["error=EIO", "signal=SIGKILL"] {
            for when in 1..=3 {
                let d = tmp("eval-fault");
                let o = output(&eval_args("acs-first", &d));
                assert!(o.status.success(), "{}", out_text(&o));
                let o = injected(&eval_args("random", &d), syscall, fault, when);
                let got = pair(&d);
                let case = format!("{syscall} {fault} when={when}: {}", out_text(&o));
                if got == want_old {
                    saw_old += 1;
                    assert!(!o.status.success(), "old result after exit 0: {case}");
                } else {
                    assert!(got == want_new, "a mixed result: {case}");
                }
                // The next run cleans up and commits.
                let o = output(&eval_args("random", &d));
                assert!(o.status.success(), "{}", out_text(&o));
                assert_eq!(pair(&d), want_new, "{case}");
                assert_no_leftovers(&d);
                let _ = std::fs::remove_dir_all(&d);
            }
        }
    }
    assert!(
        saw_old > 0,
        "no fault hit the commit: the test proves nothing"
    );
    for d in [old, new] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// What the readers of an eval result made of a directory.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Seen {
    /// Every reader read the old result, whole (as they read the clean old run).
    Old,
    New,
    /// Every reader refused, in one line with exit 2.
    Refused,
}

/// What each reader of an eval result gives: `render`'s figure, a sweep's table numbers
/// (`sweep::read_metrics`) and `view`'s page, or the refusal (checked: exit 2, one line).
fn readings(d: &Path) -> Vec<Result<Vec<u8>, String>> {
    let dir = tmp("readers");
    std::fs::create_dir_all(&dir).unwrap();
    let mut got = Vec::new();
    for (cmd, file) in [("render", "map.svg"), ("view", "page.html")] {
        let out = dir.join(file);
        let o = output(&[cmd.into(), s(d).into(), "--out".into(), s(&out).into()]);
        got.push(if o.status.success() {
            // The page names its run directory.
            let text = String::from_utf8(std::fs::read(&out).unwrap()).unwrap();
            Ok(text.replace(s(d), "RUN").into_bytes())
        } else {
            let err = String::from_utf8_lossy(&o.stderr).to_string();
            assert_eq!(o.status.code(), Some(2), "{cmd}: {}", out_text(&o));
            assert_eq!(err.lines().count(), 1, "{cmd}: {}", out_text(&o));
            assert!(!out.exists(), "{cmd} wrote {} and failed", out.display());
            Err(err)
        });
    }
    got.push(match acp_gpu::sweep::read_metrics(d) {
        Ok(m) => Ok(format!("{m:?}").into_bytes()),
        Err(e) => {
            assert_eq!(e.lines().count(), 1, "read_metrics: {e}");
            Err(e)
        }
    });
    let _ = std::fs::remove_dir_all(&dir);
    got
}

/// The clean old and new results and what their readers gave.
struct Reference {
    old: (Pair, Vec<Result<Vec<u8>, String>>),
    new: (Pair, Vec<Result<Vec<u8>, String>>),
}

/// Classifies what the readers of `d` made of it; an error where one of them trusted a file
/// of a result that is not on disk whole (a mix), or gave neither result's reading.
fn seen(d: &Path, r: &Reference) -> Result<Seen, String> {
    let (pair, got) = (eval_pair(d), readings(d));
    let mut sides = Vec::new();
    for (i, g) in got.iter().enumerate() {
        let side = if g.is_err() {
            Seen::Refused
        } else if *g == r.old.1[i] && pair == r.old.0 {
            Seen::Old
        } else if *g == r.new.1[i] && pair == r.new.0 {
            Seen::New
        } else {
            let which = ["render", "view", "read_metrics"][i];
            let what = match (pair == r.old.0, pair == r.new.0) {
                (false, false) => "a mix of the old and new files",
                _ => "one result's files",
            };
            return Err(format!("{which} read {what} as a result of its own"));
        };
        sides.push(side);
    }
    if sides.iter().any(|s| *s != sides[0]) {
        return Err(format!("the readers disagree: {sides:?}"));
    }
    Ok(sides[0])
}

#[test]
fn eval_without_the_exchange_killed_or_failed_at_any_rename_is_read_old_or_new_or_refused() {
    let Some(()) = strace("eval_without_the_exchange") else {
        return;
    };
    let (old, new) = old_and_new("nx");
    let r = Reference {
        old: (eval_pair(&old), readings(&old)),
        new: (eval_pair(&new), readings(&new)),
    };
    assert!(r.old.1.iter().chain(&r.new.1).all(|g| g.is_ok()));
    assert!(r.old.1.iter().zip(&r.new.1).all(|(a, b)| a != b));
    // The check catches a mix: the old metrics beside the new trajectory, no manifest (as an
    // older acp-gpu's per-file commit left it).
    let mix = tmp("nx-mix");
    std::fs::create_dir_all(&mix).unwrap();
    std::fs::copy(old.join("metrics.json"), mix.join("metrics.json")).unwrap();
    std::fs::copy(new.join("trajectory.jsonl"), mix.join("trajectory.jsonl")).unwrap();
    let e = seen(&mix, &r).expect_err("a mix read as a result");
    assert!(e.contains("a mix"), "{e}");
    let _ = std::fs::remove_dir_all(&mix);

    let mut count = std::collections::BTreeMap::new();
    let mut mixed_on_disk = 0;
    for mode in ["1", "einval"] {
        let env = [("ACP_FORCE_NO_EXCHANGE", mode)];
        // The old result committed by the exchange (no manifest) or through the manifest.
        for old_by_manifest in [false, true] {
            for fault in ["error=EIO", "signal=SIGKILL"] {
                // Four renames: the pending manifest, trajectory.jsonl, metrics.json, the
                // manifest of the new result; a fifth is never reached.
                for when in 1..=5 {
                    let d = tmp("nx-fault");
                    let first_env: &[_] = if old_by_manifest { &env } else { &[] };
                    let o = eval_env(first_env, "acs-first", &d);
                    assert!(o.status.success(), "{}", out_text(&o));
                    assert_eq!(d.join("MANIFEST.json").exists(), old_by_manifest);
                    let o = injected_env(&eval_args("random", &d), "rename", fault, when, &env);
                    let case = format!(
                        "ACP_FORCE_NO_EXCHANGE={mode} old by manifest {old_by_manifest} \
                         {fault} when={when}: {}",
                        out_text(&o)
                    );
                    let pair = eval_pair(&d);
                    if pair != r.old.0 && pair != r.new.0 {
                        mixed_on_disk += 1;
                    }
                    let v = seen(&d, &r).unwrap_or_else(|e| panic!("{e}: {case}"));
                    *count.entry(format!("{v:?}")).or_insert(0) += 1;
                    if o.status.success() {
                        assert_eq!(v, Seen::New, "{case}");
                    } else {
                        assert_ne!(v, Seen::New, "new result after a failure: {case}");
                    }
                    if when == 1 {
                        assert_eq!(v, Seen::Old, "the first rename is the manifest's: {case}");
                    }
                    // A rerun commits, and every reader reads the new result.
                    let o = eval_env(&env, "random", &d);
                    assert!(o.status.success(), "rerun after {case}\n{}", out_text(&o));
                    assert_eq!(seen(&d, &r), Ok(Seen::New), "rerun after {case}");
                    assert_no_leftovers(&d);
                    let _ = std::fs::remove_dir_all(&d);
                }
            }
        }
    }
    // 40 cases: the first rename leaves the old result, the next three a refusal (a mix on disk
    // after the second, the new files under a pending manifest after the third), the fifth is
    // never reached.
    let want: std::collections::BTreeMap<String, i32> =
        [("New".into(), 8), ("Old".into(), 8), ("Refused".into(), 24)].into();
    assert_eq!(count, want);
    assert_eq!(mixed_on_disk, 8, "the faults did not split the commit");
    for d in [old, new] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn a_result_file_or_manifest_that_is_a_directory_is_refused_before_the_old_result_is_touched() {
    /// Every path under `d` with its bytes (`None`: a directory).
    fn snapshot(d: &Path) -> Vec<(PathBuf, Option<Vec<u8>>)> {
        let mut v = Vec::new();
        for e in std::fs::read_dir(d).unwrap().flatten() {
            if e.file_type().unwrap().is_dir() {
                v.push((e.path(), None));
                v.extend(snapshot(&e.path()));
            } else {
                v.push((e.path(), read(&e.path())));
            }
        }
        v.sort();
        v
    }
    for mode in ["0", "1", "einval"] {
        let env = [("ACP_FORCE_NO_EXCHANGE", mode)];
        for name in ["trajectory.jsonl", "metrics.json", "MANIFEST.json"] {
            let d = tmp("isdir");
            let o = output(&eval_args("acs-first", &d));
            assert!(o.status.success(), "{}", out_text(&o));
            let _ = std::fs::remove_file(d.join(name));
            std::fs::create_dir_all(d.join(name).join("inside")).unwrap();
            std::fs::write(d.join(name).join("inside/f"), b"mine").unwrap();
            let before = snapshot(&d);
            let o = eval_env(&env, "random", &d);
            let case = format!("ACP_FORCE_NO_EXCHANGE={mode} {name}: {}", out_text(&o));
            assert_eq!(snapshot(&d), before, "{case}");
            assert_no_leftovers(&d);
            assert_exit(&o, 2, "it is a directory");
            let err = String::from_utf8_lossy(&o.stderr);
            assert_eq!(err.lines().count(), 1, "{case}");
            assert!(err.contains(&format!("{}`", s(&d.join(name)))), "{case}");
            // Once it is out of the way, the command runs.
            std::fs::remove_dir_all(d.join(name)).unwrap();
            let o = eval_env(&env, "random", &d);
            assert!(o.status.success(), "{case}\n{}", out_text(&o));
            let _ = std::fs::remove_dir_all(&d);
        }
    }
}

#[test]
fn train_failed_or_killed_at_any_rename_resumes_to_the_uninterrupted_result() {
    let Some(()) = strace("train_failed_or_killed_at_any_rename") else {
        return;
    };
    const ITERS: u32 = 8;
    let full = tmp("train-ref");
    let o = output(&train_args(&full, ITERS, false));
    assert!(o.status.success(), "{}", out_text(&o));
    let want = without_time(&log_lines(&full));
    let mut failed = 0;
    for fault in ["error=EIO", "signal=SIGKILL"] {
        // An 8-iteration run renames 23 times: config, log, best (the pre-trained actor),
        // replay, checkpoint, best, log, dashboard (the evaluation at 2), best, log, dashboard
        // (4), replay, checkpoint, best, log, dashboard (6), best, log, dashboard (8), replay,
        // checkpoint, the final log, the dashboard with the closing table's baselines.
        for when in 1..=23 {
            let d = tmp("train-fault");
            let o = injected(&train_args(&d, ITERS, false), "rename", fault, when);
            let case = format!("{fault} when={when}: {}", out_text(&o));
            if !o.status.success() {
                failed += 1;
                // Resumable (or, stopped before its first checkpoint, restarted) to the same
                // result; a fresh start over it is refused only once it holds a checkpoint.
                let o = output(&train_args(&d, ITERS, true));
                assert!(o.status.success(), "resume after {case}\n{}", out_text(&o));
            }
            assert_eq!(without_time(&log_lines(&d)), want, "{case}");
            assert_eq!(best_tensors(&full), best_tensors(&d), "{case}");
            assert_no_leftovers(&d);
            assert_no_leftovers(&d.join("checkpoints"));
            let _ = std::fs::remove_dir_all(&d);
        }
    }
    assert!(
        failed >= 20,
        "too few faults hit a rename ({failed}): the test proves little"
    );
    let _ = std::fs::remove_dir_all(full);
}

/// `bytes` with the first `from` replaced by `to` (same length, so the file stays well-formed).
fn patched(bytes: &[u8], from: &str, to: &str) -> Vec<u8> {
    assert_eq!(from.len(), to.len());
    let at = bytes
        .windows(from.len())
        .position(|w| w == from.as_bytes())
        .unwrap_or_else(|| panic!("`{from}` not found"));
    let mut b = bytes.to_vec();
    b[at..at + to.len()].copy_from_slice(to.as_bytes());
    b
}

#[test]
fn a_tampered_trainer_state_or_corrupt_replay_payload_is_refused_on_resume() {
    let out = tmp("tamper");
    let o = output(&train_args(&out, 4, false));
    assert!(o.status.success(), "{}", out_text(&o));
    let ck = out.join("checkpoints/iter-000004.safetensors");
    let rp = out.join("checkpoints/replay-000004.bin");
    let (ck0, rp0) = (std::fs::read(&ck).unwrap(), std::fs::read(&rp).unwrap());
    // The replay file holds the filled slots only: 4 iterations x 16 slots x 4 envs.
    let per_slot = (2 * (4 * 4 * 3 + 3 * 25) + 12 * 3 + 13) as usize;
    assert_eq!(rp0.len(), 7 * 8 + 4 * 16 * 4 * per_slot);
    // An iteration off the episode boundary (same length, the header stays valid JSON).
    std::fs::write(
        &ck,
        patched(&ck0, "\\\"iteration\\\":4", "\\\"iteration\\\":3"),
    )
    .unwrap();
    assert_exit(&output(&train_args(&out, 8, true)), 2, "checksum");
    std::fs::write(&ck, &ck0).unwrap();
    // Random bytes after an intact replay header.
    let mut bad = rp0.clone();
    for (i, b) in bad[7 * 8..].iter_mut().enumerate() {
        *b = (i as u8).wrapping_mul(37) ^ 0x5a;
    }
    std::fs::write(&rp, &bad).unwrap();
    assert_exit(&output(&train_args(&out, 8, true)), 2, "checksum");
    std::fs::write(&rp, &rp0).unwrap();
    let o = output(&train_args(&out, 8, true));
    assert!(o.status.success(), "{}", out_text(&o));
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn stale_temporaries_old_results_and_mismatched_arguments_are_handled_in_one_line() {
    // checkpoints/ holding only a killed writer's temporaries: a fresh run and a resume both
    // start (the resume from the beginning) and the temporaries go.
    for resume in [false, true] {
        let d = tmp(if resume {
            "stale-resume"
        } else {
            "stale-fresh"
        });
        std::fs::create_dir_all(d.join("checkpoints")).unwrap();
        let junk = [
            "checkpoints/.replay-000000.bin.tmp-999999",
            "checkpoints/.iter-000000.safetensors.tmp999999",
            ".log.jsonl.tmp-999999",
        ];
        for j in junk {
            std::fs::write(d.join(j), vec![0u8; 4096]).unwrap();
        }
        let o = output(&train_args(&d, 2, resume));
        assert!(o.status.success(), "resume {resume}: {}", out_text(&o));
        for j in junk {
            assert!(!d.join(j).exists(), "{j} left");
        }
        if resume {
            let err = String::from_utf8_lossy(&o.stderr);
            assert!(err.contains("from the beginning"), "{err}");
        }
        // Resuming to fewer iterations than the checkpoint holds does nothing, and says so.
        let o = output(&train_args(&d, 1, true));
        assert!(o.status.success(), "{}", out_text(&o));
        assert!(
            String::from_utf8_lossy(&o.stdout).contains("nothing to train"),
            "{}",
            out_text(&o)
        );
        let _ = std::fs::remove_dir_all(&d);
    }
    // An older run's best.safetensors + config.toml (no checkpoints/): a fresh run is refused
    // and adds nothing but the lock file.
    let d = tmp("old-best");
    std::fs::create_dir_all(&d).unwrap();
    std::fs::copy(
        "docs/checkpoints/trpo-trans-s0.safetensors",
        d.join("best.safetensors"),
    )
    .unwrap();
    std::fs::write(d.join("config.toml"), "# another run\n").unwrap();
    assert_exit(
        &output(&train_args(&d, 2, false)),
        2,
        "already holds a training run",
    );
    assert!(!d.join("checkpoints").exists());
    assert_eq!(
        std::fs::read_to_string(d.join("config.toml")).unwrap(),
        "# another run\n"
    );
    // --out next to --resume naming another directory is refused, not ignored.
    let mut a = train_args(&d, 2, true);
    a.extend(["--out".to_string(), "/tmp/elsewhere".to_string()]);
    assert_exit(&output(&a), 2, "name different directories");
    let _ = std::fs::remove_dir_all(&d);
}

/// The first `*/train` directory under `dir` that holds a first checkpoint.
fn find_train_dir(dir: &Path) -> Option<PathBuf> {
    for e in std::fs::read_dir(dir).ok()?.flatten() {
        let p = e.path();
        if p.ends_with("train") && p.join("checkpoints/iter-000000.safetensors").exists() {
            return Some(p);
        }
        if p.is_dir() {
            if let Some(t) = find_train_dir(&p) {
                return Some(t);
            }
        }
    }
    None
}

#[test]
fn a_killed_sweep_takes_its_running_train_down_with_a_checkpoint() {
    let d = tmp("sweep-kill");
    std::fs::create_dir_all(&d).unwrap();
    let cfg = std::fs::canonicalize("configs/ci-small.toml").unwrap();
    let file = d.join("long.toml");
    std::fs::write(
        &file,
        format!(
            "config = {:?}\nmethods = [\"ddpg-trans\"]\nseeds = [0]\nepisodes = 1\n[train]\niterations = 1000000\nenvs = 4\nset = [\"train.bc_max_epochs=2\", \"train.replay_bytes=4000000\"]\n",
            cfg.display().to_string()
        ),
    )
    .unwrap();
    let out = d.join("out");
    let mut c = bin()
        .args(["sweep", s(&file), "--backend", "cpu", "--out", s(&out)])
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let tdir = loop {
        if let Some(t) = find_train_dir(&out) {
            break t;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the sweep's train never started"
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    let _ = c.kill(); // SIGKILL: the sweep cannot pass anything on itself
    let _ = c.wait();
    // The child stops (its lock comes free) within a few episodes, with a checkpoint.
    let t0 = Instant::now();
    let f = std::fs::File::open(tdir.join(".lock")).unwrap();
    while f.try_lock().is_err() {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the sweep's train outlived the sweep"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    // The message follows the lock's release (it is printed after `train` returns).
    let log_path = tdir.parent().unwrap().join("train.log");
    let t0 = Instant::now();
    loop {
        let log = std::fs::read_to_string(&log_path).unwrap();
        if log.contains("interrupted") {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "{log}");
        std::thread::sleep(Duration::from_millis(10));
    }
    let _ = std::fs::remove_dir_all(&d);
}
