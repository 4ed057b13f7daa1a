//! The trainer learns: on a trivial scenario (one UAV, four PoIs on a 400 m square, 32 slots)
//! the best trained actor clearly beats uniform random actions on ACS, fairness and return,
//! evaluated on the fixed evaluation seeds. (Hovering at the area's centre covers all four PoIs;
//! random actions waste slots at the border.) And every algorithm's RL phase improves on a weak
//! pre-trained start there (a clone stopped after two epochs).

use acp_gpu::config::{Config, Preset};
use acp_gpu::nn::Arch;
use acp_gpu::report::mean_metrics;
use acp_gpu::train::{train, Algo, TrainBackend, TrainOptions};

/// The trivial scenario with `algo`'s preset (`started`: a run with pre-training).
fn tiny(algo: Algo, started: bool) -> Config {
    let sets: Vec<String> = [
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
    let preset = Preset {
        algo: algo.name(),
        started,
    };
    Config::load_preset(None, Some(preset), &sets).unwrap()
}

/// Trains `algo` from scratch on the trivial scenario and checks it clearly beats random actions.
fn learns_the_trivial_scenario_from_scratch(algo: Algo) {
    let out =
        std::env::temp_dir().join(format!("acp-learn-{}-{}", algo.name(), std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let s = train(&TrainOptions {
        cfg: tiny(algo, false),
        envs: 32,
        algo,
        arch: Arch::Transformer,
        pretrain: false,
        iterations: 96,
        seed: 0,
        out: out.clone(),
        resume: false,
        progress: false,
        backend: TrainBackend::Cpu,
        init: None,
    })
    .unwrap();
    let trained = mean_metrics(&s.trained);
    let random = mean_metrics(&s.baselines.iter().find(|(n, _)| n == "random").unwrap().1);
    println!("{}: trained {trained:?}\nrandom  {random:?}", algo.name());
    // Margins are wide on purpose.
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
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn trpo_learns_the_trivial_scenario_from_scratch() {
    // Measured: trained ACS ~0.98 vs random ~0.60.
    learns_the_trivial_scenario_from_scratch(Algo::Trpo);
}

#[test]
fn ppo_learns_the_trivial_scenario_from_scratch() {
    // Measured: trained ACS 0.93, return 27.7 vs random 0.59, 5.3.
    learns_the_trivial_scenario_from_scratch(Algo::Ppo);
}

#[test]
fn dagger_rounds_fix_the_clone_where_plain_cloning_drifts() {
    // One RL iteration with the actor still frozen (actor_delay_iters = 32): the evaluated policy
    // is the pre-trained clone. Measured: plain cloning ACS 0.50 (it drifts to the border, where
    // the expert never goes), two DAgger rounds 0.88 (the expert, acs-first: 0.91).
    let run = |rounds: u32| {
        let mut cfg = tiny(Algo::Ddpg, true);
        cfg.train.eval_every = Some(1);
        cfg.train.bc_dagger_rounds = rounds;
        let out = std::env::temp_dir().join(format!("acp-dagger-{}-{rounds}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        let s = train(&TrainOptions {
            cfg,
            envs: 8,
            algo: Algo::Ddpg,
            arch: Arch::Transformer,
            pretrain: true,
            iterations: 1,
            seed: 0,
            out: out.clone(),
            resume: false,
            progress: false,
            backend: TrainBackend::Cpu,
            init: None,
        })
        .unwrap();
        let _ = std::fs::remove_dir_all(&out);
        let expert = mean_metrics(
            &s.baselines
                .iter()
                .find(|(n, _)| n == "acs-first")
                .unwrap()
                .1,
        );
        (mean_metrics(&s.trained), expert)
    };
    let (plain, expert) = run(0);
    let (dagger, _) = run(2);
    println!("plain {plain:?}\ndagger {dagger:?}\nexpert {expert:?}");
    assert!(
        dagger.acs > plain.acs + 0.2,
        "{} vs {}",
        dagger.acs,
        plain.acs
    );
    assert!(dagger.ret > plain.ret);
    assert!(dagger.acs > 0.8 * expert.acs);
}

/// The evaluation score (ACS x fairness) of the pre-trained actor and the best RL evaluation, from
/// a run's log.
fn start_and_best(out: &std::path::Path) -> (f64, f64) {
    let text = std::fs::read_to_string(out.join("log.jsonl")).unwrap();
    let rows: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let score = |r: &serde_json::Value| {
        r["charts/eval_acs"].as_f64().unwrap() * r["charts/eval_fairness"].as_f64().unwrap()
    };
    let start = rows
        .iter()
        .find(|r| r["phase"] == "pretrain" && r["charts/eval_acs"].is_number())
        .map(score)
        .expect("no pre-training evaluation");
    let best = rows
        .iter()
        .filter(|r| r["phase"] == "rl" && r["charts/eval_acs"].is_number())
        .map(score)
        .fold(f64::NEG_INFINITY, f64::max);
    (start, best)
}

#[test]
fn every_algorithm_improves_on_a_weak_pretrained_start() {
    // Measured (seed 0, start 0.25): ppo 0.99, trpo 0.99, ddpg (TD3+BC, 32 updates per
    // iteration) 0.96, td3 (the same; its default since 2026-12-24, centralised critics at the
    // actor rate 1e-4) 0.91 (0.69 with the local critic at 3e-5, its default before), sac (32
    // updates) 0.46. On the paper's scenario the
    // plain DDPG loss collapses from a good clone instead (docs/RESULTS.md). The off-policy
    // learners see the scenario's penalty here (`offpolicy_penalty_scale=1`): with the default
    // 0.25 this one-UAV scenario's border penalty pulls less and ddpg reached 0.53, td3 0.29 in
    // the 96 iterations (measured 2026-12-17; docs/RESULTS.md).
    let off = |extra: &'static [&'static str]| -> Vec<&'static str> {
        let mut v = vec!["train.offpolicy_penalty_scale=1"];
        v.extend_from_slice(extra);
        v
    };
    let (bc, crr, sac) = (
        off(&["train.td3bc_alpha=2.5", "train.updates_per_iter=32"]),
        // CRR's filtered regression (`train.crr`): 0.251 -> 0.868 (measured 2026-12-18).
        off(&["train.crr=true", "train.updates_per_iter=32"]),
        // SAC's default anchor (weight 4) holds it near this weak start: 0.247 -> 0.279
        // (measured 2026-12-17); the test checks SAC's own loss learns.
        off(&["train.updates_per_iter=32", "train.anchor_weight=0"]),
    );
    let recipe: &[(Algo, &[&str])] = &[
        (Algo::Ppo, &[]),
        (Algo::Trpo, &[]),
        (Algo::Ddpg, &bc),
        (Algo::Ddpg, &crr),
        (Algo::Td3, &bc),
        (Algo::Sac, &sac),
    ];
    for (run, (algo, sets)) in recipe.iter().enumerate() {
        let mut all: Vec<String> = [
            "env.cells=4",
            "env.num_pois=4",
            "env.num_uavs=1",
            "env.slots=32",
            "train.eval_every=4",
            "train.eval_episodes=8",
            "train.actor_delay_iters=4",
            "train.warmup_slots=0",
            "train.bc_max_epochs=2",
            "train.bc_dagger_rounds=0",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        all.extend(sets.iter().map(|s| s.to_string()));
        let preset = Preset {
            algo: algo.name(),
            started: true,
        };
        let cfg = Config::load_preset(None, Some(preset), &all).unwrap();
        let out = std::env::temp_dir().join(format!(
            "acp-improve-{}-{run}-{}",
            algo.name(),
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&out);
        train(&TrainOptions {
            cfg,
            envs: 32,
            algo: *algo,
            arch: Arch::Transformer,
            pretrain: true,
            iterations: 96,
            seed: 0,
            out: out.clone(),
            resume: false,
            progress: false,
            backend: TrainBackend::Cpu,
            init: None,
        })
        .unwrap();
        let (start, best) = start_and_best(&out);
        println!("{} {sets:?}: start {start:.3} best {best:.3}", algo.name());
        assert!(
            best > start + 0.15,
            "{} {sets:?}: the RL phase did not improve on its start ({start:.3} -> best {best:.3})",
            algo.name()
        );
        let _ = std::fs::remove_dir_all(&out);
    }
}
