//! Adam (Kingma & Ba 2015) on a flat parameter vector, with optional decoupled weight decay
//! (AdamW; off by default) and gradient clipping by global norm (PyTorch `clip_grad_norm_`
//! semantics).

use super::Real;

/// Adam hyper-parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    /// Added to `sqrt(v_hat)`.
    pub eps: f64,
    /// Decoupled weight decay `p -= lr * wd * p` (AdamW); 0 = off.
    pub weight_decay: f64,
    /// Clip the gradient to this global L2 norm before the update; `None` = no clipping.
    pub clip_norm: Option<f64>,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.0,
            clip_norm: None,
        }
    }
}

/// Adam state for one parameter vector.
#[derive(Debug, Clone, PartialEq)]
pub struct Adam<T> {
    pub cfg: AdamConfig,
    /// Steps taken.
    pub t: u64,
    /// First moment.
    pub m: Vec<T>,
    /// Second moment.
    pub v: Vec<T>,
}

/// Scales `grads` in place so its global L2 norm is at most `max_norm` (factor
/// `max_norm / (norm + 1e-6)` when above, as PyTorch does). Returns the norm before clipping.
pub fn clip_grad_norm<T: Real>(grads: &mut [T], max_norm: f64) -> f64 {
    // Summed in f64 in index order: deterministic and accurate for long vectors.
    let norm = grads
        .iter()
        .map(|g| g.to_f64() * g.to_f64())
        .sum::<f64>()
        .sqrt();
    let coef = max_norm / (norm + 1e-6);
    if coef < 1.0 {
        let c = T::from_f64(coef);
        for g in grads {
            *g *= c;
        }
    }
    norm
}

/// The per-step constants of Adam's update at step `t` (1-based), in f64: what [`Adam::step`]
/// applies and what the device step (`gpu::nn_adam`) is given, from one place.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepConsts {
    pub b1: f64,
    pub b2: f64,
    pub ob1: f64,
    pub ob2: f64,
    /// `lr / (1 - beta1^t)`.
    pub step: f64,
    /// `1 / (1 - beta2^t)`.
    pub inv_bc2: f64,
    pub eps: f64,
    /// `1 - lr * weight_decay`.
    pub decay: f64,
}

impl AdamConfig {
    /// The constants of step `t` (1-based).
    pub fn step_consts(&self, t: u64) -> StepConsts {
        let bc1 = 1.0 - self.beta1.powi(t as i32);
        let bc2 = 1.0 - self.beta2.powi(t as i32);
        StepConsts {
            b1: self.beta1,
            b2: self.beta2,
            ob1: 1.0 - self.beta1,
            ob2: 1.0 - self.beta2,
            step: self.lr / bc1,
            inv_bc2: 1.0 / bc2,
            eps: self.eps,
            decay: 1.0 - self.lr * self.weight_decay,
        }
    }
}

impl<T: Real> Adam<T> {
    pub fn new(cfg: AdamConfig, len: usize) -> Self {
        Self {
            cfg,
            t: 0,
            m: vec![T::ZERO; len],
            v: vec![T::ZERO; len],
        }
    }

    /// One update of `params` from `grads` (clipped in place when `clip_norm` is set). Returns
    /// the gradient norm before clipping (0 when clipping is off, to save the pass).
    pub fn step(&mut self, params: &mut [T], grads: &mut [T]) -> f64 {
        assert_eq!(params.len(), self.m.len(), "Adam: parameter count changed");
        assert_eq!(grads.len(), self.m.len(), "Adam: gradient count differs");
        let norm = match self.cfg.clip_norm {
            Some(c) => clip_grad_norm(grads, c),
            None => 0.0,
        };
        self.t += 1;
        let c = &self.cfg;
        let k = c.step_consts(self.t);
        let (b1, b2) = (T::from_f64(k.b1), T::from_f64(k.b2));
        let (ob1, ob2) = (T::from_f64(k.ob1), T::from_f64(k.ob2));
        let step = T::from_f64(k.step);
        let inv_bc2 = T::from_f64(k.inv_bc2);
        let eps = T::from_f64(k.eps);
        let decay = T::from_f64(k.decay);
        for (((p, &g), m), v) in params
            .iter_mut()
            .zip(grads.iter())
            .zip(self.m.iter_mut())
            .zip(self.v.iter_mut())
        {
            *m = b1 * *m + ob1 * g;
            *v = b2 * *v + ob2 * g * g;
            if c.weight_decay != 0.0 {
                *p *= decay;
            }
            *p -= step * *m / ((*v * inv_bc2).sqrt() + eps);
        }
        norm
    }
}
