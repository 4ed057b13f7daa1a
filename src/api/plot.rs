//! The `plot` job: learning curves (Fig. 14) from trainer logs, or a sweep's `results.csv` as
//! Figs. 11-12.

use super::ApiError;
use crate::report::plot::{self, Group, SweepFigure};
use std::path::PathBuf;

/// What `acp-gpu plot` takes.
pub struct PlotOptions {
    /// Trainer `log.jsonl` files (several: the mean ± std band), or one sweep `results.csv`.
    pub logs: Vec<PathBuf>,
    /// Output figure (.svg or .png).
    pub out: PathBuf,
}

/// What was drawn.
pub enum PlotReport {
    /// A sweep's results against its swept parameter.
    Results(SweepFigure),
    /// Learning curves, one row of panels per group.
    Curves(Vec<Group>),
}

/// Draws the figure into `o.out`.
pub fn plot(o: &PlotOptions) -> Result<PlotReport, ApiError> {
    let is_csv = |l: &PathBuf| l.extension().is_some_and(|e| e == "csv");
    if o.logs.iter().any(is_csv) {
        let [log] = o.logs.as_slice() else {
            return Err(ApiError::PlotCsvCount);
        };
        return Ok(PlotReport::Results(plot::plot_results(log, &o.out)?));
    }
    Ok(PlotReport::Curves(match o.logs.as_slice() {
        [one] => plot::plot(one, &o.out)?,
        many => plot::plot_runs(many, &o.out)?,
    }))
}
