//! Error and rate measures as the skinning-decomposition literature reports them.
//!
//! With `A` the reference and `A'` the decoded coordinates (N vertices, P frames) and `d` the
//! diagonal of the reference's rest-pose bounding box:
//!
//! - `E_RMS = 1000 * ||A - A'||_F / (sqrt(3 N P) * d / 2)` (Kavan et al. 2010; HIS 2020);
//! - the same with each frame's centroid removed from both sequences (HIS's comparison script);
//! - `KG = 100 * ||A - A'||_F / ||A - mean_frame(A)||_F` (Karni and Gotsman 2004), where
//!   `mean_frame` replaces every coordinate with its frame's per-axis centroid;
//! - the largest vertex error `max |a_ip - a'_ip|` as a percentage of `d`;
//! - bits per vertex per frame, `bpfv = 8 * bytes / (N P)`.

use crate::animation::Animation;

/// Why two animations cannot be compared.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricsError {
    /// Different vertex counts.
    #[error("the reference has {reference} vertices, the decoded animation {decoded}")]
    Vertices {
        /// Reference N.
        reference: usize,
        /// Decoded N.
        decoded: usize,
    },
    /// Different frame counts.
    #[error("the reference has {reference} frames, the decoded animation {decoded}")]
    Frames {
        /// Reference P.
        reference: usize,
        /// Decoded P.
        decoded: usize,
    },
}

/// The error measures of one comparison (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ErrorReport {
    /// `1000 * RMS / (d / 2)`.
    pub erms: f64,
    /// `E_RMS` after removing each frame's centroid from both sequences.
    pub erms_centered: f64,
    /// Karni-Gotsman error in percent.
    pub kg: f64,
    /// Largest vertex distance as a percentage of `d`.
    pub max_err_pct_diag: f64,
}

/// Accumulates the error measures frame by frame, so a decoder can be measured while it
/// streams, without holding all decoded frames.
#[derive(Clone, Debug)]
pub struct ErrorAccumulator {
    vertices: usize,
    diagonal: f64,
    frames: usize,
    sse: f64,
    sse_centered: f64,
    spread: f64,
    max_dist2: f64,
}

fn centroid(frame: &[[f32; 3]]) -> [f64; 3] {
    let mut c = [0f64; 3];
    for v in frame {
        for a in 0..3 {
            c[a] += v[a] as f64;
        }
    }
    let n = frame.len().max(1) as f64;
    c.map(|x| x / n)
}

impl ErrorAccumulator {
    /// Starts a comparison for N vertices normalised by the rest-pose diagonal `d`.
    pub fn new(vertices: usize, diagonal: f64) -> ErrorAccumulator {
        ErrorAccumulator {
            vertices,
            diagonal,
            frames: 0,
            sse: 0.0,
            sse_centered: 0.0,
            spread: 0.0,
            max_dist2: 0.0,
        }
    }

    /// Starts a comparison against `reference` (N and its rest-pose diagonal).
    pub fn for_animation(reference: &Animation) -> ErrorAccumulator {
        ErrorAccumulator::new(reference.vertices(), reference.rest_bounds().diagonal())
    }

    /// Adds one frame: the reference positions and the decoded ones (N each).
    pub fn add_frame(
        &mut self,
        reference: &[[f32; 3]],
        decoded: &[[f32; 3]],
    ) -> Result<(), MetricsError> {
        if reference.len() != self.vertices || decoded.len() != self.vertices {
            return Err(MetricsError::Vertices {
                reference: reference.len(),
                decoded: decoded.len(),
            });
        }
        let cr = centroid(reference);
        let cd = centroid(decoded);
        for (a, b) in reference.iter().zip(decoded) {
            let mut d2 = 0.0;
            for k in 0..3 {
                let (x, y) = (a[k] as f64, b[k] as f64);
                let e = x - y;
                d2 += e * e;
                let ec = (x - cr[k]) - (y - cd[k]);
                self.sse_centered += ec * ec;
                let s = x - cr[k];
                self.spread += s * s;
            }
            self.sse += d2;
            self.max_dist2 = self.max_dist2.max(d2);
        }
        self.frames += 1;
        Ok(())
    }

    /// The measures over the frames added so far.
    pub fn report(&self) -> ErrorReport {
        let count = 3.0 * self.vertices as f64 * self.frames as f64;
        let scale = count.sqrt() * self.diagonal / 2.0;
        let ratio = |num: f64, den: f64| {
            if den > 0.0 {
                num / den
            } else if num > 0.0 {
                f64::INFINITY
            } else {
                0.0
            }
        };
        ErrorReport {
            erms: 1000.0 * ratio(self.sse.sqrt(), scale),
            erms_centered: 1000.0 * ratio(self.sse_centered.sqrt(), scale),
            kg: 100.0 * ratio(self.sse.sqrt(), self.spread.sqrt()),
            max_err_pct_diag: 100.0 * ratio(self.max_dist2.sqrt(), self.diagonal),
        }
    }
}

/// Compares a decoded sequence (P * N positions, frame-major) with the reference animation.
pub fn compare(reference: &Animation, decoded: &[[f32; 3]]) -> Result<ErrorReport, MetricsError> {
    let n = reference.vertices();
    if decoded.len() != reference.positions().len() {
        return Err(MetricsError::Frames {
            reference: reference.frames(),
            decoded: decoded.len() / n.max(1),
        });
    }
    let mut acc = ErrorAccumulator::for_animation(reference);
    for (p, frame) in decoded.chunks_exact(n).enumerate() {
        acc.add_frame(reference.frame(p), frame)?;
    }
    Ok(acc.report())
}

/// Bits per vertex per frame of a whole file: `8 * bytes / (N P)`.
pub fn bpfv(bytes: u64, vertices: usize, frames: usize) -> f64 {
    8.0 * bytes as f64 / (vertices as f64 * frames as f64)
}

/// HIS's rate convention for a rig with h handles (dense float32 weights once, 12 float32 per
/// handle per frame; rest pose and connectivity not counted): `32 h / P + 384 h / N`.
pub fn bpfv_his(handles: usize, vertices: usize, frames: usize) -> f64 {
    32.0 * handles as f64 / frames as f64 + 384.0 * handles as f64 / vertices as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::animation::{Cache, Mesh, Timing};

    /// The unit cube's 8 corners, 2 frames; d = sqrt(3).
    fn cube_animation() -> Animation {
        let mut rest = Vec::new();
        for x in 0..2 {
            for y in 0..2 {
                for z in 0..2 {
                    rest.push([x as f32, y as f32, z as f32]);
                }
            }
        }
        let mut positions = rest.clone();
        positions.extend(rest.iter().map(|v| [v[0] + 1.0, v[1], v[2]]));
        let mesh = Mesh {
            positions: rest,
            triangles: vec![],
        };
        Animation::new(
            mesh,
            Cache {
                vertices: 8,
                positions,
                timing: Timing::default(),
            },
        )
        .unwrap()
    }

    #[test]
    fn constant_offset_gives_known_values() {
        let a = cube_animation();
        let offset = [0.25f32, 0.0, 0.0];
        let decoded: Vec<[f32; 3]> = a
            .positions()
            .iter()
            .map(|v| [v[0] + offset[0], v[1], v[2]])
            .collect();
        let r = compare(&a, &decoded).unwrap();
        // ||A - A'|| = sqrt(16) * 0.25 = 1; sqrt(3NP) = sqrt(48); d/2 = sqrt(3)/2.
        let erms = 1000.0 * 1.0 / (48f64.sqrt() * 3f64.sqrt() / 2.0);
        assert!((r.erms - erms).abs() < 1e-9, "{} vs {}", r.erms, erms);
        assert!((r.erms - 1000.0 / 6.0).abs() < 1e-9);
        assert!(r.erms_centered.abs() < 1e-9);
        // Every corner is sqrt(3)/2 from its frame's centroid: ||A - mean|| = sqrt(16 * 3/4).
        let kg = 100.0 * 1.0 / 12f64.sqrt();
        assert!((r.kg - kg).abs() < 1e-9, "{} vs {}", r.kg, kg);
        assert!((r.max_err_pct_diag - 100.0 * 0.25 / 3f64.sqrt()).abs() < 1e-9);
    }

    #[test]
    fn identical_is_zero_and_shapes_are_checked() {
        let a = cube_animation();
        let r = compare(&a, a.positions()).unwrap();
        assert_eq!(r.erms, 0.0);
        assert_eq!(r.kg, 0.0);
        assert!(matches!(
            compare(&a, &a.positions()[..8]),
            Err(MetricsError::Frames { .. })
        ));
    }

    #[test]
    fn rates() {
        assert_eq!(bpfv(1000, 100, 10), 8.0);
        // HIS's horse-gallop h=30 row: 32*30/48 + 384*30/8431 = 20 + 1.366...
        assert!((bpfv_his(30, 8431, 48) - 21.366).abs() < 1e-3);
    }
}
