//! Running statistics shared by the learners: [`RunningStat`] (PPO's value normalisation) and
//! [`RewardScale`], the reward scaling every algorithm can use (`train.reward_scaling`; CleanRL's
//! `NormalizeReward`, Engstrom et al. 2020): each agent's discounted return `G = gamma G + r` is
//! tracked through the rollouts, and the learners see `r / std(G)`. The environment, the logs and
//! the evaluation keep the raw eq. 8 reward; the statistic travels in checkpoints (resume).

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

#[cfg(test)]
mod tests {
    use super::*;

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
