//! Step 4 of the fit: a minimum-volume enclosing simplex (MVES) that makes the weights
//! non-negative without changing the reconstruction.
//!
//! After step 3 every vertex has affine weights `z_i` (`1^T z_i = 1`, possibly negative) with
//! respect to the h handles. Any simplex `S` (h x h, columns = new handles in these
//! coordinates, each column summing to one) that contains every `z_i` gives new handles
//! `F S` and weights `w_i = Q z_i >= 0` with `Q = S^{-1}`, and `F S w_i = F z_i`: the same
//! reconstruction. The smallest such simplex gives the sparsest weights:
//!
//! `minimise -log|det Q|  subject to  Q Z >= 0,  1^T Q = 1^T`
//!
//! solved by a log-barrier interior-point method: for increasing `t`, minimise
//! `phi_t(Q) = -log|det Q| - (1/t) sum_ik log (Q Z)_ik` by Newton steps with the barrier's
//! exact per-row Hessian `(1/t) sum_i z_i z_i^T / (Q Z)_ik^2` plus the diagonal blocks of the
//! log-det Hessian (`q_k q_k^T`, `q_k` = column k of `Q^{-1}`), the equality kept by a Lagrange
//! multiplier, and a line search that stays strictly feasible and requires Armijo decrease.
//! Volumes measured in these coordinates differ from volumes in the flat by a constant factor,
//! so the minimiser is the same.

use nalgebra::DMatrix;
use rayon::prelude::*;

use super::linalg;

/// Outcome of the simplex step.
pub(crate) struct Simplex {
    /// `S = Q^{-1}`: column j is new handle j in the old handles' affine coordinates.
    pub s: DMatrix<f64>,
    /// Non-negative weights, row-major N x h, summing to one per vertex.
    pub weights: Vec<f64>,
    /// Volume of the final simplex relative to the feasible start.
    pub volume_ratio: f64,
    /// Newton iterations used.
    pub iterations: usize,
}

fn log_abs_det(q: &DMatrix<f64>) -> Option<f64> {
    let lu = q.clone().lu();
    let mut acc = 0.0;
    for k in 0..q.nrows() {
        let d = lu.u()[(k, k)];
        if d == 0.0 || !d.is_finite() {
            return None;
        }
        acc += d.abs().ln();
    }
    Some(acc)
}

/// `phi_t(Q)`, or `None` outside the feasible region.
fn objective(q: &DMatrix<f64>, z: &DMatrix<f64>, t: f64) -> Option<f64> {
    let w = q * z;
    let mut barrier = 0.0;
    for &x in w.iter() {
        if !(x > 0.0) {
            return None;
        }
        barrier += x.ln();
    }
    Some(-log_abs_det(q)? - barrier / t)
}

/// Finds the minimum-volume simplex enclosing the affine weights `z` (row-major N x h).
pub(crate) fn min_volume_simplex(z_rows: &[f64], n: usize, h: usize) -> Simplex {
    if h == 1 {
        return Simplex {
            s: DMatrix::identity(1, 1),
            weights: vec![1.0; n],
            volume_ratio: 1.0,
            iterations: 0,
        };
    }
    let z = DMatrix::from_fn(h, n, |k, i| z_rows[i * h + k]);
    // Feasible start: the current handles' simplex blown up about its centroid until every
    // point is strictly inside: w = c + (z - c) / alpha, c = 1/h.
    let worst = z_rows.iter().fold(0f64, |m, &x| m.max(1.0 - h as f64 * x));
    let alpha = worst.max(1.0) * 1.001 + 1e-9;
    let mut q = DMatrix::from_element(h, h, (1.0 - 1.0 / alpha) / h as f64) + DMatrix::identity(h, h) / alpha;
    let start_log_det = log_abs_det(&q).unwrap_or(0.0);
    let mut t = n as f64;
    let gap = 1e-5;
    let mut iterations = 0;
    let hf = h as f64;
    loop {
        for _ in 0..60 {
            iterations += 1;
            let w = &q * &z; // h x N, strictly positive
            let Some(qinv) = q.clone().try_inverse() else { break };
            let inv_w = w.map(|x| 1.0 / x);
            // Gradient: -Q^{-T} - (1/t) (1/W) Z^T.
            let grad = -qinv.transpose() - (&inv_w * z.transpose()) / t;
            // Per-row Hessian blocks and their solves.
            let blocks: Vec<(Vec<f64>, Vec<f64>, Vec<f64>)> = (0..h)
                .into_par_iter()
                .map(|k| {
                    let mut zs = z.clone();
                    for (i, mut col) in zs.column_iter_mut().enumerate() {
                        col *= inv_w[(k, i)];
                    }
                    let mut hk = &zs * zs.transpose() / t;
                    let qk = qinv.column(k);
                    hk += qk * qk.transpose();
                    let hk_rows: Vec<f64> = hk.iter().copied().collect();
                    let mut l = vec![0f64; h * h];
                    linalg::cholesky_ridge(&hk_rows, h, &mut l);
                    let mut hg: Vec<f64> = grad.row(k).iter().copied().collect();
                    linalg::cholesky_solve(&l, h, &mut hg);
                    (l, hg, hk_rows)
                })
                .collect();
            // Lagrange multiplier for sum_k d_k = 0: lambda = -(sum H^-1)^-1 (sum H^-1 g).
            let mut hinv_sum = DMatrix::<f64>::zeros(h, h);
            let mut hg_sum = DMatrix::<f64>::zeros(h, 1);
            for (l, hg, _) in &blocks {
                for c in 0..h {
                    let mut e = vec![0f64; h];
                    e[c] = 1.0;
                    linalg::cholesky_solve(l, h, &mut e);
                    for r in 0..h {
                        hinv_sum[(r, c)] += e[r];
                    }
                    hg_sum[c] += hg[c];
                }
            }
            let lambda = match hinv_sum.clone().cholesky() {
                Some(ch) => -ch.solve(&hg_sum),
                None => -hinv_sum.clone().pseudo_inverse(1e-14).map(|p| p * &hg_sum).unwrap_or(hg_sum.clone()),
            };
            let mut d = DMatrix::<f64>::zeros(h, h);
            for (k, (l, _, _)) in blocks.iter().enumerate() {
                let mut v: Vec<f64> = (0..h).map(|c| grad[(k, c)] + lambda[c]).collect();
                linalg::cholesky_solve(l, h, &mut v);
                for c in 0..h {
                    d[(k, c)] = -v[c];
                }
            }
            // Newton decrement.
            let slope: f64 = grad.component_mul(&d).sum();
            if -slope / 2.0 < 1e-10 {
                break;
            }
            // Largest step keeping every weight positive, then Armijo backtracking.
            let wd = &d * &z;
            let mut s_max = f64::INFINITY;
            for (x, dx) in w.iter().zip(wd.iter()) {
                if *dx < 0.0 {
                    s_max = s_max.min(-x / dx);
                }
            }
            let mut step = (0.99 * s_max).min(1.0);
            let f0 = objective(&q, &z, t).unwrap_or(f64::INFINITY);
            let mut accepted = false;
            for _ in 0..40 {
                let cand = &q + &d * step;
                if let Some(f) = objective(&cand, &z, t)
                    && f <= f0 + 0.25 * step * slope
                {
                    q = cand;
                    accepted = true;
                    break;
                }
                step *= 0.5;
            }
            if !accepted {
                break;
            }
        }
        if n as f64 * hf / t < gap {
            break;
        }
        t *= 10.0;
    }
    // Keep the row-sum constraint exact against drift.
    let col_sums: Vec<f64> = (0..h).map(|c| q.column(c).sum()).collect();
    for c in 0..h {
        let fix = (1.0 - col_sums[c]) / hf;
        q.column_mut(c).add_scalar_mut(fix);
    }
    let w = &q * &z;
    let mut weights = vec![0f64; n * h];
    for i in 0..n {
        let mut sum = 0.0;
        for k in 0..h {
            let x = w[(k, i)].max(0.0);
            weights[i * h + k] = x;
            sum += x;
        }
        if sum > 0.0 {
            for k in 0..h {
                weights[i * h + k] /= sum;
            }
        }
    }
    let end_log_det = log_abs_det(&q).unwrap_or(start_log_det);
    let s = q.clone().try_inverse().unwrap_or_else(|| DMatrix::identity(h, h));
    Simplex {
        s,
        weights,
        volume_ratio: (start_log_det - end_log_det).exp(),
        iterations,
    }
}
