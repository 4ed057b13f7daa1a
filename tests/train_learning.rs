//! The trainer learns: on a trivial scenario (one UAV, four PoIs on a 400 m square, 32 slots)
//! the best trained actor clearly beats uniform random actions on ACS, fairness and return,
//! evaluated on the fixed evaluation seeds. (Hovering at the area's centre covers all four PoIs;
//! random actions waste slots at the border.)

use acp_gpu::config::Config;
use acp_gpu::nn::Arch;
use acp_gpu::report::mean_metrics;
use acp_gpu::train::{train, Algo, TrainBackend, TrainOptions};

fn tiny() -> Config {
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
    Config::load(None, &sets).unwrap()
}

#[test]
fn trpo_learns_the_trivial_scenario_from_scratch() {
    let out = std::env::temp_dir().join(format!("acp-learn-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let s = train(&TrainOptions {
        cfg: tiny(),
        envs: 32,
        algo: Algo::Trpo,
        arch: Arch::Transformer,
        pretrain: false,
        iterations: 96,
        seed: 0,
        out: out.clone(),
        resume: false,
        progress: false,
        backend: TrainBackend::Cpu,
    })
    .unwrap();
    let trained = mean_metrics(&s.trained);
    let random = mean_metrics(&s.baselines.iter().find(|(n, _)| n == "random").unwrap().1);
    println!("trained {trained:?}\nrandom  {random:?}");
    // Measured: trained ACS ~0.98 vs random ~0.60; margins are wide on purpose.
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
fn dagger_rounds_fix_the_clone_where_plain_cloning_drifts() {
    // One RL iteration with the actor still frozen (actor_delay_iters = 32): the evaluated policy
    // is the pre-trained clone. Measured: plain cloning ACS 0.50 (it drifts to the border, where
    // the expert never goes), two DAgger rounds 0.88 (the expert, acs-first: 0.91).
    let run = |rounds: u32| {
        let mut cfg = tiny();
        cfg.train.eval_every = 1;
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
