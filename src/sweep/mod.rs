//! `acp-gpu sweep`: the paper's experiment grids (Figs. 11-12) as method x parameter x seed runs.
//!
//! A sweep file (`configs/sweeps/*.toml`) names a base config, methods, one or more parameter
//! axes (a config key and its values; several axes make a cartesian product), seeds and episodes.
//! Every run is a subprocess of this same binary: baselines through `eval`, learned methods
//! through `train` then `eval --policy RUN/train/best.safetensors`, and checkpoint methods (a
//! label of the file's `[checkpoint]` table mapped to an already trained `.safetensors` actor)
//! through `eval --policy PATH` exactly like a baseline, with the same seeds and episodes. A
//! checkpoint is read, hashed (SHA-256) and bound to every grid point's N and K when the file is
//! loaded, so a missing file or an MLP actor at another N or K is an error before anything runs;
//! `run.json` records its path, size and digest. Processes rather than threads
//! keep runs isolated (a panic or an out-of-memory kills one run, not the sweep) and make a run on
//! a laptop identical to a Slurm task, which runs the very same `sweep --run-index I`.
//!
//! Each run directory `OUT/runs/NAME/` is self-describing: `config.toml` (the resolved config
//! the run used), `run.json` (method, seeds, episodes, axis values, git commit, backend, wall
//! time, the command lines) and the outputs of `eval` (`metrics.json`). The marker `COMPLETE` is
//! written atomically as the very last step, so a run is either complete or redone: a killed sweep
//! resumes where it stopped. A learned run is not trained again from scratch when it has a
//! checkpoint: `train --resume` continues it (training is the expensive part of a sweep). The
//! tables `results.csv` and `results.md` are built from the complete runs only, with the mean and
//! the sample standard deviation over seeds.

mod checkpoint;
mod rundir;
mod runner;
mod slurm;
mod spec;
mod tables;

pub use checkpoint::CheckpointRef;
pub use rundir::{
    git_commit, has_checkpoint, is_complete, read_metrics, run_dir, CheckpointRecord, RunKind,
    RunMean, RunMetrics, RunRecord, MARKER,
};
pub use runner::{execute, run_all, run_index, Exec, Outcome, RunReport};
pub use slurm::emit_slurm;
pub use spec::{
    method_kind, Axis, MethodKind, MethodOverride, Run, Sweep, SweepFile, TrainOptions, LEARNED,
};
pub use tables::{collect, mean_std, results_csv, results_md, write_tables, Cell};

use crate::config::ConfigError;
use crate::report::ReportError;

/// Errors of sweeps; each names the file, run or method at fault.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    #[error("sweep file `{path}`: {reason}")]
    File { path: String, reason: String },
    // The config error is part of the message, not a `#[source]` (anyhow's `{:#}` would print
    // it twice).
    #[error("sweep file `{path}`: run `{run}`: {err}")]
    Config {
        path: String,
        run: String,
        err: ConfigError,
    },
    #[error("run `{name}`: {reason}")]
    Run { name: String, reason: String },
    #[error("--run-index {index}: the sweep has {runs} runs (0..{runs})")]
    RunIndex { index: usize, runs: usize },
    #[error("--run-index {index} is `{actual}`, but the script expected `{expected}`: the sweep file changed after `--emit slurm`; emit the script again")]
    RunName {
        index: usize,
        expected: String,
        actual: String,
    },
    #[error("{failed} of {total} runs failed (first: {first})")]
    Failed {
        failed: usize,
        total: usize,
        first: String,
    },
    #[error(transparent)]
    Write(#[from] ReportError),
}
