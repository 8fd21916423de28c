//! Steps 1 and 2 of the fit: per-vertex affine maps from one-rings, and the PCA start.
//!
//! Step 1 (one-ring fits): for vertex i with one-ring `S_i = {i} + neighbours`,
//! `M_i = sum_{k in S_i} r_k r_k^T` and `X_ip = (sum_{k in S_i} v_kp r_k^T) M_i^{-1}`; the fit's
//! cost is `sum_{k, p} |X_ip r_k - v_kp|^2`. Vertices with a singular `M_i` (a planar one-ring)
//! or a high cost, `sqrt(cost_i / (P d^2)) >= 1e-4`, are left out of step 2.
//!
//! Step 2 (PCA start): the mean `m` and the top h-1 principal directions `u_k` of the kept
//! `x_i in R^{12P}` give the handles `F = [m, m + u_1, ..., m + u_{h-1}]`. A randomised
//! subspace iteration on an evenly spread subsample of the kept vertices finds them, so no
//! N x N or 12P x 12P matrix is formed.

use nalgebra::{DMatrix, Matrix4, Vector4};
use rayon::prelude::*;

use super::linalg::{self, SplitMix};
use super::problem::Problem;
use crate::topology::OneRings;

/// Outcome of step 1.
pub(crate) struct LocalFits {
    /// Vertices kept for the PCA.
    pub kept: Vec<usize>,
    /// How many passed the HIS test (the rest of `kept` were the cheapest of the others).
    pub passed: usize,
}

/// `M_i` for the one-ring of `i`.
fn moment(pb: &Problem<'_>, rings: &OneRings, i: usize) -> Matrix4<f64> {
    let mut m = Matrix4::zeros();
    for k in std::iter::once(i as u32).chain(rings.ring(i).iter().copied()) {
        let r = Vector4::from(pb.rest[k as usize]);
        m += r * r.transpose();
    }
    m
}

/// `M_i^{-1}` (with a tiny ridge) and whether `M_i` is well conditioned.
fn moment_inverse(m: &Matrix4<f64>) -> (Matrix4<f64>, bool) {
    let eig = m.symmetric_eigen();
    let max = eig.eigenvalues.max();
    let min = eig.eigenvalues.min();
    let ok = min > 1e-8 * max;
    // A tiny ridge only where M is singular (planar rings): exact maps elsewhere.
    let ridge = if ok { 0.0 } else { 1e-10 * max.max(1e-300) };
    let inv = (m + Matrix4::identity() * ridge)
        .try_inverse()
        .unwrap_or_else(Matrix4::zeros);
    (inv, ok)
}

/// Runs `f(i, M^{-1})` for every row `Y_ip[a]` of vertex `i`: returns the cost of the local fit
/// and, when `store` is given, writes `x_i` (layout `x[b * 3P + 3p + a] = X_ip[a][b]`).
fn fit_vertex(
    pb: &Problem<'_>,
    rings: &OneRings,
    i: usize,
    minv: &Matrix4<f64>,
    mut store: Option<&mut [f64]>,
) -> f64 {
    let rows = 3 * pb.frames;
    let ring: Vec<usize> = std::iter::once(i)
        .chain(rings.ring(i).iter().map(|&k| k as usize))
        .collect();
    let mut cost = 0.0;
    for row in 0..rows {
        let mut y = Vector4::zeros();
        let mut vv = 0.0;
        for &k in &ring {
            let v = pb.value(k, row);
            vv += v * v;
            y += Vector4::from(pb.rest[k]) * v;
        }
        // X row = y^T M^{-1}; residual = sum v^2 - y^T M^{-1} y.
        let x = minv * y;
        cost += vv - y.dot(&x);
        if let Some(out) = store.as_deref_mut() {
            for b in 0..4 {
                out[b * rows + row] = x[b];
            }
        }
    }
    cost.max(0.0)
}

/// Step 1: local fits for every vertex; returns the vertices kept for the PCA.
pub(crate) fn local_fits(pb: &Problem<'_>, rings: &OneRings, handles: usize) -> LocalFits {
    let n = pb.vertices;
    let fits: Vec<(f64, bool)> = (0..n)
        .into_par_iter()
        .map(|i| {
            let (minv, ok) = moment_inverse(&moment(pb, rings, i));
            let ok = ok && !rings.ring(i).is_empty();
            (fit_vertex(pb, rings, i, &minv, None), ok)
        })
        .collect();
    // HIS's test, with d = 2 in normalised units.
    let threshold = 1e-4;
    let score = |c: f64| (c / (pb.frames as f64 * 4.0)).sqrt();
    let mut kept: Vec<usize> = (0..n)
        .filter(|&i| fits[i].1 && score(fits[i].0) < threshold)
        .collect();
    let passed = kept.len();
    let want = n.min((10 * handles).max(n / 10));
    if kept.len() < want {
        // Too few pass (deforming or planar meshes): take the cheapest, well-conditioned first.
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| {
            (!fits[a].1, fits[a].0)
                .partial_cmp(&(!fits[b].1, fits[b].0))
                .unwrap()
        });
        kept = order[..want].to_vec();
        kept.sort_unstable();
    }
    LocalFits { kept, passed }
}

/// Outcome of step 2.
pub(crate) struct Start {
    /// Handles in flat form, 3P x 4h (see `flat`).
    pub flat: DMatrix<f64>,
    /// Handles the data supports (at most the requested number).
    pub handles: usize,
}

/// Converts handle columns `f_j in R^{12P}` (layout `f[b * 3P + row]`) to the flat form
/// `W[row, b * h + j]`.
pub(crate) fn columns_to_flat(f: &DMatrix<f64>, rows: usize) -> DMatrix<f64> {
    let h = f.ncols();
    DMatrix::from_fn(rows, 4 * h, |row, c| f[(c / h * rows + row, c % h)])
}

/// Step 2: PCA start from the kept vertices' local transformations.
pub(crate) fn pca_start(
    pb: &Problem<'_>,
    rings: &OneRings,
    kept: &[usize],
    handles: usize,
) -> Start {
    let rows = 3 * pb.frames;
    let dim = 4 * rows;
    // Subsample evenly so that the stored transformations stay within ~16 MB.
    let budget = (2_000_000 / dim).max(4 * handles).max(64);
    let step = kept.len().div_ceil(budget).max(1);
    let sample: Vec<usize> = kept.iter().copied().step_by(step).collect();
    let k = sample.len();
    // Rows of X are the sampled x_i; filled as columns of X^T (contiguous), then transposed.
    let mut xt = DMatrix::<f64>::zeros(dim, k);
    xt.as_mut_slice()
        .par_chunks_mut(dim)
        .zip(sample.par_iter())
        .for_each(|(x, &i)| {
            let (minv, _) = moment_inverse(&moment(pb, rings, i));
            fit_vertex(pb, rings, i, &minv, Some(x));
        });
    // Centre: C^T = X^T - m 1^T, kept as dim x k so no transposed copy is made.
    let mean: Vec<f64> = (0..dim).map(|row| xt.row(row).mean()).collect();
    for mut col in xt.column_iter_mut() {
        for (x, m) in col.iter_mut().zip(&mean) {
            *x -= m;
        }
    }
    let ct = xt;
    let wanted = handles.saturating_sub(1);
    let r = (wanted + 10).min(k).min(dim);
    let mut dirs: Vec<Vec<f64>> = Vec::new();
    let mut singular_values = Vec::new();
    if r > 0 && wanted > 0 {
        // Randomised subspace iteration: Y = C Omega, then (C C^T) Y, orthonormalised.
        let mut rng = SplitMix(0x5EED);
        let omega = DMatrix::from_fn(dim, r, |_, _| rng.normal());
        let mut y = linalg::mul_tn(&ct, &omega); // k x r
        for _ in 0..4 {
            let q = y.qr().q();
            let z = &ct * q; // dim x r
            let qz = z.qr().q();
            y = linalg::mul_tn(&ct, &qz);
        }
        let q = y.qr().q(); // k x r
        let bt = &ct * q; // dim x r = (Q^T C)^T
        let svd = bt.svd(true, false);
        let u = svd.u.expect("requested U");
        let mut order: Vec<usize> = (0..svd.singular_values.len()).collect();
        order.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
        for &o in &order {
            singular_values.push(svd.singular_values[o]);
        }
        // The left singular vectors of B^T are the principal directions in R^{12P}.
        for &o in order.iter().take(wanted) {
            if svd.singular_values[o] <= 0.0 {
                break;
            }
            dirs.push(u.column(o).iter().copied().collect());
        }
    }
    // Rank: directions whose spread is negligible next to the data's own size add nothing.
    let scale = mean.iter().map(|x| x * x).sum::<f64>().sqrt() * (k as f64).sqrt();
    let significant = singular_values
        .iter()
        .take(dirs.len())
        .filter(|&&s| s > 1e-6 * scale.max(1e-300))
        .count();
    let handles = 1 + significant.min(wanted);
    let mut f = DMatrix::zeros(dim, handles);
    for row in 0..dim {
        f[(row, 0)] = mean[row];
        for j in 1..handles {
            f[(row, j)] = mean[row] + dirs[j - 1][row];
        }
    }
    Start {
        flat: columns_to_flat(&f, rows),
        handles,
    }
}
