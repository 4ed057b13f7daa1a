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

/// Whether any slot of `mask` is valid (the attention has an output).
#[inline(always)]
pub fn any_valid<T: Real>(mask: &[T]) -> bool {
    mask.iter().any(|&m| valid(m))
}

/// Lanes of the reductions over entity slots: sums and maxima are kept in `LANES` partial
/// results (slot `j` in lane `j % LANES`) and folded in lane order at the end, so that the loops
/// vectorise and the result does not depend on anything but the data.
const LANES: usize = 8;

#[inline(always)]
fn fold_sum<T: Real>(l: &[T; LANES]) -> T {
    let mut s = T::ZERO;
    for &v in l {
        s += v;
    }
    s
}

/// `max_j x_j` in lanes.
#[inline(always)]
fn lane_max<T: Real>(x: &[T], init: T) -> T {
    let mut m = [init; LANES];
    let mut it = x.chunks_exact(LANES);
    for c in &mut it {
        for (ml, &v) in m.iter_mut().zip(c) {
            *ml = if v > *ml { v } else { *ml };
        }
    }
    for (ml, &v) in m.iter_mut().zip(it.remainder()) {
        *ml = if v > *ml { v } else { *ml };
    }
    m.iter().fold(init, |acc, &v| if v > acc { v } else { acc })
}

/// `sum_j x_j` in lanes.
#[inline(always)]
fn lane_sum<T: Real>(x: &[T]) -> T {
    let mut s = [T::ZERO; LANES];
    let mut it = x.chunks_exact(LANES);
    for c in &mut it {
        for (sl, &v) in s.iter_mut().zip(c) {
            *sl += v;
        }
    }
    for (sl, &v) in s.iter_mut().zip(it.remainder()) {
        *sl += v;
    }
    fold_sum(&s)
}

/// `sum_j x_j y_j` in lanes.
#[inline(always)]
fn lane_dot<T: Real>(x: &[T], y: &[T]) -> T {
    let mut s = [T::ZERO; LANES];
    let (mut ix, mut iy) = (x.chunks_exact(LANES), y.chunks_exact(LANES));
    for (cx, cy) in (&mut ix).zip(&mut iy) {
        for ((sl, &a), &b) in s.iter_mut().zip(cx).zip(cy) {
            *sl += a * b;
        }
    }
    for ((sl, &a), &b) in s.iter_mut().zip(ix.remainder()).zip(iy.remainder()) {
        *sl += a * b;
    }
    fold_sum(&s)
}

/// The entity slots of one agent, transposed (`[d_e, n]`: feature `f` of slot `j` at
/// `f * n + j`), so that the loops over slots read contiguous memory.
#[inline(always)]
fn feature_rows<T, const DE: usize>(ent_t: &[T], n: usize) -> [&[T]; DE] {
    std::array::from_fn(|f| &ent_t[f * n..(f + 1) * n])
}

impl Attention {
    /// Forward of one agent up to the concatenated head outputs `o = concat_h(o_h)` (in the
    /// cache; the caller applies `W_o` to a batch of them, [`super::gemm::linear_rows`]; with no
    /// valid entity everything is 0 and the caller's output must be 0 too). `ent_t` is the
    /// agent's entities transposed, `[d_e, n]` ([`transpose_entities`]), `mask` `[n]`. Returns
    /// whether any entity was valid.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub fn forward<T: Real>(
        &self,
        p: &[T],
        pt: &[T],
        q: &[T],
        ent_t: &[T],
        mask: &[T],
        c: AttnCache<'_, T>,
    ) -> bool {
        // Entity widths are the observation's (5 for UAVs, 7 with their actions in a Q
        // critic that reads them, 4 for PoIs): fixed-size inner loops unroll completely.
        match self.d_e {
            4 => self.forward_impl::<T, 4>(p, pt, q, ent_t, mask, c),
            7 => self.forward_impl::<T, 7>(p, pt, q, ent_t, mask, c),
            _ => {
                debug_assert_eq!(self.d_e, 5);
                self.forward_impl::<T, 5>(p, pt, q, ent_t, mask, c)
            }
        }
    }

    /// Backward of one agent from `dout`, the gradient of the head outputs `o` (the caller
    /// back-propagates `W_o` for the batch): accumulates the gradients of `W_k`, `W_v`, `b_v` into
    /// the transposed gradient vector `gt` and `dq += d att / d q`. Nothing with no valid entity.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub fn backward<T: Real>(
        &self,
        p: &[T],
        pt: &[T],
        q: &[T],
        ent_t: &[T],
        mask: &[T],
        dout: &[T],
        cache: (&[T], &[T]),
        gt: &mut [T],
        dq: &mut [T],
        scratch: &mut [T],
    ) {
        match self.d_e {
            4 => self.backward_impl::<T, 4>(p, pt, q, ent_t, mask, dout, cache, gt, dq, scratch),
            7 => self.backward_impl::<T, 7>(p, pt, q, ent_t, mask, dout, cache, gt, dq, scratch),
            _ => self.backward_impl::<T, 5>(p, pt, q, ent_t, mask, dout, cache, gt, dq, scratch),
        }
    }

    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn forward_impl<T: Real, const DE: usize>(
        &self,
        p: &[T],
        pt: &[T],
        q: &[T],
        ent_t: &[T],
        mask: &[T],
        c: AttnCache<'_, T>,
    ) -> bool {
        let (heads, dh) = (self.heads, self.dh);
        let d = heads * dh;
        let n = mask.len();
        if !any_valid(mask) {
            c.alpha.fill(T::ZERO);
            c.ebar.fill(T::ZERO);
            c.o.fill(T::ZERO);
            return false;
        }
        let e = feature_rows::<T, DE>(ent_t, n);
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
        // Every slot is computed and the masked ones are blended out (score -inf before the
        // max, weight exactly 0 after the exponential): no branches, so the loops vectorise.
        let neg = T::from_f64(f64::NEG_INFINITY);
        let mut eb = [[T::ZERO; DE]; MAX_HEADS];
        for h in 0..heads {
            let al = &mut c.alpha[h * n..(h + 1) * n];
            // Scores, feature by feature (the loops over slots are contiguous `axpy`s).
            al.fill(T::ZERO);
            for f in 0..DE {
                let q = qk[h][f];
                for (a, &x) in al.iter_mut().zip(e[f]) {
                    *a += q * x;
                }
            }
            for (a, &m) in al.iter_mut().zip(mask) {
                *a = if valid(m) { *a } else { neg };
            }
            let smax = lane_max(al, neg);
            for (a, &m) in al.iter_mut().zip(mask) {
                let w = (*a - smax).exp_fast();
                *a = if valid(m) { w } else { T::ZERO };
            }
            let inv = T::ONE / lane_sum(al);
            for a in al.iter_mut() {
                *a *= inv;
            }
            for f in 0..DE {
                eb[h][f] = lane_dot(al, e[f]);
            }
            c.ebar[h * DE..(h + 1) * DE].copy_from_slice(&eb[h]);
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
        true
    }

    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn backward_impl<T: Real, const DE: usize>(
        &self,
        p: &[T],
        pt: &[T],
        q: &[T],
        ent_t: &[T],
        mask: &[T],
        dout: &[T],
        (ebar, alpha): (&[T], &[T]),
        gt: &mut [T],
        dq: &mut [T],
        scratch: &mut [T],
    ) {
        let (heads, dh) = (self.heads, self.dh);
        let n = mask.len();
        if !any_valid(mask) {
            return;
        }
        let d = heads * dh;
        let e = feature_rows::<T, DE>(ent_t, n);
        let scale = T::ONE / T::from_f64(dh as f64).sqrt();
        let ds = &mut scratch[..n];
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
            // ds_j = a_j (g_j - sum_k a_k g_k) and sum_k a_k g_k = debar . ebar. Masked slots
            // have a_j = 0 exactly and add nothing.
            let mut mu = T::ZERO;
            for f in 0..DE {
                mu += debh[f] * ebh[f];
            }
            let al = &alpha[h * n..(h + 1) * n];
            // ds_j, feature by feature into `ds` as the scores were, then weighted by a_j.
            ds.fill(T::ZERO);
            for f in 0..DE {
                let g = debh[f];
                for (t, &x) in ds.iter_mut().zip(e[f]) {
                    *t += g * x;
                }
            }
            for (t, &a) in ds.iter_mut().zip(al) {
                *t = a * (*t - mu);
            }
            let acc: [T; DE] = std::array::from_fn(|f| lane_dot(ds, e[f]));
            // qk_h = scale W_kh^T q_h.
            let qh = &q[h * dh..(h + 1) * dh];
            for (f, &accf) in acc.iter().enumerate() {
                let at = self.k.w + f * d + h * dh;
                let g = scale * accf;
                axpy(&mut gt[at..at + dh], g, qh);
                axpy(&mut dq[h * dh..(h + 1) * dh], g, &pt[at..at + dh]);
            }
        }
    }
}

/// `[rows, n, de]` entity tokens to `[rows, de, n]` (feature-major per row), the layout
/// [`Attention::forward`] reads.
pub fn transpose_entities<T: Real>(ent: &[T], n: usize, de: usize, out: &mut [T]) {
    for (src, dst) in ent.chunks_exact(n * de).zip(out.chunks_exact_mut(n * de)) {
        for j in 0..n {
            for f in 0..de {
                dst[f * n + j] = src[j * de + f];
            }
        }
    }
}

/// Largest number of heads (fixed-size per-head arrays on the stack).
pub const MAX_HEADS: usize = 8;

/// Most features per entity token in the shader's twins (`MAX_DE` of `nn_attention.wgsl`): 4
/// (PoIs), 5 (neighbours), 7 (neighbours with their actions, `NetConfig::nbr_actions`).
pub const MAX_DE: usize = 7;

// ------------------------------------------------------------------------------------------
// CPU twins of `shaders/nn_attention.wgsl`: the whole batch for one entity type, the loops of
// one shader thread per agent (or per parameter for `attn_bwd_weight`). The parameter block
// `wp` is the contiguous run of checkpoint tensors `k.weight, k.bias, v.weight, v.bias,
// o.weight, o.bias` of one attention (`Attention::block`).

/// Sizes of one batched attention call (the shader's uniform).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AttnDims {
    /// Agents.
    pub b: usize,
    /// Agents per env (for `shared` entities).
    pub n_uav: usize,
    /// Entity slots.
    pub n: usize,
    pub de: usize,
    pub d: usize,
    pub heads: usize,
    pub dh: usize,
    /// Entities stored once per env (`[E, n, de]`, PoIs) instead of per agent (`[B, n, de]`).
    pub shared: bool,
}

impl AttnDims {
    /// Per-agent cache: ebar `[H, de]`, o `[D]`, alpha `[H, n]`, valid flag.
    pub fn cache_stride(&self) -> usize {
        self.heads * self.de + self.d + self.heads * self.n + 1
    }
    /// Per-agent backward temporaries: do `[D]`, scale * dqk `[H, de]`.
    pub fn tmp_stride(&self) -> usize {
        self.d + self.heads * self.de
    }
    /// Length of the parameter block.
    pub fn param_len(&self) -> usize {
        2 * (self.d * self.de + self.d) + self.d * self.d + self.d
    }
    fn ent_base(&self, b: usize) -> usize {
        if self.shared {
            (b / self.n_uav) * self.n * self.de
        } else {
            b * self.n * self.de
        }
    }
    fn scale(&self) -> f32 {
        1.0 / (self.dh as f32).sqrt()
    }
    fn o_wv(&self) -> usize {
        self.d * self.de + self.d
    }
    fn o_bv(&self) -> usize {
        2 * self.d * self.de + self.d
    }
    fn o_wo(&self) -> usize {
        2 * self.d * self.de + 2 * self.d
    }
    fn o_bo(&self) -> usize {
        self.o_wo() + self.d * self.d
    }
}

impl Attention {
    /// Range of this attention's parameter block in the network's parameter vector.
    pub fn block(&self) -> std::ops::Range<usize> {
        self.k.w..self.o.b + self.o.out
    }
}

/// Twin of `attn_fwd`: `att [B, D]` and the per-agent cache.
pub fn attn_fwd(
    a: &AttnDims,
    ent: &[f32],
    mask: &[f32],
    q: &[f32],
    wp: &[f32],
    att: &mut [f32],
    cache: &mut [f32],
) {
    let (n, de, d) = (a.n, a.de, a.d);
    let cs = a.cache_stride();
    for b in 0..a.b {
        let c0 = b * cs;
        let c_o = c0 + a.heads * de;
        let c_al = c_o + d;
        let eb = a.ent_base(b);
        let seen = (0..n).any(|j| mask[b * n + j] > 0.5);
        cache[c0..c0 + cs].fill(0.0);
        if !seen {
            att[b * d..(b + 1) * d].fill(0.0);
            continue;
        }
        cache[c0 + cs - 1] = 1.0;
        let mut qk = [0.0f32; MAX_HEADS * MAX_DE];
        for h in 0..a.heads {
            for r in 0..a.dh {
                let row = h * a.dh + r;
                let s = q[b * d + row] * a.scale();
                for f in 0..de {
                    qk[h * de + f] += s * wp[row * de + f];
                }
            }
        }
        let mut smax = [-3.0e38f32; MAX_HEADS];
        for j in 0..n {
            if mask[b * n + j] > 0.5 {
                for h in 0..a.heads {
                    let mut s = 0.0;
                    for f in 0..de {
                        s += qk[h * de + f] * ent[eb + j * de + f];
                    }
                    cache[c_al + h * n + j] = s;
                    smax[h] = smax[h].max(s);
                }
            }
        }
        for h in 0..a.heads {
            let mut sum = 0.0;
            for j in 0..n {
                if mask[b * n + j] > 0.5 {
                    let w = (cache[c_al + h * n + j] - smax[h]).exp();
                    cache[c_al + h * n + j] = w;
                    sum += w;
                }
            }
            let inv = 1.0 / sum;
            for j in 0..n {
                if mask[b * n + j] > 0.5 {
                    let al = cache[c_al + h * n + j] * inv;
                    cache[c_al + h * n + j] = al;
                    for f in 0..de {
                        cache[c0 + h * de + f] += al * ent[eb + j * de + f];
                    }
                }
            }
        }
        for h in 0..a.heads {
            for r in 0..a.dh {
                let row = h * a.dh + r;
                let mut s = wp[a.o_bv() + row];
                for f in 0..de {
                    s += cache[c0 + h * de + f] * wp[a.o_wv() + row * de + f];
                }
                cache[c_o + row] = s;
            }
        }
        for o in 0..d {
            let mut s = wp[a.o_bo() + o];
            for i in 0..d {
                s += cache[c_o + i] * wp[a.o_wo() + o * d + i];
            }
            att[b * d + o] = s;
        }
    }
}

/// Twin of `attn_bwd_agent`: `dq [B, D]` (this type's contribution) and `tmp`.
#[allow(clippy::too_many_arguments)]
pub fn attn_bwd_agent(
    a: &AttnDims,
    ent: &[f32],
    mask: &[f32],
    wp: &[f32],
    datt: &[f32],
    cache: &[f32],
    dq: &mut [f32],
    tmp: &mut [f32],
) {
    let (n, de, d) = (a.n, a.de, a.d);
    let cs = a.cache_stride();
    let ts = a.tmp_stride();
    for b in 0..a.b {
        let c0 = b * cs;
        let c_al = c0 + a.heads * de + d;
        let t0 = b * ts;
        let eb = a.ent_base(b);
        tmp[t0..t0 + ts].fill(0.0);
        dq[b * d..(b + 1) * d].fill(0.0);
        if cache[c0 + cs - 1] < 0.5 {
            continue;
        }
        for o in 0..d {
            let g = datt[b * d + o];
            for i in 0..d {
                tmp[t0 + i] += g * wp[a.o_wo() + o * d + i];
            }
        }
        for h in 0..a.heads {
            let mut deb = [0.0f32; MAX_DE];
            let mut dqk = [0.0f32; MAX_DE];
            for r in 0..a.dh {
                let row = h * a.dh + r;
                for f in 0..de {
                    deb[f] += tmp[t0 + row] * wp[a.o_wv() + row * de + f];
                }
            }
            let mut mu = 0.0;
            for f in 0..de {
                mu += deb[f] * cache[c0 + h * de + f];
            }
            for j in 0..n {
                if mask[b * n + j] > 0.5 {
                    let mut g = 0.0;
                    for f in 0..de {
                        g += deb[f] * ent[eb + j * de + f];
                    }
                    let t = cache[c_al + h * n + j] * (g - mu);
                    for f in 0..de {
                        dqk[f] += t * ent[eb + j * de + f];
                    }
                }
            }
            for f in 0..de {
                let g = a.scale() * dqk[f];
                tmp[t0 + d + h * de + f] = g;
                for r in 0..a.dh {
                    let row = h * a.dh + r;
                    dq[b * d + row] += g * wp[row * de + f];
                }
            }
        }
    }
}

/// Twin of `attn_bwd_weight`: the gradient of the parameter block, summed over agents in order.
pub fn attn_bwd_weight(
    a: &AttnDims,
    q: &[f32],
    datt: &[f32],
    cache: &[f32],
    tmp: &[f32],
    dw: &mut [f32],
) {
    let (de, d) = (a.de, a.d);
    let cs = a.cache_stride();
    let ts = a.tmp_stride();
    for (idx, out) in dw[..a.param_len()].iter_mut().enumerate() {
        let mut s = 0.0;
        if idx < d * de {
            let (row, f) = (idx / de, idx % de);
            let h = row / a.dh;
            for b in 0..a.b {
                s += tmp[b * ts + d + h * de + f] * q[b * d + row];
            }
        } else if idx < a.o_wv() {
            s = 0.0;
        } else if idx < a.o_bv() {
            let k = idx - a.o_wv();
            let (row, f) = (k / de, k % de);
            let h = row / a.dh;
            for b in 0..a.b {
                s += tmp[b * ts + row] * cache[b * cs + h * de + f];
            }
        } else if idx < a.o_wo() {
            let row = idx - a.o_bv();
            for b in 0..a.b {
                s += tmp[b * ts + row];
            }
        } else if idx < a.o_bo() {
            let k = idx - a.o_wo();
            let (o, i) = (k / d, k % d);
            for b in 0..a.b {
                s += datt[b * d + o] * cache[b * cs + a.heads * de + i];
            }
        } else {
            let o = idx - a.o_bo();
            for b in 0..a.b {
                s += datt[b * d + o] * cache[b * cs + cs - 1];
            }
        }
        *out = s;
    }
}
