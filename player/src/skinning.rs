//! Linear Blend Skinning: the one routine that turns a rig's weights and handle matrices into
//! vertex positions. The decoder, the encoder's error check and the metrics all call it.
//!
//! The arithmetic is the one `format-spec.md` (section 6) fixes, so that the result is the
//! same bits on every CPU, on any thread count and in wasm: for vertex i with influences
//! `(j, w)` in increasing handle order (all h handles for dense weights),
//!
//! ```text
//! B = 0;  for each influence: B[e] = B[e] + w * T_j[e]     (e = 0..12, f32, multiply then add)
//! v[r] = ((B[4r] * x + B[4r+1] * y) + B[4r+2] * z) + B[4r+3]
//! ```
//!
//! every operation rounded to f32, none fused. Terms of weight zero change nothing (an f32
//! sum that starts at +0 never becomes -0), so dense and sparse storage of the same weights
//! skin identically, and the code is free to pick either. The fast paths vectorise across
//! vertices (each lane is one vertex, computing exactly the formula above), so SIMD changes
//! the speed, never the bits.

/// A 3x4 affine matrix `[A | t]`, row-major: `m[4 * row + col]`.
pub type Affine = [f32; 12];

/// The identity transformation.
pub const IDENTITY: Affine = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];

/// Vertices per parallel work item: large enough to amortise scheduling, small enough to
/// balance two cores on small meshes.
const CHUNK: usize = 1024;

/// Applies a 3x4 affine matrix to a point: `T [r; 1]`, each row as
/// `((m0 x + m1 y) + m2 z) + m3`.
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
    /// `handles[i * K + s]` with weight `values[i * K + s]`, in increasing handle order, then
    /// unused slots of weight 0.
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
                        if let Some(x) = w.get_mut(i * handles + idx[s] as usize) {
                            *x += values[s];
                        }
                    }
                }
                w
            }
        }
    }
}

/// Why [`skin`] refused its arguments (lengths that disagree, a handle past the matrices).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("skinning: {0}")]
pub struct SkinError(String);

/// Skins one frame into a caller-owned buffer:
///
/// `v_i = (sum_j w_ij T_j) [r_i; 1]`
///
/// with `rest[i] = r_i`, the weights `w_ij` ([`Weights`]: dense N x h, or K sparse influences
/// per vertex) and `matrices[j] = T_j` for this frame, in the exact arithmetic of the module
/// documentation. Runs on all cores with the `parallel` feature; the result is the same on any
/// thread count.
pub fn skin<'a>(
    rest: &[[f32; 3]],
    weights: impl Into<Weights<'a>>,
    matrices: &[Affine],
    out: &mut [[f32; 3]],
) -> Result<(), SkinError> {
    let n = rest.len();
    if out.len() != n {
        return Err(SkinError(format!(
            "{} output positions for {n} vertices",
            out.len()
        )));
    }
    let h = matrices.len();
    match weights.into() {
        Weights::Dense(w) => {
            if w.len() != n * h {
                return Err(SkinError(format!(
                    "{} dense weights for {n} vertices x {h} handles",
                    w.len()
                )));
            }
            if h == 0 {
                out.fill([0.0; 3]);
                return Ok(());
            }
            for_chunks(rest, out, |first, rest, out| {
                dense_block(rest, &w[first * h..(first + rest.len()) * h], matrices, out)
            });
        }
        Weights::Sparse {
            influences: k,
            handles,
            values,
        } => {
            if handles.len() != n * k || values.len() != n * k {
                return Err(SkinError(format!(
                    "{} handles and {} weights for {n} vertices x {k} influences",
                    handles.len(),
                    values.len()
                )));
            }
            if let Some(&j) = handles.iter().find(|&&j| j as usize >= h) {
                return Err(SkinError(format!("an influence on handle {j} of {h}")));
            }
            if k == 0 {
                out.fill([0.0; 3]);
                return Ok(());
            }
            sparse_frame(rest, k, handles, values, matrices, out);
        }
    }
    Ok(())
}

/// Sparse skinning of a whole frame, over fixed blocks of vertices.
fn sparse_frame(
    rest: &[[f32; 3]],
    k: usize,
    handles: &[u32],
    values: &[f32],
    matrices: &[Affine],
    out: &mut [[f32; 3]],
) {
    for_chunks(rest, out, |first, rest, out| {
        let range = first * k..(first + rest.len()) * k;
        sparse_block(
            rest,
            k,
            &handles[range.clone()],
            &values[range],
            matrices,
            out,
        )
    });
}

/// Runs `f(first vertex, rest, out)` over fixed blocks of [`CHUNK`] vertices, on all cores with
/// the `parallel` feature.
fn for_chunks(
    rest: &[[f32; 3]],
    out: &mut [[f32; 3]],
    f: impl Fn(usize, &[[f32; 3]], &mut [[f32; 3]]) + Sync + Send,
) {
    #[cfg(feature = "parallel")]
    {
        use rayon::prelude::*;
        out.par_chunks_mut(CHUNK)
            .zip(rest.par_chunks(CHUNK))
            .enumerate()
            .for_each(|(c, (out, rest))| f(c * CHUNK, rest, out));
    }
    #[cfg(not(feature = "parallel"))]
    {
        for (c, (out, rest)) in out.chunks_mut(CHUNK).zip(rest.chunks(CHUNK)).enumerate() {
            f(c * CHUNK, rest, out);
        }
    }
}

/// One vertex at a time, sparse: blend its K matrices in slot order, then apply.
#[inline(always)]
fn sparse_block(
    rest: &[[f32; 3]],
    k: usize,
    handles: &[u32],
    values: &[f32],
    matrices: &[Affine],
    out: &mut [[f32; 3]],
) {
    #[cfg(all(target_arch = "wasm32", target_feature = "simd128"))]
    {
        simd128::sparse(rest, k, handles, values, matrices, out);
        return;
    }
    #[allow(unreachable_code)]
    sparse_scalar(rest, k, handles, values, matrices, out);
}

/// [`sparse_block`] in portable code (vectorised by the compiler across the 12 elements).
#[inline(always)]
fn sparse_scalar(
    rest: &[[f32; 3]],
    k: usize,
    handles: &[u32],
    values: &[f32],
    matrices: &[Affine],
    out: &mut [[f32; 3]],
) {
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
}

/// Vertices per lane group of this CPU's dense kernel: 8 with AVX, 4 otherwise.
fn lanes() -> usize {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx") {
            return 8;
        }
    }
    4
}

/// True when the dense kernel skins `k` influences per vertex faster than the sparse one
/// (measured at h = 30: a sparse influence costs about 4.7 dense handles with AVX, 2.7 in wasm
/// with simd128, about 3 elsewhere).
fn dense_is_faster(k: usize, h: usize) -> bool {
    let ratio = if lanes() == 8 { 5 } else { 3 };
    ratio * k > h
}

/// Dense weights (row-major N x h) in panels of `l` vertices: panel g holds, handle after
/// handle, the weights of vertices `g l .. g l + l - 1` (zero past the last vertex).
fn panels(w: &[f32], n: usize, h: usize, l: usize) -> Vec<f32> {
    let groups = n.div_ceil(l);
    let mut out = vec![0f32; groups * h * l];
    for (i, row) in w.chunks_exact(h).enumerate() {
        let (g, lane) = (i / l, i % l);
        for (j, &x) in row.iter().enumerate() {
            out[(g * h + j) * l + lane] = x;
        }
    }
    out
}

/// Sparse weights (`k` slots a vertex) in the panels of [`panels`], without a dense copy
/// between: slots on the same handle add up, in slot order, as in [`Weights::to_dense`].
fn sparse_panels(k: usize, idx: &[u32], values: &[f32], n: usize, h: usize, l: usize) -> Vec<f32> {
    let groups = n.div_ceil(l);
    let mut out = vec![0f32; groups * h * l];
    for (i, (idx, values)) in idx.chunks_exact(k).zip(values.chunks_exact(k)).enumerate() {
        let (g, lane) = (i / l, i % l);
        for (&j, &x) in idx.iter().zip(values) {
            out[(g * h + j as usize) * l + lane] += x;
        }
    }
    out
}

/// Dense weights (row-major) of a block: transposed into panels, then skinned.
fn dense_block(rest: &[[f32; 3]], w: &[f32], matrices: &[Affine], out: &mut [[f32; 3]]) {
    let (h, l) = (matrices.len(), lanes());
    dense_panels(rest, &panels(w, rest.len(), h, l), l, matrices, out);
}

/// Dense skinning of a block whose weights are in panels of `l` lanes (`l` = [`lanes`]).
fn dense_panels(
    rest: &[[f32; 3]],
    panels: &[f32],
    l: usize,
    matrices: &[Affine],
    out: &mut [[f32; 3]],
) {
    #[cfg(target_arch = "x86_64")]
    {
        if l == 8 && std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU has AVX (checked just above); the function needs nothing else.
            unsafe { dense_avx(rest, panels, matrices, out) };
            return;
        }
    }
    debug_assert_eq!(l, 4);
    #[cfg(all(target_arch = "wasm32", target_feature = "simd128"))]
    {
        simd128::dense(rest, panels, matrices, out);
        return;
    }
    #[allow(unreachable_code)]
    dense_lanes::<4>(rest, panels, matrices, out);
}

/// [`dense_lanes`] with 8 lanes, compiled for AVX (8-wide multiplies and adds; AVX has no
/// fused multiply-add, so the arithmetic is the scalar formula's, lane by lane).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
fn dense_avx(rest: &[[f32; 3]], panels: &[f32], matrices: &[Affine], out: &mut [[f32; 3]]) {
    dense_lanes::<8>(rest, panels, matrices, out);
}

/// Dense skinning, `L` vertices at a time from panels: lane l accumulates vertex l's blended
/// matrix over handles 0..h in order (12 accumulators of L lanes), then each lane is applied
/// to its rest position.
#[inline(always)]
fn dense_lanes<const L: usize>(
    rest: &[[f32; 3]],
    panels: &[f32],
    matrices: &[Affine],
    out: &mut [[f32; 3]],
) {
    let h = matrices.len();
    for (group, (rest, out)) in rest.chunks(L).zip(out.chunks_mut(L)).enumerate() {
        let wt = &panels[group * h * L..(group + 1) * h * L];
        let mut acc = [[0f32; L]; 12];
        for (m, wj) in matrices.iter().zip(wt.chunks_exact(L)) {
            for e in 0..12 {
                let t = m[e];
                for l in 0..L {
                    acc[e][l] += wj[l] * t;
                }
            }
        }
        for (l, (o, r)) in out.iter_mut().zip(rest).enumerate() {
            let b: Affine = std::array::from_fn(|e| acc[e][l]);
            *o = transform_point(&b, r);
        }
    }
}

/// Weights laid out once for this CPU's fastest skinning (what a decoder keeps): dense
/// weights in vertex-lane panels, or sparse slots where blending K matrices a vertex is
/// faster. The same bits as [`skin`] on the weights it was made from.
#[derive(Clone, Debug)]
pub struct CpuWeights {
    vertices: usize,
    handles: usize,
    layout: Layout,
}

#[derive(Clone, Debug)]
enum Layout {
    Panels {
        lanes: usize,
        data: Vec<f32>,
    },
    Sparse {
        k: usize,
        handles: Vec<u32>,
        values: Vec<f32>,
    },
}

impl CpuWeights {
    /// Lays out `weights` of `vertices` vertices over `handles` handles.
    pub fn new(
        weights: Weights<'_>,
        vertices: usize,
        handles: usize,
    ) -> Result<CpuWeights, SkinError> {
        let l = lanes();
        let layout = match weights {
            Weights::Dense(w) => {
                if w.len() != vertices * handles {
                    return Err(SkinError(format!(
                        "{} dense weights for {vertices} vertices x {handles} handles",
                        w.len()
                    )));
                }
                Layout::Panels {
                    lanes: l,
                    data: panels(w, vertices, handles, l),
                }
            }
            Weights::Sparse {
                influences: k,
                handles: idx,
                values,
            } => {
                if idx.len() != vertices * k || values.len() != vertices * k {
                    return Err(SkinError(format!(
                        "sparse weights are not {vertices} x {k}"
                    )));
                }
                if let Some(&j) = idx.iter().find(|&&j| j as usize >= handles) {
                    return Err(SkinError(format!(
                        "an influence on handle {j} of {handles}"
                    )));
                }
                if dense_is_faster(k, handles) {
                    Layout::Panels {
                        lanes: l,
                        data: sparse_panels(k, idx, values, vertices, handles, l),
                    }
                } else {
                    Layout::Sparse {
                        k,
                        handles: idx.to_vec(),
                        values: values.to_vec(),
                    }
                }
            }
        };
        Ok(CpuWeights {
            vertices,
            handles,
            layout,
        })
    }

    /// Skins one frame (see [`skin`]): `rest` and `out` hold N positions, `matrices` h.
    pub fn skin(
        &self,
        rest: &[[f32; 3]],
        matrices: &[Affine],
        out: &mut [[f32; 3]],
    ) -> Result<(), SkinError> {
        let (n, h) = (self.vertices, self.handles);
        if rest.len() != n || out.len() != n || matrices.len() != h {
            return Err(SkinError(format!(
                "{} rest positions, {} outputs and {} matrices for weights of {n} vertices x {h} handles",
                rest.len(),
                out.len(),
                matrices.len()
            )));
        }
        match &self.layout {
            Layout::Panels { lanes: l, data } => for_chunks(rest, out, |first, rest, out| {
                let groups = rest.len().div_ceil(*l);
                let start = first / l * h * l;
                dense_panels(
                    rest,
                    &data[start..start + groups * h * l],
                    *l,
                    matrices,
                    out,
                )
            }),
            Layout::Sparse { k, handles, values } => {
                sparse_frame(rest, *k, handles, values, matrices, out)
            }
        }
        Ok(())
    }
}

/// wasm SIMD (simd128) kernels: `f32x4` multiplies and adds are IEEE per lane and simd128 has
/// no fused multiply-add, so each lane computes exactly the scalar formula.
#[cfg(all(target_arch = "wasm32", target_feature = "simd128"))]
mod simd128 {
    use super::{Affine, transform_point};
    use core::arch::wasm32::*;

    /// Dense, from panels of four: four vertices a lane each; the frame's matrix elements
    /// splatted once.
    pub fn dense(rest: &[[f32; 3]], panels: &[f32], matrices: &[Affine], out: &mut [[f32; 3]]) {
        let h = matrices.len();
        let splats: Vec<[v128; 12]> = matrices
            .iter()
            .map(|m| std::array::from_fn(|e| f32x4_splat(m[e])))
            .collect();
        for (group, (rest, out)) in rest.chunks(4).zip(out.chunks_mut(4)).enumerate() {
            let lanes = rest.len();
            let wt = &panels[group * h * 4..(group + 1) * h * 4];
            let mut acc = [f32x4_splat(0.0); 12];
            for (m, wj) in splats.iter().zip(wt.chunks_exact(4)) {
                // SAFETY: `wj` is 4 f32 (16 bytes); v128_load reads unaligned memory.
                let wv = unsafe { v128_load(wj.as_ptr().cast::<v128>()) };
                for e in 0..12 {
                    acc[e] = f32x4_add(acc[e], f32x4_mul(wv, m[e]));
                }
            }
            let lane = |l: usize, a: usize| if l < lanes { rest[l][a] } else { 0.0 };
            let coordinate = |a: usize| f32x4(lane(0, a), lane(1, a), lane(2, a), lane(3, a));
            let (x, y, z) = (coordinate(0), coordinate(1), coordinate(2));
            let mut v = [f32x4_splat(0.0); 3];
            for (r, v) in v.iter_mut().enumerate() {
                let xy = f32x4_add(f32x4_mul(acc[4 * r], x), f32x4_mul(acc[4 * r + 1], y));
                *v = f32x4_add(f32x4_add(xy, f32x4_mul(acc[4 * r + 2], z)), acc[4 * r + 3]);
            }
            let get = |v: v128, l: usize| match l {
                0 => f32x4_extract_lane::<0>(v),
                1 => f32x4_extract_lane::<1>(v),
                2 => f32x4_extract_lane::<2>(v),
                _ => f32x4_extract_lane::<3>(v),
            };
            for (l, o) in out.iter_mut().enumerate() {
                *o = [get(v[0], l), get(v[1], l), get(v[2], l)];
            }
        }
    }

    /// Sparse: one vertex at a time, its blended matrix as three rows of four.
    pub fn sparse(
        rest: &[[f32; 3]],
        k: usize,
        handles: &[u32],
        values: &[f32],
        matrices: &[Affine],
        out: &mut [[f32; 3]],
    ) {
        let rows: Vec<[v128; 3]> = matrices
            .iter()
            .map(|m| {
                std::array::from_fn(|r| f32x4(m[4 * r], m[4 * r + 1], m[4 * r + 2], m[4 * r + 3]))
            })
            .collect();
        for (((o, r), idx), val) in out
            .iter_mut()
            .zip(rest)
            .zip(handles.chunks_exact(k))
            .zip(values.chunks_exact(k))
        {
            let mut b = [f32x4_splat(0.0); 3];
            for (&j, &x) in idx.iter().zip(val) {
                let (wv, m) = (f32x4_splat(x), &rows[j as usize]);
                for q in 0..3 {
                    b[q] = f32x4_add(b[q], f32x4_mul(wv, m[q]));
                }
            }
            let blended: Affine = std::array::from_fn(|e| {
                let row = b[e / 4];
                match e % 4 {
                    0 => f32x4_extract_lane::<0>(row),
                    1 => f32x4_extract_lane::<1>(row),
                    2 => f32x4_extract_lane::<2>(row),
                    _ => f32x4_extract_lane::<3>(row),
                }
            });
            *o = transform_point(&blended, r);
        }
    }
}

/// The formula of the module documentation, one vertex at a time, with no vectorisation to
/// rely on: what the fast paths must reproduce bit for bit.
pub fn skin_reference(
    rest: &[[f32; 3]],
    weights: Weights<'_>,
    matrices: &[Affine],
    out: &mut [[f32; 3]],
) {
    let h = matrices.len();
    for (i, (o, r)) in out.iter_mut().zip(rest).enumerate() {
        let mut b = [0f32; 12];
        let mut add = |j: usize, w: f32| {
            for e in 0..12 {
                b[e] += w * matrices[j][e];
            }
        };
        match weights {
            Weights::Dense(w) => (0..h).for_each(|j| add(j, w[i * h + j])),
            Weights::Sparse {
                influences: k,
                handles,
                values,
            } => (0..k).for_each(|s| add(handles[i * k + s] as usize, values[i * k + s])),
        }
        *o = transform_point(&b, r);
    }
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
        skin(&rest, &weights, &[IDENTITY, shift], &mut out).unwrap();
        assert_eq!(out, [[2.0, 2.0, 3.0], [2.0, 0.0, 0.0]]);
    }

    #[test]
    fn applies_the_linear_part() {
        // Rotation by 90 degrees about z: (x, y, z) -> (-y, x, z), plus translation (0, 0, 1).
        let m = [0.0, -1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0];
        let mut out = [[0.0; 3]];
        skin(&[[1.0, 2.0, 3.0]], &[1.0], &[m], &mut out).unwrap();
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
        skin(&rest, sparse, &[IDENTITY, shift, lift], &mut out).unwrap();
        // Vertex 0: 0.25 r + 0.75 (r + 4 z) = r + 3 z; vertex 1: r + 2 x.
        assert_eq!(out, [[1.0, 2.0, 6.0], [2.0, 1.0, 0.0]]);
        assert_eq!(sparse.to_dense(2, 3), vec![0.25, 0.0, 0.75, 0.0, 1.0, 0.0]);
    }

    #[test]
    fn the_blend_order_is_the_specified_one() {
        // With u = 2^-23 (one ulp of 1): in handle order 1 + 0.6u rounds to 1 + u, and
        // (1 + u) + 0.6u to 1 + 2u; summed the other way round, 0.6u + 0.6u = 1.2u and
        // 1 + 1.2u rounds to 1 + u. Rest at the origin, so v = B[3], the blended translation.
        let u = 2f32.powi(-23);
        let t = |x: f32| {
            let mut m = [0f32; 12];
            m[3] = x;
            m
        };
        let mut out = [[0f32; 3]];
        skin(
            &[[0.0; 3]],
            &[1.0, 1.0, 1.0],
            &[t(1.0), t(0.6 * u), t(0.6 * u)],
            &mut out,
        )
        .unwrap();
        assert_eq!(out[0][0], 1.0 + 2.0 * u);
        skin(
            &[[0.0; 3]],
            &[1.0, 1.0, 1.0],
            &[t(0.6 * u), t(0.6 * u), t(1.0)],
            &mut out,
        )
        .unwrap();
        assert_eq!(out[0][0], 1.0 + u);
    }

    #[test]
    fn fast_paths_reproduce_the_reference_bit_for_bit() {
        // Awkward sizes (partial lane groups and chunks) and values with real rounding.
        let mut state = 1u32;
        let mut next = || {
            state = state.wrapping_mul(1664525).wrapping_add(1013904223);
            (state >> 8) as f32 / (1u32 << 24) as f32 - 0.5
        };
        for (n, h) in [(1, 1), (7, 3), (1031, 30), (2050, 5)] {
            let rest: Vec<[f32; 3]> = (0..n)
                .map(|_| [next() * 9.0, next(), next() * 3.0])
                .collect();
            let weights: Vec<f32> = (0..n * h).map(|_| next() + 0.5).collect();
            let matrices: Vec<Affine> = (0..h)
                .map(|_| std::array::from_fn(|_| next() * 2.0))
                .collect();
            let mut fast = vec![[0f32; 3]; n];
            let mut slow = vec![[0f32; 3]; n];
            skin(&rest, &weights, &matrices, &mut fast).unwrap();
            skin_reference(&rest, Weights::Dense(&weights), &matrices, &mut slow);
            assert_eq!(fast, slow, "dense n {n} h {h}");
            let k = h.min(4);
            let handles: Vec<u32> = (0..n * k).map(|s| ((s % k) * h / k) as u32).collect();
            let values: Vec<f32> = (0..n * k).map(|_| next() + 0.5).collect();
            let sparse = Weights::Sparse {
                influences: k,
                handles: &handles,
                values: &values,
            };
            skin(&rest, sparse, &matrices, &mut fast).unwrap();
            skin_reference(&rest, sparse, &matrices, &mut slow);
            assert_eq!(fast, slow, "sparse n {n} h {h}");
            // The same weights stored densely skin to the same bits.
            let dense = sparse.to_dense(n, h);
            skin(&rest, &dense, &matrices, &mut slow).unwrap();
            assert_eq!(fast, slow, "sparse against dense n {n} h {h}");
            // And through the decoder's prepared layouts, whichever each chooses.
            for w in [sparse, Weights::Dense(&dense)] {
                CpuWeights::new(w, n, h)
                    .unwrap()
                    .skin(&rest, &matrices, &mut slow)
                    .unwrap();
                assert_eq!(fast, slow, "prepared n {n} h {h}");
            }
        }
    }

    #[test]
    fn wrong_lengths_are_errors() {
        let mut out = [[0f32; 3]; 1];
        assert!(skin(&[[0.0; 3]; 2], &[1.0, 1.0], &[IDENTITY], &mut out).is_err());
        let mut out = [[0f32; 3]; 2];
        assert!(skin(&[[0.0; 3]; 2], &[1.0], &[IDENTITY], &mut out).is_err());
        let sparse = Weights::Sparse {
            influences: 1,
            handles: &[0, 1],
            values: &[1.0, 1.0],
        };
        assert!(skin(&[[0.0; 3]; 2], sparse, &[IDENTITY], &mut out).is_err());
    }
}
