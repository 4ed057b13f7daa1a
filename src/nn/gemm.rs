//! Matrix products of the batched layers (`model.rs`): strided views and a safe wrapper over
//! `matrixmultiply`'s `sgemm` / `dgemm`.
//!
//! One call runs on the calling thread only (the crate's `threading` feature is off), so a
//! product never splits its k-loop between threads: the model cuts agents into fixed chunks,
//! multiplies chunk by chunk and sums the chunks' weight gradients in chunk order, and so the
//! result is the same on 1 or 64 threads. The kernel (AVX-512, FMA, AVX or SSE2) is picked at
//! run time by the CPU, so two different CPUs may round differently; one machine never does.

use super::Real;

/// A read-only strided matrix: element `(i, j)` at `d[i * rs + j * cs]`.
#[derive(Debug, Clone, Copy)]
pub struct Mat<'a, T> {
    pub d: &'a [T],
    pub rows: usize,
    pub cols: usize,
    pub rs: usize,
    pub cs: usize,
}

/// A writable strided matrix (row-major rows of `rs` elements, unit column stride).
#[derive(Debug)]
pub struct MatMut<'a, T> {
    pub d: &'a mut [T],
    pub rows: usize,
    pub cols: usize,
    pub rs: usize,
}

impl<'a, T> Mat<'a, T> {
    /// Rows of `cols` elements, `rs` apart, from the start of `d`.
    pub fn rows(d: &'a [T], rows: usize, cols: usize, rs: usize) -> Self {
        Mat {
            d,
            rows,
            cols,
            rs,
            cs: 1,
        }
    }

    /// The transpose (no copy).
    pub fn t(self) -> Self {
        Mat {
            d: self.d,
            rows: self.cols,
            cols: self.rows,
            rs: self.cs,
            cs: self.rs,
        }
    }
}

impl<'a, T> MatMut<'a, T> {
    pub fn rows(d: &'a mut [T], rows: usize, cols: usize, rs: usize) -> Self {
        MatMut { d, rows, cols, rs }
    }
}

/// Elements a strided view reaches, from its first.
fn extent(rows: usize, cols: usize, rs: usize, cs: usize) -> usize {
    if rows == 0 || cols == 0 {
        0
    } else {
        (rows - 1) * rs + (cols - 1) * cs + 1
    }
}

/// `c = beta c + a b`. Panics when the shapes disagree or a view runs past its slice (a bug in
/// the caller's layout, never a user's input).
pub fn gemm<T: Real>(a: Mat<'_, T>, b: Mat<'_, T>, beta: T, c: MatMut<'_, T>) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    assert!(b.rows == k && c.rows == m && c.cols == n, "gemm shapes");
    assert!(
        a.d.len() >= extent(m, k, a.rs, a.cs),
        "gemm: a out of range"
    );
    assert!(
        b.d.len() >= extent(k, n, b.rs, b.cs),
        "gemm: b out of range"
    );
    assert!(c.d.len() >= extent(m, n, c.rs, 1), "gemm: c out of range");
    assert!(c.rs >= n || m <= 1, "gemm: c rows overlap");
    if m == 0 || n == 0 {
        return;
    }
    // SAFETY: the asserts above keep every element read or written inside its slice; `c` is
    // borrowed mutably and its rows do not overlap, `a` and `b` are shared borrows that cannot
    // alias it.
    unsafe {
        T::gemm_raw(
            [m, k, n],
            a.d.as_ptr(),
            [a.rs as isize, a.cs as isize],
            b.d.as_ptr(),
            [b.rs as isize, b.cs as isize],
            beta,
            c.d.as_mut_ptr(),
            c.rs as isize,
        );
    }
}

/// `y = x W^T + bias` for a batch of rows: `x` `[rows, in]`, the weight `W` `[out, in]` as
/// stored at `p[w..]`, `y` rows of `out` elements.
pub fn linear_rows<T: Real>(x: Mat<'_, T>, w: &[T], bias: &[T], y: MatMut<'_, T>) {
    let (inp, out) = (x.cols, y.cols);
    for r in 0..y.rows {
        y.d[r * y.rs..r * y.rs + out].copy_from_slice(&bias[..out]);
    }
    gemm(x, Mat::rows(w, out, inp, inp).t(), T::ONE, y);
}

/// Weight gradient of a batch: `gt_w += x^T dy` into the transposed (`[in, out]`) gradient and
/// `gt_b += sum_r dy_r`, rows in order.
pub fn linear_grad_rows<T: Real>(x: Mat<'_, T>, dy: Mat<'_, T>, gt_w: &mut [T], gt_b: &mut [T]) {
    let (inp, out) = (x.cols, dy.cols);
    for r in 0..dy.rows {
        let row = &dy.d[r * dy.rs..r * dy.rs + out];
        for (g, &v) in gt_b[..out].iter_mut().zip(row) {
            *g += v;
        }
    }
    gemm(x.t(), dy, T::ONE, MatMut::rows(gt_w, inp, out, out));
}

/// Input gradient of a batch: `dx = dy W` (`dy` `[rows, out]`, `W` `[out, in]` at `w`).
pub fn linear_input_grad_rows<T: Real>(dy: Mat<'_, T>, w: &[T], dx: MatMut<'_, T>) {
    let (out, inp) = (dy.cols, dx.cols);
    gemm(dy, Mat::rows(w, out, inp, inp), T::ZERO, dx);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strided_products_match_the_definition() {
        // a [3 x 4] read transposed from a [4 x 3] block with row stride 5, b [4 x 2] with row
        // stride 3, c rows 4 apart: every stride path of the wrapper.
        let ad: Vec<f64> = (0..20).map(|i| (i as f64 * 0.37).sin()).collect();
        let bd: Vec<f64> = (0..12).map(|i| (i as f64 * 0.91).cos()).collect();
        let a = Mat::rows(&ad, 4, 3, 5).t();
        let b = Mat::rows(&bd, 4, 2, 3);
        let mut cd = vec![1.0f64; 12];
        gemm(a, b, 0.5, MatMut::rows(&mut cd, 3, 2, 4));
        for i in 0..3 {
            for j in 0..2 {
                let mut s = 0.5;
                for k in 0..4 {
                    s += ad[k * 5 + i] * bd[k * 3 + j];
                }
                assert!((cd[i * 4 + j] - s).abs() < 1e-12, "({i}, {j})");
            }
            // Outside the view: untouched.
            assert_eq!(cd[i * 4 + 2], 1.0);
        }
    }
}
