//! Writes `.fsk` containers (`format-spec.md`, normative) with the player's own types: the
//! header, the chunk framing and every payload coding come from [`crate::player`], so the
//! bitstream has one definition; this module only chooses what to write and compresses it
//! (zstd, which the player never needs).
//!
//! Chunk order: `HEAD`, `tric` (when there are triangles), `REST`, `WGHT`, `GRUP`..., `indx`,
//! `FEND`.

use std::io::Write;

use crate::animation::Timing;
use crate::player::DecodeError;
use crate::player::chunk::{self, FEND, GRUP, HEAD, INDX, REST, TRIC, WGHT};
use crate::player::coding::matrices::{self, QuantisedMatrices};
use crate::player::coding::rest::{self, QuantisedRest};
use crate::player::coding::weights::{self, QuantisedWeights};
use crate::player::coding::{CodingError, triangles};
use crate::player::header::{
    self, Codings, Header, HeaderTiming, MatrixCoding, RestCoding, WeightCoding,
};
use crate::player::stream::Compress;
use crate::rig::Rig;

/// Options of the encoder.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EncodeOptions {
    /// Frames per `GRUP` chunk (each group is decodable on its own; smaller groups seek
    /// finer and stream sooner).
    pub frames_per_group: usize,
    /// zstd level.
    pub zstd_level: i32,
    /// The prediction order of quantised matrices in every group (0, 1 or 2); `None` picks,
    /// per group, the one that compresses best.
    pub prediction: Option<u8>,
}

impl Default for EncodeOptions {
    fn default() -> Self {
        EncodeOptions {
            frames_per_group: 16,
            zstd_level: 9,
            prediction: None,
        }
    }
}

/// Why a container could not be written.
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    /// The writer or the compressor failed.
    #[error("writing the container at offset {offset}: {error}")]
    Io {
        /// Bytes written before the failure.
        offset: u64,
        /// The underlying error (in the message: not also a `source()`, so it is said once).
        error: std::io::Error,
    },
    /// Rig data a decoder would refuse.
    #[error(transparent)]
    Invalid(#[from] CodingError),
    /// Counts beyond the format's limits.
    #[error("the rig does not fit the format: {0}")]
    Limits(DecodeError),
}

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

/// zstd compression at a level, for the player's codings.
struct Zstd(i32);

impl Compress for Zstd {
    fn compress(&mut self, raw: &[u8]) -> std::io::Result<Vec<u8>> {
        zstd::bulk::compress(raw, self.0)
    }
}

/// Counts what it writes, for offsets and errors.
struct Out<W: Write> {
    inner: W,
    written: u64,
}

impl<W: Write> Out<W> {
    fn bytes(&mut self, b: &[u8]) -> Result<(), EncodeError> {
        self.inner.write_all(b).map_err(|source| EncodeError::Io {
            offset: self.written,
            error: source,
        })?;
        self.written += b.len() as u64;
        Ok(())
    }

    /// Writes a chunk; returns its offset.
    fn chunk(&mut self, kind: &[u8; 4], payload: &[u8]) -> Result<u64, EncodeError> {
        let offset = self.written;
        let mut framed = Vec::with_capacity(payload.len() + chunk::FRAMING);
        chunk::write_chunk(&mut framed, kind, payload).map_err(EncodeError::Limits)?;
        self.bytes(&framed)?;
        Ok(offset)
    }

    fn io(&self, source: std::io::Error) -> EncodeError {
        EncodeError::Io {
            offset: self.written,
            error: source,
        }
    }
}

/// Writes a rig as a container (version 1.1). Returns the bytes written.
pub fn encode<'a, W: Write>(
    writer: W,
    rig: impl Into<RigData<'a>>,
    timing: &Timing,
    triangles: &[[u32; 3]],
    options: &EncodeOptions,
) -> Result<u64, EncodeError> {
    let rig = rig.into();
    let g = options
        .frames_per_group
        .clamp(1, header::MAX_GROUP as usize);
    let (n, p, h) = match rig {
        RigData::Lossless(r) => (r.vertices(), r.frames(), r.handles()),
        RigData::Quantised(q) => (q.vertices(), q.frames(), q.handles()),
    };
    triangles::check(triangles, n)?;
    let codings = match rig {
        RigData::Lossless(_) => Codings::F32,
        RigData::Quantised(q) => Codings {
            weights: WeightCoding::SparseQuantised,
            matrices: MatrixCoding::Quantised,
            rest: match q.rest() {
                RestData::Grid(_) => RestCoding::Grid,
                RestData::Float(_) => RestCoding::F32,
            },
        },
    };
    let head = Header::new(
        n,
        p,
        h,
        g,
        triangles.len(),
        HeaderTiming {
            start_frame: timing.start_frame,
            sample_rate: timing.sample_rate,
            fps: timing.fps,
        },
        codings,
    )
    .map_err(EncodeError::Limits)?;
    let mut z = Zstd(options.zstd_level);
    let mut w = Out {
        inner: writer,
        written: 0,
    };
    w.bytes(&header::start_bytes(header::MINOR))?;
    w.chunk(&HEAD, &head.to_bytes())?;
    if !triangles.is_empty() {
        let payload = triangles::encode(triangles, &mut z).map_err(|e| w.io(e))?;
        w.chunk(&TRIC, &payload)?;
    }
    let payload = match rig {
        RigData::Lossless(r) => rest::encode_f32(r.rest(), &mut z),
        RigData::Quantised(q) => match q.rest() {
            RestData::Grid(g) => g.encode(&mut z),
            RestData::Float(f) => rest::encode_f32(f, &mut z),
        },
    }
    .map_err(|e| w.io(e))?;
    w.chunk(&REST, &payload)?;
    let payload = match rig {
        RigData::Lossless(r) => weights::encode_dense(r.weights(), &mut z),
        RigData::Quantised(q) => q.weights().encode(&mut z),
    }
    .map_err(|e| w.io(e))?;
    w.chunk(&WGHT, &payload)?;
    let mut index = Vec::new();
    for first in (0..p).step_by(g) {
        let count = g.min(p - first);
        let mut payload = Vec::new();
        payload.extend((first as u32).to_le_bytes());
        payload.extend((count as u32).to_le_bytes());
        let body = match rig {
            RigData::Lossless(r) => {
                matrices::encode_f32_group(&r.transforms()[first * h..(first + count) * h], &mut z)
            }
            RigData::Quantised(q) => matrices::encode_quantised_group(
                q.matrices().steps(),
                &q.matrices().q()[first * h..(first + count) * h],
                h,
                options.prediction,
                &mut z,
            ),
        }
        .map_err(|e| w.io(e))?;
        payload.extend(body);
        index.push((first as u32, w.chunk(&GRUP, &payload)?));
    }
    let mut payload = Vec::with_capacity(4 + 12 * index.len());
    payload.extend((index.len() as u32).to_le_bytes());
    for (first, offset) in &index {
        payload.extend(first.to_le_bytes());
        payload.extend(offset.to_le_bytes());
    }
    let index_offset = w.chunk(&INDX, &payload)?;
    w.chunk(&FEND, &index_offset.to_le_bytes())?;
    w.inner.flush().map_err(|e| w.io(e))?;
    Ok(w.written)
}
