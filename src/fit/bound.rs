//! The least error any rig of h handles can reach, from the frames alone: a rank bound, which
//! rate control uses to skip fits that cannot win.
//!
//! Linear blend skinning puts vertex i at `v_i(p) = sum_j w_ij T_j(p) [r_i; 1]`: stacked over
//! the P frames, every vertex's 3P-vector lies in the span of the 4h columns of the handles'
//! stacked 3P x 4 matrices, so the frames any h-handle rig decodes (quantised or not) form a
//! matrix of rank at most 4h. Let A be the frames' matrix (3P x N, a column per vertex) less
//! its row means (a rank-one term, so a rig's frames less the same means have rank at most
//! 4h + 1). By Eckart-Young the rig's squared error is at least the energy of A past its
//! first 4h + 1 singular values, `SSE >= sum_{k > 4h+1} s_k^2`, and so is that of any subset
//! of the frames and vertices: large clips are bounded from an even subset of each, which
//! keeps the bound a second's work and still a bound.

use nalgebra::DMatrix;

use crate::animation::Animation;

/// Rows or columns of the Gram matrix at most (its eigenvalues cost its cube).
const GRAM: usize = 600;

/// Vertices of the subset at most (the Gram matrix costs their count times its size).
const VERTICES: usize = 12_000;

/// Vertices a block of the Gram matrix's sum.
const BLOCK: usize = 2048;

/// The rank bound of an animation: the least E_RMS of any rig with h handles.
#[derive(Clone, Debug)]
pub struct RankBound {
    /// `tails[r]`: the least squared error of a rank-r approximation, less round-off.
    tails: Vec<f64>,
    /// E_RMS per root squared error: `1000 / (sqrt(3 N P) d / 2)`.
    scale: f64,
}

impl RankBound {
    /// The bound of `animation`'s frames (an even subset of at most 200 frames and 12,000
    /// vertices); `None` for a clip with no extent.
    pub fn of(animation: &Animation) -> Option<RankBound> {
        let (n, p) = (animation.vertices(), animation.frames());
        let d = animation.rest_bounds().diagonal();
        if n == 0 || p == 0 || d <= 0.0 || !d.is_finite() {
            return None;
        }
        let frames: Vec<usize> = subset(p, GRAM / 3);
        let vertices: Vec<usize> = subset(n, VERTICES);
        let rows = 3 * frames.len();
        // Row means over the vertex subset.
        let mut means = vec![0f64; rows];
        for (f, &q) in frames.iter().enumerate() {
            let frame = animation.frame(q);
            for &i in &vertices {
                for k in 0..3 {
                    means[3 * f + k] += frame[i][k] as f64;
                }
            }
        }
        for m in &mut means {
            *m /= vertices.len() as f64;
        }
        let gram = if rows <= vertices.len() {
            rows_gram(animation, &frames, &vertices, &means)
        } else {
            columns_gram(animation, &frames, &vertices, &means)
        };
        let size = gram.nrows();
        let trace: f64 = gram.diagonal().iter().sum();
        let mut eigenvalues: Vec<f64> = gram
            .symmetric_eigenvalues()
            .iter()
            .map(|&l| l.max(0.0))
            .collect();
        eigenvalues.sort_by(|a, b| b.total_cmp(a));
        // Round-off: each eigenvalue within about n eps |G|, the Gram sums within their
        // blocks' length eps |G|; four times the sum of both over every eigenvalue.
        let eps = f64::EPSILON;
        let slack =
            4.0 * eps * trace * (size * size + size * (BLOCK + vertices.len() / BLOCK + 1)) as f64;
        let mut tails = vec![0f64; size + 1];
        for r in (0..size).rev() {
            tails[r] = tails[r + 1] + eigenvalues[r];
        }
        for t in &mut tails {
            *t = (*t - slack).max(0.0);
        }
        Some(RankBound {
            tails,
            scale: 1000.0 / ((3.0 * n as f64 * p as f64).sqrt() * d / 2.0),
        })
    }

    /// The least E_RMS of any rig with `handles` handles (0 when the subset cannot tell).
    pub fn erms(&self, handles: usize) -> f64 {
        let rank = 4 * handles + 1;
        self.tails.get(rank).map_or(0.0, |t| self.scale * t.sqrt())
    }
}

/// At most `most` of `0..len`, evenly spread.
fn subset(len: usize, most: usize) -> Vec<usize> {
    if len <= most {
        return (0..len).collect();
    }
    (0..most).map(|k| k * len / most).collect()
}

/// `A A^T` (rows x rows), summed over blocks of vertices.
fn rows_gram(a: &Animation, frames: &[usize], vertices: &[usize], means: &[f64]) -> DMatrix<f64> {
    let rows = means.len();
    let mut gram = DMatrix::<f64>::zeros(rows, rows);
    for block in vertices.chunks(BLOCK) {
        let mut b = DMatrix::<f64>::zeros(rows, block.len());
        for (f, &q) in frames.iter().enumerate() {
            let frame = a.frame(q);
            for (c, &i) in block.iter().enumerate() {
                for k in 0..3 {
                    b[(3 * f + k, c)] = frame[i][k] as f64 - means[3 * f + k];
                }
            }
        }
        gram += &b * b.transpose();
    }
    gram
}

/// `A^T A` (vertices x vertices), summed over the frames.
fn columns_gram(
    a: &Animation,
    frames: &[usize],
    vertices: &[usize],
    means: &[f64],
) -> DMatrix<f64> {
    let mut c = DMatrix::<f64>::zeros(means.len(), vertices.len());
    for (f, &q) in frames.iter().enumerate() {
        let frame = a.frame(q);
        for (col, &i) in vertices.iter().enumerate() {
            for k in 0..3 {
                c[(3 * f + k, col)] = frame[i][k] as f64 - means[3 * f + k];
            }
        }
    }
    c.transpose() * &c
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::{clip_of, random_clip};
    use nalgebra::{Matrix4, Matrix4x3};

    /// Each frame's least-squares affine map of the rest pose (one handle, a closed form):
    /// a rig of one handle no bound may exceed.
    fn one_affine_handle(a: &Animation) -> f64 {
        let rest = a.rest();
        let mut m = Matrix4::<f64>::zeros();
        for r in rest {
            let x = nalgebra::Vector4::new(r[0] as f64, r[1] as f64, r[2] as f64, 1.0);
            m += x * x.transpose();
        }
        let inverse = m.try_inverse().unwrap();
        let mut frames = Vec::new();
        for p in 0..a.frames() {
            let mut xy = Matrix4x3::<f64>::zeros();
            for (r, v) in rest.iter().zip(a.frame(p)) {
                let x = nalgebra::Vector4::new(r[0] as f64, r[1] as f64, r[2] as f64, 1.0);
                let y = nalgebra::RowVector3::new(v[0] as f64, v[1] as f64, v[2] as f64);
                xy += x * y;
            }
            let t = inverse * xy;
            for r in rest {
                let x = nalgebra::RowVector4::new(r[0] as f64, r[1] as f64, r[2] as f64, 1.0);
                let y = x * t;
                frames.push([y[0] as f32, y[1] as f32, y[2] as f32]);
            }
        }
        crate::metrics::compare(a, &frames).unwrap().erms
    }

    #[test]
    fn two_rigid_handles_meet_the_bound_and_one_affine_handle_stays_above_it() {
        // Half the vertices still, half turning and rising: two handles reproduce it, so the
        // bound at 2 is 0; one cannot, and one affine handle a frame is no better than it.
        let n = 60;
        let rest: Vec<[f32; 3]> = (0..n)
            .map(|i| {
                let t = i as f32 / n as f32;
                [t, (7.0 * t).sin() * 0.3, (3.0 * t).cos() * 0.2]
            })
            .collect();
        let mut positions = Vec::new();
        for p in 0..12 {
            let (s, c) = (p as f32 * 0.15).sin_cos();
            for (i, r) in rest.iter().enumerate() {
                positions.push(if i < n / 2 {
                    *r
                } else {
                    [
                        c * r[0] - s * r[1],
                        s * r[0] + c * r[1],
                        r[2] + 0.1 * p as f32,
                    ]
                });
            }
        }
        let a = clip_of(rest, positions);
        let bound = RankBound::of(&a).unwrap();
        assert!(bound.erms(2) < 1e-3, "{}", bound.erms(2));
        let one = bound.erms(1);
        let affine = one_affine_handle(&a);
        assert!(
            one > 0.1 && one <= affine,
            "bound {one}, one affine handle {affine}"
        );
    }

    #[test]
    fn the_bound_falls_with_handles_and_stays_under_one_affine_handle() {
        let a = random_clip(300, 20, 7);
        let bound = RankBound::of(&a).unwrap();
        let affine = one_affine_handle(&a);
        let mut last = affine;
        for h in [1, 2, 4, 8, 14] {
            let b = bound.erms(h);
            assert!(b > 0.0 && b <= last, "h {h}: {b} after {last}");
            last = b;
        }
        // 4h + 1 past the 60 rows: nothing left to bound.
        assert_eq!(bound.erms(15), 0.0);
    }
}
