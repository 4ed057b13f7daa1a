//! `results.csv` and `results.md`: the complete runs grouped by (method, axis point), with the
//! mean and the sample standard deviation over seeds.

use super::{is_complete, read_metrics, run_dir, RunMetrics, Sweep, SweepError};
use crate::report;
use std::fmt::Write as _;
use std::path::Path;

/// Mean and sample standard deviation (n - 1; 0 for a single value).
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len();
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let m = v.iter().sum::<f64>() / n as f64;
    if n == 1 {
        return (m, 0.0);
    }
    let var = v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1) as f64;
    (m, var.sqrt())
}

/// One (method, axis point) cell of the tables.
#[derive(Debug, Clone)]
pub struct Cell {
    pub method: String,
    pub point: Vec<(String, String)>,
    pub total: usize,
    /// Metrics of the complete runs.
    pub runs: Vec<RunMetrics>,
}

impl Cell {
    fn stat(&self, f: impl Fn(&RunMetrics) -> f64) -> (f64, f64) {
        mean_std(&self.runs.iter().map(f).collect::<Vec<_>>())
    }
}

/// Groups the complete runs of `sweep` in `out` by (method, axis point), in grid order.
pub fn collect(sweep: &Sweep, out: &Path) -> Vec<Cell> {
    let mut cells: Vec<Cell> = Vec::new();
    for r in &sweep.runs {
        let pos = cells
            .iter()
            .position(|c| c.method == r.method && c.point == r.point);
        let idx = match pos {
            Some(i) => i,
            None => {
                cells.push(Cell {
                    method: r.method.clone(),
                    point: r.point.clone(),
                    total: 0,
                    runs: Vec::new(),
                });
                cells.len() - 1
            }
        };
        cells[idx].total += 1;
        if is_complete(out, r) {
            if let Ok(m) = read_metrics(&run_dir(out, r)) {
                cells[idx].runs.push(m);
            }
        }
    }
    cells
}

type Metric = (&'static str, &'static str, fn(&RunMetrics) -> f64, usize);

/// The table columns: (CSV name, Markdown title, value, decimals).
const METRICS: [Metric; 4] = [
    ("acs", "ACS", |m| m.acs, 3),
    ("fairness", "fairness", |m| m.fairness, 3),
    (
        "energy_kj",
        "energy used per UAV (kJ)",
        |m| m.energy_j / 1e3,
        1,
    ),
    ("failed", "failed share of episodes", |m| m.failed, 2),
];

/// `results.csv`: one row per (method, axis point), written with the `csv` crate (quoting what
/// needs it) and read back the same way by `plot`.
pub fn results_csv(sweep: &Sweep, cells: &[Cell]) -> String {
    let mut header = vec!["method".to_string()];
    header.extend(sweep.file.axis.iter().map(|a| a.key.clone()));
    header.extend(["runs_done".to_string(), "runs_total".to_string()]);
    for (name, ..) in METRICS {
        header.extend([format!("{name}_mean"), format!("{name}_std")]);
    }
    let mut rows = vec![header];
    for c in cells {
        let mut r = vec![c.method.clone()];
        r.extend(c.point.iter().map(|(_, v)| v.clone()));
        r.extend([c.runs.len().to_string(), c.total.to_string()]);
        for (_, _, f, _) in METRICS {
            if c.runs.is_empty() {
                r.extend([String::new(), String::new()]);
            } else {
                let (m, sd) = c.stat(f);
                r.extend([format!("{m:.6}"), format!("{sd:.6}")]);
            }
        }
        rows.push(r);
    }
    let mut w = csv::WriterBuilder::new()
        .terminator(csv::Terminator::Any(b'\n'))
        .from_writer(Vec::new());
    for r in &rows {
        // Writing to a Vec cannot fail.
        let _ = w.write_record(r);
    }
    String::from_utf8(w.into_inner().unwrap_or_default()).unwrap_or_default()
}

/// `results.md`: per metric, a table with a row per method and a column per axis point.
pub fn results_md(sweep: &Sweep, cells: &[Cell]) -> String {
    let mut points: Vec<Vec<(String, String)>> = Vec::new();
    let mut methods: Vec<String> = Vec::new();
    for c in cells {
        if !points.contains(&c.point) {
            points.push(c.point.clone());
        }
        if !methods.contains(&c.method) {
            methods.push(c.method.clone());
        }
    }
    let label = |p: &[(String, String)]| {
        if p.is_empty() {
            "all".to_string()
        } else {
            p.iter()
                .map(|(k, v)| format!("{}={v}", k.rsplit('.').next().unwrap_or(k)))
                .collect::<Vec<_>>()
                .join(", ")
        }
    };
    let done: usize = cells.iter().map(|c| c.runs.len()).sum();
    let total: usize = cells.iter().map(|c| c.total).sum();
    let mut s = String::new();
    let _ = writeln!(s, "# Results of `{}`\n", sweep.path.display());
    let _ = writeln!(
        s,
        "{done} of {total} runs complete. Each cell: mean ± sample standard deviation over the \
         seeds of complete runs (each run is itself the mean of its episodes; a cell of one run \
         shows no ±); `(d/n)` marks a cell with only d of its n runs complete, `—` one with \
         none.\n"
    );
    for (_, title, f, dec) in METRICS {
        let _ = writeln!(s, "## {title}\n");
        let _ = write!(s, "| method |");
        for p in &points {
            let _ = write!(s, " {} |", label(p));
        }
        let _ = write!(s, "\n|---|");
        for _ in &points {
            let _ = write!(s, "---|");
        }
        s.push('\n');
        for m in &methods {
            let _ = write!(s, "| {m} |");
            for p in &points {
                let cell = cells.iter().find(|c| &c.method == m && &c.point == p);
                match cell {
                    Some(c) if !c.runs.is_empty() => {
                        let (mean, sd) = c.stat(f);
                        if c.runs.len() > 1 {
                            let _ = write!(s, " {mean:.dec$} ± {sd:.dec$}");
                        } else {
                            // One seed has no spread to show (the CSV keeps its std of 0).
                            let _ = write!(s, " {mean:.dec$}");
                        }
                        if c.runs.len() < c.total {
                            let _ = write!(s, " ({}/{})", c.runs.len(), c.total);
                        }
                        s.push_str(" |");
                    }
                    _ => s.push_str(" — |"),
                }
            }
            s.push('\n');
        }
        s.push('\n');
    }
    s
}

/// Writes `OUT/results.csv` and `OUT/results.md` from the complete runs; returns the cells.
pub fn write_tables(sweep: &Sweep, out: &Path) -> Result<Vec<Cell>, SweepError> {
    report::ensure_dir(out)?;
    let cells = collect(sweep, out);
    report::write_atomic(
        &out.join("results.csv"),
        results_csv(sweep, &cells).as_bytes(),
    )?;
    report::write_atomic(
        &out.join("results.md"),
        results_md(sweep, &cells).as_bytes(),
    )?;
    Ok(cells)
}
