//! The `sweep` job: a grid of experiments from a sweep file, run, listed, emitted as a Slurm
//! script or collected into tables ([`crate::sweep`]).

use super::{ApiError, Backend};
use crate::sweep::{self, MethodKind, Outcome, RunReport, Sweep};
use std::path::PathBuf;

/// What `acp-gpu sweep` takes. At most one of `emit_slurm`, `collect`, `list` and `run_index`.
pub struct SweepOptions {
    /// The sweep file.
    pub file: PathBuf,
    /// The sweep directory.
    pub out: PathBuf,
    /// Runs in parallel.
    pub jobs: usize,
    /// Only these methods of the file (empty = all).
    pub methods: Vec<String>,
    /// Write `OUT/sweep.slurm` instead of running.
    pub emit_slurm: bool,
    /// Build the tables from the finished runs, run nothing.
    pub collect: bool,
    /// List the grid, run nothing.
    pub list: bool,
    /// Run only this run of the grid, which must be named `run_name` when given.
    pub run_index: Option<usize>,
    pub run_name: Option<String>,
    /// Passed to every run.
    pub backend: Backend,
    /// The `acp-gpu` binary that runs each step (default: this process's executable).
    pub exe: Option<PathBuf>,
}

/// What it did.
pub enum SweepReport {
    /// The grid: (index, name, complete) of every run.
    List(Vec<(usize, String, bool)>),
    /// The Slurm script and its array tasks.
    Slurm { path: PathBuf, tasks: usize },
    /// Runs complete of all, and the tables written.
    Collected {
        done: usize,
        total: usize,
        csv: PathBuf,
        md: PathBuf,
    },
    /// The single run `index`.
    Run {
        index: usize,
        name: String,
        outcome: Outcome,
    },
    /// Every run, and the wall time of the whole sweep.
    All {
        report: RunReport,
        seconds: f64,
        md: PathBuf,
    },
}

/// Loads the sweep file and does what `o` asks.
pub fn sweep(o: &SweepOptions) -> Result<SweepReport, ApiError> {
    if o.jobs == 0 {
        return Err(ApiError::Jobs);
    }
    let modes = [o.emit_slurm, o.collect, o.list, o.run_index.is_some()];
    if modes.iter().filter(|&&m| m).count() > 1 {
        return Err(ApiError::SweepModes);
    }
    let sw = Sweep::load(&o.file, &o.methods)?;
    // `train --backend gpu --arch mlp` is refused, so such runs would all fail after
    // everything else had run: say so before anything runs.
    if o.backend == Backend::Gpu && !o.list && !o.collect {
        let mlp = sw.runs.iter().find(|r| {
            o.run_index.is_none_or(|i| i == r.index)
                && matches!(r.kind, MethodKind::Learned { arch: "mlp", .. })
        });
        if let Some(r) = mlp {
            return Err(ApiError::SweepMlpOnGpu(r.method.clone()));
        }
    }
    let exe = match &o.exe {
        Some(e) => e.clone(),
        None => std::env::current_exe().map_err(ApiError::Exe)?,
    };
    let exec = sweep::Exec {
        exe,
        out: o.out.clone(),
        backend: o.backend.name().to_string(),
        jobs: o.jobs,
    };
    let out = &o.out;
    Ok(if o.list {
        let runs = sw.runs.iter();
        SweepReport::List(
            runs.map(|r| (r.index, r.name.clone(), sweep::is_complete(out, r)))
                .collect(),
        )
    } else if o.emit_slurm {
        let path = sweep::emit_slurm(&sw, &exec, &o.methods)?;
        SweepReport::Slurm {
            path,
            tasks: sw.runs.len(),
        }
    } else if o.collect {
        let cells = sweep::write_tables(&sw, out)?;
        SweepReport::Collected {
            done: cells.iter().map(|c| c.runs.len()).sum(),
            total: sw.runs.len(),
            csv: out.join("results.csv"),
            md: out.join("results.md"),
        }
    } else if let Some(i) = o.run_index {
        let (run, outcome) = sweep::run_index(&sw, &exec, i, o.run_name.as_deref())?;
        SweepReport::Run {
            index: i,
            name: run.name,
            outcome,
        }
    } else {
        let t = std::time::Instant::now();
        let report = sweep::run_all(&sw, &exec)?;
        SweepReport::All {
            report,
            seconds: t.elapsed().as_secs_f64(),
            md: out.join("results.md"),
        }
    })
}
