//! Running statistics shared by the learners: [`RunningStat`] (PPO's value normalisation) and
//! [`RewardScale`], the reward scaling every algorithm can use (`train.reward_scaling`; CleanRL's
//! `NormalizeReward`, Engstrom et al. 2020): each agent's discounted return `G = gamma G + r` is
//! tracked through the rollouts, and the learners see `r / std(G)`. The environment, the logs and
//! the evaluation keep the raw eq. 8 reward; the statistic travels in checkpoints (resume).
//! [`ObsNorm`] is the running observation normalisation (`train.obs_norm`), folded into the
//! networks' input linears by [`ObsFold`].

use crate::env::{ObsBatch, POI_FEAT, UAV_FEAT};
use crate::nn::{Arch, Net};
use std::ops::Range;

/// Running mean and variance of a scalar stream, merged batch by batch (Chan et al.; CleanRL's
/// `RunningMeanStd`). `count == 0` means "no data yet": the identity transform.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunningStat {
    pub mean: f64,
    pub var: f64,
    pub count: f64,
}

impl Default for RunningStat {
    fn default() -> Self {
        Self {
            mean: 0.0,
            var: 1.0,
            count: 0.0,
        }
    }
}

impl RunningStat {
    /// Merges the batch `xs` into the statistics.
    pub fn update(&mut self, xs: &[f32]) {
        if xs.is_empty() {
            return;
        }
        let n = xs.len() as f64;
        let m = xs.iter().map(|&x| x as f64).sum::<f64>() / n;
        let v = xs.iter().map(|&x| (x as f64 - m).powi(2)).sum::<f64>() / n;
        if self.count == 0.0 {
            (self.mean, self.var, self.count) = (m, v, n);
            return;
        }
        let tot = self.count + n;
        let d = m - self.mean;
        let m2 = self.var * self.count + v * n + d * d * self.count * n / tot;
        self.mean += d * n / tot;
        self.var = m2 / tot;
        self.count = tot;
    }

    /// Standard deviation (floored, so a constant stream does not divide by zero).
    pub fn std(&self) -> f64 {
        if self.count == 0.0 {
            1.0
        } else {
            self.var.sqrt().max(1e-4)
        }
    }

    /// The mean (0 before any data).
    pub fn center(&self) -> f64 {
        if self.count == 0.0 {
            0.0
        } else {
            self.mean
        }
    }

    /// `(x - mean) / std`.
    pub fn normalize(&self, x: f32) -> f32 {
        if self.count == 0.0 {
            x
        } else {
            ((x as f64 - self.mean) / self.std()) as f32
        }
    }

    /// `x std + mean`.
    pub fn denormalize(&self, x: f32) -> f32 {
        if self.count == 0.0 {
            x
        } else {
            (x as f64 * self.std() + self.mean) as f32
        }
    }

    /// The three numbers as stored in checkpoints' trainer state (`[mean, var, count]`).
    pub fn to_f64s(self) -> [f64; 3] {
        [self.mean, self.var, self.count]
    }

    /// Reads [`RunningStat::to_f64s`]'s layout; `None` unless three finite numbers with
    /// `var >= 0` and `count >= 0`.
    pub fn from_f64s(v: &[f64]) -> Option<Self> {
        match *v {
            [mean, var, count]
                if mean.is_finite()
                    && var.is_finite()
                    && count.is_finite()
                    && var >= 0.0
                    && count >= 0.0 =>
            {
                Some(Self { mean, var, count })
            }
            _ => None,
        }
    }
}

/// Reward scaling: the running standard deviation of the agents' discounted returns.
#[derive(Debug, Clone, PartialEq)]
pub struct RewardScale {
    pub gamma: f64,
    /// Statistics of `G` over every agent-slot seen.
    pub stat: RunningStat,
    /// Each agent's running discounted return, `[envs * N]`; reset at episode ends.
    ret: Vec<f64>,
}

impl RewardScale {
    pub fn new(gamma: f64) -> Self {
        Self {
            gamma,
            stat: RunningStat::default(),
            ret: Vec::new(),
        }
    }

    /// Feeds one slot of rewards (`[envs * N]`, the same agent order every slot); `done` ends
    /// the episode of every env (the batches play in lock-step).
    pub fn observe(&mut self, rewards: &[f32], done: bool) {
        if self.ret.len() != rewards.len() {
            self.ret = vec![0.0; rewards.len()];
        }
        let mut g = Vec::with_capacity(rewards.len());
        for (acc, &r) in self.ret.iter_mut().zip(rewards) {
            *acc = self.gamma * *acc + r as f64;
            g.push(*acc as f32);
        }
        self.stat.update(&g);
        if done {
            self.ret.iter_mut().for_each(|x| *x = 0.0);
        }
    }

    /// The factor the learners multiply rewards by: `1 / std(G)` (1 before any data).
    pub fn factor(&self) -> f32 {
        if self.stat.count == 0.0 {
            1.0
        } else {
            (1.0 / (self.stat.var + 1e-8).sqrt()) as f32
        }
    }

    /// Forgets the per-agent returns (a new run of episodes starts at a boundary).
    pub fn reset_returns(&mut self) {
        self.ret.clear();
    }
}

/// Floor of a feature's standard deviation in [`ObsNorm`]: the features are in `[0, 1]` by
/// construction, and a feature nearly constant in the data so far (a battery at the start of
/// the run) must not turn its weights into 1/std-sized ones.
pub const OBS_STD_FLOOR: f64 = 1e-2;

/// Running observation normalisation (`train.obs_norm`; CleanRL's `NormalizeObservation`):
/// per-feature running mean and std of the three entity kinds of the observation (the agent's
/// own features, its visible neighbours', its visible PoIs'; masked entities are not counted).
/// The networks compute on `(x - mean) / std`. The normalisation is folded into each network's
/// input linears ([`ObsFold`]), so every saved actor, the device passes, `eval` and the Python
/// bindings read raw observations unchanged: the statistics are frozen into the weights.
#[derive(Debug, Clone, PartialEq)]
pub struct ObsNorm {
    /// `[UAV_FEAT self | UAV_FEAT neighbour | POI_FEAT PoI]` statistics.
    pub stats: Vec<RunningStat>,
}

/// Statistics of [`ObsNorm`]: `self`, `neighbour`, `PoI` feature offsets.
const OBS_GROUPS: [usize; 3] = [0, UAV_FEAT, 2 * UAV_FEAT];
/// Number of normalised features.
pub const OBS_STATS: usize = 2 * UAV_FEAT + POI_FEAT;

impl Default for ObsNorm {
    fn default() -> Self {
        Self {
            stats: vec![RunningStat::default(); OBS_STATS],
        }
    }
}

impl ObsNorm {
    /// Merges every valid entity of `obs` into the statistics.
    pub fn observe(&mut self, obs: &ObsBatch) {
        let b = obs.envs * obs.n;
        let m = crate::env::nbr_slots(obs.n);
        let mut cols: Vec<Vec<f32>> = vec![Vec::new(); OBS_STATS];
        for a in 0..b {
            for f in 0..UAV_FEAT {
                cols[OBS_GROUPS[0] + f].push(obs.self_feat[a * UAV_FEAT + f]);
            }
            for j in 0..m {
                if obs.nbr_mask[a * m + j] > 0.5 {
                    let e = &obs.nbr_feat[(a * m + j) * UAV_FEAT..(a * m + j + 1) * UAV_FEAT];
                    for (f, &x) in e.iter().enumerate() {
                        cols[OBS_GROUPS[1] + f].push(x);
                    }
                }
            }
            let env = a / obs.n;
            for j in 0..obs.k {
                if obs.poi_mask[a * obs.k + j] > 0.5 {
                    let at = (env * obs.k + j) * POI_FEAT;
                    for (f, &x) in obs.poi_feat[at..at + POI_FEAT].iter().enumerate() {
                        cols[OBS_GROUPS[2] + f].push(x);
                    }
                }
            }
        }
        for (s, c) in self.stats.iter_mut().zip(&cols) {
            s.update(c);
        }
    }

    /// `(mean, std)` of feature `f` (identity before any data; std floored at
    /// [`OBS_STD_FLOOR`]).
    fn mean_std(&self, f: usize) -> (f32, f32) {
        let s = &self.stats[f];
        if s.count == 0.0 {
            (0.0, 1.0)
        } else {
            (s.mean as f32, s.var.sqrt().max(OBS_STD_FLOOR) as f32)
        }
    }

    /// The mean over the features of their (floored) std: one number for the logs.
    pub fn mean_std_all(&self) -> f32 {
        (0..OBS_STATS).map(|f| self.mean_std(f).1).sum::<f32>() / OBS_STATS as f32
    }

    /// The statistics as stored in a checkpoint's trainer state.
    pub fn to_f64s(&self) -> Vec<[f64; 3]> {
        self.stats.iter().map(|s| s.to_f64s()).collect()
    }

    /// Reads [`ObsNorm::to_f64s`]'s layout; `None` unless [`OBS_STATS`] valid entries.
    pub fn from_f64s(v: &[[f64; 3]]) -> Option<Self> {
        if v.len() != OBS_STATS {
            return None;
        }
        let stats = v
            .iter()
            .map(|x| RunningStat::from_f64s(x))
            .collect::<Option<Vec<_>>>()?;
        Some(Self { stats })
    }
}

/// One input linear of a network and the feature each input column reads.
#[derive(Debug, Clone, PartialEq)]
struct FoldLayer {
    w: Range<usize>,
    b: Range<usize>,
    inp: usize,
    mean: Vec<f32>,
    std: Vec<f32>,
}

/// [`ObsNorm`] folded into a network's input linears. With `theta` the parameters that read
/// normalised inputs, the network's own parameters `p` (reading raw inputs) are
/// `W = theta_W / std` (per input column) and `b = theta_b - W mean`, the same function. The
/// attention keys and values read the entity features through linears too; a key bias cancels
/// in the softmax and the weights of a softmax sum to 1, so the fold is exact there as well
/// (an empty attention outputs 0 either way).
///
/// `p` is what every saved actor, rollout and `eval` reads. The learner's passes of a
/// transformer instead compute the normalisation explicitly ([`ObsFold::explicit`]): they read
/// [`ObsFold::normalize_obs`]'s `(x - mean) / std` at `theta` and give `d/dtheta` directly.
/// Some features are nearly constant in the data (a neighbour's battery: mean 0.998, std at
/// the floor 0.01), and on raw inputs their gradient is a small difference of O(mean) terms
/// (the bias's share `db mean` in [`ObsFold::grads_to_theta`], the softmax's in an attention
/// key), whose rounding `1 / std` then magnifies: measured against an f64 reference, the
/// raw-input route's `d/dtheta` of `enc.uav.k.weight` was 1.1e-5 (actor) / 5.9e-5 (critic) of
/// its largest entry off, the explicit one 3.7e-7 / 6.9e-7 (`tests/learn_gpu_matches_cpu.rs`,
/// `obs_norm_passes_match_an_f64_reference`).
#[derive(Debug, Clone, PartialEq)]
pub struct ObsFold {
    layers: Vec<FoldLayer>,
    /// `(mean, std)` of each of the [`OBS_STATS`] features, as folded.
    feat: Vec<(f32, f32)>,
    /// Whether the learner's passes read normalised observations at `theta` (transformer). The
    /// mlp zeroes masked entities in raw units before its first linear, which normalised inputs
    /// would not reproduce, so its passes keep reading raw observations at `p`.
    pub explicit: bool,
}

impl ObsFold {
    /// The fold of `norm` into `net` (transformer: `enc.q`, `enc.self`, `enc.{uav,poi}.{k,v}`;
    /// mlp: `enc.fc`, whose columns are self, neighbour slots, PoI slots).
    pub fn new(net: &Net, norm: &ObsNorm) -> Result<Self, String> {
        let pre = &net.prefix;
        let m = net.cfg.nbr_slots();
        // (linear, first feature of its group); `None`: the mlp's flat observation.
        let names: Vec<(&str, Option<usize>)> = match net.cfg.arch {
            Arch::Transformer => vec![
                ("enc.q", Some(OBS_GROUPS[0])),
                ("enc.self", Some(OBS_GROUPS[0])),
                ("enc.uav.k", Some(OBS_GROUPS[1])),
                ("enc.uav.v", Some(OBS_GROUPS[1])),
                ("enc.poi.k", Some(OBS_GROUPS[2])),
                ("enc.poi.v", Some(OBS_GROUPS[2])),
            ],
            Arch::Mlp => vec![("enc.fc", None)],
        };
        // The feature input column `c` reads; `None`: a neighbour's action (a Q critic with
        // `nbr_actions`), already in [-1, 1] and left as it is.
        let nd = net.cfg.nbr_dim();
        let feat = |group: Option<usize>, c: usize| match group {
            Some(g) if g == OBS_GROUPS[1] && c >= UAV_FEAT => None,
            Some(g) => Some(g + c),
            None if c < UAV_FEAT => Some(c),
            None if c < UAV_FEAT + nd * m => {
                let f = (c - UAV_FEAT) % nd;
                (f < UAV_FEAT).then_some(OBS_GROUPS[1] + f)
            }
            None => Some(OBS_GROUPS[2] + (c - UAV_FEAT - nd * m) % POI_FEAT),
        };
        let mut layers = Vec::new();
        for (name, group) in names {
            let get = |suffix: &str| {
                net.table
                    .get(&format!("{pre}.{name}.{suffix}"))
                    .map(|e| e.range())
                    .ok_or_else(|| format!("network has no `{pre}.{name}.{suffix}`"))
            };
            let (w, b) = (get("weight")?, get("bias")?);
            let out = b.len();
            let inp = w.len() / out.max(1);
            let (mean, std) = (0..inp)
                .map(|c| feat(group, c).map_or((0.0, 1.0), |f| norm.mean_std(f)))
                .unzip();
            layers.push(FoldLayer {
                w,
                b,
                inp,
                mean,
                std,
            });
        }
        Ok(Self {
            layers,
            feat: (0..OBS_STATS).map(|f| norm.mean_std(f)).collect(),
            explicit: net.cfg.arch == Arch::Transformer,
        })
    }

    /// `obs` with every entity feature normalised, `(x - mean) / std` (masked entities too:
    /// the transformer skips them); the masks as they are.
    pub fn normalize_obs(&self, obs: &ObsBatch) -> ObsBatch {
        let mut o = obs.clone();
        let groups = [
            (&mut o.self_feat, OBS_GROUPS[0], UAV_FEAT),
            (&mut o.nbr_feat, OBS_GROUPS[1], UAV_FEAT),
            (&mut o.poi_feat, OBS_GROUPS[2], POI_FEAT),
        ];
        for (v, g, w) in groups {
            for row in v.chunks_exact_mut(w) {
                for (x, &(m, s)) in row.iter_mut().zip(&self.feat[g..g + w]) {
                    *x = (*x - m) / s;
                }
            }
        }
        o
    }

    /// Calls `f(row, std, mean, bias)` for each output row of each folded linear in `v`.
    fn each_row(&self, v: &mut [f32], mut f: impl FnMut(&mut [f32], &[f32], &[f32], &mut f32)) {
        for l in &self.layers {
            for (i, bi) in l.b.clone().enumerate() {
                let mut bias = v[bi];
                let row = &mut v[l.w.start + i * l.inp..l.w.start + (i + 1) * l.inp];
                f(row, &l.std, &l.mean, &mut bias);
                v[bi] = bias;
            }
        }
    }

    /// `theta -> p` in place: `W = theta_W / std`, then `b = theta_b - W mean`.
    pub fn to_effective(&self, p: &mut [f32]) {
        self.each_row(p, |row, std, mean, b| {
            for (w, &s) in row.iter_mut().zip(std) {
                *w /= s;
            }
            *b -= row.iter().zip(mean).map(|(w, m)| w * m).sum::<f32>();
        });
    }

    /// `p -> theta` in place, the inverse: `theta_b = b + W mean`, then `theta_W = W std`.
    pub fn to_theta(&self, p: &mut [f32]) {
        self.each_row(p, |row, std, mean, b| {
            *b += row.iter().zip(mean).map(|(w, m)| w * m).sum::<f32>();
            for (w, &s) in row.iter_mut().zip(std) {
                *w *= s;
            }
        });
    }

    /// Gradients with respect to `theta` -> with respect to `p`, in place (chain rule of
    /// [`ObsFold::to_theta`]): `dW = dtheta_W std + dtheta_b mean`, `db = dtheta_b`. For
    /// TRPO, whose step is taken on `p` from the explicit passes' `d/dtheta`.
    pub fn grads_to_p(&self, g: &mut [f32]) {
        self.each_row(g, |row, std, mean, db| {
            for ((w, &s), &m) in row.iter_mut().zip(std).zip(mean) {
                *w = *w * s + *db * m;
            }
        });
    }

    /// Gradients with respect to `p` -> with respect to `theta`, in place (chain rule of
    /// [`ObsFold::to_effective`]): `dtheta_W = (dW - db mean) / std`, `dtheta_b = db`.
    pub fn grads_to_theta(&self, g: &mut [f32]) {
        self.each_row(g, |row, std, mean, db| {
            for ((w, &s), &m) in row.iter_mut().zip(std).zip(mean) {
                *w = (*w - *db * m) / s;
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::EnvBatch;
    use crate::train::agent::Learner;
    use crate::train::rng::SplitMix64;
    use crate::train::Algo;

    /// Observations of 4 small envs after 5 slots of fixed actions (so energies and times vary).
    fn moved_obs() -> (crate::config::Config, ObsBatch) {
        let (cfg, _) = crate::train::agent::tests::small();
        let mut env = EnvBatch::new(&cfg, 4);
        env.reset(&[1, 2, 3, 4]);
        let acts: Vec<f32> = (0..4 * 3 * 2)
            .map(|i| ((i * 7) % 5) as f32 / 5.0 - 0.3)
            .collect();
        for _ in 0..5 {
            env.step(&acts);
        }
        let mut obs = ObsBatch::new(4, 3, 25);
        env.observe(&mut obs);
        (cfg, obs)
    }

    /// `obs` with every feature normalised by `norm` (masked entities too: they are ignored).
    fn normalised(obs: &ObsBatch, norm: &ObsNorm) -> ObsBatch {
        let mut o = obs.clone();
        let f = |x: &mut f32, i: usize| {
            let (m, s) = norm.mean_std(i);
            *x = (*x - m) / s;
        };
        for (j, x) in o.self_feat.iter_mut().enumerate() {
            f(x, j % UAV_FEAT);
        }
        for (j, x) in o.nbr_feat.iter_mut().enumerate() {
            f(x, UAV_FEAT + j % UAV_FEAT);
        }
        for (j, x) in o.poi_feat.iter_mut().enumerate() {
            f(x, 2 * UAV_FEAT + j % POI_FEAT);
        }
        o
    }

    #[test]
    fn the_fold_reads_raw_observations_as_theta_reads_normalised_ones() {
        let (cfg, mut obs) = moved_obs();
        for arch in [Arch::Transformer, Arch::Mlp] {
            if arch == Arch::Mlp {
                // The mlp zeroes masked entities before its first linear (in raw units), so
                // the two forms agree where everything is visible.
                obs.nbr_mask.iter_mut().for_each(|m| *m = 1.0);
                obs.poi_mask.iter_mut().for_each(|m| *m = 1.0);
            }
            let mut norm = ObsNorm::default();
            norm.observe(&obs);
            assert!(norm.stats.iter().all(|s| s.count > 0.0));
            // Some feature is far from mean 0 / std 1, or the test would prove nothing.
            assert!(norm.stats.iter().any(|s| s.mean.abs() > 0.2));
            let nobs = normalised(&obs, &norm);
            let mut rng = SplitMix64::new(3);
            let mut l = Learner::new(Algo::Ppo, arch, 3, 25, &cfg.train, &mut rng).unwrap();
            let theta = l.actor.p.clone();
            let (mut want, mut raw) = (Vec::new(), Vec::new());
            l.actor.forward(&nobs, None, &mut want).unwrap();
            l.actor.forward(&obs, None, &mut raw).unwrap();
            l.init_obs_norm(norm.clone()).unwrap();
            assert_ne!(l.actor.p, theta, "{arch:?}: the fold changed nothing");
            // What rollouts, checkpoints and `eval` compute: `p` on raw observations.
            let mut ws = crate::nn::Workspace::new();
            let mut got = l
                .actor
                .net
                .forward(&l.actor.p, (&obs).into(), None, &mut ws)
                .unwrap()
                .to_vec();
            let err = want
                .iter()
                .zip(&got)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
            let moved = want
                .iter()
                .zip(&raw)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
            assert!(err < 1e-4, "{arch:?}: folded output off by {err}");
            assert!(
                moved > 1e-2,
                "{arch:?}: normalising the input changed nothing ({moved})"
            );
            // The inverse gives theta back.
            let fold = l.actor.fold.clone().unwrap();
            let mut back = l.actor.p.clone();
            fold.to_theta(&mut back);
            let e = back
                .iter()
                .zip(&theta)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
            assert!(
                e < 1e-5,
                "{arch:?}: to_theta(to_effective(theta)) off by {e}"
            );
            // Gradients: the slot's passes give d/dtheta = the theta net's gradient on
            // normalised inputs: the transformer's by computing on normalised inputs at theta
            // (`ObsFold::explicit`), the mlp's through the fold on raw inputs, converted.
            assert_eq!(fold.explicit, arch == Arch::Transformer);
            let d: Vec<f32> = (0..got.len())
                .map(|i| ((i % 3) as f32 - 1.0) * 0.5)
                .collect();
            l.actor.forward(&obs, None, &mut got).unwrap();
            l.actor.backward(&obs, None, &d, None).unwrap();
            let mut g = l.actor.grads.clone();
            if !fold.explicit {
                fold.grads_to_theta(&mut g);
            }
            // And back: TRPO's `backward_params` gives d/dp, which the fold takes to d/dtheta.
            let mut gp = vec![0f32; g.len()];
            l.actor
                .forward_params(&l.actor.p.clone(), &obs, &mut got)
                .unwrap();
            l.actor
                .backward_params(&l.actor.p.clone(), &obs, &d, &mut gp)
                .unwrap();
            fold.grads_to_theta(&mut gp);
            let mut plain = Learner::new(Algo::Ppo, arch, 3, 25, &cfg.train, &mut rng).unwrap();
            plain.actor.p = theta.clone();
            plain.actor.forward(&nobs, None, &mut want).unwrap();
            plain.actor.backward(&nobs, None, &d, None).unwrap();
            let scale = plain
                .actor
                .grads
                .iter()
                .map(|x| x.abs())
                .fold(0f32, f32::max);
            for (what, got) in [("d/dtheta", &g), ("d/dp (TRPO's, converted)", &gp)] {
                let e = got
                    .iter()
                    .zip(&plain.actor.grads)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0f32, f32::max);
                assert!(
                    e < 1e-4 * scale.max(1.0),
                    "{arch:?}: {what} off by {e} (scale {scale})"
                );
            }
        }
    }

    #[test]
    fn new_statistics_keep_the_function_and_survive_the_checkpoint_layout() {
        let (cfg, obs) = moved_obs();
        let mut rng = SplitMix64::new(5);
        let mut l =
            Learner::new(Algo::Ppo, Arch::Transformer, 3, 25, &cfg.train, &mut rng).unwrap();
        let mut norm = ObsNorm::default();
        norm.observe(&obs);
        l.init_obs_norm(norm.clone()).unwrap();
        let (mut a, mut b) = (Vec::new(), Vec::new());
        l.actor.forward(&obs, None, &mut a).unwrap();
        let p = l.actor.p.clone();
        let raw_fwd = |l: &Learner| {
            let mut ws = crate::nn::Workspace::new();
            l.actor
                .net
                .forward(&l.actor.p, (&obs).into(), None, &mut ws)
                .unwrap()
                .to_vec()
        };
        let raw_before = raw_fwd(&l);
        let (_, more) = crate::train::agent::tests::small();
        norm.observe(&more);
        l.set_obs_norm(norm.clone()).unwrap();
        assert_eq!(
            l.actor.p, p,
            "new statistics must not move the raw-input parameters"
        );
        // What rollouts and checkpoints compute (`p` on raw observations) is unchanged bit for
        // bit; the learner's passes (normalised observations at the new `theta`) compute the
        // same function up to rounding.
        assert_eq!(raw_fwd(&l), raw_before);
        l.actor.forward(&obs, None, &mut b).unwrap();
        let far = |x: &[f32]| {
            a.iter()
                .zip(x)
                .map(|(u, v)| (u - v).abs())
                .fold(0f32, f32::max)
        };
        assert!(far(&raw_before) < 1e-5 && far(&b) < 1e-5, "{}", far(&b));
        let mut again = Vec::new();
        let p_before = l.actor.p.clone();
        l.set_obs_norm(norm.clone()).unwrap();
        assert_eq!(l.actor.p, p_before);
        l.actor.forward(&obs, None, &mut again).unwrap();
        assert_eq!(again, b, "the same statistics again: the same passes");
        assert_ne!(l.actor.fold, None);
        let back = ObsNorm::from_f64s(&norm.to_f64s()).unwrap();
        assert_eq!(back, norm);
        assert!(ObsNorm::from_f64s(&norm.to_f64s()[1..]).is_none());
        let mut bad = norm.to_f64s();
        bad[3][1] = -1.0;
        assert!(ObsNorm::from_f64s(&bad).is_none());
    }

    #[test]
    fn reward_scale_tracks_discounted_returns_by_hand() {
        // Two agents, gamma 0.5: agent 0 gets 1, 1 (G = 1, 1.5), agent 1 gets 0, 2 (G = 0, 2).
        let mut s = RewardScale::new(0.5);
        assert_eq!(s.factor(), 1.0);
        s.observe(&[1.0, 0.0], false);
        s.observe(&[1.0, 2.0], true);
        // Returns seen: 1, 0, 1.5, 2 -> mean 1.125, var = mean of squares - square of mean.
        let xs = [1.0f64, 0.0, 1.5, 2.0];
        let m = xs.iter().sum::<f64>() / 4.0;
        let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / 4.0;
        assert!((s.stat.var - v).abs() < 1e-12, "{} vs {v}", s.stat.var);
        assert!((s.factor() as f64 - 1.0 / (v + 1e-8).sqrt()).abs() < 1e-6);
        // The episode ended: the next slot starts the returns from 0 again.
        s.observe(&[4.0, 4.0], false);
        assert_eq!(s.ret, vec![4.0, 4.0]);
    }
}
