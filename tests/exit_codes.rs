//! The one exit-code table of docs/RELIABILITY.md, per command (issue 39, families 3 and 6):
//! 0 done, 2 bad input, 130 interrupted by SIGINT or SIGTERM, 1 a failure of a valid command.
//! A full stdout (`> /dev/full`) is exit 1 with a message, a closed one (`| head`) exit 1 without
//! one, a full stderr changes nothing but the message; never a panic.

mod common;

use common::cli::{bin, out_text, s};
use std::path::PathBuf;
use std::process::{Child, Output, Stdio};
use std::time::{Duration, Instant};

fn tmp(name: &str) -> PathBuf {
    common::cli::tmp("exit", name)
}

fn dev_full() -> Stdio {
    Stdio::from(
        std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .expect("/dev/full"),
    )
}

/// A command of each kind that prints result lines on stdout and exits 0 normally.
fn printing_commands(out: &std::path::Path) -> Vec<Vec<String>> {
    let o = s(out);
    let v = |a: &[&str]| a.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    vec![
        v(&["info"]),
        common::cli::ci_eval("random", "2", out),
        v(&["sweep", "configs/sweeps/uavs.toml", "--out", o, "--list"]),
        v(&[
            "bench",
            "env",
            "--backend",
            "cpu",
            "--config",
            "configs/ci-small.toml",
            "--envs",
            "2",
            "--steps",
            "2",
        ]),
    ]
}

#[test]
fn a_full_stdout_is_exit_1_with_one_message_and_no_panic() {
    let out = tmp("full");
    for a in printing_commands(&out) {
        let o = bin()
            .args(&a)
            .stdout(dev_full())
            .stderr(Stdio::piped())
            .output()
            .unwrap();
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{a:?}: {}", out_text(&o));
        assert!(!e.contains("panicked"), "{a:?}: {e}");
        let errs: Vec<&str> = e.lines().filter(|l| l.starts_with("error")).collect();
        assert_eq!(errs.len(), 1, "{a:?}: {e}");
        assert!(errs[0].contains("writing to stdout"), "{a:?}: {e}");
        let _ = std::fs::remove_dir_all(&out);
    }
}

#[test]
fn a_closed_stdout_ends_quietly_with_exit_1() {
    // More than a pipe's buffer (64 KiB) of table: the write fails whenever the reader left.
    let out = tmp("pipe");
    let mut c = bin()
        .args(common::cli::ci_eval("random", "2000", &out))
        .arg("--no-trajectory")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(c.stdout.take());
    let o = c.wait_with_output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{}", out_text(&o));
    assert!(e.trim().is_empty(), "not quiet: {e}");
    // The result itself was committed before the table was printed.
    assert!(out.join("metrics.json").exists());
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_full_stderr_keeps_the_exit_code_and_does_not_panic() {
    // A panic would be exit 101: its message cannot be written either.
    for (a, code) in [
        (
            vec!["eval", "--config", "/dev/zero", "--policy", "random"],
            2,
        ),
        (vec!["plot", "/nonexistent/log.jsonl", "--out", "x.svg"], 2),
        (vec!["info"], 0),
    ] {
        let o = bin()
            .args(&a)
            .args(if a[0] == "eval" {
                &["--out", "/nonexistent/x"][..]
            } else {
                &[]
            })
            .stdout(Stdio::null())
            .stderr(dev_full())
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(code), "{a:?}");
    }
}

fn sigterm(c: &Child) {
    // SAFETY: kill(2) on a child's pid; no memory is involved.
    assert_eq!(unsafe { libc::kill(c.id() as i32, libc::SIGTERM) }, 0);
}

/// Starts `args`, sends SIGTERM once it has run for `after`, returns its output (killing it,
/// and failing, if it does not end within a minute).
fn terminated(args: &[&str], after: Duration) -> Output {
    let mut c = bin()
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(after);
    assert!(
        c.try_wait().unwrap().is_none(),
        "{args:?} ended before the signal: the test proves nothing"
    );
    sigterm(&c);
    let t0 = Instant::now();
    while c.try_wait().unwrap().is_none() {
        if t0.elapsed() > Duration::from_secs(60) {
            let _ = c.kill();
            panic!("{args:?}: still running a minute after SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    c.wait_with_output().unwrap()
}

#[test]
fn sigterm_is_exit_130_for_every_long_command() {
    let out = tmp("term");
    let o = s(&out);
    let after = Duration::from_millis(800);
    let train = [
        "train",
        "--backend",
        "cpu",
        "--config",
        "configs/ci-small.toml",
        "--envs",
        "2",
        "--iterations",
        "100000",
        "--set",
        "train.bc_max_epochs=1",
        "--out",
        o,
    ];
    let eval = [
        "eval",
        "--backend",
        "cpu",
        "--policy",
        "astar",
        "--episodes",
        "1000",
        "--out",
        o,
    ];
    let sweep = [
        "sweep",
        "configs/sweeps/uavs.toml",
        "--backend",
        "cpu",
        "--out",
        o,
    ];
    let bench = ["bench", "env", "--backend", "cpu", "--steps", "1000000"];
    for a in [&train[..], &eval, &sweep, &bench] {
        let r = terminated(a, after);
        assert_eq!(r.status.code(), Some(130), "{a:?}: {}", out_text(&r));
        assert!(
            !String::from_utf8_lossy(&r.stderr).contains("panicked"),
            "{a:?}"
        );
        let _ = std::fs::remove_dir_all(&out);
    }
}

#[test]
fn bad_input_is_exit_2_for_every_command() {
    let out = tmp("bad");
    let o = s(&out);
    for a in [
        &["eval", "--policy", "nope", "--out", o][..],
        &["train", "--algo", "nope", "--out", o],
        &["render", "/nonexistent-run", "--out", "x.svg"],
        &["plot", "/nonexistent/log.jsonl", "--out", "x.svg"],
        &["sweep", "/nonexistent/sweep.toml", "--out", o],
        &["bench", "nope"],
        &["nn", "dump", "--arch", "nope", "--out", o],
        &["info", "--nope"],
    ] {
        let r = bin().args(a).output().unwrap();
        assert_eq!(r.status.code(), Some(2), "{a:?}: {}", out_text(&r));
    }
    let _ = std::fs::remove_dir_all(&out);
}
