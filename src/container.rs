//! Writes `.fsk` containers (`format-spec.md`, normative) with the player's own types: the
//! header, the chunk framing and every payload coding come from [`crate::player`], so the
//! bitstream has one definition; this module only chooses what to write and compresses it
//! (zstd, which the player never needs).
//!
//! Chunk order: `HEAD`, `tric` (when there are triangles), the asset chunks (`trak`, `mesh`,
//! `attr`..., `matl`, `imag`...; format 1.4), `PGRD` (with a position layer),
//! `REST`, `WGHT`, `GRUP` (each followed by its `PGRP` with a layer)..., `indx`, `FEND`.

use std::io::Write;

use crate::animation::{Animation, Timing, UpAxis};
use crate::coded::{DecodedRig, RestData, RigData};
use crate::player::asset as player_asset;
use crate::player::chunk::{self, FEND, GRUP, HEAD, INDX, PGRD, PGRP, REST, TRIC, WGHT};
use crate::player::coding::positions::{self, Traversal};
use crate::player::coding::{CodingError, fixed, matrices, rest, segments, triangles, weights};
use crate::player::header::{
    self, Codings, Header, HeaderTiming, MatrixCoding, RestCoding, WeightCoding,
};
use crate::player::stream::Compress;
use crate::player::{Asset, AttributeKind};
use crate::player::{DecodeError, IndexEntry};
use crate::positions::PositionLayer;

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
    /// Frames per group of a file with a position layer: longer, since the layer predicts
    /// each frame from earlier ones of its group (a repeated motion costs almost nothing
    /// within one).
    pub position_frames_per_group: usize,
    /// How a position layer's residuals are coded.
    pub position_coding: PositionCoding,
    /// Segments of a segmented layer, 1 ..= min(N, 64); `None`: 2 from 4096 vertices, else 1
    /// ([`fixed::segments_for`]), or for [`PositionCoding::Segmented16`] one a 2048
    /// vertices, 1 to 8 ([`segments::segments_for`]).
    pub position_segments: Option<usize>,
}

/// How a position layer's residuals are coded (`format-spec.md`, section 4.2).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum PositionCoding {
    /// Position codings 1 and 2 (format 1.2): one adaptive binary range-coded stream a
    /// group. The default: the smallest files, which every player since 1.2 reads.
    #[default]
    Range,
    /// Position codings 5 and 6 (format 1.7): the traversal in segments that decode on their
    /// own (and on their own threads), each residual a token of a static rANS table, each
    /// vertex a fixed amount of work (at most four neighbours). Decodes about 3 to 7 times
    /// faster than [`PositionCoding::Range`] on one thread, and about 1.8 times that again on
    /// two, for files 1 to 5 per cent larger (`cargo bench --bench decode`).
    Segmented,
    /// Position codings 3 and 4 (format 1.6), for players of version 1.6: segments as
    /// [`PositionCoding::Segmented`], every earlier neighbour read, one set of tables.
    Segmented16,
}

impl Default for EncodeOptions {
    fn default() -> Self {
        EncodeOptions {
            frames_per_group: 16,
            zstd_level: 9,
            prediction: None,
            position_frames_per_group: 64,
            position_coding: PositionCoding::Range,
            position_segments: None,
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
    /// A position layer that does not fit the rig.
    #[error("the position layer does not fit the rig: {0}")]
    Layer(String),
}

/// The asset chunks (`format-spec.md`, section 4.3), in the static part.
fn write_asset<W: Write>(w: &mut Out<W>, asset: &Asset, z: &mut Zstd) -> Result<(), EncodeError> {
    if !asset.tracks().is_empty() {
        let payload = player_asset::encode_tracks(asset.tracks(), z).map_err(|e| w.io(e))?;
        w.chunk(&player_asset::TRAK, &payload)?;
    }
    if let Some(parts) = asset.parts() {
        let payload = player_asset::encode_parts(parts, z).map_err(|e| w.io(e))?;
        w.chunk(&player_asset::MESH, &payload)?;
    }
    for a in asset.attributes() {
        let payload = player_asset::encode_attribute(a, z).map_err(|e| w.io(e))?;
        w.chunk(&player_asset::ATTR, &payload)?;
    }
    if let Some(m) = asset.materials() {
        let payload = player_asset::encode_materials(m, z).map_err(|e| w.io(e))?;
        w.chunk(&player_asset::MATL, &payload)?;
    }
    for image in asset.images() {
        w.chunk(&player_asset::IMAG, &player_asset::encode_image(image))?;
    }
    Ok(())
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

/// Writes a rig as a container (version 1.3, without a position layer or asset chunks: a
/// 1.1 decoder reads it when its weights fit coding 1). Returns the bytes written.
pub fn encode<'a, W: Write>(
    writer: W,
    rig: impl Into<RigData<'a>>,
    timing: &Timing,
    triangles: &[[u32; 3]],
    options: &EncodeOptions,
) -> Result<u64, EncodeError> {
    encode_layered(writer, rig, None, timing, triangles, options)
}

/// Writes a rig and, when given, a position layer on top of it (its frames are then the
/// layer's; the rig is the layer's predictor, or [`crate::coded::QuantisedRig::for_positions`]). The layer
/// sets the frames per group. Returns the bytes written.
pub fn encode_layered<'a, W: Write>(
    writer: W,
    rig: impl Into<RigData<'a>>,
    layer: Option<&PositionLayer>,
    timing: &Timing,
    triangles: &[[u32; 3]],
    options: &EncodeOptions,
) -> Result<u64, EncodeError> {
    let about = About {
        timing,
        triangles,
        asset: &Asset::default(),
        up: UpAxis::Y,
    };
    write(writer, rig.into(), layer, &about, options)
}

/// What a file says of its frames besides the rig: timing, triangles, asset, up axis.
struct About<'a> {
    timing: &'a Timing,
    triangles: &'a [[u32; 3]],
    asset: &'a Asset,
    up: UpAxis,
}

/// Writes the rig (and layer) of `animation` with its timing, triangles and asset: its tracks,
/// meshes, attributes, materials and images (format 1.4 when it has any), every track
/// starting a frame group; and its up axis (format 1.5 when it is Z). Returns the bytes
/// written.
pub fn encode_animation<'a, W: Write>(
    writer: W,
    rig: impl Into<RigData<'a>>,
    layer: Option<&PositionLayer>,
    animation: &Animation,
    options: &EncodeOptions,
) -> Result<u64, EncodeError> {
    let about = About {
        timing: animation.timing(),
        triangles: animation.triangles(),
        asset: animation.asset(),
        up: animation.up_axis(),
    };
    write(writer, rig.into(), layer, &about, options)
}

/// The frame groups `(first, count)` of `frames` frames in groups of at most `g` (at least
/// 1), a new group starting at each of `starts` (the tracks' first frames).
pub fn group_spans(frames: usize, g: usize, starts: &[usize]) -> Vec<(usize, usize)> {
    let g = g.max(1);
    let mut spans = Vec::with_capacity(frames / g + starts.len() + 1);
    let mut first = 0;
    while first < frames {
        let next_start = starts
            .iter()
            .copied()
            .filter(|&s| s > first)
            .min()
            .unwrap_or(frames);
        let count = g.min(next_start.min(frames) - first);
        spans.push((first, count));
        first += count;
    }
    spans
}

fn write<W: Write>(
    writer: W,
    rig: RigData<'_>,
    layer: Option<&PositionLayer>,
    about: &About<'_>,
    options: &EncodeOptions,
) -> Result<u64, EncodeError> {
    let About {
        timing,
        triangles,
        asset,
        up,
    } = *about;
    let (n, p, _) = rig_size(rig);
    triangles::check(triangles, n)?;
    asset.fits(p, triangles.len())?;
    let spans = spans_of(rig, layer, &asset.track_starts(), options)?;
    let z_up = up == UpAxis::Z;
    let head = header_of(rig, &spans, timing, triangles.len())?.with_z_up(z_up);
    let mut z = Zstd(options.zstd_level);
    let mut w = Out {
        inner: writer,
        written: 0,
    };
    let uv_up = asset
        .attributes()
        .iter()
        .any(|a| a.kind() == AttributeKind::TexCoordUp);
    let minor = if layer.is_some() && options.position_coding == PositionCoding::Segmented {
        header::MINOR
    } else if layer.is_some() && options.position_coding == PositionCoding::Segmented16 {
        header::MINOR_WITH_SEGMENTS
    } else if uv_up || z_up {
        header::MINOR_WITH_UP
    } else if asset.is_empty() {
        header::MINOR_WITHOUT_ASSET
    } else {
        header::MINOR_WITH_ASSET
    };
    w.bytes(&header::start_bytes(minor))?;
    w.chunk(&HEAD, &head.to_bytes())?;
    if !triangles.is_empty() {
        let payload = triangles::encode(triangles, &mut z).map_err(|e| w.io(e))?;
        w.chunk(&TRIC, &payload)?;
    }
    write_asset(&mut w, asset, &mut z)?;
    let layer = match layer {
        Some(l) => {
            let traversal = match (options.position_coding, l.grid().coding()) {
                (PositionCoding::Range, c) => {
                    w.chunk(&PGRD, &[c])?;
                    Traversal::new(n, triangles)
                }
                (segmented, c) => {
                    let k = match (segmented, c == positions::GRID_CODING) {
                        (PositionCoding::Segmented16, true) => positions::GRID_RANS_CODING,
                        (PositionCoding::Segmented16, false) => positions::FLOAT_RANS_CODING,
                        (_, true) => positions::GRID_FIXED_CODING,
                        (_, false) => positions::FLOAT_FIXED_CODING,
                    };
                    let s = options
                        .position_segments
                        .unwrap_or_else(|| match segmented {
                            PositionCoding::Segmented16 => segments::segments_for(n),
                            _ => fixed::segments_for(n),
                        });
                    if !(1..=positions::MAX_SEGMENTS.min(n)).contains(&s) {
                        return Err(EncodeError::Layer(format!(
                            "{s} segments for {n} vertices (1 ..= min(N, 64))"
                        )));
                    }
                    w.chunk(&PGRD, &[k, s as u8])?;
                    Traversal::in_segments(n, triangles, s)
                }
            };
            Some((l, traversal, DecodedRig::new(rig)?))
        }
        None => None,
    };
    write_rest_and_weights(&mut w, rig, &mut z)?;
    let mut index = Vec::with_capacity(spans.len());
    for &span in &spans {
        index.push(IndexEntry {
            first_frame: span.0 as u32,
            offset: write_group(&mut w, rig, span, options, &mut z)?,
        });
        if let Some((l, traversal, decoded)) = &layer {
            write_layer_group(&mut w, l, span, traversal, decoded, options)?;
        }
    }
    let index_offset = w.chunk(&INDX, &chunk::index_payload(&index))?;
    w.chunk(&FEND, &chunk::fend_payload(Some(index_offset)))?;
    w.inner.flush().map_err(|e| w.io(e))?;
    Ok(w.written)
}

/// N, P and h of a rig.
fn rig_size(rig: RigData<'_>) -> (usize, usize, usize) {
    match rig {
        RigData::Lossless(r) => (r.vertices(), r.frames(), r.handles()),
        RigData::Quantised(q) => (q.vertices(), q.frames(), q.handles()),
    }
}

/// The frame groups: the layer's (which must fit the rig and start a group where each track
/// starts), else groups of `options.frames_per_group` with a new one at each track.
fn spans_of(
    rig: RigData<'_>,
    layer: Option<&PositionLayer>,
    starts: &[usize],
    options: &EncodeOptions,
) -> Result<Vec<(usize, usize)>, EncodeError> {
    let (n, p, _) = rig_size(rig);
    let Some(l) = layer else {
        return Ok(group_spans(p, options.frames_per_group, starts));
    };
    if l.vertices() != n || l.frames() != p {
        return Err(EncodeError::Layer(format!(
            "{} frames of {} vertices on a rig of {p} frames of {n}",
            l.frames(),
            l.vertices()
        )));
    }
    if let Some(s) = starts
        .iter()
        .find(|&&s| !l.spans().iter().any(|g| g.0 == s))
    {
        return Err(EncodeError::Layer(format!(
            "no group of the layer starts at frame {s}, where a track starts"
        )));
    }
    Ok(l.spans().to_vec())
}

/// The `HEAD` of a rig written in `spans` with `triangles` triangles.
fn header_of(
    rig: RigData<'_>,
    spans: &[(usize, usize)],
    timing: &Timing,
    triangles: usize,
) -> Result<Header, EncodeError> {
    let (n, p, h) = rig_size(rig);
    let g = spans
        .iter()
        .map(|s| s.1)
        .max()
        .unwrap_or(1)
        .clamp(1, header::MAX_GROUP as usize);
    let codings = match rig {
        RigData::Lossless(_) => Codings::F32,
        RigData::Quantised(q) => Codings {
            weights: WeightCoding::quantised(q.weights().bits()),
            matrices: MatrixCoding::Quantised,
            rest: match q.rest() {
                RestData::Grid(_) => RestCoding::Grid,
                RestData::Float(_) => RestCoding::F32,
            },
        },
    };
    let timing = HeaderTiming {
        start_frame: timing.start_frame,
        sample_rate: timing.sample_rate,
        fps: timing.fps,
    };
    Header::new(n, p, h, g, triangles, timing, codings).map_err(EncodeError::Limits)
}

/// The `REST` and `WGHT` chunks.
fn write_rest_and_weights<W: Write>(
    w: &mut Out<W>,
    rig: RigData<'_>,
    z: &mut Zstd,
) -> Result<(), EncodeError> {
    let payload = match rig {
        RigData::Lossless(r) => rest::encode_f32(r.rest(), z),
        RigData::Quantised(q) => match q.rest() {
            RestData::Grid(g) => g.encode(z),
            RestData::Float(f) => rest::encode_f32(f, z),
        },
    }
    .map_err(|e| w.io(e))?;
    w.chunk(&REST, &payload)?;
    let payload = match rig {
        RigData::Lossless(r) => weights::encode_dense(r.weights(), z),
        RigData::Quantised(q) => q.weights().encode(z),
    }
    .map_err(|e| w.io(e))?;
    w.chunk(&WGHT, &payload)?;
    Ok(())
}

/// The `GRUP` chunk of frames `first .. first + count`; returns its offset.
fn write_group<W: Write>(
    w: &mut Out<W>,
    rig: RigData<'_>,
    (first, count): (usize, usize),
    options: &EncodeOptions,
    z: &mut Zstd,
) -> Result<u64, EncodeError> {
    let (_, _, h) = rig_size(rig);
    let mut payload = chunk::group_prefix(first, count).to_vec();
    let body = match rig {
        RigData::Lossless(r) => {
            matrices::encode_f32_group(&r.transforms()[first * h..(first + count) * h], z)
        }
        RigData::Quantised(q) => matrices::encode_quantised_group(
            q.matrices().steps(),
            &q.matrices().q()[first * h..(first + count) * h],
            h,
            options.prediction,
            z,
        ),
    }
    .map_err(|e| w.io(e))?;
    payload.extend(body);
    w.chunk(&GRUP, &payload)
}

/// The `PGRP` chunk of the layer's frames `first .. first + count`, predicted from the
/// decoded rig.
fn write_layer_group<W: Write>(
    w: &mut Out<W>,
    layer: &PositionLayer,
    (first, count): (usize, usize),
    traversal: &Traversal,
    decoded: &DecodedRig,
    options: &EncodeOptions,
) -> Result<(), EncodeError> {
    let n = layer.vertices();
    let mut skin = |k: usize, out: &mut [[f32; 3]]| -> Result<(), CodingError> {
        decoded.frame(first + k, out);
        Ok(())
    };
    let (grid, anchors) = (layer.grid(), &layer.anchors()[first..first + count]);
    let points = &layer.points()[first * n..(first + count) * n];
    let payload = match options.position_coding {
        PositionCoding::Range => {
            positions::encode_group(first, grid, anchors, points, traversal, &mut skin)?
        }
        PositionCoding::Segmented | PositionCoding::Segmented16 => {
            let rules = if options.position_coding == PositionCoding::Segmented {
                positions::Rules::Fixed
            } else {
                positions::Rules::Segmented
            };
            positions::encode_segmented_group(
                rules, first, grid, anchors, points, traversal, &mut skin,
            )?
        }
    };
    w.chunk(&PGRP, &payload)?;
    Ok(())
}
