//! Entry points shared by the command line and the Python bindings (`python/`): the backend
//! choice, the batch-size bound and the config loading, each with the message the CLI prints,
//! so both front ends refuse the same input with the same words.

pub mod bench;
pub mod eval;
pub mod info;
pub mod nn;
pub mod plot;
pub mod render;
pub mod sweep;
pub mod train;
pub mod view;

pub use bench::{bench, BenchOptions, BenchReport};
pub use eval::{eval, EvalOptions, EvalReport};
pub use info::{info, InfoReport};
pub use nn::{nn_dump, NnDumpOptions, NnDumpReport};
pub use plot::{plot, PlotOptions, PlotReport};
pub use render::{render, RenderOptions, RenderReport};
pub use sweep::{sweep, SweepOptions, SweepReport};
pub use train::{parse_pretrain, train, TrainArgs, TrainReport};
pub use view::{view, ViewOptions, ViewReport};

use crate::config::{Config, ConfigError, MAX_EPISODES};
use crate::gpu::{AdapterPref, GpuContext, GpuError};
use std::path::Path;

/// The largest batch taken (256 x the GPU path's 65 536-env design point). Far larger values
/// overflowed the batch's array sizes and panicked instead of being a user error.
pub const MAX_ENVS: usize = 1 << 24;

/// Errors of the shared entry points.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    #[error("{flag} {envs}: must be in 1..={MAX_ENVS}")]
    Envs { flag: &'static str, envs: usize },
    #[error("unknown backend `{0}` (expected cpu, gpu or auto)")]
    Backend(String),
    #[error("--backend gpu: {0}")]
    Gpu(#[from] GpuError),
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("--episodes {0}: must be in 1..={MAX_EPISODES}")]
    Episodes(usize),
    #[error("{0}")]
    Policy(String),
    /// A device failure while running (the adapter opened).
    #[error(transparent)]
    Device(GpuError),
    #[error("{what}: {source}")]
    Io {
        what: &'static str,
        source: std::io::Error,
    },
    #[error(transparent)]
    Report(#[from] crate::report::ReportError),
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    #[error(transparent)]
    Nn(#[from] crate::nn::NnError),
    #[error(transparent)]
    Render(#[from] crate::report::render::RenderError),
    #[error(transparent)]
    Attention(#[from] crate::report::attention::AttentionError),
    #[error(transparent)]
    Plot(#[from] crate::report::plot::PlotError),
    #[error(transparent)]
    View(#[from] crate::view::ViewError),
    #[error("plot: give one sweep results.csv at a time")]
    PlotCsvCount,
    #[error("--algo `{0}`: expected ddpg, td3, sac, trpo or ppo")]
    Algo(String),
    // The message only, not a `#[source]` (the CLI's `{:#}` would print it twice).
    #[error("--arch: {0}")]
    Arch(String),
    #[error("--pretrain `{0}`: expected on or off")]
    Pretrain(String),
    #[error("--iterations must be >= 1")]
    Iterations,
    #[error("--backend gpu: {0}; use --backend cpu or --arch transformer")]
    MlpOnGpu(&'static str),
    #[error("--out {} and --resume {} name different directories; --resume continues the run in place", .out.display(), .dir.display())]
    OutResume {
        out: std::path::PathBuf,
        dir: std::path::PathBuf,
    },
    #[error(transparent)]
    Train(#[from] crate::train::TrainError),
    #[error("--jobs must be >= 1")]
    Jobs,
    #[error("--emit, --collect, --list and --run-index exclude each other")]
    SweepModes,
    #[error("--backend gpu: method `{0}` trains an mlp actor, which runs on the cpu backend only; use --backend auto or cpu, or leave it out with --methods")]
    SweepMlpOnGpu(String),
    #[error("locating the acp-gpu binary: {0}")]
    Exe(std::io::Error),
    #[error(transparent)]
    Sweep(#[from] crate::sweep::SweepError),
    #[error("--envs and --steps must be >= 1")]
    BenchSizes,
    #[error("unknown benchmark `{0}` (expected env, nn, train or gemm)")]
    BenchWhat(String),
}

impl ApiError {
    /// Stopped by SIGINT / SIGTERM (exit 130).
    pub fn is_interrupted(&self) -> bool {
        matches!(
            self,
            ApiError::Train(crate::train::TrainError::Interrupted { .. })
        )
    }

    /// A valid command that could not finish (exit 1): the machine failed it (a full disk or an
    /// I/O error on its results, a lost device), training could not learn, or a sweep run
    /// failed. Everything else is bad input (exit 2): the user can fix it by what they typed.
    pub fn is_failure(&self) -> bool {
        use crate::train::TrainError as T;
        match self {
            ApiError::Device(_) => true,
            ApiError::Report(r) | ApiError::Sweep(crate::sweep::SweepError::Write(r)) => {
                r.is_failure()
            }
            ApiError::Sweep(crate::sweep::SweepError::Failed { .. }) => true,
            ApiError::Train(t) => match t {
                T::Report(r) => r.is_failure(),
                T::CannotLearn { .. } => true,
                _ => false,
            },
            _ => false,
        }
    }
}

/// Where environments run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Backend {
    /// The exact CPU reference path.
    Cpu,
    /// wgpu compute shaders (a hardware adapter, else a software one such as lavapipe).
    Gpu,
    /// A hardware GPU if present, else the CPU.
    Auto,
}

impl Backend {
    pub fn name(self) -> &'static str {
        match self {
            Backend::Cpu => "cpu",
            Backend::Gpu => "gpu",
            Backend::Auto => "auto",
        }
    }
}

impl std::str::FromStr for Backend {
    type Err = ApiError;
    fn from_str(s: &str) -> Result<Self, ApiError> {
        match s {
            "cpu" => Ok(Backend::Cpu),
            "gpu" => Ok(Backend::Gpu),
            "auto" => Ok(Backend::Auto),
            other => Err(ApiError::Backend(other.to_string())),
        }
    }
}

/// The backend that will run (with its device for `gpu`), or why the requested one cannot:
/// `auto` takes a hardware adapter only, else the CPU; `gpu` also takes a software one.
pub fn resolve_backend(b: Backend) -> Result<(&'static str, Option<GpuContext>), ApiError> {
    match b {
        Backend::Cpu => Ok(("cpu", None)),
        Backend::Auto => Ok(match GpuContext::new(AdapterPref::HardwareOnly) {
            Ok(c) => ("gpu", Some(c)),
            Err(_) => ("cpu", None),
        }),
        Backend::Gpu => Ok(("gpu", Some(GpuContext::new(AdapterPref::AllowSoftware)?))),
    }
}

/// Refuses an empty or oversized batch; `flag` names the argument (`--envs`, `num_envs`).
pub fn check_envs(flag: &'static str, envs: usize) -> Result<(), ApiError> {
    if envs == 0 || envs > MAX_ENVS {
        return Err(ApiError::Envs { flag, envs });
    }
    Ok(())
}

/// Checks the memory budget of a command ([`crate::budget`]) before it allocates anything.
pub fn check_budget(cfg: &Config, job: crate::budget::Job) -> Result<(), ApiError> {
    crate::budget::check(cfg, job).map_err(|e| ApiError::Config(e.into()))
}

/// The config of `path` (the defaults when `None`) with `key=value` overrides, validated.
pub fn load_config(path: Option<&Path>, sets: &[String]) -> Result<Config, ApiError> {
    Ok(Config::load(path, sets)?)
}

/// The config of a `train` (or `bench train`) of `algo`: [`load_config`] with the algorithm's
/// preset (`configs/algo/<algo>.toml`) under `path`; `started`: the run has a start to
/// fine-tune (pre-training or `--init`), else the preset's `[from_scratch]` values apply.
pub fn load_train_config(
    path: Option<&Path>,
    sets: &[String],
    algo: &str,
    started: bool,
) -> Result<Config, ApiError> {
    let algo = crate::train::Algo::parse(algo).ok_or_else(|| ApiError::Algo(algo.to_string()))?;
    let preset = crate::config::Preset {
        algo: algo.name(),
        started,
    };
    Ok(Config::load_preset(path, Some(preset), sets)?)
}
