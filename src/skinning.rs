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

/// Skins one frame into a caller-owned buffer:
///
/// `v_i = (sum_j w_ij T_j) [r_i; 1]`
///
/// with `rest[i] = r_i`, `weights[i * h + j] = w_ij` (dense, row-major N x h) and
/// `matrices[j] = T_j` for this frame. The blended matrices of a block of vertices are one
/// matrix product, `B = W_block T` (block x h times h x 12, a blocked SIMD gemm); the blocks
/// are fixed, so the result is the same on any thread count.
///
/// # Panics
/// When the slice lengths disagree (`weights.len() != rest.len() * h`,
/// `matrices.len() != h`, `out.len() != rest.len()`): a programming error, not bad input.
pub fn skin(rest: &[[f32; 3]], weights: &[f32], matrices: &[Affine], out: &mut [[f32; 3]]) {
    let h = matrices.len();
    assert_eq!(weights.len(), rest.len() * h, "weights must be N x h");
    assert_eq!(out.len(), rest.len(), "output must hold N positions");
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
}
