//! The handle and rest-pose steps of an alternation on sparse weights, shared by the sparse
//! fit and the quantiser's closed loop: for given weights, the best handle matrices of each
//! kind ([`Transform`]), and the best rest positions.

use nalgebra::{DMatrix, Matrix3, Vector3};
use rayon::prelude::*;

use super::frames::{Frames, block_sum};
use crate::animation::Animation;
use crate::rig::Transform;

/// Sparse weights: per vertex, (handle, weight) pairs.
pub(crate) type Sparse = Vec<Vec<(u32, f64)>>;

/// Sparse weights as the handle steps read them, vertex by vertex: [`Sparse`] rows, or a
/// packed or quantised form (the quantiser's, which holds them for meshes of millions of
/// vertices).
pub(crate) trait WeightRows: Sync {
    /// N.
    fn vertices(&self) -> usize;
    /// Vertex `i`'s (handle, weight) pairs.
    fn row(&self, i: usize) -> impl Iterator<Item = (u32, f64)> + Clone + '_;
}

impl WeightRows for Sparse {
    fn vertices(&self) -> usize {
        self.len()
    }

    fn row(&self, i: usize) -> impl Iterator<Item = (u32, f64)> + Clone + '_ {
        self[i].iter().copied()
    }
}

/// Every vertex with weight 1 on the one handle: the rows of a one-handle rig.
pub(crate) struct OneHandle(pub usize);

impl WeightRows for OneHandle {
    fn vertices(&self) -> usize {
        self.0
    }

    fn row(&self, _: usize) -> impl Iterator<Item = (u32, f64)> + Clone + '_ {
        std::iter::once((0, 1.0))
    }
}

/// Below this fraction of the largest, a standard deviation of the rest pose along a
/// direction is taken for none: a sheet flat to f32 round-off spans two directions.
const FLAT: f64 = 1e-6;

/// The rest pose's centroid `c` and a right-handed orthonormal basis: the directions it
/// spans, then those it does not (a flat sheet: its normal, `u_1 x u_2`; a line: two; one
/// point: all three), from the eigenvectors of its covariance: a direction whose standard
/// deviation is below [`FLAT`] times the largest is not spanned.
pub(crate) fn rest_span(rest: &[[f64; 3]]) -> ([f64; 3], Vec<Vector3<f64>>, Vec<Vector3<f64>>) {
    let n = rest.len().max(1) as f64;
    let c: [f64; 3] = std::array::from_fn(|a| rest.iter().map(|r| r[a]).sum::<f64>() / n);
    let mut cov = Matrix3::<f64>::zeros();
    for r in rest {
        let d = Vector3::from_fn(|a, _| r[a] - c[a]);
        cov += d * d.transpose();
    }
    let eigen = cov.symmetric_eigen();
    let largest = eigen.eigenvalues.max().max(0.0);
    let mut order: Vec<usize> = (0..3).collect();
    order.sort_by(|&a, &b| eigen.eigenvalues[b].total_cmp(&eigen.eigenvalues[a]));
    let (mut spanned, mut missing) = (Vec::new(), Vec::new());
    for k in order {
        let v = eigen.eigenvectors.column(k).into_owned();
        // Standard deviations compared: eigenvalues are their squares.
        if largest > 0.0 && eigen.eigenvalues[k].max(0.0) > FLAT * FLAT * largest {
            spanned.push(v);
        } else {
            missing.push(v);
        }
    }
    // Right-handed: the last direction flipped if need be (a sign of no other consequence).
    let basis: Vec<&Vector3<f64>> = spanned.iter().chain(&missing).collect();
    if basis[0].dot(&basis[1].cross(basis[2])) < 0.0 {
        let last = missing
            .last_mut()
            .unwrap_or_else(|| spanned.last_mut().expect("3 axes"));
        *last = -*last;
    }
    (c, spanned, missing)
}

/// The affine span of a rest pose that spans fewer than three directions, to keep a rest
/// update on it: moved off a flat sheet's plane, the rest positions give the handles' normal
/// column data to fit, and an alternation of rest and handle steps then drifts to handles
/// that collapse the normal (seen on cloth-drape: 1e-9 of their largest singular value after
/// the quantiser's closed loop), the singular handles [`complete_handles`] removes.
pub(crate) struct RestSpan {
    centre: Vector3<f64>,
    missing: Vec<Vector3<f64>>,
}

impl RestSpan {
    /// The span of `rest`, or `None` when it spans all three directions.
    pub(crate) fn of(rest: &[[f64; 3]]) -> Option<RestSpan> {
        let (c, _, missing) = rest_span(rest);
        (!missing.is_empty()).then(|| RestSpan {
            centre: Vector3::from(c),
            missing,
        })
    }

    /// `r` moved onto the span (its components off it removed).
    pub(crate) fn project(&self, r: [f64; 3]) -> [f64; 3] {
        let mut x = Vector3::from(r);
        for v in &self.missing {
            x -= v * (x - self.centre).dot(v);
        }
        [x[0], x[1], x[2]]
    }
}

/// Gives every handle an invertible linear part where the rest pose spans fewer than three
/// directions, without moving the image of any rest position. Nothing in the data fixes
/// `A v` for a direction `v` the rest pose does not span, and the fit leaves it at zero: the
/// handle is singular, and a renderer's normals (the inverse transpose) are NaN. With `u_k`
/// the spanned directions:
///
/// - a sheet (`u_1, u_2`; normal `v = u_1 x u_2`): what a renderer draws at a
///   vertex is its blended matrix `B = sum_j w_j A_j`, whose inverse transpose sends the
///   rest normal `v` to `(b_1 x b_2) / det B` (`b_k = B u_k`): the right direction whatever
///   `B v` is, but flipped where `det B = (b_1 x b_2) . B v < 0`. So the handles' normal
///   columns `X_j = A_j v` are fitted, frame by frame, so that every vertex's blended column
///   comes near `n / sqrt|n|` for its own `n = b_1 x b_2`: `det B = |n|^(3/2) > 0`, and the
///   normal scales as the sheet's area elements do. That is the least-squares problem
///   `(W^T W + lambda I) X = W^T T + lambda X_0` (`W` the weights, `T` the targets), whose
///   small `lambda` pulls a handle with little support to its own `a_1 x a_2 /
///   sqrt|a_1 x a_2|`;
/// - a line (`u_1`; `(u_1, v_1, v_2)` right-handed): `A v_1 = |a_1| p`, `A v_2 = |a_1| q`,
///   with `(a_1 / |a_1|, p, q)` a right-handed orthonormal frame: `A` is `|a_1|` times a
///   rotation across the line;
/// - a point: `A = I`.
///
/// The translation then takes up the change at the centroid, `t' = t - (A' - A) c`, so
/// `A' r + t' = A r + t` for every `r` in the rest pose's span (to round-off, and to [`FLAT`]
/// times the extent for a pose flat only to that). `weights` are the rig's (`h` handles),
/// `transforms` its P x h matrices.
pub(crate) fn complete_handles(
    rest: &[[f32; 3]],
    weights: &[f32],
    h: usize,
    transforms: &mut [[f32; 12]],
) {
    let rest: Vec<[f64; 3]> = rest.iter().map(|r| r.map(f64::from)).collect();
    let mut wide: Vec<[f64; 12]> = transforms.iter().map(|t| t.map(f64::from)).collect();
    if complete_handles_f64(&rest, &DenseRows(weights, h), h, &mut wide) {
        for (t, w) in transforms.iter_mut().zip(&wide) {
            *t = w.map(|x| x as f32);
        }
    }
}

/// Dense weights (N x h, row-major) read as rows of their non-zero entries.
struct DenseRows<'a>(&'a [f32], usize);

impl WeightRows for DenseRows<'_> {
    fn vertices(&self) -> usize {
        self.0.len() / self.1.max(1)
    }

    fn row(&self, i: usize) -> impl Iterator<Item = (u32, f64)> + Clone + '_ {
        let h = self.1;
        self.0[i * h..(i + 1) * h]
            .iter()
            .enumerate()
            .filter(|(_, w)| **w != 0.0)
            .map(|(j, &w)| (j as u32, w as f64))
    }
}

/// [`complete_handles`] in f64, on sparse or packed weights; returns whether the rest pose is
/// degenerate (so that anything was done). Handles refitted after a completion (the
/// quantiser's closed loop) need it again: the normal's column stays as it was while the
/// spanned ones move, and can end up nearly in their plane.
pub(crate) fn complete_handles_f64(
    rest: &[[f64; 3]],
    weights: &impl WeightRows,
    h: usize,
    transforms: &mut [[f64; 12]],
) -> bool {
    let (c, spanned, missing) = rest_span(rest);
    if missing.is_empty() {
        return false;
    }
    let c = Vector3::from(c);
    // Each handle's own completion first: the answer for a line or a point, the prior of a
    // sheet's fit.
    let mut columns: Vec<Option<Vec<Vector3<f64>>>> = transforms
        .iter()
        .map(|t| own_columns(&matrix(t), &spanned, &missing))
        .collect();
    if spanned.len() == 2 {
        sheet_columns(weights, h, &spanned, transforms, &mut columns);
    }
    for (t, columns) in transforms.iter_mut().zip(&columns) {
        let Some(columns) = columns else {
            continue;
        };
        let a = matrix(t);
        // A' = A + sum_k (A' v_k - A v_k) v_k^T: unchanged on the spanned directions.
        let mut delta = Matrix3::<f64>::zeros();
        for (v, image) in missing.iter().zip(columns) {
            delta += (image - a * v) * v.transpose();
        }
        let shift = delta * c;
        for r in 0..3 {
            for k in 0..3 {
                t[4 * r + k] = a[(r, k)] + delta[(r, k)];
            }
            t[4 * r + 3] -= shift[r];
        }
    }
    true
}

/// The linear part of a 3x4 matrix.
fn matrix(t: &[f64; 12]) -> Matrix3<f64> {
    Matrix3::from_fn(|r, k| t[4 * r + k])
}

/// One handle's completion on its own (see [`complete_handles`]): the images of the missing
/// directions, or `None` when its spanned images are degenerate themselves (a sheet mapped
/// onto a line), which is left as it is.
fn own_columns(
    a: &Matrix3<f64>,
    spanned: &[Vector3<f64>],
    missing: &[Vector3<f64>],
) -> Option<Vec<Vector3<f64>>> {
    let images: Vec<Vector3<f64>> = spanned.iter().map(|u| a * u).collect();
    match images.as_slice() {
        // The basis (u_1, u_2, v) is right-handed: det A > 0.
        [a1, a2] => {
            let n = a1.cross(a2);
            (n.norm() > 0.0).then(|| vec![n / n.norm().sqrt()])
        }
        [a1] => {
            let s = a1.norm();
            (s > 0.0).then(|| {
                let e = a1 / s;
                let p = e.cross(&least_aligned(&e)).normalize();
                vec![s * p, s * e.cross(&p)]
            })
        }
        _ => Some(missing.to_vec()),
    }
}

/// A sheet's normal columns, fitted frame by frame to every vertex's own (see
/// [`complete_handles`]); `columns` holds each handle's own completion (the prior) and gets
/// the fit.
fn sheet_columns(
    weights: &impl WeightRows,
    h: usize,
    spanned: &[Vector3<f64>],
    transforms: &[[f64; 12]],
    columns: &mut [Option<Vec<Vector3<f64>>>],
) {
    let n = weights.vertices();
    let mut gram = DMatrix::<f64>::zeros(h, h);
    for i in 0..n {
        for (j, wj) in weights.row(i) {
            for (k, wk) in weights.row(i) {
                gram[(j as usize, k as usize)] += wj * wk;
            }
        }
    }
    let lambda = 1e-6 * (gram.trace() / h as f64).max(f64::MIN_POSITIVE);
    for j in 0..h {
        gram[(j, j)] += lambda;
    }
    let Some(chol) = gram.cholesky() else {
        return;
    };
    let solved: Vec<Option<DMatrix<f64>>> = transforms
        .par_chunks(h)
        .zip(columns.par_chunks(h))
        .map(|(frame, prior)| {
            let images: Vec<[Vector3<f64>; 2]> = frame
                .iter()
                .map(|t| {
                    let a = matrix(t);
                    [a * spanned[0], a * spanned[1]]
                })
                .collect();
            // W^T T: every vertex's own normal column, n / sqrt|n| (none where n = 0).
            let mut rhs = DMatrix::<f64>::zeros(h, 3);
            for i in 0..n {
                let (mut b1, mut b2) = (Vector3::zeros(), Vector3::zeros());
                for (j, w) in weights.row(i) {
                    b1 += w * images[j as usize][0];
                    b2 += w * images[j as usize][1];
                }
                let normal = b1.cross(&b2);
                let size = normal.norm();
                if size == 0.0 {
                    continue;
                }
                let target = normal / size.sqrt();
                for (j, w) in weights.row(i) {
                    for a in 0..3 {
                        rhs[(j as usize, a)] += w * target[a];
                    }
                }
            }
            for (j, own) in prior.iter().enumerate() {
                if let Some(own) = own {
                    for a in 0..3 {
                        rhs[(j, a)] += lambda * own[0][a];
                    }
                }
            }
            let x = chol.solve(&rhs);
            x.iter().all(|e| e.is_finite()).then_some(x)
        })
        .collect();
    for (f, x) in solved.iter().enumerate() {
        let Some(x) = x else {
            continue;
        };
        for j in 0..h {
            columns[f * h + j] = Some(vec![Vector3::new(x[(j, 0)], x[(j, 1)], x[(j, 2)])]);
        }
    }
}

/// The coordinate axis least aligned with `e` (a unit vector): one whose cross product with
/// `e` is far from zero.
fn least_aligned(e: &Vector3<f64>) -> Vector3<f64> {
    let k = (0..3)
        .min_by(|&a, &b| e[a].abs().total_cmp(&e[b].abs()))
        .expect("three axes");
    Vector3::from_fn(|a, _| if a == k { 1.0 } else { 0.0 })
}

/// The handle step for handles of kind `kind`: [`affine_handles`] or, for rigid and
/// similarity handles, [`rigid_handles_from_moments`] (or [`rigid_handles`] past
/// [`DENSE_PAIRS`] handles, which reads the animation itself, whatever `frames` are).
pub(crate) fn fit_handles(
    kind: Transform,
    rest: &[[f64; 3]],
    sparse: &impl WeightRows,
    animation: &Animation,
    frames: Frames,
    h: usize,
    previous: &[[f64; 12]],
) -> Vec<[f64; 12]> {
    match kind {
        Transform::Affine => affine_handles(rest, sparse, frames, h, previous),
        Transform::Rigid | Transform::Similarity if h <= DENSE_PAIRS => {
            rigid_handles_from_moments(kind, rest, sparse, frames, h, previous)
        }
        Transform::Rigid | Transform::Similarity => {
            rigid_handles(kind, rest, sparse, animation, h, previous, HANDLE_SWEEPS)
        }
    }
}

/// The global step on sparse weights: for every frame, the matrices minimising
/// `sum_i |sum_j w_ij T_j [r_i; 1] - v_i|^2`, from the normal equations
/// `(G + lambda I) X = B + lambda X_0` with `G = sum_i a_i a_i^T = D^T D`,
/// `a_i = w_i (x) [r_i; 1]` (4h entries, the rows of the N x 4h design `D`), one right-hand
/// side per frame and coordinate (`B = D^T F^T`, [`Frames::design_product`]), and a tiny
/// `lambda` that pulls handles without vertices to their previous matrices `X_0`.
pub(crate) fn affine_handles(
    rest: &[[f64; 3]],
    sparse: &impl WeightRows,
    frames: Frames,
    h: usize,
    previous: &[[f64; 12]],
) -> Vec<[f64; 12]> {
    let (n, p) = (rest.len(), frames.frames());
    let zero = Sums(
        DMatrix::<f64>::zeros(4 * h, 4 * h),
        DMatrix::<f64>::zeros(4 * h, frames.design_width()),
    );
    let Sums(g, b) = block_sum(n, zero, |s, len| {
        let d = design(rest, sparse, s, len, h);
        Sums(d.transpose() * &d, frames.design_product(s, &d))
    });
    solve_handles(Sums(g, frames.expand_design(b)), h, p, previous)
}

/// The normal equations `(G, B)` of [`affine_handles`], summed block by block.
struct Sums(DMatrix<f64>, DMatrix<f64>);

impl std::ops::AddAssign for Sums {
    fn add_assign(&mut self, other: Sums) {
        self.0 += other.0;
        self.1 += other.1;
    }
}

/// Rows `s .. s + len` of the design matrix `D[i, 4j + c] = w_ij [r_i; 1]_c` (N x 4h).
pub(crate) fn design(
    rest: &[[f64; 3]],
    sparse: &impl WeightRows,
    s: usize,
    len: usize,
    h: usize,
) -> DMatrix<f64> {
    let mut d = DMatrix::<f64>::zeros(len, 4 * h);
    for i in s..s + len {
        let r = [rest[i][0], rest[i][1], rest[i][2], 1.0];
        for (j, w) in sparse.row(i) {
            for c in 0..4 {
                d[(i - s, 4 * j as usize + c)] = w * r[c];
            }
        }
    }
    d
}

/// Solves the summed normal equations of [`affine_handles`] for every frame's matrices.
fn solve_handles(sums: Sums, h: usize, p: usize, previous: &[[f64; 12]]) -> Vec<[f64; 12]> {
    let m = 4 * h;
    let Sums(mut g, mut rhs) = sums;
    let lambda = 1e-9 * (g.trace() / m as f64).max(f64::MIN_POSITIVE);
    for k in 0..m {
        g[(k, k)] += lambda;
    }
    for f in 0..p {
        for j in 0..h {
            for row in 0..3 {
                for c in 0..4 {
                    rhs[(4 * j + c, 3 * f + row)] += lambda * previous[f * h + j][4 * row + c];
                }
            }
        }
    }
    let Some(chol) = g.cholesky() else {
        return previous.to_vec();
    };
    let x = chol.solve(&rhs);
    let mut out = vec![[0f64; 12]; p * h];
    for f in 0..p {
        for j in 0..h {
            for row in 0..3 {
                for c in 0..4 {
                    out[f * h + j][4 * row + c] = x[(4 * j + c, 3 * f + row)];
                }
            }
        }
    }
    out
}

/// The handle step for rigid or similarity handles (`T = [s R | t]`, `R` a rotation, `s = 1`
/// for rigid, `s > 0` for similarity), by block coordinate descent as in SSDR (Le and Deng
/// 2012): `sweeps` passes over the handles, each frame on its own; handle `j` minimises
///
/// `sum_i |w_ij T_j [r_i; 1] - q_i|^2`, `q_i = v_i - sum_{l != j} w_il T_l [r_i; 1]`,
///
/// a weighted Procrustes problem (weights `w_ij^2`, targets `q_i / w_ij`) solved by the SVD of
/// `sum_i w_ij q_i (r_i - c)^T` with `c` the `w^2`-weighted centroid of the rest positions.
/// Handles without vertices keep their previous matrices.
pub(crate) fn rigid_handles(
    kind: Transform,
    rest: &[[f64; 3]],
    sparse: &impl WeightRows,
    animation: &Animation,
    h: usize,
    previous: &[[f64; 12]],
    sweeps: usize,
) -> Vec<[f64; 12]> {
    // Per handle, its vertices and weights, and the w^2-weighted centroid and spread.
    let mut members: Vec<Vec<(u32, f64)>> = vec![Vec::new(); h];
    for i in 0..sparse.vertices() {
        for (j, w) in sparse.row(i) {
            if w > 0.0 {
                members[j as usize].push((i as u32, w));
            }
        }
    }
    let moments: Vec<(f64, [f64; 3], f64)> = members
        .iter()
        .map(|m| {
            let mass: f64 = m.iter().map(|&(_, w)| w * w).sum();
            let mut c = [0f64; 3];
            for &(i, w) in m {
                for a in 0..3 {
                    c[a] += w * w * rest[i as usize][a];
                }
            }
            if mass > 0.0 {
                c = c.map(|x| x / mass);
            }
            let spread: f64 = m
                .iter()
                .map(|&(i, w)| {
                    w * w
                        * (0..3)
                            .map(|a| (rest[i as usize][a] - c[a]).powi(2))
                            .sum::<f64>()
                })
                .sum();
            (mass, c, spread)
        })
        .collect();
    let mut out = previous.to_vec();
    out.par_chunks_mut(h).enumerate().for_each(|(f, frame)| {
        let v = animation.frame(f);
        // The current reconstruction of every vertex of the frame.
        let mut u: Vec<[f64; 3]> = rest
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let mut x = [0f64; 3];
                for (j, w) in sparse.row(i) {
                    let y = apply(&frame[j as usize], r);
                    for a in 0..3 {
                        x[a] += w * y[a];
                    }
                }
                x
            })
            .collect();
        for _ in 0..sweeps {
            for j in 0..h {
                let (mass, c, spread) = moments[j];
                if mass <= 0.0 {
                    continue;
                }
                let old = frame[j];
                // sum_i w q_i (r_i - c)^T and the weighted target centroid sum_i w q_i / mass.
                let mut cross = Matrix3::<f64>::zeros();
                let mut target = Vector3::<f64>::zeros();
                for &(i, w) in &members[j] {
                    let (i, r) = (i as usize, &rest[i as usize]);
                    let own = apply(&old, r);
                    let q = Vector3::from_fn(|a, _| v[i][a] as f64 - (u[i][a] - w * own[a]));
                    let d = Vector3::new(r[0] - c[0], r[1] - c[1], r[2] - c[2]);
                    cross += w * q * d.transpose();
                    target += w * q;
                }
                target /= mass;
                let Some(new) = procrustes(kind, &cross, &target, &c, spread) else {
                    continue;
                };
                for &(i, w) in &members[j] {
                    let (i, r) = (i as usize, &rest[i as usize]);
                    let (a0, a1) = (apply(&old, r), apply(&new, r));
                    for a in 0..3 {
                        u[i][a] += w * (a1[a] - a0[a]);
                    }
                }
                frame[j] = new;
            }
        }
    });
    out
}

/// The weighted Procrustes solution `[s R | t]` from the cross-covariance
/// `sum_i a_i (y_i - y_c)(x_i - c)^T`, the target centroid `y_c`, the source centroid `c` and
/// spread `sum_i a_i |x_i - c|^2`: `R = U diag(1, 1, det(U V^T)) V^T` from the SVD
/// `U S V^T` of the cross-covariance, `s = tr(diag(1, 1, det) S) / spread` for a similarity
/// (1 for rigid), `t = y_c - s R c`. `None` when the SVD fails or the result is not finite.
pub(crate) fn procrustes(
    kind: Transform,
    cross: &Matrix3<f64>,
    target: &Vector3<f64>,
    c: &[f64; 3],
    spread: f64,
) -> Option<[f64; 12]> {
    let svd = cross.svd(true, true);
    let (uu, vt) = (svd.u?, svd.v_t?);
    let sign = if (uu * vt).determinant() < 0.0 {
        -1.0
    } else {
        1.0
    };
    let rot = uu * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, sign)) * vt;
    let scale = match kind {
        Transform::Similarity if spread > 0.0 => {
            let s =
                (svd.singular_values[0] + svd.singular_values[1] + sign * svd.singular_values[2])
                    / spread;
            if s > 0.0 { s } else { 1.0 }
        }
        _ => 1.0,
    };
    let t = target - scale * rot * Vector3::new(c[0], c[1], c[2]);
    let mut out = [0f64; 12];
    for row in 0..3 {
        for col in 0..3 {
            out[4 * row + col] = scale * rot[(row, col)];
        }
        out[4 * row + 3] = t[row];
    }
    out.iter().all(|x| x.is_finite()).then_some(out)
}

/// Sweeps over the handles in [`rigid_handles_from_moments`]. Each is cheap once `Y = F D` is
/// made, and a vertex blended from four handles couples them strongly: on crane (h = 40,
/// K = 4, rigid) three sweeps instead of one take the sparse fit from E_RMS 2.065 to 2.020 in
/// the same 40 iterations; ten give no more.
const HANDLE_SWEEPS: usize = 3;

/// The most handles for which [`rigid_handles_from_moments`] keeps its pair sums dense.
pub(crate) const DENSE_PAIRS: usize = 256;

/// [`rigid_handles`] ([`HANDLE_SWEEPS`] sweeps) without a pass over the vertices per frame: with
/// `Y = F D` (the frames, 3P x N, times the design `D[i, 4j + c] = w_ij [r_i; 1]_c`) and the
/// frame-independent pair sums `S_jl = sum_i w_ij w_il [r_i; 1] (r_i - c_j)^T` and
/// `s_jl = sum_i w_ij w_il [r_i; 1]` (`l != j`), handle `j`'s Procrustes problem in frame `p`
/// has the cross-covariance `sum_i w_ij v_ip (r_i - c_j)^T - sum_l T_lp S_jl` and the target
/// centroid `(sum_i w_ij v_ip - sum_l T_lp s_jl) / sum_i w_ij^2`, the same numbers up to
/// round-off.
pub(crate) fn rigid_handles_from_moments(
    kind: Transform,
    rest: &[[f64; 3]],
    sparse: &impl WeightRows,
    frames: Frames,
    h: usize,
    previous: &[[f64; 12]],
) -> Vec<[f64; 12]> {
    let n = rest.len();
    let m = 4 * h;
    // Y = F D, summed over fixed vertex blocks in order (as its transpose D^T F^T).
    let yt = block_sum(
        n,
        DMatrix::<f64>::zeros(m, frames.design_width()),
        |s, len| frames.design_product(s, &design(rest, sparse, s, len, h)),
    );
    let y = frames.expand_design(yt).transpose();
    // Per handle: mass, centroid, spread; per pair: S_jl (4x3, row-major) and s_jl.
    let (mass, centre) = centres(rest, sparse, h);
    let mut spread = vec![0f64; h];
    let mut pair_s = vec![[0f64; 12]; h * h];
    let mut pair_v = vec![[0f64; 4]; h * h];
    for (i, r) in rest.iter().enumerate() {
        let rh = [r[0], r[1], r[2], 1.0];
        let row = sparse.row(i);
        for (j, wj) in row.clone() {
            let j = j as usize;
            let c = centre[j];
            let d = [r[0] - c[0], r[1] - c[1], r[2] - c[2]];
            spread[j] += wj * wj * (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
            for (l, wl) in row.clone() {
                let l = l as usize;
                if l == j {
                    continue;
                }
                let (ps, pv) = (&mut pair_s[j * h + l], &mut pair_v[j * h + l]);
                for x in 0..4 {
                    pv[x] += wj * wl * rh[x];
                    for b in 0..3 {
                        ps[3 * x + b] += wj * wl * rh[x] * d[b];
                    }
                }
            }
        }
    }
    let neighbours: Vec<Vec<usize>> = (0..h)
        .map(|j| {
            (0..h)
                .filter(|&l| l != j && pair_v[j * h + l].iter().any(|&x| x != 0.0))
                .collect()
        })
        .collect();
    let mut out = previous.to_vec();
    out.par_chunks_mut(h).enumerate().for_each(|(f, frame)| {
        for j in (0..HANDLE_SWEEPS).flat_map(|_| 0..h) {
            if mass[j] <= 0.0 {
                continue;
            }
            let c = centre[j];
            let mut cross = Matrix3::<f64>::zeros();
            let mut target = Vector3::<f64>::zeros();
            for a in 0..3 {
                let yv = y[(3 * f + a, 4 * j + 3)];
                target[a] = yv;
                for b in 0..3 {
                    cross[(a, b)] = y[(3 * f + a, 4 * j + b)] - c[b] * yv;
                }
            }
            for &l in &neighbours[j] {
                let (t, ps, pv) = (&frame[l], &pair_s[j * h + l], &pair_v[j * h + l]);
                for a in 0..3 {
                    for x in 0..4 {
                        target[a] -= t[4 * a + x] * pv[x];
                        for b in 0..3 {
                            cross[(a, b)] -= t[4 * a + x] * ps[3 * x + b];
                        }
                    }
                }
            }
            target /= mass[j];
            if let Some(new) = procrustes(kind, &cross, &target, &c, spread[j]) {
                frame[j] = new;
            }
        }
    });
    out
}

/// Per handle, its mass `sum_i w_ij^2` and the `w^2`-weighted centroid of its vertices' rest
/// positions (the origin for a handle without vertices).
pub(crate) fn centres(
    rest: &[[f64; 3]],
    sparse: &impl WeightRows,
    h: usize,
) -> (Vec<f64>, Vec<[f64; 3]>) {
    let mut mass = vec![0f64; h];
    let mut centre = vec![[0f64; 3]; h];
    for (i, r) in rest.iter().enumerate() {
        for (j, w) in sparse.row(i) {
            mass[j as usize] += w * w;
            for a in 0..3 {
                centre[j as usize][a] += w * w * r[a];
            }
        }
    }
    for j in 0..h {
        if mass[j] > 0.0 {
            centre[j] = centre[j].map(|x| x / mass[j]);
        }
    }
    (mass, centre)
}

/// `T [r; 1]` for a row-major 3x4 matrix.
pub(crate) fn apply(t: &[f64; 12], r: &[f64; 3]) -> [f64; 3] {
    std::array::from_fn(|a| {
        t[4 * a] * r[0] + t[4 * a + 1] * r[1] + t[4 * a + 2] * r[2] + t[4 * a + 3]
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::animation::{Cache, Mesh, Timing};
    use crate::fit::linalg::SplitMix;

    #[test]
    fn procrustes_from_moments_matches_the_pass_over_the_vertices() {
        // Random rest pose, 2-3 influences per vertex over 5 handles, random frames.
        let (n, p, h) = (60, 7, 5);
        let mut rng = SplitMix(3);
        let rest: Vec<[f32; 3]> = (0..n)
            .map(|_| {
                [
                    rng.uniform() as f32,
                    rng.uniform() as f32,
                    rng.uniform() as f32,
                ]
            })
            .collect();
        let positions: Vec<[f32; 3]> = (0..n * p)
            .map(|k| {
                let r = rest[k % n];
                std::array::from_fn(|a| r[a] + 0.3 * rng.normal() as f32)
            })
            .collect();
        let animation = Animation::new(
            Mesh {
                positions: rest.clone(),
                triangles: vec![[0, 1, 2]],
            },
            Cache {
                vertices: n,
                positions,
                timing: Timing::default(),
            },
        )
        .unwrap();
        let rest: Vec<[f64; 3]> = rest.iter().map(|r| r.map(f64::from)).collect();
        let sparse: Sparse = (0..n)
            .map(|i| {
                let k = 2 + i % 2;
                let w: Vec<f64> = (0..k).map(|_| 0.2 + rng.uniform()).collect();
                let s: f64 = w.iter().sum();
                (0..k)
                    .map(|x| (((i + 2 * x) % h) as u32, w[x] / s))
                    .collect::<Vec<_>>()
            })
            .map(|mut row| {
                row.sort_by_key(|e| e.0);
                row
            })
            .collect();
        let previous: Vec<[f64; 12]> = (0..p * h)
            .map(|_| std::array::from_fn(|e| if e % 5 == 0 { 1.0 } else { 0.1 * rng.normal() }))
            .collect();
        let frames = DMatrix::<f64>::from_fn(3 * p, n, |row, i| {
            animation.frame(row / 3)[i][row % 3] as f64
        });
        for kind in [Transform::Rigid, Transform::Similarity] {
            let a = rigid_handles(
                kind,
                &rest,
                &sparse,
                &animation,
                h,
                &previous,
                HANDLE_SWEEPS,
            );
            for frames in [Frames::Held(&frames), Frames::Streamed(&animation)] {
                let b = rigid_handles_from_moments(kind, &rest, &sparse, frames, h, &previous);
                for (x, y) in a.iter().zip(&b) {
                    for e in 0..12 {
                        assert!((x[e] - y[e]).abs() < 1e-9, "{kind}: {x:?} vs {y:?}");
                    }
                }
            }
        }
    }
}
