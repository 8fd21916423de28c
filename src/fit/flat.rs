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
//!   (one product of the data D with W): O(16 h^2) per vertex, independent of P. A vertex's
//!   energy comes from the same quadratic form unless its affine weights are so large that
//!   the form cancels (dense meshes), then from its residual; and the last weights, carried
//!   through the global step, are kept where the new solve costs more, so the energy falls.
//! - Global step (W given z): `A = sum_i s_i (r_i r_i^T) kron (z_i z_i^T)`, one 4h x 4h
//!   Cholesky for all 3P rows, right-hand sides `U^T S D` with `U[i] = r_i kron z_i`, solved
//!   for the correction to the current flat (damped when the plain step would not lower the
//!   energy, see [`Normal::step`]).

use nalgebra::{DMatrix, DMatrixView, Matrix3, Matrix4, Vector4};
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

/// One chunk of vertices in [`local_step`]: their data and its products with the flat's basis.
struct ChunkStep<'a> {
    w: &'a DMatrix<f64>,
    h: usize,
    len: usize,
    /// The chunk's data columns (3P.. x len).
    data: DMatrix<f64>,
    /// `W^T d_i` for the chunk's vertices (4h x len; vertex i's column is contiguous).
    dw: DMatrix<f64>,
    /// `G^T G` for every vertex of the chunk (h^2 x len).
    grams: DMatrix<f64>,
    rests: &'a [[f64; 4]],
    norms: &'a [f64],
    /// The weights' right-hand sides, h per vertex.
    rhs: Vec<f64>,
}

impl<'a> ChunkStep<'a> {
    /// The chunk of `rests.len()` vertices from `start`, with `wt` = `W^T` and `stacked` the
    /// Gram blocks as the columns of an h^2 x 10 matrix.
    fn new(
        pb: &'a Problem<'_>,
        w: &'a DMatrix<f64>,
        (wt, stacked): (&DMatrix<f64>, &DMatrix<f64>),
        rests: &'a [[f64; 4]],
        start: usize,
    ) -> ChunkStep<'a> {
        let (h, len) = (handles_of(w), rests.len());
        let data = pb.data_t.columns(start, len).map(f64::from);
        let dw = wt * &data;
        // (G^T G)_jk = sum_{b <= c} r_b r_c K_bc[j, k], for every vertex of the chunk.
        let coefs = DMatrix::from_fn(PAIRS.len(), len, |m, c| {
            let (r, (b, cc)) = (rests[c], PAIRS[m]);
            r[b] * r[cc]
        });
        let grams = stacked * coefs;
        let mut rhs = vec![0f64; len * h];
        for (local, b) in rhs.chunks_exact_mut(h).enumerate() {
            let (r, col) = (rests[local], dw.column(local));
            for (j, bj) in b.iter_mut().enumerate() {
                *bj = (0..4).map(|c| r[c] * col[c * h + j]).sum();
            }
        }
        ChunkStep {
            w,
            h,
            len,
            data,
            dw,
            grams,
            rests,
            norms: &pb.norms[start..start + len],
            rhs,
        }
    }

    /// The vertices' energies with rest positions `rests` and weights `z`, summed directly.
    fn direct(&self, rests: &[[f64; 4]], z: &[f64]) -> Vec<f64> {
        chunk_energies(self.w, &self.data, rests, z)
    }

    /// Solves every vertex's weights into `z` (and, when `weighting`, its weight `s`, the
    /// Gram matrix's smallest eigenvalue); returns their energies and whether the quadratic
    /// forms lost their digits ([`resolve`]).
    fn weights(&self, z: &mut [f64], s: &mut [f64], weighting: bool) -> (Vec<f64>, bool) {
        let h = self.h;
        let mut l = vec![0f64; h * h];
        let mut tmp = vec![0f64; h];
        let mut quadratic = Vec::with_capacity(self.len);
        for (local, (zi, si)) in z.chunks_exact_mut(h).zip(s.iter_mut()).enumerate() {
            let gram = self.grams.column(local);
            let gram = gram.as_slice();
            let b = &self.rhs[local * h..(local + 1) * h];
            linalg::cholesky_ridge(gram, h, &mut l);
            affine_solve(&l, h, b, zi, &mut tmp);
            quadratic.push(quadratic_energy(gram, b, zi, self.norms[local]));
            if weighting {
                *si = smallest_eigenvalue(&l, h, &mut tmp);
            }
        }
        resolve(&quadratic, false, || self.direct(self.rests, z))
    }

    /// Keeps a vertex's weights from the previous iteration (`old`, in this gauge) where they
    /// do better than the new ones `z` (energies `e`); returns whether their forms lost digits.
    fn keep_previous(&self, z: &mut [f64], old: &[f64], e: &mut [f64], wild: bool) -> bool {
        let h = self.h;
        let quadratic: Vec<_> = (0..self.len)
            .map(|c| {
                let (gram, range) = (self.grams.column(c), c * h..(c + 1) * h);
                quadratic_energy(
                    gram.as_slice(),
                    &self.rhs[range.clone()],
                    &old[range],
                    self.norms[c],
                )
            })
            .collect();
        let (e_old, wild_old) = resolve(&quadratic, wild, || self.direct(self.rests, old));
        for (c, zi) in z.chunks_exact_mut(h).enumerate() {
            if e_old[c] < e[c] {
                zi.copy_from_slice(&old[c * h..(c + 1) * h]);
                e[c] = e_old[c];
            }
        }
        wild_old
    }

    /// Moves each vertex's rest position to its best given its weights `z`, into `new_rest`,
    /// where that lowers its energy `e`.
    ///
    /// The rest's 4 x 4 Gram matrices are dot products of the trajectories
    /// `M_i = [W_0 z_i, .., W_3 z_i]`, in the coordinates of W's QR factorisation (`triangle`
    /// is R: four products of its column blocks with the chunk's weights), not `z^T C_bc z`
    /// from `C = W^T W`: the affine weights in the flat's gauge are large (|z|_1 in the
    /// hundreds at a PCA start), and those forms cancel as |z|_1^2. On elephant-gallop
    /// subdivided to 677k vertices they differed in the ninth digit with the order of a sum,
    /// which moved the fit after 20 iterations between 0.25 and 0.33 E_RMS.
    fn move_rest(
        &self,
        triangle: &DMatrix<f64>,
        z: &[f64],
        new_rest: &mut [[f64; 4]],
        e: &mut [f64],
        wild: bool,
    ) {
        let (h, len, rests) = (self.h, self.len, self.rests);
        let mut moved = rests.to_vec();
        let zc = DMatrixView::from_slice(z, h, len);
        let m: [DMatrix<f64>; 4] = std::array::from_fn(|b| triangle.columns(b * h, h) * zc);
        let quadratic: Vec<_> = (0..len)
            .map(|c| {
                let zi = &z[c * h..(c + 1) * h];
                let gram = Matrix4::from_fn(|b, cc| {
                    linalg::dot(m[b].column(c).as_slice(), m[cc].column(c).as_slice())
                });
                best_rest(&gram, self.dw.column(c).as_slice(), zi, h, self.norms[c]).map_or(
                    (f64::INFINITY, 0.0),
                    |(r, e, terms)| {
                        moved[c] = r;
                        // The right-hand side came from z (W_b^T d . z): it cancels as z's
                        // terms do.
                        let g = self.grams.column(c);
                        let scale = linalg::dot(&r, &r) / linalg::dot(&rests[c], &rests[c]);
                        (
                            e,
                            terms.max(terms_bound(g.as_slice(), zi) * scale) / self.norms[c],
                        )
                    },
                )
            })
            .collect();
        let (e_moved, _) = resolve(&quadratic, wild, || self.direct(&moved, z));
        for (c, r) in new_rest.iter_mut().enumerate() {
            if e_moved[c] < e[c] {
                *r = moved[c];
                e[c] = e_moved[c];
            }
        }
    }
}

/// The local step: optimal affine weights for every vertex given the flat `w` and the rest
/// pose `rest`; then, when `update_rest` is set, the optimal rest position of every vertex
/// given its weights (Kavan et al. 2010): with `M_i = [W_0 z_i, .., W_3 z_i]` (3P x 4) vertex
/// i's trajectory is `M_i [r; 1]`, so `r` solves the 3x3 normal equations of
/// `min |M_i [r; 1] - v_i|^2`, whose Gram `M_i^T M_i = [(W_b z)^T (W_c z)]` comes from the
/// trajectories (through `W = Q R`) and right-hand side `M_i^T v_i = [z^T (W_b^T v_i)]` from
/// the same `D W` as the weights.
///
/// `previous`, the last local step's affine weights and the change of gauge since (to carry
/// them over `w`'s handles, [`Gauge::carry`]), is kept for a vertex whose new solve costs
/// more: the solve of an ill-conditioned vertex can lose to its old weights, and with this
/// the energy never rises above `E(w, previous)`.
pub(crate) fn local_step(
    pb: &Problem<'_>,
    rest: &[[f64; 4]],
    w: &DMatrix<f64>,
    weighting: bool,
    update_rest: bool,
    previous: Option<(&[f64], &Gauge)>,
) -> Local {
    let h = handles_of(w);
    let n = pb.vertices;
    let wt = w.transpose();
    let blocks = gram_blocks(&(&wt * w), h);
    // W = Q R (Householder), for the rest update only: the trajectories' dot products
    // `(W_b z)^T (W_c z)` are `(R_b z)^T (R_c z)` with R at most 4h x 4h, whatever the number
    // of data rows.
    let triangle = update_rest.then(|| w.clone().qr().r());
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
            let start = chunk * CHUNK;
            let c = ChunkStep::new(pb, w, (&wt, &stacked), &rest[start..start + s.len()], start);
            let (mut e, mut wild) = c.weights(z, s, weighting);
            if let Some((previous, gauge)) = previous {
                let h = c.h;
                let old = gauge.carry(&previous[start * h..(start + c.len) * h]);
                wild |= c.keep_previous(z, old.as_slice(), &mut e, wild);
            }
            if let Some(triangle) = &triangle {
                c.move_rest(triangle, z, new_rest, &mut e, wild);
            }
            e.iter().map(|x| x.max(0.0)).sum::<f64>()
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

/// Vertex energies from their quadratic forms are trusted while the terms summed are within
/// this factor of the data, `|d|^2`: a dense fit's energy changes by a millionth per
/// iteration, and past this the difference of the terms loses those digits.
const CANCELLATION: f64 = 1e3;

/// A vertex's energy `z^T G z - 2 z^T b + |d|^2` from its quadratic form, with the ratio of a
/// bound on the terms summed to `|d|^2` (`norm`), see [`CANCELLATION`].
fn quadratic_energy(gram: &[f64], b: &[f64], z: &[f64], norm: f64) -> (f64, f64) {
    let h = z.len();
    let mut zgz = 0.0;
    for j in 0..h {
        zgz += z[j] * linalg::dot(&gram[j * h..(j + 1) * h], z);
    }
    let e = zgz - 2.0 * linalg::dot(z, b) + norm;
    let terms = terms_bound(gram, z) + 2.0 * linalg::dot(z, b).abs();
    (e, terms / norm.max(1e-300))
}

/// A chunk's energies: the quadratic ones (with their term ratios, infinite where there is
/// no candidate), or, when any vertex's terms pass [`CANCELLATION`] or `force` is set, the
/// `direct` ones from the residuals. Returns them and whether they are the direct ones.
fn resolve(
    quadratic: &[(f64, f64)],
    force: bool,
    direct: impl FnOnce() -> Vec<f64>,
) -> (Vec<f64>, bool) {
    let wild = force
        || quadratic
            .iter()
            .any(|&(e, ratio)| e.is_finite() && ratio > CANCELLATION);
    if !wild {
        return (quadratic.iter().map(|q| q.0).collect(), false);
    }
    let exact = direct();
    let e = quadratic
        .iter()
        .zip(exact)
        .map(|(&(q, _), x)| if q.is_finite() { x } else { q })
        .collect();
    (e, true)
}

/// `|W (r_i kron z_i) - d_i|^2` for the vertices of a chunk (`data`: K x len, `z`: row-major
/// len x h), from the residuals in one product: exact however large the weights.
fn chunk_energies(
    w: &DMatrix<f64>,
    data: &DMatrix<f64>,
    rests: &[[f64; 4]],
    z: &[f64],
) -> Vec<f64> {
    let h = handles_of(w);
    let u = DMatrix::from_fn(4 * h, rests.len(), |c, i| {
        rests[i][c / h] * z[i * h + c % h]
    });
    let residual = w * u - data;
    residual.column_iter().map(|c| c.norm_squared()).collect()
}

/// `(sum_j |x_j| sqrt(A_jj))^2`, a bound on `sum_jk |x_j A_jk x_k|` for a positive
/// semidefinite `A` (n x n, row-major), since `|A_jk| <= sqrt(A_jj A_kk)`.
fn terms_bound(a: &[f64], x: &[f64]) -> f64 {
    let n = x.len();
    let s: f64 = (0..n)
        .map(|j| x[j].abs() * a[j * n + j].max(0.0).sqrt())
        .sum();
    s * s
}

/// The least-squares rest position of one vertex given its weights `z` (see [`local_step`])
/// and its 4 x 4 Gram matrix `M_i^T M_i`, with its energy and a bound on the terms of the
/// energy's quadratic form (see [`CANCELLATION`]).
fn best_rest(
    gram: &Matrix4<f64>,
    dw: &[f64],
    z: &[f64],
    h: usize,
    norm: f64,
) -> Option<([f64; 4], f64, f64)> {
    let mv = Vector4::from_fn(|b, _| linalg::dot(&dw[b * h..(b + 1) * h], z));
    let n3 = gram.fixed_view::<3, 3>(0, 0).into_owned();
    let ridge = 1e-12 * n3.trace().abs().max(1e-300);
    let rhs = mv.fixed_rows::<3>(0) - gram.fixed_view::<3, 1>(0, 3);
    let r = (n3 + Matrix3::identity() * ridge).try_inverse()? * rhs;
    let x = Vector4::new(r[0], r[1], r[2], 1.0);
    let e = (x.transpose() * gram * x)[0] - 2.0 * x.dot(&mv) + norm;
    let terms = terms_bound(gram.as_slice(), x.as_slice()) + 2.0 * x.dot(&mv).abs();
    e.is_finite().then_some(([r[0], r[1], r[2], 1.0], e, terms))
}

/// Vertices per block of the global step's sums (fixed: the same result on any thread count).
const GLOBAL_BLOCK: usize = 512;

/// The global step's normal equations `A X = B` for the flat `X = W^T` given affine weights:
/// `A = U^T S U` (4h x 4h) and `B^T = D~^T S U` (K x 4h), `U[i, b h + j] = r_ib z_ij`.
pub(crate) struct Normal {
    a: DMatrix<f64>,
    bt: DMatrix<f64>,
}

impl std::ops::AddAssign for Normal {
    fn add_assign(&mut self, other: Normal) {
        self.a += other.a;
        self.bt += other.bt;
    }
}

/// The global step's normal equations for affine weights `z` (row-major N x h) and vertex
/// weights `s`, summed over blocks of vertices: no N x 4h matrix is formed.
pub(crate) fn global_system(
    pb: &Problem<'_>,
    rest: &[[f64; 4]],
    z: &[f64],
    s: &[f64],
    h: usize,
) -> Normal {
    let n = pb.vertices;
    let hh = 4 * h;
    let zero = Normal {
        a: DMatrix::zeros(hh, hh),
        bt: DMatrix::zeros(pb.data_t.nrows(), hh),
    };
    linalg::block_sum(n, GLOBAL_BLOCK, zero, |s0, len| {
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
        let bt = pb.data_t.columns(s0, len).map(f64::from) * &su;
        Normal {
            a: u.transpose() * su,
            bt,
        }
    })
}

impl Normal {
    /// The global step from the flat `w` (K x 4h) the weights came from: `w + Delta` with
    /// `(A + lambda I) Delta^T = B - A w^T` and `lambda = damping * tr(A) / 4h`. With no
    /// damping that is the least-squares flat; a damped step still lowers the energy, by
    /// `-dE = 2 tr(Delta R^T) - tr(Delta A Delta^T) >= 0` (`R^T = B^T - w A`), which is
    /// returned with it. Solving for the correction rather than the flat itself keeps the
    /// step accurate when `A` is ill-conditioned (a few vertices with huge affine weights on a
    /// dense mesh make its condition number 1e17): the round-off then scales with the step,
    /// not with the flat.
    pub(crate) fn step(&self, w: &DMatrix<f64>, damping: f64) -> (DMatrix<f64>, f64) {
        let hh = self.a.nrows();
        let residual = &self.bt - w * &self.a; // K x 4h
        let trace = self.a.trace().abs();
        let mut rows: Vec<f64> = self.a.iter().copied().collect(); // symmetric
        for i in 0..hh {
            rows[i * hh + i] += damping * trace / hh.max(1) as f64;
        }
        let mut l = vec![0f64; hh * hh];
        linalg::cholesky_ridge(&rows, hh, &mut l);
        let mut delta = residual.transpose(); // 4h x K
        let k = delta.nrows();
        delta.as_mut_slice().par_chunks_mut(k).for_each(|col| {
            linalg::cholesky_solve(&l, hh, col);
        });
        let delta = delta.transpose(); // K x 4h
        let gain = 2.0 * delta.dot(&residual) - delta.dot(&(&delta * &self.a));
        (w + delta, -gain)
    }
}

/// Re-centres the handles on their mean and scales the offsets to unit norm (the gauge of
/// HIS): the same flat, so the same optimal energy, with a basis that neither collapses nor
/// grows. Returns the change of basis, to carry affine weights into the new gauge.
pub(crate) fn normalise_gauge(w: &mut DMatrix<f64>) -> Gauge {
    let h = handles_of(w);
    if h < 2 {
        return Gauge {
            scales: vec![1.0; h],
        };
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
    let mut scales = vec![1f64; h];
    for j in 0..h {
        let norm = norms[j].sqrt();
        if norm > 0.0 {
            scales[j] = norm;
            for b in 0..4 {
                let m = mean.column(b).clone_owned();
                let mut col = w.column_mut(b * h + j);
                col -= &m;
                col /= norm;
                col += &m;
            }
        }
    }
    Gauge { scales }
}

/// A change of handle basis made by [`normalise_gauge`]: new handles
/// `f'_j = m + (f_j - m) / n_j` with `m` the old handles' mean.
pub(crate) struct Gauge {
    /// `n_j` (one where a handle was left as it was).
    scales: Vec<f64>,
}

impl Gauge {
    /// Affine weights over the old handles (row-major N x h) as weights over the new ones,
    /// with the same reconstruction: since `m = sum_k n_k f'_k / sum_k n_k` and
    /// `f_j = n_j f'_j + (1 - n_j) m`, `z'_k = n_k z_k + (n_k / sum n) sum_j (1 - n_j) z_j`.
    pub(crate) fn carry(&self, z: &[f64]) -> Vec<f64> {
        let n = &self.scales;
        let total: f64 = n.iter().sum();
        let mut out = z.to_vec();
        if n.is_empty() {
            return out;
        }
        for row in out.chunks_exact_mut(n.len()) {
            let shift: f64 = row.iter().zip(n).map(|(zj, nj)| (1.0 - nj) * zj).sum();
            for (zk, nk) in row.iter_mut().zip(n) {
                *zk = nk * *zk + nk / total * shift;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::linalg::SplitMix;
    use crate::fit::random_clip;
    use nalgebra::DVector;

    /// Random affine weights (rows summing to one), some far from the handles.
    fn affine_weights(n: usize, h: usize, rng: &mut SplitMix) -> Vec<f64> {
        let mut z = vec![0f64; n * h];
        for (i, row) in z.chunks_exact_mut(h).enumerate() {
            let spread = if i % 7 == 0 { 50.0 } else { 1.0 };
            row.iter_mut().for_each(|x| *x = spread * rng.normal());
            let shift = (row.iter().sum::<f64>() - 1.0) / h as f64;
            row.iter_mut().for_each(|x| *x -= shift);
        }
        z
    }

    /// `sum_i |W (r_i kron z_i) - d_i|^2`, written out from the definition.
    fn energy(pb: &Problem<'_>, w: &DMatrix<f64>, z: &[f64], h: usize) -> f64 {
        energy_at(pb, &pb.rest, w, z, h)
    }

    /// The same with rest positions `rest`.
    fn energy_at(
        pb: &Problem<'_>,
        rest: &[[f64; 4]],
        w: &DMatrix<f64>,
        z: &[f64],
        h: usize,
    ) -> f64 {
        let mut total = 0.0;
        for i in 0..pb.vertices {
            for row in 0..w.nrows() {
                let mut x = 0.0;
                for b in 0..4 {
                    for j in 0..h {
                        x += w[(row, b * h + j)] * rest[i][b] * z[i * h + j];
                    }
                }
                total += (x - pb.data_t[(row, i)] as f64).powi(2);
            }
        }
        total
    }

    #[test]
    fn carried_weights_reconstruct_the_same_points_in_the_new_gauge() {
        let (k, h, n) = (9, 5, 40);
        let mut rng = SplitMix(5);
        let w = DMatrix::from_fn(k, 4 * h, |_, _| 3.0 * rng.normal());
        let z = affine_weights(n, h, &mut rng);
        let mut normalised = w.clone();
        let carried = normalise_gauge(&mut normalised).carry(&z);
        for i in 0..n {
            let r = [rng.normal(), rng.normal(), rng.normal(), 1.0];
            let point = |w: &DMatrix<f64>, z: &[f64]| {
                DVector::from_fn(k, |row, _| {
                    (0..4 * h)
                        .map(|c| w[(row, c)] * r[c / h] * z[i * h + c % h])
                        .sum::<f64>()
                })
            };
            let (before, after) = (point(&w, &z), point(&normalised, &carried));
            assert!(
                (&before - &after).amax() < 1e-9 * (1.0 + before.amax()),
                "vertex {i}"
            );
            let sum: f64 = carried[i * h..(i + 1) * h].iter().sum();
            assert!((sum - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn global_step_is_the_least_squares_flat_and_a_damped_step_lowers_the_energy_as_predicted() {
        let (n, p, h) = (300, 6, 4);
        let a = random_clip(n, p, 11);
        let pb = Problem::new(&a, a.rest());
        let mut rng = SplitMix(9);
        let z = affine_weights(n, h, &mut rng);
        let s = vec![1.0; n];
        let k = pb.data_t.nrows();
        let w = DMatrix::from_fn(k, 4 * h, |_, _| rng.normal());
        let system = global_system(&pb, &pb.rest, &z, &s, h);
        // Against an SVD least-squares solve of U X = D^T, U[i, b h + j] = r_ib z_ij.
        let u = DMatrix::from_fn(n, 4 * h, |i, c| pb.rest[i][c / h] * z[i * h + c % h]);
        let d = DMatrix::from_fn(n, k, |i, row| pb.data_t[(row, i)] as f64);
        let want = u.svd(true, true).solve(&d, 1e-14).unwrap().transpose();
        let (plain, _) = system.step(&w, 0.0);
        assert!((&plain - &want).amax() < 1e-8 * (1.0 + want.amax()));
        let e0 = energy(&pb, &w, &z, h);
        for damping in [1e-6, 1e-2, 1.0] {
            let (damped, change) = system.step(&w, damping);
            let e1 = energy(&pb, &damped, &z, h);
            assert!(e1 < e0, "damping {damping}: {e1} >= {e0}");
            assert!(
                ((e1 - e0) - change).abs() < 1e-8 * e0,
                "damping {damping}: predicted {change}, got {}",
                e1 - e0
            );
            assert!(e1 >= energy(&pb, &plain, &z, h) - 1e-9 * e0);
        }
    }

    #[test]
    fn local_energies_are_exact_with_wild_weights_and_never_above_the_carried_ones() {
        let (n, p, h) = (600, 5, 6);
        let a = random_clip(n, p, 11);
        let pb = Problem::new(&a, a.rest());
        let mut rng = SplitMix(21);
        let k = pb.data_t.nrows();
        // Two handles nearly alike: the vertices' Gram matrices are close to singular and
        // their affine weights huge, so the quadratic form cancels.
        let mut w = DMatrix::from_fn(k, 4 * h, |_, _| rng.normal());
        for b in 0..4 {
            for row in 0..k {
                w[(row, b * h + 1)] = w[(row, b * h)] + 1e-7 * rng.normal();
            }
        }
        let mut carried = affine_weights(n, h, &mut rng);
        for row in carried.chunks_exact_mut(h).step_by(3) {
            row[0] += 1e6;
            row[1] -= 1e6;
        }
        let e_carried = energy(&pb, &w, &carried, h);
        for update in [false, true] {
            let same = Gauge {
                scales: vec![1.0; h],
            };
            let local = local_step(&pb, &pb.rest, &w, false, update, Some((&carried, &same)));
            let exact = energy_at(&pb, &local.rest, &w, &local.z, h);
            assert!(
                (local.energy - exact).abs() <= 1e-8 * exact,
                "update {update}: reported {} against {exact}",
                local.energy
            );
            assert!(exact <= e_carried * (1.0 + 1e-12), "{exact} > {e_carried}");
        }
    }
}
