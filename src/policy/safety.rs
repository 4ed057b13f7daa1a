//! The connectivity safety layer (DESIGN.md section 4): a per-UAV correction of a policy's
//! action that keeps each UAV within reach of a neighbour, decided from that UAV's own
//! observation only (its position and the neighbours it sees within `r_comm`).
//!
//! The rule, for an alive UAV that sees at least one neighbour: predict its own position after
//! the proposed move (clamped to the area, exactly as the environment moves it); if its nearest
//! visible neighbour, at that neighbour's current position, would be farther than
//! `r_comm - margin`, replace the move by the candidate (hover, 16 headings x {10, 25} m/s, or
//! straight toward that neighbour) whose predicted position is nearest the proposed one among
//! those that keep the bound; when none keeps it, the candidate that ends nearest the
//! neighbour. The margin is `margin_slots` times one slot's longest move (`v_max * dt_fly`,
//! 125 m on the paper's scenario): each UAV knows its own move exactly, and a neighbour moves at
//! most that far in the same slot, so with `margin_slots = 1` a link kept before the slot is
//! kept after it. A UAV that sees no neighbour has nobody to steer back to and is left alone.
//!
//! It is a switch of the policy, not of the environment: `eval --safety on`, recorded in a
//! trained actor's checkpoint metadata (`safety_margin_slots`) when `train.safety` is on,
//! and applied by `eval`, `sweep` and the trainer's own evaluations from there.

use super::Policy;
use crate::env::{EnvBatch, Params};

/// Candidate headings of a correction (evenly spaced from 0).
const HEADINGS: usize = 16;
/// Candidate speeds of a correction besides hover, in m/s (the paper's v_max is 25).
const SPEEDS: [f32; 2] = [10.0, 25.0];

/// The layer's one parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyLayer {
    /// The margin kept below `r_comm`, in slots' longest moves (`v_max * dt_fly`).
    pub margin_slots: f32,
}

impl Default for SafetyLayer {
    fn default() -> Self {
        Self { margin_slots: 1.0 }
    }
}

/// One UAV's view: its position, and the current positions of the neighbours it sees.
pub struct UavView<'a> {
    pub x: f32,
    pub y: f32,
    pub nbrs: &'a [[f32; 2]],
}

impl SafetyLayer {
    /// The margin in metres on the scenario of `p`.
    pub fn margin_m(&self, p: &Params) -> f32 {
        self.margin_slots * p.v_max * p.dt_fly
    }

    /// The corrected network action of one UAV, or `None` when the proposed one `a` keeps the
    /// bound (or there is no neighbour to keep).
    pub fn correct(&self, p: &Params, u: &UavView, a: [f32; 2]) -> Option<[f32; 2]> {
        if u.nbrs.is_empty() {
            return None;
        }
        let bound = (p.r_comm2.sqrt() - self.margin_m(p)).max(0.0);
        let bound2 = bound * bound;
        let land = |v: f32, w: f32| {
            let nx = (u.x + v * p.dt_fly * w.cos()).clamp(0.0, p.side);
            let ny = (u.y + v * p.dt_fly * w.sin()).clamp(0.0, p.side);
            (nx, ny)
        };
        // Squared distance to the nearest visible neighbour, and which one it is.
        let nearest = |x: f32, y: f32| {
            let mut best = (f32::INFINITY, 0usize);
            for (j, q) in u.nbrs.iter().enumerate() {
                let d2 = (x - q[0]) * (x - q[0]) + (y - q[1]) * (y - q[1]);
                if d2 < best.0 {
                    best = (d2, j);
                }
            }
            best
        };
        let (v0, w0) = p.decode_action(a[0], a[1]);
        let (px, py) = land(v0, w0);
        if nearest(px, py).0 <= bound2 {
            return None;
        }
        // The neighbour to stay with: the nearest one now.
        let q = u.nbrs[nearest(u.x, u.y).1];
        let (vt, wt) = super::fly_towards(u.x, u.y, q[0], q[1], p.v_max, p.dt_fly);
        let mut cands: Vec<(f32, f32)> = Vec::with_capacity(2 + HEADINGS * SPEEDS.len());
        cands.push((0.0, 0.0));
        cands.push((vt, wt));
        for h in 0..HEADINGS {
            let w = -std::f32::consts::PI + h as f32 * std::f32::consts::TAU / HEADINGS as f32;
            for &v in &SPEEDS {
                cands.push((v.min(p.v_max), w));
            }
        }
        // (keeps the bound, distance from the proposed landing point or to the neighbour)
        let mut best: Option<(bool, f32, (f32, f32))> = None;
        for &(v, w) in &cands {
            let (cx, cy) = land(v, w);
            let keeps = nearest(cx, cy).0 <= bound2;
            let score = if keeps {
                (cx - px) * (cx - px) + (cy - py) * (cy - py)
            } else {
                (cx - q[0]) * (cx - q[0]) + (cy - q[1]) * (cy - q[1])
            };
            let better = match best {
                None => true,
                Some((bk, bs, _)) => (keeps && !bk) || (keeps == bk && score < bs),
            };
            if better {
                best = Some((keeps, score, (v, w)));
            }
        }
        let (_, _, (v, w)) = best?;
        let (a0, a1) = p.encode_action(v, w);
        Some([a0, a1])
    }

    /// Corrects the actions `[E, N, 2]` of every alive UAV of `env` in place, each from its own
    /// view (neighbours alive and within `r_comm`, the observation's rule); returns how many
    /// UAV actions it changed.
    pub fn apply(&self, env: &EnvBatch, actions: &mut [f32]) -> u64 {
        let (n, p) = (env.n(), &env.p);
        let mut changed = 0;
        let mut nbrs: Vec<[f32; 2]> = Vec::with_capacity(n);
        for e in 0..env.envs {
            let o = e * n;
            for i in 0..n {
                if env.energy[o + i] <= 0.0 {
                    continue;
                }
                let (x, y) = (env.x[o + i], env.y[o + i]);
                nbrs.clear();
                for j in (0..n).filter(|&j| j != i && env.energy[o + j] > 0.0) {
                    let (dx, dy) = (env.x[o + j] - x, env.y[o + j] - y);
                    if dx * dx + dy * dy <= p.r_comm2 {
                        nbrs.push([env.x[o + j], env.y[o + j]]);
                    }
                }
                let a = &mut actions[2 * (o + i)..2 * (o + i) + 2];
                let view = UavView { x, y, nbrs: &nbrs };
                if let Some(c) = self.correct(p, &view, [a[0], a[1]]) {
                    a.copy_from_slice(&c);
                    changed += 1;
                }
            }
        }
        changed
    }
}

/// A policy with the safety layer after it; counts the actions it changed.
pub struct Shielded {
    inner: Box<dyn Policy>,
    layer: SafetyLayer,
    name: String,
    interventions: u64,
}

impl Shielded {
    pub fn new(inner: Box<dyn Policy>, layer: SafetyLayer) -> Self {
        let name = format!("{}+safety", inner.name());
        Self {
            inner,
            layer,
            name,
            interventions: 0,
        }
    }
}

impl Policy for Shielded {
    fn name(&self) -> &str {
        &self.name
    }
    fn reset(&mut self, env: &EnvBatch) {
        self.inner.reset(env);
    }
    fn act(&mut self, env: &EnvBatch, actions: &mut [f32]) {
        self.inner.act(env, actions);
        self.interventions += self.layer.apply(env, actions);
    }
    fn interventions(&self) -> Option<u64> {
        Some(self.interventions)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    fn params() -> Params {
        Params::new(&Config::default())
    }

    /// A UAV at (500, 500) that sees `nbrs`.
    fn at(nbrs: &[[f32; 2]]) -> UavView<'_> {
        UavView {
            x: 500.0,
            y: 500.0,
            nbrs,
        }
    }

    #[test]
    fn a_move_that_keeps_the_bound_is_left_alone() {
        let p = params();
        let layer = SafetyLayer::default();
        // r_comm 500, margin 125: the bound is 375 m. A neighbour 200 m east; hovering keeps it.
        let nbrs = [[700.0, 500.0]];
        let u = at(&nbrs);
        assert_eq!(layer.correct(&p, &u, [-1.0, 0.0]), None);
        // Full speed west lands 125 m west: 325 m from the neighbour, within 375.
        assert_eq!(layer.correct(&p, &u, [1.0, -1.0]), None);
    }

    #[test]
    fn a_move_past_the_bound_is_replaced_by_the_nearest_safe_one() {
        let p = params();
        let layer = SafetyLayer::default();
        // Neighbour 300 m east. Full speed west lands at 425 m > 375: corrected.
        let nbrs = [[800.0, 500.0]];
        let u = at(&nbrs);
        let c = layer.correct(&p, &u, [1.0, -1.0]).expect("corrected");
        let (v, w) = p.decode_action(c[0], c[1]);
        let (cx, cy) = (500.0 + v * 5.0 * w.cos(), 500.0 + v * 5.0 * w.sin());
        let d = ((cx - 800.0).powi(2) + (cy - 500.0).powi(2)).sqrt();
        assert!(d <= 375.0 + 1e-3, "lands {d} m from the neighbour");
        // Of the candidates that keep the bound, the nearest to the proposed landing point
        // (375, 500) is 10 m/s due west (450, 500), 350 m from the neighbour.
        assert!(
            (cx - 450.0).abs() < 1e-2 && (cy - 500.0).abs() < 1e-2,
            "{cx} {cy}"
        );
    }

    #[test]
    fn a_uav_beyond_the_bound_heads_back_and_one_alone_is_left_alone() {
        let p = params();
        let layer = SafetyLayer::default();
        // 450 m from its only neighbour: hover does not keep 375, flying toward it does.
        let nbrs = [[950.0, 500.0]];
        let u = at(&nbrs);
        let c = layer.correct(&p, &u, [-1.0, 0.0]).expect("corrected");
        let (v, w) = p.decode_action(c[0], c[1]);
        let cx = 500.0 + v * 5.0 * w.cos();
        assert!(950.0 - cx <= 375.0 + 1e-3, "{cx}");
        let alone = at(&[]);
        assert_eq!(layer.correct(&p, &alone, [1.0, 0.0]), None);
    }

    #[test]
    fn with_the_layer_no_baseline_loses_a_link() {
        // The bound holds by induction from a start where every UAV is within the bound of a
        // neighbour (the access-point square, 100 m): no lost link in any slot.
        let cfg = Config::default();
        for name in ["acs-first", "f-first", "random"] {
            let mut pol = Shielded::new(
                super::super::baseline(name).unwrap(),
                SafetyLayer::default(),
            );
            // The episode loop of `eval`, written out (policy sits below eval).
            let mut env = EnvBatch::new(&cfg, 4);
            env.reset(&[7, 8, 9, 10]);
            pol.reset(&env);
            let mut actions = vec![0f32; 4 * env.n() * 2];
            for _ in 0..cfg.env.slots {
                pol.act(&env, &mut actions);
                env.step(&actions);
            }
            let lost: u32 = (0..4).map(|e| env.metrics(e).lost).sum();
            assert_eq!(lost, 0, "{name}: {lost} lost UAV-slots");
            assert!(
                pol.interventions().unwrap() > 0,
                "{name}: the layer never acted"
            );
        }
    }
}
