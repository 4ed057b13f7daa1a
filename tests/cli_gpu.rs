//! `--backend gpu` end to end: `eval` writes the same metrics as `--backend cpu`, `bench env`
//! prints one JSON line with the time split, `info` lists the adapter.

mod common;
use std::process::Command;

fn run(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_acp-gpu"))
        .env_remove("ACP_BACKEND")
        .args(args)
        .output()
        .expect("run acp-gpu")
}

#[test]
fn eval_backend_gpu_writes_the_cpu_metrics() {
    let Some(ctx) = common::gpu("eval_backend_gpu_writes_the_cpu_metrics") else {
        return;
    };
    let mut acs = Vec::new();
    for be in ["cpu", "gpu"] {
        let out = std::env::temp_dir().join(format!("acp-cli-gpu-{}-{be}", std::process::id()));
        let o = run(&[
            "eval",
            "--config",
            "configs/ci-small.toml",
            "--policy",
            "acs-first",
            "--episodes",
            "2",
            "--seed",
            "5",
            "--out",
            out.to_str().unwrap(),
            "--backend",
            be,
        ]);
        assert!(
            o.status.success(),
            "{be}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let m: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap();
        let traj = std::fs::read_to_string(out.join("trajectory.jsonl")).unwrap();
        let slots = m["config"]["env"]["slots"].as_u64().unwrap() as usize;
        assert_eq!(
            traj.lines().count(),
            2 * slots,
            "{be}: one trajectory line per slot"
        );
        acs.push(m["mean"]["acs"].as_f64().unwrap());
        let _ = std::fs::remove_dir_all(&out);
    }
    // Same tolerance as tests/episode_matches_cpu.rs.
    assert!(
        (acs[0] - acs[1]).abs() <= 2e-3,
        "mean ACS cpu {} gpu {}",
        acs[0],
        acs[1]
    );
    drop(ctx);
}

#[test]
fn bench_env_backend_gpu_prints_a_json_line() {
    let Some(ctx) = common::gpu("bench_env_backend_gpu_prints_a_json_line") else {
        return;
    };
    let o = run(&[
        "bench",
        "env",
        "--backend",
        "gpu",
        "--envs",
        "16",
        "--steps",
        "4",
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let line = String::from_utf8_lossy(&o.stdout);
    let v: serde_json::Value = serde_json::from_str(line.trim()).expect("one JSON line");
    assert_eq!(v["backend"], "gpu");
    assert_eq!(v["envs"], 16);
    assert!(v["env_steps_per_s"].as_f64().unwrap() > 0.0);
    assert_eq!(
        v["uploads"], 0,
        "the on-device policy uploads nothing while timed"
    );
    assert!(v["adapter"].as_str().unwrap().contains(&ctx.info.name));
    let o = run(&["info"]);
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(s.contains(&format!("adapter: {}", ctx.info.name)), "{s}");
}
