//! `acp-gpu nn dump` and `acp-gpu bench nn` end to end, and their bad-input errors.

use std::process::{Command, Output};

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_acp-gpu"))
        .env_remove("ACP_BACKEND")
        .args(args)
        .output()
        .expect("run acp-gpu")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

#[test]
fn nn_dump_writes_three_files() {
    let out = std::env::temp_dir().join(format!("acp-nn-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let o = run(&[
        "nn",
        "dump",
        "--out",
        out.to_str().expect("utf8"),
        "--arch",
        "mlp",
        "--batch",
        "6",
        "--seed",
        "1",
        "--backend",
        "cpu",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    for f in ["model", "batch", "outputs"] {
        let p = out.join(format!("{f}.safetensors"));
        assert!(
            std::fs::metadata(&p)
                .map(|m| m.len() > 100)
                .unwrap_or(false),
            "{p:?}"
        );
    }
    let o = run(&[
        "nn",
        "dump",
        "--out",
        out.to_str().expect("utf8"),
        "--batch",
        "7",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("multiple"), "{}", stderr(&o));
    let o = run(&[
        "nn",
        "dump",
        "--out",
        out.to_str().expect("utf8"),
        "--arch",
        "cnn",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("cnn"), "{}", stderr(&o));
    // An unwritable output file: one line, the reason once.
    let blocked = out.join("blocked");
    std::fs::create_dir_all(blocked.join("model.safetensors").join("x")).unwrap();
    let o = run(&[
        "nn",
        "dump",
        "--out",
        blocked.to_str().expect("utf8"),
        "--backend",
        "cpu",
    ]);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(
        e.contains("model.safetensors") && !e.contains("panicked"),
        "{e}"
    );
    // Refused before anything is written (report::rundir), the reason said once.
    assert_eq!(e.matches("is a directory").count(), 1, "{e}");
    assert_eq!(e.trim_end().lines().count(), 1, "{e}");
    let _ = std::fs::remove_dir_all(&blocked);
}

#[test]
fn bench_nn_prints_three_json_lines() {
    let o = run(&["bench", "nn", "--envs", "2", "--json", "--backend", "cpu"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = String::from_utf8_lossy(&o.stdout);
    let passes: Vec<String> = s
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).expect("json line");
            assert_eq!(v["agents"], 12);
            v["pass"].as_str().expect("pass").to_string()
        })
        .collect();
    assert_eq!(passes, ["actor_fwd", "actor_fwd_bwd", "critic_fwd_bwd"]);
    // Without --json: one sentence per pass, not JSON.
    let o = run(&["bench", "nn", "--envs", "2", "--backend", "cpu"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = String::from_utf8_lossy(&o.stdout);
    let lines: Vec<&str> = s.lines().collect();
    assert_eq!(lines.len(), 3, "{s}");
    assert!(
        lines
            .iter()
            .all(|l| l.starts_with("nn cpu transformer ") && l.contains("agents/s")),
        "{s}"
    );
}
