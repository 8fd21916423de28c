//! The Linear Blend Skinning rig: rest pose, per-vertex weights over h handles, and one 3x4
//! affine matrix per handle per frame.

use crate::skinning::{Affine, skin};

/// Why a [`Rig`] is malformed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RigError {
    /// No handles.
    #[error("a rig needs at least one handle")]
    NoHandles,
    /// The weight matrix is not N x h.
    #[error("weights hold {found} values, expected {vertices} vertices x {handles} handles")]
    WeightsShape {
        /// N.
        vertices: usize,
        /// h.
        handles: usize,
        /// Values given.
        found: usize,
    },
    /// Transforms are not a multiple of h.
    #[error("{found} handle matrices is not a whole number of frames of {handles} handles")]
    TransformsShape {
        /// h.
        handles: usize,
        /// Matrices given.
        found: usize,
    },
    /// NaN or infinity in weights, matrices or the rest pose.
    #[error("non-finite value in the rig's {what}")]
    NonFinite {
        /// Which part.
        what: &'static str,
    },
}

/// What a handle's matrices may be. Rigid and similarity handles are what an engine's
/// translation-rotation-scale animation carries exactly; affine handles are the most general.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Transform {
    /// Any 3x4 matrix `[A | t]`.
    #[default]
    Affine,
    /// `[s R | t]`: a rotation `R`, a uniform scale `s > 0` and a translation.
    Similarity,
    /// `[R | t]`: a rotation and a translation.
    Rigid,
}

impl std::str::FromStr for Transform {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "affine" => Ok(Transform::Affine),
            "similarity" => Ok(Transform::Similarity),
            "rigid" => Ok(Transform::Rigid),
            _ => Err(format!("{s:?} is not affine, similarity or rigid")),
        }
    }
}

impl std::fmt::Display for Transform {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Transform::Affine => "affine",
            Transform::Similarity => "similarity",
            Transform::Rigid => "rigid",
        })
    }
}

/// A Linear Blend Skinning rig:
///
/// `v_ip = sum_j w_ij T_jp [r_i; 1]`
///
/// with rest positions `r_i`, weights `w_ij` (N x h, row-major) and handle matrices `T_jp`
/// (3x4, frame-major: `transforms[p * h + j]`).
#[derive(Clone, Debug, PartialEq)]
pub struct Rig {
    rest: Vec<[f32; 3]>,
    handles: usize,
    weights: Vec<f32>,
    transforms: Vec<Affine>,
    kind: Transform,
}

impl Rig {
    /// Builds a rig, checking shapes and finiteness.
    pub fn new(
        rest: Vec<[f32; 3]>,
        handles: usize,
        weights: Vec<f32>,
        transforms: Vec<Affine>,
    ) -> Result<Rig, RigError> {
        if handles == 0 {
            return Err(RigError::NoHandles);
        }
        if Some(weights.len()) != rest.len().checked_mul(handles) {
            return Err(RigError::WeightsShape {
                vertices: rest.len(),
                handles,
                found: weights.len(),
            });
        }
        if !transforms.len().is_multiple_of(handles) {
            return Err(RigError::TransformsShape {
                handles,
                found: transforms.len(),
            });
        }
        if rest.iter().flatten().any(|x| !x.is_finite()) {
            return Err(RigError::NonFinite { what: "rest pose" });
        }
        if weights.iter().any(|x| !x.is_finite()) {
            return Err(RigError::NonFinite { what: "weights" });
        }
        if transforms.iter().flatten().any(|x| !x.is_finite()) {
            return Err(RigError::NonFinite {
                what: "handle matrices",
            });
        }
        Ok(Rig {
            rest,
            handles,
            weights,
            transforms,
            kind: Transform::Affine,
        })
    }

    /// The rest pose and the weights, and the handle matrices to change in place (kept
    /// finite by the caller).
    pub(crate) fn parts_mut(&mut self) -> (&[[f32; 3]], &[f32], &mut [Affine]) {
        (&self.rest, &self.weights, &mut self.transforms)
    }

    /// The same rig, declaring that its handles are of kind `kind` (the fit that made it kept
    /// them so; later refits, such as the quantiser's closed loop, keep the kind).
    pub fn with_transform(mut self, kind: Transform) -> Rig {
        self.kind = kind;
        self
    }

    /// The kind of its handles.
    pub fn transform(&self) -> Transform {
        self.kind
    }

    /// Number of vertices N.
    pub fn vertices(&self) -> usize {
        self.rest.len()
    }

    /// Number of handles h.
    pub fn handles(&self) -> usize {
        self.handles
    }

    /// Number of frames P.
    pub fn frames(&self) -> usize {
        self.transforms.len() / self.handles
    }

    /// Rest positions `r_i`.
    pub fn rest(&self) -> &[[f32; 3]] {
        &self.rest
    }

    /// Weights, row-major N x h: `weights()[i * h + j] = w_ij`.
    pub fn weights(&self) -> &[f32] {
        &self.weights
    }

    /// All handle matrices, frame-major: `transforms()[p * h + j] = T_jp`.
    pub fn transforms(&self) -> &[Affine] {
        &self.transforms
    }

    /// The h handle matrices of frame `p`.
    ///
    /// # Panics
    /// When `p >= self.frames()`.
    pub fn frame_transforms(&self, p: usize) -> &[Affine] {
        &self.transforms[p * self.handles..(p + 1) * self.handles]
    }

    /// Skins frame `p` into `out` (N positions) with [`skin`].
    ///
    /// # Panics
    /// When `p >= self.frames()` or `out.len() != self.vertices()`.
    pub fn skin_frame(&self, p: usize, out: &mut [[f32; 3]]) {
        assert_eq!(
            out.len(),
            self.vertices(),
            "the buffer must hold N positions"
        );
        skin(&self.rest, &self.weights, self.frame_transforms(p), out)
            .expect("a rig's own weights and matrices agree");
    }

    /// Skins every frame: P * N positions, frame-major.
    pub fn skin_all(&self) -> Vec<[f32; 3]> {
        let n = self.vertices();
        let mut out = vec![[0f32; 3]; n * self.frames()];
        for (p, frame) in out.chunks_exact_mut(n.max(1)).enumerate() {
            self.skin_frame(p, frame);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skinning::IDENTITY;

    #[test]
    fn shapes_are_checked() {
        let rest = vec![[0.0; 3]; 3];
        assert_eq!(
            Rig::new(rest.clone(), 0, vec![], vec![]),
            Err(RigError::NoHandles)
        );
        assert!(matches!(
            Rig::new(rest.clone(), 2, vec![0.5; 5], vec![]),
            Err(RigError::WeightsShape { .. })
        ));
        assert!(matches!(
            Rig::new(rest.clone(), 2, vec![0.5; 6], vec![IDENTITY; 3]),
            Err(RigError::TransformsShape { .. })
        ));
        assert!(matches!(
            Rig::new(rest, 1, vec![f32::NAN; 3], vec![IDENTITY]),
            Err(RigError::NonFinite { what: "weights" })
        ));
    }
}

/// How many weights a vertex may keep.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Influences {
    /// All of the rig's handles (dense weights; at most 255, the format's K).
    #[default]
    All,
    /// At most K, 1 ..= 255.
    AtMost(usize),
}

impl Influences {
    /// K as asked: `handles` for [`Influences::All`] (no clamping).
    pub fn asked(self, handles: usize) -> usize {
        match self {
            Influences::All => handles,
            Influences::AtMost(k) => k,
        }
    }

    /// The effective K for a rig of `handles` handles: `min(K, h)`, and at most 255.
    pub fn count(self, handles: usize) -> usize {
        match self {
            Influences::All => handles.min(255),
            Influences::AtMost(k) => k.min(handles).min(255),
        }
    }
}

impl std::fmt::Display for Influences {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Influences::All => write!(f, "all"),
            Influences::AtMost(k) => write!(f, "{k}"),
        }
    }
}

impl std::str::FromStr for Influences {
    type Err = String;

    /// `all`, or a count 1 ..= 255.
    fn from_str(s: &str) -> Result<Influences, String> {
        if s.eq_ignore_ascii_case("all") {
            return Ok(Influences::All);
        }
        match s.parse::<usize>() {
            Ok(k @ 1..=255) => Ok(Influences::AtMost(k)),
            _ => Err(format!(
                "{s:?} is not \"all\" or a number of influences in 1..=255"
            )),
        }
    }
}
