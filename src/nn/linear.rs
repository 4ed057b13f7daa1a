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

// ------------------------------------------------------------------------------------------
// CPU twins of `shaders/nn_linear.wgsl`: the whole batch at once, one output element per
// iteration of the outer loops, the same summation order as a shader thread. The training path
// above is faster; these exist to be read beside the shader and to test it.

/// Activation codes shared with the shader (`ACT_*`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Act {
    None = 0,
    Relu = 1,
    Tanh = 2,
}

/// `y[b, o] = act(bias[o] + sum_i w[o, i] x[b, i])`.
#[allow(clippy::too_many_arguments)]
pub fn linear_fwd(
    b: usize,
    inp: usize,
    out: usize,
    act: Act,
    x: &[f32],
    w: &[f32],
    bias: &[f32],
    y: &mut [f32],
) {
    for idx in 0..b * out {
        let (bi, o) = (idx / out, idx % out);
        let mut s = bias[o];
        for i in 0..inp {
            s += w[o * inp + i] * x[bi * inp + i];
        }
        y[idx] = match act {
            Act::None => s,
            Act::Relu => s.max(0.0),
            Act::Tanh => s.tanh(),
        };
    }
}

/// `dy *= act'(pre)` from the activation output `y`.
pub fn act_bwd(act: Act, y: &[f32], dy: &mut [f32]) {
    for (d, &v) in dy.iter_mut().zip(y) {
        match act {
            Act::None => {}
            Act::Relu => {
                if v <= 0.0 {
                    *d = 0.0;
                }
            }
            Act::Tanh => *d *= 1.0 - v * v,
        }
    }
}

/// `dx[b, i] = sum_o dy[b, o] w[o, i]`.
pub fn linear_bwd_input(b: usize, inp: usize, out: usize, dy: &[f32], w: &[f32], dx: &mut [f32]) {
    for idx in 0..b * inp {
        let (bi, i) = (idx / inp, idx % inp);
        let mut s = 0.0;
        for o in 0..out {
            s += dy[bi * out + o] * w[o * inp + i];
        }
        dx[idx] = s;
    }
}

/// `dw[o, i] = sum_b dy[b, o] x[b, i]`, then `db[o] = sum_b dy[b, o]` (`dw` is
/// `[out * in + out]`), agents summed in order.
pub fn linear_bwd_weight(b: usize, inp: usize, out: usize, dy: &[f32], x: &[f32], dw: &mut [f32]) {
    let nw = out * inp;
    for (idx, d) in dw[..nw + out].iter_mut().enumerate() {
        let mut s = 0.0;
        if idx < nw {
            let (o, i) = (idx / inp, idx % inp);
            for bi in 0..b {
                s += dy[bi * out + o] * x[bi * inp + i];
            }
        } else {
            let o = idx - nw;
            for bi in 0..b {
                s += dy[bi * out + o];
            }
        }
        *d = s;
    }
}

// CPU twins of `shaders/nn_concat.wgsl`.

/// `z[b] = concat(relu(p0[b]), relu(p1[b]), relu(p2[b]), p3[b])`, parts `[B, d]`, `p3` `[B, act_in]`.
pub fn concat_relu(b: usize, d: usize, act_in: usize, parts: [&[f32]; 4], z: &mut [f32]) {
    let w = 3 * d + act_in;
    for idx in 0..b * w {
        let (bi, c) = (idx / w, idx % w);
        z[idx] = if c < 3 * d {
            parts[c / d][bi * d + c % d].max(0.0)
        } else {
            parts[3][bi * act_in + c - 3 * d]
        };
    }
}

/// The backward of [`concat_relu`]: `dz` split into the parts, masked by `z > 0` (the last part,
/// the action, unmasked).
#[allow(clippy::too_many_arguments)]
pub fn split_relu_bwd(
    b: usize,
    d: usize,
    act_in: usize,
    z: &[f32],
    dz: &[f32],
    p0: &mut [f32],
    p1: &mut [f32],
    p2: &mut [f32],
    p3: &mut [f32],
) {
    let w = 3 * d + act_in;
    for idx in 0..b * w {
        let (bi, c) = (idx / w, idx % w);
        let mut g = dz[idx];
        if c < 3 * d {
            if z[idx] <= 0.0 {
                g = 0.0;
            }
            let i = bi * d + c % d;
            match c / d {
                0 => p0[i] = g,
                1 => p1[i] = g,
                _ => p2[i] = g,
            }
        } else {
            p3[bi * act_in + c - 3 * d] = g;
        }
    }
}

/// `p0 = p1 + p2`.
pub fn add2(p0: &mut [f32], p1: &[f32], p2: &[f32]) {
    for ((o, &a), &c) in p0.iter_mut().zip(p1).zip(p2) {
        *o = a + c;
    }
}
