//! Linear Blend Skinning: the one routine that turns a rig's weights and handle matrices into
//! vertex positions. The decoder, the encoder's error check and the metrics all call it.

use rayon::prelude::*;

/// Vertices per parallel work item: large enough to amortise scheduling, small enough to
/// balance two cores on small meshes.
const CHUNK: usize = 1024;

/// A 3x4 affine matrix `[A | t]`, row-major: `m[4 * row + col]`.
pub type Affine = [f32; 12];

/// The identity transformation.
pub const IDENTITY: Affine = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];

/// Applies a 3x4 affine matrix to a point: `T [r; 1]`.
#[inline]
pub fn transform_point(m: &Affine, r: &[f32; 3]) -> [f32; 3] {
    [
        m[0] * r[0] + m[1] * r[1] + m[2] * r[2] + m[3],
        m[4] * r[0] + m[5] * r[1] + m[6] * r[2] + m[7],
        m[8] * r[0] + m[9] * r[1] + m[10] * r[2] + m[11],
    ]
}

/// Per-vertex weights as the skinning routine takes them.
#[derive(Clone, Copy, Debug)]
pub enum Weights<'a> {
    /// Dense, row-major N x h: `w[i * h + j] = w_ij`.
    Dense(&'a [f32]),
    /// At most `influences` (K) weights per vertex: vertex i's s-th influence is handle
    /// `handles[i * K + s]` with weight `values[i * K + s]` (unused slots hold weight 0).
    Sparse {
        /// K, slots per vertex.
        influences: usize,
        /// Handle of each slot, N x K.
        handles: &'a [u32],
        /// Weight of each slot, N x K.
        values: &'a [f32],
    },
}

impl<'a> From<&'a [f32]> for Weights<'a> {
    fn from(w: &'a [f32]) -> Self {
        Weights::Dense(w)
    }
}

impl<'a> From<&'a Vec<f32>> for Weights<'a> {
    fn from(w: &'a Vec<f32>) -> Self {
        Weights::Dense(w)
    }
}

impl<'a, const K: usize> From<&'a [f32; K]> for Weights<'a> {
    fn from(w: &'a [f32; K]) -> Self {
        Weights::Dense(w)
    }
}

impl Weights<'_> {
    /// The dense N x h matrix (for a GPU path that wants one layout).
    pub fn to_dense(&self, vertices: usize, handles: usize) -> Vec<f32> {
        match *self {
            Weights::Dense(w) => w.to_vec(),
            Weights::Sparse {
                influences,
                handles: idx,
                values,
            } => {
                let mut w = vec![0f32; vertices * handles];
                for i in 0..vertices {
                    for s in i * influences..(i + 1) * influences {
                        w[i * handles + idx[s] as usize] += values[s];
                    }
                }
                w
            }
        }
    }
}

/// Skins one frame into a caller-owned buffer:
///
/// `v_i = (sum_j w_ij T_j) [r_i; 1]`
///
/// with `rest[i] = r_i`, the weights `w_ij` ([`Weights`]: dense N x h, or K sparse
/// influences per vertex) and `matrices[j] = T_j` for this frame. Dense: the blended matrices
/// of a block of vertices are one matrix product, `B = W_block T` (block x h times h x 12, a
/// blocked SIMD gemm). Sparse: each vertex blends its K matrices (12 K multiply-adds). The
/// blocks are fixed, so the result is the same on any thread count.
///
/// # Panics
/// When the slice lengths disagree (`weights` not N x h or N x K, `out.len() != rest.len()`)
/// or a sparse handle index is `>= matrices.len()`: a programming error, not bad input (the
/// decoder checks indices when it reads them).
pub fn skin<'a>(
    rest: &[[f32; 3]],
    weights: impl Into<Weights<'a>>,
    matrices: &[Affine],
    out: &mut [[f32; 3]],
) {
    assert_eq!(out.len(), rest.len(), "output must hold N positions");
    match weights.into() {
        Weights::Dense(w) => skin_dense(rest, w, matrices, out),
        Weights::Sparse {
            influences,
            handles,
            values,
        } => skin_sparse(rest, influences, handles, values, matrices, out),
    }
}

fn skin_sparse(
    rest: &[[f32; 3]],
    k: usize,
    handles: &[u32],
    values: &[f32],
    matrices: &[Affine],
    out: &mut [[f32; 3]],
) {
    assert!(
        handles.len() == rest.len() * k && values.len() == rest.len() * k,
        "sparse weights must be N x K"
    );
    if k == 0 {
        out.fill([0.0; 3]);
        return;
    }
    out.par_chunks_mut(CHUNK)
        .zip(rest.par_chunks(CHUNK))
        .zip(
            handles
                .par_chunks(CHUNK * k)
                .zip(values.par_chunks(CHUNK * k)),
        )
        .for_each(|((out, rest), (handles, values))| {
            for (((o, r), idx), val) in out
                .iter_mut()
                .zip(rest)
                .zip(handles.chunks_exact(k))
                .zip(values.chunks_exact(k))
            {
                let mut b = [0f32; 12];
                for (&j, &w) in idx.iter().zip(val) {
                    let m = &matrices[j as usize];
                    for e in 0..12 {
                        b[e] += w * m[e];
                    }
                }
                *o = transform_point(&b, r);
            }
        });
}

fn skin_dense(rest: &[[f32; 3]], weights: &[f32], matrices: &[Affine], out: &mut [[f32; 3]]) {
    let h = matrices.len();
    assert_eq!(weights.len(), rest.len() * h, "weights must be N x h");
    if h == 0 {
        out.fill([0.0; 3]);
        return;
    }
    let t: &[f32] = matrices.as_flattened(); // h x 12, row-major
    out.par_chunks_mut(CHUNK)
        .zip(rest.par_chunks(CHUNK))
        .zip(weights.par_chunks(CHUNK * h))
        .for_each(|((out, rest), weights)| {
            let m = out.len();
            let mut blended = vec![0f32; m * 12];
            debug_assert!(weights.len() == m * h && t.len() == h * 12);
            // SAFETY: `weights` is m x h (row stride h), `t` is h x 12 (row stride 12) and
            // `blended` is m x 12 (row stride 12), as asserted above and by construction; the
            // output does not alias the inputs.
            unsafe {
                matrixmultiply::sgemm(
                    m,
                    h,
                    12,
                    1.0,
                    weights.as_ptr(),
                    h as isize,
                    1,
                    t.as_ptr(),
                    12,
                    1,
                    0.0,
                    blended.as_mut_ptr(),
                    12,
                    1,
                );
            }
            for ((o, r), b) in out.iter_mut().zip(rest).zip(blended.chunks_exact(12)) {
                *o = transform_point(b.try_into().expect("12 values"), r);
            }
        });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blends_matrices_by_weight() {
        // Two handles: identity and a translation by (2, 0, 0); half-half moves by (1, 0, 0).
        let mut shift = IDENTITY;
        shift[3] = 2.0;
        let rest = [[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]];
        let weights = [0.5, 0.5, 0.0, 1.0];
        let mut out = [[0.0; 3]; 2];
        skin(&rest, &weights, &[IDENTITY, shift], &mut out);
        assert_eq!(out, [[2.0, 2.0, 3.0], [2.0, 0.0, 0.0]]);
    }

    #[test]
    fn applies_the_linear_part() {
        // Rotation by 90 degrees about z: (x, y, z) -> (-y, x, z), plus translation (0, 0, 1).
        let m = [0.0, -1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0];
        let mut out = [[0.0; 3]];
        skin(&[[1.0, 2.0, 3.0]], &[1.0], &[m], &mut out);
        assert_eq!(out, [[-2.0, 1.0, 4.0]]);
    }

    #[test]
    fn sparse_matches_dense() {
        // Three handles, two vertices with two influences each (one padding slot of weight 0).
        let mut shift = IDENTITY;
        shift[3] = 2.0;
        let mut lift = IDENTITY;
        lift[11] = 4.0;
        let rest = [[1.0, 2.0, 3.0], [0.0, 1.0, 0.0]];
        let sparse = Weights::Sparse {
            influences: 2,
            handles: &[0, 2, 1, 0],
            values: &[0.25, 0.75, 1.0, 0.0],
        };
        let mut out = [[0.0; 3]; 2];
        skin(&rest, sparse, &[IDENTITY, shift, lift], &mut out);
        // Vertex 0: 0.25 r + 0.75 (r + 4 z) = r + 3 z; vertex 1: r + 2 x.
        assert_eq!(out, [[1.0, 2.0, 6.0], [2.0, 1.0, 0.0]]);
        assert_eq!(sparse.to_dense(2, 3), vec![0.25, 0.0, 0.75, 0.0, 1.0, 0.0]);
    }
}
