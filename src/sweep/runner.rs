//! Running the grid: each step (`train`, `eval`) of a run as a subprocess of this binary, runs
//! `jobs` at a time, or a single run (what a Slurm task does).

use super::rundir::{check_same_sweep, RunMean, RunRecord, MARKER};
use super::{
    git_commit, has_checkpoint, is_complete, read_metrics, run_dir, write_tables, CheckpointRecord,
    MethodKind, Run, RunKind, Sweep, SweepError,
};
use crate::report;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

/// Where and how runs execute.
#[derive(Debug, Clone)]
pub struct Exec {
    /// The `acp-gpu` binary that runs each step (normally `std::env::current_exe()`).
    pub exe: PathBuf,
    /// The sweep directory; runs go to `OUT/runs/NAME`.
    pub out: PathBuf,
    /// `--backend` passed to every run.
    pub backend: String,
    /// Runs in parallel.
    pub jobs: usize,
}

/// What happened to one run.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// Finished now, in `wall_s` seconds.
    Done { wall_s: f64 },
    /// Already complete from an earlier sweep.
    Skipped,
}

fn run_err(run: &Run, reason: impl Into<String>) -> SweepError {
    SweepError::Run {
        name: run.name.clone(),
        reason: reason.into(),
    }
}

/// Runs one step (`eval` or `train`) as a subprocess, logging to `DIR/STEP.log`.
fn step(
    exec: &Exec,
    run: &Run,
    dir: &Path,
    label: &str,
    args: &[String],
) -> Result<(), SweepError> {
    let log_path = dir.join(format!("{label}.log"));
    let log = std::fs::File::create(&log_path)
        .map_err(|e| run_err(run, format!("{}: {e}", log_path.display())))?;
    let log2 = log
        .try_clone()
        .map_err(|e| run_err(run, format!("{}: {e}", log_path.display())))?;
    let mut cmd = Command::new(&exec.exe);
    cmd.args(args).stdin(Stdio::null()).stdout(log).stderr(log2);
    // Each child uses rayon over all cores; with several jobs, share the cores out instead of
    // oversubscribing them (unless the user chose a thread count).
    if exec.jobs > 1 && std::env::var_os("RAYON_NUM_THREADS").is_none() {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        cmd.env("RAYON_NUM_THREADS", (cores / exec.jobs).max(1).to_string());
    }
    stop_with_parent(&mut cmd);
    let status = cmd
        .status()
        .map_err(|e| run_err(run, format!("cannot start {}: {e}", exec.exe.display())))?;
    if status.success() {
        return Ok(());
    }
    let text =
        crate::bounded::read_to_string(&log_path, crate::bounded::RESULT_BYTES).unwrap_or_default();
    let last = text
        .lines()
        .rev()
        .find(|l| l.starts_with("error"))
        .or_else(|| text.lines().last())
        .unwrap_or("")
        .to_string();
    Err(run_err(
        run,
        format!(
            "`{label}` exited with {} ({}): {last}",
            status.code().map_or("a signal".into(), |c| c.to_string()),
            log_path.display()
        ),
    ))
}

/// A checkpoint method's file, still the one the sweep checked (a long sweep, or a Slurm task
/// started later, could otherwise evaluate a replaced checkpoint under the old label).
fn checked_checkpoint(run: &Run, c: &super::CheckpointRef) -> Result<String, SweepError> {
    let now = crate::bounded::read(&c.path, crate::bounded::TENSOR_FILE_BYTES)
        .map_err(|e| run_err(run, format!("checkpoint `{}`: {e}", c.path.display())))?;
    if report::sha256::sha256_hex(&now) != c.sha256 {
        return Err(run_err(
            run,
            format!(
                "checkpoint `{}` changed after the sweep file was loaded",
                c.path.display()
            ),
        ));
    }
    Ok(c.path.display().to_string())
}

/// What `run.json` records of the run's method.
fn run_kind(run: &Run) -> RunKind {
    match &run.kind {
        MethodKind::Baseline => RunKind::Baseline {
            baseline: super::spec::split_safety(&run.method).0.to_string(),
        },
        MethodKind::Checkpoint(c) => RunKind::Checkpoint {
            checkpoint: CheckpointRecord {
                spec: c.spec.clone(),
                path: c.path.display().to_string(),
                sha256: c.sha256.clone(),
                bytes: c.bytes,
            },
        },
        MethodKind::Learned {
            algo,
            arch,
            pretrain,
        } => RunKind::Learned {
            algo: algo.to_string(),
            arch: arch.to_string(),
            pretrain: pretrain.to_string(),
        },
    }
}

/// Runs `run` unless it is complete. A learned run killed during training continues from its
/// last checkpoint (`train --resume`), one killed before its first checkpoint starts over.
pub fn execute(
    sweep: &Sweep,
    exec: &Exec,
    run: &Run,
    commit: Option<&str>,
) -> Result<Outcome, SweepError> {
    if is_complete(&exec.out, run) {
        return Ok(Outcome::Skipped);
    }
    let dir = run_dir(&exec.out, run);
    report::ensure_dir(&dir)?;
    let started = Instant::now();
    let started_unix = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    // The child reads exactly the config recorded here, so the run directory says what ran.
    let cfg_path = dir.join("config.toml");
    report::write_atomic(&cfg_path, run.config.to_toml().as_bytes())?;
    let p = |x: &Path| x.display().to_string();
    let mut commands: Vec<Vec<String>> = Vec::new();
    let mut resumed = false;
    let policy = match &run.kind {
        MethodKind::Baseline => super::spec::split_safety(&run.method).0.to_string(),
        MethodKind::Checkpoint(c) => checked_checkpoint(run, c)?,
        MethodKind::Learned {
            algo,
            arch,
            pretrain,
        } => {
            let tdir = dir.join("train");
            resumed = has_checkpoint(&tdir);
            if !resumed && tdir.exists() {
                std::fs::remove_dir_all(&tdir)
                    .map_err(|e| run_err(run, format!("{}: {e}", tdir.display())))?;
            }
            let mut a: Vec<String> = vec![
                "train".into(),
                "--config".into(),
                p(&cfg_path),
                "--algo".into(),
                algo.to_string(),
                "--arch".into(),
                arch.to_string(),
                "--pretrain".into(),
                pretrain.to_string(),
                "--seed".into(),
                run.seed.to_string(),
                if resumed { "--resume" } else { "--out" }.into(),
                p(&tdir),
                "--backend".into(),
                exec.backend.clone(),
            ];
            if let Some(n) = sweep.file.train.iterations {
                a.extend(["--iterations".into(), n.to_string()]);
            }
            if let Some(n) = sweep.file.train.envs {
                a.extend(["--envs".into(), n.to_string()]);
            }
            step(exec, run, &dir, "train", &a)?;
            commands.push(a);
            p(&tdir.join("best.safetensors"))
        }
    };
    let mut a: Vec<String> = vec![
        "eval".into(),
        "--config".into(),
        p(&cfg_path),
        "--policy".into(),
        policy,
        "--episodes".into(),
        run.episodes.to_string(),
        "--seed".into(),
        run.eval_seed.to_string(),
        "--out".into(),
        p(&dir),
        "--backend".into(),
        exec.backend.clone(),
    ];
    if !sweep.file.trajectory {
        a.push("--no-trajectory".into());
    }
    if let Some(on) = super::spec::split_safety(&run.method).1 {
        a.extend(["--safety".into(), if on { "on" } else { "off" }.into()]);
    }
    step(exec, run, &dir, "eval", &a)?;
    commands.push(a);
    let wall_s = started.elapsed().as_secs_f64();

    let m = read_metrics(&dir).map_err(|r| run_err(run, r))?;
    let doc = RunRecord {
        name: run.name.clone(),
        index: run.index,
        method: run.method.clone(),
        kind: run_kind(run),
        point: run.point.iter().cloned().collect(),
        sets: run.sets.clone(),
        seed: run.seed,
        eval_seed: run.eval_seed,
        episodes: run.episodes,
        backend: m.backend.clone(),
        git_commit: commit.map(str::to_string),
        acp_gpu_version: env!("CARGO_PKG_VERSION").to_string(),
        sweep_file: p(&sweep.path),
        started_unix,
        wall_s,
        commands,
        train_resumed: resumed,
        mean: RunMean {
            acs: m.acs,
            fairness: m.fairness,
            energy_used_j: m.energy_j,
            failed: m.failed,
        },
    };
    let bytes = serde_json::to_vec_pretty(&doc).map_err(|e| run_err(run, e.to_string()))?;
    report::write_atomic(&dir.join("run.json"), &bytes)?;
    report::write_atomic(&dir.join(MARKER), format!("{wall_s:.3}\n").as_bytes())?;
    Ok(Outcome::Done { wall_s })
}

/// Summary of [`run_all`].
#[derive(Debug, Clone, Default)]
pub struct RunReport {
    pub done: usize,
    pub skipped: usize,
    pub failed: Vec<String>,
}

/// Runs every incomplete run of `sweep`, `exec.jobs` at a time, then writes the tables.
/// A failed run does not stop the others, and the sweep then reports the failures.
pub fn run_all(sweep: &Sweep, exec: &Exec) -> Result<RunReport, SweepError> {
    // One sweep per directory at a time (each run's own directory is locked by its process).
    let _lock = report::rundir::lock(&exec.out)?;
    report::rundir::remove_temporaries(&exec.out);
    check_same_sweep(sweep, &exec.out)?;
    // A copy of the sweep file makes the sweep directory self-describing as well.
    if let Ok(text) = crate::bounded::read(&sweep.path, crate::bounded::CONFIG_BYTES) {
        report::write_atomic(&exec.out.join("sweep.toml"), &text)?;
    }
    let commit = git_commit(sweep.path.parent().unwrap_or_else(|| Path::new(".")));
    let mut rep = RunReport::default();
    let mut todo: Vec<&Run> = Vec::new();
    for r in &sweep.runs {
        if is_complete(&exec.out, r) {
            rep.skipped += 1;
        } else {
            todo.push(r);
        }
    }
    crate::progress!(
        "sweep {}: {} runs, {} already complete, {} to run with {} job(s)",
        sweep.path.display(),
        sweep.runs.len(),
        rep.skipped,
        todo.len(),
        exec.jobs
    );
    let next = AtomicUsize::new(0);
    let finished = AtomicUsize::new(0);
    let results: Mutex<Vec<(usize, Result<Outcome, SweepError>)>> = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..exec.jobs.max(1).min(todo.len().max(1)) {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(run) = todo.get(i) else { break };
                let r = execute(sweep, exec, run, commit.as_deref());
                let k = finished.fetch_add(1, Ordering::Relaxed) + 1;
                match &r {
                    Ok(Outcome::Done { wall_s }) => {
                        crate::progress!("[{k}/{}] {} done in {wall_s:.2} s", todo.len(), run.name)
                    }
                    Ok(Outcome::Skipped) => {
                        crate::progress!("[{k}/{}] {} already complete", todo.len(), run.name)
                    }
                    Err(e) => crate::progress!("[{k}/{}] {} FAILED: {e}", todo.len(), run.name),
                }
                if let Ok(mut v) = results.lock() {
                    v.push((run.index, r));
                }
            });
        }
    });
    let mut results = results.into_inner().unwrap_or_default();
    results.sort_by_key(|(i, _)| *i);
    for (_, r) in results {
        match r {
            Ok(Outcome::Done { .. }) => rep.done += 1,
            Ok(Outcome::Skipped) => rep.skipped += 1,
            Err(e) => rep.failed.push(e.to_string()),
        }
    }
    write_tables(sweep, &exec.out)?;
    if let Some(first) = rep.failed.first() {
        return Err(SweepError::Failed {
            failed: rep.failed.len(),
            total: todo.len(),
            first: first.clone(),
        });
    }
    Ok(rep)
}

/// Runs the single run `index` (a Slurm task). `expected` guards against a sweep file edited
/// after the script was written. Does not write the tables (tasks would race); `--collect` does.
pub fn run_index(
    sweep: &Sweep,
    exec: &Exec,
    index: usize,
    expected: Option<&str>,
) -> Result<(Run, Outcome), SweepError> {
    let run = sweep.runs.get(index).ok_or(SweepError::RunIndex {
        index,
        runs: sweep.runs.len(),
    })?;
    if let Some(e) = expected {
        if e != run.name {
            return Err(SweepError::RunName {
                index,
                expected: e.to_string(),
                actual: run.name.clone(),
            });
        }
    }
    report::ensure_dir(&exec.out)?;
    check_same_sweep(sweep, &exec.out)?;
    let commit = git_commit(sweep.path.parent().unwrap_or_else(|| Path::new(".")));
    let o = execute(sweep, exec, run, commit.as_deref())?;
    Ok((run.clone(), o))
}

/// Linux: the child gets SIGHUP when the sweep dies (even by SIGKILL), so a killed sweep
/// leaves no run going on alone; a `train` child then stops at its next episode boundary with
/// a checkpoint that the next sweep resumes (SIGHUP, not SIGTERM: the kernel sends it once per
/// exiting thread of the sweep, and a second SIGTERM would stop the child at once, without
/// that checkpoint; `crate::signal`). Elsewhere nothing changes.
fn stop_with_parent(cmd: &mut Command) {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt;
        // SAFETY: prctl and getppid are async-signal-safe; the closure allocates nothing.
        unsafe {
            cmd.pre_exec(|| {
                // A sweep started under nohup passes SIGHUP on as ignored; the child must hear it.
                libc::signal(libc::SIGHUP, libc::SIG_DFL);
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGHUP) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // The parent may have died before the prctl: then there is nobody to wait for.
                if libc::getppid() == 1 {
                    return Err(std::io::Error::from_raw_os_error(libc::ESRCH));
                }
                Ok(())
            });
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = cmd;
}
