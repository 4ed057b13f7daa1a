//! Result files: `metrics.json` and `trajectory.jsonl` in the format of DESIGN.md section 6,
//! written atomically (temporary file in the same directory, then rename), and the printed table.

pub mod attention;
pub mod figure;
pub mod plot;
pub mod render;
pub mod rundir;
pub use crate::sha256;

use crate::config::Config;
use crate::env::{EnvBatch, EpisodeMetrics};
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Errors of writing results.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    // The reason is part of the message and deliberately not a `#[source]`: anyhow's `{:#}`
    // would print it a second time.
    #[error("cannot write `{path}`: {reason}")]
    Io {
        path: String,
        reason: std::io::Error,
    },
    #[error("`{dir}` is in use by another acp-gpu process (it holds the directory's lock); wait for it to finish or choose another directory")]
    Locked { dir: String },
}

impl ReportError {
    /// The machine failed the write (a full disk or quota, an I/O error), not the user's
    /// choice of path: exit 1 rather than 2.
    pub fn is_failure(&self) -> bool {
        match self {
            ReportError::Io { reason, .. } => io_is_failure(reason),
            ReportError::Locked { .. } => false,
        }
    }
}

/// Whether an I/O error is the machine's (ENOSPC, EDQUOT, EIO), not a path the user chose.
pub fn io_is_failure(e: &std::io::Error) -> bool {
    use std::io::ErrorKind as K;
    matches!(e.kind(), K::StorageFull | K::QuotaExceeded | K::WriteZero)
        || e.raw_os_error() == Some(libc::EIO)
}

fn io_err(path: &Path, reason: std::io::Error) -> ReportError {
    ReportError::Io {
        path: path.display().to_string(),
        reason,
    }
}

/// Creates `dir` (and parents) or says why it cannot.
pub fn ensure_dir(dir: &Path) -> Result<(), ReportError> {
    std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
    // Creating a directory can succeed where writing into it fails (read-only mounts).
    let probe = dir.join(format!(".acp-write-probe-{}", std::process::id()));
    std::fs::write(&probe, b"").map_err(|e| io_err(dir, e))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// A file being written next to its final path; `commit` renames it into place.
pub struct AtomicFile {
    tmp: PathBuf,
    dst: PathBuf,
    file: std::io::BufWriter<std::fs::File>,
}

impl AtomicFile {
    pub fn create(dst: &Path) -> Result<Self, ReportError> {
        let name = dst
            .file_name()
            .map(|s| s.to_string_lossy().to_string())
            .unwrap_or_default();
        let tmp = dst.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
        // Errors name the destination the user asked for, not the temporary file.
        let f = std::fs::File::create(&tmp).map_err(|e| io_err(dst, e))?;
        Ok(Self {
            tmp,
            dst: dst.to_path_buf(),
            file: std::io::BufWriter::new(f),
        })
    }

    pub fn writer(&mut self) -> &mut impl Write {
        &mut self.file
    }

    pub fn write_all(&mut self, b: &[u8]) -> Result<(), ReportError> {
        self.file.write_all(b).map_err(|e| io_err(&self.dst, e))
    }

    /// Flushes, syncs and renames over the destination.
    pub fn commit(mut self) -> Result<(), ReportError> {
        self.file.flush().map_err(|e| io_err(&self.dst, e))?;
        self.file
            .get_ref()
            .sync_all()
            .map_err(|e| io_err(&self.dst, e))?;
        std::fs::rename(&self.tmp, &self.dst).map_err(|e| io_err(&self.dst, e))
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        // After a commit the temp is gone; after an error it is removed, the old result stays.
        let _ = std::fs::remove_file(&self.tmp);
    }
}

/// Writes `bytes` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ReportError> {
    let mut f = AtomicFile::create(path)?;
    f.write_all(bytes)?;
    f.commit()
}

#[derive(Serialize)]
struct UavRow {
    x: f32,
    y: f32,
    energy_j: f32,
    v: f32,
    omega: f32,
    chi: u32,
}

#[derive(Serialize)]
struct TrajRow<'a> {
    episode: usize,
    t: u32,
    uavs: Vec<UavRow>,
    n: &'a [u32],
    rewards: &'a [f32],
}

/// One `trajectory.jsonl` line: env `e` of `env` (global episode index `episode`), state after
/// slot `env.t`.
pub fn trajectory_line(env: &EnvBatch, e: usize, episode: usize, out: &mut Vec<u8>) {
    let (n, k) = (env.n(), env.k());
    let r = e * n..(e + 1) * n;
    let row = TrajRow {
        episode,
        t: env.t,
        uavs: r
            .clone()
            .map(|b| UavRow {
                x: env.x[b],
                y: env.y[b],
                energy_j: env.energy[b],
                v: env.v[b],
                omega: env.omega[b],
                chi: env.chi[b],
            })
            .collect(),
        n: &env.n_tk[e * k..(e + 1) * k],
        rewards: &env.reward[r],
    };
    // Serialising plain numbers into a Vec cannot fail.
    let _ = serde_json::to_writer(&mut *out, &row);
    out.push(b'\n');
}

/// Means over episodes (`failed` as the failed fraction, `energy_used_j` per UAV).
#[derive(Debug, Clone, Serialize, serde::Deserialize, PartialEq)]
pub struct MeanMetrics {
    pub acs: f32,
    pub fairness: f32,
    pub energy_used_j: f32,
    pub failed: f32,
    pub out_of_area: f32,
    pub lost: f32,
    #[serde(rename = "return")]
    pub ret: f32,
}

pub fn mean_metrics(eps: &[EpisodeMetrics]) -> MeanMetrics {
    let m = eps.len().max(1) as f32;
    let f = |g: &dyn Fn(&EpisodeMetrics) -> f32| eps.iter().map(g).sum::<f32>() / m;
    MeanMetrics {
        acs: f(&|e| e.acs),
        fairness: f(&|e| e.fairness),
        energy_used_j: f(&|e| {
            e.energy_used_j.iter().sum::<f32>() / e.energy_used_j.len().max(1) as f32
        }),
        failed: f(&|e| e.failed as u32 as f32),
        out_of_area: f(&|e| e.out_of_area as f32),
        lost: f(&|e| e.lost as f32),
        ret: f(&|e| e.ret),
    }
}

/// The `metrics.json` document.
#[derive(Serialize)]
pub struct MetricsFile<'a> {
    pub policy: &'a str,
    pub backend: &'a str,
    pub config: &'a Config,
    /// The PoIs of episode 0.
    pub pois: Vec<[f32; 2]>,
    /// Whether every episode has the PoIs of `pois` (`layout = "grid"`); else each episode's
    /// own are in `episode_pois`.
    pub pois_shared: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub episode_pois: Option<Vec<Vec<[f32; 2]>>>,
    pub episodes: &'a [EpisodeMetrics],
    pub mean: MeanMetrics,
    /// The connectivity safety layer the policy flew behind; absent without one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub safety: Option<SafetyReport>,
}

/// What `metrics.json` says of a safety layer (`policy::safety`).
#[derive(Debug, Clone, Serialize, serde::Deserialize, PartialEq)]
pub struct SafetyReport {
    /// Its margin below `r_comm`, in slots' longest moves.
    pub margin_slots: f32,
    /// UAV actions it changed, per episode (of `N x slots` per episode).
    pub interventions_per_episode: f64,
}

/// The PoI positions of the episodes of `seeds` (drawn from the seed for the random layouts),
/// built in batches so a long evaluation does not hold every env at once.
pub fn episode_pois(cfg: &Config, seeds: &[u64]) -> Vec<Vec<[f32; 2]>> {
    let k = cfg.env.num_pois as usize;
    let mut out = Vec::with_capacity(seeds.len());
    for chunk in seeds.chunks(256) {
        let mut env = EnvBatch::new(cfg, chunk.len());
        env.reset(chunk);
        for e in 0..chunk.len() {
            let r = e * k..(e + 1) * k;
            out.push(
                env.poi_x[r.clone()]
                    .iter()
                    .zip(&env.poi_y[r])
                    .map(|(&x, &y)| [x, y])
                    .collect(),
            );
        }
    }
    out
}

/// Mean and sample standard deviation (0 for fewer than two values) of `v`, in f64 so the
/// spread of a long evaluation does not lose digits.
fn mean_std(v: impl Iterator<Item = f64> + Clone) -> (f64, f64) {
    let n = v.clone().count();
    if n == 0 {
        return (0.0, 0.0);
    }
    let m = v.clone().sum::<f64>() / n as f64;
    if n < 2 {
        return (m, 0.0);
    }
    let var = v.map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1) as f64;
    (m, var.sqrt())
}

/// The closing table of `eval` and `train`: one line per policy with the mean ± standard
/// deviation over its episodes of ACS, fairness, lost links and return, and the share of
/// failed episodes. The per-episode rows are [`table`] (`--verbose`) and `metrics.json`.
pub fn summary_table(rows: &[(&str, &[EpisodeMetrics])]) -> String {
    use std::fmt::Write as _;
    let width = rows.iter().map(|(p, _)| p.len()).max().unwrap_or(6).max(6);
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<width$} {:>8} {:>15} {:>15} {:>7} {:>13} {:>17}",
        "policy", "episodes", "ACS", "fairness", "failed", "lost links", "return"
    );
    for (policy, eps) in rows {
        let ms = |g: fn(&EpisodeMetrics) -> f64| mean_std(eps.iter().map(g));
        let (acs, acs_sd) = ms(|e| e.acs as f64);
        let (fair, fair_sd) = ms(|e| e.fairness as f64);
        let (lost, lost_sd) = ms(|e| e.lost as f64);
        let (ret, ret_sd) = ms(|e| e.ret as f64);
        let failed = eps.iter().filter(|e| e.failed).count() as f64 / eps.len().max(1) as f64;
        let _ = writeln!(
            s,
            "{:<width$} {:>8} {:>15} {:>15} {:>6.0}% {:>13} {:>17}",
            policy,
            eps.len(),
            format!("{acs:.3} ± {acs_sd:.3}"),
            format!("{fair:.3} ± {fair_sd:.3}"),
            failed * 100.0,
            format!("{lost:.1} ± {lost_sd:.1}"),
            format!("{ret:+.1} ± {ret_sd:.1}"),
        );
    }
    s
}

/// The per-episode table printed by `eval --verbose` and `train --verbose`.
pub fn table(policy: &str, eps: &[EpisodeMetrics]) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<10} {:>8} {:>7} {:>9} {:>13} {:>7} {:>6} {:>5} {:>9}",
        policy, "seed", "ACS", "fairness", "energy kJ/UAV", "failed", "border", "lost", "return"
    );
    for (i, e) in eps.iter().enumerate() {
        let en = e.energy_used_j.iter().sum::<f32>() / e.energy_used_j.len().max(1) as f32 / 1e3;
        let _ = writeln!(
            s,
            "{:<10} {:>8} {:>7.4} {:>9.4} {:>13.1} {:>7} {:>6} {:>5} {:>9.3}",
            format!("ep {i}"),
            e.seed,
            e.acs,
            e.fairness,
            en,
            if e.failed { "yes" } else { "no" },
            e.out_of_area,
            e.lost,
            e.ret
        );
    }
    let m = mean_metrics(eps);
    let _ = writeln!(
        s,
        "{:<10} {:>8} {:>7.4} {:>9.4} {:>13.1} {:>6.0}% {:>6.1} {:>5.1} {:>9.3}",
        "mean",
        "",
        m.acs,
        m.fairness,
        m.energy_used_j / 1e3,
        m.failed * 100.0,
        m.out_of_area,
        m.lost,
        m.ret
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ep(acs: f32, failed: bool, lost: u32, ret: f32) -> EpisodeMetrics {
        EpisodeMetrics {
            seed: 0,
            acs,
            fairness: 0.5,
            energy_used_j: vec![1.0],
            failed,
            out_of_area: 0,
            lost,
            depleted: 0,
            ret,
        }
    }

    #[test]
    fn the_summary_is_one_line_per_policy_with_sample_spreads() {
        // ACS 0.2 and 0.4: mean 0.3, sample std sqrt(0.02) = 0.141; lost 1 and 3: 2.0 ± 1.4;
        // return -1 and 3: +1.0 ± 2.8; one of two episodes failed: 50 %.
        let a = [ep(0.2, true, 1, -1.0), ep(0.4, false, 3, 3.0)];
        let b = [ep(0.6, false, 0, 2.0)];
        let s = summary_table(&[("trained", &a), ("acs-first", &b)]);
        let lines: Vec<&str> = s.lines().collect();
        assert_eq!(lines.len(), 3, "{s}");
        let cells: Vec<&str> = lines[1].split_whitespace().collect();
        assert_eq!(
            cells,
            [
                "trained", "2", "0.300", "±", "0.141", "0.500", "±", "0.000", "50%", "2.0", "±",
                "1.4", "+1.0", "±", "2.8"
            ],
            "{s}"
        );
        // A single episode has no spread, not a NaN.
        assert!(lines[2].starts_with("acs-first") && lines[2].contains("0.600 ± 0.000"));
        assert!(lines[2].contains("  0%"), "{s}");
    }
}
