//! Masked multi-head scaled dot-product attention of one query over the entities of one type,
//! forward and backward, one agent at a time.
//!
//! The maths is that of `nn.MultiheadAttention` with separate key/value projections
//! (`k_j = W_k e_j + b_k`, `v_j = W_v e_j + b_v`, head `h` = rows `h*dh..(h+1)*dh`), but it is
//! evaluated in the entity-feature space, which is exact and far cheaper because entities have
//! only 4 or 5 features while a key has 32:
//! - score `s_hj = q_h . k_hj / sqrt(dh) = (W_kh^T q_h / sqrt(dh)) . e_j + q_h . b_kh / sqrt(dh)`;
//!   the last term is the same for every `j`, so softmax cancels it: `b_k` never changes the
//!   output and its gradient is exactly 0 (it is kept so the tensor set matches PyTorch);
//! - output `o_h = sum_j a_hj v_hj = W_vh (sum_j a_hj e_j) + b_vh` because `sum_j a_hj = 1`.
//!
//! So no per-entity key or value is ever formed (this also makes the "PoI keys once per env"
//! optimisation unnecessary: there is nothing left to share). Masked entities get weight exactly
//! 0 and are skipped; with no valid entity the whole attention output (after `W_o`) is 0.

use super::linear::{axpy, Linear};
use super::Real;

/// One attention block: key/value projections of the entity type, output projection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Attention {
    /// `d_e -> D`
    pub k: Linear,
    /// `d_e -> D`
    pub v: Linear,
    /// `D -> D`
    pub o: Linear,
    /// Entity features.
    pub d_e: usize,
    pub heads: usize,
    /// Width per head `D / heads`.
    pub dh: usize,
}

/// What the forward pass of one agent keeps for the backward pass.
pub struct AttnCache<'c, T> {
    /// `[heads, d_e]`: attention-weighted mean of the entity features.
    pub ebar: &'c mut [T],
    /// `[D]`: concatenated head outputs (input of `W_o`).
    pub o: &'c mut [T],
    /// `[heads, n]`: attention weights, 0 for masked entities.
    pub alpha: &'c mut [T],
}

#[inline(always)]
fn valid<T: Real>(m: T) -> bool {
    m > T::from_f64(0.5)
}

impl Attention {
    /// Forward of one agent: `att = W_o concat_h(o_h) + b_o`, or 0 with no valid entity.
    /// `ent` is `[n, d_e]`, `mask` `[n]`, `idx` scratch of at least `n`. Returns whether any
    /// entity was valid.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub fn forward<T: Real>(
        &self,
        p: &[T],
        pt: &[T],
        q: &[T],
        ent: &[T],
        mask: &[T],
        att: &mut [T],
        c: AttnCache<'_, T>,
        idx: &mut [u32],
    ) -> bool {
        // Entity widths are the observation's (5 for UAVs, 4 for PoIs): fixed-size inner
        // loops unroll completely.
        if self.d_e == 4 {
            self.forward_impl::<T, 4>(p, pt, q, ent, mask, att, c, idx)
        } else {
            debug_assert_eq!(self.d_e, 5);
            self.forward_impl::<T, 5>(p, pt, q, ent, mask, att, c, idx)
        }
    }

    /// Backward of one agent: from `datt` (gradient of the attention output) accumulates the
    /// parameter gradients into the transposed gradient vector `gt` and `dq += d att / d q`.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub fn backward<T: Real>(
        &self,
        p: &[T],
        pt: &[T],
        q: &[T],
        ent: &[T],
        mask: &[T],
        datt: &[T],
        cache: (&[T], &[T], &[T]),
        gt: &mut [T],
        dq: &mut [T],
        scratch: &mut [T],
        idx: &mut [u32],
    ) {
        if self.d_e == 4 {
            self.backward_impl::<T, 4>(p, pt, q, ent, mask, datt, cache, gt, dq, scratch, idx)
        } else {
            self.backward_impl::<T, 5>(p, pt, q, ent, mask, datt, cache, gt, dq, scratch, idx)
        }
    }

    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn forward_impl<T: Real, const DE: usize>(
        &self,
        p: &[T],
        pt: &[T],
        q: &[T],
        ent: &[T],
        mask: &[T],
        att: &mut [T],
        c: AttnCache<'_, T>,
        idx: &mut [u32],
    ) -> bool {
        let (heads, dh) = (self.heads, self.dh);
        let d = heads * dh;
        let n = mask.len();
        let nv = compact(mask, idx);
        c.alpha.fill(T::ZERO);
        if nv == 0 {
            att[..d].fill(T::ZERO);
            c.ebar.fill(T::ZERO);
            c.o.fill(T::ZERO);
            return false;
        }
        let idx = &idx[..nv];
        let scale = T::ONE / T::from_f64(dh as f64).sqrt();
        // qk[h] = W_kh^T q_h / sqrt(dh): the query pulled back into entity-feature space.
        let mut qk = [[T::ZERO; DE]; MAX_HEADS];
        let wk = &p[self.k.w..self.k.w + d * DE];
        for (h, qkh) in qk.iter_mut().enumerate().take(heads) {
            for r in 0..dh {
                let row = h * dh + r;
                let a = q[row] * scale;
                for f in 0..DE {
                    qkh[f] += a * wk[row * DE + f];
                }
            }
        }
        // Scores (kept in alpha), then a max-shifted softmax over the valid entities only.
        let mut smax = [T::from_f64(f64::NEG_INFINITY); MAX_HEADS];
        for &j in idx {
            let j = j as usize;
            let e = &ent[j * DE..j * DE + DE];
            for h in 0..heads {
                let mut s = T::ZERO;
                for f in 0..DE {
                    s += qk[h][f] * e[f];
                }
                c.alpha[h * n + j] = s;
                if s > smax[h] {
                    smax[h] = s;
                }
            }
        }
        for h in 0..heads {
            let al = &mut c.alpha[h * n..(h + 1) * n];
            let mut sum = T::ZERO;
            for &j in idx {
                let w = (al[j as usize] - smax[h]).exp();
                al[j as usize] = w;
                sum += w;
            }
            let inv = T::ONE / sum;
            let mut eb = [T::ZERO; DE];
            for &j in idx {
                let j = j as usize;
                let a = al[j] * inv;
                al[j] = a;
                let e = &ent[j * DE..j * DE + DE];
                for f in 0..DE {
                    eb[f] += a * e[f];
                }
            }
            c.ebar[h * DE..(h + 1) * DE].copy_from_slice(&eb);
        }
        // o_h = W_vh ebar_h + b_vh, from the transposed W_v (`[d_e, D]`).
        c.o[..d].copy_from_slice(&pt[self.v.b..self.v.b + d]);
        let wvt = &pt[self.v.w..self.v.w + DE * d];
        for h in 0..heads {
            let oh = &mut c.o[h * dh..(h + 1) * dh];
            for f in 0..DE {
                axpy(
                    oh,
                    c.ebar[h * DE + f],
                    &wvt[f * d + h * dh..f * d + (h + 1) * dh],
                );
            }
        }
        self.o.forward(pt, c.o, att);
        true
    }

    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn backward_impl<T: Real, const DE: usize>(
        &self,
        p: &[T],
        pt: &[T],
        q: &[T],
        ent: &[T],
        mask: &[T],
        datt: &[T],
        (ebar, o, alpha): (&[T], &[T], &[T]),
        gt: &mut [T],
        dq: &mut [T],
        scratch: &mut [T],
        idx: &mut [u32],
    ) {
        let (heads, dh) = (self.heads, self.dh);
        let d = heads * dh;
        let n = mask.len();
        let nv = compact(mask, idx);
        if nv == 0 {
            return;
        }
        let idx = &idx[..nv];
        let scale = T::ONE / T::from_f64(dh as f64).sqrt();
        let dout = &mut scratch[..d];
        self.o.acc_grad(gt, o, datt);
        self.o.input_grad(p, datt, dout);
        let wv = &p[self.v.w..self.v.w + d * DE];
        for h in 0..heads {
            let doh = &dout[h * dh..(h + 1) * dh];
            let ebh = &ebar[h * DE..(h + 1) * DE];
            // W_v, b_v: o_h = W_vh ebar_h + b_vh.
            axpy(
                &mut gt[self.v.b + h * dh..self.v.b + (h + 1) * dh],
                T::ONE,
                doh,
            );
            for f in 0..DE {
                let at = self.v.w + f * d + h * dh;
                axpy(&mut gt[at..at + dh], ebh[f], doh);
            }
            let mut debh = [T::ZERO; DE];
            for r in 0..dh {
                let row = h * dh + r;
                for f in 0..DE {
                    debh[f] += doh[r] * wv[row * DE + f];
                }
            }
            // Softmax backward folded into one pass: with g_j = debar . e_j,
            // ds_j = a_j (g_j - sum_k a_k g_k) and sum_k a_k g_k = debar . ebar.
            let mut mu = T::ZERO;
            for f in 0..DE {
                mu += debh[f] * ebh[f];
            }
            let mut dqkh = [T::ZERO; DE];
            let al = &alpha[h * n..(h + 1) * n];
            for &j in idx {
                let j = j as usize;
                let e = &ent[j * DE..j * DE + DE];
                let mut g = T::ZERO;
                for f in 0..DE {
                    g += debh[f] * e[f];
                }
                let t = al[j] * (g - mu);
                for f in 0..DE {
                    dqkh[f] += t * e[f];
                }
            }
            // qk_h = scale W_kh^T q_h.
            let qh = &q[h * dh..(h + 1) * dh];
            for f in 0..DE {
                let at = self.k.w + f * d + h * dh;
                let g = scale * dqkh[f];
                axpy(&mut gt[at..at + dh], g, qh);
                axpy(&mut dq[h * dh..(h + 1) * dh], g, &pt[at..at + dh]);
            }
        }
    }
}

/// Writes the indices of the valid entities into `idx`, returns how many.
#[inline(always)]
fn compact<T: Real>(mask: &[T], idx: &mut [u32]) -> usize {
    let mut nv = 0;
    for (j, &m) in mask.iter().enumerate() {
        if valid(m) {
            idx[nv] = j as u32;
            nv += 1;
        }
    }
    nv
}

/// Largest number of heads (fixed-size per-head arrays on the stack).
pub const MAX_HEADS: usize = 8;
