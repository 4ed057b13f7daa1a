//! The learner is data-parallel over fixed chunks of agents (`nn::model::CHUNK`) whose
//! gradients are summed in chunk order, so a run does not depend on the number of threads: the
//! default `train` (PPO after pre-training and DAgger) on 1 and on 2 rayon threads writes the
//! same log (wall-clock fields aside) and byte-identical checkpoints and best policy.

mod common;

use common::cli::{bin, log_lines, ok, s, tmp, without_time, FAST};
use std::path::Path;

/// `train --iterations 2` on the FAST sizes at 16 envs (rollout batches of 768 agents, 6
/// chunks; minibatches of 192, 2 chunks) with `threads` rayon threads, into `out`.
fn train(threads: &str, out: &Path) {
    let mut args: Vec<&str> = vec!["train", "--iterations", "2"];
    // FAST with 16 envs instead of its 4.
    let envs = FAST.iter().position(|a| *a == "--envs").unwrap();
    args.extend(
        FAST.iter()
            .enumerate()
            .map(|(i, a)| if i == envs + 1 { "16" } else { a }),
    );
    args.extend(["--set", "train.checkpoint_every=2"]);
    args.extend(["--out", s(out)]);
    ok(&bin()
        .env("RAYON_NUM_THREADS", threads)
        .args(&args)
        .output()
        .unwrap());
}

/// Every file under `dir/checkpoints` and `dir/best.safetensors`, by name, with its bytes.
fn outputs(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir.join("checkpoints"))
        .unwrap()
        .map(|e| {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_string_lossy().to_string();
            (name, std::fs::read(&p).unwrap())
        })
        .collect();
    files.sort();
    files.push((
        "best.safetensors".into(),
        std::fs::read(dir.join("best.safetensors")).unwrap(),
    ));
    files
}

#[test]
fn one_and_two_threads_give_identical_logs_and_checkpoints() {
    let (one, two) = (tmp("threads", "one"), tmp("threads", "two"));
    train("1", &one);
    train("2", &two);
    let (a, b) = (log_lines(&one), log_lines(&two));
    assert!(a.len() >= 2, "{a:?}");
    assert_eq!(without_time(&a), without_time(&b), "logs differ");
    let (fa, fb) = (outputs(&one), outputs(&two));
    assert!(fa
        .iter()
        .any(|(n, _)| n.ends_with(".safetensors") && n.starts_with("iter-")));
    assert_eq!(fa.len(), fb.len());
    for ((na, da), (nb, db)) in fa.iter().zip(&fb) {
        assert_eq!(na, nb);
        assert!(da == db, "{na} differs between 1 and 2 threads");
    }
    for d in [one, two] {
        let _ = std::fs::remove_dir_all(d);
    }
}
