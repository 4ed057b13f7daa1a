//! Every subcommand end to end on configs/ci-small.toml, and bad input: one-line message naming
//! the problem, exit code 2, no panic, no half-overwritten previous result.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_acp-gpu"));
    c.env_remove("ACP_BACKEND");
    c
}

fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("run acp-gpu")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("acp-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

/// Exit 2, one line (ignoring harmless driver chatter), naming `needle`, no panic.
fn assert_user_error(o: &Output, needle: &str) {
    let e = stderr(o);
    assert_eq!(o.status.code(), Some(2), "stderr: {e}");
    assert!(!e.contains("panicked"), "panic: {e}");
    let lines: Vec<&str> = e
        .lines()
        .filter(|l| l.starts_with("error") && !l.contains("XDG_RUNTIME_DIR"))
        .collect();
    assert_eq!(lines.len(), 1, "one error line: {e}");
    assert!(lines[0].contains(needle), "`{needle}` not in: {e}");
}

#[test]
fn info_runs() {
    let o = run(&["info"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(s.contains("auto would choose"), "{s}");
}

#[test]
fn eval_every_baseline_writes_the_documented_files() {
    for pol in ["random", "acs-first", "f-first", "astar"] {
        let out = tmp(&format!("eval-{pol}"));
        let o = run(&[
            "eval",
            "--config",
            "configs/ci-small.toml",
            "--policy",
            pol,
            "--episodes",
            "2",
            "--seed",
            "3",
            "--out",
            out.to_str().unwrap(),
            "--backend",
            "cpu",
        ]);
        assert!(o.status.success(), "{pol}: {}", stderr(&o));
        let table = String::from_utf8_lossy(&o.stdout);
        // One line per policy: the header and the policy's mean ± std row.
        assert!(table.contains("ACS") && table.contains(" ± "), "{table}");
        assert_eq!(
            table.lines().filter(|l| l.starts_with(pol)).count(),
            1,
            "{table}"
        );
        assert!(
            !table.contains("ep 0"),
            "per-episode rows only with --verbose: {table}"
        );
        let m: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap();
        assert_eq!(m["config"]["env"]["num_uavs"], 3);
        assert_eq!(m["pois"].as_array().unwrap().len(), 25);
        let eps = m["episodes"].as_array().unwrap();
        assert_eq!(eps.len(), 2);
        for key in [
            "seed",
            "acs",
            "fairness",
            "energy_used_j",
            "failed",
            "out_of_area",
            "lost",
            "return",
        ] {
            assert!(eps[0].get(key).is_some(), "episode field {key}");
        }
        assert_eq!(eps[1]["seed"], 4);
        assert_eq!(eps[0]["energy_used_j"].as_array().unwrap().len(), 3);
        for key in ["acs", "fairness"] {
            assert!(m["mean"][key].is_number());
        }
        let traj = std::fs::read_to_string(out.join("trajectory.jsonl")).unwrap();
        let lines: Vec<serde_json::Value> = traj
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 2 * 32);
        assert_eq!(
            (lines[0]["episode"].as_u64(), lines[0]["t"].as_u64()),
            (Some(0), Some(1))
        );
        assert_eq!(
            (lines[63]["episode"].as_u64(), lines[63]["t"].as_u64()),
            (Some(1), Some(32))
        );
        let u = &lines[5]["uavs"][0];
        for key in ["x", "y", "energy_j", "v", "omega", "chi"] {
            assert!(u.get(key).is_some(), "uav field {key}");
        }
        assert_eq!(lines[5]["n"].as_array().unwrap().len(), 25);
        assert_eq!(lines[5]["rewards"].as_array().unwrap().len(), 3);
        // The final slot's state agrees with the episode's metrics: energy used = E_max - left.
        let left: f64 = lines[31]["uavs"][0]["energy_j"].as_f64().unwrap();
        let used: f64 = eps[0]["energy_used_j"][0].as_f64().unwrap();
        // f32 energy near 3.6e6 J has an ulp of 0.25 J: 32 rounded subtractions drift by a few J.
        assert!((left + used - 3.6e6).abs() < 8.0, "{left} + {used}");
        let _ = std::fs::remove_dir_all(&out);
    }
}

#[test]
fn eval_accepts_overrides_and_layouts() {
    let out = tmp("eval-set");
    for sets in [
        vec!["env.num_uavs=4", "env.num_pois=49"],
        vec!["env.layout=uniform"],
        vec!["env.layout=clustered", "env.coverage_range_m=150"],
    ] {
        let mut args = vec![
            "eval",
            "--config",
            "configs/ci-small.toml",
            "--policy",
            "acs-first",
            "--episodes",
            "1",
            "--out",
        ];
        args.push(out.to_str().unwrap());
        for s in &sets {
            args.push("--set");
            args.push(s);
        }
        let o = run(&args);
        assert!(o.status.success(), "{sets:?}: {}", stderr(&o));
    }
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(m["config"]["env"]["coverage_range_m"], 150.0);
    assert_eq!(m["config"]["env"]["layout"], "clustered");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn bench_env_prints_json() {
    let o = run(&[
        "bench",
        "env",
        "--config",
        "configs/ci-small.toml",
        "--envs",
        "8",
        "--steps",
        "16",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(o.stdout.trim_ascii()).unwrap();
    assert_eq!(v["bench"], "env");
    assert_eq!(v["backend"], "cpu");
    assert_eq!(v["envs"], 8);
    assert!(v["env_steps_per_s"].as_f64().unwrap() > 0.0);
    assert!(v["links_per_s"].as_f64().unwrap() > v["env_steps_per_s"].as_f64().unwrap());
}

fn eval_args<'a>(out: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut a = vec![
        "eval",
        "--config",
        "configs/ci-small.toml",
        "--episodes",
        "1",
        "--out",
        out,
    ];
    a.extend_from_slice(extra);
    if !extra.contains(&"--policy") {
        a.extend_from_slice(&["--policy", "random"]);
    }
    a
}

#[test]
fn bad_input_is_a_one_line_error_with_exit_code_2() {
    let out = tmp("bad");
    let o = out.to_str().unwrap();
    assert_user_error(&run(&eval_args(o, &["--set", "env.nope=3"])), "env.nope");
    assert_user_error(
        &run(&eval_args(o, &["--set", "env.num_uavs=six"])),
        "env.num_uavs",
    );
    assert_user_error(
        &run(&eval_args(o, &["--set", "env.num_uavs=0"])),
        "env.num_uavs",
    );
    assert_user_error(
        &run(&eval_args(o, &["--set", "env.coverage_range_m=-150"])),
        "env.coverage_range_m",
    );
    assert_user_error(
        &run(&eval_args(o, &["--set", "env.num_pois=50"])),
        "perfect square",
    );
    assert_user_error(&run(&eval_args(o, &["--set", "noequals"])), "key=value");
    assert_user_error(&run(&eval_args(o, &["--policy", "greedy"])), "greedy");
    let missing = [
        "eval",
        "--config",
        "configs/none.toml",
        "--policy",
        "random",
        "--out",
        o,
    ];
    assert_user_error(&run(&missing), "configs/none.toml");
    let bad = tmp("bad-config");
    std::fs::create_dir_all(&bad).unwrap();
    let f = bad.join("broken.toml");
    std::fs::write(&f, "[env\nnum_uavs = 3").unwrap();
    let args = [
        "eval",
        "--config",
        f.to_str().unwrap(),
        "--policy",
        "random",
        "--out",
        o,
    ];
    assert_user_error(&run(&args), "broken.toml");
    std::fs::write(&f, "[env]\nnum_uavs = \"three\"").unwrap();
    assert_user_error(&run(&args), "env.num_uavs");
    std::fs::write(&f, "[env]\nspeed_of_light = 3").unwrap();
    assert_user_error(&run(&args), "env.speed_of_light");
    // Unwritable --out: a path below a regular file.
    let blocker = bad.join("file");
    std::fs::write(&blocker, "x").unwrap();
    let under = blocker.join("run");
    assert_user_error(
        &run(&eval_args(under.to_str().unwrap(), &[])),
        "cannot write",
    );
    // Usage errors from clap are exit 2 too.
    assert_eq!(run(&["eval", "--episodes", "x"]).status.code(), Some(2));
    assert_user_error(&run(&["bench", "nonsense", "--envs", "4"]), "nonsense");
    assert_user_error(
        &run(&[
            "bench",
            "env",
            "--backend",
            "cpu",
            "--envs",
            "18446744073709551615",
        ]),
        "--envs",
    );
    let _ = std::fs::remove_dir_all(&bad);
}

fn files_in(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .collect();
    v.sort();
    v
}

#[test]
fn a_failed_run_leaves_the_previous_result_intact() {
    let out = tmp("atomic");
    let o = out.to_str().unwrap();
    let first = run(&eval_args(o, &["--policy", "acs-first"]));
    assert!(first.status.success(), "{}", stderr(&first));
    let before = std::fs::read(out.join("metrics.json")).unwrap();
    // A config error stops before anything is written.
    assert_user_error(
        &run(&eval_args(o, &["--set", "env.num_uavs=0"])),
        "env.num_uavs",
    );
    assert_eq!(std::fs::read(out.join("metrics.json")).unwrap(), before);
    // A failure while committing (trajectory.jsonl replaced by a directory): the new run is
    // abandoned, metrics.json is still the first run's, and no temporary file is left behind.
    std::fs::remove_file(out.join("trajectory.jsonl")).unwrap();
    std::fs::create_dir(out.join("trajectory.jsonl")).unwrap();
    std::fs::write(out.join("trajectory.jsonl").join("keep"), "x").unwrap();
    let second = run(&eval_args(o, &["--policy", "random"]));
    assert_eq!(second.status.code(), Some(2), "{}", stderr(&second));
    assert!(!stderr(&second).contains("panicked"));
    assert_eq!(std::fs::read(out.join("metrics.json")).unwrap(), before);
    assert_eq!(
        files_in(&out),
        vec![
            ".lock".to_string(),
            "metrics.json".to_string(),
            "trajectory.jsonl".to_string()
        ]
    );
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn error_messages_name_their_cause_once_and_the_users_path() {
    let out = tmp("msg");
    let o = out.to_str().unwrap();
    // A value --set gives that fails deserialising: blamed on the --set, not on an empty
    // config file name.
    let r = run(&[
        "eval",
        "--policy",
        "random",
        "--episodes",
        "1",
        "--set",
        "env.num_uavs=-1",
        "--out",
        o,
    ]);
    assert_user_error(&r, "--set `env.num_uavs=-1`");
    assert!(!stderr(&r).contains("config file ``"), "{}", stderr(&r));
    // Unwritable outputs: the OS reason once, and the path asked for (not a temporary file).
    let base = tmp("msg-base");
    std::fs::create_dir_all(&base).unwrap();
    let blocker = base.join("file");
    std::fs::write(&blocker, "x").unwrap();
    let r = run(&eval_args(blocker.join("run").to_str().unwrap(), &[]));
    assert_user_error(&r, "cannot write");
    assert_eq!(stderr(&r).matches("os error").count(), 1, "{}", stderr(&r));
    assert!(run(&eval_args(o, &[])).status.success());
    let fig = base.join("no-such-dir").join("map.svg");
    let r = run(&["render", o, "--out", fig.to_str().unwrap()]);
    assert_user_error(&r, &format!("cannot write `{}`", fig.display()));
    assert_eq!(stderr(&r).matches("os error").count(), 1, "{}", stderr(&r));
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_dir_all(&base);
}

/// `WGPU_BACKEND` restricts the adapters (wgpu's own reader is compiled out without its `std`
/// feature, so the variable used to be ignored): on Linux, `dx12` leaves none.
#[cfg(target_os = "linux")]
#[test]
fn wgpu_backend_restricts_the_adapters() {
    let out = tmp("wgpu-backend");
    let o = out.to_str().unwrap();
    let r = bin()
        .env("WGPU_BACKEND", "dx12")
        .args(eval_args(o, &["--backend", "gpu"]))
        .output()
        .unwrap();
    assert_user_error(&r, "WGPU_BACKEND=dx12");
    assert!(!out.exists(), "nothing written");
    let r = bin()
        .env("WGPU_BACKEND", "dx12")
        .arg("info")
        .output()
        .unwrap();
    assert!(r.status.success());
    let s = String::from_utf8_lossy(&r.stdout);
    assert!(s.contains("adapters: none found by wgpu"), "{s}");
}

#[test]
fn metrics_json_records_each_episodes_pois_when_the_layout_draws_them() {
    for layout in ["uniform", "clustered", "grid"] {
        let out = tmp(&format!("pois-{layout}"));
        let set = format!("env.layout={layout}");
        let mut a = eval_args(out.to_str().unwrap(), &["--set", &set, "--seed", "7"]);
        a[4] = "3"; // --episodes
        let o = run(&a);
        assert!(o.status.success(), "{}", stderr(&o));
        let m: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap();
        let cfg = acp_gpu::config::Config::load(
            Some(Path::new("configs/ci-small.toml")),
            std::slice::from_ref(&set),
        )
        .unwrap();
        let want = acp_gpu::report::episode_pois(&cfg, &[7, 8, 9]);
        let pois =
            |v: &serde_json::Value| -> Vec<[f32; 2]> { serde_json::from_value(v.clone()).unwrap() };
        assert_eq!(pois(&m["pois"]), want[0], "{layout}");
        if layout == "grid" {
            assert_eq!(m["pois_shared"], true);
            assert!(m.get("episode_pois").is_none());
            assert!(
                want.iter().all(|p| *p == want[0]),
                "grid PoIs differ by seed"
            );
        } else {
            assert_eq!(m["pois_shared"], false, "{layout}");
            let got = m["episode_pois"].as_array().unwrap();
            assert_eq!(got.len(), 3);
            for (g, w) in got.iter().zip(&want) {
                assert_eq!(pois(g), *w, "{layout}");
            }
            assert_ne!(want[0], want[1], "{layout}: episodes share their PoIs");
        }
        let _ = std::fs::remove_dir_all(&out);
    }
}

#[test]
fn eval_verbose_adds_one_row_per_episode() {
    let out = tmp("eval-verbose");
    let o = run(&[
        "eval",
        "--config",
        "configs/ci-small.toml",
        "--policy",
        "f-first",
        "--episodes",
        "3",
        "--out",
        out.to_str().unwrap(),
        "--backend",
        "cpu",
        "--verbose",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = String::from_utf8_lossy(&o.stdout);
    for e in 0..3 {
        assert!(s.contains(&format!("ep {e} ")), "{s}");
    }
    assert!(!s.contains("ep 3 "), "{s}");
    assert!(
        s.lines()
            .any(|l| l.starts_with("f-first") && l.contains(" ± ")),
        "{s}"
    );
}
