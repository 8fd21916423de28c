//! Dense linear algebra the fit needs: products split over fixed row blocks (so results are
//! the same on any thread count) and small Cholesky solves.

use nalgebra::DMatrix;
use rayon::prelude::*;

/// Rows per block in the parallel products. Fixed, so that the summation order, and hence the
/// result, does not depend on the number of threads.
const BLOCK: usize = 512;

/// Blocks whose contributions are computed at once before being added, in order, to a sum
/// (bounds the memory of a reduction to this many partial results).
const GROUP: usize = 4;

/// f64 values a streamed block converts at once, at most (32 MiB).
const BLOCK_VALUES: usize = 1 << 22;

/// Items per streamed block when each item carries `values` f64 values: as many as fit in
/// [`BLOCK_VALUES`], at least 16 and at most `cap` (long clips take fewer vertices a block).
pub(crate) fn streamed_block(values: usize, cap: usize) -> usize {
    (BLOCK_VALUES / values.max(1)).clamp(16, cap)
}

/// `sum_b part(s_b, len_b)` over the blocks of `block` items of `0..n`, added in block order
/// (the same result on any thread count), with at most [`GROUP`] parts in memory at once.
pub(crate) fn block_sum<T: Send + std::ops::AddAssign>(
    n: usize,
    block: usize,
    zero: T,
    part: impl Fn(usize, usize) -> T + Sync,
) -> T {
    let blocks = n.div_ceil(block);
    let mut total = zero;
    for group in (0..blocks).step_by(GROUP) {
        let parts: Vec<T> = (group..blocks.min(group + GROUP))
            .into_par_iter()
            .map(|b| part(b * block, block.min(n - b * block)))
            .collect();
        for p in parts {
            total += p;
        }
    }
    total
}

/// `A^T B` for tall `A` and `B` (same rows), summed over fixed row blocks in order.
pub fn mul_tn(a: &DMatrix<f64>, b: &DMatrix<f64>) -> DMatrix<f64> {
    assert_eq!(a.nrows(), b.nrows());
    block_sum(
        a.nrows(),
        BLOCK,
        DMatrix::zeros(a.ncols(), b.ncols()),
        |s, len| a.rows(s, len).transpose() * b.rows(s, len),
    )
}

/// `sum_k a_k b_k`, with four partial sums so that it vectorises.
#[inline]
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0f64; 4];
    let chunks = n / 4;
    for c in 0..chunks {
        for l in 0..4 {
            acc[l] += a[4 * c + l] * b[4 * c + l];
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for k in 4 * chunks..n {
        s += a[k] * b[k];
    }
    s
}

/// In-place Cholesky `A = L L^T` of a row-major n x n SPD matrix (lower triangle written).
/// Returns false when a pivot is not positive.
pub fn cholesky(a: &mut [f64], n: usize) -> bool {
    for j in 0..n {
        let (head, tail) = a.split_at_mut((j + 1) * n);
        let row_j = &mut head[j * n..];
        let d = row_j[j] - dot(&row_j[..j], &row_j[..j]);
        if d.is_nan() || d <= 0.0 {
            return false;
        }
        let d = d.sqrt();
        row_j[j] = d;
        let row_j = &row_j[..j];
        for row_i in tail.chunks_exact_mut(n) {
            row_i[j] = (row_i[j] - dot(&row_i[..j], row_j)) / d;
        }
    }
    true
}

/// Solves `L L^T x = b` in place, with `l` from [`cholesky`].
pub fn cholesky_solve(l: &[f64], n: usize, x: &mut [f64]) {
    for i in 0..n {
        x[i] = (x[i] - dot(&l[i * n..i * n + i], &x[..i])) / l[i * n + i];
    }
    // L^T x = y by columns of L^T (rows of L, contiguous): x_i = y_i / L_ii, then
    // y_k -= L_ik x_i for k < i.
    for i in (0..n).rev() {
        let xi = x[i] / l[i * n + i];
        x[i] = xi;
        for (xk, lik) in x[..i].iter_mut().zip(&l[i * n..i * n + i]) {
            *xk -= lik * xi;
        }
    }
}

/// Cholesky with a growing ridge: factors `A + lambda I`, starting from
/// `lambda = 1e-12 * (trace / n)` and multiplying by 100 until it succeeds. Returns the ridge.
pub fn cholesky_ridge(a: &[f64], n: usize, out: &mut [f64]) -> f64 {
    let trace: f64 = (0..n).map(|i| a[i * n + i]).sum::<f64>().abs();
    let base = (trace / n as f64).max(1e-300);
    let mut lambda = 0.0;
    loop {
        out.copy_from_slice(a);
        for i in 0..n {
            out[i * n + i] += lambda;
        }
        if cholesky(out, n) {
            return lambda;
        }
        lambda = if lambda == 0.0 {
            1e-12 * base
        } else {
            lambda * 100.0
        };
        if !lambda.is_finite() {
            // Not a number anywhere: give the identity so callers stay finite.
            out.fill(0.0);
            for i in 0..n {
                out[i * n + i] = 1.0;
            }
            return f64::INFINITY;
        }
    }
}

/// Deterministic pseudo-random numbers (SplitMix64), for reproducible starts.
pub struct SplitMix(pub u64);

impl SplitMix {
    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let u = self.uniform().max(1e-300);
        let v = self.uniform();
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_solves() {
        let a = [4.0, 2.0, 2.0, 3.0];
        let mut l = a;
        assert!(cholesky(&mut l, 2));
        let mut x = [2.0, 1.0];
        cholesky_solve(&l, 2, &mut x);
        // 4x + 2y = 2, 2x + 3y = 1 -> x = 0.5, y = 0.
        assert!((x[0] - 0.5).abs() < 1e-14 && x[1].abs() < 1e-14);
    }

    #[test]
    fn block_products_match_plain_ones() {
        let mut rng = SplitMix(1);
        let a = DMatrix::from_fn(5000, 7, |_, _| rng.normal());
        let b = DMatrix::from_fn(5000, 3, |_, _| rng.normal());
        assert!((mul_tn(&a, &b) - a.tr_mul(&b)).amax() < 1e-9);
    }
}
