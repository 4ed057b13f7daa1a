//! `sweep`: expansion of the shipped grids (sizes, names, per-run configs), a real sweep of
//! baselines on configs/ci-small.toml that is partly undone and resumed, the Slurm script (parsed
//! by `bash -n`, names every run, and one task actually run through it), `--collect` over a fake
//! finished grid with hand-computed means and standard deviations, and bad input.

use acp_gpu::sweep::{self, MethodKind, Sweep};
use std::path::{Path, PathBuf};
mod common;

use common::cli::{assert_user_error, out_text, run, s};
use std::process::Command;

fn tmp(name: &str) -> PathBuf {
    let d = common::cli::tmp("sweep", name);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn shipped_sweeps_expand_to_the_paper_grids() {
    let all = 4 + 8 + 3; // baselines + learned variants + shipped checkpoints
    for (file, key, points, values) in [
        (
            "uavs",
            "env.num_uavs",
            6,
            vec!["3", "4", "5", "6", "7", "8"],
        ),
        (
            "coverage",
            "env.coverage_range_m",
            6,
            vec!["150", "175", "200", "225", "250", "275"],
        ),
        (
            "pois",
            "env.num_pois",
            6,
            vec!["25", "36", "49", "64", "81", "100"],
        ),
    ] {
        let sw = Sweep::load(Path::new(&format!("configs/sweeps/{file}.toml")), &[]).unwrap();
        assert_eq!(sw.runs.len(), all * points * 5, "{file}");
        assert_eq!(
            sw.runs[0].name,
            format!("acs-first__{key}={}__seed0", values[0])
        );
        assert_eq!(
            sw.runs[4].name,
            format!("acs-first__{key}={}__seed4", values[0])
        );
        assert_eq!(
            sw.runs[5].name,
            format!("acs-first__{key}={}__seed0", values[1])
        );
        let got: Vec<&str> = sw.runs[..30]
            .iter()
            .step_by(5)
            .map(|r| r.point[0].1.as_str())
            .collect();
        assert_eq!(got, values, "{file}");
        for (i, r) in sw.runs.iter().enumerate() {
            assert_eq!(r.index, i);
            assert_eq!(r.eval_seed, r.seed * 1000, "disjoint episodes per seed");
            let want_eps = if r.method == "astar" { 2 } else { 8 };
            assert_eq!(r.episodes, want_eps, "{}", r.name);
            let v: f64 = r.point[0].1.parse().unwrap();
            let c = &r.config.env;
            let actual = match key {
                "env.num_uavs" => c.num_uavs as f64,
                "env.coverage_range_m" => c.coverage_range_m as f64,
                _ => c.num_pois as f64,
            };
            assert_eq!(
                actual, v,
                "{}: the run's config carries its axis value",
                r.name
            );
            // Everything else is the paper scenario.
            assert_eq!(c.slots, 256);
        }
        let names: std::collections::HashSet<_> = sw.runs.iter().map(|r| &r.name).collect();
        assert_eq!(names.len(), sw.runs.len(), "unique names");
    }
    let sw = Sweep::load(Path::new("configs/sweeps/layouts.toml"), &[]).unwrap();
    assert_eq!(sw.runs.len(), all * 2 * 4 * 5);
    assert_eq!(
        sw.runs[0].name,
        "acs-first__env.layout=uniform__env.num_pois=25__seed0"
    );
    assert_eq!(
        sw.runs[20].name,
        "acs-first__env.layout=clustered__env.num_pois=25__seed0"
    );
    let learned: Vec<&str> = sw
        .runs
        .iter()
        .filter(|r| matches!(r.kind, MethodKind::Learned { .. }))
        .map(|r| r.method.as_str())
        .collect();
    assert_eq!(learned.len(), 8 * 40);
    let r = sw
        .runs
        .iter()
        .find(|r| r.method == "ddpg-trans-nopre")
        .unwrap();
    assert_eq!(
        r.kind,
        MethodKind::Learned {
            algo: "ddpg",
            arch: "transformer",
            pretrain: "off"
        }
    );
    // --methods restricts the grid.
    let only = Sweep::load(
        Path::new("configs/sweeps/uavs.toml"),
        &["f-first".into(), "random".into()],
    )
    .unwrap();
    assert_eq!(only.runs.len(), 2 * 6 * 5);
    assert!(only
        .runs
        .iter()
        .all(|r| r.method == "f-first" || r.method == "random"));
}

/// `[train]` of a sweep that trains in seconds (the settings of tests/train_cli.rs).
fn fast_train(iterations: u32) -> String {
    format!(
        "[train]\niterations = {iterations}\nenvs = 4\nset = [\"train.bc_max_epochs=2\", \
         \"train.warmup_slots=64\", \"train.eval_every=2\", \"train.eval_episodes=2\", \
         \"train.batch_slots=16\", \"train.updates_per_iter=2\", \"train.actor_delay_iters=1\", \
         \"train.replay_bytes=4000000\"]\n"
    )
}

/// A sweep of ci-small: 2 baselines + 1 learned method x 2 UAV counts x 2 seeds, 2 episodes.
fn small_sweep(d: &Path) -> PathBuf {
    let cfg = std::fs::canonicalize("configs/ci-small.toml").unwrap();
    let text = format!(
        "config = {:?}\nmethods = [\"acs-first\", \"random\", \"ddpg-trans\"]\nseeds = [0, 1]\nepisodes = 2\n\
         {}[[axis]]\nkey = \"env.num_uavs\"\nvalues = [2, 3]\n",
        cfg.display().to_string(),
        fast_train(2)
    );
    let p = d.join("small.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn mtime(p: &Path) -> std::time::SystemTime {
    std::fs::metadata(p).unwrap().modified().unwrap()
}

#[test]
fn a_partly_finished_sweep_resumes_where_it_stopped() {
    let d = tmp("resume");
    let file = small_sweep(&d);
    let out = d.join("out");
    let o = run(&[
        "sweep",
        s(&file),
        "--out",
        s(&out),
        "--jobs",
        "2",
        "--backend",
        "cpu",
    ]);
    assert!(o.status.success(), "{}", out_text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("12 runs done"), "{stdout}");
    let sw = Sweep::load(&file, &[]).unwrap();
    let runs: Vec<_> = sw
        .runs
        .iter()
        .filter(|r| r.kind == MethodKind::Baseline)
        .collect();
    assert_eq!(runs.len(), 8);
    for r in &runs {
        let dir = sweep::run_dir(&out, r);
        assert!(dir.join(sweep::MARKER).is_file(), "{}", r.name);
        // Self-describing: the config it ran, seeds, backend, timing, commit field.
        let j: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join("run.json")).unwrap()).unwrap();
        assert_eq!(j["seed"], r.seed);
        assert_eq!(j["eval_seed"], r.seed * 1000);
        assert_eq!(j["backend"], "cpu");
        assert!(j["wall_s"].as_f64().unwrap() > 0.0);
        assert!(j.get("git_commit").is_some());
        let cfg = acp_gpu::config::Config::load(Some(&dir.join("config.toml")), &[]).unwrap();
        assert_eq!(cfg.env.num_uavs.to_string(), r.point[0].1);
        let m: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join("metrics.json")).unwrap()).unwrap();
        assert_eq!(m["episodes"][1]["seed"], r.seed * 1000 + 1);
        assert_eq!(m["config"]["env"]["num_uavs"].to_string(), r.point[0].1);
    }
    for r in sw.runs.iter().filter(|r| r.kind != MethodKind::Baseline) {
        let dir = sweep::run_dir(&out, r);
        assert!(sweep::is_complete(&out, r), "{}", r.name);
        assert!(dir.join("train/best.safetensors").is_file(), "{}", r.name);
        // The [train] options reached the trainer (2 RL iterations) and the recorded config.
        let rl = rl_iterations(&dir.join("train"));
        assert_eq!(rl, vec![0, 1], "{}", r.name);
        let cfg = acp_gpu::config::Config::load(Some(&dir.join("config.toml")), &[]).unwrap();
        assert_eq!(cfg.train.bc_max_epochs, 2);
    }

    // "Kill" the sweep: one run lost its marker (killed before the end), one never started.
    let kept = sweep::run_dir(&out, runs[0]).join("metrics.json");
    let kept_time = mtime(&kept);
    std::fs::remove_file(sweep::run_dir(&out, runs[3]).join(sweep::MARKER)).unwrap();
    std::fs::remove_dir_all(sweep::run_dir(&out, runs[6])).unwrap();
    let o = run(&["sweep", s(&file), "--out", s(&out), "--backend", "cpu"]);
    assert!(o.status.success(), "{}", out_text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("10 already complete, 2 to run"), "{stdout}");
    assert!(
        stdout.contains(&runs[3].name) && stdout.contains(&runs[6].name),
        "{stdout}"
    );
    assert!(
        !stdout.contains(&format!("{} done", runs[0].name)),
        "{stdout}"
    );
    assert_eq!(mtime(&kept), kept_time, "a complete run is not redone");
    for r in &runs {
        assert!(sweep::is_complete(&out, r));
    }

    // The tables: means over the 2 seeds, recomputed here from the runs' metrics.
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert!(lines[0].starts_with("method,env.num_uavs,runs_done,runs_total,acs_mean,acs_std"));
    assert_eq!(lines.len(), 1 + 3 * 2, "{csv}");
    let acs: Vec<f64> = runs[..2]
        .iter()
        .map(|r| sweep::read_metrics(&sweep::run_dir(&out, r)).unwrap().acs)
        .collect();
    let row: Vec<&str> = lines[1].split(',').collect();
    assert_eq!(&row[..4], &["acs-first", "2", "2", "2"]);
    let mean: f64 = row[4].parse().unwrap();
    let sd: f64 = row[5].parse().unwrap();
    assert!((mean - (acs[0] + acs[1]) / 2.0).abs() < 1e-6);
    assert!((sd - (acs[0] - acs[1]).abs() / 2f64.sqrt()).abs() < 1e-6);
    let ddpg: Vec<&str> = lines[5].split(',').collect();
    assert_eq!(&ddpg[..4], &["ddpg-trans", "2", "2", "2"]);
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    assert!(md.contains("12 of 12 runs complete"), "{md}");
}

/// The RL iterations of a training directory's log.jsonl.
fn rl_iterations(tdir: &Path) -> Vec<u64> {
    std::fs::read_to_string(tdir.join("log.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|v| v["phase"] == "rl")
        .map(|v| v["iteration"].as_u64().unwrap())
        .collect()
}

/// Log lines without wall-clock fields (`time/*`), which differ between runs by nature.
fn log_without_time(tdir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(tdir.join("log.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            v.as_object_mut()
                .unwrap()
                .retain(|k, _| !k.starts_with("time/"));
            v
        })
        .collect()
}

#[test]
fn a_learned_run_killed_mid_training_resumes_from_its_checkpoint() {
    let d = tmp("learned");
    let cfg = std::fs::canonicalize("configs/ci-small.toml").unwrap();
    let write = |iterations: u32| {
        let text = format!(
            "config = {:?}\nmethods = [\"ddpg-trans\"]\nseeds = [0]\nepisodes = 1\n{}",
            cfg.display().to_string(),
            fast_train(iterations)
        );
        let p = d.join("learned.toml");
        std::fs::write(&p, text).unwrap();
        p
    };
    let file = write(2);
    let out = d.join("out");
    let sweep_ok = || {
        let o = run(&["sweep", s(&file), "--out", s(&out), "--backend", "cpu"]);
        assert!(o.status.success(), "{}", out_text(&o));
        String::from_utf8_lossy(&o.stdout).to_string()
    };
    let stdout = sweep_ok();
    assert!(stdout.contains("1 runs done"), "{stdout}");
    let sw = Sweep::load(&file, &[]).unwrap();
    let dir = sweep::run_dir(&out, &sw.runs[0]);
    let tdir = dir.join("train");
    let run_json = || -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(dir.join("run.json")).unwrap()).unwrap()
    };
    assert_eq!(run_json()["train_resumed"], false);
    assert_eq!(rl_iterations(&tdir), vec![0, 1]);
    let first = log_without_time(&tdir);

    // Killed mid-training: the state of a 4-iteration run stopped after its checkpoint at
    // iteration 2 (a checkpoint, no COMPLETE). The sweep must continue it with `train --resume`
    // (a fresh `train` into this directory is refused) and keep what was trained: the sentinel
    // survives only if the directory is not started over.
    std::fs::remove_file(dir.join(sweep::MARKER)).unwrap();
    std::fs::write(tdir.join("sentinel"), b"").unwrap();
    write(4); // same path: the sweep file now asks for 4 iterations
    let stdout = sweep_ok();
    assert!(stdout.contains("1 runs done"), "{stdout}");
    let j = run_json();
    assert_eq!(j["train_resumed"], true, "{j}");
    assert!(
        j["commands"][0]
            .as_array()
            .unwrap()
            .iter()
            .any(|a| a == "--resume"),
        "{j}"
    );
    assert!(
        tdir.join("sentinel").is_file(),
        "the training directory was started over"
    );
    assert_eq!(rl_iterations(&tdir), vec![0, 1, 2, 3]);
    let resumed = log_without_time(&tdir);
    assert_eq!(
        &resumed[..first.len()],
        &first[..],
        "resume keeps the trained part"
    );
    assert!(sweep::is_complete(&out, &sw.runs[0]));
    assert!(std::fs::read_to_string(dir.join("train.log"))
        .unwrap()
        .contains("resuming"));

    // Killed before its first checkpoint (during pre-training): nothing to resume, and a fresh
    // `train` refuses the half-written directory, so the sweep starts it over.
    std::fs::remove_file(dir.join(sweep::MARKER)).unwrap();
    std::fs::remove_dir_all(tdir.join("checkpoints")).unwrap();
    std::fs::create_dir_all(tdir.join("checkpoints")).unwrap();
    let _ = sweep_ok();
    assert_eq!(run_json()["train_resumed"], false);
    assert!(!tdir.join("sentinel").exists());
    assert_eq!(rl_iterations(&tdir), vec![0, 1, 2, 3]);
    assert!(sweep::is_complete(&out, &sw.runs[0]));
}

#[test]
fn slurm_script_parses_names_every_run_and_runs_a_task() {
    let d = tmp("slurm");
    let file = small_sweep(&d);
    let out = d.join("out");
    let o = run(&[
        "sweep",
        s(&file),
        "--out",
        s(&out),
        "--emit",
        "slurm",
        "--backend",
        "cpu",
    ]);
    assert!(o.status.success(), "{}", out_text(&o));
    let script = out.join("sweep.slurm");
    let text = std::fs::read_to_string(&script).unwrap();
    let st = Command::new("bash")
        .arg("-n")
        .arg(&script)
        .status()
        .unwrap();
    assert!(st.success(), "bash -n: {text}");
    assert!(text.contains("#SBATCH --array=0-11\n"), "{text}");
    let sw = Sweep::load(&file, &[]).unwrap();
    for r in &sw.runs {
        assert!(
            text.contains(&format!("'{}'  # {}\n", r.name, r.index)),
            "{} missing",
            r.name
        );
    }
    // #SBATCH lines are only read before the first command.
    let first_cmd = text.lines().position(|l| !l.starts_with('#')).unwrap();
    let last_sbatch = text
        .lines()
        .collect::<Vec<_>>()
        .iter()
        .rposition(|l| l.starts_with("#SBATCH"))
        .unwrap();
    assert!(last_sbatch < first_cmd);
    // Task 5 run by hand as Slurm would: it completes that run only.
    let o = Command::new("bash")
        .arg(&script)
        .env("SLURM_ARRAY_TASK_ID", "5")
        .env("ACP_GPU_BIN", env!("CARGO_BIN_EXE_acp-gpu"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", out_text(&o));
    assert!(sweep::is_complete(&out, &sw.runs[5]));
    assert!(!sweep::is_complete(&out, &sw.runs[4]));
    let o = run(&["sweep", s(&file), "--out", s(&out), "--list"]);
    let listed = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(
        listed.contains(&format!("{} complete", sw.runs[5].name)),
        "{listed}"
    );
    assert!(
        !listed.contains(&format!("{} complete", sw.runs[4].name)),
        "{listed}"
    );
    assert!(listed.contains("12 runs"), "{listed}");
    // The guard: a task whose name no longer matches the grid refuses to run.
    let o = run(&[
        "sweep",
        s(&file),
        "--out",
        s(&out),
        "--run-index",
        "4",
        "--run-name",
        "other",
    ]);
    assert_user_error(&o, "changed after `--emit slurm`");
    let o = run(&["sweep", s(&file), "--out", s(&out), "--run-index", "12"]);
    assert_user_error(&o, "--run-index 12");
}

/// Writes a finished run by hand: metrics.json with the given means and the marker.
fn fake_run(out: &Path, name: &str, acs: f64, fairness: f64, energy: f64, failed: f64) {
    let dir = out.join("runs").join(name);
    std::fs::create_dir_all(&dir).unwrap();
    let m = serde_json::json!({"backend": "cpu", "mean": {
        "acs": acs, "fairness": fairness, "energy_used_j": energy, "failed": failed}});
    std::fs::write(dir.join("metrics.json"), m.to_string()).unwrap();
    std::fs::write(dir.join(sweep::MARKER), "1\n").unwrap();
}

#[test]
fn collect_over_a_fake_finished_grid() {
    let d = tmp("collect");
    let file = d.join("g.toml");
    std::fs::write(
        &file,
        "methods = [\"f-first\", \"astar\"]\nseeds = [0, 1, 2]\nepisodes = 1\n\
         [[axis]]\nkey = \"env.coverage_range_m\"\nvalues = [150, 275.5]\n",
    )
    .unwrap();
    let out = d.join("out");
    fake_run(
        &out,
        "f-first__env.coverage_range_m=150__seed0",
        0.2,
        0.9,
        1.0e6,
        0.0,
    );
    fake_run(
        &out,
        "f-first__env.coverage_range_m=150__seed1",
        0.4,
        0.7,
        2.0e6,
        1.0,
    );
    fake_run(
        &out,
        "f-first__env.coverage_range_m=150__seed2",
        0.6,
        0.8,
        3.0e6,
        0.5,
    );
    fake_run(
        &out,
        "f-first__env.coverage_range_m=275.5__seed1",
        0.5,
        0.5,
        1.5e6,
        0.0,
    );
    // Not complete (no marker): must not count.
    fake_run(
        &out,
        "astar__env.coverage_range_m=150__seed0",
        0.9,
        0.9,
        1e6,
        0.0,
    );
    std::fs::remove_file(
        out.join("runs/astar__env.coverage_range_m=150__seed0")
            .join(sweep::MARKER),
    )
    .unwrap();
    let o = run(&["sweep", s(&file), "--out", s(&out), "--collect"]);
    assert!(o.status.success(), "{}", out_text(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("collected 4 of 12 runs"));
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let rows: Vec<Vec<String>> = csv
        .lines()
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    assert_eq!(rows.len(), 5);
    let num = |r: usize, c: usize| rows[r][c].parse::<f64>().unwrap();
    assert_eq!(&rows[1][..4], &["f-first", "150", "3", "3"]);
    // acs 0.2, 0.4, 0.6: mean 0.4, sample std 0.2; fairness 0.9, 0.7, 0.8: 0.8, 0.1;
    // energy 1, 2, 3 MJ: 2000 kJ, 1000 kJ; failed 0, 1, 0.5: 0.5, 0.5.
    for (c, want) in [
        (4, 0.4),
        (5, 0.2),
        (6, 0.8),
        (7, 0.1),
        (8, 2000.0),
        (9, 1000.0),
        (10, 0.5),
        (11, 0.5),
    ] {
        assert!(
            (num(1, c) - want).abs() < 1e-9,
            "column {c}: {} vs {want}",
            num(1, c)
        );
    }
    assert_eq!(&rows[2][..4], &["f-first", "275.5", "1", "3"]);
    assert_eq!((num(2, 4), num(2, 5)), (0.5, 0.0), "one seed: std 0");
    assert_eq!(&rows[3][..4], &["astar", "150", "0", "3"]);
    assert_eq!(rows[3][4], "", "no complete run: empty cells");
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    assert!(
        md.contains("| method | coverage_range_m=150 | coverage_range_m=275.5 |"),
        "{md}"
    );
    assert!(
        md.contains("| f-first | 0.400 ± 0.200 | 0.500 (1/3) |"),
        "{md}"
    );
    assert!(md.contains("| astar | — | — |"), "{md}");

    // The same table as Figs. 11-12: a line per method with data, the axis values on x.
    let fig = acp_gpu::report::plot::read_results(&out.join("results.csv")).unwrap();
    assert_eq!(fig.x_values, vec!["150", "275.5"]);
    assert_eq!(fig.metrics, vec!["acs", "fairness"]);
    assert_eq!(fig.lines.len(), 1, "astar has no complete run");
    assert_eq!(fig.lines[0].points[0], vec![(0, 0.4, 0.2), (1, 0.5, 0.0)]);
    let svg = out.join("fig.svg");
    let o = run(&["plot", s(&out.join("results.csv")), "--out", s(&svg)]);
    assert!(o.status.success(), "{}", out_text(&o));
    let text = std::fs::read_to_string(&svg).unwrap();
    let mut r = quick_xml::Reader::from_str(&text);
    loop {
        match r.read_event().expect("well-formed SVG") {
            quick_xml::events::Event::Eof => break,
            _ => continue,
        }
    }
    assert!(text.contains("f-first") && text.contains("ACS (Fig. 11)"));
    let o = run(&["plot", s(&file), "--out", s(&svg)]);
    assert_eq!(
        o.status.code(),
        Some(2),
        "a TOML file is not a log: {}",
        out_text(&o)
    );
    // A cell that is neither empty nor a number is an error, not silently a missing point.
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let (head, body) = csv.split_once('\n').unwrap();
    let (first, rest) = body.split_once('\n').unwrap();
    let mut f: Vec<&str> = first.split(',').collect();
    let acs = head.split(',').position(|h| h == "acs_mean").unwrap();
    f[acs] = "n/a";
    let bad = out.join("bad-results.csv");
    std::fs::write(&bad, format!("{head}\n{}\n{rest}", f.join(","))).unwrap();
    assert_user_error(&run(&["plot", s(&bad), "--out", s(&svg)]), "line 2: `n/a`");
}

#[test]
fn bad_sweep_input_is_a_one_line_error() {
    let d = tmp("bad");
    let out = d.join("out");
    let write = |name: &str, text: &str| {
        let p = d.join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let base = "seeds = [0]\nepisodes = 1\n";
    let missing = d.join("no-such-sweep.toml");
    let o = run(&["sweep", s(&missing), "--out", s(&out)]);
    assert_user_error(&o, "no-such-sweep.toml");
    let p = write("m.toml", &format!("methods = [\"greedy\"]\n{base}"));
    assert_user_error(
        &run(&["sweep", s(&p), "--out", s(&out)]),
        "unknown method `greedy`",
    );
    let p = write(
        "k.toml",
        &format!("methods = [\"random\"]\n{base}[[axis]]\nkey = \"env.nope\"\nvalues = [1]\n"),
    );
    assert_user_error(&run(&["sweep", s(&p), "--out", s(&out)]), "env.nope");
    let p = write(
        "v.toml",
        &format!("methods = [\"random\"]\n{base}[[axis]]\nkey = \"env.num_pois\"\nvalues = [50]\n"),
    );
    assert_user_error(&run(&["sweep", s(&p), "--out", s(&out)]), "env.num_pois");
    // [train] set: only train.* keys, each checked like any --set.
    let p = write(
        "ts.toml",
        &format!("methods = [\"ddpg-trans\"]\n{base}[train]\nset = [\"env.num_uavs=4\"]\n"),
    );
    assert_user_error(
        &run(&["sweep", s(&p), "--out", s(&out)]),
        "only `train.*` keys",
    );
    let p = write(
        "tk.toml",
        &format!("methods = [\"ddpg-trans\"]\n{base}[train]\nset = [\"train.nope=1\"]\n"),
    );
    assert_user_error(&run(&["sweep", s(&p), "--out", s(&out)]), "train.nope");
    let p = write(
        "f.toml",
        &format!("methods = [\"random\"]\n{base}seed = 3\n"),
    );
    assert_user_error(&run(&["sweep", s(&p), "--out", s(&out)]), "seed");
    let p = write(
        "s.toml",
        "methods = [\"random\"]\nseeds = [0]\nepisodes = 1\nconfig = \"missing.toml\"\n",
    );
    assert_user_error(&run(&["sweep", s(&p), "--out", s(&out)]), "missing.toml");
    let p = write("ok.toml", &format!("methods = [\"random\"]\n{base}"));
    assert_user_error(
        &run(&["sweep", s(&p), "--out", s(&out), "--methods", "astar"]),
        "--methods",
    );
    assert_user_error(
        &run(&["sweep", s(&p), "--out", s(&out), "--jobs", "0"]),
        "--jobs",
    );
    // A bad value is reported once (it used to be repeated as the error's source).
    let p = write(
        "z.toml",
        &format!("methods = [\"random\"]\n{base}[[axis]]\nkey = \"env.num_uavs\"\nvalues = [0]\n"),
    );
    let o = run(&["sweep", s(&p), "--out", s(&out)]);
    assert_user_error(&o, "env.num_uavs");
    assert_eq!(
        out_text(&o).matches("must be in").count(),
        1,
        "{}",
        out_text(&o)
    );
    // [train] envs / iterations of 0 fail at load, not in every learned run's `train`.
    for key in ["envs", "iterations"] {
        let p = write(
            "t0.toml",
            &format!("methods = [\"ddpg-trans\"]\n{base}[train]\n{key} = 0\n"),
        );
        assert_user_error(
            &run(&["sweep", s(&p), "--out", s(&out)]),
            &format!("[train] {key} must be >= 1"),
        );
    }
    // `train --backend gpu --arch mlp` is refused: a sweep says so before running anything.
    let p = write(
        "mlp.toml",
        &format!("methods = [\"random\", \"ddpg-mlp\"]\n{base}"),
    );
    for mode in [&[][..], &["--emit", "slurm"][..]] {
        let mut a = vec!["sweep", s(&p), "--out", s(&out), "--backend", "gpu"];
        a.extend_from_slice(mode);
        assert_user_error(&run(&a), "method `ddpg-mlp` trains an mlp actor");
    }
    assert!(!out.exists(), "nothing written on bad input");
}

#[test]
fn the_per_point_learned_uavs_sweep_trains_our_recipe_at_every_n() {
    let sw = Sweep::load(Path::new("configs/sweeps/uavs-learned.toml"), &[]).unwrap();
    // 4 methods x 6 values of N x 3 seeds.
    assert_eq!(sw.runs.len(), 72);
    let learned: Vec<_> = sw
        .runs
        .iter()
        .filter(|r| r.method == "ddpg-trans")
        .collect();
    assert_eq!(learned.len(), 18);
    assert_eq!(learned[17].name, "ddpg-trans__env.num_uavs=8__seed2");
    // The learned runs carry the DAgger and anchor overrides into `train`.
    let set = &sw.file.train.set;
    assert!(
        set.iter().any(|s| s == "train.bc_dagger_rounds=4"),
        "{set:?}"
    );
    assert!(set.iter().any(|s| s == "train.anchor_weight=4"), "{set:?}");
}

#[test]
fn another_sweep_into_the_same_out_is_refused_and_a_corrupt_run_is_redone() {
    let d = tmp("identity");
    let cfg = std::fs::canonicalize("configs/ci-small.toml").unwrap();
    let file = |name: &str, extra: &str| {
        let p = d.join(name);
        std::fs::write(
            &p,
            format!(
                "config = {:?}\nmethods = [\"random\"]\nseeds = [1]\nepisodes = 1\n{extra}",
                cfg.display().to_string()
            ),
        )
        .unwrap();
        p
    };
    let (a, b, c) = (
        file("a.toml", ""),
        file("b.toml", "set = [\"env.coverage_range_m=120\"]\n"),
        file("c.toml", "seed_stride = 2000\n"),
    );
    let out = d.join("out");
    let sweep = |f: &Path| run(&["sweep", s(f), "--backend", "cpu", "--out", s(&out)]);
    let o = sweep(&a);
    assert!(o.status.success(), "{}", out_text(&o));
    // Same run names, another config or other evaluation seeds: refused, not "already complete".
    assert_user_error(&sweep(&b), "another sweep");
    assert_user_error(&sweep(&c), "another sweep");
    // A complete run whose metrics.json is corrupt is redone, not dropped from the tables.
    let sw = Sweep::load(&a, &[]).unwrap();
    let dir = sweep::run_dir(&out, &sw.runs[0]);
    // run.json reads back into its struct.
    let rec: sweep::RunRecord =
        serde_json::from_slice(&std::fs::read(dir.join("run.json")).unwrap()).unwrap();
    assert_eq!(
        (rec.name.as_str(), rec.eval_seed),
        (sw.runs[0].name.as_str(), 1000)
    );
    assert!(matches!(rec.kind, sweep::RunKind::Baseline { ref baseline } if baseline == "random"));
    std::fs::write(dir.join("metrics.json"), b"{ not json").unwrap();
    assert!(!sweep::is_complete(&out, &sw.runs[0]));
    let o = sweep(&a);
    assert!(o.status.success(), "{}", out_text(&o));
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("1 runs done"),
        "{}",
        out_text(&o)
    );
    assert!(sweep::is_complete(&out, &sw.runs[0]));
    // Seeds x seed_stride that overflow u64 are refused (they saturated onto one seed).
    let big = file("big.toml", "");
    let text = std::fs::read_to_string(&big).unwrap().replace(
        "seeds = [1]",
        "seeds = [18446744073709551614, 18446744073709551615]",
    );
    std::fs::write(&big, text).unwrap();
    assert_user_error(
        &run(&["sweep", s(&big), "--list", "--out", s(&out)]),
        "overflows",
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn results_csv_fields_with_commas_are_quoted_and_read_back_whole() {
    let d = tmp("csv");
    let csv = d.join("results.csv");
    // What the sweep writes for an array-valued axis (`baseline.astar_speeds`).
    std::fs::write(
        &csv,
        "method,baseline.astar_speeds,runs_done,runs_total,acs_mean,acs_std\n\
         astar,\"[10.0, 25.0]\",1,1,0.5,0.0\nastar,\"[5.0, 25.0]\",1,1,0.6,0.0\n",
    )
    .unwrap();
    let fig = acp_gpu::report::plot::read_results(&csv).unwrap();
    assert_eq!(fig.x_values, ["[10.0, 25.0]", "[5.0, 25.0]"]);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_safety_suffix_flies_a_method_behind_the_layer() {
    let d = tmp("safety");
    // The paper's scenario (short episodes), where random actions lose links and the layer acts.
    let cfg = std::fs::canonicalize("configs/paper.toml").unwrap();
    let p = d.join("s.toml");
    std::fs::write(
        &p,
        format!(
            "config = {:?}\nmethods = [\"random\", \"random+safety\", \"random-no-safety\"]\nseeds = [3]\nepisodes = 2\nset = [\"env.slots=48\"]\n",
            cfg.display().to_string()
        ),
    )
    .unwrap();
    let out = d.join("out");
    let o = run(&["sweep", s(&p), "--backend", "cpu", "--out", s(&out)]);
    assert!(o.status.success(), "{}", out_text(&o));
    let sw = Sweep::load(&p, &[]).unwrap();
    let metrics = |i: usize| -> serde_json::Value {
        let dir = sweep::run_dir(&out, &sw.runs[i]);
        serde_json::from_slice(&std::fs::read(dir.join("metrics.json")).unwrap()).unwrap()
    };
    assert_eq!(sw.runs[1].kind, MethodKind::Baseline);
    let (bare, safe, off) = (metrics(0), metrics(1), metrics(2));
    // The layer is recorded only where the suffix asked for it, and it changed the flight.
    assert!(bare["safety"].is_null(), "{bare}");
    assert!(off["safety"].is_null(), "{off}");
    assert_eq!(safe["safety"]["margin_slots"].as_f64(), Some(1.0), "{safe}");
    assert!(bare["mean"]["lost"].as_f64().unwrap() > 0.0, "{bare}");
    assert_eq!(safe["mean"]["lost"].as_f64(), Some(0.0), "{safe}");
    assert_ne!(bare["episodes"], safe["episodes"]);
    assert_eq!(bare["episodes"], off["episodes"]);
    // An unknown base stays unknown with a suffix.
    let bad = d.join("bad.toml");
    std::fs::write(
        &bad,
        format!(
            "config = {:?}\nmethods = [\"nope+safety\"]\nseeds = [3]\nepisodes = 2\n",
            cfg.display().to_string()
        ),
    )
    .unwrap();
    assert_user_error(
        &run(&["sweep", s(&bad), "--list", "--out", s(&d.join("o2"))]),
        "unknown method",
    );
    let _ = std::fs::remove_dir_all(&d);
}
