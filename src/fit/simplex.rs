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
//! Volumes in these coordinates differ from volumes in the flat by a constant factor, so the
//! minimiser is the same. It is solved by a log-barrier interior-point method: for increasing
//! `t`, minimise `phi_t(Q) = -log|det Q| - (1/t) sum_ik log (Q Z)_ik` by Newton steps taken in
//! the relative coordinates `Q -> (I + E) Q`, where, with `W = Q Z`,
//!
//! - the gradient is `-I - (1/t) (1/W) W^T` (no inverse needed),
//! - the Hessian is `E -> [B_k e_k + (E^T)_k]_k` with the barrier blocks
//!   `B_k = (1/t) sum_i w_i w_i^T / w_ik^2` (row k) and the log-det part `tr(E^2)`,
//! - the constraint is `1^T E = 0`.
//!
//! The Newton system is solved by truncated preconditioned conjugate gradients (the
//! preconditioner: the block-diagonal part with the constraint kept by a Lagrange
//! multiplier; stopped at negative curvature, since the log-det term is not convex). A line
//! search keeps every weight strictly positive and requires Armijo decrease.
//!
//! The barrier runs three rounds (`t = N, 10 N, 100 N`): the volume is then within a few
//! per cent of the local optimum, and any enclosing simplex is a correct answer.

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

/// `log |det M|`, or `None` when singular.
fn log_abs_det(m: &DMatrix<f64>) -> Option<f64> {
    let lu = m.clone().lu();
    let u = lu.u();
    let mut acc = 0.0;
    for k in 0..m.nrows() {
        let d = u[(k, k)];
        if d == 0.0 || !d.is_finite() {
            return None;
        }
        acc += d.abs().ln();
    }
    Some(acc)
}

/// Grows the simplex about its centroid until every point is strictly inside:
/// `w -> c + (w - c) / beta`, `c = 1/h`, i.e. `Q -> Q / beta + (1 - 1/beta)/h 1 1^T`.
fn enclose(q: &mut DMatrix<f64>, z: &DMatrix<f64>) {
    let h = q.nrows() as f64;
    let w = &*q * z;
    let worst = w.iter().fold(0f64, |m, &x| m.max(1.0 - h * x));
    let beta = worst.max(1.0) * (1.0 + 1e-6) + 1e-12;
    if beta > 1.0 {
        *q /= beta;
        q.add_scalar_mut((1.0 - 1.0 / beta) / h);
    }
}

/// Projects onto `1^T X = 0` (removes each column's mean), against round-off in the
/// multiplier.
fn project(x: &mut DMatrix<f64>) {
    let h = x.nrows() as f64;
    for mut col in x.column_iter_mut() {
        let mean = col.sum() / h;
        col.add_scalar_mut(-mean);
    }
}

/// The barrier blocks `B_k = (1/t) sum_i w_i w_i^T / w_ik^2` for every k at once, as one
/// product: with `P[i, (a, b)] = w_ai w_bi` (a <= b) and `V[i, k] = 1 / w_ik^2`,
/// `B_k[a, b] = (V^T P)[k, (a, b)] / t`, summed over fixed blocks of points.
fn barrier_blocks(w: &DMatrix<f64>, t: f64) -> Vec<DMatrix<f64>> {
    const POINTS: usize = 512;
    let (h, n) = (w.nrows(), w.ncols());
    let pairs: Vec<(usize, usize)> = (0..h).flat_map(|a| (a..h).map(move |b| (a, b))).collect();
    let chunks: Vec<(usize, usize)> = (0..n.div_ceil(POINTS))
        .map(|c| (c * POINTS, POINTS.min(n - c * POINTS)))
        .collect();
    let parts: Vec<DMatrix<f64>> = chunks
        .into_par_iter()
        .map(|(s, len)| {
            let p = DMatrix::from_fn(len, pairs.len(), |i, m| {
                w[(pairs[m].0, s + i)] * w[(pairs[m].1, s + i)]
            });
            let v = DMatrix::from_fn(h, len, |k, i| 1.0 / (w[(k, s + i)] * w[(k, s + i)]));
            v * p
        })
        .collect();
    let mut acc = DMatrix::zeros(h, pairs.len());
    for part in parts {
        acc += part;
    }
    (0..h)
        .map(|k| {
            let mut b = DMatrix::zeros(h, h);
            for (m, &(a, c)) in pairs.iter().enumerate() {
                let x = acc[(k, m)] / t;
                b[(a, c)] = x;
                b[(c, a)] = x;
            }
            b
        })
        .collect()
}

/// Per-Newton-step data: the barrier blocks and the preconditioner.
struct Newton {
    h: usize,
    blocks: Vec<DMatrix<f64>>,
    /// Cholesky factors (row-major) of `M_k = B_k + e_k e_k^T`.
    factors: Vec<Vec<f64>>,
    /// Cholesky factor of `sum_k M_k^{-1}`.
    schur: Vec<f64>,
}

impl Newton {
    fn new(w: &DMatrix<f64>, t: f64) -> Newton {
        let h = w.nrows();
        let blocks = barrier_blocks(w, t);
        let factors: Vec<Vec<f64>> = blocks
            .iter()
            .enumerate()
            .map(|(k, b)| {
                let mut m: Vec<f64> = b.iter().copied().collect();
                m[k * h + k] += 1.0;
                let mut l = vec![0f64; h * h];
                linalg::cholesky_ridge(&m, h, &mut l);
                l
            })
            .collect();
        let mut sum = vec![0f64; h * h];
        let mut e = vec![0f64; h];
        for l in &factors {
            for c in 0..h {
                e.fill(0.0);
                e[c] = 1.0;
                linalg::cholesky_solve(l, h, &mut e);
                for r in 0..h {
                    sum[r * h + c] += e[r];
                }
            }
        }
        let mut schur = vec![0f64; h * h];
        linalg::cholesky_ridge(&sum, h, &mut schur);
        Newton {
            h,
            blocks,
            factors,
            schur,
        }
    }

    /// The Hessian applied to `e`: row k is `B_k e_k + (E^T)_k`.
    fn apply(&self, e: &DMatrix<f64>) -> DMatrix<f64> {
        let mut out = e.transpose();
        for k in 0..self.h {
            let row = e.row(k).transpose();
            let bk = &self.blocks[k] * row;
            for c in 0..self.h {
                out[(k, c)] += bk[c];
            }
        }
        out
    }

    /// Constraint preconditioner: minimises `sum_k (x_k^T M_k x_k / 2 - r_k . x_k)` subject to
    /// `sum_k x_k = 0`: `x_k = M_k^{-1} (r_k - lambda)`, `(sum M_k^{-1}) lambda = sum M_k^{-1} r_k`.
    fn precondition(&self, r: &DMatrix<f64>) -> DMatrix<f64> {
        let h = self.h;
        let mut x = DMatrix::zeros(h, h);
        let mut sum = vec![0f64; h];
        let mut v = vec![0f64; h];
        for k in 0..h {
            for c in 0..h {
                v[c] = r[(k, c)];
            }
            linalg::cholesky_solve(&self.factors[k], h, &mut v);
            for c in 0..h {
                x[(k, c)] = v[c];
                sum[c] += v[c];
            }
        }
        linalg::cholesky_solve(&self.schur, h, &mut sum); // lambda
        for k in 0..h {
            v.copy_from_slice(&sum);
            linalg::cholesky_solve(&self.factors[k], h, &mut v);
            for c in 0..h {
                x[(k, c)] -= v[c];
            }
        }
        project(&mut x);
        x
    }

    /// Truncated preconditioned CG for `min <g, E> + <E, H E>/2` with `1^T E = 0`.
    fn direction(&self, g: &DMatrix<f64>) -> DMatrix<f64> {
        let h = self.h;
        let mut e = DMatrix::zeros(h, h);
        let mut r = -g;
        let mut z = self.precondition(&r);
        let mut p = z.clone();
        let mut rz = r.dot(&z);
        let rz0 = rz;
        for it in 0..50 {
            let ap = self.apply(&p);
            let curvature = p.dot(&ap);
            if curvature <= 0.0 || !curvature.is_finite() {
                if it == 0 {
                    e = p;
                }
                break;
            }
            let alpha = rz / curvature;
            e += &p * alpha;
            r -= &ap * alpha;
            z = self.precondition(&r);
            let rz_new = r.dot(&z);
            if rz_new <= 1e-12 * rz0 {
                break;
            }
            p = &z + &p * (rz_new / rz);
            rz = rz_new;
        }
        e
    }
}

/// Minimises `phi_t` on the points `z` (h x m) from a strictly feasible `q`, for increasing t.
/// Returns the Newton iterations used.
fn barrier(q: &mut DMatrix<f64>, z: &DMatrix<f64>, t0: f64, rounds: usize) -> usize {
    let h = q.nrows();
    let mut t = t0;
    let mut iterations = 0;
    let identity = DMatrix::<f64>::identity(h, h);
    for round in 0..rounds {
        if round > 0 {
            t *= T_FACTOR;
        }
        for _ in 0..NEWTON_CAP {
            iterations += 1;
            let w = &*q * z;
            let inv_w = w.map(|x| 1.0 / x);
            let g = -&identity - (&inv_w * w.transpose()) / t;
            let newton = Newton::new(&w, t);
            let e = newton.direction(&g);
            let slope = g.dot(&e);
            if -slope / 2.0 < NEWTON_TOLERANCE {
                break;
            }
            // Largest step keeping every weight positive, then Armijo backtracking on
            // phi(s) - phi(0) = -log|det(I + sE)| - (1/t) sum log(1 + s (EW)/W).
            let ew = &e * &w;
            let mut s_max = f64::INFINITY;
            for (x, dx) in w.iter().zip(ew.iter()) {
                if *dx < 0.0 {
                    s_max = s_max.min(-x / dx);
                }
            }
            let mut step = (0.99 * s_max).min(1.0);
            let mut accepted = false;
            for _ in 0..30 {
                let det = log_abs_det(&(&identity + &e * step));
                let mut barrier = 0.0;
                let mut feasible = true;
                for (x, dx) in w.iter().zip(ew.iter()) {
                    let ratio = 1.0 + step * dx / x;
                    if ratio <= 0.0 {
                        feasible = false;
                        break;
                    }
                    barrier += ratio.ln();
                }
                if let (true, Some(det)) = (feasible, det)
                    && -det - barrier / t <= 0.25 * step * slope
                {
                    accepted = true;
                    break;
                }
                step *= 0.5;
            }
            if !accepted {
                break;
            }
            *q += &e * &*q * step;
        }
    }
    iterations
}

/// Rounds of the barrier method.
const ROUNDS: usize = 3;

/// Growth of the barrier parameter per round.
const T_FACTOR: f64 = 10.0;
/// Newton iterations per round at most.
const NEWTON_CAP: usize = 12;
/// A round ends when half the Newton decrement is below this (objective units: log-volume).
const NEWTON_TOLERANCE: f64 = 1e-5;

/// Moves every facet to the nearest point (out or in), so the simplex touches the cloud on
/// every side: `w_k -> (w_k - m_k) / (1 - sum m)` with `m_k` a hair below `min_i w_ik`.
fn push_facets(q: &mut DMatrix<f64>, z: &DMatrix<f64>) {
    let h = q.nrows();
    let w = &*q * z;
    let spread = w.amax().max(1e-300);
    let m: Vec<f64> = (0..h).map(|k| w.row(k).min() - 1e-3 * spread).collect();
    let total: f64 = m.iter().sum();
    for k in 0..h {
        let mut row = q.row_mut(k);
        row.add_scalar_mut(-m[k]);
    }
    *q /= 1.0 - total;
}

/// An orthonormal basis (h x (h-1)) of the vectors that sum to zero in R^h.
fn sum_zero_basis(h: usize) -> DMatrix<f64> {
    let mut m = DMatrix::<f64>::identity(h, h);
    m.column_mut(0).fill(1.0);
    let q = m.qr().q();
    q.columns(1, h - 1).into_owned()
}

/// Finds the minimum-volume simplex enclosing the affine weights `z` (row-major N x h).
///
/// The problem is affine-invariant, so it is solved on whitened points: with `m` the mean of
/// the `z_i` and `U diag(sigma) U^T` the eigen-decomposition of their scatter (restricted to
/// the sum-zero directions), `z~_i = c + V diag(1/sigma) U^T (z_i - m)` spreads the points
/// evenly in every direction (`c = 1/h'`, `V` a sum-zero basis). Directions with no spread
/// (`sigma` below `1e-9` of the largest) are dropped: those handles are redundant, and the
/// simplex has `h' < h` vertices. The simplex found, `S~`, maps back to
/// `S = (A + b 1^T) S~` with `A = U diag(sigma) V^T`, `b = m - A c`.
pub(crate) fn min_volume_simplex(z_rows: &[f64], n: usize, h: usize) -> Simplex {
    let z = DMatrix::from_fn(h, n, |k, i| z_rows[i * h + k]);
    let mean = z.column_mean();
    let mut zc = z.clone();
    for mut col in zc.column_iter_mut() {
        col -= &mean;
    }
    let scatter = (&zc * zc.transpose()) / n as f64;
    let eig = scatter.symmetric_eigen();
    let mut order: Vec<usize> = (0..h).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let top = eig.eigenvalues[order[0]].max(0.0);
    let dims: Vec<usize> = order
        .iter()
        .copied()
        .filter(|&k| eig.eigenvalues[k] > 1e-18 * top && top > 0.0)
        .take(h - 1)
        .collect();
    let hp = dims.len() + 1;
    if hp == 1 {
        // Every vertex has the same weights: one handle, F m.
        return Simplex {
            s: DMatrix::from_fn(h, 1, |k, _| mean[k]),
            weights: vec![1.0; n],
            volume_ratio: 1.0,
            iterations: 0,
        };
    }
    let u = DMatrix::from_fn(h, hp - 1, |r, c| eig.eigenvectors[(r, dims[c])]);
    let sigma: Vec<f64> = dims.iter().map(|&k| eig.eigenvalues[k].sqrt()).collect();
    let v = sum_zero_basis(hp);
    let c = DMatrix::from_element(hp, 1, 1.0 / hp as f64);
    let mut coords = u.transpose() * &zc; // (h'-1) x N
    for (r, s) in sigma.iter().enumerate() {
        coords.row_mut(r).scale_mut(1.0 / s);
    }
    let mut zt = &v * coords;
    for mut col in zt.column_iter_mut() {
        col += &c;
    }
    // Start from the original handles' simplex: vertex k is the image of e_k.
    let mut vertices = DMatrix::<f64>::identity(h, h);
    for mut col in vertices.column_iter_mut() {
        col -= &mean;
    }
    let mut vc = u.tr_mul(&vertices);
    for (r, s) in sigma.iter().enumerate() {
        vc.row_mut(r).scale_mut(1.0 / s);
    }
    let mut vt = &v * vc;
    for mut col in vt.column_iter_mut() {
        col += &c;
    }
    // With dropped directions the image has h points in h' dimensions: start from the
    // uniform simplex then.
    let start =
        if hp == h { vt.try_inverse() } else { None }.unwrap_or_else(|| DMatrix::identity(hp, hp));
    let (mut qt, iterations, start_log_det) = solve(&zt, start);
    // Keep every column sum exactly one against round-off.
    for col in 0..hp {
        let fix = (1.0 - qt.column(col).sum()) / hp as f64;
        qt.column_mut(col).add_scalar_mut(fix);
    }
    let w = &qt * &zt;
    let mut weights = vec![0f64; n * hp];
    for i in 0..n {
        let mut sum = 0.0;
        for k in 0..hp {
            let x = w[(k, i)].max(0.0);
            weights[i * hp + k] = x;
            sum += x;
        }
        if sum > 0.0 {
            for k in 0..hp {
                weights[i * hp + k] /= sum;
            }
        }
    }
    let end_log_det = log_abs_det(&qt).unwrap_or(start_log_det);
    let st = qt
        .clone()
        .try_inverse()
        .unwrap_or_else(|| DMatrix::identity(hp, hp));
    let mut a = u.clone();
    for (col, s) in sigma.iter().enumerate() {
        a.column_mut(col).scale_mut(*s);
    }
    let a = a * v.transpose(); // h x h'
    let b = &mean - &a * &c;
    let s = (&a + &b * DMatrix::from_element(1, hp, 1.0)) * st;
    Simplex {
        s,
        weights,
        volume_ratio: (start_log_det - end_log_det).exp(),
        iterations,
    }
}

/// MVES of points `z` (h x N, columns summing to one) by the barrier method, from the
/// simplex `start` with its facets moved onto the cloud. Returns `Q`, the Newton iterations
/// and `log|det Q|` of the start.
fn solve(z: &DMatrix<f64>, start: DMatrix<f64>) -> (DMatrix<f64>, usize, f64) {
    let mut q = start;
    push_facets(&mut q, z);
    let start_log_det = log_abs_det(&q).unwrap_or(0.0);
    let iterations = barrier(&mut q, z, z.ncols() as f64, ROUNDS);
    // Round-off can leave a point a hair outside: grow the simplex to hold it.
    enclose(&mut q, z);
    (q, iterations, start_log_det)
}
