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

use nalgebra::{DMatrix, Matrix3, Matrix4, Vector4};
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
    /// Rest positions (updated when asked, else the input ones).
    pub rest: Vec<[f64; 4]>,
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

/// The ten index pairs `b <= c` of the homogeneous coordinates.
const PAIRS: [(usize, usize); 10] = [
    (0, 0),
    (0, 1),
    (0, 2),
    (0, 3),
    (1, 1),
    (1, 2),
    (1, 3),
    (2, 2),
    (2, 3),
    (3, 3),
];

/// The blocks of `C = W^T W` that make every vertex's Gram matrix: with `C_bc` the h x h block
/// `C[b h + j, c h + k]`, `G^T G = sum_b r_b^2 C_bb + sum_{b < c} r_b r_c (C_bc + C_bc^T)`.
/// Returned row-major, in the order of [`PAIRS`].
fn gram_blocks(c: &DMatrix<f64>, h: usize) -> Vec<Vec<f64>> {
    PAIRS
        .iter()
        .map(|&(b, cc)| {
            let mut block = vec![0f64; h * h];
            for j in 0..h {
                for k in 0..h {
                    let v = c[(b * h + j, cc * h + k)];
                    block[j * h + k] = if b == cc {
                        v
                    } else {
                        v + c[(b * h + k, cc * h + j)]
                    };
                }
            }
            block
        })
        .collect()
}

/// The local step: optimal affine weights for every vertex given the flat `w` and the rest
/// pose `rest`; then, when `update_rest` is set, the optimal rest position of every vertex
/// given its weights (Kavan et al. 2010): with `M_i = [W_0 z_i, .., W_3 z_i]` (3P x 4) vertex
/// i's trajectory is `M_i [r; 1]`, so `r` solves the 3x3 normal equations of
/// `min |M_i [r; 1] - v_i|^2`, whose Gram `M_i^T M_i = [z^T C_bc z]` and right-hand side
/// `M_i^T v_i = [z^T (W_b^T v_i)]` come from the same `C` and `D W` as the weights.
pub(crate) fn local_step(
    pb: &Problem<'_>,
    rest: &[[f64; 4]],
    w: &DMatrix<f64>,
    weighting: bool,
    update_rest: bool,
) -> Local {
    let h = handles_of(w);
    let n = pb.vertices;
    let wt = w.transpose();
    let blocks = gram_blocks(&(w.transpose() * w), h);
    // The blocks as the columns of an h^2 x 10 matrix: a chunk's Gram matrices are one
    // product with the chunk's coefficients r_b r_c (10 x len).
    let stacked = DMatrix::from_fn(h * h, PAIRS.len(), |e, m| blocks[m][e]);
    let mut z = vec![0f64; n * h];
    let mut s = vec![1f64; n];
    let mut new_rest = rest.to_vec();
    let energies: Vec<f64> = z
        .par_chunks_mut(CHUNK * h)
        .zip(s.par_chunks_mut(CHUNK))
        .zip(new_rest.par_chunks_mut(CHUNK))
        .enumerate()
        .map(|(chunk, ((z, s), new_rest))| {
            // W^T d_i for the chunk's vertices (4h x len; vertex i's column is contiguous).
            let start = chunk * CHUNK;
            let dw = &wt * pb.data_t.columns(start, s.len()).map(f64::from);
            // (G^T G)_jk = sum_{b <= c} r_b r_c K_bc[j, k], for every vertex of the chunk.
            let coefs = DMatrix::from_fn(PAIRS.len(), s.len(), |m, c| {
                let (r, (b, cc)) = (rest[start + c], PAIRS[m]);
                r[b] * r[cc]
            });
            let grams = &stacked * coefs;
            let mut l = vec![0f64; h * h];
            let mut rhs = vec![0f64; h];
            let mut tmp = vec![0f64; h];
            let mut energy = 0.0;
            for (local, ((zi, si), ri)) in z
                .chunks_exact_mut(h)
                .zip(s.iter_mut())
                .zip(new_rest.iter_mut())
                .enumerate()
            {
                let i = start + local;
                let r = rest[i];
                let gram = grams.column(local);
                let gram = gram.as_slice();
                let col = dw.column(local);
                for j in 0..h {
                    rhs[j] = (0..4).map(|b| r[b] * col[b * h + j]).sum();
                }
                linalg::cholesky_ridge(gram, h, &mut l);
                affine_solve(&l, h, &rhs, zi, &mut tmp);
                // e = z^T G z - 2 z^T b + v^T v
                let mut zgz = 0.0;
                for j in 0..h {
                    let gz: f64 = (0..h).map(|k| gram[j * h + k] * zi[k]).sum();
                    zgz += zi[j] * gz;
                }
                let zb: f64 = zi.iter().zip(&rhs).map(|(a, b)| a * b).sum();
                let mut e = zgz - 2.0 * zb + pb.norms[i];
                if update_rest {
                    let col = dw.column(local);
                    if let Some((moved, e_moved)) =
                        best_rest(&blocks, col.as_slice(), zi, h, pb.norms[i], &mut tmp)
                        && e_moved < e
                    {
                        *ri = moved;
                        e = e_moved;
                    }
                }
                energy += e.max(0.0);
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
        rest: new_rest,
    }
}

/// The least-squares rest position of one vertex given its weights `z` (see [`local_step`]),
/// with its energy.
fn best_rest(
    blocks: &[Vec<f64>],
    dw: &[f64],
    z: &[f64],
    h: usize,
    norm: f64,
    tmp: &mut [f64],
) -> Option<([f64; 4], f64)> {
    let mut gram = Matrix4::zeros();
    for (m, block) in blocks.iter().enumerate() {
        let (b, c) = PAIRS[m];
        for j in 0..h {
            tmp[j] = linalg::dot(&block[j * h..(j + 1) * h], z);
        }
        let q = linalg::dot(tmp, z) / if b == c { 1.0 } else { 2.0 };
        gram[(b, c)] = q;
        gram[(c, b)] = q;
    }
    let mv = Vector4::from_fn(|b, _| linalg::dot(&dw[b * h..(b + 1) * h], z));
    let n3 = gram.fixed_view::<3, 3>(0, 0).into_owned();
    let ridge = 1e-12 * n3.trace().abs().max(1e-300);
    let rhs = mv.fixed_rows::<3>(0) - gram.fixed_view::<3, 1>(0, 3);
    let r = (n3 + Matrix3::identity() * ridge).try_inverse()? * rhs;
    let x = Vector4::new(r[0], r[1], r[2], 1.0);
    let e = (x.transpose() * gram * x)[0] - 2.0 * x.dot(&mv) + norm;
    e.is_finite().then_some(([r[0], r[1], r[2], 1.0], e))
}

/// Vertices per block of the global step's sums (fixed: the same result on any thread count).
const GLOBAL_BLOCK: usize = 512;

/// The global step's normal equations `(A, B)`, summed block by block.
struct Normal(DMatrix<f64>, DMatrix<f64>);

impl std::ops::AddAssign for Normal {
    fn add_assign(&mut self, other: Normal) {
        self.0 += other.0;
        self.1 += other.1;
    }
}

/// The global step: the least-squares flat given affine weights `z` (row-major N x h).
pub(crate) fn global_step(
    pb: &Problem<'_>,
    rest: &[[f64; 4]],
    z: &[f64],
    s: &[f64],
    h: usize,
) -> DMatrix<f64> {
    let n = pb.vertices;
    let hh = 4 * h;
    // A = U^T S U and the right-hand sides D~^T S U (K x 4h), U[i, b h + j] = r_ib z_ij,
    // summed over blocks of vertices: no N x 4h matrix is formed.
    let zero = Normal(
        DMatrix::zeros(hh, hh),
        DMatrix::zeros(pb.data_t.nrows(), hh),
    );
    let Normal(a, rhs) = linalg::block_sum(n, GLOBAL_BLOCK, zero, |s0, len| {
        let u = DMatrix::from_fn(len, hh, |r, c| {
            let (i, b, j) = (s0 + r, c / h, c % h);
            rest[i][b] * z[i * h + j]
        });
        let mut su = u.clone();
        for r in 0..len {
            if s[s0 + r] != 1.0 {
                su.row_mut(r).scale_mut(s[s0 + r]);
            }
        }
        let rhs = pb.data_t.columns(s0, len).map(f64::from) * &su;
        Normal(u.transpose() * su, rhs)
    });
    let mut rhs = rhs.transpose(); // 4h x K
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
            mean.column_mut(b)
                .axpy(1.0 / h as f64, &w.column(b * h + j), 1.0);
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
