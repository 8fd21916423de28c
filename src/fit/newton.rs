//! Levenberg-Marquardt steps on a sparse rig with its supports fixed: rest positions, weights
//! and handles move together, where the alternation moves one block at a time and crawls
//! along the valleys that couple them.
//!
//! The residuals are `e_ip = sum_j w_ij T_jp [r_i; 1] - v_ip`. Per vertex the variables are
//! its rest position and its weights on its support (`sum w = 1` kept by writing the last
//! weight's change as minus the others'), per handle and frame the handle's own parameters
//! (`L_jp = G(x_jp)`, the first-order change of `T_jp`):
//!
//! - affine: the 12 entries, `L = x`;
//! - rigid: a rotation `theta` about the handle's centre `c_jp = T_jp [c_j; 1]` and a
//!   translation `t`, `L = [theta]x T' + [0 | t]` with `T' = T_jp - [0 | c_jp]`;
//! - similarity: also a scale `s`, `L += s T'`.
//!
//! The Gauss-Newton system `(J^T J + lambda D) dx = -J^T e` is solved by eliminating the
//! vertices' small blocks (`3 + |S_i| - 1` variables each) and conjugate gradients on the
//! handles' Schur complement, preconditioned by its handle-frame diagonal blocks. Every product
//! it needs is a sum over the frames of bilinear forms in the handle matrices, so it is
//! computed from moments, without a pass over the frames:
//!
//! - `M_jl = sum_p T_jp^T T_lp` (the pair moments) and the trajectory products
//!   `B = F^T X` give the vertices' blocks and gradients;
//! - `Q_jl = sum_i w_ij w_il [r_i; 1][r_i; 1]^T` and `Y = F D` give the handles' blocks and
//!   gradients: `dE/dT_jp = sum_l T_lp Q_lj - Y_p[.., 4j..4j + 4]`;
//! - in the conjugate gradients, `N_lj = sum_p T_lp^T L_jp` carries the handles' step to the
//!   vertices and `Sigma_lj = sum_i w_ij s_il [r_i; 1]^T` (`s_il = w_il [dr_i; 0] +
//!   dw_il [r_i; 1]`) carries the vertices' step to the handles.
//!
//! A step moves rotations along the exponential map (`exp([theta]x)`, a similarity's scale
//! by `exp(s)`), and cuts a vertex's weight change short where it would make a weight
//! negative; the caller keeps it only if the energy falls.

use nalgebra::{DMatrix, DVector, Vector3};
use rayon::prelude::*;

use super::frames::{BLOCK, Frames, block_sum};
use super::handles::{Sparse, apply, centres, design};
use super::weights::{moment_form, pair_moment};
use crate::rig::Transform;

/// The conjugate gradients stop when the residual has fallen by this share.
const CG_TOLERANCE: f64 = 1e-2;

/// A 4x4 row-major matrix.
type M4 = [f64; 16];

/// A 3x4 row-major matrix (a handle matrix or its change).
type M34 = [f64; 12];

/// Parameters per handle and frame.
fn parameters(kind: Transform) -> usize {
    match kind {
        Transform::Affine => 12,
        Transform::Rigid => 6,
        Transform::Similarity => 7,
    }
}

/// `L = G(x)` for the centred handle matrix `c` (`T'`).
fn change(kind: Transform, c: &M34, x: &[f64]) -> M34 {
    match kind {
        Transform::Affine => std::array::from_fn(|e| x[e]),
        Transform::Rigid | Transform::Similarity => {
            let t = [x[0], x[1], x[2]];
            let cross = [[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]];
            let s = if kind == Transform::Similarity {
                x[6]
            } else {
                0.0
            };
            let mut l = [0f64; 12];
            for a in 0..3 {
                for col in 0..4 {
                    let mut v = s * c[4 * a + col];
                    for b in 0..3 {
                        v += cross[a][b] * c[4 * b + col];
                    }
                    l[4 * a + col] = v;
                }
                l[4 * a + 3] += x[3 + a];
            }
            l
        }
    }
}

/// `G^T Gamma`: the parameters' gradient from the gradient `gamma` with respect to the
/// handle matrix.
fn adjoint(kind: Transform, c: &M34, gamma: &M34, out: &mut [f64]) {
    match kind {
        Transform::Affine => out.copy_from_slice(gamma),
        Transform::Rigid | Transform::Similarity => {
            // M = Gamma T'^T (3x3).
            let m =
                |a: usize, b: usize| (0..4).map(|k| gamma[4 * a + k] * c[4 * b + k]).sum::<f64>();
            out[0] = m(2, 1) - m(1, 2);
            out[1] = m(0, 2) - m(2, 0);
            out[2] = m(1, 0) - m(0, 1);
            for a in 0..3 {
                out[3 + a] = gamma[4 * a + 3];
            }
            if kind == Transform::Similarity {
                out[6] = m(0, 0) + m(1, 1) + m(2, 2);
            }
        }
    }
}

/// `T + G(x)` carried along the manifold of the kind: `exp(s) exp([theta]x) T' + [0 | c + t]`
/// for rigid and similarity handles, `T + x` for affine ones.
fn moved(kind: Transform, t: &M34, c: &M34, x: &[f64]) -> M34 {
    match kind {
        Transform::Affine => std::array::from_fn(|e| t[e] + x[e]),
        Transform::Rigid | Transform::Similarity => {
            let theta = Vector3::new(x[0], x[1], x[2]);
            let rot = nalgebra::Rotation3::new(theta).into_inner();
            let s = if kind == Transform::Similarity {
                x[6].exp()
            } else {
                1.0
            };
            let mut out = [0f64; 12];
            for a in 0..3 {
                for col in 0..4 {
                    out[4 * a + col] =
                        s * (0..3).map(|b| rot[(a, b)] * c[4 * b + col]).sum::<f64>();
                }
                // c_jp = T - T' in the last column.
                out[4 * a + 3] += t[4 * a + 3] - c[4 * a + 3] + x[3 + a];
            }
            out
        }
    }
}

/// `X[0..3, ..] b` for a 4x4 row-major `X`.
fn upper(x: &M4, b: &[f64; 4]) -> [f64; 3] {
    std::array::from_fn(|r| (0..4).map(|c| x[4 * r + c] * b[c]).sum())
}

/// `A B` for a 3x4 `A` and 4x4 `B`, added to `out`.
fn add_product(out: &mut M34, a: &M34, b: &M4) {
    for r in 0..3 {
        for c in 0..4 {
            out[4 * r + c] += (0..4).map(|k| a[4 * r + k] * b[4 * k + c]).sum::<f64>();
        }
    }
}

/// One vertex's eliminated block: its support and weights, `[r; 1]`, and its system in its
/// free variables.
struct VertexBlock {
    support: Vec<usize>,
    weights: Vec<f64>,
    rh: [f64; 4],
    /// Whether the rest position is free.
    moves: bool,
    hessian: DMatrix<f64>,
    gradient: DVector<f64>,
}

impl VertexBlock {
    /// Free variables: 3 for a free rest position, one less than the support for the
    /// weights (the last one's change is minus the others').
    fn size(&self) -> usize {
        // A vertex without weights (the weight step can leave one) takes no part.
        match self.support.len() {
            0 => 0,
            s => usize::from(self.moves) * 3 + s - 1,
        }
    }

    /// `Z^T v` for a vector `v` over the rest position and every weight of the support,
    /// with `Z` the change of variables from the free ones to those.
    fn reduce(&self, full: &[f64]) -> DVector<f64> {
        let (s, o) = (self.support.len(), if self.moves { 3 } else { 0 });
        DVector::from_fn(self.size(), |x, _| {
            if x < o {
                full[x]
            } else {
                full[3 + x - o] - full[3 + s - 1]
            }
        })
    }

    /// `Z^T H Z` for a matrix `H` over the rest position and every weight.
    fn reduce_matrix(&self, full: &DMatrix<f64>) -> DMatrix<f64> {
        // Free variable x is full variable index(x), less the last weight's for weights.
        let (s, o) = (self.support.len(), if self.moves { 3 } else { 0 });
        let last = 3 + s - 1;
        let index = |x: usize| if x < o { (x, false) } else { (3 + x - o, true) };
        DMatrix::from_fn(self.size(), self.size(), |r, c| {
            let ((a, sa), (b, sb)) = (index(r), index(c));
            let mut v = full[(a, b)];
            if sb {
                v -= full[(a, last)];
            }
            if sa {
                v -= full[(last, b)];
            }
            if sa && sb {
                v += full[(last, last)];
            }
            v
        })
    }

    /// `Z y`: the rest position's change and every weight's.
    fn expand(&self, y: &DVector<f64>) -> ([f64; 3], Vec<f64>) {
        let s = self.support.len();
        if s == 0 {
            return ([0.0; 3], Vec::new());
        }
        let o = if self.moves { 3 } else { 0 };
        let mut dw: Vec<f64> = (0..s - 1).map(|a| y[o + a]).collect();
        dw.push(-dw.iter().sum::<f64>());
        let dr = if self.moves {
            [y[0], y[1], y[2]]
        } else {
            [0.0; 3]
        };
        (dr, dw)
    }
}

/// The linearisation of the energy at a rig; [`Linearised::propose`] makes damped steps
/// from it.
pub(crate) struct Linearised<'a> {
    kind: Transform,
    h: usize,
    p: usize,
    transforms: &'a [[f64; 12]],
    rest: &'a [[f64; 3]],
    /// `T'_jp` (the handle matrices for affine handles).
    centred: Vec<M34>,
    /// `Q_jl` for `j <= l`.
    q: Vec<M4>,
    /// Per handle, the handles it shares a vertex with (itself included).
    neighbours: Vec<Vec<usize>>,
    vertices: Vec<VertexBlock>,
    /// The handles' gradient, `(p h + j) d + k`.
    gradient: Vec<f64>,
    /// The handles' diagonal blocks of `J^T J` (d x d, row-major) per handle and frame.
    diagonal: Vec<Vec<f64>>,
}

impl<'a> Linearised<'a> {
    /// The linearisation at rest positions `rest`, weights `sparse` and handles `transforms`
    /// (`P h`, frame-major) with their pair moments `m` and trajectory products `products` on
    /// the frames `data`.
    pub(crate) fn new(
        kind: Transform,
        data: Frames,
        (rest, sparse, transforms): (&'a [[f64; 3]], &'a Sparse, &'a [[f64; 12]]),
        (m, products): (&[M4], &DMatrix<f64>),
        h: usize,
        moves_rest: bool,
    ) -> Linearised<'a> {
        let n = rest.len();
        let p = transforms.len() / h;
        let d = parameters(kind);
        let q = rest_pair_moments(rest, sparse, h);
        let (_, centre) = centres(rest, sparse, h);
        let neighbours: Vec<Vec<usize>> = (0..h)
            .map(|j| {
                (0..h)
                    .filter(|&l| q[j.min(l) * h + j.max(l)][15] > 0.0)
                    .collect()
            })
            .collect();
        let centred = centred_handles(kind, transforms, &centre, h);
        let vertices: Vec<VertexBlock> = (0..n)
            .into_par_iter()
            .map(|i| VertexBlock::at(i, (rest, sparse), (m, products), h, moves_rest))
            .collect();
        // Y = F D (3P x 4h) for the handles' gradient, and their diagonal blocks.
        let yt = block_sum(
            n,
            DMatrix::<f64>::zeros(4 * h, data.design_width()),
            |s, len| data.design_product(s, &design(rest, sparse, s, len, h)),
        );
        let y = data.expand_design(yt).transpose();
        let diagonal: Vec<Vec<f64>> = (0..p * h)
            .into_par_iter()
            .map(|e| handle_diagonal(kind, &centred[e], &q[(e % h) * h + e % h], d))
            .collect();
        let mut linear = Linearised {
            kind,
            h,
            p,
            transforms,
            rest,
            centred,
            q,
            neighbours,
            vertices,
            gradient: Vec::new(),
            diagonal,
        };
        linear.gradient = linear.handle_gradient(&y);
        linear
    }

    /// The handles' gradient `dE/dT_jp = sum_l T_lp Q_lj - Y_p[.., 4j..4j + 4]`, then `G^T`
    /// (`Y = F D`, 3P x 4h).
    fn handle_gradient(&self, y: &DMatrix<f64>) -> Vec<f64> {
        let (h, p, d) = (self.h, self.p, parameters(self.kind));
        let mut gradient = vec![0f64; p * h * d];
        self.add_adjoints(&mut gradient, |f, j| {
            let mut gamma = [0f64; 12];
            for &l in &self.neighbours[j] {
                add_product(
                    &mut gamma,
                    &self.transforms[f * h + l],
                    &self.q[j.min(l) * h + j.max(l)],
                );
            }
            for a in 0..3 {
                for c in 0..4 {
                    gamma[4 * a + c] -= y[(3 * f + a, 4 * j + c)];
                }
            }
            gamma
        });
        gradient
    }
}

/// `Q_jl = sum_i w_ij w_il [r_i; 1] [r_i; 1]^T` for `j <= l` (h x h blocks of 4 x 4).
fn rest_pair_moments(rest: &[[f64; 3]], sparse: &Sparse, h: usize) -> Vec<M4> {
    let mut q = vec![[0f64; 16]; h * h];
    for (i, r) in rest.iter().enumerate() {
        let rh = [r[0], r[1], r[2], 1.0];
        for &(j, wj) in &sparse[i] {
            let j = j as usize;
            for &(l, wl) in &sparse[i] {
                let l = l as usize;
                if j > l {
                    continue;
                }
                let out = &mut q[j * h + l];
                for x in 0..4 {
                    for y in 0..4 {
                        out[4 * x + y] += wj * wl * rh[x] * rh[y];
                    }
                }
            }
        }
    }
    q
}

/// `T'_jp`: the handles with their translation taken at their rest centre (the handle matrices
/// themselves for affine handles).
fn centred_handles(
    kind: Transform,
    transforms: &[[f64; 12]],
    centre: &[[f64; 3]],
    h: usize,
) -> Vec<M34> {
    transforms
        .iter()
        .enumerate()
        .map(|(e, t)| {
            let mut c = *t;
            if kind != Transform::Affine {
                let r = centre[e % h];
                let at = apply(t, &r);
                for a in 0..3 {
                    c[4 * a + 3] -= at[a];
                }
            }
            c
        })
        .collect()
}

/// A handle's diagonal block of `J^T J` (d x d, row-major) in one frame: `<G(e_k) Q_jj,
/// G(e_k2)>` for its centred matrix `centred` and `Q_jj` (`qq`).
fn handle_diagonal(kind: Transform, centred: &M34, qq: &M4, d: usize) -> Vec<f64> {
    let basis: Vec<M34> = (0..d)
        .map(|k| {
            let mut x = vec![0f64; d];
            x[k] = 1.0;
            change(kind, centred, &x)
        })
        .collect();
    let mut out = vec![0f64; d * d];
    for k in 0..d {
        let mut lq = [0f64; 12];
        add_product(&mut lq, &basis[k], qq);
        for k2 in 0..d {
            out[k * d + k2] = (0..12).map(|x| lq[x] * basis[k2][x]).sum();
        }
    }
    out
}

impl VertexBlock {
    /// Vertex `i`'s block of the linearisation: its Hessian and gradient in its rest position
    /// (when it moves) and its weights, reduced to the weights' simplex.
    fn at(
        i: usize,
        (rest, sparse): (&[[f64; 3]], &Sparse),
        (m, products): (&[M4], &DMatrix<f64>),
        h: usize,
        moves_rest: bool,
    ) -> VertexBlock {
        let r = rest[i];
        let rh = [r[0], r[1], r[2], 1.0];
        let support: Vec<usize> = sparse[i].iter().map(|e| e.0 as usize).collect();
        let weights: Vec<f64> = sparse[i].iter().map(|e| e.1).collect();
        let s = support.len();
        let mut full = DMatrix::<f64>::zeros(3 + s, 3 + s);
        let mut g = vec![0f64; 3 + s];
        for x in 0..s {
            for y in 0..s {
                let mm = pair_moment(m, h, support[x], support[y]);
                let (wx, wy) = (weights[x], weights[y]);
                for a in 0..3 {
                    for b in 0..3 {
                        full[(a, b)] += wx * wy * mm[4 * a + b];
                    }
                }
                // H_ra for a = y: sum_x w_x M_x,a[0..3, ..] rh.
                let u = upper(&mm, &rh);
                for a in 0..3 {
                    full[(a, 3 + y)] += wx * u[a];
                    g[a] += wx * wy * u[a];
                }
                let f = moment_form(&mm, &r);
                full[(3 + x, 3 + y)] = f;
                g[3 + x] += wy * f;
            }
        }
        for x in 0..s {
            let j = support[x];
            let mut b = products[(i, 4 * j + 3)];
            for a in 0..3 {
                full[(3 + x, a)] = full[(a, 3 + x)];
                g[a] -= weights[x] * products[(i, 4 * j + a)];
                b += rh[a] * products[(i, 4 * j + a)];
            }
            g[3 + x] -= b;
        }
        let mut block = VertexBlock {
            support,
            weights,
            rh,
            moves: moves_rest,
            hessian: DMatrix::zeros(0, 0),
            gradient: DVector::zeros(0),
        };
        block.hessian = block.reduce_matrix(&full);
        block.gradient = block.reduce(&g);
        block
    }
}

impl<'a> Linearised<'a> {
    /// `L_jp = G(x_jp)` for every handle and frame.
    fn changes(&self, x: &[f64]) -> Vec<M34> {
        let d = parameters(self.kind);
        (0..self.p * self.h)
            .into_par_iter()
            .map(|e| change(self.kind, &self.centred[e], &x[e * d..(e + 1) * d]))
            .collect()
    }

    /// `N_lj = sum_p T_lp^T L_jp` for neighbouring pairs (zero for the others), `l h + j`.
    fn pair_changes(&self, l: &[M34]) -> Vec<M4> {
        let (h, p) = (self.h, self.p);
        (0..h * h)
            .into_par_iter()
            .map(|e| {
                let (a, j) = (e / h, e % h);
                let mut out = [0f64; 16];
                if self.neighbours[a].binary_search(&j).is_err() {
                    return out;
                }
                for f in 0..p {
                    let (t, c) = (&self.transforms[f * h + a], &l[f * h + j]);
                    for r in 0..4 {
                        for col in 0..4 {
                            out[4 * r + col] +=
                                t[r] * c[col] + t[4 + r] * c[4 + col] + t[8 + r] * c[8 + col];
                        }
                    }
                }
                out
            })
            .collect()
    }

    /// `J_z^T J_c x` of vertex `v` over its rest position and every weight (`3 + s` values
    /// into `full`), from the pair changes `n` ([`Linearised::pair_changes`]).
    fn vertex_product(&self, v: &VertexBlock, n: &[M4], full: &mut [f64]) {
        let (h, s) = (self.h, v.support.len());
        full.fill(0.0);
        for x in 0..s {
            for y in 0..s {
                let nn = &n[v.support[x] * h + v.support[y]];
                let u = upper(nn, &v.rh);
                let ww = v.weights[x] * v.weights[y];
                for a in 0..3 {
                    full[a] += ww * u[a];
                }
                full[3 + x] += v.weights[y] * (u[0] * v.rh[0] + u[1] * v.rh[1] + u[2] * v.rh[2])
                    + v.weights[y] * (0..4).map(|c| nn[12 + c] * v.rh[c]).sum::<f64>();
            }
        }
    }

    /// Adds vertex `v`'s share `w_ij s_il [r_i; 1]^T` of every `Sigma_lj` for its changes
    /// `dr` and `dw` to `acc` (`l h + j`).
    fn add_sigma(&self, acc: &mut [M4], v: &VertexBlock, dr: &[f64; 3], dw: &[f64]) {
        let h = self.h;
        for (x, &l) in v.support.iter().enumerate() {
            let wl = v.weights[x];
            let sl = [
                wl * dr[0] + dw[x] * v.rh[0],
                wl * dr[1] + dw[x] * v.rh[1],
                wl * dr[2] + dw[x] * v.rh[2],
                dw[x],
            ];
            let outer: [f64; 16] = std::array::from_fn(|e| sl[e / 4] * v.rh[e % 4]);
            for (yy, &j) in v.support.iter().enumerate() {
                let wj = v.weights[yy];
                let out = &mut acc[l * h + j];
                for e in 0..16 {
                    out[e] += wj * outer[e];
                }
            }
        }
    }

    /// `sum_b visit(block b, acc)` of the `Sigma_lj` shares over fixed blocks of vertices,
    /// added in block order.
    fn sigma_over(&self, visit: impl Fn(usize, &[VertexBlock], &mut [M4]) + Sync) -> Vec<M4> {
        let h = self.h;
        let parts: Vec<Vec<M4>> = self
            .vertices
            .par_chunks(BLOCK)
            .enumerate()
            .map(|(b, vs)| {
                let mut acc = vec![[0f64; 16]; h * h];
                visit(b * BLOCK, vs, &mut acc);
                acc
            })
            .collect();
        let mut sigma = vec![[0f64; 16]; h * h];
        for part in parts {
            for (x, y) in sigma.iter_mut().zip(&part) {
                for e in 0..16 {
                    x[e] += y[e];
                }
            }
        }
        sigma
    }

    /// Adds `G^T Gamma_jp` to `out` (`P h d`) for every handle and frame, with `Gamma_jp =
    /// gamma(p, j)`, a gradient with respect to the handle matrix.
    fn add_adjoints(&self, out: &mut [f64], gamma: impl Fn(usize, usize) -> M34 + Sync) {
        let (h, d) = (self.h, parameters(self.kind));
        out.par_chunks_mut(h * d).enumerate().for_each(|(f, out)| {
            let mut g = vec![0f64; d];
            for j in 0..h {
                adjoint(self.kind, &self.centred[f * h + j], &gamma(f, j), &mut g);
                for k in 0..d {
                    out[j * d + k] += g[k];
                }
            }
        });
    }

    /// `J_c^T J_z y` from the `Sigma_lj`, added to `out` (`P h d`):
    /// `Gamma_jp = sum_l T_lp Sigma_lj`, then `G^T Gamma`.
    fn sigma_to_handles(&self, sigma: &[M4], out: &mut [f64]) {
        let h = self.h;
        self.add_adjoints(out, |f, j| {
            let mut gamma = [0f64; 12];
            for &l in &self.neighbours[j] {
                add_product(&mut gamma, &self.transforms[f * h + l], &sigma[l * h + j]);
            }
            gamma
        });
    }

    /// `J_z^T J_c x` per vertex (reduced), from the handles' changes `l`.
    fn to_vertices(&self, l: &[M34]) -> Vec<DVector<f64>> {
        let n = self.pair_changes(l);
        self.vertices
            .par_iter()
            .map(|v| {
                let mut full = vec![0f64; 3 + v.support.len()];
                self.vertex_product(v, &n, &mut full);
                v.reduce(&full)
            })
            .collect()
    }

    /// `J_c^T J_z y` for the vertices' (reduced) changes `y`, added to `out` (`P h d`).
    fn to_handles(&self, y: &[DVector<f64>], out: &mut [f64]) {
        let sigma = self.sigma_over(|s, vs, acc| {
            for (x, v) in vs.iter().enumerate() {
                let (dr, dw) = v.expand(&y[s + x]);
                self.add_sigma(acc, v, &dr, &dw);
            }
        });
        self.sigma_to_handles(&sigma, out);
    }

    /// `-J_c^T J_z A^-1 J_z^T J_c x`, the vertices' part of the Schur complement's product,
    /// added to `out`, in one pass over the vertices: `factors` hold each vertex's damped `A`
    /// factorised (`None`: no free variables, or not positive definite).
    fn through_vertices(
        &self,
        l: &[M34],
        factors: &[Option<nalgebra::Cholesky<f64, nalgebra::Dyn>>],
        out: &mut [f64],
    ) {
        let n = self.pair_changes(l);
        let sigma = self.sigma_over(|s, vs, acc| {
            let mut full = Vec::new();
            for (x, v) in vs.iter().enumerate() {
                let Some(factor) = &factors[s + x] else {
                    continue;
                };
                full.resize(3 + v.support.len(), 0.0);
                self.vertex_product(v, &n, &mut full);
                let y = -factor.solve(&v.reduce(&full));
                let (dr, dw) = v.expand(&y);
                self.add_sigma(acc, v, &dr, &dw);
            }
        });
        self.sigma_to_handles(&sigma, out);
    }

    /// `J_c^T J_c x` from the handles' changes `l`, added to `out`:
    /// `Gamma_jp = sum_k L_kp Q_kj`, then `G^T Gamma`.
    fn among_handles(&self, l: &[M34], out: &mut [f64]) {
        let h = self.h;
        self.add_adjoints(out, |f, j| {
            let mut gamma = [0f64; 12];
            for &k in &self.neighbours[j] {
                add_product(&mut gamma, &l[f * h + k], &self.q[j.min(k) * h + j.max(k)]);
            }
            gamma
        });
    }

    /// A damped step: the rig moved by the solution of `(J^T J + lambda diag) dx = -J^T e`
    /// by at most `iterations` conjugate-gradient iterations (the weights kept non-negative and
    /// summing to one).
    pub(crate) fn propose(
        &self,
        lambda: f64,
        iterations: usize,
    ) -> (Vec<[f64; 3]>, Sparse, Vec<[f64; 12]>) {
        let (h, p, d) = (self.h, self.p, parameters(self.kind));
        let cameras = p * h;
        let factors = self.vertex_factors(lambda);
        let solve = |i: usize, b: &DVector<f64>| -> DVector<f64> {
            match &factors[i] {
                Some(c) => c.solve(b),
                None => DVector::zeros(b.len()),
            }
        };
        let preconditioner = self.handle_preconditioner(lambda);
        let damping: Vec<f64> = self
            .diagonal
            .iter()
            .flat_map(|b| (0..d).map(move |x| lambda * b[x * d + x]))
            .collect();
        // S x = (H_cc + lambda D) x - H_cz (H_zz + lambda D)^-1 H_zc x.
        let apply_s = |x: &[f64]| -> Vec<f64> {
            let l = self.changes(x);
            let mut out: Vec<f64> = x.iter().zip(&damping).map(|(a, b)| a * b).collect();
            self.among_handles(&l, &mut out);
            self.through_vertices(&l, &factors, &mut out);
            out
        };
        let precondition = |r: &[f64]| -> Vec<f64> {
            let mut z = vec![0f64; r.len()];
            z.par_chunks_mut(d).enumerate().for_each(|(e, z)| {
                let b = &preconditioner[e];
                for a in 0..d {
                    z[a] = (0..d).map(|c| b[(a, c)] * r[e * d + c]).sum();
                }
            });
            z
        };
        // Right-hand side: -g_c + H_cz H_zz^-1 g_z.
        let gz: Vec<DVector<f64>> = (0..self.vertices.len())
            .into_par_iter()
            .map(|i| solve(i, &self.vertices[i].gradient))
            .collect();
        let mut b: Vec<f64> = self.gradient.iter().map(|g| -g).collect();
        self.to_handles(&gz, &mut b);
        let x = conjugate_gradients(&b, apply_s, precondition, iterations);
        // The vertices' step: -(H_zz + lambda D)^-1 (g_z + H_zc x).
        let l = self.changes(&x);
        let t = self.to_vertices(&l);
        let steps: Vec<DVector<f64>> = (0..t.len())
            .into_par_iter()
            .map(|i| -solve(i, &(&self.vertices[i].gradient + &t[i])))
            .collect();
        let transforms: Vec<[f64; 12]> = (0..cameras)
            .into_par_iter()
            .map(|e| {
                moved(
                    self.kind,
                    &self.transforms[e],
                    &self.centred[e],
                    &x[e * d..(e + 1) * d],
                )
            })
            .collect();
        let (rest, sparse): (Vec<[f64; 3]>, Sparse) = self
            .vertices
            .par_iter()
            .zip(&steps)
            .enumerate()
            .map(|(i, (v, y))| v.stepped(&self.rest[i], y))
            .unzip();
        (rest, sparse, transforms)
    }

    /// The vertices' damped blocks `H_zz + lambda D`, factorised (`None` for an empty one).
    fn vertex_factors(&self, lambda: f64) -> Vec<Option<nalgebra::Cholesky<f64, nalgebra::Dyn>>> {
        self.vertices
            .par_iter()
            .map(|v| {
                let size = v.size();
                if size == 0 {
                    return None;
                }
                let mut a = v.hessian.clone();
                let trace = a.trace() / size as f64;
                for x in 0..size {
                    a[(x, x)] += lambda * a[(x, x)] + 1e-9 * trace.max(f64::MIN_POSITIVE);
                }
                a.cholesky()
            })
            .collect()
    }

    /// The handles' damped diagonal blocks, inverted: the conjugate gradients' preconditioner.
    fn handle_preconditioner(&self, lambda: f64) -> Vec<DMatrix<f64>> {
        let d = parameters(self.kind);
        self.diagonal
            .par_iter()
            .map(|b| {
                let mut a = DMatrix::from_row_slice(d, d, b);
                let trace = a.trace() / d as f64;
                for x in 0..d {
                    a[(x, x)] += lambda * a[(x, x)] + 1e-9 * trace.max(f64::MIN_POSITIVE);
                }
                a.cholesky()
                    .map(|c| c.inverse())
                    .unwrap_or_else(|| DMatrix::zeros(d, d))
            })
            .collect()
    }
}

/// Preconditioned conjugate gradients from zero on `S x = b` (`apply_s` multiplies by `S`),
/// at most `iterations`, stopping once the residual falls to [`CG_TOLERANCE`] of its start
/// or the curvature stops being positive.
fn conjugate_gradients(
    b: &[f64],
    apply_s: impl Fn(&[f64]) -> Vec<f64>,
    precondition: impl Fn(&[f64]) -> Vec<f64>,
    iterations: usize,
) -> Vec<f64> {
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let mut x = vec![0f64; b.len()];
    let mut r = b.to_vec();
    let mut z = precondition(&r);
    let mut dir = z.clone();
    let mut rz = dot(&r, &z);
    let start = dot(&r, &r).sqrt();
    for _ in 0..iterations {
        if dot(&r, &r).sqrt() <= CG_TOLERANCE * start || rz <= 0.0 {
            break;
        }
        let sd = apply_s(&dir);
        let curvature = dot(&dir, &sd);
        if curvature <= 0.0 {
            break;
        }
        let alpha = rz / curvature;
        for e in 0..x.len() {
            x[e] += alpha * dir[e];
            r[e] -= alpha * sd[e];
        }
        z = precondition(&r);
        let next = dot(&r, &z);
        let beta = next / rz;
        rz = next;
        for e in 0..dir.len() {
            dir[e] = z[e] + beta * dir[e];
        }
    }
    x
}

impl VertexBlock {
    /// The vertex after its step `y`: its rest position `r` moved (kept when the move is not
    /// finite), and its weights moved by the largest share of their change that keeps them
    /// non-negative, renormalised (kept when that leaves none).
    fn stepped(&self, r: &[f64; 3], y: &DVector<f64>) -> ([f64; 3], Vec<(u32, f64)>) {
        let (dr, dw) = self.expand(y);
        let mut share = 1f64;
        for (w, c) in self.weights.iter().zip(&dw) {
            if w + c < 0.0 {
                share = share.min(w / -c);
            }
        }
        let mut row: Vec<(u32, f64)> = self
            .support
            .iter()
            .zip(self.weights.iter().zip(&dw))
            .map(|(&j, (w, c))| (j as u32, (w + share * c).max(0.0)))
            .filter(|e| e.1 > 0.0)
            .collect();
        let sum: f64 = row.iter().map(|e| e.1).sum();
        if sum > 0.0 && sum.is_finite() {
            for e in &mut row {
                e.1 /= sum;
            }
        } else {
            row = self
                .support
                .iter()
                .zip(&self.weights)
                .map(|(&j, &w)| (j as u32, w))
                .collect();
        }
        let moved = [r[0] + dr[0], r[1] + dr[1], r[2] + dr[2]];
        let moved = if moved.iter().all(|x| x.is_finite()) {
            moved
        } else {
            *r
        };
        (moved, row)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::frames::trajectory_products;
    use crate::fit::handles::apply;
    use crate::fit::linalg::SplitMix;
    use crate::fit::weights::pair_moments;

    /// A rig's squared error over every vertex and frame, by its definition.
    fn energy(
        rest: &[[f64; 3]],
        sparse: &Sparse,
        transforms: &[[f64; 12]],
        frames: &DMatrix<f64>,
        h: usize,
    ) -> f64 {
        let p = frames.nrows() / 3;
        let mut e = 0.0;
        for (i, r) in rest.iter().enumerate() {
            for f in 0..p {
                let mut x = [0f64; 3];
                for &(j, w) in &sparse[i] {
                    let y = apply(&transforms[f * h + j as usize], r);
                    for a in 0..3 {
                        x[a] += w * y[a];
                    }
                }
                for a in 0..3 {
                    e += (x[a] - frames[(3 * f + a, i)]).powi(2);
                }
            }
        }
        e
    }

    /// A random handle matrix of the kind: a rotation (scaled for a similarity) and a
    /// translation, or any 3x4 matrix near the identity.
    fn random_handle(kind: Transform, rng: &mut SplitMix) -> [f64; 12] {
        let axis = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.5;
        let rot = nalgebra::Rotation3::new(axis).into_inner();
        let s = match kind {
            Transform::Similarity => 1.0 + 0.2 * rng.normal(),
            _ => 1.0,
        };
        let mut t = [0f64; 12];
        for a in 0..3 {
            for b in 0..3 {
                t[4 * a + b] = s * rot[(a, b)]
                    + if kind == Transform::Affine {
                        0.1 * rng.normal()
                    } else {
                        0.0
                    };
            }
            t[4 * a + 3] = rng.normal();
        }
        t
    }

    #[test]
    fn steps_converge_fast_on_a_rig_that_explains_the_frames() {
        // A ground-truth rig (3 handles, 2 influences a vertex) makes the frames; from a
        // perturbed copy of it, undamped steps must take the error to round-off within a few
        // steps, as Gauss-Newton does on a zero-residual problem (linearly at the rate the
        // conjugate gradients' tolerance sets), for every kind of handle.
        for (kind, moves) in [
            (Transform::Rigid, true),
            (Transform::Similarity, true),
            (Transform::Affine, true),
            (Transform::Rigid, false),
        ] {
            let (n, p, h) = (120, 6, 3);
            let mut rng = SplitMix(17);
            let rest: Vec<[f64; 3]> = (0..n)
                .map(|_| [rng.normal(), rng.normal(), rng.normal()])
                .collect();
            let mut sparse: Sparse = (0..n)
                .map(|i| {
                    let w = 0.2 + 0.6 * (rng.normal().abs().min(1.0));
                    vec![(i as u32 % 3, w), ((i as u32 + 1) % 3, 1.0 - w)]
                })
                .collect();
            // A vertex without weights (sits at the origin, takes no part) and one bound to
            // a single handle.
            sparse[5].clear();
            sparse[6] = vec![(2, 1.0)];
            let truth: Vec<[f64; 12]> = (0..p * h).map(|_| random_handle(kind, &mut rng)).collect();
            let frames = DMatrix::<f64>::from_fn(3 * p, n, |row, i| {
                let (f, a) = (row / 3, row % 3);
                sparse[i]
                    .iter()
                    .map(|&(j, w)| w * apply(&truth[f * h + j as usize], &rest[i])[a])
                    .sum()
            });
            // Perturbed: rest positions (unless they stay), weights (on the same supports) and
            // handles.
            let mut r: Vec<[f64; 3]> = rest
                .iter()
                .map(|x| x.map(|v| v + if moves { 0.02 * rng.normal() } else { 0.0 }))
                .collect();
            let mut s: Sparse = sparse
                .iter()
                .map(|row| {
                    let d = 0.03 * rng.normal();
                    match row.len() {
                        2 => vec![(row[0].0, row[0].1 + d), (row[1].0, row[1].1 - d)],
                        _ => row.clone(),
                    }
                })
                .collect();
            let mut t: Vec<[f64; 12]> = truth
                .iter()
                .map(|x| {
                    let axis = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.02;
                    let rot = nalgebra::Rotation3::new(axis).into_inner();
                    let mut out = *x;
                    for a in 0..3 {
                        for c in 0..4 {
                            out[4 * a + c] =
                                (0..3).map(|b| rot[(a, b)] * x[4 * b + c]).sum::<f64>();
                        }
                        out[4 * a + 3] += 0.02 * rng.normal();
                    }
                    out
                })
                .collect();
            let start = energy(&r, &s, &t, &frames, h);
            let mut errors = vec![start];
            for _ in 0..4 {
                let m = pair_moments(&t, h, p);
                let products = trajectory_products(Frames::Held(&frames), &t, h);
                let lin = Linearised::new(
                    kind,
                    Frames::Held(&frames),
                    (&r, &s, &t),
                    (&m, &products),
                    h,
                    moves,
                );
                let (r2, s2, t2) = lin.propose(1e-12, 200);
                if !moves {
                    assert_eq!(r2, r);
                }
                (r, s, t) = (r2, s2, t2);
                errors.push(energy(&r, &s, &t, &frames, h));
            }
            assert!(start > 1e-2, "{kind:?}: {errors:?}");
            assert!(errors[4] < 1e-14 * start, "{kind:?}: {errors:?}");
            // Fast: each step takes off far more than the alternation's few per cent.
            assert!(errors[2] < 1e-3 * errors[1], "{kind:?}: {errors:?}");
        }
    }
}
