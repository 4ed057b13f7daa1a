//! The `train` job: T-MARL training (pre-training + an RL algorithm) into a run directory, then
//! the comparison with the baselines.

use super::{check_envs, resolve_backend, ApiError, Backend};
use crate::config::Config;
use crate::nn::Arch;
use crate::train::{Algo, TrainBackend, TrainSummary};
use std::path::PathBuf;

/// What `acp-gpu train` takes (the choices as the command line spells them).
pub struct TrainArgs {
    pub cfg: Config,
    pub backend: Backend,
    /// Parallel environments.
    pub envs: usize,
    /// `ppo | ddpg | td3 | sac | trpo`.
    pub algo: String,
    /// `transformer | mlp`.
    pub arch: String,
    /// `on | off`: baseline-assisted pre-training.
    pub pretrain: String,
    /// RL iterations; `None`: the budget's default in iterations of the config's rollout
    /// ([`crate::train::default_iterations`]).
    pub iterations: Option<u32>,
    pub seed: u64,
    /// Run directory (default `runs/train`).
    pub out: Option<PathBuf>,
    /// Continue the run in this directory from its last checkpoint.
    pub resume: Option<PathBuf>,
    /// Start from this checkpoint instead of pre-training.
    pub init: Option<PathBuf>,
    /// Show a progress bar (stderr).
    pub progress: bool,
}

/// What it did.
pub struct TrainReport {
    pub summary: TrainSummary,
    /// `--iterations` as asked (or its default).
    pub iterations: u32,
    /// Iterations run by this call (a resume runs only those after its checkpoint).
    pub iterations_done: u64,
    /// `OUT/best.safetensors`.
    pub best_path: PathBuf,
}

/// The trainer's backend: as [`resolve_backend`] (with a GPU, the library falls back to the CPU
/// where the run cannot use it), except that `gpu` with the MLP is refused before an adapter is
/// opened (the device network is transformer-only).
pub fn train_backend(b: Backend, arch: Arch) -> Result<TrainBackend, ApiError> {
    if let Some(why) = crate::train::rollout::device_refuses(arch).filter(|_| b == Backend::Gpu) {
        return Err(ApiError::MlpOnGpu(why));
    }
    Ok(match resolve_backend(b)? {
        (_, Some(c)) if b == Backend::Auto => TrainBackend::Auto(Box::new(c)),
        (_, Some(c)) => {
            if c.is_software() {
                crate::note!(
                    "note: training on the software adapter {} (slower than --backend cpu here)",
                    c.info.name
                );
            }
            TrainBackend::Gpu(Box::new(c))
        }
        (_, None) => TrainBackend::Cpu,
    })
}

/// `--pretrain on | off`.
pub fn parse_pretrain(s: &str) -> Result<bool, ApiError> {
    match s {
        "on" => Ok(true),
        "off" => Ok(false),
        other => Err(ApiError::Pretrain(other.to_string())),
    }
}

/// Checks the arguments, then trains. An interrupted run (Ctrl-C, SIGTERM with the handlers of
/// [`crate::signal`] installed) is `ApiError::Train(TrainError::Interrupted)`.
pub fn train(a: TrainArgs) -> Result<TrainReport, ApiError> {
    let algo = Algo::parse(&a.algo).ok_or_else(|| ApiError::Algo(a.algo.clone()))?;
    let arch: Arch = a.arch.parse().map_err(|e| ApiError::Arch(format!("{e}")))?;
    let pretrain = parse_pretrain(&a.pretrain)?;
    let iterations = a
        .iterations
        .unwrap_or_else(|| crate::train::default_iterations(&a.cfg));
    if iterations == 0 {
        return Err(ApiError::Iterations);
    }
    check_envs("--envs", a.envs)?;
    super::check_budget(
        &a.cfg,
        crate::budget::Job::Train {
            envs: a.envs,
            on_policy: algo.on_policy(),
            pretrain: pretrain && a.init.is_none(),
        },
    )?;
    let backend = train_backend(a.backend, arch)?;
    let (out, resume) = match (a.resume, a.out) {
        // `--out` used to be ignored silently next to `--resume`.
        (Some(dir), Some(o)) if o != dir => return Err(ApiError::OutResume { out: o, dir }),
        (Some(dir), _) => (dir, true),
        (None, o) => (o.unwrap_or_else(|| PathBuf::from("runs/train")), false),
    };
    let opts = crate::train::TrainOptions {
        cfg: a.cfg,
        envs: a.envs,
        algo,
        arch,
        pretrain,
        iterations,
        seed: a.seed,
        out: out.clone(),
        resume,
        progress: a.progress,
        backend,
        init: a.init,
    };
    let summary = crate::train::train(&opts)?;
    let per_iter = (a.envs as u64 * opts.cfg.train.rollout_slots as u64).max(1);
    Ok(TrainReport {
        iterations_done: summary.loop_env_steps / per_iter,
        summary,
        iterations,
        best_path: out.join("best.safetensors"),
    })
}
