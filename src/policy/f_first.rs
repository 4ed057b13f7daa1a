//! `f-first` (Fig. 9d): a fixed sweep for the regular grid. The quarter disc around the access
//! point (0, 0) is split into N equal angular sectors; UAV i sweeps sector i in arcs of growing
//! radius (boustrophedon: out along one arc, back along the next) at cruise speed, then retraces
//! the path inwards, and so on until the episode ends.

use super::{fly_towards, Policy};
use crate::env::EnvBatch;

/// Waypoint spacing along an arc: below one slot's flight at cruise speed (50 m), so the UAV
/// follows the arc rather than its chords.
const WAYPOINT_SPACING_M: f32 = 40.0;

/// Distance kept from the area's border by every waypoint.
const BORDER_INSET_M: f32 = 1.0;

/// The fixed-sweep expert.
#[derive(Default)]
pub struct FFirst {
    /// Waypoints of each UAV's sector (the same for every env).
    paths: Vec<Vec<(f32, f32)>>,
    /// `[E, N]` index of the current waypoint and direction (+1 outwards, -1 back).
    cursor: Vec<(usize, i32)>,
}

/// The arcs of a sweep: radii `(a + 0.5) arc_step` for `a` in `0..arcs`, out to one half-step
/// past the area's far corner. Counted in integers, so the loop ends whatever the step (an `r +=
/// arc_step` in f32 stops growing once the step is below half an ulp of `r`, and spun).
pub fn arcs(side: f32, arc_step: f32) -> u64 {
    let r_max = side as f64 * std::f64::consts::SQRT_2;
    // (a + 0.5) step <= r_max + 0.5 step  <=>  a <= r_max / step.
    (r_max / arc_step as f64).floor().min(u64::MAX as f64 / 2.0) as u64 + 1
}

/// An upper bound on the waypoints of sector `i` of `n` ([`sector_path`]), computed without
/// building them: the memory budget checks it before the paths are made.
pub fn waypoints_bound(n: usize, side: f32, arc_step: f32) -> u64 {
    let arcs = arcs(side, arc_step);
    let r_max = side as f64 * std::f64::consts::SQRT_2;
    // Each arc has at most ceil(r (pi / 2) / n / spacing) + 1 points, r at most r_max.
    let per_arc =
        (r_max * std::f64::consts::FRAC_PI_2 / n.max(1) as f64 / WAYPOINT_SPACING_M as f64)
            .ceil()
            .min(u64::MAX as f64 / 4.0) as u64
            + 2;
    arcs.saturating_mul(per_arc)
}

/// The sweep path of sector `i` of `n` over an area of side `side`.
pub fn sector_path(i: usize, n: usize, side: f32, arc_step: f32) -> Vec<(f32, f32)> {
    let quarter = std::f32::consts::FRAC_PI_2;
    let lo = quarter * i as f32 / n as f32;
    let hi = quarter * (i + 1) as f32 / n as f32;
    let r_max = side * std::f32::consts::SQRT_2;
    let mut path = Vec::new();
    let mut outward = true;
    for a in 0..arcs(side, arc_step) {
        let r = (a as f32 + 0.5) * arc_step;
        // Past the far corner no point of an arc lies in the area: its subdivision is bounded
        // by the corner's (a huge step would otherwise ask for ~r / spacing points).
        let steps = ((r.min(r_max) * (hi - lo)) / WAYPOINT_SPACING_M)
            .ceil()
            .max(1.0) as usize;
        for s in 0..=steps {
            let f = s as f32 / steps as f32;
            let th = if outward {
                lo + f * (hi - lo)
            } else {
                hi - f * (hi - lo)
            };
            let (x, y) = (r * th.cos(), r * th.sin());
            // Parts of the far arcs lie outside the square: skip them, do not clamp onto the edge.
            if (0.0..=side).contains(&x) && (0.0..=side).contains(&y) {
                // Keep 1 m off the border: a sector edge on an axis (y = 0) would otherwise end on
                // it, and f32 rounding of the flight would count as leaving the area.
                path.push((
                    x.clamp(BORDER_INSET_M, side - BORDER_INSET_M),
                    y.clamp(BORDER_INSET_M, side - BORDER_INSET_M),
                ));
            }
        }
        outward = !outward;
    }
    if path.is_empty() {
        path.push((0.0, 0.0));
    }
    path
}

impl Policy for FFirst {
    fn name(&self) -> &str {
        "f-first"
    }

    fn reset(&mut self, env: &EnvBatch) {
        let n = env.n();
        let step = env.p.cfg.baseline.sweep_arc_step_m;
        self.paths = (0..n)
            .map(|i| sector_path(i, n, env.p.side, step))
            .collect();
        self.cursor = vec![(0, 1); env.envs * n];
    }

    fn act(&mut self, env: &EnvBatch, actions: &mut [f32]) {
        let n = env.n();
        let p = &env.p;
        let cruise = p.cfg.baseline.cruise_speed;
        for e in 0..env.envs {
            for i in 0..n {
                let b = e * n + i;
                let path = &self.paths[i];
                let (x, y) = (env.x[b], env.y[b]);
                let (mut idx, mut dir) = self.cursor[b];
                let (wx, wy) = path[idx];
                if (wx - x).hypot(wy - y) < 1.0 && path.len() > 1 {
                    if (dir > 0 && idx + 1 == path.len()) || (dir < 0 && idx == 0) {
                        dir = -dir;
                    }
                    idx = (idx as i64 + dir as i64) as usize;
                }
                self.cursor[b] = (idx, dir);
                let (wx, wy) = path[idx];
                let (v, w) = fly_towards(x, y, wx, wy, cruise, p.dt_fly);
                let (a0, a1) = p.encode_action(v, w);
                actions[2 * b] = a0;
                actions[2 * b + 1] = a1;
            }
        }
    }
}
