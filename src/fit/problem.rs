//! The fit's view of an animation: normalised coordinates in f64 and the data matrix.

use nalgebra::DMatrix;

use crate::animation::Animation;

/// The data of one fit, in normalised coordinates `x' = (x - c) / s` with `c` the centroid of
/// the fit's rest pose and `s` half the diagonal of the input's rest bounding box, so that
/// `E_RMS = 1000 * sqrt(E / (3 N P))` for the squared error `E` in these units.
pub(crate) struct Problem {
    /// N.
    pub vertices: usize,
    /// P.
    pub frames: usize,
    /// Homogeneous rest positions `[x y z 1]`, normalised.
    pub rest: Vec<[f64; 4]>,
    /// N x 3P: `data[(i, 3p + a)]` is coordinate `a` of vertex `i` in frame `p`, normalised.
    pub data: DMatrix<f64>,
    /// `||v_i||^2` over all frames, per vertex.
    pub norms: Vec<f64>,
    /// Centroid `c` used for normalisation.
    pub center: [f64; 3],
    /// Scale `s` used for normalisation.
    pub scale: f64,
}

impl Problem {
    /// Builds the problem for `animation` with `rest` (N positions) as the rig's rest pose.
    pub fn new(animation: &Animation, rest: &[[f32; 3]]) -> Problem {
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
        let norm = |x: f32, a: usize| (x as f64 - center[a]) / scale;
        let rest_h = rest.iter().map(|r| [norm(r[0], 0), norm(r[1], 1), norm(r[2], 2), 1.0]).collect();
        let mut data = DMatrix::zeros(n, 3 * p);
        for q in 0..p {
            let frame = animation.frame(q);
            for a in 0..3 {
                let col = data.column_mut(3 * q + a);
                for (x, v) in col.into_iter().zip(frame) {
                    *x = norm(v[a], a);
                }
            }
        }
        let mut norms = vec![0f64; n];
        for col in data.column_iter() {
            for (s, x) in norms.iter_mut().zip(col.iter()) {
                *s += x * x;
            }
        }
        Problem {
            vertices: n,
            frames: p,
            rest: rest_h,
            data,
            norms,
            center,
            scale,
        }
    }

    /// E_RMS of a total squared error in normalised units.
    pub fn erms(&self, energy: f64) -> f64 {
        1000.0 * (energy.max(0.0) / (3.0 * self.vertices as f64 * self.frames as f64)).sqrt()
    }
}
