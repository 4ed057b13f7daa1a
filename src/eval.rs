//! Running whole episodes of a policy over a batch of environments: what `acp-gpu eval` does,
//! also used by tests, benches and (later) the trainer's evaluation.

use crate::config::Config;
use crate::env::{EnvBatch, EpisodeMetrics};
use crate::policy::Policy;
use crate::report;

/// Episodes run side by side in one batch; bounded so the buffered trajectory of a batch stays small.
pub const EVAL_BATCH: usize = 64;

/// Receives finished `trajectory.jsonl` bytes.
pub type TrajectorySink<'a> = &'a mut dyn FnMut(&[u8]);

/// Runs `episodes` episodes with seeds `seed, seed + 1, ...`. With `traj`, every slot's state of
/// every episode is appended as a `trajectory.jsonl` line, grouped by episode.
pub fn run_episodes(
    cfg: &Config,
    policy: &mut dyn Policy,
    episodes: usize,
    seed: u64,
    mut traj: Option<TrajectorySink<'_>>,
) -> Vec<EpisodeMetrics> {
    let mut out = Vec::with_capacity(episodes);
    let mut start = 0;
    while start < episodes {
        let e_count = (episodes - start).min(EVAL_BATCH);
        let seeds: Vec<u64> = (0..e_count).map(|e| seed + (start + e) as u64).collect();
        let mut env = EnvBatch::new(cfg, e_count);
        env.reset(&seeds);
        policy.reset(&env);
        let mut actions = vec![0f32; e_count * env.n() * 2];
        let mut lines: Vec<Vec<u8>> = vec![Vec::new(); if traj.is_some() { e_count } else { 0 }];
        for _ in 0..cfg.env.slots {
            policy.act(&env, &mut actions);
            env.step(&actions);
            for (e, buf) in lines.iter_mut().enumerate() {
                report::trajectory_line(&env, e, start + e, buf);
            }
        }
        if let Some(w) = traj.as_mut() {
            for buf in &lines {
                w(buf);
            }
        }
        out.extend((0..e_count).map(|e| env.metrics(e)));
        start += e_count;
    }
    out
}
