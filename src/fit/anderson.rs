//! Anderson acceleration of the local/global fixed-point map `x -> G(x)` (x: the flat).
//!
//! With residuals `f_k = G(x_k) - x_k` over the last m iterations, the mixing
//! `gamma = argmin |f_k - dF gamma|` (dF, dG: differences of consecutive residuals and maps)
//! proposes `x = G(x_k) - dG gamma`. The caller keeps a proposal only if the energy drops.

use std::collections::VecDeque;

use nalgebra::{DMatrix, DVector};

/// History of iterates and their images.
pub(crate) struct Anderson {
    depth: usize,
    residuals: VecDeque<Vec<f64>>,
    images: VecDeque<Vec<f64>>,
}

impl Anderson {
    /// Mixing over at most `depth` past steps.
    pub fn new(depth: usize) -> Anderson {
        Anderson {
            depth,
            residuals: VecDeque::new(),
            images: VecDeque::new(),
        }
    }

    /// Forgets the history (after a rejected proposal).
    pub fn reset(&mut self) {
        self.residuals.clear();
        self.images.clear();
    }

    /// Records `x_k` and `g_k = G(x_k)`, and proposes the next iterate when there is history.
    pub fn propose(&mut self, x: &DMatrix<f64>, g: &DMatrix<f64>) -> Option<DMatrix<f64>> {
        let f: Vec<f64> = g.iter().zip(x.iter()).map(|(a, b)| a - b).collect();
        self.residuals.push_back(f);
        self.images.push_back(g.as_slice().to_vec());
        if self.residuals.len() > self.depth + 1 {
            self.residuals.pop_front();
            self.images.pop_front();
        }
        let m = self.residuals.len() - 1;
        if m == 0 {
            return None;
        }
        let len = x.len();
        let last = &self.residuals[m];
        let df = DMatrix::from_fn(len, m, |r, c| {
            self.residuals[c + 1][r] - self.residuals[c][r]
        });
        let mut normal = df.tr_mul(&df);
        let scale = normal.trace().abs() / m as f64;
        for k in 0..m {
            normal[(k, k)] += 1e-10 * scale.max(1e-300);
        }
        let rhs = df.tr_mul(&DVector::from_column_slice(last));
        let gamma = normal.cholesky()?.solve(&rhs);
        let mut out = g.clone();
        for c in 0..m {
            let (a, b) = (&self.images[c + 1], &self.images[c]);
            for (o, (ga, gb)) in out.iter_mut().zip(a.iter().zip(b)) {
                *o -= gamma[c] * (ga - gb);
            }
        }
        out.iter().all(|v| v.is_finite()).then_some(out)
    }
}
