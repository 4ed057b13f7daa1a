//! `acs-first` (Fig. 9a), as the paper describes it: each UAV flies at cruise speed straight to the
//! nearest PoI within `r_comm` that is not covered in the current slot; with none in view, to the
//! nearest PoI with the lowest `c_k(t)`. No coordination: UAVs may chase the same PoI.

use super::{fly_towards, Policy};
use crate::env::EnvBatch;
use rayon::prelude::*;

/// The greedy coverage-first expert.
pub struct AcsFirst;

impl Policy for AcsFirst {
    fn name(&self) -> &str {
        "acs-first"
    }

    fn reset(&mut self, _env: &EnvBatch) {}

    fn act(&mut self, env: &EnvBatch, actions: &mut [f32]) {
        let (n, k) = (env.n(), env.k());
        let p = &env.p;
        let cruise = p.cfg.baseline.cruise_speed;
        let rc2 = p.r_comm2;
        actions
            .par_chunks_mut(n * 2)
            .enumerate()
            .for_each(|(e, act)| {
                let px = &env.poi_x[e * k..(e + 1) * k];
                let py = &env.poi_y[e * k..(e + 1) * k];
                let ntk = &env.n_tk[e * k..(e + 1) * k];
                let cov = &env.cov_count[e * k..(e + 1) * k];
                for i in 0..n {
                    let (x, y) = (env.x[e * n + i], env.y[e * n + i]);
                    // Nearest uncovered PoI in view.
                    let mut best = usize::MAX;
                    let mut best_d = f32::INFINITY;
                    for kk in 0..k {
                        let dx = px[kk] - x;
                        let dy = py[kk] - y;
                        let d2 = dx * dx + dy * dy;
                        if ntk[kk] == 0 && d2 <= rc2 && d2 < best_d {
                            best = kk;
                            best_d = d2;
                        }
                    }
                    if best == usize::MAX {
                        // None in view: lowest coverage count, nearest among those.
                        let mut best_c = u32::MAX;
                        for kk in 0..k {
                            let dx = px[kk] - x;
                            let dy = py[kk] - y;
                            let d2 = dx * dx + dy * dy;
                            if cov[kk] < best_c || (cov[kk] == best_c && d2 < best_d) {
                                best = kk;
                                best_c = cov[kk];
                                best_d = d2;
                            }
                        }
                    }
                    let (v, w) = fly_towards(x, y, px[best], py[best], cruise, p.dt_fly);
                    let (a0, a1) = p.encode_action(v, w);
                    act[2 * i] = a0;
                    act[2 * i + 1] = a1;
                }
            });
    }
}
