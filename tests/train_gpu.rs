//! `train --backend gpu`: the rollout's env and actor forward on the device, transitions read
//! back once per rollout. Checks: `Replay::push_slot` writes the bytes `begin_slot`/`end_slot`
//! write; the first rollout's replay slots on the GPU match the CPU backend's (warm-up actions:
//! env tolerances only; actor actions: within the float tolerances stated below), with the same
//! random stream, one readback and R + 1 submissions per rollout; end-to-end runs of DDPG and
//! TRPO (deterministic, resumable), TD3 and SAC (warm-up included); TRPO learns the trivial
//! scenario; `bench train --backend gpu`; `auto` falls back to the CPU where the device cannot
//! run the job; clear errors (exit 2, nothing written) for what the gpu trainer refuses.

mod common;
use acp_gpu::config::Config;
use acp_gpu::env::EnvBatch;
use acp_gpu::nn::Arch;
use acp_gpu::train::agent::Learner;
use acp_gpu::train::replay::{Replay, ReplaySlot, SlotState};
use acp_gpu::train::rng::SplitMix64;
use acp_gpu::train::{Algo, Rollouts, TrainBackend};
use common::cli::{bin, ok, FAST};
use std::path::{Path, PathBuf};
use std::process::Output;

/// ci-small without the safety layer (on by default; it corrects actions on the host, so the
/// device rollouts refuse it).
fn small() -> Config {
    let mut c = Config::load(Some(Path::new("configs/ci-small.toml")), &[]).unwrap();
    c.train.safety = false;
    c
}

/// One rollout of `envs` envs from fresh seeds on `backend`; the replay and the rng after it.
fn one_rollout(
    backend: &TrainBackend,
    algo: Algo,
    envs: usize,
    warm: bool,
) -> (Replay, SplitMix64, Vec<f64>) {
    let cfg = small();
    let (n, k) = (cfg.env.num_uavs as usize, cfg.env.num_pois as usize);
    let mut rng = SplitMix64::new(42);
    let mut l = Learner::new(algo, Arch::Transformer, n, k, &cfg.train, &mut rng).unwrap();
    let mut roll = Rollouts::new(backend, &cfg, envs, &l).unwrap();
    let seeds: Vec<u64> = (0..envs as u64).map(|e| 7000 + e).collect();
    roll.reset(&seeds).unwrap();
    let mut replay = Replay::with_bytes(n, k, 10_000_000, envs).unwrap();
    let sums = roll
        .play(&mut l, &mut rng, &mut replay, warm, cfg.train.noise_std)
        .unwrap();
    if let Some(g) = roll.gpu() {
        // One readback for the whole rollout, one submission per slot plus the readback's.
        let t = g.transfers();
        assert_eq!(t.readbacks, 1, "{t:?}");
        assert_eq!(t.submissions, cfg.train.rollout_slots as u64 + 1, "{t:?}");
    }
    (replay, rng, sums)
}

#[test]
fn push_slot_writes_the_bytes_of_begin_and_end_slot() {
    let cfg = small();
    let (n, k) = (cfg.env.num_uavs as usize, cfg.env.num_pois as usize);
    let envs = 5;
    let mut env = EnvBatch::new(&cfg, envs);
    env.reset(&[1, 2, 3, 4, 5]);
    // Capacity not a multiple of the batch: the ring wraps mid-batch.
    let bytes = (Replay::bytes_per_slot(n, k) * 13) as u64;
    let mut a = Replay::with_bytes(n, k, bytes, envs).unwrap();
    let mut b = a.clone();
    let mut pol = acp_gpu::policy::baseline("random").unwrap();
    pol.reset(&env);
    let mut act = vec![0f32; envs * n * 2];
    for _ in 0..cfg.env.slots {
        pol.act(&env, &mut act);
        let before = env.clone();
        let base = a.begin_slot(&env);
        env.step(&act);
        a.end_slot(&env, base, &act);
        let done = env.t == cfg.env.slots;
        b.push_slot(
            &SlotState::of(&before),
            &SlotState::of(&env),
            &env.seeds,
            &act,
            &env.reward,
            done,
        )
        .unwrap();
        assert_eq!(a, b);
    }
    assert!(a.slot(0).unwrap().done || a.slot(12).unwrap().done);
    // Wrong shapes are errors, not panics.
    assert!(b
        .push_slot(
            &SlotState::of(&env),
            &SlotState::of(&env),
            &env.seeds,
            &act[1..],
            &env.reward,
            false
        )
        .is_err());
}

/// Largest differences between the CPU and GPU replays, per field.
#[derive(Debug, Default)]
struct Diff {
    /// Positions, metres.
    pos_m: f32,
    /// Energies, relative.
    energy_rel: f32,
    /// Actions, absolute (they lie in about [-1.7, 1.7]).
    act_abs: f32,
    /// Actions that are not bit-identical.
    act_inexact: usize,
    /// Rewards, absolute.
    rew_abs: f32,
    /// Differing `chi`, coverage counts and `n_tk` entries, and how many were compared.
    discrete: usize,
    discrete_total: usize,
}

fn compare(cpu: &Replay, gpu: &Replay) -> Diff {
    let mut d = Diff::default();
    let mut disc = |a: &[u32], b: &[u32]| {
        d.discrete += a.iter().zip(b).filter(|(x, y)| x != y).count();
        d.discrete_total += a.len();
    };
    let (mut pos, mut en, mut act, mut rew, mut inexact) = (0f32, 0f32, 0f32, 0f32, 0usize);
    for s in 0..cpu.len {
        let (c, g): (ReplaySlot, ReplaySlot) = (cpu.slot(s).unwrap(), gpu.slot(s).unwrap());
        assert_eq!((c.t, c.seed, c.done), (g.t, g.seed, g.done), "slot {s}");
        for (u, v) in [(&c.uav, &g.uav), (&c.uav_next, &g.uav_next)] {
            for (p, q) in u.chunks(4).zip(v.chunks(4)) {
                pos = pos.max((p[0] - q[0]).abs()).max((p[1] - q[1]).abs());
                en = en.max((p[2] - q[2]).abs() / p[2].abs().max(1.0));
                disc(&[p[3] as u32], &[q[3] as u32]);
            }
        }
        let w = |v: &[u16]| v.iter().map(|&x| x as u32).collect::<Vec<_>>();
        let b = |v: &[u8]| v.iter().map(|&x| x as u32).collect::<Vec<_>>();
        disc(&w(&c.cov), &w(&g.cov));
        disc(&w(&c.cov_next), &w(&g.cov_next));
        disc(&b(&c.ntk), &b(&g.ntk));
        disc(&b(&c.ntk_next), &b(&g.ntk_next));
        for (x, y) in c.act.iter().zip(&g.act) {
            act = act.max((x - y).abs());
            inexact += usize::from(x != y);
        }
        for (x, y) in c.rew.iter().zip(&g.rew) {
            rew = rew.max((x - y).abs());
        }
    }
    d.pos_m = pos;
    d.energy_rel = en;
    d.act_abs = act;
    d.act_inexact = inexact;
    d.rew_abs = rew;
    d
}

#[test]
fn first_rollout_replay_slots_match_the_cpu_backend() {
    let Some(ctx) = common::gpu("first_rollout_replay_slots_match_the_cpu_backend") else {
        return;
    };
    let gpu = TrainBackend::Gpu(Box::new(ctx));
    let envs = 8;
    let slots = small().train.rollout_slots as usize;
    for (algo, warm) in [
        (Algo::Ddpg, true),
        (Algo::Ddpg, false),
        (Algo::Sac, false),
        (Algo::Trpo, false),
    ] {
        let (rc, gc, sc) = one_rollout(&TrainBackend::Cpu, algo, envs, warm);
        let (rg, gg, sg) = one_rollout(&gpu, algo, envs, warm);
        // The same random stream was consumed on both backends, in the same amount.
        assert_eq!(gc, gg, "{algo:?} warm {warm}: rng state");
        assert_eq!((rc.len, rc.head), (rg.len, rg.head));
        assert_eq!(rc.len, envs * slots);
        let d = compare(&rc, &rg);
        println!("{algo:?} warm={warm}: {d:?}");
        // Seen (lavapipe, 8 envs x 16 slots): positions 6e-5 m (warm-up) to 9e-5 m apart,
        // energies and rewards identical, actions 1 ULP apart (<= 1.2e-7) in 545-646 of 768
        // entries (0 in the warm-up), no discrete difference in 13 568. The bounds: positions 1e-3 m per slot (the env's per-step tolerance for
        // WGSL cos/sin, docs/GPU.md) over the rollout; energies 1e-6 relative (f32 around
        // 3.6e6 J); actions 1e-5 (the actor's forward on the device: different summation
        // order and tanh, a few ULP; the noise is the same bits); rewards 1e-5; discrete
        // entries may flip only at a tie of the link-delay threshold, allowed in 0.1 % as in the
        // env tests.
        assert!(d.pos_m <= 1e-3 * slots as f32, "{algo:?} {d:?}");
        assert!(d.energy_rel <= 1e-6, "{algo:?} {d:?}");
        assert!(d.act_abs <= 1e-5, "{algo:?} {d:?}");
        assert!(d.rew_abs <= 1e-5, "{algo:?} {d:?}");
        assert!(d.discrete * 1000 <= d.discrete_total, "{algo:?} {d:?}");
        if warm {
            // Warm-up actions come from the host stream alone: bit-identical.
            assert_eq!(d.act_inexact, 0, "{d:?}");
        }
        for (a, b) in sc.iter().zip(&sg) {
            assert!(
                (a - b).abs() <= 1e-4 * (1.0 + a.abs()),
                "reward sums {sc:?} vs {sg:?}"
            );
        }
    }
}

// ---- the command line ----

fn tmp(name: &str) -> PathBuf {
    common::cli::tmp("train-gpu", name)
}

/// ci-small, 4 envs, updates from the first iteration, a checkpoint every 2 iterations, no
/// safety layer (see [`small`]).
fn fast() -> Vec<&'static str> {
    let mut v = FAST.to_vec();
    v.extend([
        "--set",
        "train.checkpoint_every=2",
        "--set",
        "train.safety=false",
    ]);
    v
}

fn train(algo: &str, iters: &str, out: &Path, extra: &[&str]) -> Output {
    train_on("gpu", algo, iters, out, extra)
}

/// [`train`] on `backend`.
fn train_on(backend: &str, algo: &str, iters: &str, out: &Path, extra: &[&str]) -> Output {
    bin()
        .args([
            "train",
            "--backend",
            backend,
            "--algo",
            algo,
            "--iterations",
            iters,
        ])
        .args(fast())
        .args(extra)
        .args(["--out", out.to_str().unwrap()])
        .output()
        .expect("run acp-gpu")
}

fn rl_lines(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("log.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .map(|v| {
            let mut m = v.as_object().unwrap().clone();
            m.retain(|k, _| !k.starts_with("time/"));
            serde_json::Value::Object(m)
        })
        .collect()
}

#[test]
fn train_backend_gpu_runs_ddpg_and_trpo_deterministically_and_resumes() {
    if common::gpu("train_backend_gpu_runs_ddpg_and_trpo_deterministically_and_resumes").is_none() {
        return;
    }
    for algo in ["ddpg", "trpo"] {
        let a = tmp(&format!("{algo}-a"));
        let s = ok(&train(algo, "4", &a, &[]));
        assert!(s.contains("trained") && s.contains("acs-first"), "{s}");
        let la = rl_lines(&a);
        let rl: Vec<_> = la.iter().filter(|l| l["phase"] == "rl").collect();
        assert_eq!(rl.len(), 4, "{algo}");
        // Updates ran (losses logged), evaluations happened, nothing rolled back.
        assert!(
            rl.iter().all(|l| l
                .as_object()
                .unwrap()
                .keys()
                .any(|k| k.starts_with("losses/"))),
            "{algo}: {rl:?}"
        );
        assert!(rl.iter().any(|l| l["charts/eval_acs"].is_number()));
        assert!(rl.iter().all(|l| l["charts/nan_rollbacks"] == 0));
        assert!(std::fs::read_to_string(a.join("config.toml"))
            .unwrap()
            .contains("# backend = gpu"));
        // Same seed again: the same log, apart from wall-clock keys.
        let b = tmp(&format!("{algo}-b"));
        ok(&train(algo, "4", &b, &[]));
        assert_eq!(la, rl_lines(&b), "{algo}: two gpu runs differ");
        // Stopped at iteration 2 (a checkpoint at the episode boundary), resumed to 4.
        let c = tmp(&format!("{algo}-c"));
        ok(&train(algo, "2", &c, &[]));
        let o = bin()
            .args([
                "train",
                "--backend",
                "gpu",
                "--algo",
                algo,
                "--iterations",
                "4",
            ])
            .args(fast())
            .args(["--resume", c.to_str().unwrap()])
            .output()
            .unwrap();
        ok(&o);
        assert_eq!(la, rl_lines(&c), "{algo}: resumed gpu run differs");
        for d in [a, b, c] {
            let _ = std::fs::remove_dir_all(d);
        }
    }
}

/// `bench train --backend gpu` on ci-small, 4 envs, 32 steps (2 iterations), with `extra`
/// arguments: its JSON line.
fn bench_train_gpu(extra: &[&str]) -> serde_json::Value {
    let o = bin()
        .args(["bench", "train", "--backend", "gpu", "--config"])
        .args([
            "configs/ci-small.toml",
            "--set",
            "train.safety=false",
            "--envs",
            "4",
            "--steps",
            "32",
            "--json",
        ])
        .args(extra)
        .output()
        .unwrap();
    serde_json::from_str(ok(&o).trim()).unwrap()
}

#[test]
fn bench_train_backend_gpu_reports_env_steps() {
    if common::gpu("bench_train_backend_gpu_reports_env_steps").is_none() {
        return;
    }
    let v = bench_train_gpu(&["--algo", "ddpg"]);
    assert_eq!(v["bench"], "train");
    assert_eq!(v["backend"], "gpu");
    assert_eq!(v["iterations"], 2);
    assert!(v["env_steps_per_s"].as_f64().unwrap() > 0.0, "{v}");
    assert!(v["rollout_share"].as_f64().unwrap() > 0.0, "{v}");
    // The learner on the device, reported apart from the rollouts (DDPG: the fused update,
    // exactly one readback per update).
    assert_eq!(v["algo"], "ddpg", "{v}");
    assert_eq!(v["update_device"], "gpu", "{v}");
    assert!(v["learner_updates_per_s"].as_f64().unwrap() > 0.0, "{v}");
    assert!(v["learner_agents_per_s"].as_f64().unwrap() > 0.0, "{v}");
    assert!(v["rollout_env_steps_per_s"].as_f64().unwrap() > 0.0, "{v}");
    assert_eq!(v["update_readbacks_per_update"].as_f64(), Some(1.0), "{v}");
    // Its observations built on the device: 10 uploads of compact states (8 once the grid's
    // PoI layout is there) in place of 12 of observations, so fewer than the 51 of before.
    let uploads = v["update_uploads_per_update"].as_f64().unwrap();
    assert!(uploads < 51.0, "{v}");
    assert!(
        v["update_upload_bytes_per_update"].as_f64().unwrap() > 0.0,
        "{v}"
    );
}

#[test]
fn bench_train_ppo_on_the_device_reads_back_once_per_minibatch_step() {
    if common::gpu("bench_train_ppo_on_the_device_reads_back_once_per_minibatch_step").is_none() {
        return;
    }
    let v = bench_train_gpu(&["--algo", "ppo"]);
    assert_eq!(
        (v["algo"].as_str(), v["iterations"].as_u64()),
        (Some("ppo"), Some(2)),
        "{v}"
    );
    assert_eq!(v["update_device"], "gpu", "{v}");
    // The fused minibatch step (`train::algo::ppo::device`): one readback per step (an update is one
    // minibatch step, 4 epochs x 4 minibatches an iteration) and one per iteration for the
    // rollout's values: 17 / 16 (pass by pass it was 67 / 16).
    assert_eq!(
        v["update_readbacks_per_update"].as_f64(),
        Some(17.0 / 16.0),
        "{v}"
    );
}

#[test]
fn what_the_gpu_trainer_refuses_is_a_clear_error() {
    // Needs no adapter: both are refused before or instead of opening one.
    let out = tmp("refused");
    let o = train("ddpg", "2", &out, &["--arch", "mlp"]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("--arch mlp") && e.contains("--backend cpu"),
        "{e}"
    );
    assert!(!e.contains("panicked"), "{e}");
    // The default safety layer runs on the host: refused with the key that turns it off.
    let o = bin()
        .args(["train", "--backend", "gpu", "--iterations", "2"])
        .args(FAST)
        .args(["--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("train.safety=false"), "{e}");
    assert!(!out.join("log.jsonl").exists(), "nothing written");
    // No adapter matches: an error naming the backend, exit code 2, no panic.
    let o = bin()
        .env("WGPU_ADAPTER_NAME", "no-such-adapter-7f3a")
        .args(["train", "--backend", "gpu", "--iterations", "2"])
        .args(fast())
        .args(["--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("--backend gpu") && e.contains("adapter"), "{e}");
    assert!(!e.contains("panicked"), "{e}");
    assert!(!out.join("log.jsonl").exists(), "nothing written");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_batch_over_the_device_limits_fails_before_anything_is_written() {
    let Some(ctx) = common::gpu("a_batch_over_the_device_limits_fails_before_anything_is_written")
    else {
        return;
    };
    // The paper config's largest observation buffer is poi_feat, [E, K, 4] f32 = 1600 B per env
    // (the masks are bit-packed on the device).
    let (_, max) = ctx.binding_limit();
    let envs = max / 1600 + 1;
    if envs > 100_000 {
        eprintln!(
            "SKIPPED the limit check: this adapter binds {max} B, {envs} envs would be needed"
        );
        return;
    }
    let out = tmp("too-big");
    let o = bin()
        .args(["train", "--backend", "gpu", "--set", "train.safety=false"])
        .args(["--iterations", "1", "--envs"])
        .arg(envs.to_string())
        // So many envs are also over the host's memory budget (the update's whole rollout):
        // a limit above it lets the device's own check speak.
        .args(["--max-memory", "1T"])
        .args(["--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("exceeds the adapter limit") && e.contains("envs"),
        "{e}"
    );
    assert_eq!(e.matches("exceeds").count(), 1, "said once: {e}");
    assert!(!out.exists(), "nothing written before the check");
}

#[test]
fn auto_uses_the_device_where_it_can_and_falls_back_to_the_cpu_otherwise() {
    let Some(ctx) = common::gpu("auto_uses_the_device_where_it_can_and_falls_back_to_the_cpu")
    else {
        return;
    };
    // `auto` only hands a context over for a hardware adapter (main.rs); here lavapipe stands in.
    let auto = TrainBackend::Auto(Box::new(ctx.clone()));
    let learner = |cfg: &Config, arch: Arch| {
        let (n, k) = (cfg.env.num_uavs as usize, cfg.env.num_pois as usize);
        Learner::new(Algo::Ddpg, arch, n, k, &cfg.train, &mut SplitMix64::new(0)).unwrap()
    };
    let cfg = small();
    let r = Rollouts::new(&auto, &cfg, 4, &learner(&cfg, Arch::Transformer)).unwrap();
    assert_eq!(r.backend().name(), "gpu");
    assert!(r.gpu().is_some());
    let r = Rollouts::new(&auto, &cfg, 4, &learner(&cfg, Arch::Mlp)).unwrap();
    assert_eq!(r.backend().name(), "cpu", "mlp falls back");
    let gpu = TrainBackend::Gpu(Box::new(ctx.clone()));
    let e = Rollouts::new(&gpu, &cfg, 4, &learner(&cfg, Arch::Mlp))
        .err()
        .expect("--backend gpu refuses mlp")
        .to_string();
    assert!(e.contains("--backend cpu"), "{e}");
    // A batch over the device's limits (paper config, poi_feat 1600 B per env).
    let mut paper = Config::default();
    paper.train.safety = false;
    let (_, max) = ctx.binding_limit();
    let envs = (max / 1600 + 1) as usize;
    if envs <= 100_000 {
        let l = learner(&paper, Arch::Transformer);
        let r = Rollouts::new(&auto, &paper, envs, &l).unwrap();
        assert_eq!(r.backend().name(), "cpu", "over the limits falls back");
        let e = Rollouts::new(&gpu, &paper, envs, &l)
            .err()
            .expect("gpu: an error");
        assert!(e.to_string().contains("exceeds the adapter limit"), "{e}");
    } else {
        eprintln!("SKIPPED the over-the-limits part: this adapter binds {max} B");
    }
}

#[test]
fn trpo_learns_the_trivial_scenario_with_gpu_rollouts() {
    // tests/train_learning.rs's scenario and margins, rollouts on the device: a wrong action,
    // reward or state in the recorded slots would stop it learning. Seen on lavapipe: trained
    // ACS 0.990 (cpu backend 0.988), random 0.585; about 10 s.
    let Some(ctx) = common::gpu("trpo_learns_the_trivial_scenario_with_gpu_rollouts") else {
        return;
    };
    let sets: Vec<String> = [
        "train.safety=false",
        "env.cells=4",
        "env.num_pois=4",
        "env.num_uavs=1",
        "env.slots=32",
        "train.eval_every=8",
        "train.eval_episodes=8",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let out = tmp("learn");
    let s = acp_gpu::train::train(&acp_gpu::train::TrainOptions {
        cfg: Config::load(None, &sets).unwrap(),
        envs: 32,
        algo: Algo::Trpo,
        arch: Arch::Transformer,
        pretrain: false,
        iterations: 96,
        seed: 0,
        out: out.clone(),
        resume: false,
        progress: false,
        backend: TrainBackend::Gpu(Box::new(ctx)),
        init: None,
    })
    .unwrap();
    let _ = std::fs::remove_dir_all(&out);
    // The updates ran on the device too (every network pass; Adam on the host).
    assert_eq!(s.update_device, "gpu");
    let t = s.update_transfers.expect("device traffic");
    println!(
        "updates on the device: {:.1} s of {:.1} s, {t:?}",
        s.update_seconds, s.loop_seconds
    );
    assert!(t.readbacks >= s.loop_updates, "{t:?}");
    let trained = acp_gpu::report::mean_metrics(&s.trained);
    let random =
        acp_gpu::report::mean_metrics(&s.baselines.iter().find(|(n, _)| n == "random").unwrap().1);
    println!("trained {trained:?}\nrandom  {random:?}");
    assert!(
        trained.acs > random.acs + 0.2,
        "ACS {} vs {}",
        trained.acs,
        random.acs
    );
    assert!(trained.fairness > random.fairness);
    assert!(
        trained.ret > random.ret + 10.0,
        "return {} vs {}",
        trained.ret,
        random.ret
    );
}

#[test]
fn td3_and_sac_train_on_gpu_rollouts() {
    if common::gpu("td3_and_sac_train_on_gpu_rollouts").is_none() {
        return;
    }
    for algo in ["td3", "sac"] {
        let out = tmp(&format!("{algo}-smoke"));
        ok(&train(algo, "2", &out, &["--pretrain", "off"]));
        let rl: Vec<_> = rl_lines(&out)
            .into_iter()
            .filter(|l| l["phase"] == "rl")
            .collect();
        assert_eq!(rl.len(), 2, "{algo}");
        // With --pretrain off the first 64 env-slots are uniform warm-up actions (iteration 0),
        // then the actor explores and the updates run (iteration 1).
        assert!(
            rl[1]
                .as_object()
                .unwrap()
                .keys()
                .any(|k| k.starts_with("losses/")),
            "{algo}: {rl:?}"
        );
        if algo == "sac" {
            assert!(rl[1]["charts/log_std"].is_number());
        }
        let _ = std::fs::remove_dir_all(&out);
    }
}

#[test]
fn crr_trains_on_the_device_through_the_per_pass_path_like_the_cpu() {
    if common::gpu("crr_trains_on_the_device_through_the_per_pass_path_like_the_cpu").is_none() {
        return;
    }
    // CRR (`train.crr`) has no fused kernels: `offpolicy::fused_applies` sends it to the per-pass
    // path. Two device runs agree exactly; against the CPU backend (float tolerances of the
    // rollout and the passes) the filter keeps the same shares of each batch.
    let crr = ["--set", "train.crr=true"];
    let (a, b, c) = (tmp("crr-a"), tmp("crr-b"), tmp("crr-cpu"));
    ok(&train("ddpg", "4", &a, &crr));
    ok(&train("ddpg", "4", &b, &crr));
    let (la, lb) = (rl_lines(&a), rl_lines(&b));
    assert_eq!(la, lb, "two gpu CRR runs differ");
    ok(&train_on("cpu", "ddpg", "4", &c, &crr));
    let kept = |l: &[serde_json::Value]| -> Vec<f64> {
        l.iter()
            .filter_map(|r| r["losses/crr_kept"].as_f64())
            .collect()
    };
    let (kg, kc) = (kept(&la), kept(&rl_lines(&c)));
    assert!(!kg.is_empty() && kg.len() == kc.len(), "{kg:?} vs {kc:?}");
    for (g, c) in kg.iter().zip(&kc) {
        assert!((g - c).abs() <= 0.02, "crr_kept gpu {g} vs cpu {c}");
    }
    // Only DDPG and TD3 read the key: with it SAC keeps its fused update (one readback; it was
    // sent to the per-pass path, 11, before `fused_applies` asked the algorithm), DDPG does not.
    let readbacks = |algo: &str| {
        bench_train_gpu(&["--algo", algo, "--set", "train.crr=true"])["update_readbacks_per_update"]
            .as_f64()
            .unwrap()
    };
    assert_eq!(readbacks("sac"), 1.0);
    assert!(readbacks("ddpg") > 1.0);
    for d in [a, b, c] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn critics_reading_their_neighbours_actions_train_on_the_device_without_the_fused_update() {
    if common::gpu(
        "critics_reading_their_neighbours_actions_train_on_the_device_without_the_fused_update",
    )
    .is_none()
    {
        return;
    }
    // `train.critic_nbr_actions`: the critics' passes run on the device with 7-feature
    // neighbour tokens built on the host, and the update takes the per-pass path (the fused
    // update does not build those tokens); the run is deterministic, and its critics learn
    // (finite losses). One update against the CPU's: tests/learn_gpu_matches_cpu.rs.
    let set = ["--set", "train.critic_nbr_actions=true"];
    for algo in ["ddpg", "sac"] {
        let (a, b) = (tmp(&format!("nbr-{algo}-a")), tmp(&format!("nbr-{algo}-b")));
        ok(&train(algo, "4", &a, &set));
        ok(&train(algo, "4", &b, &set));
        let (la, lb) = (rl_lines(&a), rl_lines(&b));
        assert_eq!(la, lb, "two gpu {algo} runs differ");
        let losses: Vec<f64> = la
            .iter()
            .filter_map(|r| r["losses/critic"].as_f64())
            .collect();
        assert!(
            !losses.is_empty() && losses.iter().all(|v| v.is_finite()),
            "{algo}: {losses:?}"
        );
        assert!(
            bench_train_gpu(&["--algo", algo, "--set", "train.critic_nbr_actions=true"])
                ["update_readbacks_per_update"]
                .as_f64()
                .unwrap()
                > 1.0,
            "{algo}: the fused update ran"
        );
        for d in [a, b] {
            let _ = std::fs::remove_dir_all(d);
        }
    }
}

#[test]
fn the_lagrangian_penalty_reaches_the_device_envs() {
    if common::gpu("the_lagrangian_penalty_reaches_the_device_envs").is_none() {
        return;
    }
    // ci-small with a 30 m link range fails every evaluation episode, so PPO's Lagrangian scale
    // (`train.ppo_failed_target`) rises after iteration 1 and iteration 2's rollout is paid at
    // it: on the device as on the CPU (the rollout rewards agree to float rounding), and not as
    // the fixed-scale device run.
    let base = [
        "--set",
        "env.comm_range_m=30",
        "--set",
        "train.ppo_anneal_lr=false",
    ];
    let lag = [
        "--set",
        "train.ppo_failed_target=0.5",
        "--set",
        "train.ppo_lambda_lr=2",
    ];
    let with_lag: Vec<&str> = base.iter().chain(&lag).copied().collect();
    let (g, f, c) = (tmp("lag-gpu"), tmp("lag-gpu-fixed"), tmp("lag-cpu"));
    ok(&train("ppo", "4", &g, &with_lag));
    ok(&train("ppo", "4", &f, &base));
    ok(&train_on("cpu", "ppo", "4", &c, &with_lag));
    let rl = |d: &Path| -> Vec<serde_json::Value> {
        rl_lines(d)
            .into_iter()
            .filter(|l| l["phase"] == "rl")
            .collect()
    };
    let (lg, lf, lc) = (rl(&g), rl(&f), rl(&c));
    let scales = |l: &[serde_json::Value]| -> Vec<f64> {
        l.iter()
            .map(|r| r["charts/penalty_scale"].as_f64().unwrap())
            .collect()
    };
    assert_eq!(scales(&lg), scales(&lc), "the device run's scale differs");
    assert!(scales(&lg)[2] > scales(&lg)[1], "{:?}", scales(&lg));
    assert!(lf[2]["charts/penalty_scale"].is_null());
    let reward = |l: &[serde_json::Value]| l[2]["charts/rollout_reward"].as_f64().unwrap();
    let (rg, rf, rc) = (reward(&lg), reward(&lf), reward(&lc));
    assert!(
        (rg - rc).abs() <= 0.02 * rc.abs().max(0.1),
        "gpu {rg} vs cpu {rc}"
    );
    assert!(
        rg < rf - 0.05,
        "the raised penalty was not paid on the device: {rg} vs {rf}"
    );
    for d in [g, f, c] {
        let _ = std::fs::remove_dir_all(d);
    }
}
