//! The parameter table of a network: every tensor's name, shape and offset in one flat vector.
//!
//! Weights are stored PyTorch-style `[out, in]` (so a checkpoint loads into `nn.Linear` as is).
//! The passes also want the transpose `[in, out]` (the forward accumulates `y += x_i * W[:, i]`
//! over a contiguous output row, which vectorises without reassociating sums), so the table can
//! transpose all 2-D blocks of a flat vector at once.

use super::Real;
use rand::Rng;

/// One tensor of a network.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParamEntry {
    /// Checkpoint name, e.g. `actor.enc.q.weight`.
    pub name: String,
    /// `[out, in]` for weights, `[n]` for biases and vectors.
    pub shape: Vec<usize>,
    /// Offset into the flat parameter vector.
    pub offset: usize,
}

impl ParamEntry {
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    pub fn range(&self) -> std::ops::Range<usize> {
        self.offset..self.offset + self.len()
    }
}

/// The ordered tensors of a network (the order is the checkpoint and `docs/MODEL.md` order).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ParamTable {
    pub entries: Vec<ParamEntry>,
    pub len: usize,
}

/// How a tensor is initialised.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Init {
    /// `U(-1/sqrt(fan_in), 1/sqrt(fan_in))`, PyTorch's `nn.Linear` default for weight and bias.
    Uniform { fan_in: usize },
    /// A constant (log-std starts at 0: std 1).
    Const(f64),
}

impl ParamTable {
    /// Appends a tensor and returns its offset.
    pub fn push(&mut self, name: String, shape: Vec<usize>) -> usize {
        let offset = self.len;
        let e = ParamEntry {
            name,
            shape,
            offset,
        };
        self.len += e.len();
        self.entries.push(e);
        offset
    }

    pub fn get(&self, name: &str) -> Option<&ParamEntry> {
        self.entries.iter().find(|e| e.name == name)
    }

    /// Writes the transpose of every 2-D block of `src` (`[out, in]` -> `[in, out]`) into `dst`;
    /// 1-D blocks are copied.
    pub fn transpose_into<T: Real>(&self, src: &[T], dst: &mut [T]) {
        for e in &self.entries {
            let r = e.range();
            if let [rows, cols] = e.shape[..] {
                let (s, d) = (&src[r.clone()], &mut dst[r]);
                for i in 0..rows {
                    for j in 0..cols {
                        d[j * rows + i] = s[i * cols + j];
                    }
                }
            } else {
                dst[r.clone()].copy_from_slice(&src[r]);
            }
        }
    }

    /// The inverse of [`ParamTable::transpose_into`] (`[in, out]` -> `[out, in]`).
    pub fn untranspose_into<T: Real>(&self, src: &[T], dst: &mut [T]) {
        for e in &self.entries {
            let r = e.range();
            if let [rows, cols] = e.shape[..] {
                let (s, d) = (&src[r.clone()], &mut dst[r]);
                for i in 0..rows {
                    for j in 0..cols {
                        d[i * cols + j] = s[j * rows + i];
                    }
                }
            } else {
                dst[r.clone()].copy_from_slice(&src[r]);
            }
        }
    }
}

/// Initialises `params` entry by entry in table order (so a seed fixes every value).
pub fn init_params<T: Real>(
    table: &ParamTable,
    inits: &[Init],
    rng: &mut impl Rng,
    params: &mut [T],
) {
    for (e, init) in table.entries.iter().zip(inits) {
        let r = e.range();
        match *init {
            Init::Uniform { fan_in } => {
                let bound = 1.0 / (fan_in.max(1) as f64).sqrt();
                for p in &mut params[r] {
                    *p = T::from_f64(rng.random_range(-bound..bound));
                }
            }
            Init::Const(c) => params[r].fill(T::from_f64(c)),
        }
    }
}
