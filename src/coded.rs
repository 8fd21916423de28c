//! A rig in the form a container stores it, between the fit and the writer: lossless f32
//! ([`Rig`]) or quantised ([`QuantisedRig`]: grid or float rest pose, quantised weights and
//! matrices, agreeing on N, h and P), either as [`RigData`]; and as a decoder reconstructs it
//! ([`DecodedRig`]), for the encoder's own predictions. [`mod@crate::quantise`] makes these;
//! [`crate::container`] writes them.

use crate::player::coding::CodingError;
use crate::player::coding::matrices::QuantisedMatrices;
use crate::player::coding::positions::Grid;
use crate::player::coding::rest::QuantisedRest;
use crate::player::coding::weights::QuantisedWeights;
use crate::player::skinning::{Affine, CpuWeights, Weights};
use crate::rig::Rig;

/// The rest pose of a quantised rig: on a grid (rest coding 1) or as f32 (rest coding 0).
#[derive(Clone, Debug, PartialEq)]
pub enum RestData {
    /// Grid coordinates.
    Grid(QuantisedRest),
    /// Float positions.
    Float(Vec<[f32; 3]>),
}

impl RestData {
    /// The rest positions a decoder reconstructs.
    pub fn dequantise(&self) -> Vec<[f32; 3]> {
        match self {
            RestData::Grid(g) => g.dequantise(),
            RestData::Float(f) => f.clone(),
        }
    }

    /// N.
    pub fn len(&self) -> usize {
        match self {
            RestData::Grid(g) => g.len(),
            RestData::Float(f) => f.len(),
        }
    }

    /// True without vertices.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A rig in quantised form, as a quantised container stores it: its parts agree on N, h and
/// P (checked on construction).
#[derive(Clone, Debug, PartialEq)]
pub struct QuantisedRig {
    rest: RestData,
    weights: QuantisedWeights,
    matrices: QuantisedMatrices,
}

impl QuantisedRig {
    /// Checks that the parts fit together: as many rest positions as weighted vertices, a
    /// whole number (at least one) of frames of h matrices, finite float rest positions.
    pub fn new(
        rest: RestData,
        weights: QuantisedWeights,
        matrices: QuantisedMatrices,
    ) -> Result<QuantisedRig, CodingError> {
        let bad = |problem: String| CodingError {
            what: "quantised rig",
            problem,
        };
        if rest.len() != weights.vertices() {
            return Err(bad(format!(
                "{} rest positions for {} weighted vertices",
                rest.len(),
                weights.vertices()
            )));
        }
        let h = weights.handles_in_rig();
        let m = matrices.q().len();
        if m == 0 || !m.is_multiple_of(h) {
            return Err(bad(format!(
                "{m} matrices is not a whole number of frames of {h}"
            )));
        }
        if let RestData::Float(f) = &rest
            && f.iter().flatten().any(|x| !x.is_finite())
        {
            return Err(bad("non-finite rest position".into()));
        }
        Ok(QuantisedRig {
            rest,
            weights,
            matrices,
        })
    }

    /// h.
    pub fn handles(&self) -> usize {
        self.weights.handles_in_rig()
    }
    /// N.
    pub fn vertices(&self) -> usize {
        self.rest.len()
    }
    /// P.
    pub fn frames(&self) -> usize {
        self.matrices.q().len() / self.handles()
    }
    /// Rest positions.
    pub fn rest(&self) -> &RestData {
        &self.rest
    }
    /// Weights.
    pub fn weights(&self) -> &QuantisedWeights {
        &self.weights
    }
    /// Matrices.
    pub fn matrices(&self) -> &QuantisedMatrices {
        &self.matrices
    }
}

/// What a container holds: a lossless f32 rig or a quantised one.
#[derive(Clone, Copy, Debug)]
pub enum RigData<'a> {
    /// Dense f32 weights, f32 matrices and rest (codings 0).
    Lossless(&'a Rig),
    /// Quantised weights, matrices and rest (codings 1).
    Quantised(&'a QuantisedRig),
}

impl<'a> From<&'a Rig> for RigData<'a> {
    fn from(r: &'a Rig) -> Self {
        RigData::Lossless(r)
    }
}

impl<'a> From<&'a QuantisedRig> for RigData<'a> {
    fn from(r: &'a QuantisedRig) -> Self {
        RigData::Quantised(r)
    }
}

impl QuantisedRig {
    /// The one-handle rig of a file whose frames are all in its position layer: every
    /// weight 1 on handle 0, identity matrices, and a rest pose at the grid's origin (the
    /// layer never predicts from it, so it costs almost nothing).
    pub fn for_positions(
        vertices: usize,
        frames: usize,
        grid: &Grid,
    ) -> Result<QuantisedRig, CodingError> {
        let rest = QuantisedRest::new(grid.origin(), grid.step(), vec![[0; 3]; vertices])?;
        let weights = QuantisedWeights::new(
            1,
            1,
            vec![1; vertices],
            vec![0; vertices],
            vec![2; vertices],
            // Each vertex's parent is the one before it: the parent stream is all zeros.
            (0..vertices as u32).map(|i| i.saturating_sub(1)).collect(),
        )?;
        let identity = [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0];
        let matrices = QuantisedMatrices::new([1.0, 1.0], vec![identity; frames])?;
        QuantisedRig::new(RestData::Grid(rest), weights, matrices)
    }
}

/// A rig as a decoder reconstructs it, to skin any frame with the decoder's arithmetic (the
/// position layer's rig anchors, `format-spec.md` section 4.2).
pub struct DecodedRig {
    rest: Vec<[f32; 3]>,
    cpu: CpuWeights,
    matrices: Vec<Affine>,
    handles: usize,
}

impl DecodedRig {
    /// Dequantises (or copies) the rest pose, weights and matrices.
    pub fn new<'a>(rig: impl Into<RigData<'a>>) -> Result<DecodedRig, CodingError> {
        let bad = |e: crate::player::skinning::SkinError| CodingError {
            what: "weights",
            problem: e.to_string(),
        };
        Ok(match rig.into() {
            RigData::Lossless(r) => DecodedRig {
                rest: r.rest().to_vec(),
                cpu: CpuWeights::new(Weights::Dense(r.weights()), r.vertices(), r.handles())
                    .map_err(bad)?,
                matrices: r.transforms().to_vec(),
                handles: r.handles(),
            },
            RigData::Quantised(q) => {
                let (influences, handles, values) = q.weights().dequantise();
                DecodedRig {
                    rest: q.rest().dequantise(),
                    cpu: CpuWeights::new(
                        Weights::Sparse {
                            influences,
                            handles: &handles,
                            values: &values,
                        },
                        q.vertices(),
                        q.handles(),
                    )
                    .map_err(bad)?,
                    matrices: q.matrices().dequantise(),
                    handles: q.handles(),
                }
            }
        })
    }

    /// Frame `p` as a decoder skins it, into `out` (N).
    pub fn frame(&self, p: usize, out: &mut [[f32; 3]]) {
        let h = self.handles;
        let skinned = self
            .cpu
            .skin(&self.rest, &self.matrices[p * h..(p + 1) * h], out);
        debug_assert!(skinned.is_ok(), "the rig's own buffers agree");
    }
}
