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
//! per cent of the local optimum, and any enclosing simplex is a correct answer. A cloud of
//! more than [`BARRIER_POINTS`] points is solved on a subset of its extreme and spread
//! points, and the simplex found then has its facets moved onto the whole cloud.

use nalgebra::{DMatrix, DMatrixView, DVector};
use rayon::prelude::*;

use super::linalg;

/// Outcome of the simplex step.
pub(crate) struct Simplex {
    /// `S = Q^{-1}`: column j is new handle j in the old handles' affine coordinates.
    pub s: DMatrix<f64>,
    /// Non-negative weights, row-major N x h, summing to one per vertex.
    pub weights: Vec<f64>,
    /// The points left outside the simplex (wild points, see [`OUTLIER_FACTOR`]), with their
    /// barycentric (affine, some negative) weights: their `weights` above are clamped and
    /// renormalised, and need a least-squares solve of their own against the new handles.
    pub outside: Vec<(usize, Vec<f64>)>,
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
    let worst = blocks(z.ncols())
        .into_par_iter()
        .map(|(s, len)| {
            let w = &*q * z.columns(s, len);
            w.iter().fold(0f64, |m, &x| m.max(1.0 - h * x))
        })
        .reduce(|| 0.0, f64::max);
    let beta = worst.max(1.0) * (1.0 + 1e-6) + 1e-12;
    if beta > 1.0 {
        *q /= beta;
        q.add_scalar_mut((1.0 - 1.0 / beta) / h);
    }
}

/// Points per block when the cloud streams through a product (`Q Z` a block at a time, so
/// that no second h x N matrix is made).
const POINTS: usize = 512;

/// The blocks `(start, len)` of [`POINTS`] points covering `0..n`.
fn blocks(n: usize) -> Vec<(usize, usize)> {
    (0..n.div_ceil(POINTS))
        .map(|b| (b * POINTS, POINTS.min(n - b * POINTS)))
        .collect()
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

/// What the barrier's gradient and Hessian need from the points at `Q`, with `W = Q Z`:
/// `(1/W) W^T` (h x h: entry `(a, b)` is `sum_i w_bi / w_ai`) and `V^T P` (h x h(h+1)/2), with
/// `P[i, (a, b)] = w_ai w_bi` (a <= b) and `V[i, k] = 1 / w_ik^2`, so that the barrier block
/// `B_k[a, b] = (V^T P)[k, (a, b)] / t`.
struct PointSums {
    reciprocal: DMatrix<f64>,
    pairs: DMatrix<f64>,
}

impl std::ops::AddAssign for PointSums {
    fn add_assign(&mut self, other: PointSums) {
        self.reciprocal += other.reciprocal;
        self.pairs += other.pairs;
    }
}

/// The pairs `(a, b)`, `a <= b`, of `h` handles, in the column order of [`PointSums::pairs`].
fn handle_pairs(h: usize) -> Vec<(usize, usize)> {
    (0..h).flat_map(|a| (a..h).map(move |b| (a, b))).collect()
}

/// [`PointSums`] at `q`, summed over fixed blocks of points, each block's `W` made from `z`
/// as it goes (no h x N matrix besides the cloud).
fn point_sums(q: &DMatrix<f64>, z: &DMatrix<f64>) -> PointSums {
    let h = q.nrows();
    let pairs = handle_pairs(h);
    let zero = PointSums {
        reciprocal: DMatrix::zeros(h, h),
        pairs: DMatrix::zeros(h, pairs.len()),
    };
    linalg::block_sum(z.ncols(), POINTS, zero, |s, len| {
        let w = q * z.columns(s, len);
        // The block's points are contiguous columns: point i's weights at i * h.
        let wc = w.as_slice();
        let mut p = vec![0f64; len * pairs.len()]; // len x pairs, column-major
        for (m, &(a, b)) in pairs.iter().enumerate() {
            let col = &mut p[m * len..(m + 1) * len];
            for (i, x) in col.iter_mut().enumerate() {
                *x = wc[a + i * h] * wc[b + i * h];
            }
        }
        let v: Vec<f64> = wc.iter().map(|x| 1.0 / (x * x)).collect(); // h x len
        PointSums {
            reciprocal: w.map(|x| 1.0 / x) * w.transpose(),
            pairs: DMatrix::from_vec(h, len, v) * DMatrix::from_vec(len, pairs.len(), p),
        }
    })
}

/// The barrier blocks `B_k = (1/t) sum_i w_i w_i^T / w_ik^2` for every k, from the sums
/// `V^T P` of [`PointSums`].
fn barrier_blocks(pairs: &DMatrix<f64>, t: f64) -> Vec<DMatrix<f64>> {
    let h = pairs.nrows();
    let order = handle_pairs(h);
    (0..h)
        .map(|k| {
            let mut b = DMatrix::zeros(h, h);
            for (m, &(a, c)) in order.iter().enumerate() {
                let x = pairs[(k, m)] / t;
                b[(a, c)] = x;
                b[(c, a)] = x;
            }
            b
        })
        .collect()
}

/// Along the direction `e` from `q`: every point's relative change of weight
/// `r = (E W) / W` (h x N, the only h x N matrix the line search keeps), and the largest step
/// `s` with every `1 + s r` positive, `min -1 / r` over negative `r`.
fn step_ratios(q: &DMatrix<f64>, e: &DMatrix<f64>, z: &DMatrix<f64>) -> (Vec<f64>, f64) {
    let h = q.nrows();
    let mut ratios = vec![0f64; z.len()];
    let s_max = ratios
        .par_chunks_mut(h * POINTS)
        .zip(blocks(z.ncols()))
        .map(|(out, (s, len))| {
            let w = q * z.columns(s, len);
            let ew = e * &w;
            let mut s_max = f64::INFINITY;
            for ((r, x), dx) in out.iter_mut().zip(w.iter()).zip(ew.iter()) {
                *r = dx / x;
                if *r < 0.0 {
                    s_max = s_max.min(-1.0 / *r);
                }
            }
            s_max
        })
        .reduce(|| f64::INFINITY, f64::min);
    (ratios, s_max)
}

/// `sum log(1 + s r)` over the ratios `r` (the barrier's change along a step), or `None`
/// when a `1 + s r` is not positive. Parallel over fixed chunks summed in order (the same
/// result on any thread count), one logarithm per run of factors whose product stays in range.
fn log_ratio_sum(ratios: &[f64], s: f64) -> Option<f64> {
    const CHUNK: usize = 1 << 14;
    const RUN: usize = 16;
    let parts: Vec<Option<f64>> = ratios
        .par_chunks(CHUNK)
        .map(|ratios| {
            let mut sum = 0.0;
            for run in ratios.chunks(RUN) {
                let mut product = 1.0;
                for r in run {
                    let factor = 1.0 + s * r;
                    if factor <= 0.0 || !factor.is_finite() {
                        return None;
                    }
                    product *= factor;
                }
                if product.is_normal() {
                    sum += product.ln();
                } else {
                    sum += run.iter().map(|r| (1.0 + s * r).ln()).sum::<f64>();
                }
            }
            Some(sum)
        })
        .collect();
    parts.into_iter().sum()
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
    fn new(pairs: &DMatrix<f64>, t: f64) -> Newton {
        let h = pairs.nrows();
        let blocks = barrier_blocks(pairs, t);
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
            let sums = point_sums(q, z);
            let g = -&identity - sums.reciprocal / t;
            let newton = Newton::new(&sums.pairs, t);
            let e = newton.direction(&g);
            let slope = g.dot(&e);
            if -slope / 2.0 < NEWTON_TOLERANCE {
                break;
            }
            // Largest step keeping every weight positive, then Armijo backtracking on
            // phi(s) - phi(0) = -log|det(I + sE)| - (1/t) sum log(1 + s (EW)/W).
            let (ratios, s_max) = step_ratios(q, &e, z);
            let mut step = (0.99 * s_max).min(1.0);
            let mut accepted = false;
            for _ in 0..30 {
                let det = log_abs_det(&(&identity + &e * step));
                let barrier = log_ratio_sum(&ratios, step);
                if let (Some(barrier), Some(det)) = (barrier, det)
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

/// Points farther from the mean than this many times the median distance (in whitened
/// coordinates) do not bound the simplex. On elephant-gallop subdivided to 169k vertices,
/// 345 of them reached 17 to 47 times the median of 3.5 and stretched the handles so far that
/// 12-bit weights decoded at 1.6x the rig's error.
const OUTLIER_FACTOR: f64 = 5.0;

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
    // Per facet the least weight, and the largest weight in magnitude, block by block.
    let (lowest, spread) = blocks(z.ncols())
        .into_par_iter()
        .map(|(s, len)| {
            let w = &*q * z.columns(s, len);
            let lowest: Vec<f64> = (0..h).map(|k| w.row(k).min()).collect();
            (lowest, w.amax())
        })
        .reduce(
            || (vec![f64::INFINITY; h], 0.0),
            |(a, sa), (b, sb)| {
                (
                    a.iter().zip(&b).map(|(x, y)| x.min(*y)).collect(),
                    sa.max(sb),
                )
            },
        );
    let spread = spread.max(1e-300);
    let m: Vec<f64> = lowest.iter().map(|l| l - 1e-3 * spread).collect();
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

/// Finds the minimum-volume simplex enclosing the affine weights `z` (row-major N x h), but for
/// wild points (beyond [`OUTLIER_FACTOR`] times the median whitened distance), unless listed
/// in `forced`.
///
/// The problem is affine-invariant, so it is solved on whitened points: with `m` the mean of
/// the `z_i` and `U diag(sigma) U^T` the eigen-decomposition of their scatter (restricted to
/// the sum-zero directions), `z~_i = c + V diag(1/sigma) U^T (z_i - m)` spreads the points
/// evenly in every direction (`c = 1/h'`, `V` a sum-zero basis). Directions with no spread
/// (`sigma` below `1e-9` of the largest) are dropped: those handles are redundant, and the
/// simplex has `h' < h` vertices. The simplex found, `S~`, maps back to
/// `S = (A + b 1^T) S~` with `A = U diag(sigma) V^T`, `b = m - A c`.
pub(crate) fn min_volume_simplex(z_rows: &[f64], n: usize, h: usize, forced: &[usize]) -> Simplex {
    // Column i is z_i; the cloud is only ever read a block at a time, so that besides the
    // caller's rows at most the whitened cloud and the barrier's weights are N x h.
    let z = DMatrixView::from_slice(z_rows, h, n);
    let Some(wh) = Whitening::of(&z) else {
        // Every vertex has the same weights: one handle, F m.
        let mean = z.column_mean();
        return Simplex {
            s: DMatrix::from_fn(h, 1, |k, _| mean[k]),
            weights: vec![1.0; n],
            outside: Vec::new(),
            volume_ratio: 1.0,
            iterations: 0,
        };
    };
    let hp = wh.dims();
    let mut cloud = vec![0f64; hp * n];
    cloud
        .par_chunks_mut(hp * POINTS)
        .zip(blocks(n))
        .for_each(|(out, (s, len))| out.copy_from_slice(wh.whitened(&z, s, len).as_slice()));
    let zt = enclosed_cloud(cloud, hp, forced);
    // The barrier runs on a subset of a large cloud ([`BARRIER_POINTS`]); the simplex it finds
    // then has its facets moved onto the whole cloud.
    let subset = barrier_subset(&zt);
    let zb = subset.as_ref().unwrap_or(&zt);
    let start = start_simplex(&wh, h, zb);
    let (mut qt, iterations, start_log_det) = solve(zb, start);
    if subset.is_some() {
        drop(subset);
        push_facets(&mut qt, &zt);
        enclose(&mut qt, &zt);
    }
    drop(zt);
    // Keep every column sum exactly one against round-off.
    for col in 0..hp {
        let fix = (1.0 - qt.column(col).sum()) / hp as f64;
        qt.column_mut(col).add_scalar_mut(fix);
    }
    let (weights, outside) = barycentric_weights(&qt, &wh, &z, n);
    let end_log_det = log_abs_det(&qt).unwrap_or(start_log_det);
    Simplex {
        s: wh.handles(&qt),
        weights,
        outside,
        volume_ratio: (start_log_det - end_log_det).exp(),
        iterations,
    }
}

/// The whitening of the weight cloud: `z~_i = c + P (z_i - m)` with `P = V diag(1/sigma)
/// U^T` (h' x h), from the cloud's mean `m` and its principal directions `U` (those above
/// round-off, at most h - 1), `V` an orthonormal basis of the sum-zero plane and `c` the
/// uniform point.
struct Whitening {
    mean: DVector<f64>,
    u: DMatrix<f64>,
    sigma: Vec<f64>,
    v: DMatrix<f64>,
    c: DMatrix<f64>,
    whiten: DMatrix<f64>,
}

impl Whitening {
    /// The whitening of `z`'s columns; `None` when they are all the same point.
    fn of(z: &DMatrixView<f64>) -> Option<Whitening> {
        let (h, n) = z.shape();
        let mean = z.column_mean();
        let scatter = linalg::block_sum(n, POINTS, DMatrix::zeros(h, h), |s, len| {
            let block = centred(z, &mean, s, len);
            &block * block.transpose()
        }) / n as f64;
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
            return None;
        }
        let u = DMatrix::from_fn(h, hp - 1, |r, c| eig.eigenvectors[(r, dims[c])]);
        let sigma: Vec<f64> = dims.iter().map(|&k| eig.eigenvalues[k].sqrt()).collect();
        let v = sum_zero_basis(hp);
        let c = DMatrix::from_element(hp, 1, 1.0 / hp as f64);
        let mut whiten = u.transpose();
        for (r, s) in sigma.iter().enumerate() {
            whiten.row_mut(r).scale_mut(1.0 / s);
        }
        let whiten = &v * whiten;
        Some(Whitening {
            mean,
            u,
            sigma,
            v,
            c,
            whiten,
        })
    }

    /// h': the simplex's vertices.
    fn dims(&self) -> usize {
        self.c.nrows()
    }

    /// Points `s..s + len` of `z`, whitened.
    fn whitened(&self, z: &DMatrixView<f64>, s: usize, len: usize) -> DMatrix<f64> {
        let mut block = &self.whiten * centred(z, &self.mean, s, len);
        for mut col in block.column_iter_mut() {
            col += &self.c;
        }
        block
    }

    /// The simplex back in weight space: `S = (A + b 1^T) Q^-1`, with `A = U diag(sigma)
    /// V^T` and `b = m - A c` undoing the whitening.
    fn handles(&self, qt: &DMatrix<f64>) -> DMatrix<f64> {
        let hp = self.dims();
        let st = qt
            .clone()
            .try_inverse()
            .unwrap_or_else(|| DMatrix::identity(hp, hp));
        let mut a = self.u.clone();
        for (col, s) in self.sigma.iter().enumerate() {
            a.column_mut(col).scale_mut(*s);
        }
        let a = a * self.v.transpose(); // h x h'
        let b = &self.mean - &a * &self.c;
        (&a + &b * DMatrix::from_element(1, hp, 1.0)) * st
    }
}

/// Columns `s..s + len` of `z`, less `mean`.
fn centred(z: &DMatrixView<f64>, mean: &DVector<f64>, s: usize, len: usize) -> DMatrix<f64> {
    let mut block = z.columns(s, len).into_owned();
    for mut col in block.column_iter_mut() {
        col -= mean;
    }
    block
}

/// The whitened cloud (h' x N, column-major in `cloud`) the simplex must enclose: wild points
/// left out, unless `forced` (a vertex whose local system is nearly singular gets affine
/// weights far along its weak direction, at almost no cost in reconstruction; such points
/// get their own non-negative weights afterwards, see `outside`). A point is wild past
/// [`OUTLIER_FACTOR`] times the median whitened distance from the centre (`V` is
/// orthonormal: `|z~_i - c| = |diag(1/sigma) U^T (z_i - m)|`).
fn enclosed_cloud(mut cloud: Vec<f64>, hp: usize, forced: &[usize]) -> DMatrix<f64> {
    let n = cloud.len() / hp;
    let norms: Vec<f64> = cloud
        .chunks_exact(hp)
        .map(|p| squared_distance_from_centre(p).sqrt())
        .collect();
    let mut sorted = norms.clone();
    sorted.sort_by(f64::total_cmp);
    let limit = OUTLIER_FACTOR * sorted[n / 2];
    drop(sorted);
    let mut enclose_anyway = vec![false; n];
    for &i in forced {
        enclose_anyway[i] = true;
    }
    let kept: Vec<usize> = (0..n)
        .filter(|&i| norms[i] <= limit || enclose_anyway[i])
        .collect();
    drop(norms);
    // Every point unless some are left out (compacted in place, in order).
    if kept.len() < n && kept.len() > hp {
        for (to, &i) in kept.iter().enumerate() {
            cloud.copy_within(i * hp..(i + 1) * hp, to * hp);
        }
        cloud.truncate(kept.len() * hp);
        cloud.shrink_to_fit();
    }
    DMatrix::from_vec(hp, cloud.len() / hp, cloud)
}

/// The barrier's start (h' x h', the inverse simplex `Q`): the better of two, each with its
/// facets moved onto the cloud `zb`.
fn start_simplex(wh: &Whitening, h: usize, zb: &DMatrix<f64>) -> DMatrix<f64> {
    let hp = wh.dims();
    // Start from the original handles' simplex: vertex k is the image of e_k.
    let mut vertices = DMatrix::<f64>::identity(h, h);
    for mut col in vertices.column_iter_mut() {
        col -= &wh.mean;
    }
    let mut vt = &wh.whiten * vertices;
    for mut col in vt.column_iter_mut() {
        col += &wh.c;
    }
    // Two starts, each with its facets moved onto the cloud, the smaller kept: the original
    // handles' simplex (with dropped directions the image has h points in h' dimensions:
    // the uniform simplex then), and the simplex of h extreme points of the cloud
    // ([`extreme_points`]). The first grows with the mesh (a few stray vertices stretch the
    // handles' gauge), and the barrier, capped at a few dozen Newton steps, does not recover
    // from a start that is far too large: on elephant-gallop subdivided to 169k vertices its
    // handles ended 300x the model's size away, so that every weight step cost 300x the error.
    let handles_start =
        if hp == h { vt.try_inverse() } else { None }.unwrap_or_else(|| DMatrix::identity(hp, hp));
    [handles_start, extreme_points(zb)]
        .into_iter()
        .map(|mut q| {
            push_facets(&mut q, zb);
            let v = log_abs_det(&q).unwrap_or(f64::NEG_INFINITY);
            (q, v)
        })
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(q, _)| q)
        .expect("two starts")
}

/// Every point's weights `Q z~_i` (its whitened point made again a block at a time), clamped
/// at zero and normalised, with the points that fell outside the simplex and their raw
/// weights.
fn barycentric_weights(
    qt: &DMatrix<f64>,
    wh: &Whitening,
    z: &DMatrixView<f64>,
    n: usize,
) -> (Vec<f64>, Vec<(usize, Vec<f64>)>) {
    let hp = wh.dims();
    let mut weights = vec![0f64; n * hp];
    let outside: Vec<(usize, Vec<f64>)> = weights
        .par_chunks_mut(hp * POINTS)
        .zip(blocks(n))
        .flat_map_iter(|(out, (s, len))| {
            let w = qt * wh.whitened(z, s, len);
            let mut outside = Vec::new();
            for (local, (row, w)) in out.chunks_exact_mut(hp).zip(w.column_iter()).enumerate() {
                if w.iter().any(|&x| x < -1e-9) {
                    outside.push((s + local, w.iter().copied().collect()));
                }
                let mut sum = 0.0;
                for (x, &wk) in row.iter_mut().zip(w.iter()) {
                    *x = wk.max(0.0);
                    sum += *x;
                }
                if sum > 0.0 {
                    row.iter_mut().for_each(|x| *x /= sum);
                }
            }
            outside
        })
        .collect();
    (weights, outside)
}

/// `|p - c|^2` for a whitened point `p` (h' coordinates) and the centre `c = 1/h'`: in these
/// coordinates the whitened distance from the cloud's mean.
fn squared_distance_from_centre(p: &[f64]) -> f64 {
    let centre = 1.0 / p.len() as f64;
    p.iter().map(|x| (x - centre).powi(2)).sum()
}

/// Points at most in the cloud the barrier works on. Its cost per Newton step is
/// `O(h^3)` per point (the barrier blocks), and a simplex is fixed by the cloud's extreme
/// points: past this many, the barrier runs on the [`BARRIER_POINTS`]` / 2` points farthest
/// from the cloud's centre and as many spread evenly over the others, and the simplex found
/// has its facets moved onto the whole cloud ([`push_facets`]), which it then encloses. On
/// elephant-gallop subdivided to 677k vertices (h = 30) the simplex took 80 of the fit's
/// 310 s.
const BARRIER_POINTS: usize = 1 << 16;

/// The cloud the barrier runs on when `z` (h x m, whitened) has more than
/// [`BARRIER_POINTS`] points, else `None` (the whole cloud).
fn barrier_subset(z: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let (hp, m) = z.shape();
    if m <= BARRIER_POINTS {
        return None;
    }
    let norms: Vec<f64> = z
        .as_slice()
        .chunks_exact(hp)
        .map(squared_distance_from_centre)
        .collect();
    let mut order: Vec<usize> = (0..m).collect();
    let far = BARRIER_POINTS / 2;
    // Farthest first (ties by index, so that the subset does not depend on the sort).
    order.select_nth_unstable_by(far, |&a, &b| norms[b].total_cmp(&norms[a]).then(a.cmp(&b)));
    let mut chosen = vec![false; m];
    for &i in &order[..far] {
        chosen[i] = true;
    }
    let others: Vec<usize> = (0..m).filter(|&i| !chosen[i]).collect();
    let spread = BARRIER_POINTS - far;
    for k in 0..spread {
        chosen[others[k * others.len() / spread]] = true;
    }
    let columns: Vec<usize> = (0..m).filter(|&i| chosen[i]).collect();
    Some(z.select_columns(&columns))
}

/// A simplex spanned by h points of the cloud (`z`: h x N, homogeneous, columns summing to
/// one), picked by successive projections (SPA, Gillis and Vavasis 2014): each pick is the
/// point farthest from the span of the earlier ones. On data that a simplex generated, the
/// picks are near its vertices, so the simplex they span, with its facets then pushed onto
/// the cloud, is close to the enclosing one. Returns `Q = S^{-1}` (the identity when the picks
/// are degenerate).
fn extreme_points(z: &DMatrix<f64>) -> DMatrix<f64> {
    let (h, n) = (z.nrows(), z.ncols());
    let mut residual = z.clone();
    let mut picked = Vec::with_capacity(h);
    for _ in 0..h {
        let norms: Vec<f64> = residual.column_iter().map(|c| c.norm_squared()).collect();
        let best = (0..n)
            .max_by(|&a, &b| norms[a].total_cmp(&norms[b]).then(b.cmp(&a)))
            .unwrap_or(0);
        picked.push(best);
        let norm = norms[best].sqrt();
        if norm == 0.0 || !norm.is_finite() {
            return DMatrix::identity(h, h);
        }
        let u = residual.column(best) / norm;
        // residual -= u (u^T residual), in place.
        let projection = residual.tr_mul(&u);
        residual.ger(-1.0, &u, &projection, 1.0);
    }
    let s = DMatrix::from_fn(h, h, |k, j| z[(k, picked[j])]);
    s.try_inverse().unwrap_or_else(|| DMatrix::identity(h, h))
}

/// MVES of points `z` (h x N, columns summing to one) by the barrier method, from the
/// simplex `start`, whose facets touch the cloud. Returns `Q`, the Newton iterations and
/// `log|det Q|` of the start.
fn solve(z: &DMatrix<f64>, start: DMatrix<f64>) -> (DMatrix<f64>, usize, f64) {
    let mut q = start;
    let start_log_det = log_abs_det(&q).unwrap_or(0.0);
    let iterations = barrier(&mut q, z, z.ncols() as f64, ROUNDS);
    // Round-off can leave a point a hair outside: grow the simplex to hold it.
    enclose(&mut q, z);
    (q, iterations, start_log_det)
}
#[cfg(test)]
mod tests {
    use super::*;

    /// Points that fill a known simplex (its h vertices among them), in the affine weights of
    /// handles that span them unevenly (see `a` below), as the fit's flat may give them.
    /// The minimum-volume simplex is the known one, so the weights it gives are the true
    /// `w_i` up to the order of the handles.
    fn skewed_cloud(h: usize, n: usize, skew: f64) -> (Vec<f64>, Vec<f64>) {
        let mut state = 12345u64;
        let mut uniform = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64) / (1u64 << 53) as f64
        };
        let mut w = vec![0f64; n * h];
        for i in 0..n {
            let row = &mut w[i * h..(i + 1) * h];
            if i < h {
                row[i] = 1.0; // the simplex's own vertices
            } else {
                // A sparse blend of three handles, like real skinning weights.
                for _ in 0..3 {
                    row[(uniform() * h as f64) as usize % h] += uniform();
                }
                let s: f64 = row.iter().sum();
                row.iter_mut().for_each(|x| *x /= s);
            }
        }
        // z_i = c + A (w_i - c): A scales the sum-zero directions unevenly, from 1 down to
        // 1 / skew, as a fit's gauge may.
        let c = 1.0 / h as f64;
        let v = sum_zero_basis(h);
        let scales = DMatrix::from_fn(h - 1, h - 1, |r, q| {
            if r == q {
                skew.powf(-(r as f64) / (h - 2) as f64)
            } else {
                0.0
            }
        });
        let a = &v * scales * v.transpose();
        let mut z = vec![0f64; n * h];
        for i in 0..n {
            let d = nalgebra::DVector::from_fn(h, |k, _| w[i * h + k] - c);
            let y = &a * d;
            for k in 0..h {
                z[i * h + k] = c + y[k];
            }
        }
        (z, w)
    }

    /// The largest difference between the simplex's weights and the true ones (row-major
    /// N x h), its handles matched to the true ones by the cloud's first h points (the true
    /// simplex's vertices).
    fn worst_weight_error(simplex: &Simplex, truth: &[f64], h: usize) -> f64 {
        let w = &simplex.weights;
        let order: Vec<usize> = (0..h)
            .map(|k| {
                (0..h)
                    .max_by(|&a, &b| w[k * h + a].total_cmp(&w[k * h + b]))
                    .unwrap()
            })
            .collect();
        let order = &order;
        w.chunks_exact(h)
            .zip(truth.chunks_exact(h))
            .flat_map(|(got, want)| (0..h).map(move |k| (got[order[k]] - want[k]).abs()))
            .fold(0.0, f64::max)
    }

    #[test]
    fn recovers_the_enclosing_simplex_from_a_far_start() {
        let (h, n) = (24, 5000);
        // Before the extreme-points start, the capped barrier ended with weights off by 0.95.
        let (z, truth) = skewed_cloud(h, n, 1e5);
        let simplex = min_volume_simplex(&z, n, h, &[]);
        assert_eq!(simplex.weights.len(), n * h);
        let worst = worst_weight_error(&simplex, &truth, h);
        assert!(worst < 0.02, "weights off by {worst}");
    }

    #[test]
    fn a_cloud_past_the_barrier_subset_is_enclosed_by_the_true_simplex() {
        // More points than the barrier takes: it runs on a subset, and the simplex it finds
        // must still hold every point and be the generating one.
        let (h, n) = (6, BARRIER_POINTS + 40_000);
        let (z, truth) = skewed_cloud(h, n, 1e3);
        let subset = barrier_subset(&DMatrix::from_column_slice(h, n, &z)).expect("a subset");
        assert_eq!(subset.ncols(), BARRIER_POINTS);
        let simplex = min_volume_simplex(&z, n, h, &[]);
        assert!(
            simplex.outside.is_empty(),
            "{} points outside",
            simplex.outside.len()
        );
        let worst = worst_weight_error(&simplex, &truth, h);
        assert!(worst < 0.02, "weights off by {worst}");
    }
}
