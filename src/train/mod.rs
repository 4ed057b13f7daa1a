//! `acp-gpu train`: centralised training, decentralised execution (DESIGN.md section 4). One
//! actor and one critic shared by all UAVs; E parallel environments; baseline-assisted
//! pre-training, then DDPG / TD3 / SAC (off-policy, replay of whole slots) or TRPO (on-policy).
//!
//! An iteration: every env plays `rollout_slots` slots with the exploring actor, the slots go to
//! the replay buffer, then `updates_per_iter` gradient updates (TRPO: one trust-region step on
//! the fresh rollout). Every `eval_every` iterations the deterministic actor is evaluated on
//! fixed seeds, and `best.safetensors` keeps the best ACS x fairness (or the best return:
//! `train.best_by`). Checkpoints fall on episode boundaries, so a resumed run rebuilds the env
//! batch from seeds alone and continues bit-identically (`tests/train_resume.rs`).

pub mod agent;
pub mod algo;
pub mod batch;
pub mod gpu_rollout;
pub mod normalize;
pub mod pretrain;
pub mod profile;
pub mod replay;
pub mod rng;
pub mod rollout;
pub mod runstate;

use crate::config::{Config, Pick};
use crate::env::{EpisodeMetrics, Params};
use crate::eval::run_episodes;
use crate::nn::{self, Arch, CheckpointMeta, NnError};
use crate::policy::safety::{SafetyLayer, Shielded};
use crate::policy::{self, learned::ActorPolicy};
use crate::report::{self, mean_metrics};
use agent::Learner;
pub use algo::Algo;
use batch::Batch;
use replay::Replay;
use rng::SplitMix64;
pub use rollout::{Rollouts, TrainBackend};
use runstate::{
    newest_checkpoint, started_here, state_crc, TrainerState, CONFIG_HASH_LINE, STATE_CRC_KEY,
};
use serde_json::{json, Map, Value};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Losses of one update, by log key.
pub type Losses = Vec<(&'static str, f32)>;

/// Errors of an update (the NaN guard rolls back on `NonFinite`).
#[derive(Debug, thiserror::Error)]
pub enum UpdateError {
    #[error("non-finite value in `{0}`")]
    NonFinite(String),
    #[error(transparent)]
    Nn(#[from] NnError),
    #[error("missing network `{0}`")]
    Missing(&'static str),
    #[error("{0}")]
    Other(String),
}

/// Errors of a training run.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("{0}")]
    Setup(String),
    #[error("--resume `{path}`: {reason}")]
    Resume { path: String, reason: String },
    #[error(transparent)]
    Update(#[from] UpdateError),
    #[error(transparent)]
    Report(#[from] report::ReportError),
    /// `OUT/dashboard.html`.
    #[error(transparent)]
    View(#[from] crate::view::ViewError),
    #[error(transparent)]
    Checkpoint(#[from] nn::CheckpointError),
    #[error(transparent)]
    Replay(#[from] replay::ReplayError),
    #[error(transparent)]
    Nn(#[from] NnError),
    /// Not `#[from]`: the message already holds the device error, and `{:#}` would print it
    /// twice as its source.
    #[error("--backend gpu: {0}")]
    Gpu(crate::gpu::GpuError),
    /// `train.max_nan_rollbacks` updates in a row were non-finite and rolled back: the run
    /// cannot learn with these values (exit 1). Its checkpoints, all of good parameters, stay.
    #[error("iteration {iteration}: {updates} updates in a row were non-finite (last in `{what}`) and rolled back (train.max_nan_rollbacks): training cannot learn with this config; the run keeps its last checkpoint (lower a learning rate or train.init_log_std)")]
    CannotLearn {
        iteration: u32,
        updates: u32,
        what: String,
    },
    /// Stopped by SIGINT / SIGTERM at an episode boundary, after writing its checkpoint.
    #[error("interrupted: `{out}` holds a checkpoint at iteration {iteration}; continue with --resume {out}")]
    Interrupted { out: String, iteration: u32 },
}

impl From<crate::gpu::GpuError> for TrainError {
    fn from(e: crate::gpu::GpuError) -> Self {
        TrainError::Gpu(e)
    }
}

/// What `train` was asked to do.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    pub cfg: Config,
    pub envs: usize,
    pub algo: Algo,
    pub arch: Arch,
    pub pretrain: bool,
    pub iterations: u32,
    pub seed: u64,
    pub out: PathBuf,
    pub resume: bool,
    /// Show a progress bar (stderr).
    pub progress: bool,
    /// Where rollouts run (the updates and evaluations run on the CPU either way).
    pub backend: TrainBackend,
    /// Start from this checkpoint's actor (and critics / value function where it has them, by
    /// tensor name) instead of pre-training (`--init`; the paper's Fig. 13(c-d) fine-tuning).
    pub init: Option<PathBuf>,
}

/// Result of a run: the final comparison table rows.
#[derive(Debug, Clone)]
pub struct TrainSummary {
    pub trained: Vec<EpisodeMetrics>,
    pub baselines: Vec<(String, Vec<EpisodeMetrics>)>,
    /// The best evaluation's score (`train.best_by`).
    pub best_score: f32,
    /// Wall time of the whole call (pre-training, loop, final comparison).
    pub seconds: f64,
    /// Wall time of the RL loop of this call, and the env-steps and updates it made.
    pub loop_seconds: f64,
    pub loop_env_steps: u64,
    pub loop_updates: u64,
    /// Wall time of the rollouts within the loop.
    pub rollout_seconds: f64,
    /// Wall time of the updates within the loop.
    pub update_seconds: f64,
    /// Where the updates' network passes ran (`cpu`, `gpu`), and their device traffic.
    pub update_device: &'static str,
    pub update_transfers: Option<crate::gpu::Transfers>,
    pub env_steps: u64,
}

/// Which part of a run a learner's scenario is for ([`learner_config`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// Expert episodes and pre-training (DAgger rounds, the critic's TD(1) regression).
    Pretrain,
    /// The RL phase's rollouts and replay.
    Rl,
}

/// The scenario as the learner sees it: `cfg` with the eq. 8 penalty scaled by
/// `train.ppo_penalty_scale` (PPO) or, for DDPG, TD3 and SAC, `train.offpolicy_penalty_scale` in
/// pre-training and `train.offpolicy_rl_penalty_scale` (unset: the same) in the RL phase; TRPO
/// learns on `cfg`'s. Evaluations, the `best.safetensors` pick and the closing table use `cfg`
/// itself.
pub fn learner_config(cfg: &Config, algo: Algo, stage: Stage) -> Config {
    let mut c = cfg.clone();
    c.env.penalty *= algo.imp().penalty_scale(&cfg.train, stage);
    c
}

/// `cfg` with the keys whose default follows other keys filled in, when unset:
/// `train.bc_select_seed` is `train.eval_seed +` [`crate::config::BC_SELECT_OFFSET`];
/// `train.eval_every`, `train.checkpoint_every` and `train.ppo_minibatches` are their slot
/// intervals in iterations of `train.rollout_slots`. `train` runs on the result, so
/// OUT/config.toml and the checkpoints' config hash hold the values used. (The keys whose
/// default is the algorithm's come from its preset, `config::PRESETS`, when the config is
/// loaded.)
pub fn resolve_defaults(cfg: &Config) -> Config {
    use crate::config::BC_SELECT_OFFSET;
    let mut c = cfg.clone();
    let t = &mut c.train;
    if t.bc_select_seed.is_none() {
        t.bc_select_seed = Some(t.eval_seed.saturating_add(BC_SELECT_OFFSET));
    }
    // The intervals, in iterations of the rollout.
    t.eval_every = Some(t.eval_interval());
    t.ppo_minibatches = Some(t.minibatches());
    t.checkpoint_every = Some(t.checkpoint_interval());
    c
}

/// `train --iterations` when not given: [`crate::config::BUDGET_SLOTS`] slots of play per env
/// in iterations of `train.rollout_slots` (384 of 16 slots, 24 of 256), at least 1.
pub fn default_iterations(cfg: &Config) -> u32 {
    cfg.train.rollouts_in(crate::config::BUDGET_SLOTS)
}

/// Seed of training episode `j` of env `e` (far from eval and expert seeds).
fn train_seed(seed: u64, episode: u64, envs: usize, e: usize) -> u64 {
    seed.wrapping_mul(1_000_003)
        .wrapping_add(10_000_000 + episode * envs as u64 + e as u64)
}

/// The trainer's full state between iterations (what a checkpoint holds).
struct State {
    l: Learner,
    rng: SplitMix64,
    replay: Replay,
    /// Next iteration to run.
    iter: u32,
    /// The best evaluation so far (`train.best_by`, `train.best_max_failed`).
    best: Pick,
    env_steps: u64,
    /// PPO's Lagrangian penalty scale (`train.ppo_failed_target`) of the next training episode;
    /// `None` when the learner's penalty is fixed.
    penalty_scale: Option<f32>,
    /// Updates rolled back as non-finite in a row (`train.max_nan_rollbacks`); a resume starts
    /// counting again.
    nan_streak: u32,
}

/// The Lagrangian penalty scale a run starts with: `train.ppo_penalty_scale` for PPO with
/// `train.ppo_failed_target` set, else none.
fn initial_penalty_scale(o: &TrainOptions) -> Option<f32> {
    let t = &o.cfg.train;
    o.algo
        .imp()
        .adapts_penalty(t)
        .then_some(t.ppo_penalty_scale)
}

fn setup_err(e: impl std::fmt::Display) -> TrainError {
    TrainError::Setup(e.to_string())
}

/// A run directory ready to train in: the options with the backend resolved, the learner's
/// scenario, the run's config hash and paths, and the directory's lock (held until the run ends).
struct Run {
    o: TrainOptions,
    /// The scenario the learner pre-trains on ([`learner_config`], [`Stage::Pretrain`]; the
    /// rollouts hold the RL phase's); evaluations use `o.cfg`.
    learn: Config,
    p: Params,
    iters_per_ep: u32,
    /// Iterations between checkpoints, a multiple of `iters_per_ep`.
    ckpt_every: u32,
    cfg_text: String,
    hash: String,
    ckpt_dir: PathBuf,
    log_path: PathBuf,
    /// Continue from `newest` (false: start afresh, also for `--resume` of a run stopped
    /// before its first checkpoint).
    resume: bool,
    newest: Option<(u32, PathBuf)>,
    _lock: report::rundir::DirLock,
}

/// Runs (or resumes) a training run; writes OUT/config.toml, OUT/log.jsonl,
/// OUT/checkpoints/*.safetensors and OUT/best.safetensors. One iteration: a rollout, the
/// update, every `eval_every` iterations an evaluation, the log, on episode boundaries a
/// checkpoint.
pub fn train(o: &TrainOptions) -> Result<TrainSummary, TrainError> {
    let (run, mut roll) = setup(o)?;
    let o = &run.o;
    let t = &o.cfg.train;
    let t0 = Instant::now();
    let (mut st, mut log_lines) = start(&run)?;

    let mut batch = Batch::default();
    let bar = progress_bar(o, st.iter);
    let mut last_eval = String::new();
    // Undiscounted return of the current training episodes, summed over envs and UAVs.
    let mut ep_return = 0f64;
    let run_start = Instant::now();
    let steps_at_start = st.env_steps;
    let updates_at_start = st.l.updates;
    let (mut rollout_seconds, mut update_seconds) = (0f64, 0f64);
    // `--backend gpu`: the updates' network passes on the device too.
    if let TrainBackend::Gpu(ctx) = &o.backend {
        st.l.use_device(ctx)?;
    }
    let mut interrupted = false;
    while st.iter < o.iterations {
        // SIGINT / SIGTERM: stop on an episode boundary, the only place a checkpoint can be.
        if crate::signal::requested() && st.iter % run.iters_per_ep == 0 {
            write_log(&run.log_path, &log_lines)?;
            save_checkpoint(&st, o, &run.ckpt_dir, &run.hash)?;
            interrupted = true;
            break;
        }
        let it = st.iter;
        if it % run.iters_per_ep == 0 {
            start_episode(&run, it, st.penalty_scale, &mut roll)?;
            ep_return = 0.0;
        }
        // ---- rollout ----
        let t_roll = Instant::now();
        let rsum = rollout_step(&mut st, &mut roll, o, &run.p)?;
        rollout_seconds += t_roll.elapsed().as_secs_f64();
        ep_return += rsum;
        let mut fields = rollout_fields(&run, &st, rsum);
        if let Some(scale) = st.penalty_scale {
            fields.push(("charts/penalty_scale", json!(scale)));
        }
        // ---- update ----
        let t_up = Instant::now();
        update_step(&mut st, &mut batch, o, &run.p, &mut fields)?;
        update_seconds += t_up.elapsed().as_secs_f64();
        // ---- evaluation ----
        let evaluated = (it + 1) % t.eval_interval() == 0;
        if evaluated {
            let m = evaluate_step(&mut st, o, &run.hash, &mut fields)?;
            // PPO's Lagrangian: the next training episode's penalty follows this evaluation's
            // failed episodes.
            if let (Some(scale), Some((target, step))) = (st.penalty_scale, t.ppo_lagrangian()) {
                st.penalty_scale = Some(algo::ppo::lagrangian_step(scale, m.failed, target, step));
            }
            last_eval = format!(
                " | eval ACS {:.3} fairness {:.3} return {:.1}",
                m.acs, m.fairness, m.ret
            );
        }
        // ---- log ----
        let el = run_start.elapsed().as_secs_f64().max(1e-9);
        let sps = (st.env_steps - steps_at_start) as f64 / el;
        fields.push(("time/env_steps_per_s", json!(sps)));
        fields.push(("time/elapsed_s", json!(t0.elapsed().as_secs_f64())));
        log_lines.push(line(&fields));
        st.iter += 1;
        if let Some(b) = &bar {
            b.set_position(st.iter as u64);
            b.set_message(format!(
                "{:.0} env-steps/s | mean return/UAV {:.3}{last_eval}",
                sps,
                ep_return / (o.envs * run.p.n) as f64
            ));
        }
        // ---- checkpoint (episode boundaries only) ----
        // The log also goes out after each evaluation, so that long rollouts (whole episodes:
        // a checkpoint every 4 iterations, minutes apart) show their curve as it comes; a resume
        // drops the lines after its checkpoint.
        let checkpoint = st.iter % run.ckpt_every == 0 || st.iter == o.iterations;
        if checkpoint || evaluated {
            write_log(&run.log_path, &log_lines)?;
        }
        if evaluated {
            crate::view::dashboard::write_run(&o.out, &[])?;
        }
        if checkpoint && st.iter % run.iters_per_ep == 0 {
            save_checkpoint(&st, o, &run.ckpt_dir, &run.hash)?;
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let clock = Clock {
        t0,
        loop_seconds: run_start.elapsed().as_secs_f64(),
        steps_at_start,
        updates_at_start,
        rollout_seconds,
        update_seconds,
    };
    write_log(&run.log_path, &log_lines)?;
    finish(&run, &st, &clock, interrupted)
}

/// The wall clocks and counters of the loop, for the summary.
struct Clock {
    t0: Instant,
    /// The loop's wall time.
    loop_seconds: f64,
    steps_at_start: u64,
    updates_at_start: u64,
    rollout_seconds: f64,
    update_seconds: f64,
}

/// After the loop: the log, `best.safetensors` if no evaluation wrote one, then (unless
/// interrupted) the closing table and the summary.
fn finish(run: &Run, st: &State, c: &Clock, interrupted: bool) -> Result<TrainSummary, TrainError> {
    let o = &run.o;
    let loop_updates = st.l.updates - c.updates_at_start;
    if !o.out.join("best.safetensors").exists() {
        save_actor(
            &st.l,
            &o.out.join("best.safetensors"),
            &run.hash,
            st.l.updates,
            o.cfg.train.safety_margin(),
        )?;
    }
    if interrupted {
        return Err(TrainError::Interrupted {
            out: o.out.display().to_string(),
            iteration: st.iter,
        });
    }
    let (trained, baselines) = closing_table(run)?;
    crate::view::dashboard::write_run(&o.out, &baselines)?;
    Ok(TrainSummary {
        trained,
        baselines,
        best_score: st.best.score,
        seconds: c.t0.elapsed().as_secs_f64(),
        loop_seconds: c.loop_seconds,
        loop_env_steps: st.env_steps - c.steps_at_start,
        loop_updates,
        rollout_seconds: c.rollout_seconds,
        update_seconds: c.update_seconds,
        update_device: st.l.update_device(),
        update_transfers: st.l.transfers(),
        env_steps: st.env_steps,
    })
}

/// Checks the options, builds the env batch (on the GPU its device buffers, checked against the
/// adapter's limits), locks OUT and decides between a fresh start and a resume. Every check that
/// can fail comes before OUT is created or changed.
fn setup(o: &TrainOptions) -> Result<(Run, Rollouts), TrainError> {
    let o = TrainOptions {
        cfg: resolve_defaults(&o.cfg),
        ..o.clone()
    };
    let cfg = &o.cfg;
    let t = &cfg.train;
    if o.envs == 0 {
        return Err(setup_err("--envs must be >= 1"));
    }
    // Checked before anything is created, so a mistyped --resume leaves no empty run behind.
    if o.resume && !o.out.join("checkpoints").is_dir() {
        return Err(TrainError::Resume {
            path: o.out.display().to_string(),
            reason: "not a training run (no checkpoints/ directory)".into(),
        });
    }
    if !cfg.env.slots.is_multiple_of(t.rollout_slots) {
        return Err(setup_err(format!(
            "config key `train.rollout_slots`: {} must divide env.slots = {} (checkpoints fall on episode boundaries)",
            t.rollout_slots, cfg.env.slots
        )));
    }
    let learn = learner_config(cfg, o.algo, Stage::Pretrain);
    let p = Params::new(&learn);
    let (n, k) = (p.n, p.k);
    let iters_per_ep = cfg.env.slots / t.rollout_slots;
    // Saturated: `train.checkpoint_every` near u32::MAX overflowed to 0 (a division by zero).
    let ckpt_every = t
        .checkpoint_interval()
        .div_ceil(iters_per_ep)
        .checked_mul(iters_per_ep)
        .unwrap_or(u32::MAX / iters_per_ep * iters_per_ep);
    // A replay buffer too small for one slot of every env fails before OUT is created.
    if !o.algo.on_policy() {
        Replay::check_bytes(n, k, t.replay_bytes, o.envs)?;
    }
    // The env batch needs only the actor's shape, not its parameters.
    let roll = {
        let mut probe = Learner::new(o.algo, o.arch, n, k, t, &mut SplitMix64::new(0))?;
        // A checkpoint that cannot start this run fails here, before OUT is created.
        if let Some(path) = o.init.as_ref().filter(|_| !o.resume) {
            init_from(&mut probe, path, false)?;
        }
        Rollouts::new(
            &o.backend,
            &learner_config(cfg, o.algo, Stage::Rl),
            o.envs,
            &probe,
        )?
    };
    // From here on the backend is the one that runs (`auto` resolved).
    let o = TrainOptions {
        backend: roll.backend().clone(),
        ..o
    };
    // One writer per run directory; what a killed writer left half-written goes.
    let lock = report::rundir::lock(&o.out)?;
    let ckpt_dir = o.out.join("checkpoints");
    report::rundir::remove_temporaries(&o.out);
    report::rundir::remove_temporaries(&ckpt_dir);
    let cfg_text = run_config_text(&o);
    // The hash ignores --iterations, so a run can be resumed to go further.
    let hash = nn::config_hash(&run_config_text(&TrainOptions {
        iterations: 0,
        ..o.clone()
    }));
    let newest = newest_checkpoint(&ckpt_dir);
    // A run stopped before its first checkpoint holds nothing to continue: `--resume` starts it
    // again from the beginning (the same arguments, checked against its config.toml).
    let resume = o.resume && (newest.is_some() || !started_here(&o.out, &hash, &cfg_text)?);
    if !o.resume && (newest.is_some() || o.out.join("best.safetensors").exists()) {
        return Err(setup_err(format!(
            "`{}` already holds a training run; continue it with --resume {} or choose another --out",
            o.out.display(),
            o.out.display()
        )));
    }
    if o.resume && !resume {
        crate::note!(
            "note: {} was stopped before its first checkpoint: starting it from the beginning",
            o.out.display()
        );
    }
    report::ensure_dir(&ckpt_dir)?;
    let log_path = o.out.join("log.jsonl");
    let run = Run {
        o,
        learn,
        p,
        iters_per_ep,
        ckpt_every,
        cfg_text,
        hash,
        ckpt_dir,
        log_path,
        resume,
        newest,
        _lock: lock,
    };
    Ok((run, roll))
}

/// The trainer's state at the loop's first iteration and the log lines before it: resumed from
/// the newest checkpoint, or fresh ([`fresh_start`]).
fn start(run: &Run) -> Result<(State, Vec<String>), TrainError> {
    let o = &run.o;
    let (n, k) = (run.p.n, run.p.k);
    let (st, log_lines) = if run.resume {
        resume_run(o, run.newest.clone(), &run.log_path, &run.hash, n, k)?
    } else {
        fresh_start(run)?
    };
    if !o.pretrain && o.init.is_none() && o.cfg.train.anchor() > 0.0 && st.iter == 0 {
        crate::note!("note: train.anchor_weight needs a pre-trained actor to anchor to; with --pretrain off it is not used");
    }
    if st.replay.len == 0 && !o.algo.on_policy() {
        crate::note!(
            "replay buffer: {} slots, {:.1} MiB ({} B per slot of {} UAVs x {} PoIs)",
            st.replay.cap,
            st.replay.bytes() as f64 / (1 << 20) as f64,
            Replay::bytes_per_slot(n, k),
            n,
            k
        );
    }
    Ok((st, log_lines))
}

/// A fresh run: OUT/config.toml, the learner and its replay, the start ([`start_actor`]) and its
/// evaluation as the first `best.safetensors`, then the log and checkpoint 0.
fn fresh_start(run: &Run) -> Result<(State, Vec<String>), TrainError> {
    let o = &run.o;
    let t = &o.cfg.train;
    let (n, k) = (run.p.n, run.p.k);
    // The backend is recorded but not hashed: a run may be resumed on another machine (it then
    // continues with that backend's float rounding; docs/TRAINING.md).
    let text = format!(
        "{}# backend = {:?}\n{CONFIG_HASH_LINE}{}\n",
        run.cfg_text, o.backend, run.hash
    );
    report::write_atomic(&o.out.join("config.toml"), text.as_bytes())?;
    let mut rng = SplitMix64::new(o.seed);
    let mut l = Learner::new(o.algo, o.arch, n, k, t, &mut rng)?;
    let (replay_envs, replay_bytes) = o.algo.replay_layout(o.envs, t, n, k);
    let replay = Replay::with_bytes(n, k, replay_bytes, replay_envs)?;
    let (start_score, log_lines) = start_actor(run, &mut l, &mut rng)?;
    let st = State {
        l,
        rng,
        replay,
        iter: 0,
        best: start_score,
        env_steps: 0,
        penalty_scale: initial_penalty_scale(o),
        nan_streak: 0,
    };
    // The log first: the checkpoint is the commit point, and the log is never behind it.
    write_log(&run.log_path, &log_lines)?;
    if st.best.is_some() {
        // Before the checkpoint that records its score.
        let safety = o.cfg.train.safety_margin();
        save_actor(&st.l, &o.out.join("best.safetensors"), &run.hash, 0, safety)?;
    }
    save_checkpoint(&st, o, &run.ckpt_dir, &run.hash)?;
    Ok((st, log_lines))
}

/// The fresh run's start: the actor (and critics) of `--init`, or baseline-assisted
/// pre-training, or nothing (`--pretrain off`). Returns the start's evaluation as the first
/// candidate for `best.safetensors`, which RL must beat to replace ([`Pick::NONE`] without a
/// start), and its log lines; sets the anchor when
/// `train.anchor_weight > 0`.
fn start_actor(
    run: &Run,
    l: &mut Learner,
    rng: &mut SplitMix64,
) -> Result<(Pick, Vec<String>), TrainError> {
    let o = &run.o;
    let cfg = &o.cfg;
    let mut log_lines = Vec::new();
    let phase = if let Some(path) = &o.init {
        init_from(l, path, true)?;
        "init"
    } else if o.pretrain {
        let plog = std::cell::RefCell::new(Vec::new());
        // The pick's episodes: `train.bc_select_seed`'s (resolved: `eval_seed` + 2 000 000
        // when unset).
        let mut pick_cfg = cfg.clone();
        if let Some(s) = cfg.train.bc_select_seed {
            pick_cfg.train.eval_seed = s;
        }
        let judge = |l: &Learner, round: u32| {
            let ev = evaluate(l, &pick_cfg).map_err(|e| UpdateError::Other(e.to_string()))?;
            let m = mean_metrics(&ev);
            let at = plog.borrow().len();
            plog.borrow_mut().push(line(&[
                ("iteration", json!(at)),
                ("phase", json!("pretrain")),
                ("charts/clone_round", json!(round)),
                ("charts/clone_acs", json!(m.acs)),
                ("charts/clone_fairness", json!(m.fairness)),
                ("charts/clone_return", json!(m.ret)),
            ]));
            Ok(m.acs * m.fairness)
        };
        pretrain::pretrain(
            l,
            &run.learn,
            rng,
            |e| {
                let mut f = vec![
                    ("iteration", json!(e.epoch)),
                    ("phase", json!("pretrain")),
                    ("losses/bc_val", json!(e.bc_val)),
                    ("losses/td1_val", json!(e.td1_val)),
                ];
                if let Some(v) = e.bc {
                    f.push(("losses/bc", json!(v)));
                }
                if let Some(v) = e.td1 {
                    f.push(("losses/td1", json!(v)));
                }
                plog.borrow_mut().push(line(&f))
            },
            judge,
        )?;
        log_lines = plog.into_inner();
        "pretrain"
    } else {
        return Ok((Pick::NONE, log_lines));
    };
    if cfg.train.anchor() > 0.0 {
        l.anchor = Some(l.actor.p.clone());
    }
    let m = mean_metrics(&evaluate(l, cfg)?);
    // `--init`'s line is iteration 0; pre-training's follows its own lines.
    let at = if phase == "init" { 0 } else { log_lines.len() };
    let mut f = vec![("iteration", json!(at)), ("phase", json!(phase))];
    f.extend(eval_fields(&m));
    log_lines.push(line(&f));
    Ok((pick_of(&cfg.train, &m), log_lines))
}

/// Resets the env batch to iteration `it`'s training episode (seeded per env), played with the
/// Lagrangian penalty scale when there is one.
fn start_episode(
    run: &Run,
    it: u32,
    penalty_scale: Option<f32>,
    roll: &mut Rollouts,
) -> Result<(), TrainError> {
    let o = &run.o;
    if let Some(scale) = penalty_scale {
        roll.set_penalty(o.cfg.env.penalty * scale);
    }
    let ep = (it / run.iters_per_ep) as u64;
    let seeds: Vec<u64> = (0..o.envs)
        .map(|e| train_seed(o.seed, ep, o.envs, e))
        .collect();
    roll.reset(&seeds)?;
    Ok(())
}

/// The log fields of a rollout: the mean reward per env, UAV and slot, and the env-steps so far.
fn rollout_fields(run: &Run, st: &State, rsum: f64) -> Vec<(&'static str, Value)> {
    let per = run.o.envs * run.p.n * run.o.cfg.train.rollout_slots as usize;
    vec![
        ("iteration", json!(st.iter)),
        ("phase", json!("rl")),
        ("charts/rollout_reward", json!((rsum / per as f64) as f32)),
        ("charts/env_steps", json!(st.env_steps)),
    ]
}

/// Episodes of the closing table: the trained policy's, and each baseline's by name.
type ClosingTable = (Vec<EpisodeMetrics>, Vec<(String, Vec<EpisodeMetrics>)>);

/// The closing comparison on the evaluation seeds: `best.safetensors` and the baselines.
fn closing_table(run: &Run) -> Result<ClosingTable, TrainError> {
    let (o, cfg) = (&run.o, &run.o.cfg);
    let best = o.out.join("best.safetensors");
    let trained = {
        let (ne, seed) = (cfg.train.eval_episodes as usize, cfg.train.eval_seed);
        let mut pol = shielded(
            load_best(&best, run.p.n, run.p.k)?,
            cfg.train.safety_margin(),
        );
        run_episodes(cfg, pol.as_mut(), ne, seed, None)
    };
    Ok((trained, closing_baselines(cfg, &best)?))
}

fn load_best(path: &Path, n: usize, k: usize) -> Result<Box<dyn policy::Policy>, TrainError> {
    let mut best = ActorPolicy::load(path).map_err(setup_err)?;
    best.bind(n, k).map_err(setup_err)?;
    Ok(Box::new(best))
}

/// The rows of the closing table after the trained actor, on `cfg`'s evaluation episodes: the
/// heuristics, and with the safety layer (`train.safety`) the actor at `best` without it and
/// each heuristic with and without it. `view --dashboard` draws the same rows.
pub fn closing_baselines(
    cfg: &Config,
    best: &Path,
) -> Result<Vec<(String, Vec<EpisodeMetrics>)>, TrainError> {
    let (ne, seed, safety) = (
        cfg.train.eval_episodes as usize,
        cfg.train.eval_seed,
        cfg.train.safety_margin(),
    );
    let (n, k) = (cfg.env.num_uavs as usize, cfg.env.num_pois as usize);
    let mut baselines = Vec::new();
    // With the safety layer, every policy is shown with and without it (the trained one first).
    if safety.is_some() {
        baselines.push((
            "trained-no-safety".to_string(),
            run_episodes(cfg, load_best(best, n, k)?.as_mut(), ne, seed, None),
        ));
    }
    for name in ["acs-first", "f-first", "random"] {
        if safety.is_some() {
            let mut sb = shielded(policy::baseline(name).map_err(setup_err)?, safety);
            let eps = run_episodes(cfg, sb.as_mut(), ne, seed, None);
            baselines.push((format!("{name}+safety"), eps));
        }
        let mut b = policy::baseline(name).map_err(setup_err)?;
        baselines.push((
            name.to_string(),
            run_episodes(cfg, b.as_mut(), ne, seed, None),
        ));
    }
    Ok(baselines)
}

/// `--init`: the actor's tensors (required) and those of the critics / value function the file
/// has (optional, e.g. an `iter-*.safetensors` of the same algorithm), each checked for shape;
/// targets start equal to the loaded parameters. A log-std the file lacks (an actor trained by
/// DDPG / TD3) keeps `train.init_log_std`.
fn init_from(l: &mut Learner, path: &Path, say: bool) -> Result<(), TrainError> {
    let ierr = |reason: String| TrainError::Setup(format!("--init `{}`: {reason}", path.display()));
    let (tensors, _) = nn::checkpoint::read_tensors(path).map_err(|e| ierr(e.to_string()))?;
    let mut loaded = Vec::new();
    for (si, s) in l.slots_mut().into_iter().enumerate() {
        let log_std = s.net.log_std_range();
        let mut found = 0usize;
        let mut missing = Vec::new();
        for e in &s.net.table.entries {
            match tensors.get(&e.name) {
                Some((shape, vals)) if *shape == e.shape => {
                    s.p[e.range()].copy_from_slice(vals);
                    found += 1;
                }
                Some((shape, _)) => {
                    return Err(ierr(format!(
                        "`{}` has shape {shape:?}, this run needs {:?} ({})",
                        e.name,
                        e.shape,
                        if s.net.kind == nn::NetKind::Critic {
                            "another --arch or network size, or train.critic_nbr_actions set otherwise"
                        } else {
                            "another --arch or network size"
                        }
                    )))
                }
                None if log_std.as_ref() == Some(&e.range()) => {}
                None => missing.push(e.name.clone()),
            }
        }
        if si == 0 && !missing.is_empty() {
            return Err(ierr(format!(
                "no actor of this --arch in the file (lacks `{}`)",
                missing[0]
            )));
        }
        if found > 0 && !missing.is_empty() {
            return Err(ierr(format!(
                "`{}` is incomplete (lacks `{}`)",
                s.net.prefix, missing[0]
            )));
        }
        if found > 0 {
            s.target.copy_from_slice(&s.p);
            loaded.push(s.net.prefix.clone());
        }
    }
    if say {
        crate::note!(
            "--init: loaded {} from {}",
            loaded.join(", "),
            path.display()
        );
    }
    Ok(())
}

/// Envs of each rollout whose observations feed the observation statistics (`train.obs_norm`).
const OBS_NORM_ENVS: usize = 64;

/// Plays one rollout into the replay (an on-policy replay is emptied first); returns the reward
/// summed over its slots, envs and UAVs.
fn rollout_step(
    st: &mut State,
    roll: &mut Rollouts,
    o: &TrainOptions,
    p: &Params,
) -> Result<f64, TrainError> {
    let t = &o.cfg.train;
    if o.algo.on_policy() {
        st.replay.len = 0;
        st.replay.head = 0;
    }
    // Uniform random actions until `warmup_slots` (off-policy runs without pre-training).
    let warm = !o.pretrain
        && o.init.is_none()
        && (st.env_steps as usize) < t.warmup_slots as usize
        && !o.algo.on_policy();
    let sums = roll.play(&mut st.l, &mut st.rng, &mut st.replay, warm, t.noise_std)?;
    st.env_steps += (o.envs * sums.len()) as u64;
    if let Some(rs) = st.l.reward_scale.as_mut() {
        // The records this rollout wrote, slot by slot (each slot is `envs` records).
        let idx = st.replay.newest(o.envs * sums.len());
        let (mut a, mut rew, mut done) = (Vec::new(), Vec::new(), Vec::new());
        st.replay.gather(&idx, &mut a, &mut rew, &mut done);
        let per = o.envs * st.replay.n;
        for (s, r) in rew.chunks(per).enumerate() {
            rs.observe(r, done[s * o.envs] > 0.5);
        }
    }
    if let Some(mut norm) = st.l.obs_norm.clone() {
        // Every slot of the rollout, for the first OBS_NORM_ENVS envs.
        let idx: Vec<usize> = st
            .replay
            .newest(o.envs * sums.len())
            .into_iter()
            .enumerate()
            .filter(|(i, _)| i % o.envs < OBS_NORM_ENVS)
            .map(|(_, r)| r)
            .collect();
        let mut obs = crate::env::ObsBatch::new(idx.len(), st.replay.n, st.replay.k);
        let mut scratch = Default::default();
        st.replay.build_obs(p, &idx, false, &mut obs, &mut scratch);
        norm.observe(&obs);
        st.l.set_obs_norm(norm)?;
    }
    Ok(sums.iter().sum())
}

/// The iteration's update with the NaN guard: a non-finite loss, gradient or parameter rolls the
/// learner back to its state before the update (logged as `charts/nan_tensor`). Pushes the mean
/// of every loss, the rollback count and the policy's log-std to `fields`.
fn update_step(
    st: &mut State,
    batch: &mut Batch,
    o: &TrainOptions,
    p: &Params,
    fields: &mut Vec<(&str, Value)>,
) -> Result<(), TrainError> {
    let it = st.iter;
    let good = st.l.clone();
    let ctx = algo::UpdateCtx {
        p,
        t: &o.cfg.train,
        envs: o.envs,
        iter: it,
        iterations: o.iterations,
        env_steps: st.env_steps,
    };
    let mut acc: HashMap<&'static str, (f32, u32)> = HashMap::new();
    let bad = match algo::update(o.algo, &mut st.l, &st.replay, batch, &mut st.rng, &ctx) {
        Ok(all) => {
            for (key, v) in all.into_iter().flatten() {
                let e = acc.entry(key).or_insert((0.0, 0));
                e.0 += v;
                e.1 += 1;
            }
            st.l.first_non_finite()
        }
        Err(UpdateError::NonFinite(name)) => Some(name),
        Err(e) => return Err(e.into()),
    };
    let bad = match bad {
        None if fault_nonfinite(it) => {
            // The injected fault goes through the real check: a NaN in the updated actor.
            if let Some(x) = st.l.actor.p.first_mut() {
                *x = f32::NAN;
            }
            st.l.first_non_finite()
        }
        b => b,
    };
    let mut rollbacks = 0u32;
    if bad.is_some() || acc.values().any(|(v, _)| !v.is_finite()) {
        let what = bad.unwrap_or_else(|| "a loss".to_string());
        crate::note!("iteration {it}: non-finite value in `{what}`: update rolled back to the last good parameters");
        st.l = good;
        acc.clear();
        rollbacks += 1;
        st.nan_streak += 1;
        if st.nan_streak >= o.cfg.train.max_nan_rollbacks() {
            return Err(TrainError::CannotLearn {
                iteration: it,
                updates: st.nan_streak,
                what,
            });
        }
        fields.push(("charts/nan_tensor", json!(what)));
    } else {
        st.nan_streak = 0;
    }
    let mut keys: Vec<_> = acc.into_iter().collect();
    keys.sort_by_key(|(k, _)| *k);
    for (key, (s, c)) in keys {
        fields.push((key, json!(s / c as f32)));
    }
    fields.push(("charts/nan_rollbacks", json!(rollbacks)));
    if let Some(rs) = &st.l.reward_scale {
        fields.push(("charts/reward_scale", json!(rs.factor())));
    }
    if let Some(n) = &st.l.obs_norm {
        fields.push(("charts/obs_norm_mean_std", json!(n.mean_std_all())));
    }
    if let Some(ls) = st.l.log_std() {
        fields.push(("charts/log_std", json!(0.5 * (ls[0] + ls[1]))));
    }
    Ok(())
}

/// Fault injection for the tests of the NaN guard and `train.max_nan_rollbacks`
/// (docs/RELIABILITY.md): `ACP_FAULT_NONFINITE=A-B` makes the updates of iterations `A..=B`
/// non-finite (a NaN written into the updated actor); `A-` means from `A` on. A config in range
/// cannot reliably diverge in a test's few iterations, and the guard must still be exercised.
fn fault_nonfinite(it: u32) -> bool {
    static RANGE: std::sync::OnceLock<Option<(u32, u32)>> = std::sync::OnceLock::new();
    let r = RANGE.get_or_init(|| {
        let v = std::env::var("ACP_FAULT_NONFINITE").ok()?;
        let (a, b) = v.split_once('-')?;
        let a = a.trim().parse().ok()?;
        let b = match b.trim() {
            "" => u32::MAX,
            b => b.parse().ok()?,
        };
        Some((a, b))
    });
    r.is_some_and(|(a, b)| (a..=b).contains(&it))
}

/// Evaluates the deterministic actor, logs it, and keeps it as `best.safetensors` when it
/// beats the best so far (`train.best_by`'s score, `train.best_max_failed`'s limit first).
fn evaluate_step(
    st: &mut State,
    o: &TrainOptions,
    hash: &str,
    fields: &mut Vec<(&str, Value)>,
) -> Result<report::MeanMetrics, TrainError> {
    let _p = profile::span(profile::Phase::Evaluation);
    let ev = evaluate(&st.l, &o.cfg)?;
    let m = mean_metrics(&ev);
    let pick = pick_of(&o.cfg.train, &m);
    fields.extend(eval_fields(&m));
    if pick.beats(st.best) {
        st.best = pick;
        let (path, safety) = (o.out.join("best.safetensors"), o.cfg.train.safety_margin());
        save_actor(&st.l, &path, hash, st.l.updates, safety)?;
    }
    Ok(m)
}

/// An evaluation as a candidate for `best.safetensors`.
fn pick_of(t: &crate::config::TrainConfig, m: &report::MeanMetrics) -> Pick {
    Pick::of(t, m.acs, m.fairness, m.ret, m.failed)
}

/// The log fields of one evaluation: ACS, fairness and return (means over the episodes), the
/// failed fraction of the episodes and the mean lost-link UAV-slots per episode.
fn eval_fields(m: &report::MeanMetrics) -> [(&'static str, Value); 5] {
    [
        ("charts/eval_acs", json!(m.acs)),
        ("charts/eval_fairness", json!(m.fairness)),
        ("charts/eval_return", json!(m.ret)),
        ("charts/eval_failed", json!(m.failed)),
        ("charts/eval_lost", json!(m.lost)),
    ]
}

/// The deterministic actor on the fixed evaluation seeds (behind the safety layer when
/// `train.safety` is on).
fn evaluate(l: &Learner, cfg: &Config) -> Result<Vec<EpisodeMetrics>, TrainError> {
    let mut pol = ActorPolicy::from_params("actor".into(), l.actor.net.clone(), l.actor.p.clone());
    pol.bind(cfg.env.num_uavs as usize, cfg.env.num_pois as usize)
        .map_err(setup_err)?;
    let mut pol = shielded(Box::new(pol), cfg.train.safety_margin());
    Ok(run_episodes(
        cfg,
        pol.as_mut(),
        cfg.train.eval_episodes as usize,
        cfg.train.eval_seed,
        None,
    ))
}

/// `pol` behind the safety layer of margin `margin_slots`, or as it is without one.
fn shielded(pol: Box<dyn policy::Policy>, margin_slots: Option<f32>) -> Box<dyn policy::Policy> {
    match margin_slots {
        Some(m) => Box::new(Shielded::new(pol, SafetyLayer { margin_slots: m })),
        None => pol,
    }
}

fn line(fields: &[(&str, Value)]) -> String {
    let mut m = Map::new();
    for (k, v) in fields {
        m.insert(k.to_string(), v.clone());
    }
    Value::Object(m).to_string()
}

fn write_log(path: &Path, lines: &[String]) -> Result<(), TrainError> {
    let _p = profile::span(profile::Phase::Io);
    let mut s = lines.join("\n");
    if !s.is_empty() {
        s.push('\n');
    }
    Ok(report::write_atomic(path, s.as_bytes())?)
}

fn progress_bar(o: &TrainOptions, at: u32) -> Option<indicatif::ProgressBar> {
    if !o.progress {
        return None;
    }
    let b = indicatif::ProgressBar::new(o.iterations as u64);
    if let Ok(s) =
        indicatif::ProgressStyle::with_template("{bar:30} iter {pos}/{len} {elapsed_precise} {msg}")
    {
        b.set_style(s);
    }
    b.set_position(at as u64);
    Some(b)
}

/// The resolved config plus the run's own choices, as written to OUT/config.toml.
fn run_config_text(o: &TrainOptions) -> String {
    format!(
        "# acp-gpu train: resolved configuration of this run\n# algo = {}, arch = {}, pretrain = {}, envs = {}, seed = {}, iterations = {}\n{}",
        o.algo.name(),
        o.arch.name(),
        match &o.init {
            Some(p) => format!("init from {}", p.display()),
            None if o.pretrain => "on".into(),
            None => "off".into(),
        },
        o.envs,
        o.seed,
        o.iterations,
        o.cfg.to_toml()
    )
}

/// The actor as a policy file; `safety` is `train.safety`'s margin (recorded in the metadata, so
/// `eval` flies the actor with the layer it was trained with).
fn save_actor(
    l: &Learner,
    path: &Path,
    hash: &str,
    step: u64,
    safety: Option<f32>,
) -> Result<(), TrainError> {
    let meta = CheckpointMeta {
        net: l.actor.net.cfg.clone(),
        config_hash: hash.to_string(),
        step,
        safety_margin_slots: safety,
    };
    Ok(nn::save_checkpoint(
        path,
        &[(&l.actor.net, &l.actor.p)],
        &meta,
    )?)
}

/// Writes `checkpoints/iter-NNNNNN.safetensors` (every network, target and Adam moment, plus the
/// trainer state in the header) and `checkpoints/replay-NNNNNN.bin`; older ones are removed.
fn save_checkpoint(st: &State, o: &TrainOptions, dir: &Path, hash: &str) -> Result<(), TrainError> {
    let _p = profile::span(profile::Phase::Io);
    let name = format!("iter-{:06}", st.iter);
    st.replay
        .save(&dir.join(format!("replay-{:06}.bin", st.iter)))?;
    let mut tensors: Vec<(String, Vec<usize>, &[f32])> = Vec::new();
    for s in st.l.slots() {
        for (net, v) in [(&s.net, &s.p), (&s.target_net, &s.target)] {
            for e in &net.table.entries {
                tensors.push((e.name.clone(), e.shape.clone(), &v[e.range()]));
            }
        }
        tensors.push((
            format!("adam.{}.m", s.net.prefix),
            vec![s.adam.m.len()],
            &s.adam.m,
        ));
        tensors.push((
            format!("adam.{}.v", s.net.prefix),
            vec![s.adam.v.len()],
            &s.adam.v,
        ));
    }
    if let Some(a) = &st.l.anchor {
        tensors.push((ANCHOR_TENSOR.into(), vec![a.len()], a));
    }

    let meta = CheckpointMeta {
        net: st.l.actor.net.cfg.clone(),
        config_hash: hash.to_string(),
        step: st.l.updates,
        safety_margin_slots: o.cfg.train.safety_margin(),
    };
    let mut m = meta.to_map();
    let trainer = TrainerState {
        iteration: st.iter,
        rng: st.rng.state.to_string(),
        best_score: Some(st.best.score).filter(|v| v.is_finite()),
        best_within: o.cfg.train.best_max_failed.map(|_| st.best.within),
        env_steps: st.env_steps,
        updates: st.l.updates,
        adam_t: st.l.slots().iter().map(|s| s.adam.t).collect(),
        algo: o.algo.name().into(),
        arch: o.arch.name().into(),
        envs: o.envs,
        seed: o.seed,
        replay: format!("replay-{:06}.bin", st.iter),
        backend: o.backend.name().into(),
        value_norm: Some(st.l.value_norm.to_f64s()),
        reward_scale: st.l.reward_scale.as_ref().map(|r| r.stat.to_f64s()),
        obs_norm: st.l.obs_norm.as_ref().map(|n| n.to_f64s()),
        penalty_scale: st.penalty_scale,
    };
    // Serialising plain fields cannot fail.
    let trainer = serde_json::to_string(&trainer).unwrap_or_default();
    let mut sorted: Vec<(&str, &[f32])> =
        tensors.iter().map(|(n, _, v)| (n.as_str(), *v)).collect();
    sorted.sort_by_key(|(n, _)| *n);
    m.insert(
        STATE_CRC_KEY.into(),
        state_crc(&trainer, sorted).to_string(),
    );
    m.insert("trainer".into(), trainer);
    nn::checkpoint::write_tensors(&dir.join(format!("{name}.safetensors")), &tensors, Some(m))?;
    // Keep only the newest checkpoint and its replay file.
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            let f = e.file_name().to_string_lossy().to_string();
            let keep =
                f == format!("{name}.safetensors") || f == format!("replay-{:06}.bin", st.iter);
            if !keep && (f.starts_with("iter-") || f.starts_with("replay-")) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
    Ok(())
}

/// The checkpoint tensor holding [`Learner::anchor`] (the flat pre-trained actor parameters).
const ANCHOR_TENSOR: &str = "anchor.actor";

/// A [`TrainError::Resume`] about the run directory `o.out`.
fn resume_err(o: &TrainOptions, reason: String) -> TrainError {
    TrainError::Resume {
        path: o.out.display().to_string(),
        reason,
    }
}

/// Loads the newest checkpoint of `o.out` and the log lines before its iteration.
fn resume_run(
    o: &TrainOptions,
    newest: Option<(u32, PathBuf)>,
    log_path: &Path,
    hash: &str,
    n: usize,
    k: usize,
) -> Result<(State, Vec<String>), TrainError> {
    let rerr = |reason: String| resume_err(o, reason);
    let dir = o.out.join("checkpoints");
    let dir = dir.as_path();
    let (tensors, tr) = read_resume_checkpoint(o, newest, hash)?;
    let iter = tr.iteration;
    let t = &o.cfg.train;
    let mut rng = SplitMix64::new(0);
    rng.state = tr
        .rng
        .parse()
        .map_err(|_| rerr("trainer state: bad rng state".into()))?;
    let l = resume_learner(o, &tr, &tensors, n, k)?;
    let (replay_envs, replay_bytes) = o.algo.replay_layout(o.envs, t, n, k);
    let replay = Replay::load(&dir.join(&tr.replay), n, k, replay_bytes, replay_envs)?;
    let best = resume_best(o, &tr)?;
    let env_steps = tr.env_steps;
    let penalty_scale = resume_penalty_scale(o, &tr)?;
    let lines = resume_log_lines(o, log_path, iter)?;
    crate::note!("resuming {} at iteration {iter}", o.out.display());
    Ok((
        State {
            l,
            rng,
            replay,
            iter,
            best,
            env_steps,
            penalty_scale,
            nan_streak: 0,
        },
        lines,
    ))
}

/// Reads the newest checkpoint's tensors and trainer state, and checks that they belong to this
/// run: the config hash, the state checksum, the trainer fields against `o`, an episode boundary
/// and the file name.
fn read_resume_checkpoint(
    o: &TrainOptions,
    newest: Option<(u32, PathBuf)>,
    hash: &str,
) -> Result<(nn::checkpoint::TensorMap, TrainerState), TrainError> {
    let rerr = |reason: String| resume_err(o, reason);
    let (_, path) = newest.ok_or_else(|| rerr("no checkpoint in checkpoints/".into()))?;
    let (tensors, meta) = nn::checkpoint::read_tensors(&path)?;
    let cm = CheckpointMeta::from_map(&path.display().to_string(), &meta)?;
    if cm.config_hash != hash {
        let diffs = runstate::config_differences(&o.out, &run_config_text(o));
        let at = if diffs.is_empty() {
            String::new()
        } else {
            format!(" in {}", diffs.join(", "))
        };
        return Err(rerr(format!("the run's config (file, --set, --algo, --arch, --pretrain, --envs, --seed; --iterations may differ) differs from the checkpoint's{at}; resume with the same arguments (a default that changed since the run started: --set it to the run's value, as in its config.toml)")));
    }
    let tr_text = meta
        .get("trainer")
        .ok_or_else(|| rerr("checkpoint has no trainer state".into()))?;
    let crc = state_crc(
        tr_text,
        tensors.iter().map(|(n, (_, v))| (n.as_str(), v.as_slice())),
    );
    if meta.get(STATE_CRC_KEY).map(String::as_str) != Some(crc.to_string().as_str()) {
        return Err(rerr(format!(
            "checkpoint `{}`: its trainer state or tensors do not match their checksum (corrupt, edited, or written by an older acp-gpu)",
            path.display()
        )));
    }
    let tr: TrainerState =
        serde_json::from_str(tr_text).map_err(|e| rerr(format!("trainer state: {e}")))?;
    let iter = tr.iteration;
    let t = &o.cfg.train;
    let steps_per_iter = o.envs as u64 * t.rollout_slots as u64;
    let fields = [
        (tr.algo == o.algo.name(), "algo"),
        (tr.arch == o.arch.name(), "arch"),
        ((tr.envs, tr.seed) == (o.envs, o.seed), "envs and seed"),
        (tr.replay == format!("replay-{iter:06}.bin"), "replay"),
        (
            tr.env_steps == iter as u64 * steps_per_iter,
            "env_steps (iteration x envs x rollout_slots)",
        ),
        (tr.best_score.is_none_or(f32::is_finite), "best_score"),
    ];
    if let Some((_, what)) = fields.iter().find(|(ok, _)| !ok) {
        return Err(rerr(format!(
            "trainer state: `{what}` does not fit this run"
        )));
    }
    let iters_per_ep = (o.cfg.env.slots / o.cfg.train.rollout_slots).max(1);
    if !iter.is_multiple_of(iters_per_ep) {
        return Err(rerr(format!(
            "trainer state: iteration {iter} is not an episode boundary (a multiple of {iters_per_ep})"
        )));
    }
    if path.file_name() != Some(std::ffi::OsStr::new(&format!("iter-{iter:06}.safetensors"))) {
        return Err(rerr(format!(
            "trainer state: iteration {iter} does not match the file name `{}`",
            path.display()
        )));
    }
    Ok((tensors, tr))
}

/// A fresh learner given the checkpoint's update count, networks, Adam moments, anchor and
/// normalisation statistics.
fn resume_learner(
    o: &TrainOptions,
    tr: &TrainerState,
    tensors: &nn::checkpoint::TensorMap,
    n: usize,
    k: usize,
) -> Result<Learner, TrainError> {
    let rerr = |reason: String| resume_err(o, reason);
    let t = &o.cfg.train;
    let mut dummy = SplitMix64::new(0);
    let mut l = Learner::new(o.algo, o.arch, n, k, t, &mut dummy)?;
    l.updates = tr.updates;
    resume_slots(o, &mut l, tensors, &tr.adam_t)?;
    if (o.pretrain || o.init.is_some()) && t.anchor() > 0.0 {
        let (_, vals) = tensors
            .get(ANCHOR_TENSOR)
            .ok_or_else(|| rerr(format!("checkpoint lacks `{ANCHOR_TENSOR}`")))?;
        if vals.len() != l.actor.p.len() {
            return Err(rerr(format!(
                "`{ANCHOR_TENSOR}` has {} values, expected {}",
                vals.len(),
                l.actor.p.len()
            )));
        }
        l.anchor = Some(vals.clone());
    }
    resume_norms(o, &mut l, tr)?;
    Ok(l)
}

/// Copies every learner slot's parameters, target, Adam moments and step count from the
/// checkpoint, checking names and shapes.
fn resume_slots(
    o: &TrainOptions,
    l: &mut Learner,
    tensors: &nn::checkpoint::TensorMap,
    adam_t: &[u64],
) -> Result<(), TrainError> {
    let rerr = |reason: String| resume_err(o, reason);
    if adam_t.len() != l.slots().len() {
        return Err(rerr(format!(
            "trainer state: {} Adam step counts for {} networks",
            adam_t.len(),
            l.slots().len()
        )));
    }
    for (si, s) in l.slots_mut().into_iter().enumerate() {
        for (net, v) in [
            (s.net.clone(), &mut s.p),
            (s.target_net.clone(), &mut s.target),
        ] {
            for e in &net.table.entries {
                let (shape, vals) = tensors
                    .get(&e.name)
                    .ok_or_else(|| rerr(format!("checkpoint lacks `{}`", e.name)))?;
                if *shape != e.shape {
                    return Err(rerr(format!(
                        "`{}` has shape {shape:?}, expected {:?}",
                        e.name, e.shape
                    )));
                }
                v[e.range()].copy_from_slice(vals);
            }
        }
        for (key, dst) in [("m", &mut s.adam.m), ("v", &mut s.adam.v)] {
            let name = format!("adam.{}.{key}", s.net.prefix);
            let (_, vals) = tensors
                .get(&name)
                .ok_or_else(|| rerr(format!("checkpoint lacks `{name}`")))?;
            if vals.len() != dst.len() {
                return Err(rerr(format!(
                    "`{name}` has {} values, expected {}",
                    vals.len(),
                    dst.len()
                )));
            }
            dst.copy_from_slice(vals);
        }
        s.adam.t = *adam_t
            .get(si)
            .ok_or_else(|| rerr("trainer state lacks adam_t".into()))?;
    }
    Ok(())
}

/// Restores the value normalisation, reward scaling and observation statistics, each checked
/// against whether this run's config turns it on.
fn resume_norms(o: &TrainOptions, l: &mut Learner, tr: &TrainerState) -> Result<(), TrainError> {
    let rerr = |reason: String| resume_err(o, reason);
    // `value_norm` (PPO's return statistics, exact f64): checkpoints older than it load with
    // the identity normalisation.
    if let Some(v) = tr.value_norm {
        l.value_norm = normalize::RunningStat::from_f64s(&v).ok_or_else(|| {
            rerr("trainer state `value_norm` is not [mean, var >= 0, count >= 0]".into())
        })?;
    }
    // Reward scaling resumes at an episode boundary, where every running return is 0.
    match (l.reward_scale.as_mut(), tr.reward_scale) {
        (Some(rs), Some(v)) => {
            rs.stat = normalize::RunningStat::from_f64s(&v).ok_or_else(|| {
                rerr("trainer state `reward_scale` is not [mean, var >= 0, count >= 0]".into())
            })?;
            rs.reset_returns();
        }
        (None, None) => {}
        (Some(_), None) => {
            return Err(rerr(
                "train.reward_scaling is on but the checkpoint has no reward statistics".into(),
            ))
        }
        (None, Some(_)) => {
            return Err(rerr(
                "the checkpoint has reward statistics but train.reward_scaling is off".into(),
            ))
        }
    }
    // Observation statistics: the saved parameters already read raw observations, so the
    // statistics are attached without touching them.
    match (l.obs_norm.is_some(), tr.obs_norm.as_deref()) {
        (true, Some(v)) => {
            let norm = normalize::ObsNorm::from_f64s(v).ok_or_else(|| {
                rerr(
                    "trainer state `obs_norm` is not a list of [mean, var >= 0, count >= 0]".into(),
                )
            })?;
            l.set_obs_norm(norm).map_err(|e| rerr(e.to_string()))?;
        }
        (false, None) => {}
        (true, None) => {
            return Err(rerr(
                "train.obs_norm is on but the checkpoint has no observation statistics".into(),
            ))
        }
        (false, Some(_)) => {
            return Err(rerr(
                "the checkpoint has observation statistics but train.obs_norm is off".into(),
            ))
        }
    }
    Ok(())
}

/// The best pick so far from the trainer state. Before any evaluation it removes a stand-in
/// `best.safetensors` (the continued run writes the real one).
fn resume_best(o: &TrainOptions, tr: &TrainerState) -> Result<Pick, TrainError> {
    let rerr = |reason: String| resume_err(o, reason);
    let t = &o.cfg.train;
    let best_score = tr.best_score.unwrap_or(f32::NEG_INFINITY);
    let within = match (t.best_max_failed, tr.best_within) {
        (Some(_), Some(w)) => w,
        (None, None) => true,
        (Some(_), None) => {
            return Err(rerr(
                "train.best_max_failed is set but the checkpoint has no best_within".into(),
            ))
        }
        (None, Some(_)) => {
            return Err(rerr(
                "the checkpoint has a best_within but train.best_max_failed is unset".into(),
            ))
        }
    };
    // Without a score there is no candidate, within or not.
    let best = if best_score.is_finite() {
        Pick {
            within,
            score: best_score,
        }
    } else {
        Pick::NONE
    };
    if best_score == f32::NEG_INFINITY {
        // No evaluation before the checkpoint: a best.safetensors is a stand-in written at a
        // stop (the actor of that moment); the continued run writes the real one, as an
        // uninterrupted run would.
        let _ = std::fs::remove_file(o.out.join("best.safetensors"));
    }
    Ok(best)
}

/// The penalty scale of `train.ppo_failed_target` from the trainer state.
fn resume_penalty_scale(o: &TrainOptions, tr: &TrainerState) -> Result<Option<f32>, TrainError> {
    let rerr = |reason: String| resume_err(o, reason);
    let penalty_scale = match (initial_penalty_scale(o), tr.penalty_scale) {
        (Some(_), Some(v)) if v.is_finite() && v > 0.0 => Some(v),
        (None, None) => None,
        (Some(_), _) => {
            return Err(rerr(
                "train.ppo_failed_target is set but the checkpoint has no valid penalty_scale"
                    .into(),
            ))
        }
        (None, Some(_)) => {
            return Err(rerr(
                "the checkpoint has a penalty_scale but train.ppo_failed_target is unset".into(),
            ))
        }
    };
    Ok(penalty_scale)
}

/// The lines of `log_path` kept on resuming at `iter` (a warning is noted when a damaged tail
/// is cut).
fn resume_log_lines(
    o: &TrainOptions,
    log_path: &Path,
    iter: u32,
) -> Result<Vec<String>, TrainError> {
    let rerr = |reason: String| resume_err(o, reason);
    // Log lines of the RL iterations after the checkpoint are dropped (they are replayed);
    // pre-training lines stay. Every line kept is verified; a damaged tail is cut.
    let text = match crate::bounded::read_to_string(log_path, crate::bounded::RESULT_BYTES) {
        Ok(t) => t,
        Err(crate::bounded::ReadError::Io(e)) if e.kind() == std::io::ErrorKind::NotFound => {
            String::new()
        }
        Err(e) => return Err(rerr(format!("log.jsonl: {e}"))),
    };
    let (lines, warning) = runstate::resume_log(&text, iter, o.pretrain).map_err(rerr)?;
    if let Some(w) = warning {
        crate::note!("warning: {w}");
    }
    Ok(lines)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The budget and the intervals follow `train.rollout_slots`: 384 iterations of 16 slots,
    /// evaluated every 16, a checkpoint every 64, PPO's 4 minibatches; of the 256-slot episode,
    /// 24 iterations evaluated after each, a checkpoint every 4, 64 minibatches (the same slots
    /// of play and minibatch size). A set key is kept.
    #[test]
    fn the_budget_and_intervals_follow_the_rollout() {
        let load = |sets: &[&str]| {
            let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
            Config::load(Some(Path::new("configs/paper.toml")), &sets).unwrap()
        };
        let got = |c: &Config| {
            let t = resolve_defaults(c).train;
            (
                t.rollout_slots,
                t.eval_every,
                t.checkpoint_every,
                t.ppo_minibatches,
                default_iterations(c),
            )
        };
        let s = Some;
        assert_eq!(got(&load(&[])), (16, s(16), s(64), s(4), 384));
        let whole = load(&["train.rollout_slots=256"]);
        assert_eq!(got(&whole), (256, s(1), s(4), s(64), 24));
        let set = load(&["train.rollout_slots=256", "train.eval_every=3"]);
        assert_eq!(got(&set), (256, s(3), s(4), s(64), 24));
        // Resolving twice changes nothing.
        let once = resolve_defaults(&whole);
        assert_eq!(resolve_defaults(&once), once);
    }

    /// The five keys whose default was the algorithm's, as the resolution rules that the
    /// presets replaced gave them (`train.actor_lr`, `central_value`, `anchor_weight`,
    /// `init_log_std`, `ppo_link_cost`), for a run with a start or without and a
    /// `train.central_value` set or not: the reference the presets are checked against.
    fn replaced_rules(
        a: Algo,
        started: bool,
        central_set: Option<bool>,
    ) -> (f64, bool, f32, f32, Option<f32>) {
        let central = central_set.unwrap_or(matches!(a, Algo::Ddpg | Algo::Td3) && started);
        (
            if a == Algo::Td3 && started && !central {
                3e-5
            } else {
                1e-4
            },
            central,
            if a == Algo::Sac && started { 4.0 } else { 0.0 },
            if a == Algo::Ppo && started {
                -2.0
            } else {
                -1.0
            },
            (a == Algo::Ppo).then_some(1.0),
        )
    }

    fn preset_keys(t: &crate::config::TrainConfig) -> (f64, bool, f32, f32, Option<f32>) {
        (
            t.actor_lr,
            t.central_value,
            t.anchor_weight,
            t.init_log_std,
            t.ppo_link_cost,
        )
    }

    /// Every algorithm's preset (with a start and without) gives the values the resolution
    /// rules gave and changes no other key; a `--config` file and `--set` override it; TD3's
    /// local critic at its slower rate is the recipe configs/recipes/td3-local-critic.toml.
    #[test]
    fn the_presets_give_what_the_resolution_rules_gave() {
        use crate::config::{Preset, TrainConfig};
        let load = |algo: Algo, started: bool, path: Option<&str>, sets: &[&str]| {
            let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
            let preset = Preset {
                algo: algo.name(),
                started,
            };
            Config::load_preset(path.map(Path::new), Some(preset), &sets)
                .unwrap()
                .train
        };
        let d = TrainConfig::default();
        for a in Algo::ALL {
            for started in [true, false] {
                let t = load(a, started, None, &[]);
                let want = replaced_rules(a, started, None);
                assert_eq!(preset_keys(&t), want, "{a:?} started {started}");
                let rest = TrainConfig {
                    actor_lr: d.actor_lr,
                    central_value: d.central_value,
                    anchor_weight: d.anchor_weight,
                    init_log_std: d.init_log_std,
                    ppo_link_cost: d.ppo_link_cost,
                    ..t
                };
                assert_eq!(rest, d, "{a:?} started {started}: a key outside the five");
                let paper = load(a, started, Some("configs/paper.toml"), &[]);
                assert_eq!(preset_keys(&paper), want, "{a:?} over configs/paper.toml");
            }
        }
        let local = Some("configs/recipes/td3-local-critic.toml");
        assert_eq!(
            preset_keys(&load(Algo::Td3, true, local, &[])),
            replaced_rules(Algo::Td3, true, Some(false))
        );
        // The paper's DDPG recipe is the paper's config with the README's four `--set`s.
        let paper_sets = [
            "train.bc_dagger_rounds=0",
            "train.td3bc_alpha=0",
            "train.offpolicy_penalty_scale=1",
            "train.central_value=false",
        ];
        assert_eq!(
            load(
                Algo::Ddpg,
                true,
                Some("configs/recipes/paper-ddpg.toml"),
                &[]
            ),
            load(Algo::Ddpg, true, Some("configs/paper.toml"), &paper_sets)
        );
        let t = load(Algo::Td3, true, local, &["train.actor_lr=2e-4"]);
        assert_eq!((t.actor_lr, t.central_value), (2e-4, false));
        let t = load(
            Algo::Ppo,
            true,
            None,
            &["train.init_log_std=-1.5", "train.ppo_link_cost=0"],
        );
        assert_eq!((t.init_log_std, t.ppo_link_cost), (-1.5, Some(0.0)));
    }

    /// Each algorithm has a preset, each file of configs/algo/ is one, and the binary embeds
    /// each as the file is.
    #[test]
    fn the_embedded_presets_are_the_files() {
        use crate::config::PRESETS;
        let mut names: Vec<&str> = PRESETS.iter().map(|p| p.0).collect();
        names.sort();
        let mut algos: Vec<&str> = Algo::ALL.iter().map(|a| a.name()).collect();
        algos.sort();
        assert_eq!(names, algos);
        let mut files = Vec::new();
        for e in std::fs::read_dir("configs/algo").unwrap() {
            let p = e.unwrap().path();
            let name = p.file_stem().unwrap().to_str().unwrap().to_string();
            let text = std::fs::read_to_string(&p).unwrap();
            let embedded = PRESETS.iter().find(|x| x.0 == name);
            assert_eq!(
                embedded.map(|x| x.1),
                Some(text.as_str()),
                "{}",
                p.display()
            );
            files.push(name);
        }
        files.sort();
        assert_eq!(files, algos);
    }
}
