//! Step 3 of the fit: alternating local/global optimisation of the handle flat.
//!
//! The handles are held in flat form `W` (3P x 4h): `W[3p + a, b h + j] = T_jp[a][b]`, so that
//! vertex i's reconstruction in output row `3p + a` is `(r_i kron z_i) . W[3p + a, :]`.
//!
//! Energy `E(W, z) = sum_i s_i ||G_i z_i - v_i||^2` with `1^T z_i = 1`, where column j of
//! `G_i` (3P x h) is vertex i's trajectory under handle j alone.
//!
//! - Local step (z given W): per vertex, the KKT system
//!   `[G^T G, 1; 1^T, 0] [z; mu] = [G^T v; 1]`, with `(G^T G)_jk = r^T C_jk r`,
//!   `C = W^T W` (4h x 4h, once per iteration) and `G^T v = sum_b r_b (D W)[i, b h + j]`
//!   (one product of the data D with W): O(16 h^2) per vertex, independent of P.
//! - Global step (W given z): `A = sum_i s_i (r_i r_i^T) kron (z_i z_i^T)`, one 4h x 4h
//!   Cholesky for all 3P rows, right-hand sides `U^T S D` with `U[i] = r_i kron z_i`.

use nalgebra::DMatrix;
use rayon::prelude::*;

use super::linalg;
use super::problem::Problem;

/// Vertices per parallel work item in the local step.
const CHUNK: usize = 256;

/// Number of handles of a flat.
pub(crate) fn handles_of(w: &DMatrix<f64>) -> usize {
    w.ncols() / 4
}

/// Result of a local step.
pub(crate) struct Local {
    /// Affine weights, row-major N x h.
    pub z: Vec<f64>,
    /// Total squared error `sum_i ||G_i z_i - v_i||^2` (unweighted).
    pub energy: f64,
    /// Per-vertex weights `s_i` for the next global step.
    pub s: Vec<f64>,
}

/// Solves `min z^T G z - 2 z^T b` subject to `1^T z = 1`, with `l` the Cholesky factor of
/// `G` (plus ridge): `z = G^{-1} b - mu G^{-1} 1`, `mu = (1^T G^{-1} b - 1) / (1^T G^{-1} 1)`.
fn affine_solve(l: &[f64], h: usize, b: &[f64], z: &mut [f64], ones: &mut [f64]) {
    z.copy_from_slice(b);
    linalg::cholesky_solve(l, h, z);
    ones.fill(1.0);
    linalg::cholesky_solve(l, h, ones);
    let sa: f64 = z.iter().sum();
    let sb: f64 = ones.iter().sum();
    let mu = if sb != 0.0 { (sa - 1.0) / sb } else { 0.0 };
    for (zj, oj) in z.iter_mut().zip(ones.iter()) {
        *zj -= mu * oj;
    }
}

/// Smallest eigenvalue of `G` by inverse iteration with its Cholesky factor.
fn smallest_eigenvalue(l: &[f64], h: usize, x: &mut [f64]) -> f64 {
    x.fill(1.0 / (h as f64).sqrt());
    let mut lambda = 0.0;
    for _ in 0..6 {
        let before: Vec<f64> = x.to_vec();
        linalg::cholesky_solve(l, h, x);
        let dot: f64 = before.iter().zip(x.iter()).map(|(a, b)| a * b).sum();
        let norm = x.iter().map(|v| v * v).sum::<f64>().sqrt();
        if norm == 0.0 || !norm.is_finite() {
            return 0.0;
        }
        lambda = 1.0 / dot.max(1e-300);
        x.iter_mut().for_each(|v| *v /= norm);
    }
    lambda
}

/// The local step: optimal affine weights for every vertex given the flat `w`.
pub(crate) fn local_step(pb: &Problem, w: &DMatrix<f64>, weighting: bool) -> Local {
    let h = handles_of(w);
    let n = pb.vertices;
    let dw = linalg::mul(&pb.data, w).transpose(); // 4h x N: vertex i's column is contiguous
    let c = w.tr_mul(w); // 4h x 4h, symmetric
    let hh = 4 * h;
    let mut z = vec![0f64; n * h];
    let mut s = vec![1f64; n];
    let energies: Vec<f64> = z
        .par_chunks_mut(CHUNK * h)
        .zip(s.par_chunks_mut(CHUNK))
        .enumerate()
        .map(|(chunk, (z, s))| {
            let mut cr = vec![0f64; hh * h];
            let mut gram = vec![0f64; h * h];
            let mut l = vec![0f64; h * h];
            let mut rhs = vec![0f64; h];
            let mut tmp = vec![0f64; h];
            let mut energy = 0.0;
            for (local, (zi, si)) in z.chunks_exact_mut(h).zip(s.iter_mut()).enumerate() {
                let i = chunk * CHUNK + local;
                let r = pb.rest[i];
                // cr[bb, k] = sum_c r_c C[bb, c h + k]
                for bb in 0..hh {
                    for k in 0..h {
                        let mut acc = 0.0;
                        for cc in 0..4 {
                            acc += r[cc] * c[(bb, cc * h + k)];
                        }
                        cr[bb * h + k] = acc;
                    }
                }
                for j in 0..h {
                    for k in 0..h {
                        let mut acc = 0.0;
                        for b in 0..4 {
                            acc += r[b] * cr[(b * h + j) * h + k];
                        }
                        gram[j * h + k] = acc;
                    }
                }
                let col = dw.column(i);
                for j in 0..h {
                    rhs[j] = (0..4).map(|b| r[b] * col[b * h + j]).sum();
                }
                linalg::cholesky_ridge(&gram, h, &mut l);
                affine_solve(&l, h, &rhs, zi, &mut tmp);
                // e = z^T G z - 2 z^T b + v^T v
                let mut zgz = 0.0;
                for j in 0..h {
                    let gz: f64 = (0..h).map(|k| gram[j * h + k] * zi[k]).sum();
                    zgz += zi[j] * gz;
                }
                let zb: f64 = zi.iter().zip(&rhs).map(|(a, b)| a * b).sum();
                energy += (zgz - 2.0 * zb + pb.norms[i]).max(0.0);
                if weighting {
                    *si = smallest_eigenvalue(&l, h, &mut tmp);
                }
            }
            energy
        })
        .collect();
    if weighting {
        // Normalise so the weights average one (E's scale stays comparable).
        let mean = s.iter().sum::<f64>() / n as f64;
        if mean > 0.0 {
            s.iter_mut().for_each(|v| *v /= mean);
        } else {
            s.fill(1.0);
        }
    }
    Local {
        z,
        energy: energies.iter().sum(),
        s,
    }
}

/// The global step: the least-squares flat given affine weights `z` (row-major N x h).
pub(crate) fn global_step(pb: &Problem, z: &[f64], s: &[f64], h: usize) -> DMatrix<f64> {
    let n = pb.vertices;
    let hh = 4 * h;
    let u = DMatrix::from_fn(n, hh, |i, c| pb.rest[i][c / h] * z[i * h + c % h]);
    let mut su = u.clone();
    for (i, &si) in s.iter().enumerate() {
        if si != 1.0 {
            su.row_mut(i).scale_mut(si);
        }
    }
    let a = linalg::mul_tn(&u, &su);
    drop(u);
    let mut rhs = linalg::mul_tn(&su, &pb.data); // 4h x 3P
    let a_rows: Vec<f64> = a.iter().copied().collect(); // symmetric: col-major = row-major
    let mut l = vec![0f64; hh * hh];
    linalg::cholesky_ridge(&a_rows, hh, &mut l);
    let rows = rhs.nrows();
    rhs.as_mut_slice().par_chunks_mut(rows).for_each(|col| {
        linalg::cholesky_solve(&l, hh, col);
    });
    rhs.transpose()
}

/// Re-centres the handles on their mean and scales the offsets to unit norm (the gauge of
/// HIS): the same flat, so the same optimal energy, with a basis that neither collapses nor
/// grows.
pub(crate) fn normalise_gauge(w: &mut DMatrix<f64>) {
    let h = handles_of(w);
    if h < 2 {
        return;
    }
    let rows = w.nrows();
    let mut norms = vec![0f64; h];
    let mut mean = DMatrix::zeros(rows, 4);
    for b in 0..4 {
        for j in 0..h {
            mean.column_mut(b).axpy(1.0 / h as f64, &w.column(b * h + j), 1.0);
        }
    }
    for j in 0..h {
        for b in 0..4 {
            norms[j] += (w.column(b * h + j) - mean.column(b)).norm_squared();
        }
    }
    for j in 0..h {
        let norm = norms[j].sqrt();
        if norm > 0.0 {
            for b in 0..4 {
                let m = mean.column(b).clone_owned();
                let mut col = w.column_mut(b * h + j);
                col -= &m;
                col /= norm;
                col += &m;
            }
        }
    }
}
