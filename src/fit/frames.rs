//! The frames as the least-squares steps on sparse weights read them: every step needs one of
//! two matrix products with the animation `F` (3P x N, one column per vertex), and computes
//! it over fixed blocks of vertices, either from a copy of the frames held in f64, from
//! blocks converted from the animation as they are needed ([`Frames::Streamed`]: no copy of
//! the clip, one block per thread in memory), or from the frames in a temporal basis
//! ([`Reduced`]: the products of its projection, cheaper by the basis' share of 3P).
//!
//! - the design product `D^T F^T` (4h x 3P) with the design `D[i, 4j + c] = w_ij [r_i; 1]_c`:
//!   the right-hand sides of the handle step;
//! - the trajectory products `B = F^T X` (N x 4h) with the handle matrices stacked,
//!   `X[3p + a, 4j + c] = T_jp[a, c]`: a vertex's `b_j = sum_p (T_jp [r; 1]) . v_ip` for
//!   every handle (`b_j = sum_c [r; 1]_c B[i, 4j + c]`), which with the pair moments
//!   ([`pair_moments`](super::weights::pair_moments)) gives its normal equations in the
//!   weights and in its rest position without a pass over the frames.

use nalgebra::{DMatrix, Matrix3, Vector3};
use rayon::prelude::*;

use super::linalg;
use super::weights::pair_moment;
use crate::animation::Animation;

/// Vertices per block. Fixed, so that sums over blocks, taken in order, do not depend on the
/// thread count.
pub(crate) const BLOCK: usize = 512;

/// Where the frames come from.
#[derive(Clone, Copy)]
pub(crate) enum Frames<'a> {
    /// Every frame held in f64, 3P x N (one column per vertex).
    Held(&'a DMatrix<f64>),
    /// Converted from the animation block by block.
    Streamed(&'a Animation),
    /// In a temporal basis ([`Reduced`]): the products are those of `U U^T F`.
    Reduced(&'a Reduced),
}

/// The frames in a temporal basis: `F ~ U C` with `U` (3P x q, orthonormal columns) and
/// `C = U^T F` (q x N). Every product of the steps is linear in `F`, so the steps on
/// `U U^T F` cost `q / 3P` of theirs: `F D = U (C D)`, `F^T X = C^T (U^T X)`. What is
/// lost is the frames' energy outside the basis, `|F|^2 - |C|^2`.
pub(crate) struct Reduced {
    basis: DMatrix<f64>,
    coords: DMatrix<f64>,
}

impl Reduced {
    /// The frames `f` (3P x N) in the basis `basis` (3P x q, orthonormal columns).
    pub(crate) fn new(f: &DMatrix<f64>, basis: DMatrix<f64>) -> Reduced {
        let q = basis.ncols();
        let mut coords = DMatrix::<f64>::zeros(q, f.ncols());
        coords
            .as_mut_slice()
            .par_chunks_mut(BLOCK * q)
            .enumerate()
            .for_each(|(b, out)| {
                let c = basis.tr_mul(&f.columns(b * BLOCK, out.len() / q));
                out.copy_from_slice(c.as_slice());
            });
        Reduced { basis, coords }
    }

    /// q, the basis' size.
    pub(crate) fn rank(&self) -> usize {
        self.basis.ncols()
    }
}

impl Frames<'_> {
    /// N.
    pub(crate) fn vertices(&self) -> usize {
        match self {
            Frames::Held(f) => f.ncols(),
            Frames::Streamed(a) => a.vertices(),
            Frames::Reduced(r) => r.coords.ncols(),
        }
    }

    /// P.
    pub(crate) fn frames(&self) -> usize {
        match self {
            Frames::Held(f) => f.nrows() / 3,
            Frames::Streamed(a) => a.frames(),
            Frames::Reduced(r) => r.basis.nrows() / 3,
        }
    }

    /// The number of columns of [`Frames::design_product`]: 3P, or q in a basis.
    pub(crate) fn design_width(&self) -> usize {
        match self {
            Frames::Reduced(r) => r.rank(),
            _ => 3 * self.frames(),
        }
    }

    /// A sum of [`Frames::design_product`]s over all 3P columns (m x 3P): in a basis, the
    /// sum `D^T C^T` times `U^T`, once.
    pub(crate) fn expand_design(&self, sum: DMatrix<f64>) -> DMatrix<f64> {
        match self {
            Frames::Reduced(r) => sum * r.basis.transpose(),
            _ => sum,
        }
    }

    /// The stacked handle matrices as [`Frames::trajectory_rows`] reads them: `X`, or
    /// `U^T X` in a basis.
    fn stack(&self, transforms: &[[f64; 12]], h: usize) -> DMatrix<f64> {
        let x = handle_stack(transforms, h, self.frames());
        match self {
            Frames::Reduced(r) => r.basis.tr_mul(&x),
            _ => x,
        }
    }

    /// `sum_{i in block} d_i^T v_i` (d.ncols() x 3P) for the block's rows `d` of a design
    /// matrix: `D_b^T F_b^T`.
    pub(crate) fn design_product(&self, s: usize, d: &DMatrix<f64>) -> DMatrix<f64> {
        let len = d.nrows();
        match self {
            Frames::Held(f) => (f.columns(s, len) * d).transpose(),
            Frames::Reduced(r) => (r.coords.columns(s, len) * d).transpose(),
            Frames::Streamed(a) => {
                let mut out = DMatrix::<f64>::zeros(d.ncols(), 3 * a.frames());
                for (r, l) in pieces(len, a.frames()) {
                    out += d.rows(r, l).transpose() * vertex_rows(a, s + r, l);
                }
                out
            }
        }
    }

    /// The trajectory products of vertices `s .. s + len`: `F_b^T X` (len x X.ncols()).
    pub(crate) fn trajectory_rows(&self, s: usize, len: usize, x: &DMatrix<f64>) -> DMatrix<f64> {
        match self {
            Frames::Held(f) => f.columns(s, len).transpose() * x,
            Frames::Reduced(r) => r.coords.columns(s, len).transpose() * x,
            Frames::Streamed(a) => {
                let mut out = DMatrix::<f64>::zeros(len, x.ncols());
                for (r, l) in pieces(len, a.frames()) {
                    out.rows_mut(r, l)
                        .copy_from(&(vertex_rows(a, s + r, l) * x));
                }
                out
            }
        }
    }

    /// Per block of [`BLOCK`] vertices `s .. s + len`, `visit(s, len, products)` with the
    /// block's trajectory products ([`Frames::trajectory_rows`]) for the handle matrices
    /// `transforms`; the results in block order.
    pub(crate) fn per_block<T: Send>(
        &self,
        transforms: &[[f64; 12]],
        h: usize,
        visit: impl Fn(usize, usize, &DMatrix<f64>) -> T + Sync,
    ) -> Vec<T> {
        let x = self.stack(transforms, h);
        (0..self.vertices().div_ceil(BLOCK))
            .into_par_iter()
            .map(|b| {
                let (s, len, products) = self.block_products(b, &x);
                visit(s, len, &products)
            })
            .collect()
    }

    /// [`Frames::per_block`] with one `part` of its own handed to each block's `visit` (a
    /// block's share of an output written in place), in block order: `parts` has one entry
    /// per block of [`BLOCK`] vertices.
    pub(crate) fn per_block_with<T: Send>(
        &self,
        transforms: &[[f64; 12]],
        h: usize,
        parts: Vec<T>,
        visit: impl Fn(usize, usize, &DMatrix<f64>, T) + Sync,
    ) {
        debug_assert_eq!(parts.len(), self.vertices().div_ceil(BLOCK));
        let x = self.stack(transforms, h);
        parts.into_par_iter().enumerate().for_each(|(b, part)| {
            let (s, len, products) = self.block_products(b, &x);
            visit(s, len, &products, part)
        });
    }

    /// Block `b`'s first vertex, its length and its trajectory products
    /// ([`Frames::trajectory_rows`]) with the stacked handle matrices `x`.
    fn block_products(&self, b: usize, x: &DMatrix<f64>) -> (usize, usize, DMatrix<f64>) {
        let (s, len) = (b * BLOCK, BLOCK.min(self.vertices() - b * BLOCK));
        (s, len, self.trajectory_rows(s, len, x))
    }
}

/// A block of `len` vertices cut into runs of at most [`linalg::streamed_block`] vertices
/// over `p` frames: (offset, length) pairs.
fn pieces(len: usize, p: usize) -> impl Iterator<Item = (usize, usize)> {
    let step = linalg::streamed_block(3 * p, BLOCK);
    (0..len).step_by(step).map(move |r| (r, step.min(len - r)))
}

/// Vertices `s .. s + len` of every frame as a len x 3P matrix (row `i - s`:
/// `x_i0 y_i0 z_i0 x_i1 ...`), in f64.
fn vertex_rows(animation: &Animation, s: usize, len: usize) -> DMatrix<f64> {
    let p = animation.frames();
    let mut out = DMatrix::<f64>::zeros(len, 3 * p);
    let data = out.as_mut_slice();
    for f in 0..p {
        let v = &animation.frame(f)[s..s + len];
        for a in 0..3 {
            let column = &mut data[(3 * f + a) * len..(3 * f + a + 1) * len];
            for (x, vi) in column.iter_mut().zip(v) {
                *x = vi[a] as f64;
            }
        }
    }
    out
}

/// The handle matrices stacked, `X[3p + a, 4j + c] = T_jp[a, c]` (3P x 4h).
pub(crate) fn handle_stack(transforms: &[[f64; 12]], h: usize, p: usize) -> DMatrix<f64> {
    DMatrix::<f64>::from_fn(3 * p, 4 * h, |row, col| {
        let (f, a, j, c) = (row / 3, row % 3, col / 4, col % 4);
        transforms[f * h + j][4 * a + c]
    })
}

/// The trajectory products of every vertex, `B = F^T X` (N x 4h), held.
pub(crate) fn trajectory_products(
    frames: Frames,
    transforms: &[[f64; 12]],
    h: usize,
) -> DMatrix<f64> {
    let n = frames.vertices();
    let x = frames.stack(transforms, h);
    let parts: Vec<DMatrix<f64>> = (0..n.div_ceil(BLOCK))
        .into_par_iter()
        .map(|b| {
            let (s, len) = (b * BLOCK, BLOCK.min(n - b * BLOCK));
            frames.trajectory_rows(s, len, &x)
        })
        .collect();
    let mut out = DMatrix::<f64>::zeros(n, 4 * h);
    for (b, part) in parts.into_iter().enumerate() {
        out.rows_mut(b * BLOCK, part.nrows()).copy_from(&part);
    }
    out
}

/// `b_j = sum_c [r; 1]_c B[row, 4j + c]` from trajectory products `products`.
pub(crate) fn projection(products: &DMatrix<f64>, row: usize, rest: &[f64; 3], j: usize) -> f64 {
    (0..3)
        .map(|c| rest[c] * products[(row, 4 * j + c)])
        .sum::<f64>()
        + products[(row, 4 * j + 3)]
}

/// The rest-pose step for one vertex from the pair moments `m` and its trajectory products:
/// `min_r sum_p |B_p r + c_p - v_p|^2` with `[B_p | c_p] = sum_j w_j T_jp`, that is
/// `min_r r^T N r - 2 r^T c` with `N = sum_jl w_j w_l M_jl[0..3, 0..3]` and
/// `c = sum_j w_j B[i, 4j + 0..3] - sum_jl w_j w_l M_jl[0..3, 3]`; a tiny ridge towards the
/// current position `r`, which is kept when the system is singular.
pub(crate) fn rest_from_products(
    r: &[f64; 3],
    weights: &[(u32, f64)],
    m: &[[f64; 16]],
    h: usize,
    products: &DMatrix<f64>,
    row: usize,
) -> [f64; 3] {
    let mut n = Matrix3::<f64>::zeros();
    let mut c = Vector3::<f64>::zeros();
    for &(j, wj) in weights {
        let j = j as usize;
        for a in 0..3 {
            c[a] += wj * products[(row, 4 * j + a)];
        }
        for &(l, wl) in weights {
            let mm = pair_moment(m, h, j, l as usize);
            for a in 0..3 {
                for b in 0..3 {
                    n[(a, b)] += wj * wl * mm[4 * a + b];
                }
                c[a] -= wj * wl * mm[4 * a + 3];
            }
        }
    }
    let ridge = 1e-9 * n.trace().max(f64::MIN_POSITIVE);
    n += Matrix3::identity() * ridge;
    c += Vector3::new(r[0], r[1], r[2]) * ridge;
    match n.cholesky().map(|ch| ch.solve(&c)) {
        Some(x) if x.iter().all(|v| v.is_finite()) => [x[0], x[1], x[2]],
        _ => *r,
    }
}

/// `sum_b part(s_b, len_b)` over the vertex blocks, added in block order, with a few parts
/// in memory at once ([`linalg::block_sum`]).
pub(crate) fn block_sum<T: Send + std::ops::AddAssign>(
    n: usize,
    zero: T,
    part: impl Fn(usize, usize) -> T + Sync,
) -> T {
    linalg::block_sum(n, BLOCK, zero, part)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::linalg::SplitMix;
    use crate::fit::random_clip;

    #[test]
    fn streamed_products_equal_the_held_ones_and_the_definition() {
        let (n, p, h) = (1100, 7, 3);
        let a = random_clip(n, p, 7);
        let held = DMatrix::<f64>::from_fn(3 * p, n, |row, i| a.frame(row / 3)[i][row % 3] as f64);
        let mut rng = SplitMix(3);
        let t: Vec<[f64; 12]> = (0..p * h)
            .map(|_| std::array::from_fn(|_| rng.normal()))
            .collect();
        let streamed = trajectory_products(Frames::Streamed(&a), &t, h);
        let kept = trajectory_products(Frames::Held(&held), &t, h);
        assert!((&streamed - &kept).amax() < 1e-12);
        // b_j of vertex 1050 by the definition sum_p (T_jp [r; 1]) . v_ip.
        let r = [0.3, -1.2, 0.7];
        for j in 0..h {
            let mut b = 0.0;
            for f in 0..p {
                let v = a.frame(f)[1050];
                let m = &t[f * h + j];
                for x in 0..3 {
                    let u =
                        m[4 * x] * r[0] + m[4 * x + 1] * r[1] + m[4 * x + 2] * r[2] + m[4 * x + 3];
                    b += u * v[x] as f64;
                }
            }
            assert!((projection(&streamed, 1050, &r, j) - b).abs() < 1e-10 * (1.0 + b.abs()));
        }
        // The design product, against sum_i d_i^T v_i.
        let d = DMatrix::<f64>::from_fn(BLOCK.min(n - 512), 5, |_, _| rng.normal());
        let got = Frames::Streamed(&a).design_product(512, &d);
        let held_got = Frames::Held(&held).design_product(512, &d);
        assert!((&got - &held_got).amax() < 1e-12);
        let mut want = 0.0;
        for r in 0..d.nrows() {
            want += d[(r, 2)] * a.frame(4)[512 + r][1] as f64;
        }
        assert!((got[(2, 3 * 4 + 1)] - want).abs() < 1e-10);
    }

    #[test]
    fn reduced_products_are_those_of_the_projected_frames() {
        // A random orthonormal basis of 9 of 3P = 21 directions; the products in it must be
        // those of the held frames projected onto it, U U^T F, over more than one block.
        let (n, p, h) = (1300, 7, 3);
        let a = random_clip(n, p, 11);
        let held = DMatrix::<f64>::from_fn(3 * p, n, |row, i| a.frame(row / 3)[i][row % 3] as f64);
        let mut rng = SplitMix(9);
        let basis = DMatrix::<f64>::from_fn(3 * p, 9, |_, _| rng.normal())
            .qr()
            .q();
        let projected = &basis * (basis.transpose() * &held);
        let reduced = Reduced::new(&held, basis);
        let frames = Frames::Reduced(&reduced);
        assert_eq!(
            (frames.vertices(), frames.frames(), frames.design_width()),
            (n, p, 9)
        );
        let t: Vec<[f64; 12]> = (0..p * h)
            .map(|_| std::array::from_fn(|_| rng.normal()))
            .collect();
        let want = trajectory_products(Frames::Held(&projected), &t, h);
        let got = trajectory_products(frames, &t, h);
        assert!((&got - &want).amax() < 1e-9 * (1.0 + want.amax()));
        let d = DMatrix::<f64>::from_fn(BLOCK.min(n - 1024), 5, |_, _| rng.normal());
        let want = Frames::Held(&projected).design_product(1024, &d);
        let got = frames.expand_design(frames.design_product(1024, &d));
        assert!((&got - &want).amax() < 1e-9 * (1.0 + want.amax()));
    }

    #[test]
    fn a_long_clip_is_converted_in_pieces_with_the_same_products() {
        // 3P = 9,000 values a vertex: a 512-vertex block is converted 466 vertices at a time.
        let (n, p, h) = (600, 3000, 2);
        assert_eq!(
            pieces(512, p).collect::<Vec<_>>(),
            vec![(0, 466), (466, 46)]
        );
        let a = random_clip(n, p, 7);
        let held = DMatrix::<f64>::from_fn(3 * p, n, |row, i| a.frame(row / 3)[i][row % 3] as f64);
        let mut rng = SplitMix(5);
        let t: Vec<[f64; 12]> = (0..p * h)
            .map(|_| std::array::from_fn(|_| rng.normal()))
            .collect();
        let streamed = trajectory_products(Frames::Streamed(&a), &t, h);
        let kept = trajectory_products(Frames::Held(&held), &t, h);
        assert!((&streamed - &kept).amax() < 1e-9);
        let d = DMatrix::<f64>::from_fn(512, 3, |_, _| rng.normal());
        let got = Frames::Streamed(&a).design_product(0, &d);
        let want = Frames::Held(&held).design_product(0, &d);
        assert!((&got - &want).amax() < 1e-9);
    }

    #[test]
    fn block_sums_add_every_block_once() {
        let n = 512 * 19 + 3;
        let total = block_sum(n, 0usize, |_, len| len);
        assert_eq!(total, n);
    }
}
