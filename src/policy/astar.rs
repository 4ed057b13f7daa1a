//! `astar` (the paper's A-Star baseline): per slot and UAV, a best-first search over a discretised
//! action set (`astar_headings` headings x `astar_speeds`, plus hover) up to `astar_depth` slots,
//! the eq. 8 reward of the planned UAV as the value that guides the search, at most
//! `astar_budget` node expansions. UAVs are planned in turn: the ones already planned fly their
//! chosen first action, the others hover; beyond the first slot every other UAV hovers.
//!
//! The search simulates ahead with the environment's own `step_env` on single-env scratch
//! batches, so the planner can never disagree with the physics.

use super::Policy;
use crate::env::EnvBatch;
use rayon::prelude::*;

/// Scratch batches of one env's planner (root, expansion state, child).
struct Scratch {
    root: EnvBatch,
    work: EnvBatch,
    child: EnvBatch,
    acts: Vec<f32>,
}

/// Best-first planner.
#[derive(Default)]
pub struct AStar {
    /// Discrete action set in network space.
    actions: Vec<(f32, f32)>,
    scratch: Vec<Scratch>,
}

struct Node {
    value: f32,
    seq: [u16; 4],
    len: usize,
}

impl Policy for AStar {
    fn name(&self) -> &str {
        "astar"
    }

    fn reset(&mut self, env: &EnvBatch) {
        let b = &env.p.cfg.baseline;
        let p = &env.p;
        self.actions = vec![p.encode_action(0.0, 0.0)];
        for &s in &b.astar_speeds {
            for h in 0..b.astar_headings {
                let w = -std::f32::consts::PI
                    + std::f32::consts::TAU * h as f32 / b.astar_headings as f32;
                self.actions.push(p.encode_action(s, w));
            }
        }
        let cfg = &env.p.cfg;
        let n = env.n();
        self.scratch = (0..env.envs)
            .map(|_| Scratch {
                root: EnvBatch::new(cfg, 1),
                work: EnvBatch::new(cfg, 1),
                child: EnvBatch::new(cfg, 1),
                acts: vec![0.0; n * 2],
            })
            .collect();
    }

    fn act(&mut self, env: &EnvBatch, actions: &mut [f32]) {
        let n = env.n();
        let cfg = &env.p.cfg.baseline;
        let (depth, budget) = (cfg.astar_depth as usize, cfg.astar_budget as usize);
        let aset = &self.actions;
        let hover = aset[0];
        actions
            .par_chunks_mut(n * 2)
            .zip(self.scratch.par_iter_mut())
            .enumerate()
            .for_each(|(e, (out, sc))| {
                sc.root.copy_env_from(0, env, e);
                for i in 0..n {
                    out[2 * i] = hover.0;
                    out[2 * i + 1] = hover.1;
                }
                for i in 0..n {
                    let best = plan_one(sc, aset, out, i, depth, budget);
                    out[2 * i] = aset[best].0;
                    out[2 * i + 1] = aset[best].1;
                }
            });
    }
}

/// Best-first search for UAV `i`; returns the index of its first action.
fn plan_one(
    sc: &mut Scratch,
    aset: &[(f32, f32)],
    first: &[f32],
    i: usize,
    depth: usize,
    budget: usize,
) -> usize {
    let hover = aset[0];
    let mut open: Vec<Node> = vec![Node {
        value: 0.0,
        seq: [0; 4],
        len: 0,
    }];
    let mut best: Option<(f32, u16)> = None;
    let mut expansions = 0;
    while expansions < budget && !open.is_empty() {
        // Pop the highest value (ties: the earliest pushed), linear scan: `open` stays small.
        let mut bi = 0;
        for (j, nd) in open.iter().enumerate() {
            if nd.value > open[bi].value {
                bi = j;
            }
        }
        let node = open.remove(bi);
        if node.len == depth {
            if best.is_none_or(|(v, _)| node.value > v) {
                best = Some((node.value, node.seq[0]));
            }
            continue;
        }
        expansions += 1;
        // Rebuild the node's state from the root along its action sequence.
        sc.work.copy_env_from(0, &sc.root, 0);
        for d in 0..node.len {
            set_actions(&mut sc.acts, first, hover, i, d, aset[node.seq[d] as usize]);
            sc.work.step(&sc.acts);
        }
        for (ai, &a) in aset.iter().enumerate() {
            sc.child.copy_env_from(0, &sc.work, 0);
            set_actions(&mut sc.acts, first, hover, i, node.len, a);
            sc.child.step(&sc.acts);
            let mut seq = node.seq;
            seq[node.len] = ai as u16;
            open.push(Node {
                value: node.value + sc.child.reward[i],
                seq,
                len: node.len + 1,
            });
        }
    }
    // Budget spent before a full-depth leaf was popped: take the best open node's first action.
    for nd in &open {
        if nd.len > 0 && best.is_none_or(|(v, _)| nd.value > v) {
            best = Some((nd.value, nd.seq[0]));
        }
    }
    best.map(|(_, a)| a as usize).unwrap_or(0)
}

/// Actions of a simulated slot `d`: UAV `i` plays `a`; at `d == 0` the others play `first`
/// (planned ones their choice, the rest hover), later they hover.
fn set_actions(
    acts: &mut [f32],
    first: &[f32],
    hover: (f32, f32),
    i: usize,
    d: usize,
    a: (f32, f32),
) {
    let n = acts.len() / 2;
    for j in 0..n {
        let (a0, a1) = if j == i {
            a
        } else if d == 0 {
            (first[2 * j], first[2 * j + 1])
        } else {
            hover
        };
        acts[2 * j] = a0;
        acts[2 * j + 1] = a1;
    }
}
