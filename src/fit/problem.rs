//! The fit's view of an animation: normalised coordinates and the (compressed) data matrix.
//!
//! Coordinates are normalised, `x' = (x - c) / s`, with `c` the centroid of the fit's rest
//! pose and `s` half the diagonal of the input's rest bounding box, so that
//! `E_RMS = 1000 * sqrt(E / (3 N P))` for the squared error `E` in these units.
//!
//! The data matrix `D` (N x 3P: vertex i's trajectory in row i) is kept in a temporal basis:
//! with `V` (3P x K) orthonormal, every handle flat the fit produces lies in `span(V)` (the
//! global step's solution is `W = D^T (...)`, and the basis comes from `D`'s own principal
//! directions), and for any `W = V W~`
//!
//! `|D - U W^T|^2 = |D (I - V V^T)|^2 + |D V - U W~^T|^2`,
//!
//! so the fit runs on `D V` (N x K) exactly, up to the fixed truncation energy, chosen below
//! an E_RMS of [`TRUNCATION_ERMS`]. Only the principal directions that carry data are kept,
//! which makes every product of the fit smaller by `3P / K`. A rig that fits better than the
//! truncation would stall there (the error cannot fall below what the basis leaves out), so
//! the basis is made again, finer, when the fit's error reaches it ([`Problem::refine`]).

use nalgebra::{DMatrix, DMatrixViewMut};
use rayon::prelude::*;

use super::linalg;
use crate::animation::Animation;

/// The largest E_RMS that dropping temporal directions may add (in quadrature).
pub(crate) const TRUNCATION_ERMS: f64 = 0.01;

/// The share of the fit's error that a refined basis may leave out ([`Problem::refine`]).
const REFINED_SHARE: f64 = 0.1;

/// Vertices per block when streaming the data from the f32 animation, at most.
const BLOCK: usize = 1024;

/// The data of one fit.
pub(crate) struct Problem<'a> {
    /// The animation's positions (frame-major), in memory or mapped.
    positions: &'a [[f32; 3]],
    /// N.
    pub vertices: usize,
    /// P.
    pub frames: usize,
    /// Homogeneous rest positions `[x y z 1]`, normalised.
    pub rest: Vec<[f64; 4]>,
    /// K x N: column i is vertex i's normalised trajectory in the temporal basis, stored in
    /// f32 (the input's own precision) to halve the memory; products convert blocks to f64.
    pub data_t: DMatrix<f32>,
    /// The temporal basis `V` (3P x K); `None` when no direction was dropped (`V = I`).
    pub basis: Option<DMatrix<f64>>,
    /// `|v~_i|^2` per vertex (in the basis).
    pub norms: Vec<f64>,
    /// Energy outside the basis, `|D|^2 - |D V|^2`, added to every energy.
    pub truncation: f64,
    /// Centroid `c` used for normalisation.
    pub center: [f64; 3],
    /// Scale `s` used for normalisation.
    pub scale: f64,
}

impl<'a> Problem<'a> {
    /// Builds the problem for `animation` with `rest` (N positions) as the rig's rest pose.
    pub fn new(animation: &'a Animation, rest: &[[f32; 3]]) -> Problem<'a> {
        let n = animation.vertices();
        let p = animation.frames();
        let mut center = [0f64; 3];
        for r in rest {
            for a in 0..3 {
                center[a] += r[a] as f64;
            }
        }
        center = center.map(|c| c / n as f64);
        let d = animation.rest_bounds().diagonal();
        let scale = if d > 0.0 { d / 2.0 } else { 1.0 };
        let rest_h = rest
            .iter()
            .map(|r| {
                let x = |a: usize| (r[a] as f64 - center[a]) / scale;
                [x(0), x(1), x(2), 1.0]
            })
            .collect();
        let mut pb = Problem {
            positions: animation.positions(),
            vertices: n,
            frames: p,
            rest: rest_h,
            data_t: DMatrix::zeros(0, 0),
            basis: None,
            norms: Vec::new(),
            truncation: 0.0,
            center,
            scale,
        };
        // Keep directions until the rest holds less energy than half the allowance.
        let allowance = (TRUNCATION_ERMS / 1000.0).powi(2) * 3.0 * n as f64 * p as f64 / 2.0;
        pb.take_basis(allowance);
        pb
    }

    /// Makes the temporal basis leave out at most `allowance` of the trajectories' energy
    /// and projects the data into it.
    fn take_basis(&mut self, allowance: f64) {
        let rows = 3 * self.frames;
        let basis =
            principal_directions(self.vertices, rows, |i, row| self.value(i, row), allowance);
        let (data_t, truncation) = self.project(basis.as_ref());
        self.data_t = data_t;
        self.norms = self
            .data_t
            .column_iter()
            .map(|c| c.iter().map(|&x| (x as f64).powi(2)).sum())
            .collect();
        self.truncation = truncation;
        self.basis = basis;
    }

    /// True when the basis leaves out more than `energy`, the fit's error in it, and holds
    /// fewer than every direction ([`Problem::refine`] would make it again).
    pub fn truncation_bounds(&self, energy: f64) -> bool {
        self.basis.is_some() && energy < self.truncation
    }

    /// When the fit's error in the basis, `energy`, has fallen below the energy the basis
    /// leaves out (the truncation, not the rig, then bounds the error: a near-exact rig),
    /// makes the basis again, leaving out at most [`REFINED_SHARE`] of `energy` (every
    /// direction once that is nearly all of them), and returns the flat `w` expressed in it;
    /// `None` when the basis already serves `energy` or holds every direction.
    pub fn refine(&mut self, w: &DMatrix<f64>, energy: f64) -> Option<DMatrix<f64>> {
        if !self.truncation_bounds(energy) {
            return None;
        }
        let full = self.expand(w);
        self.take_basis(REFINED_SHARE * energy.max(0.0));
        Some(self.compress(&full))
    }

    /// Frees the compressed data (`data_t`, `norms`) once no step needs it; the
    /// normalisation, the basis and the truncation stay.
    pub fn release_data(&mut self) {
        self.data_t = DMatrix::zeros(0, 0);
        self.norms = Vec::new();
    }

    /// Coordinate `row = 3p + a` of vertex `i`, normalised.
    #[inline]
    pub fn value(&self, i: usize, row: usize) -> f64 {
        let (p, a) = (row / 3, row % 3);
        (self.positions[p * self.vertices + i][a] as f64 - self.center[a]) / self.scale
    }

    /// A block of `D` (vertices `start..start + len`, all 3P columns).
    fn block(&self, start: usize, len: usize) -> DMatrix<f64> {
        DMatrix::from_fn(len, 3 * self.frames, |r, row| self.value(start + r, row))
    }

    /// `(D V)^T` (K x N), or `D^T` without a basis, streamed in blocks of vertices, with the
    /// energy outside the basis, `sum_i |d_i|^2 - |V^T d_i|^2` (in f64, vertex by vertex).
    fn project(&self, basis: Option<&DMatrix<f64>>) -> (DMatrix<f32>, f64) {
        let k = basis.map_or(3 * self.frames, |b| b.ncols());
        let mut out = DMatrix::zeros(k, self.vertices);
        let block = linalg::streamed_block(3 * self.frames, BLOCK);
        let truncation: Vec<f64> = out
            .as_mut_slice()
            .par_chunks_mut(block * k)
            .enumerate()
            .map(|(b, chunk)| {
                let (s, len) = (b * block, chunk.len() / k);
                match basis {
                    Some(v) => {
                        let block = self.block(s, len);
                        let part = (&block * v).transpose();
                        for (o, x) in chunk.iter_mut().zip(part.iter()) {
                            *o = *x as f32;
                        }
                        (0..len)
                            .map(|r| {
                                (block.row(r).norm_squared() - part.column(r).norm_squared())
                                    .max(0.0)
                            })
                            .sum()
                    }
                    None => {
                        for (c, col) in chunk.chunks_exact_mut(k).enumerate() {
                            for (row, o) in col.iter_mut().enumerate() {
                                *o = self.value(s + c, row) as f32;
                            }
                        }
                        0.0
                    }
                }
            })
            .collect();
        (out, truncation.iter().sum())
    }

    /// A flat given over all 3P rows, expressed in the basis: `V^T W`.
    pub fn compress(&self, w: &DMatrix<f64>) -> DMatrix<f64> {
        match &self.basis {
            Some(v) => v.transpose() * w,
            None => w.clone(),
        }
    }

    /// A flat in the basis, over all 3P rows: `V W~`.
    pub fn expand(&self, w: &DMatrix<f64>) -> DMatrix<f64> {
        match &self.basis {
            Some(v) => v * w,
            None => w.clone(),
        }
    }

    /// E_RMS of a squared error in the basis (the truncation is added here).
    pub fn erms(&self, energy: f64) -> f64 {
        let total = energy.max(0.0) + self.truncation;
        1000.0 * (total / (3.0 * self.vertices as f64 * self.frames as f64)).sqrt()
    }
}

/// Vertices sampled for [`principal_directions`], at most.
const BASIS_SAMPLE: usize = 2048;

/// The principal directions (`rows` x k, orthonormal columns, strongest first) of the `n`
/// trajectories `value(i, row)`, estimated from an even sample of at most [`BASIS_SAMPLE`] of
/// them: as many as leave at most `allowance` of the trajectories' energy outside; `None` when
/// that is nearly all of them (4/5 of the rows or more: no gain). Exact up to
/// [`EXACT_BASIS_ROWS`] rows (the Gram matrix's eigenvectors), a randomised range finder past
/// them.
pub(crate) fn principal_directions(
    n: usize,
    rows: usize,
    value: impl Fn(usize, usize) -> f64,
    allowance: f64,
) -> Option<DMatrix<f64>> {
    let step = n.div_ceil(BASIS_SAMPLE).max(1);
    let sample: Vec<usize> = (0..n).step_by(step).collect();
    let count = sample.len();
    let rows_of =
        |s: usize, len: usize| DMatrix::from_fn(len, rows, |r, row| value(sample[s + r], row));
    // The sample's energies times its share of the whole.
    let weight = n as f64 / count as f64;
    // Directions (unit columns) with their energies, strongest first.
    let (directions, energies, total) = if rows <= EXACT_BASIS_ROWS {
        // The 3P x 3P Gram matrix's eigenvectors: exact, O(P^3).
        let ds = rows_of(0, count);
        let gram = (ds.transpose() * &ds) * weight;
        let eig = gram.symmetric_eigen();
        let total = eig.eigenvalues.iter().map(|&e| e.max(0.0)).sum();
        let (v, e) = strongest_first(eig.eigenvalues.as_slice(), &eig.eigenvectors);
        (v, e.into_iter().map(|e| e.max(0.0)).collect(), total)
    } else {
        randomized_directions(count, rows, rows_of, weight, allowance)?
    };
    let k = directions_needed(total, &energies, allowance).max(1);
    if 5 * k >= 4 * rows {
        return None;
    }
    Some(directions.columns(0, k).into_owned())
}

/// How many of `energies` (strongest first) keep the energy of `total` left out of them
/// within `allowance`.
fn directions_needed(total: f64, energies: &[f64], allowance: f64) -> usize {
    let mut tail = total;
    let mut k = 0;
    while k < energies.len() && tail > allowance {
        tail -= energies[k];
        k += 1;
    }
    k
}

/// `energies` in decreasing order.
fn sorted_down(energies: &[f64]) -> Vec<f64> {
    let mut e = energies.to_vec();
    e.sort_by(|a, b| b.total_cmp(a));
    e
}

/// The columns of `vectors` and their `energies`, strongest first.
fn strongest_first(energies: &[f64], vectors: &DMatrix<f64>) -> (DMatrix<f64>, Vec<f64>) {
    let mut order: Vec<usize> = (0..energies.len()).collect();
    order.sort_by(|&a, &b| energies[b].total_cmp(&energies[a]));
    let v = DMatrix::from_fn(vectors.nrows(), order.len(), |r, c| vectors[(r, order[c])]);
    (v, order.iter().map(|&i| energies[i]).collect())
}

/// Above this many rows (3P) the temporal basis comes from a randomised range finder instead
/// of the exact 3P x 3P eigenproblem (cubic in P; 1,536 rows keep every corpus clip exact).
const EXACT_BASIS_ROWS: usize = 1536;

/// Rows of the sample per block when the randomised range finder streams it.
const SAMPLE_BLOCK: usize = 256;

/// Sketch columns per parallel task in the randomised range finder.
const SKETCH_CHUNK: usize = 32;

/// The strongest right singular directions of the sample `D_s` (S x R, `count` rows, read
/// block by block through `rows_of(start, len)`, never held whole) by a randomised range
/// finder with one power iteration (Halko, Martinsson, Tropp 2011):
/// `Y = D_s^T D_s Omega = sum_b D_b^T (D_b Omega)`, `Q = qr(Y)`, `D_s Q = U S W^T`,
/// directions `Q W`, energies `weight * s^2`; the sketch width `l` doubles from 64 until the
/// energy outside it is below `allowance`, as in the exact path. `O(S R l)` a try: linear in
/// P; memory a few R x l matrices and one block. Returns (directions, energies, total
/// energy), or `None` when the width reaches 4/5 of the rows (a basis would gain nothing).
fn randomized_directions(
    count: usize,
    rows: usize,
    rows_of: impl Fn(usize, usize) -> DMatrix<f64>,
    weight: f64,
    allowance: f64,
) -> Option<(DMatrix<f64>, Vec<f64>, f64)> {
    let blocks: Vec<(usize, usize)> = (0..count)
        .step_by(SAMPLE_BLOCK)
        .map(|s| (s, SAMPLE_BLOCK.min(count - s)))
        .collect();
    let total = blocks
        .iter()
        .map(|&(s, len)| rows_of(s, len).norm_squared())
        .sum::<f64>()
        * weight;
    // A fixed generator: the same basis on every run.
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut gaussian = move || {
        let mut uniform = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            ((state >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let (u, v) = (uniform(), uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    };
    let mut width = 64usize;
    loop {
        if 5 * width >= 4 * rows {
            return None;
        }
        let omega = DMatrix::from_fn(rows, width, |_, _| gaussian());
        let mut y = DMatrix::<f64>::zeros(rows, width);
        for &(s, len) in &blocks {
            let d = rows_of(s, len);
            let dt = d.transpose();
            // Each task owns a run of Y's columns: Y_c += D_b^T (D_b Omega_c).
            y.as_mut_slice()
                .par_chunks_mut(rows * SKETCH_CHUNK)
                .enumerate()
                .for_each(|(c, yc)| {
                    let cols = yc.len() / rows;
                    let z = &d * omega.columns(c * SKETCH_CHUNK, cols);
                    let mut yc = DMatrixViewMut::from_slice(yc, rows, cols);
                    yc.gemm(1.0, &dt, &z, 1.0);
                });
        }
        drop(omega);
        let q = y.qr().q();
        let mut b = DMatrix::<f64>::zeros(count, width);
        for &(s, len) in &blocks {
            let d = rows_of(s, len);
            let parts: Vec<DMatrix<f64>> = (0..width.div_ceil(SKETCH_CHUNK))
                .into_par_iter()
                .map(|c| {
                    let cols = SKETCH_CHUNK.min(width - c * SKETCH_CHUNK);
                    &d * q.columns(c * SKETCH_CHUNK, cols)
                })
                .collect();
            for (c, part) in parts.iter().enumerate() {
                b.view_mut((s, c * SKETCH_CHUNK), (len, part.ncols()))
                    .copy_from(part);
            }
        }
        let svd = b.svd(false, true);
        let energies: Vec<f64> = svd.singular_values.iter().map(|s| s * s * weight).collect();
        let captured: f64 = energies.iter().sum();
        let needed = directions_needed(total, &sorted_down(&energies), allowance);
        // Room for 10 directions of oversampling beyond those kept.
        if total - captured <= allowance && needed + 10 <= width {
            let w_t = svd.v_t.as_ref().expect("asked for V^T");
            let (directions, energies) = strongest_first(&energies, &(&q * w_t.transpose()));
            return Some((directions, energies, total));
        }
        width *= 2;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_randomised_finder_recovers_a_known_spectrum() {
        // ds = U diag(sigma) V^T with orthonormal U (S x r), V (R x r) from QR of fixed
        // matrices, singular values 2^-k: the energies must be sigma^2 (times the weight) and
        // the directions span V's.
        let (s, rows, r) = (300, 1800, 40);
        let mut x = 1u64;
        let mut next = || {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (x >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let u = DMatrix::from_fn(s, r, |_, _| next()).qr().q();
        let v = DMatrix::from_fn(rows, r, |_, _| next()).qr().q();
        let sigma: Vec<f64> = (0..r).map(|k| 0.5f64.powi(k as i32 / 4)).collect();
        let ds = &u
            * DMatrix::from_diagonal(&nalgebra::DVector::from_vec(sigma.clone()))
            * v.transpose();
        let weight = 3.0;
        let total: f64 = sigma.iter().map(|x| x * x * weight).sum();
        // Allow the energy of the weakest 8 directions to be left out.
        let allowance = sigma[r - 8..].iter().map(|x| x * x * weight).sum::<f64>() * 1.01;
        let (directions, energies, found_total) = randomized_directions(
            s,
            rows,
            |a, len| ds.rows(a, len).into_owned(),
            weight,
            allowance,
        )
        .expect("a basis");
        assert!((found_total - total).abs() < 1e-9 * total);
        for k in 0..r - 8 {
            let want = sigma[k] * sigma[k] * weight;
            assert!(
                (energies[k] - want).abs() < 1e-8 * total,
                "energy {k}: {} vs {want}",
                energies[k]
            );
        }
        // Each of the strong directions lies in V's span.
        for k in 0..r - 8 {
            let d = directions.column(k);
            let inside = (v.transpose() * d).norm();
            assert!((inside - 1.0).abs() < 1e-8, "direction {k}: {inside}");
        }
    }
}
