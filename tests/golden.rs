//! Golden runs: tiny `train --backend cpu` runs whose outputs are pinned bit for bit, so a
//! refactor of the trainer (the split of `ppo::update`, `trpo::update`, `pretrain`, `resume_run`,
//! the off-policy passes) cannot change behaviour unnoticed.
//!
//! Each case pins the SHA-256 of its `log.jsonl` (every line without the wall-clock `time/*`
//! fields, re-serialised with sorted keys, one line each) and of its `best.safetensors` and last
//! `checkpoints/iter-*.safetensors` (the file bytes; their metadata holds no wall clock).
//!
//! The learner's matrix products (`matrixmultiply`) pick their kernel at run time from the CPU's
//! features, so the floats, and with them the digests, may differ on another feature set. The
//! digests are kept per feature set ([`features`]). On one without pinned values the test prints
//! what it found and how to pin it (pin them from the code before a change, never after), runs
//! every case a second time and requires the same digests (determinism), and passes, unless
//! `ACP_REQUIRE_GOLDEN=1`: then it fails. CI does not set it, since machines of one kind differ
//! in CPU features (this project's 2-core machines have been seen with and without AVX-512). `ACP_GOLDEN_PRINT=1` prints every case's digests as Rust source for
//! [`PINNED`].

mod common;

use acp_gpu::sha256::sha256_hex;
use common::cli::{bin, log_lines, ok, without_time, FAST};
use std::path::Path;

/// Digests of one case: (log.jsonl without `time/*`, best.safetensors, the last checkpoint).
type Digests = (&'static str, &'static str, &'static str);

/// Pinned digests: (feature set, [(case, digests)]), from the code of 8395e97 (before the
/// algorithms moved into `src/train/algo/`).
const PINNED: &[(&str, &[(&str, Digests)])] = &[(
    "x86_64:avx2+fma",
    &[
        (
            "ppo",
            (
                "5c0782afe1c80536200760796c140560f25af456baaf70e36dfd5c6bff1eebe2",
                "c5a487b5412c2d75ac2de741993748c4080faf7c3bcb7aa51cd771e5a4618129",
                "aa51cda7b6653e97eb0ad5f7ae9839e59f66c605eba4080895a837e7ac248913",
            ),
        ),
        (
            "ppo-resumed",
            (
                "a5aa204c9c10cf5e104008d80d9a65eb82ad71a156880d0fe7e3c7475ec82dd7",
                "c5a487b5412c2d75ac2de741993748c4080faf7c3bcb7aa51cd771e5a4618129",
                "666209abf1fb7a7202448563182c72b9795b7736e584c5059ff7d76ac4981bc7",
            ),
        ),
        (
            "trpo",
            (
                "b684d092650e5ed8963a73714604ae1c1e8cb57d4b4bad3052a6bf911eb740c1",
                "d2657f85371644b849eb77587fd016ed4c60e16cc0971474bb7dbcbc62cb5652",
                "d5bdd63fd19d2a605a011c3924b86b787467a046787158c2831f33edbf510844",
            ),
        ),
        (
            "ddpg",
            (
                "2c0e362241e1bb640632b78a3cade9097ad77b327c855a8d521c3753846edfd7",
                "540c6569dd6ddc78eddde06ba44887718af998637705a0915187d0e2bd1d808f",
                "26b03412fa7a2f14860d475a534311af94ae5b3b13b5c22533a3016584048a33",
            ),
        ),
        (
            "td3",
            (
                "c83016648ebc293d5ee26a8ff25ad70363f11e7688a8b1dfb3b8e5f932fec52e",
                "a6c15c30c9247da54f0ff8ce81ecdfaa6f6ec9c0c87b64bcd58657414ba8a667",
                "899ba752a2694808b3ba1ee0920547efbd20edef38e0ca8b6b88f78ee04bf223",
            ),
        ),
        (
            "sac",
            (
                "389f9de7032ff750ff08f5e9c473bf39bb24201ce1b5dc6c992bb874dfc24258",
                "a3355ba810e50250b82a6210776796d73046218a7710db8da0b8e136b4e4f367",
                "b43a23c60282a0e04d460a830303663a2bbea3cea2dd90bb8bb8ef24f5a0ea42",
            ),
        ),
    ],
)];

/// The CPU features that choose `matrixmultiply`'s kernel, as a key of [`PINNED`].
fn features() -> String {
    #[cfg(target_arch = "x86_64")]
    {
        let f = [
            ("avx512f", is_x86_feature_detected!("avx512f")),
            ("avx2", is_x86_feature_detected!("avx2")),
            ("fma", is_x86_feature_detected!("fma")),
        ];
        let on: Vec<&str> = f.iter().filter(|(_, d)| *d).map(|(n, _)| *n).collect();
        format!("x86_64:{}", on.join("+"))
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        std::env::consts::ARCH.to_string()
    }
}

/// `train --backend cpu --iterations ITERS` on the FAST sizes with a checkpoint every 2
/// iterations and the extra arguments, into `--out DIR` (or `--resume DIR`).
fn train(iters: &str, extra: &[&str], dir: &Path, resume: bool) {
    let mut a = vec!["train", "--backend", "cpu", "--iterations", iters];
    a.extend_from_slice(FAST);
    a.extend_from_slice(&["--set", "train.checkpoint_every=2"]);
    a.extend_from_slice(extra);
    a.extend_from_slice(&[
        if resume { "--resume" } else { "--out" },
        common::cli::s(dir),
    ]);
    ok(&bin().args(&a).output().unwrap());
}

/// The digests of a finished run directory.
fn digests(dir: &Path) -> (String, String, String) {
    let log: String = without_time(&log_lines(dir))
        .iter()
        .map(|v| serde_json::to_string(v).unwrap() + "\n")
        .collect();
    let file = |p: &Path| sha256_hex(&std::fs::read(p).unwrap());
    let mut ck: Vec<_> = std::fs::read_dir(dir.join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "safetensors"))
        .collect();
    ck.sort();
    let last = ck.last().expect("a checkpoint");
    (
        sha256_hex(log.as_bytes()),
        file(&dir.join("best.safetensors")),
        file(last),
    )
}

/// Runs every case: (name, digests).
fn run_cases() -> Vec<(&'static str, (String, String, String))> {
    let mut out = Vec::new();
    // PPO, the default: pre-training (behaviour cloning and the clone rounds) and the safety
    // layer on; then resumed from its checkpoint for two more iterations (a new checkpoint, a new
    // evaluation).
    let d = common::cli::tmp("golden", "ppo");
    train("2", &[], &d, false);
    out.push(("ppo", digests(&d)));
    train("4", &[], &d, true);
    out.push(("ppo-resumed", digests(&d)));
    let _ = std::fs::remove_dir_all(&d);
    // TRPO and the off-policy algorithms, briefly (no pre-training).
    for algo in ["trpo", "ddpg", "td3", "sac"] {
        let d = common::cli::tmp("golden", algo);
        train("2", &["--algo", algo, "--pretrain", "off"], &d, false);
        out.push((algo, digests(&d)));
        let _ = std::fs::remove_dir_all(&d);
    }
    out
}

#[test]
fn tiny_training_runs_are_bit_identical_to_the_pinned_ones() {
    let key = features();
    let got = run_cases();
    if std::env::var("ACP_GOLDEN_PRINT").as_deref() == Ok("1") {
        println!("    (\n        \"{key}\",\n        &[");
        for (c, (a, b, k)) in &got {
            println!("            (\n                \"{c}\",\n                (\n                    \"{a}\",\n                    \"{b}\",\n                    \"{k}\",\n                ),\n            ),");
        }
        println!("        ],\n    ),");
    }
    let Some((_, want)) = PINNED.iter().find(|(k, _)| *k == key) else {
        let why = format!(
            "NOT CHECKED: no golden digests are pinned for the CPU feature set `{key}` (the \
             learner's GEMM kernel, hence its floats, depend on it). Pin them from the code \
             before a change: run `ACP_GOLDEN_PRINT=1 cargo test --release --test golden -- \
             --nocapture` on this machine and add the printed entry to PINNED in tests/golden.rs."
        );
        assert!(
            std::env::var("ACP_REQUIRE_GOLDEN").as_deref() != Ok("1"),
            "{why} (ACP_REQUIRE_GOLDEN=1 makes this a failure)"
        );
        // What can still be checked without pins: the same runs again give the same bytes.
        let again = run_cases();
        assert_eq!(
            got, again,
            "the same tiny runs gave different digests on `{key}`"
        );
        eprintln!("{why} The cases ran twice with identical digests.");
        return;
    };
    let mut bad = Vec::new();
    for (c, (a, b, k)) in &got {
        let w = want
            .iter()
            .find(|(n, _)| n == c)
            .unwrap_or_else(|| panic!("case {c} not pinned for {key}"))
            .1;
        for (what, g, w) in [("log", a, w.0), ("best", b, w.1), ("checkpoint", k, w.2)] {
            if g != w {
                bad.push(format!("{c} {what}: {g} (pinned {w})"));
            }
        }
    }
    assert!(
        bad.is_empty(),
        "behaviour changed on `{key}`:\n{}",
        bad.join("\n")
    );
}
