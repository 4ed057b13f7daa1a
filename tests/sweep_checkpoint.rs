//! `sweep` with checkpoint methods (a `[checkpoint]` label -> trained `.safetensors` actor, run as
//! `eval --policy PATH` like a baseline): expansion of the shipped grids, a tiny sweep end to end
//! with an actor trained here on configs/ci-small.toml (same episodes as a direct `eval`, run.json
//! naming the file and its digest, resume, `--collect`, a Slurm task), a checkpoint replaced
//! mid-sweep, and the errors that must come before any run starts (missing file, not an actor, an
//! MLP actor at another N, bad labels).

use acp_gpu::report::sha256::sha256_hex;
use acp_gpu::sweep::{self, MethodKind, Sweep};
use std::path::{Path, PathBuf};
mod common;

use common::cli::{out_text, run, s};
use std::process::{Command, Output};
use std::sync::OnceLock;

fn tmp(name: &str) -> PathBuf {
    let d = common::cli::tmp("sweepck", name);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap()
}

fn assert_user_error(o: &Output, needles: &[&str]) {
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{}", out_text(o));
    assert!(!e.contains("panicked"), "panic: {e}");
    let lines: Vec<&str> = e.lines().filter(|l| l.starts_with("error")).collect();
    assert_eq!(lines.len(), 1, "one error line: {e}");
    for n in needles {
        assert!(lines[0].contains(n), "`{n}` not in: {e}");
    }
}

/// Trains a tiny actor on ci-small (3 UAVs, 25 PoIs) once per test binary; returns its
/// `best.safetensors`. `arch` is `transformer` or `mlp`.
fn tiny_actor(arch: &'static str) -> PathBuf {
    static T: OnceLock<PathBuf> = OnceLock::new();
    static M: OnceLock<PathBuf> = OnceLock::new();
    let cell = if arch == "mlp" { &M } else { &T };
    cell.get_or_init(|| {
        let out = tmp(&format!("actor-{arch}"));
        let tdir = out.join("train");
        let o = run(&[
            "train",
            "--config",
            "configs/ci-small.toml",
            "--arch",
            arch,
            "--pretrain",
            "off",
            "--iterations",
            "2",
            "--envs",
            "4",
            "--backend",
            "cpu",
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
            "--out",
            s(&tdir),
        ]);
        assert!(o.status.success(), "{}", out_text(&o));
        let p = tdir.join("best.safetensors");
        assert!(p.is_file());
        p
    })
    .clone()
}

#[test]
fn shipped_sweeps_carry_the_checkpoints_as_eval_only_rows() {
    let labels = [
        ("trpo-trans@paper-default", "trpo-trans-s0.safetensors"),
        (
            "ddpg-trans-dagger4@paper-default",
            "ddpg-trans-dagger4-s0.safetensors",
        ),
        ("ddpg-trans@paper-default", "ddpg-trans-s0.safetensors"),
    ];
    for (file, points) in [("uavs", 6), ("coverage", 6), ("pois", 6), ("layouts", 8)] {
        let sw = Sweep::load(Path::new(&format!("configs/sweeps/{file}.toml")), &[]).unwrap();
        for (label, ck) in labels {
            let runs: Vec<_> = sw.runs.iter().filter(|r| r.method == label).collect();
            assert_eq!(runs.len(), points * 5, "{file} {label}");
            let want = std::fs::canonicalize(format!("docs/checkpoints/{ck}")).unwrap();
            let bytes = std::fs::read(&want).unwrap();
            for r in &runs {
                let MethodKind::Checkpoint(c) = &r.kind else {
                    panic!("{}: {:?}", r.name, r.kind)
                };
                assert_eq!(std::fs::canonicalize(&c.path).unwrap(), want, "{}", r.name);
                assert_eq!(c.bytes, bytes.len() as u64);
                assert_eq!(c.sha256, sha256_hex(&bytes));
                assert!(r.name.starts_with(&format!("{label}__")), "{}", r.name);
                // Evaluated exactly like the baseline at the same grid point: same seeds,
                // episodes, overrides and scenario, no [train] settings.
                let acs = sw
                    .runs
                    .iter()
                    .find(|b| b.method == "acs-first" && b.point == r.point && b.seed == r.seed)
                    .unwrap();
                assert_eq!(r.eval_seed, acs.eval_seed);
                assert_eq!(r.episodes, 8);
                assert_eq!(r.sets, acs.sets);
                assert_eq!(r.config.to_toml(), acs.config.to_toml(), "{}", r.name);
            }
        }
        // The per-point training methods stay available.
        assert!(sw
            .runs
            .iter()
            .any(|r| r.method == "trpo-trans" && matches!(r.kind, MethodKind::Learned { .. })));
    }
    // --methods with a checkpoint label.
    let only = Sweep::load(
        Path::new("configs/sweeps/uavs.toml"),
        &["trpo-trans@paper-default".into()],
    )
    .unwrap();
    assert_eq!(only.runs.len(), 30);
    assert_eq!(
        only.runs[0].name,
        "trpo-trans@paper-default__env.num_uavs=3__seed0"
    );
}

/// ci-small sweep: acs-first and the tiny actor as `tiny@ci-small`, N = 2 and 3, seeds 0 and 1.
fn small_sweep(d: &Path, actor: &Path) -> PathBuf {
    let cfg = std::fs::canonicalize("configs/ci-small.toml").unwrap();
    // The checkpoint path is relative to the sweep file, as in the shipped files.
    std::fs::copy(actor, d.join("tiny.safetensors")).unwrap();
    let text = format!(
        "config = {:?}\nmethods = [\"acs-first\", \"tiny@ci-small\"]\nseeds = [0, 1]\nepisodes = 2\n\
         [checkpoint]\n\"tiny@ci-small\" = \"tiny.safetensors\"\n\
         [[axis]]\nkey = \"env.num_uavs\"\nvalues = [2, 3]\n",
        cfg.display().to_string()
    );
    let p = d.join("small.toml");
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn a_checkpoint_method_runs_end_to_end_like_a_baseline() {
    let d = tmp("e2e");
    let file = small_sweep(&d, &tiny_actor("transformer"));
    let ck = d.join("tiny.safetensors");
    let ck_bytes = std::fs::read(&ck).unwrap();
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
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("8 runs done"),
        "{}",
        out_text(&o)
    );
    let sw = Sweep::load(&file, &[]).unwrap();
    let ck_runs: Vec<_> = sw
        .runs
        .iter()
        .filter(|r| r.method == "tiny@ci-small")
        .collect();
    assert_eq!(ck_runs.len(), 4);
    for r in &ck_runs {
        let dir = sweep::run_dir(&out, r);
        assert!(sweep::is_complete(&out, r), "{}", r.name);
        assert!(!dir.join("train").exists(), "nothing is trained");
        let j = json(&dir.join("run.json"));
        let c = &j["kind"]["checkpoint"];
        assert_eq!(c["spec"], "tiny.safetensors", "{j}");
        assert_eq!(c["bytes"], ck_bytes.len() as u64);
        assert_eq!(c["sha256"], sha256_hex(&ck_bytes));
        assert_eq!(
            std::fs::canonicalize(c["path"].as_str().unwrap()).unwrap(),
            std::fs::canonicalize(&ck).unwrap()
        );
        assert_eq!(j["commands"].as_array().unwrap().len(), 1, "eval only");
        assert_eq!(j["commands"][0][0], "eval");
        // The same numbers as a direct `eval --policy` of the checkpoint on the run's seeds.
        let direct = d.join(format!("direct-{}", r.name));
        let o = run(&[
            "eval",
            "--config",
            "configs/ci-small.toml",
            "--set",
            &format!("env.num_uavs={}", r.point[0].1),
            "--policy",
            s(&ck),
            "--episodes",
            "2",
            "--seed",
            &(r.seed * 1000).to_string(),
            "--no-trajectory",
            "--backend",
            "cpu",
            "--out",
            s(&direct),
        ]);
        assert!(o.status.success(), "{}", out_text(&o));
        let a = json(&dir.join("metrics.json"));
        let b = json(&direct.join("metrics.json"));
        assert_eq!(a["episodes"], b["episodes"], "{}", r.name);
        assert_eq!(a["episodes"][1]["seed"], r.seed * 1000 + 1);
        assert_eq!(j["mean"]["acs"], a["mean"]["acs"]);
    }

    // Resume: a run that lost its marker is redone, the others are skipped.
    let kept = sweep::run_dir(&out, ck_runs[0]).join("metrics.json");
    let kept_time = std::fs::metadata(&kept).unwrap().modified().unwrap();
    std::fs::remove_file(sweep::run_dir(&out, ck_runs[3]).join(sweep::MARKER)).unwrap();
    let o = run(&["sweep", s(&file), "--out", s(&out), "--backend", "cpu"]);
    assert!(o.status.success(), "{}", out_text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("7 already complete, 1 to run"), "{stdout}");
    assert!(stdout.contains(&ck_runs[3].name), "{stdout}");
    assert_eq!(
        std::fs::metadata(&kept).unwrap().modified().unwrap(),
        kept_time
    );

    // --collect: the label is a row of the tables like any method, with the runs' own means.
    std::fs::remove_file(out.join("results.csv")).unwrap();
    let o = run(&["sweep", s(&file), "--out", s(&out), "--collect"]);
    assert!(o.status.success(), "{}", out_text(&o));
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let row: Vec<&str> = csv
        .lines()
        .find(|l| l.starts_with("tiny@ci-small,3,"))
        .unwrap_or_else(|| panic!("{csv}"))
        .split(',')
        .collect();
    let acs: Vec<f64> = ck_runs
        .iter()
        .filter(|r| r.point[0].1 == "3")
        .map(|r| sweep::read_metrics(&sweep::run_dir(&out, r)).unwrap().acs)
        .collect();
    assert_eq!(&row[2..4], &["2", "2"]);
    let mean: f64 = row[4].parse().unwrap();
    assert!((mean - (acs[0] + acs[1]) / 2.0).abs() < 1e-6, "{csv}");

    // A Slurm task of a checkpoint run, through the emitted script.
    let out2 = d.join("out-slurm");
    let o = run(&[
        "sweep",
        s(&file),
        "--out",
        s(&out2),
        "--emit",
        "slurm",
        "--backend",
        "cpu",
    ]);
    assert!(o.status.success(), "{}", out_text(&o));
    let script = out2.join("sweep.slurm");
    let text = std::fs::read_to_string(&script).unwrap();
    let r = ck_runs[1];
    assert!(
        text.contains(&format!("'{}'  # {}\n", r.name, r.index)),
        "{text}"
    );
    let o = Command::new("bash")
        .arg(&script)
        .env("SLURM_ARRAY_TASK_ID", r.index.to_string())
        .env("ACP_GPU_BIN", env!("CARGO_BIN_EXE_acp-gpu"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", out_text(&o));
    assert!(sweep::is_complete(&out2, r));
    assert_eq!(
        json(&sweep::run_dir(&out2, r).join("metrics.json"))["episodes"],
        json(&sweep::run_dir(&out, r).join("metrics.json"))["episodes"]
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_checkpoint_replaced_after_loading_fails_its_run() {
    let d = tmp("replaced");
    let file = small_sweep(&d, &tiny_actor("transformer"));
    let sw = Sweep::load(&file, &[]).unwrap();
    let ck = d.join("tiny.safetensors");
    let mut bytes = std::fs::read(&ck).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&ck, &bytes).unwrap();
    let exec = sweep::Exec {
        exe: PathBuf::from(env!("CARGO_BIN_EXE_acp-gpu")),
        out: d.join("out"),
        backend: "cpu".into(),
        jobs: 1,
    };
    let i = sw
        .runs
        .iter()
        .position(|r| r.method == "tiny@ci-small")
        .unwrap();
    let e = sweep::run_index(&sw, &exec, i, None).unwrap_err();
    assert!(e.to_string().contains("changed after"), "{e}");
    assert!(!sweep::is_complete(&exec.out, &sw.runs[i]));
    // A baseline run of the same sweep is unaffected.
    let (_, o) = sweep::run_index(&sw, &exec, 0, None).unwrap();
    assert!(matches!(o, sweep::Outcome::Done { .. }));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn bad_checkpoints_are_one_line_errors_before_any_run() {
    let d = tmp("bad");
    let out = d.join("out");
    let cfg = std::fs::canonicalize("configs/ci-small.toml").unwrap();
    let write = |name: &str, methods: &str, table: &str, axis: &str| {
        let p = d.join(name);
        let text = format!(
            "config = {:?}\nmethods = [{methods}]\nseeds = [0]\nepisodes = 1\n[checkpoint]\n{table}\n{axis}",
            cfg.display().to_string()
        );
        std::fs::write(&p, text).unwrap();
        p
    };
    let sweep = |p: &Path| run(&["sweep", s(p), "--out", s(&out), "--backend", "cpu"]);

    // Missing file: named, resolved against the sweep file's directory.
    let p = write(
        "missing.toml",
        "\"random\", \"a@x\"",
        "\"a@x\" = \"no-such.safetensors\"",
        "",
    );
    assert_user_error(&sweep(&p), &["a@x", "no-such.safetensors", "missing.toml"]);
    // Not an actor (garbage bytes, and a truncated real checkpoint).
    std::fs::write(d.join("junk.safetensors"), b"not a checkpoint").unwrap();
    let p = write("junk.toml", "\"a@x\"", "\"a@x\" = \"junk.safetensors\"", "");
    assert_user_error(&sweep(&p), &["a@x", "junk.safetensors"]);
    let real = std::fs::read(tiny_actor("transformer")).unwrap();
    std::fs::write(d.join("cut.safetensors"), &real[..real.len() / 2]).unwrap();
    let p = write("cut.toml", "\"a@x\"", "\"a@x\" = \"cut.safetensors\"", "");
    assert_user_error(&sweep(&p), &["cut.safetensors"]);
    // Not a .safetensors path.
    let p = write("ext.toml", "\"a@x\"", "\"a@x\" = \"model.pt\"", "");
    assert_user_error(&sweep(&p), &["model.pt", ".safetensors"]);

    // An MLP actor has fixed input sizes: trained at N = 3, K = 25, so N = 4 is refused at load,
    // naming the file and the run; the grid point it was trained for is fine.
    std::fs::copy(tiny_actor("mlp"), d.join("mlp.safetensors")).unwrap();
    let p = write(
        "mlp.toml",
        "\"random\", \"mlp@ci-small\"",
        "\"mlp@ci-small\" = \"mlp.safetensors\"",
        "[[axis]]\nkey = \"env.num_uavs\"\nvalues = [3, 4]\n",
    );
    assert_user_error(
        &sweep(&p),
        &[
            "mlp.safetensors",
            "mlp@ci-small__env.num_uavs=4",
            "N = 3, K = 25",
        ],
    );
    let p3 = write(
        "mlp3.toml",
        "\"mlp@ci-small\"",
        "\"mlp@ci-small\" = \"mlp.safetensors\"",
        "[[axis]]\nkey = \"env.num_uavs\"\nvalues = [3]\n",
    );
    assert!(Sweep::load(&p3, &[]).is_ok());
    // ... and so is a sweep that leaves the bad method out with --methods.
    assert!(Sweep::load(&p, &["random".into()]).is_ok());

    // Labels: not a built-in name, listed in `methods`, path-safe.
    let p = write(
        "builtin.toml",
        "\"trpo-trans\"",
        "\"trpo-trans\" = \"mlp.safetensors\"",
        "",
    );
    assert_user_error(&sweep(&p), &["trpo-trans", "built-in"]);
    let p = write(
        "unlisted.toml",
        "\"random\"",
        "\"b@x\" = \"mlp.safetensors\"",
        "",
    );
    assert_user_error(&sweep(&p), &["b@x", "not listed in `methods`"]);
    let p = write("label.toml", "\"a b\"", "\"a b\" = \"mlp.safetensors\"", "");
    assert_user_error(&sweep(&p), &["a b", "label"]);
    let p = write("nolabel.toml", "\"c@x\"", "", "");
    assert_user_error(&sweep(&p), &["unknown method `c@x`", "[checkpoint]"]);
    assert!(!out.exists(), "nothing written on bad input");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_two_axis_figure_gives_each_method_one_colour_and_each_layout_one_style() {
    let d = tmp("plot");
    let csv = d.join("results.csv");
    std::fs::write(
        &csv,
        "method,env.layout,env.num_pois,runs_done,runs_total,acs_mean,acs_std,fairness_mean,fairness_std\n\
         a@x,uniform,25,1,1,0.5,0,0.6,0\n\
         a@x,clustered,25,1,1,0.4,0,0.5,0\n\
         b,uniform,25,1,1,0.3,0,0.2,0\n\
         b,clustered,25,1,1,0.2,0,0.1,0\n",
    )
    .unwrap();
    let fig = acp_gpu::report::plot::read_results(&csv).unwrap();
    let got: Vec<(&str, usize, usize)> = fig
        .lines
        .iter()
        .map(|l| (l.label.as_str(), l.method, l.group))
        .collect();
    assert_eq!(
        got,
        vec![
            ("a@x, layout=uniform", 0, 0),
            ("a@x, layout=clustered", 0, 1),
            ("b, layout=uniform", 1, 0),
            ("b, layout=clustered", 1, 1),
        ]
    );
    // The legend names every line (SVG text), outside the panels.
    let svg = d.join("fig.svg");
    let o = run(&["plot", s(&csv), "--out", s(&svg)]);
    assert!(o.status.success(), "{}", out_text(&o));
    let text = std::fs::read_to_string(&svg).unwrap();
    for (label, ..) in &got {
        assert!(text.contains(label), "{label} not in the SVG");
    }
    let _ = std::fs::remove_dir_all(&d);
}
