//! The streaming decoder: frames out of a `.fsk` stream while its bytes still arrive.
//!
//! [`StreamDecoder`] takes bytes pushed in pieces of any size ([`StreamDecoder::push`]), as a
//! `fetch` stream or a socket delivers them; [`Decoder`] pulls them from a [`Read`] and, when
//! the reader can also [`Seek`], seeks. Both hand out the rig as stored as soon as its chunks
//! are in (rest positions, weights in the file's own layout, triangles: what a GPU skinning
//! path uploads), then each frame's h matrices ([`StreamDecoder::next_matrices`]) or the
//! skinned positions ([`StreamDecoder::next_frame`], with [`crate::skinning::skin`]) as soon as
//! the frame's group has arrived.
//!
//! Errors follow `format-spec.md` (section 5): every frame of every complete, valid group
//! before the first error comes out first; then every call reports the error.

use std::collections::VecDeque;
use std::io::{Read, Seek, SeekFrom};

use crate::asset::{ATTR, Asset, AssetReader, IMAG, MATL, MESH, TRAK};
use crate::chunk::{
    self, Chunk, FEND, Framer, GRUP, HEAD, INDX, PGRD, PGRP, REST, TOPO, TRIC, WGHT,
    fend_index_offset, group_range, index_entries,
};
use crate::coding::positions::{self, PositionGroup, Traversal};
use crate::coding::{matrices, rest, triangles, weights};
use crate::error::{DecodeError, UsageError};
use crate::header::{self, Header, MatrixCoding, RestCoding, WeightCoding};
use crate::skinning::{Affine, CpuWeights, Weights, skin};

/// Limits a caller sets on what a file may make the decoder allocate (as the png crate's
/// `Limits`). A file over them is refused when its header is read, before any allocation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limits {
    /// Largest vertex count N.
    pub max_vertices: usize,
    /// Largest handle count h.
    pub max_handles: usize,
    /// Largest frame count P.
    pub max_frames: usize,
    /// Largest number of bytes the decoder may allocate for the rig, a group and the chunk
    /// being read (estimated from the header, see `format-spec.md` section 5).
    pub max_bytes: usize,
}

impl Default for Limits {
    /// The format's own limits on the counts, and 1 GiB of memory.
    fn default() -> Self {
        Limits {
            max_vertices: header::MAX_VERTICES as usize,
            max_handles: header::MAX_HANDLES as usize,
            max_frames: header::MAX_FRAMES as usize,
            max_bytes: 1 << 30,
        }
    }
}

/// How a decoder works: what a file may make it allocate, and how it holds the weights.
/// `DecoderOptions::default()` is the default limits with the weights laid out for the CPU;
/// `Limits::none().into()` the same without a memory limit.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DecoderOptions {
    /// What a file may make the decoder allocate.
    pub limits: Limits,
    /// How the weights are held for skinning frames on the CPU.
    pub weight_layout: WeightLayout,
}

impl From<Limits> for DecoderOptions {
    /// These limits, with the default weight layout.
    fn from(limits: Limits) -> Self {
        DecoderOptions {
            limits,
            ..DecoderOptions::default()
        }
    }
}

/// How a decoder holds the weights for skinning frames on the CPU. Either gives the same
/// frames, bit for bit; the file's own layout ([`StreamDecoder::weights`]) is kept either way.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum WeightLayout {
    /// Laid out again for this CPU (dense panels or sparse slots, whichever skins faster
    /// here): the weights held twice.
    #[default]
    Cpu,
    /// Only in the file's own layout: held once, skinned slower. For a caller that plays a
    /// file once and is short of memory (the encoder measuring its own file: a dense
    /// 30-handle rig of 677k vertices holds 155 MiB of weights instead of 233).
    File,
}

impl Limits {
    /// No limit beyond the format's own (for trusted files, such as the encoder's own).
    pub fn none() -> Limits {
        Limits {
            max_bytes: usize::MAX,
            ..Limits::default()
        }
    }

    /// The bytes a file with this header may need at most: rest pose, weights (as coded, as
    /// stored and, for the CPU, dense), triangles, and one group raw and decoded.
    pub fn bytes_needed(header: &Header) -> u64 {
        let (n, h, g, t) = (
            header.vertices() as u64,
            header.handles() as u64,
            header.frames_per_group() as u64,
            header.triangles() as u64,
        );
        let k = h.min(255);
        let weights = match header.codings().weights {
            WeightCoding::DenseF32 => 8 * n * h,
            WeightCoding::SparseQuantised | WeightCoding::SparseQuantisedFine => {
                (6 + 10 * k) * n + 21 * n * k + 4 * n * h
            }
        };
        24 * n + weights + 27 * t + 156 * h * g
    }

    /// The bytes a position layer (`PGRD`) adds at most: the traversal, a group's grid points
    /// with the buffers of one frame's coding, and in codings 3 and 4 the segments' own.
    pub fn layer_bytes_needed(header: &Header) -> u64 {
        let (n, g, t) = (
            header.vertices() as u64,
            header.frames_per_group() as u64,
            header.triangles() as u64,
        );
        // Codings 3 and 4 add the segments' neighbour lists, the rig's frames of a group on
        // the grid and the segments' integers (format-spec.md, section 5): counted for every
        // coding, so that the bound holds before PGRD says which.
        Traversal::bytes_needed(n, t) + 12 * n * g + 88 * n + 8 * n + 24 * t + 24 * n * g
    }

    fn check(&self, header: &Header) -> Result<(), DecodeError> {
        let over = |field, value: u64, limit: usize| {
            if value > limit as u64 {
                Err(DecodeError::Limit {
                    field,
                    value,
                    limit: limit as u64,
                })
            } else {
                Ok(())
            }
        };
        over("vertices", header.vertices() as u64, self.max_vertices)?;
        over("handles", header.handles() as u64, self.max_handles)?;
        over("frames", header.frames() as u64, self.max_frames)?;
        over("bytes needed", Limits::bytes_needed(header), self.max_bytes)
    }

    fn check_layer(&self, header: &Header) -> Result<(), DecodeError> {
        let needed = Limits::bytes_needed(header) + Limits::layer_bytes_needed(header);
        if needed > self.max_bytes as u64 {
            return Err(DecodeError::Limit {
                field: "bytes needed (with the position layer)",
                value: needed,
                limit: self.max_bytes as u64,
            });
        }
        Ok(())
    }
}

/// The weights as the file stores them.
#[derive(Clone, Debug)]
enum StoredWeights {
    /// Weight coding 0: N x h.
    Dense(Vec<f32>),
    /// Weight coding 1: N x K padded slots.
    Sparse {
        influences: usize,
        handles: Vec<u32>,
        values: Vec<f32>,
    },
}

/// One entry of the trailing index: a group's first frame and the offset of its `GRUP` chunk.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct IndexEntry {
    /// First frame of the group.
    pub first_frame: u32,
    /// Offset of the group's `GRUP` chunk in the file.
    pub offset: u64,
}

/// The `FEND` chunk's bytes at the end of a file: 20 bytes.
pub const TAIL_LEN: usize = chunk::FRAMING + 8;

/// The offset of the `indx` chunk, from a file's last [`TAIL_LEN`] bytes (its `FEND` chunk),
/// or `None` when the file has no index. For players that fetch byte ranges.
pub fn parse_tail(tail: &[u8], file_len: u64) -> Result<Option<u64>, DecodeError> {
    let offset = file_len.saturating_sub(TAIL_LEN as u64);
    let mut framer = Framer::at(offset);
    framer.push(tail);
    let c = framer
        .next_chunk(64)?
        .filter(|c| c.kind() == FEND)
        .ok_or_else(|| {
            DecodeError::malformed(&FEND, offset, "the file does not end with a FEND chunk")
        })?;
    let at = fend_index_offset(&c)?;
    if at.is_some_and(|x| x >= offset) {
        return Err(c.malformed("the index offset is not before FEND"));
    }
    Ok(at)
}

/// The entries of an `indx` chunk given as bytes (the whole chunk, framing included), read at
/// `offset`: for players that fetch byte ranges. Checks the entries' order (first frames
/// strictly increasing from 0, offsets increasing and before the index).
pub fn parse_index(bytes: &[u8], offset: u64) -> Result<Vec<IndexEntry>, DecodeError> {
    let mut framer = Framer::at(offset);
    framer.push(bytes);
    let c = framer
        .next_chunk(header::MAX_CHUNK)?
        .ok_or_else(|| DecodeError::Truncated {
            offset: offset + bytes.len() as u64,
            what: format!("the indx chunk at offset {offset}"),
        })?;
    if c.kind() != INDX {
        return Err(c.malformed("expected the indx chunk here"));
    }
    index_entries(&c)
}

/// Where the decoder is in the file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Stage {
    /// Before the signature.
    Start,
    /// Waiting for `HEAD`.
    Head,
    /// Reading the static chunks.
    Static,
    /// Reading groups.
    Groups,
    /// After `indx`, waiting for `FEND`.
    Index,
    /// After `FEND`.
    Done,
}

/// What a push decoder has for the caller.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Next {
    /// Frame `p` is in the buffer.
    Frame(usize),
    /// Nothing yet: the frame's group has not arrived (push more bytes).
    NeedData,
    /// Every frame has been handed out and the stream ended properly.
    End,
}

/// The push decoder (see the module documentation).
pub struct StreamDecoder {
    limits: Limits,
    framer: Framer,
    stage: Stage,
    version: (u16, u16),
    header: Option<Header>,
    rest: Option<Vec<[f32; 3]>>,
    weights: Option<StoredWeights>,
    /// The weights laid out for this CPU's skinning.
    cpu: Option<CpuWeights>,
    /// Whether to make `cpu` (else frames are skinned from the file's own layout).
    cpu_layout: bool,
    triangles: Option<Vec<[u32; 3]>>,
    /// The position layer's coding and traversal, when the file has a `PGRD`.
    layer: Option<(u8, Traversal)>,
    /// A `GRUP` waiting for its `PGRP` (files with a position layer).
    awaiting: Option<Chunk>,
    /// Whole, CRC-checked groups not yet decoded, with their `PGRP`.
    pending: VecDeque<(Chunk, Option<Chunk>)>,
    /// Matrices of the group in hand, frame-major, and its first frame.
    group: Vec<Affine>,
    group_first: usize,
    /// The positions of the group in hand (files with a position layer).
    group_positions: Option<PositionGroup>,
    /// Next frame to hand out.
    next: usize,
    /// First frame the next `GRUP` chunk must start at.
    expect_first: usize,
    /// Groups read in order from the start, for checking the index (None after a seek).
    seen: Option<Vec<IndexEntry>>,
    index_offset: Option<u64>,
    /// Offset of the first byte after the chunk that completed the rig.
    rig_end: Option<u64>,
    /// The first error, reported once the frames before it are out.
    error: Option<DecodeError>,
    scratch: Vec<Affine>,
    /// Tracks, meshes, attributes, materials and images (1.4), from the static part.
    asset: AssetReader,
}

impl Default for StreamDecoder {
    fn default() -> Self {
        StreamDecoder::new(DecoderOptions::default())
    }
}

impl StreamDecoder {
    /// A decoder for a whole file, starting at its first byte.
    pub fn new(options: DecoderOptions) -> StreamDecoder {
        StreamDecoder {
            limits: options.limits,
            framer: Framer::at(0),
            stage: Stage::Start,
            version: (0, 0),
            header: None,
            rest: None,
            weights: None,
            cpu: None,
            cpu_layout: options.weight_layout == WeightLayout::Cpu,
            triangles: None,
            layer: None,
            awaiting: None,
            pending: VecDeque::new(),
            group: Vec::new(),
            group_first: 0,
            group_positions: None,
            next: 0,
            expect_first: 0,
            seen: Some(Vec::new()),
            index_offset: None,
            rig_end: None,
            error: None,
            scratch: Vec::new(),
            asset: AssetReader::default(),
        }
    }

    /// Feeds the next bytes of the file, in pieces of any size. Chunks are taken in as soon
    /// as they are whole. An error means the stream is broken there: no further bytes are
    /// used, but every frame before the error can still be taken out.
    pub fn push(&mut self, bytes: &[u8]) -> Result<(), DecodeError> {
        if let Some(e) = &self.error {
            return Err(e.clone());
        }
        if self.stage == Stage::Done {
            if bytes.is_empty() {
                return Ok(());
            }
            let at = self.framer.offset();
            return Err(self.fail(DecodeError::malformed(
                &FEND,
                at,
                format!("{} bytes after FEND (nothing may follow it)", bytes.len()),
            )));
        }
        self.framer.push(bytes);
        match self.drain() {
            Ok(()) => Ok(()),
            Err(e) => Err(self.fail(e)),
        }
    }

    fn drain(&mut self) -> Result<(), DecodeError> {
        if self.stage == Stage::Start {
            let Some(start) = self.framer.take(12) else {
                return Ok(());
            };
            self.version = header::parse_start(&start.try_into().expect("12 bytes"))?;
            self.stage = Stage::Head;
        }
        while self.stage != Stage::Done {
            let max = self.max_chunk();
            match self.framer.next_chunk(max)? {
                Some(c) => self.take_chunk(c)?,
                None => break,
            }
        }
        if self.stage == Stage::Done && !self.framer.buffered().is_empty() {
            let n = self.framer.buffered().len();
            return Err(DecodeError::malformed(
                &FEND,
                self.framer.offset(),
                format!("{n} bytes after FEND (nothing may follow it)"),
            ));
        }
        Ok(())
    }

    /// The input has ended: a stream that stopped before `FEND` is truncated (reported after
    /// the frames before the cut).
    pub fn finish(&mut self) -> Result<(), DecodeError> {
        if let Some(e) = &self.error {
            return Err(e.clone());
        }
        if self.stage == Stage::Done {
            return Ok(());
        }
        let e = DecodeError::Truncated {
            offset: self.framer.offset() + self.framer.buffered().len() as u64,
            what: if self.stage == Stage::Start {
                "the signature".into()
            } else {
                self.framer.pending()
            },
        };
        Err(self.fail(e))
    }

    /// Records the first error; returns a copy for the caller.
    fn fail(&mut self, e: DecodeError) -> DecodeError {
        let copy = e.clone();
        if self.error.is_none() {
            self.error = Some(e);
        }
        copy
    }

    fn max_chunk(&self) -> u64 {
        (self.limits.max_bytes as u64).min(header::MAX_CHUNK)
    }

    /// Takes in one whole chunk, by the order rules of `format-spec.md` (section 3).
    pub(crate) fn take_chunk(&mut self, c: Chunk) -> Result<(), DecodeError> {
        match self.stage {
            Stage::Start => Err(c.malformed("chunk before the signature")),
            Stage::Head => {
                if c.kind() != HEAD {
                    return Err(c.malformed("the first chunk must be HEAD"));
                }
                let h = Header::parse(c.payload(), self.version, c.offset())?;
                self.limits.check(&h)?;
                self.scratch = vec![[0f32; 12]; h.handles()];
                self.header = Some(h);
                self.stage = Stage::Static;
                Ok(())
            }
            Stage::Static => self.take_static(c),
            Stage::Groups | Stage::Index => self.take_groups(c),
            Stage::Done => Err(c.malformed("a chunk after FEND")),
        }
    }

    fn header_ref(&self) -> &Header {
        self.header.as_ref().expect("header read")
    }

    fn take_static(&mut self, c: Chunk) -> Result<(), DecodeError> {
        let h = self.header_ref().clone();
        let (n, handles, t) = (h.vertices(), h.handles(), h.triangles());
        match c.kind() {
            TRIC | TOPO => {
                if t == 0 {
                    return Err(c.malformed("a topology chunk, but HEAD declares no triangles"));
                }
                if self.triangles.is_some() {
                    return Err(c.malformed("a second topology chunk"));
                }
                if self.rest.is_some() || self.weights.is_some() {
                    return Err(c.malformed("the topology must come before REST and WGHT"));
                }
                self.triangles = Some(if c.kind() == TRIC {
                    triangles::decode(&c, t, n)?
                } else {
                    triangles::decode_topo(&c, t, n)?
                });
            }
            PGRD => {
                if self.version < (1, 2) {
                    return Err(c.malformed(format!(
                        "a position layer in a file marked {}.{} (layers are 1.2)",
                        self.version.0, self.version.1
                    )));
                }
                if self.layer.is_some() {
                    return Err(c.malformed("a second PGRD chunk"));
                }
                if self.rest.is_some() || self.weights.is_some() {
                    return Err(c.malformed("PGRD must come before REST and WGHT"));
                }
                if t > 0 && self.triangles.is_none() {
                    return Err(c.malformed(format!(
                        "HEAD declares {t} triangles, but no topology chunk precedes PGRD"
                    )));
                }
                let (coding, segments) = positions::parse_layer(&c, h.version().1, n)?;
                self.limits.check_layer(&h)?;
                self.layer = Some((
                    coding,
                    Traversal::in_segments(n, self.triangles.as_deref().unwrap_or(&[]), segments),
                ));
            }
            REST | WGHT => {
                if t > 0 && self.triangles.is_none() {
                    return Err(c.malformed(format!(
                        "HEAD declares {t} triangles, but no topology chunk precedes {}",
                        c.name()
                    )));
                }
                if c.kind() == REST {
                    if self.rest.is_some() {
                        return Err(c.malformed("a second REST chunk"));
                    }
                    self.rest = Some(match h.codings().rest {
                        RestCoding::F32 => rest::decode_f32(&c, n)?,
                        RestCoding::Grid => {
                            let r = rest::QuantisedRest::decode(&c, n)?.dequantise();
                            if r.iter().flatten().any(|x| !x.is_finite()) {
                                return Err(c.malformed("a rest position o + s * q overflows f32"));
                            }
                            r
                        }
                    });
                } else {
                    if self.weights.is_some() {
                        return Err(c.malformed("a second WGHT chunk"));
                    }
                    self.weights = Some(match h.codings().weights {
                        WeightCoding::DenseF32 => {
                            StoredWeights::Dense(weights::decode_dense(&c, n, handles)?)
                        }
                        coding @ (WeightCoding::SparseQuantised
                        | WeightCoding::SparseQuantisedFine) => {
                            let (influences, idx, values) =
                                weights::QuantisedWeights::decode(&c, coding, n, handles)?
                                    .into_dequantised();
                            StoredWeights::Sparse {
                                influences,
                                handles: idx,
                                values,
                            }
                        }
                    });
                }
                if self.rest.is_some() && self.weights.is_some() {
                    self.prepare_cpu();
                    self.rig_end = Some(c.offset() + (chunk::FRAMING + c.payload().len()) as u64);
                    self.stage = Stage::Groups;
                }
            }
            _ if self.asset.take(&c, self.version, h.frames(), t)? => {}
            _ => self.other(&c)?,
        }
        Ok(())
    }

    /// Lays the weights out for the CPU's skinning (dense panels or sparse slots, whichever
    /// is faster here; identical results either way).
    fn prepare_cpu(&mut self) {
        if !self.cpu_layout {
            return;
        }
        let (n, h) = (self.header_ref().vertices(), self.header_ref().handles());
        let weights = self.weights().unwrap_or(Weights::Dense(&[]));
        self.cpu = CpuWeights::new(weights, n, h).ok();
    }

    fn take_groups(&mut self, c: Chunk) -> Result<(), DecodeError> {
        let (p, g) = (
            self.header_ref().frames(),
            self.header_ref().frames_per_group(),
        );
        match c.kind() {
            _ if self.awaiting.is_some() && c.kind() != PGRP => {
                let g = self.awaiting.as_ref().expect("checked");
                return Err(c.malformed(format!(
                    "the GRUP at offset {} must be followed by its PGRP",
                    g.offset()
                )));
            }
            PGRP => {
                let Some(g) = self.awaiting.take() else {
                    return Err(c.malformed(if self.layer.is_none() {
                        "PGRP in a file without PGRD"
                    } else {
                        "PGRP not right after its GRUP"
                    }));
                };
                let (first, count) = group_range(&c)?;
                let expected = group_range(&g)?;
                if (first, count) != expected {
                    return Err(c.malformed(format!(
                        "positions of frames {first}..{}, but its GRUP holds {}..{}",
                        first + count,
                        expected.0,
                        expected.0 + expected.1
                    )));
                }
                self.pending.push_back((g, Some(c)));
            }
            GRUP => {
                if self.stage == Stage::Index {
                    return Err(c.malformed("a group after the index"));
                }
                let (first, count) = group_range(&c)?;
                if count == 0 || count > g || first + count > p {
                    return Err(c.malformed(format!("group of {count} frames from frame {first}")));
                }
                if first != self.expect_first {
                    return Err(c.malformed(format!(
                        "group starts at frame {first}, expected {}",
                        self.expect_first
                    )));
                }
                if let Some(t) = self
                    .asset
                    .asset
                    .tracks()
                    .iter()
                    .find(|t| first < t.first() && t.first() < first + count)
                {
                    return Err(c.malformed(format!(
                        "group of frames {first}..{} crosses the start of track {:?} at frame {}",
                        first + count,
                        t.name(),
                        t.first()
                    )));
                }
                self.expect_first = first + count;
                if let Some(seen) = &mut self.seen {
                    seen.push(IndexEntry {
                        first_frame: first as u32,
                        offset: c.offset(),
                    });
                }
                if self.layer.is_some() {
                    self.awaiting = Some(c);
                } else {
                    self.pending.push_back((c, None));
                }
            }
            INDX => {
                if self.stage == Stage::Index {
                    return Err(c.malformed("a second indx chunk"));
                }
                if self.expect_first < p {
                    return Err(c.malformed(format!(
                        "the index comes after frame {} of {p}",
                        self.expect_first
                    )));
                }
                let entries = index_entries(&c)?;
                if let Some(seen) = &self.seen
                    && &entries != seen
                {
                    return Err(c.malformed("the index does not list the file's groups"));
                }
                self.index_offset = Some(c.offset());
                self.stage = Stage::Index;
            }
            FEND => {
                if self.expect_first < p {
                    return Err(c.malformed(format!(
                        "the stream ends after frame {} of {p}",
                        self.expect_first
                    )));
                }
                let at = fend_index_offset(&c)?;
                if self.seen.is_some() && at != self.index_offset {
                    return Err(c.malformed(match (at, self.index_offset) {
                        (Some(x), Some(y)) => {
                            format!("index offset {x}, but the indx chunk is at {y}")
                        }
                        (Some(x), None) => {
                            format!("index offset {x}, but the file has no indx chunk")
                        }
                        _ => "index offset 0, but the file has an indx chunk".to_string(),
                    }));
                }
                self.stage = Stage::Done;
            }
            _ => self.other(&c)?,
        }
        Ok(())
    }

    /// Skips an ancillary chunk; refuses a misplaced known chunk or an unknown critical one.
    fn other(&self, c: &Chunk) -> Result<(), DecodeError> {
        if [
            HEAD, REST, WGHT, GRUP, FEND, INDX, TRIC, TOPO, PGRD, PGRP, TRAK, MESH, ATTR, MATL,
            IMAG,
        ]
        .contains(&c.kind())
        {
            Err(c.malformed("chunk out of order"))
        } else if c.is_critical() {
            Err(DecodeError::UnknownCritical {
                chunk: c.name(),
                offset: c.offset(),
            })
        } else {
            Ok(())
        }
    }

    /// The header, once read.
    pub fn header(&self) -> Option<&Header> {
        self.header.as_ref()
    }

    /// True once the rest pose and the weights (and the triangles) are in.
    pub fn has_rig(&self) -> bool {
        self.rest.is_some() && self.weights.is_some()
    }

    /// Rest positions (N), once in ([`StreamDecoder::has_rig`]).
    pub fn rest(&self) -> Option<&[[f32; 3]]> {
        self.rest.as_deref()
    }

    /// The weights in the file's own layout, once in: dense N x h for weight coding 0, K
    /// (handle, weight) slots per vertex for weight coding 1.
    pub fn weights(&self) -> Option<Weights<'_>> {
        Some(match self.weights.as_ref()? {
            StoredWeights::Dense(w) => Weights::Dense(w),
            StoredWeights::Sparse {
                influences,
                handles,
                values,
            } => Weights::Sparse {
                influences: *influences,
                handles,
                values,
            },
        })
    }

    /// Triangles, when the file carries them.
    pub fn triangles(&self) -> Option<&[[u32; 3]]> {
        self.triangles.as_deref()
    }

    /// Tracks, meshes, attributes, materials and images (1.4): complete once the rig is in
    /// ([`StreamDecoder::has_rig`]); empty for older files.
    pub fn asset(&self) -> &Asset {
        &self.asset.asset
    }

    /// True when the file has a position layer (`PGRD`, known once the rig is in): its frames
    /// ([`StreamDecoder::next_frame`]) are then the layer's positions, and the rig (with
    /// [`StreamDecoder::next_matrices`]) is the approximation the layer was predicted from.
    pub fn has_position_layer(&self) -> bool {
        self.layer.is_some()
    }

    /// Index of the frame the next call hands out.
    pub fn next_frame_index(&self) -> usize {
        self.next
    }

    /// The file offset right after the rig's chunks: the bytes `0..rig_end` are all a second
    /// decoder needs before a group fetched on its own ([`StreamDecoder::seek_to_group`]).
    pub fn rig_end(&self) -> Option<u64> {
        self.rig_end
    }

    /// Skins any h matrices (a frame's, or ones a player interpolated) with the rig, as
    /// [`StreamDecoder::next_frame`] skins a frame's.
    pub fn skin(&self, matrices: &[Affine], positions: &mut [[f32; 3]]) -> Result<(), DecodeError> {
        if !self.has_rig() {
            return Err(DecodeError::Usage(UsageError::BufferLength {
                what: "matrices (the rig is not in yet)",
                expected: 0,
                found: matrices.len(),
            }));
        }
        let (n, h) = (self.header_ref().vertices(), self.header_ref().handles());
        if matrices.len() != h {
            return Err(DecodeError::Usage(UsageError::BufferLength {
                what: "matrices",
                expected: h,
                found: matrices.len(),
            }));
        }
        if positions.len() != n {
            return Err(DecodeError::Usage(UsageError::BufferLength {
                what: "positions",
                expected: n,
                found: positions.len(),
            }));
        }
        // The lengths are checked above, so the layout's own check cannot fail.
        // Before the rig is in, the empty rest pose fails the length check below.
        let rest = self.rest().unwrap_or(&[]);
        match &self.cpu {
            Some(cpu) => cpu.skin(rest, matrices, positions),
            None => skin(
                rest,
                self.weights().unwrap_or(Weights::Dense(&[])),
                matrices,
                positions,
            ),
        }
        .map_err(|_| {
            DecodeError::Usage(UsageError::BufferLength {
                what: "positions",
                expected: n,
                found: positions.len(),
            })
        })
    }

    /// Bytes taken in so far (the offset of the next byte expected).
    pub fn offset(&self) -> u64 {
        self.framer.offset() + self.framer.buffered().len() as u64
    }

    /// The groups read so far in file order (first frame, offset of the `GRUP` chunk).
    pub fn groups_seen(&self) -> &[IndexEntry] {
        self.seen.as_deref().unwrap_or(&[])
    }

    /// Copies the next frame's h matrices (12 f32 each, row-major 3x4) into `matrices`.
    pub fn next_matrices(&mut self, matrices: &mut [Affine]) -> Result<Next, DecodeError> {
        let Some(header) = &self.header else {
            return match &self.error {
                Some(e) => Err(e.clone()),
                None => Ok(Next::NeedData),
            };
        };
        let (h, p) = (header.handles(), header.frames());
        if matrices.len() != h {
            return Err(DecodeError::Usage(UsageError::BufferLength {
                what: "matrices",
                expected: h,
                found: matrices.len(),
            }));
        }
        if self.next >= p {
            return match (&self.error, self.stage) {
                (Some(e), _) => Err(e.clone()),
                (None, Stage::Done) => Ok(Next::End),
                (None, _) => Ok(Next::NeedData),
            };
        }
        loop {
            let in_hand = self.next >= self.group_first
                && (self.next - self.group_first) * h < self.group.len();
            if in_hand {
                let k = (self.next - self.group_first) * h;
                matrices.copy_from_slice(&self.group[k..k + h]);
                self.next += 1;
                return Ok(Next::Frame(self.next - 1));
            }
            let Some((c, layer)) = self.pending.pop_front() else {
                return match &self.error {
                    Some(e) => Err(e.clone()),
                    None => Ok(Next::NeedData),
                };
            };
            let (first, count) = group_range(&c)?;
            // The group before is done with: its grid points' memory takes the next ones.
            let buffer = self
                .group_positions
                .take()
                .map(PositionGroup::into_buffer)
                .unwrap_or_default();
            let decoded = match self.header_ref().codings().matrices {
                MatrixCoding::F32 => matrices::decode_f32_group(&c, h, count),
                MatrixCoding::Quantised => matrices::decode_quantised_group(&c, h, count),
            }
            .and_then(|m| {
                let positions = match &layer {
                    Some(l) => Some(self.decode_positions(l, &m, count, buffer)?),
                    None => None,
                };
                Ok((m, positions))
            });
            match decoded {
                Ok((m, positions)) => {
                    self.group = m;
                    self.group_first = first;
                    self.group_positions = positions;
                }
                Err(e) => {
                    // This group is the first broken part: later chunks are dropped.
                    self.pending.clear();
                    self.error = Some(e.clone());
                    return Err(e);
                }
            }
        }
    }

    /// Decodes a group's `PGRP` with its matrices `m` (the rig anchors skin them).
    fn decode_positions(
        &self,
        c: &Chunk,
        m: &[Affine],
        count: usize,
        buffer: Vec<[i32; 3]>,
    ) -> Result<PositionGroup, DecodeError> {
        let h = self.header_ref().handles();
        let (coding, traversal) = self.layer.as_ref().expect("a layer");
        let mut rig = |k: usize, out: &mut [[f32; 3]]| -> Result<(), DecodeError> {
            self.skin(&m[k * h..(k + 1) * h], out)
        };
        PositionGroup::decode(c, *coding, count, traversal, &mut rig, buffer)
    }

    /// The next frame's positions into `positions` (N): the rig skinned with the frame's
    /// matrices, or, in a file with a position layer, the layer's positions.
    pub fn next_frame(&mut self, positions: &mut [[f32; 3]]) -> Result<Next, DecodeError> {
        if let Some(h) = &self.header
            && positions.len() != h.vertices()
        {
            return Err(DecodeError::Usage(UsageError::BufferLength {
                what: "positions",
                expected: h.vertices(),
                found: positions.len(),
            }));
        }
        let mut matrices = std::mem::take(&mut self.scratch);
        let next = self.next_matrices(&mut matrices);
        if let (Ok(Next::Frame(p)), Some(layer)) = (&next, &self.group_positions) {
            layer.frame(p - self.group_first, positions);
        } else if let Ok(Next::Frame(_)) = next {
            // A frame comes after the rig.
            let rest = self.rest().unwrap_or(&[]);
            let skinned = match &self.cpu {
                Some(cpu) => cpu.skin(rest, &matrices, positions),
                None => skin(
                    rest,
                    self.weights().unwrap_or(Weights::Dense(&[])),
                    &matrices,
                    positions,
                ),
            };
            debug_assert!(skinned.is_ok(), "the decoder's own buffers agree");
        }
        self.scratch = matrices;
        next
    }

    /// Makes the bytes pushed from now on start at `entry`'s group (a player that fetched
    /// the index and then a byte range), and `frame` (in that group) the next one handed out.
    /// Clears what was pending and any error; the index is no longer checked against the
    /// groups read.
    pub fn seek_to_group(&mut self, entry: IndexEntry, frame: usize) -> Result<(), DecodeError> {
        if !self.has_rig() {
            return Err(DecodeError::Usage(UsageError::Seek {
                frame,
                reason: "the rig has not been read yet".into(),
            }));
        }
        let p = self.header_ref().frames();
        if frame >= p || (frame as u64) < entry.first_frame as u64 {
            return Err(DecodeError::Usage(UsageError::Seek {
                frame,
                reason: format!(
                    "not in the group from frame {} of {p} frames",
                    entry.first_frame
                ),
            }));
        }
        self.framer = Framer::at(entry.offset);
        self.stage = Stage::Groups;
        self.pending.clear();
        self.awaiting = None;
        self.group.clear();
        self.group_positions = None;
        self.group_first = entry.first_frame as usize;
        self.expect_first = entry.first_frame as usize;
        self.next = frame;
        self.seen = None;
        self.index_offset = None;
        self.error = None;
        Ok(())
    }
}

/// The pull decoder: reads a `.fsk` stream from a reader, chunk by chunk, exactly as far as
/// the frames asked for need (see the module documentation).
pub struct Decoder<R> {
    reader: R,
    offset: u64,
    core: StreamDecoder,
    /// Offset of the first chunk after the static ones.
    after_static: u64,
    /// The group table for seeking, read once: each group and the frame after its last.
    table: Option<Vec<(IndexEntry, usize)>>,
}

impl<R: Read> Decoder<R> {
    /// Reads the signature, version, header and static chunks, with the default
    /// [`DecoderOptions`].
    pub fn new(reader: R) -> Result<Decoder<R>, DecodeError> {
        Decoder::with_options(reader, DecoderOptions::default())
    }

    /// As [`Decoder::new`], with the caller's options (limits, weight layout).
    pub fn with_options(reader: R, options: DecoderOptions) -> Result<Decoder<R>, DecodeError> {
        Decoder::open(reader, StreamDecoder::new(options))
    }

    /// Reads the start and the static chunks into `core`.
    fn open(mut reader: R, mut core: StreamDecoder) -> Result<Decoder<R>, DecodeError> {
        let mut offset = 0;
        let mut start = [0u8; 12];
        chunk::read_exact_at(&mut reader, &mut start, &mut offset, &|| {
            "the signature".into()
        })?;
        core.version = header::parse_start(&start)?;
        core.stage = Stage::Head;
        core.framer = Framer::at(12);
        while !core.has_rig() {
            let c = chunk::read_chunk(&mut reader, &mut offset, core.max_chunk())?;
            core.take_chunk(c)?;
        }
        core.framer = Framer::at(offset);
        Ok(Decoder {
            reader,
            offset,
            core,
            after_static: offset,
            table: None,
        })
    }

    /// Reads the next chunk into the core; a read error becomes the core's error.
    fn read_more(&mut self) {
        let max = self.core.max_chunk();
        let result = chunk::read_chunk(&mut self.reader, &mut self.offset, max)
            .and_then(|c| self.core.take_chunk(c))
            .and_then(|()| {
                if self.core.stage == Stage::Done {
                    // Nothing may follow FEND.
                    let mut byte = [0u8; 1];
                    match self.reader.read(&mut byte) {
                        Ok(0) => Ok(()),
                        Ok(_) => Err(DecodeError::malformed(
                            &FEND,
                            self.offset,
                            "bytes after FEND (nothing may follow it)",
                        )),
                        Err(source) => Err(DecodeError::Io {
                            offset: self.offset,
                            error: source.into(),
                        }),
                    }
                } else {
                    Ok(())
                }
            });
        self.core.framer = Framer::at(self.offset);
        if let Err(e) = result {
            self.core.fail(e);
        }
    }

    /// The header.
    pub fn header(&self) -> &Header {
        self.core.header_ref()
    }

    /// Rest positions (N).
    pub fn rest(&self) -> &[[f32; 3]] {
        // Opening reads the rig: it is in.
        self.core.rest().unwrap_or(&[])
    }

    /// The weights in the file's own layout (see [`StreamDecoder::weights`]).
    pub fn weights(&self) -> Weights<'_> {
        // Opening reads the rig: it is in.
        self.core.weights().unwrap_or(Weights::Dense(&[]))
    }

    /// Tracks, meshes, attributes, materials and images (1.4; empty for older files).
    pub fn asset(&self) -> &Asset {
        self.core.asset()
    }

    /// Triangles, when the file carries them.
    pub fn triangles(&self) -> Option<&[[u32; 3]]> {
        self.core.triangles()
    }

    /// True when the file has a position layer (see [`StreamDecoder::has_position_layer`]): the
    /// frames are then the layer's positions, not the rig's skinning.
    pub fn has_position_layer(&self) -> bool {
        self.core.has_position_layer()
    }

    /// Index of the frame the next call hands out.
    pub fn next_frame_index(&self) -> usize {
        self.core.next_frame_index()
    }

    /// Copies the next frame's h matrices into `matrices` and returns its index, or `None`
    /// after the last frame of a well-ended stream.
    pub fn next_matrices(&mut self, matrices: &mut [Affine]) -> Result<Option<usize>, DecodeError> {
        loop {
            match self.core.next_matrices(matrices)? {
                Next::Frame(p) => return Ok(Some(p)),
                Next::End => return Ok(None),
                Next::NeedData => self.read_more(),
            }
        }
    }

    /// Skins the next frame into `positions` (N) and returns its index, or `None` after the
    /// last frame of a well-ended stream.
    pub fn next_frame(&mut self, positions: &mut [[f32; 3]]) -> Result<Option<usize>, DecodeError> {
        loop {
            match self.core.next_frame(positions)? {
                Next::Frame(p) => return Ok(Some(p)),
                Next::End => return Ok(None),
                Next::NeedData => self.read_more(),
            }
        }
    }
}

impl<R: Read + Seek> Decoder<R> {
    /// Makes `frame` the next frame handed out, through the trailing index (read once) or,
    /// in a file without a usable one, by scanning the chunk headers after the rig. A seek
    /// that fails leaves the decoder as it was.
    pub fn seek(&mut self, frame: usize) -> Result<(), DecodeError> {
        let p = self.core.header_ref().frames();
        if frame >= p {
            return Err(DecodeError::Usage(UsageError::Seek {
                frame,
                reason: format!("the file has {p} frames"),
            }));
        }
        let resume = self.offset;
        let result = self.locate(frame).and_then(|entry| {
            // The index may be stale: check that a group starting there is where it says.
            match self.group_at(entry) {
                Ok(()) => Ok(entry),
                Err(_) => {
                    self.table = Some(self.scan()?);
                    let entry = self.locate(frame)?;
                    self.group_at(entry).map(|()| entry)
                }
            }
        });
        match result {
            Ok(entry) => {
                self.reposition(entry.offset)?;
                self.core.seek_to_group(entry, frame)
            }
            Err(e) => {
                self.reposition(resume)?;
                Err(match e {
                    DecodeError::Usage(UsageError::Seek { .. }) => e,
                    other => DecodeError::Usage(UsageError::Seek {
                        frame,
                        reason: other.to_string(),
                    }),
                })
            }
        }
    }

    fn reposition(&mut self, offset: u64) -> Result<(), DecodeError> {
        self.reader
            .seek(SeekFrom::Start(offset))
            .map_err(|source| DecodeError::Io {
                offset,
                error: source.into(),
            })?;
        self.offset = offset;
        Ok(())
    }

    /// The group holding `frame`, from the table (built on first use).
    fn locate(&mut self, frame: usize) -> Result<IndexEntry, DecodeError> {
        if self.table.is_none() {
            self.table = Some(match self.read_index() {
                Ok(Some(t)) => self.with_ends(t),
                _ => self.scan()?,
            });
        }
        let table = self.table.as_ref().expect("built above");
        table
            .iter()
            .find(|(e, end)| e.first_frame as usize <= frame && frame < *end)
            .map(|(e, _)| *e)
            .ok_or_else(|| {
                DecodeError::Usage(UsageError::Seek {
                    frame,
                    reason: "no complete group of the file holds it".into(),
                })
            })
    }

    /// Index entries with the frame after each group's last (the next group's first, P for
    /// the last).
    fn with_ends(&self, entries: Vec<IndexEntry>) -> Vec<(IndexEntry, usize)> {
        let p = self.core.header_ref().frames();
        let ends: Vec<usize> = entries
            .iter()
            .skip(1)
            .map(|e| e.first_frame as usize)
            .chain([p])
            .collect();
        entries.into_iter().zip(ends).collect()
    }

    /// The file's length (the reader's end).
    fn file_len(&mut self) -> Result<u64, DecodeError> {
        self.reader
            .seek(SeekFrom::End(0))
            .map_err(|error| DecodeError::Io {
                offset: 0,
                error: error.into(),
            })
    }

    /// The trailing index, or `None` when the file has none.
    fn read_index(&mut self) -> Result<Option<Vec<IndexEntry>>, DecodeError> {
        let end = self.file_len()?;
        if end < TAIL_LEN as u64 {
            return Ok(None);
        }
        self.reposition(end - TAIL_LEN as u64)?;
        let mut tail = vec![0u8; TAIL_LEN];
        chunk::read_exact_at(&mut self.reader, &mut tail, &mut self.offset, &|| {
            "FEND".into()
        })?;
        let Some(at) = parse_tail(&tail, end)? else {
            return Ok(None);
        };
        self.reposition(at)?;
        let c = chunk::read_chunk(&mut self.reader, &mut self.offset, header::MAX_CHUNK)?;
        if c.kind() != INDX {
            return Err(c.malformed("FEND does not point at the indx chunk"));
        }
        index_entries(&c).map(Some)
    }

    /// The groups found by reading chunk headers from the end of the rig onwards (payloads
    /// skipped); stops at `FEND` or wherever the file stops making sense.
    fn scan(&mut self) -> Result<Vec<(IndexEntry, usize)>, DecodeError> {
        let end = self.file_len()?;
        self.reposition(self.after_static)?;
        let mut table = Vec::new();
        loop {
            let at = self.offset;
            match chunk::peek_chunk(&mut self.reader, &mut self.offset, 8, header::MAX_CHUNK) {
                // A chunk that runs past the end of the file is not there.
                Ok((_, len, _)) if at + (chunk::FRAMING + len) as u64 > end => break,
                Ok((kind, _, first)) if kind == GRUP && first.len() == 8 => {
                    let field = |k: usize| {
                        u32::from_le_bytes(first[4 * k..4 * k + 4].try_into().expect("4 bytes"))
                    };
                    let (start, count) = (field(0), field(1));
                    table.push((
                        IndexEntry {
                            first_frame: start,
                            offset: at,
                        },
                        start as usize + count as usize,
                    ));
                }
                Ok((kind, _, _)) if kind == FEND => break,
                Ok(_) => {}
                Err(_) => break,
            }
        }
        if table.is_empty() {
            return Err(DecodeError::Usage(UsageError::Seek {
                frame: 0,
                reason: "no group found".into(),
            }));
        }
        Ok(table)
    }

    /// Checks that a `GRUP` chunk starting at `entry.first_frame` is at `entry.offset`.
    fn group_at(&mut self, entry: IndexEntry) -> Result<(), DecodeError> {
        self.reposition(entry.offset)?;
        let (kind, _, first) =
            chunk::peek_chunk(&mut self.reader, &mut self.offset, 8, header::MAX_CHUNK)?;
        let ok = kind == GRUP
            && first.len() == 8
            && u32::from_le_bytes(first[..4].try_into().expect("4 bytes")) == entry.first_frame;
        if ok {
            Ok(())
        } else {
            Err(DecodeError::Usage(UsageError::Seek {
                frame: entry.first_frame as usize,
                reason: format!(
                    "no group from frame {} at offset {}",
                    entry.first_frame, entry.offset
                ),
            }))
        }
    }
}
