//! Linear layers and activations, one agent at a time (the batch loop and its threads live in
//! `model.rs`).
//!
//! Every inner loop is an `axpy` over a contiguous row (`y += a * x`), never a dot product: an
//! `axpy` vectorises in f32 without reassociating additions, so results are the same on every
//! machine and thread count, while a dot product would only vectorise with fast-math.

use super::Real;

/// Offsets of one `nn.Linear` (`y = W x + b`, `W` stored `[out, in]`) in the parameter vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Linear {
    pub w: usize,
    pub b: usize,
    pub inp: usize,
    pub out: usize,
}

/// `y += a * x`.
#[inline(always)]
pub fn axpy<T: Real>(y: &mut [T], a: T, x: &[T]) {
    for (yi, &xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}

impl Linear {
    /// `y = W x + b`, reading the *transposed* parameters `pt` (`W^T` is `[in, out]`).
    #[inline(always)]
    pub fn forward<T: Real>(&self, pt: &[T], x: &[T], y: &mut [T]) {
        let (inp, out) = (self.inp, self.out);
        y[..out].copy_from_slice(&pt[self.b..self.b + out]);
        let wt = &pt[self.w..self.w + inp * out];
        for (i, &xi) in x[..inp].iter().enumerate() {
            axpy(&mut y[..out], xi, &wt[i * out..(i + 1) * out]);
        }
    }

    /// Like [`Linear::forward`] but skips zero inputs (the masked padding of the `mlp` encoder).
    #[inline(always)]
    pub fn forward_sparse<T: Real>(&self, pt: &[T], x: &[T], y: &mut [T]) {
        let (inp, out) = (self.inp, self.out);
        y[..out].copy_from_slice(&pt[self.b..self.b + out]);
        let wt = &pt[self.w..self.w + inp * out];
        for (i, &xi) in x[..inp].iter().enumerate() {
            if xi != T::ZERO {
                axpy(&mut y[..out], xi, &wt[i * out..(i + 1) * out]);
            }
        }
    }

    /// Accumulates the parameter gradients of one agent into the *transposed* gradient vector
    /// `gt`: `dW^T[i, :] += x_i dy`, `db += dy`. Zero inputs are skipped (they add nothing).
    #[inline(always)]
    pub fn acc_grad<T: Real>(&self, gt: &mut [T], x: &[T], dy: &[T]) {
        let (inp, out) = (self.inp, self.out);
        let dy = &dy[..out];
        axpy(&mut gt[self.b..self.b + out], T::ONE, dy);
        let gw = &mut gt[self.w..self.w + inp * out];
        for (i, &xi) in x[..inp].iter().enumerate() {
            if xi != T::ZERO {
                axpy(&mut gw[i * out..(i + 1) * out], xi, dy);
            }
        }
    }

    /// `dx = W^T dy`, reading the parameters `p` in their stored `[out, in]` layout.
    #[inline(always)]
    pub fn input_grad<T: Real>(&self, p: &[T], dy: &[T], dx: &mut [T]) {
        let (inp, out) = (self.inp, self.out);
        let dx = &mut dx[..inp];
        dx.fill(T::ZERO);
        let w = &p[self.w..self.w + inp * out];
        for (o, &d) in dy[..out].iter().enumerate() {
            if d != T::ZERO {
                axpy(dx, d, &w[o * inp..(o + 1) * inp]);
            }
        }
    }
}

/// `x = max(x, 0)` in place.
#[inline(always)]
pub fn relu<T: Real>(x: &mut [T]) {
    for v in x {
        if *v < T::ZERO {
            *v = T::ZERO;
        }
    }
}

/// `d *= [pre > 0]`: the ReLU backward, from the pre-activation.
#[inline(always)]
pub fn relu_backward<T: Real>(pre: &[T], d: &mut [T]) {
    for (di, &p) in d.iter_mut().zip(pre) {
        if p <= T::ZERO {
            *di = T::ZERO;
        }
    }
}
