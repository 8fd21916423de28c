//! The `.fsk` container (see `format-spec.md`, the normative description): signature and
//! version, then CRC-checked chunks `HEAD`, `topo`, `REST`, `WGHT`, `GRUP`..., `indx`, `FEND`.
//!
//! This module writes containers and reads chunks; it knows nothing of skinning (see
//! [`crate::decoder`]) and nothing of the fit.

use std::io::{Read, Seek, SeekFrom, Write};

use crate::animation::Timing;
use crate::rig::Rig;
use crate::skinning::Affine;

/// The 8 signature bytes.
pub const SIGNATURE: [u8; 8] = [0x89, b'F', b'S', b'K', 0x0D, 0x0A, 0x1A, 0x0A];
/// Major version written and read.
pub const MAJOR: u16 = 1;
/// Minor version written: 1.1 adds the quantised codings and the `tric` topology chunk.
pub const MINOR: u16 = 1;

/// Header chunk.
pub const HEAD: [u8; 4] = *b"HEAD";
/// Rest positions.
pub const REST: [u8; 4] = *b"REST";
/// Weights.
pub const WGHT: [u8; 4] = *b"WGHT";
/// Triangles as raw u32 (ancillary, version 1.0).
pub const TOPO: [u8; 4] = *b"topo";
/// Triangles, delta-coded (ancillary, version 1.1).
pub const TRIC: [u8; 4] = *b"tric";
/// A group of frames' handle matrices.
pub const GRUP: [u8; 4] = *b"GRUP";
/// Seek index (ancillary).
pub const INDX: [u8; 4] = *b"indx";
/// End marker.
pub const FEND: [u8; 4] = *b"FEND";

/// Largest vertex count a decoder accepts.
pub const MAX_VERTICES: u64 = 1 << 26;
/// Largest frame count.
pub const MAX_FRAMES: u64 = 1 << 24;
/// Largest handle count.
pub const MAX_HANDLES: u64 = 4096;
/// Largest `N * h`.
pub const MAX_WEIGHTS: u64 = 1 << 28;
/// Largest group size.
pub const MAX_GROUP: u64 = 4096;
/// Largest triangle count.
pub const MAX_TRIANGLES: u64 = 1 << 28;
/// Largest chunk payload.
pub const MAX_CHUNK: u64 = 1 << 30;
/// Bytes of the `HEAD` payload in version 1.0.
pub const HEAD_LEN: usize = 36;
/// Coding value: 32-bit floats (weights dense N x h, matrices and rest positions as f32).
pub const CODING_F32: u8 = 0;
/// Coding value: quantised integers (see `format-spec.md`, section 4.1).
pub const CODING_QUANTISED: u8 = 1;
/// Largest magnitude of a quantised integer: values stay exact in f32.
pub const MAX_QUANTISED: i64 = 1 << 24;
/// Largest weight precision, bits.
pub const MAX_WEIGHT_BITS: u8 = 16;

/// An error reading or writing a container; offsets are bytes from the start of the stream.
#[derive(Debug, thiserror::Error)]
pub enum ContainerError {
    /// The reader or writer failed.
    #[error("i/o error at offset {offset}: {source}")]
    Io {
        /// Where.
        offset: u64,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The stream ended early.
    #[error("truncated: the stream ends at offset {offset}, inside {what}")]
    Truncated {
        /// Where the data ended.
        offset: u64,
        /// What was being read.
        what: String,
    },
    /// Not a flatskin file.
    #[error("not a flatskin file (bad signature)")]
    NotFlatskin,
    /// A major version this decoder does not implement.
    #[error("unsupported format version {major}.{minor} (this decoder reads {MAJOR}.x)")]
    UnsupportedVersion {
        /// Major version.
        major: u16,
        /// Minor version.
        minor: u16,
    },
    /// CRC mismatch.
    #[error("CRC mismatch in chunk {chunk} at offset {offset}: the file is corrupt")]
    Crc {
        /// Chunk type.
        chunk: String,
        /// Chunk offset.
        offset: u64,
    },
    /// An unknown critical chunk.
    #[error("unknown critical chunk {chunk} at offset {offset} (written by a newer encoder?)")]
    UnknownCritical {
        /// Chunk type.
        chunk: String,
        /// Chunk offset.
        offset: u64,
    },
    /// A value beyond the decoder's limits (refused before allocating).
    #[error("{field} = {value} exceeds the limit {limit}")]
    Limit {
        /// Field.
        field: &'static str,
        /// Value.
        value: u64,
        /// Limit.
        limit: u64,
    },
    /// A chunk whose content is inconsistent.
    #[error("malformed chunk {chunk} at offset {offset}: {reason}")]
    Malformed {
        /// Chunk type.
        chunk: String,
        /// Chunk offset.
        offset: u64,
        /// What is wrong.
        reason: String,
    },
}

fn name(t: &[u8; 4]) -> String {
    t.iter()
        .map(|&b| if b.is_ascii_graphic() { b as char } else { '?' })
        .collect()
}

fn limit(field: &'static str, value: u64, min: u64, max: u64) -> Result<u64, ContainerError> {
    if value < min || value > max {
        Err(ContainerError::Limit {
            field,
            value,
            limit: max,
        })
    } else {
        Ok(value)
    }
}

/// The `HEAD` chunk.
#[derive(Clone, Debug, PartialEq)]
pub struct Header {
    /// Format version (major, minor) of the file.
    pub version: (u16, u16),
    /// N.
    pub vertices: usize,
    /// P.
    pub frames: usize,
    /// h.
    pub handles: usize,
    /// Frames per group G.
    pub frames_per_group: usize,
    /// Triangles T (0: no topology).
    pub triangles: usize,
    /// Frame timing (start frame, sample rate, fps).
    pub timing: Timing,
    /// How weights, matrices and rest positions are coded.
    pub codings: Codings,
}

/// The coding of each part of the rig (`HEAD` bytes 32..35): [`CODING_F32`] or
/// [`CODING_QUANTISED`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Codings {
    /// Weights: dense f32 or sparse quantised.
    pub weights: u8,
    /// Handle matrices: f32 or quantised with temporal prediction.
    pub matrices: u8,
    /// Rest positions: f32 or quantised on a grid.
    pub rest: u8,
}

impl Header {
    fn to_bytes(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(HEAD_LEN);
        for v in [
            self.vertices,
            self.frames,
            self.handles,
            self.frames_per_group,
            self.triangles,
        ] {
            b.extend((v as u32).to_le_bytes());
        }
        for v in [
            self.timing.start_frame,
            self.timing.sample_rate,
            self.timing.fps,
        ] {
            b.extend(v.to_le_bytes());
        }
        let c = &self.codings;
        b.extend([c.weights, c.matrices, c.rest, 0]);
        b
    }

    fn parse(payload: &[u8], version: (u16, u16), offset: u64) -> Result<Header, ContainerError> {
        let bad = |reason: &str| ContainerError::Malformed {
            chunk: "HEAD".into(),
            offset,
            reason: reason.into(),
        };
        if payload.len() < HEAD_LEN {
            return Err(bad("shorter than 36 bytes"));
        }
        let u = |k: usize| u32::from_le_bytes(payload[4 * k..4 * k + 4].try_into().unwrap()) as u64;
        let f = |k: usize| f32::from_le_bytes(payload[4 * k..4 * k + 4].try_into().unwrap());
        let n = limit("vertices", u(0), 1, MAX_VERTICES)?;
        let p = limit("frames", u(1), 1, MAX_FRAMES)?;
        let h = limit("handles", u(2), 1, MAX_HANDLES)?;
        limit("vertices x handles", n * h, 1, MAX_WEIGHTS)?;
        let g = limit("frames per group", u(3), 1, MAX_GROUP)?;
        let t = limit("triangles", u(4), 0, MAX_TRIANGLES)?;
        let timing = Timing {
            start_frame: f(5),
            sample_rate: f(6),
            fps: f(7),
            frame_times: None,
        };
        if !(timing.start_frame.is_finite()
            && timing.sample_rate.is_finite()
            && timing.fps.is_finite())
        {
            return Err(bad("non-finite timing"));
        }
        if payload[32..35].iter().any(|&c| c > CODING_QUANTISED) {
            return Err(bad(&format!(
                "unknown coding (weights {}, matrices {}, rest {})",
                payload[32], payload[33], payload[34]
            )));
        }
        let codings = Codings {
            weights: payload[32],
            matrices: payload[33],
            rest: payload[34],
        };
        Ok(Header {
            version,
            vertices: n as usize,
            frames: p as usize,
            handles: h as usize,
            frames_per_group: g as usize,
            triangles: t as usize,
            timing,
            codings,
        })
    }
}

/// Options of the encoder.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EncodeOptions {
    /// Frames per `GRUP` chunk (each group is decodable on its own).
    pub frames_per_group: usize,
    /// zstd level.
    pub zstd_level: i32,
}

impl Default for EncodeOptions {
    fn default() -> Self {
        EncodeOptions {
            frames_per_group: 16,
            zstd_level: 9,
        }
    }
}

struct CountingWriter<W: Write> {
    inner: W,
    written: u64,
}

impl<W: Write> CountingWriter<W> {
    fn chunk(&mut self, kind: &[u8; 4], payload: &[u8]) -> Result<u64, ContainerError> {
        let offset = self.written;
        let mut crc = crc32fast::Hasher::new();
        crc.update(kind);
        crc.update(payload);
        let len = u32::try_from(payload.len())
            .ok()
            .filter(|&l| l as u64 <= MAX_CHUNK)
            .ok_or(ContainerError::Limit {
                field: "chunk length",
                value: payload.len() as u64,
                limit: MAX_CHUNK,
            })?;
        self.bytes(kind)?;
        self.bytes(&len.to_le_bytes())?;
        self.bytes(payload)?;
        self.bytes(&crc.finalize().to_le_bytes())?;
        Ok(offset)
    }

    fn bytes(&mut self, b: &[u8]) -> Result<(), ContainerError> {
        self.inner
            .write_all(b)
            .map_err(|source| ContainerError::Io {
                offset: self.written,
                source,
            })?;
        self.written += b.len() as u64;
        Ok(())
    }
}

fn f32_bytes(values: impl Iterator<Item = f32>) -> Vec<u8> {
    values.flat_map(f32::to_le_bytes).collect()
}

fn compress(raw: &[u8], level: i32, offset: u64) -> Result<Vec<u8>, ContainerError> {
    zstd::bulk::compress(raw, level).map_err(|source| ContainerError::Io { offset, source })
}

/// Quantised rest positions: `r_i = origin + step * q_i` (per axis, computed in f32).
#[derive(Clone, Debug, PartialEq)]
pub struct QuantisedRest {
    /// Grid origin.
    pub origin: [f32; 3],
    /// Grid step (> 0).
    pub step: f32,
    /// Grid coordinates of every vertex, `|q| <= 2^24`.
    pub q: Vec<[i32; 3]>,
}

impl QuantisedRest {
    /// The rest positions a decoder reconstructs.
    pub fn dequantise(&self) -> Vec<[f32; 3]> {
        self.q
            .iter()
            .map(|q| std::array::from_fn(|a| self.origin[a] + self.step * q[a] as f32))
            .collect()
    }
}

/// Sparse quantised weights: vertex i has `counts[i]` influences, on strictly increasing
/// handles, with integer weights `q >= 1` that sum to `2^bits`; `w = q / 2^bits` (exact in
/// f32, so the dequantised weights of a vertex sum exactly to 1).
#[derive(Clone, Debug, PartialEq)]
pub struct QuantisedWeights {
    /// Precision: weights are multiples of `2^-bits`, 1 ..= 16.
    pub bits: u8,
    /// Influences per vertex, 1 ..= 255.
    pub counts: Vec<u8>,
    /// Handles of all influences, vertex after vertex.
    pub handles: Vec<u32>,
    /// Integer weights of all influences, vertex after vertex.
    pub q: Vec<u32>,
    /// The earlier vertex each vertex's weights are predicted from (`parents[i] < i`; vertex 0
    /// has none and its entry is ignored). An encoder picks similar neighbours; the previous
    /// vertex is always valid.
    pub parents: Vec<u32>,
}

impl QuantisedWeights {
    /// K, the largest number of influences of a vertex.
    pub fn influences(&self) -> usize {
        self.counts.iter().copied().max().unwrap_or(0) as usize
    }

    /// The padded N x K layout the skinning routine takes: (K, handles, weights), unused slots
    /// pointing at handle 0 with weight 0.
    pub fn dequantise(&self) -> (usize, Vec<u32>, Vec<f32>) {
        let k = self.influences();
        let n = self.counts.len();
        let scale = 1.0 / (1u32 << self.bits) as f32;
        let mut handles = vec![0u32; n * k];
        let mut values = vec![0f32; n * k];
        let mut s = 0;
        for (i, &c) in self.counts.iter().enumerate() {
            for slot in 0..c as usize {
                handles[i * k + slot] = self.handles[s];
                values[i * k + slot] = self.q[s] as f32 * scale;
                s += 1;
            }
        }
        (k, handles, values)
    }
}

/// Quantised handle matrices: element e of a matrix is `q * steps[0]` in the linear part
/// (columns 0..3) and `q * steps[1]` in the translation (column 3).
#[derive(Clone, Debug, PartialEq)]
pub struct QuantisedMatrices {
    /// Steps of the linear part and of the translation (> 0).
    pub steps: [f32; 2],
    /// Integer matrices, frame-major (`q[p * h + j]`), `|q| <= 2^24`.
    pub q: Vec<[i32; 12]>,
}

/// The step of matrix element `e` (row-major 3x4).
#[inline]
pub fn matrix_step(steps: [f32; 2], e: usize) -> f32 {
    if e % 4 == 3 { steps[1] } else { steps[0] }
}

impl QuantisedMatrices {
    /// The matrices a decoder reconstructs.
    pub fn dequantise(&self) -> Vec<Affine> {
        self.q
            .iter()
            .map(|q| std::array::from_fn(|e| q[e] as f32 * matrix_step(self.steps, e)))
            .collect()
    }
}

/// The rest pose of a quantised rig: on a grid (rest coding 1) or as f32 (coding 0).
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
            RestData::Grid(g) => g.q.len(),
            RestData::Float(f) => f.len(),
        }
    }

    /// True without vertices.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A rig in quantised form, as a quantised container stores it.
#[derive(Clone, Debug, PartialEq)]
pub struct QuantisedRig {
    /// h.
    pub handles: usize,
    /// Rest positions.
    pub rest: RestData,
    /// Weights.
    pub weights: QuantisedWeights,
    /// Matrices.
    pub matrices: QuantisedMatrices,
}

impl QuantisedRig {
    /// N.
    pub fn vertices(&self) -> usize {
        self.rest.len()
    }

    /// P.
    pub fn frames(&self) -> usize {
        self.matrices.q.len() / self.handles.max(1)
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

/// Appends `v` as an unsigned LEB128 varint (7 bits a byte, low first).
pub fn put_varint(out: &mut Vec<u8>, mut v: u32) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// Zigzag map of a signed value to an unsigned one: 0, -1, 1, -2 -> 0, 1, 2, 3.
#[inline]
pub fn zigzag(v: i32) -> u32 {
    ((v << 1) ^ (v >> 31)) as u32
}

/// Inverse of [`zigzag`].
#[inline]
pub fn unzigzag(u: u32) -> i32 {
    ((u >> 1) as i32) ^ -((u & 1) as i32)
}

/// Reads varints from a byte slice, refusing overlong or truncated ones.
pub struct VarintReader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> VarintReader<'a> {
    /// Reads from the start of `bytes`.
    pub fn new(bytes: &'a [u8]) -> Self {
        VarintReader { bytes, at: 0 }
    }

    /// The next unsigned varint (at most 5 bytes, at most `u32::MAX`).
    pub fn next_unsigned(&mut self) -> Result<u32, &'static str> {
        let mut v: u64 = 0;
        for k in 0..5 {
            let b = *self
                .bytes
                .get(self.at)
                .ok_or("the integer stream ends early")?;
            self.at += 1;
            v |= ((b & 0x7F) as u64) << (7 * k);
            if b & 0x80 == 0 {
                return u32::try_from(v).map_err(|_| "an integer exceeds 32 bits");
            }
        }
        Err("an integer is longer than 5 bytes")
    }

    /// The next signed (zigzag) varint.
    pub fn next_signed(&mut self) -> Result<i32, &'static str> {
        self.next_unsigned().map(unzigzag)
    }

    /// True when every byte has been read.
    pub fn is_done(&self) -> bool {
        self.at == self.bytes.len()
    }
}

/// A compressed integer stream: `u32` raw length, then the zstd frame.
fn packed(raw: &[u8], level: i32, offset: u64) -> Result<Vec<u8>, ContainerError> {
    let mut out = Vec::with_capacity(raw.len() / 2 + 8);
    out.extend((raw.len() as u32).to_le_bytes());
    out.extend(compress(raw, level, offset)?);
    Ok(out)
}

/// Unpacks a stream written by `packed` at `payload[skip..]`, refusing a raw length above
/// `max` before allocating.
pub fn unpack(chunk: &Chunk, skip: usize, max: usize) -> Result<Vec<u8>, ContainerError> {
    let len = chunk
        .payload
        .get(skip..skip + 4)
        .map(|b| u32::from_le_bytes(b.try_into().unwrap()) as usize)
        .ok_or_else(|| chunk.malformed("payload too short"))?;
    if len > max {
        return Err(chunk.malformed(format!(
            "integer stream of {len} bytes, at most {max} possible"
        )));
    }
    chunk.decompress(skip + 4, len)
}

/// Triangles as written in `tric`: per triangle `zigzag(a - a_prev)`, `zigzag(b - a)`,
/// `zigzag(c - a)` as varints.
fn triangle_stream(triangles: &[[u32; 3]]) -> Vec<u8> {
    let mut raw = Vec::with_capacity(triangles.len() * 4);
    let mut prev = 0i64;
    for t in triangles {
        let a = t[0] as i64;
        for d in [a - prev, t[1] as i64 - a, t[2] as i64 - a] {
            put_varint(&mut raw, zigzag(d as i32));
        }
        prev = a;
    }
    raw
}

/// Decodes a `tric` chunk.
pub fn read_triangles(
    chunk: &Chunk,
    triangles: usize,
    vertices: usize,
) -> Result<Vec<[u32; 3]>, ContainerError> {
    let raw = unpack(chunk, 0, 15 * triangles)?;
    let mut r = VarintReader::new(&raw);
    let mut out = Vec::with_capacity(triangles);
    let mut prev = 0i64;
    let bad = |e: &str| chunk.malformed(e.to_string());
    for _ in 0..triangles {
        let a = prev + r.next_signed().map_err(bad)? as i64;
        let b = a + r.next_signed().map_err(bad)? as i64;
        let c = a + r.next_signed().map_err(bad)? as i64;
        if [a, b, c].iter().any(|&k| k < 0 || k >= vertices as i64) {
            return Err(chunk.malformed("triangle index out of range"));
        }
        out.push([a as u32, b as u32, c as u32]);
        prev = a;
    }
    if !r.is_done() {
        return Err(chunk.malformed("bytes left after the last triangle"));
    }
    Ok(out)
}

/// `REST` payload, quantised: origin, step, then the vertex-to-vertex differences of the grid
/// coordinates (zigzag varints, x y z per vertex).
fn rest_payload(r: &QuantisedRest, level: i32, offset: u64) -> Result<Vec<u8>, ContainerError> {
    let mut out = Vec::new();
    for v in r.origin.iter().chain([&r.step]) {
        out.extend(v.to_le_bytes());
    }
    let mut raw = Vec::with_capacity(r.q.len() * 4);
    let mut prev = [0i32; 3];
    for q in &r.q {
        for a in 0..3 {
            put_varint(&mut raw, zigzag(q[a].wrapping_sub(prev[a])));
        }
        prev = *q;
    }
    out.extend(packed(&raw, level, offset)?);
    Ok(out)
}

/// Decodes a quantised `REST` payload.
pub fn read_quantised_rest(
    chunk: &Chunk,
    vertices: usize,
) -> Result<QuantisedRest, ContainerError> {
    let head = chunk
        .payload
        .get(..16)
        .ok_or_else(|| chunk.malformed("payload too short"))?;
    let f = f32_values(chunk, head)?;
    if f[3] <= 0.0 {
        return Err(chunk.malformed("grid step is not positive"));
    }
    let raw = unpack(chunk, 16, 15 * vertices)?;
    let mut r = VarintReader::new(&raw);
    let bad = |e: &str| chunk.malformed(e.to_string());
    let mut q = Vec::with_capacity(vertices);
    let mut prev = [0i64; 3];
    for _ in 0..vertices {
        for a in 0..3 {
            prev[a] += r.next_signed().map_err(bad)? as i64;
            if prev[a].abs() > MAX_QUANTISED {
                return Err(chunk.malformed("grid coordinate beyond 2^24"));
            }
        }
        q.push(prev.map(|v| v as i32));
    }
    if !r.is_done() {
        return Err(chunk.malformed("bytes left after the last vertex"));
    }
    Ok(QuantisedRest {
        origin: [f[0], f[1], f[2]],
        step: f[3],
        q,
    })
}

/// `WGHT` payload, quantised: bits, K, then counts (one byte per vertex), handles (first
/// absolute, then the gap minus one, varints), weights (all but each vertex's last, `q - 1`,
/// varints; the last is `2^bits` minus the others).
fn weights_payload(
    w: &QuantisedWeights,
    level: i32,
    offset: u64,
) -> Result<Vec<u8>, ContainerError> {
    let mut out = vec![w.bits, w.influences() as u8];
    let mut raw = w.counts.clone();
    let mut s = 0;
    for &c in &w.counts {
        let mut prev = None;
        for &j in &w.handles[s..s + c as usize] {
            put_varint(&mut raw, prev.map_or(j, |p: u32| j - p - 1));
            prev = Some(j);
        }
        s += c as usize;
    }
    // Parents, then weights predicted from the parent's weight on the same handle.
    let n = w.counts.len();
    for i in 1..n {
        let p = (w.parents[i] as usize).min(i - 1);
        put_varint(&mut raw, (i - 1 - p) as u32);
    }
    let h = w
        .handles
        .iter()
        .copied()
        .max()
        .map_or(0, |j| j as usize + 1);
    let starts = influence_starts(&w.counts);
    let mut pred = vec![0u32; h];
    for i in 0..n {
        let parent = (i > 0).then(|| (w.parents[i] as usize).min(i - 1));
        if let Some(p) = parent {
            for s in starts[p]..starts[p + 1] {
                pred[w.handles[s] as usize] = w.q[s];
            }
        }
        for s in starts[i]..starts[i + 1] - 1 {
            let (j, q) = (w.handles[s] as usize, w.q[s]);
            match pred[j] {
                0 => put_varint(&mut raw, q - 1),
                p => put_varint(&mut raw, zigzag(q as i32 - p as i32)),
            }
        }
        if let Some(p) = parent {
            for s in starts[p]..starts[p + 1] {
                pred[w.handles[s] as usize] = 0;
            }
        }
    }
    out.extend(packed(&raw, level, offset)?);
    Ok(out)
}

/// Decodes a quantised `WGHT` payload into the padded N x K layout of
/// [`QuantisedWeights::dequantise`].
pub fn read_quantised_weights(
    chunk: &Chunk,
    vertices: usize,
    handles: usize,
) -> Result<QuantisedWeights, ContainerError> {
    let (bits, k) = match chunk.payload.get(..2) {
        Some(&[b, k]) => (b, k as usize),
        _ => return Err(chunk.malformed("payload too short")),
    };
    if bits == 0 || bits > MAX_WEIGHT_BITS {
        return Err(chunk.malformed(format!("weight precision {bits} bits (1..=16)")));
    }
    if k == 0 || k > handles {
        return Err(chunk.malformed(format!("{k} influences per vertex with {handles} handles")));
    }
    let raw = unpack(chunk, 2, vertices + 5 * vertices + 10 * vertices * k)?;
    let counts = raw
        .get(..vertices)
        .ok_or_else(|| chunk.malformed("the integer stream ends early"))?
        .to_vec();
    if counts.iter().any(|&c| c == 0 || c as usize > k) {
        return Err(chunk.malformed(format!("a vertex has 0 or more than {k} influences")));
    }
    let total: usize = counts.iter().map(|&c| c as usize).sum();
    let mut r = VarintReader::new(&raw[vertices..]);
    let bad = |e: &str| chunk.malformed(e.to_string());
    let mut idx = Vec::with_capacity(total);
    for &c in &counts {
        let mut prev: Option<u64> = None;
        for _ in 0..c {
            let v = r.next_unsigned().map_err(bad)? as u64;
            let j = prev.map_or(v, |p| p + 1 + v);
            if j >= handles as u64 {
                return Err(chunk.malformed("influence on a handle beyond h"));
            }
            idx.push(j as u32);
            prev = Some(j);
        }
    }
    let mut parents = vec![0u32; vertices];
    for i in 1..vertices {
        let back = r.next_unsigned().map_err(bad)? as usize;
        if back > i - 1 {
            return Err(chunk.malformed(format!("vertex {i} predicted from a later vertex")));
        }
        parents[i] = (i - 1 - back) as u32;
    }
    let one = 1i64 << bits;
    let starts = influence_starts(&counts);
    let mut q: Vec<u32> = Vec::with_capacity(total);
    let mut pred = vec![0u32; handles];
    for i in 0..vertices {
        let parent = (i > 0).then(|| parents[i] as usize);
        if let Some(p) = parent {
            for s in starts[p]..starts[p + 1] {
                pred[idx[s] as usize] = q[s];
            }
        }
        let mut sum = 0i64;
        for s in starts[i]..starts[i + 1] - 1 {
            let v = match pred[idx[s] as usize] {
                0 => r.next_unsigned().map_err(bad)? as i64 + 1,
                p => p as i64 + r.next_signed().map_err(bad)? as i64,
            };
            if v < 1 || v >= one {
                return Err(chunk.malformed("a weight outside 1 ..= 2^bits - 1"));
            }
            sum += v;
            q.push(v as u32);
        }
        if sum >= one {
            return Err(chunk.malformed("a vertex's weights exceed 1"));
        }
        q.push((one - sum) as u32);
        if let Some(p) = parent {
            for s in starts[p]..starts[p + 1] {
                pred[idx[s] as usize] = 0;
            }
        }
    }
    if !r.is_done() {
        return Err(chunk.malformed("bytes left after the last weight"));
    }
    Ok(QuantisedWeights {
        bits,
        counts,
        handles: idx,
        q,
        parents,
    })
}

/// Where each vertex's influences start in the flat handle and weight lists, with the total
/// at the end: `starts[i]..starts[i + 1]` are vertex i's.
pub fn influence_starts(counts: &[u8]) -> Vec<usize> {
    let mut starts = Vec::with_capacity(counts.len() + 1);
    let mut s = 0;
    for &c in counts {
        starts.push(s);
        s += c as usize;
    }
    starts.push(s);
    starts
}

/// Prediction of a quantised matrix element from the group's earlier frames: order 0 (none),
/// 1 (previous frame) or 2 (linear extrapolation of the two previous frames); a frame with
/// fewer earlier frames in its group uses the highest order it can.
#[inline]
fn predict(order: u8, history: &[[i32; 12]], h: usize, f: usize, j: usize, e: usize) -> i64 {
    let at = |back: usize| history[(f - back) * h + j][e] as i64;
    match (order as usize).min(f) {
        0 => 0,
        1 => at(1),
        _ => 2 * at(1) - at(2),
    }
}

/// A group's quantised matrices as a varint stream with prediction `order`.
fn matrix_stream(q: &[[i32; 12]], h: usize, order: u8) -> Vec<u8> {
    let mut raw = Vec::with_capacity(q.len() * 12);
    for f in 0..q.len() / h {
        for j in 0..h {
            for e in 0..12 {
                let r = q[f * h + j][e] as i64 - predict(order, q, h, f, j, e);
                put_varint(&mut raw, zigzag(r as i32));
            }
        }
    }
    raw
}

/// Decodes a quantised `GRUP` body (after first and count) into `count * h` matrices.
pub fn read_quantised_group(
    chunk: &Chunk,
    handles: usize,
    count: usize,
) -> Result<Vec<Affine>, ContainerError> {
    let head = chunk
        .payload
        .get(8..17)
        .ok_or_else(|| chunk.malformed("payload too short"))?;
    let steps = f32_values(chunk, &head[..8])?;
    let steps = [steps[0], steps[1]];
    if steps.iter().any(|&s| s <= 0.0) {
        return Err(chunk.malformed("matrix step is not positive"));
    }
    let order = head[8];
    if order > 2 {
        return Err(chunk.malformed(format!("unknown prediction order {order}")));
    }
    let raw = unpack(chunk, 17, 5 * 12 * handles * count)?;
    let mut r = VarintReader::new(&raw);
    let bad = |e: &str| chunk.malformed(e.to_string());
    let mut q = vec![[0i32; 12]; handles * count];
    for f in 0..count {
        for j in 0..handles {
            for e in 0..12 {
                let v = predict(order, &q, handles, f, j, e) + r.next_signed().map_err(bad)? as i64;
                if v.abs() > MAX_QUANTISED {
                    return Err(chunk.malformed("matrix element beyond 2^24 steps"));
                }
                q[f * handles + j][e] = v as i32;
            }
        }
    }
    if !r.is_done() {
        return Err(chunk.malformed("bytes left after the last matrix"));
    }
    Ok(QuantisedMatrices { steps, q }.dequantise())
}

/// Writes a rig as a container (version 1.1; a lossless rig uses only 1.0 codings). Returns
/// the bytes written.
pub fn encode<'a, W: Write>(
    writer: W,
    rig: impl Into<RigData<'a>>,
    timing: &Timing,
    triangles: &[[u32; 3]],
    options: &EncodeOptions,
) -> Result<u64, ContainerError> {
    let rig = rig.into();
    let g = options.frames_per_group.clamp(1, MAX_GROUP as usize);
    let (n, p, h) = match rig {
        RigData::Lossless(r) => (r.vertices(), r.frames(), r.handles()),
        RigData::Quantised(q) => (q.vertices(), q.frames(), q.handles),
    };
    let c = match rig {
        RigData::Lossless(_) => CODING_F32,
        RigData::Quantised(_) => CODING_QUANTISED,
    };
    let header = Header {
        version: (MAJOR, MINOR),
        vertices: n,
        frames: p,
        handles: h,
        frames_per_group: g,
        triangles: triangles.len(),
        timing: timing.clone(),
        codings: Codings {
            weights: c,
            matrices: c,
            rest: match rig {
                RigData::Quantised(QuantisedRig {
                    rest: RestData::Float(_),
                    ..
                }) => CODING_F32,
                _ => c,
            },
        },
    };
    let mut w = CountingWriter {
        inner: writer,
        written: 0,
    };
    w.bytes(&SIGNATURE)?;
    w.bytes(&MAJOR.to_le_bytes())?;
    w.bytes(&MINOR.to_le_bytes())?;
    w.chunk(&HEAD, &header.to_bytes())?;
    let level = options.zstd_level;
    if !triangles.is_empty() {
        let payload = packed(&triangle_stream(triangles), level, w.written)?;
        w.chunk(&TRIC, &payload)?;
    }
    let payload = match rig {
        RigData::Lossless(r) => compress(
            &f32_bytes(r.rest().iter().flatten().copied()),
            level,
            w.written,
        )?,
        RigData::Quantised(q) => match &q.rest {
            RestData::Grid(g) => rest_payload(g, level, w.written)?,
            RestData::Float(f) => {
                compress(&f32_bytes(f.iter().flatten().copied()), level, w.written)?
            }
        },
    };
    w.chunk(&REST, &payload)?;
    let payload = match rig {
        RigData::Lossless(r) => {
            compress(&f32_bytes(r.weights().iter().copied()), level, w.written)?
        }
        RigData::Quantised(q) => weights_payload(&q.weights, level, w.written)?,
    };
    w.chunk(&WGHT, &payload)?;
    let mut index = Vec::new();
    for first in (0..p).step_by(g) {
        let count = g.min(p - first);
        let mut payload = Vec::new();
        payload.extend((first as u32).to_le_bytes());
        payload.extend((count as u32).to_le_bytes());
        match rig {
            RigData::Lossless(r) => {
                let matrices = &r.transforms()[first * h..(first + count) * h];
                let raw = f32_bytes(matrices.iter().flatten().copied());
                payload.extend(compress(&raw, level, w.written)?);
            }
            RigData::Quantised(q) => {
                let group = &q.matrices.q[first * h..(first + count) * h];
                // The prediction order whose stream compresses best.
                let mut best: Option<(u8, Vec<u8>)> = None;
                for order in 0..=2u8 {
                    let body = packed(&matrix_stream(group, h, order), level, w.written)?;
                    if best.as_ref().is_none_or(|(_, b)| body.len() < b.len()) {
                        best = Some((order, body));
                    }
                }
                let (order, body) = best.expect("three candidates");
                for s in q.matrices.steps {
                    payload.extend(s.to_le_bytes());
                }
                payload.push(order);
                payload.extend(body);
            }
        }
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
    w.inner.flush().map_err(|source| ContainerError::Io {
        offset: w.written,
        source,
    })?;
    Ok(w.written)
}

/// A chunk as read: type, offset of its first byte, payload.
#[derive(Clone, Debug, PartialEq)]
pub struct Chunk {
    /// Chunk type.
    pub kind: [u8; 4],
    /// Offset of the chunk's type field.
    pub offset: u64,
    /// Payload (CRC checked).
    pub payload: Vec<u8>,
}

impl Chunk {
    /// The type as text.
    pub fn name(&self) -> String {
        name(&self.kind)
    }

    /// True for critical chunks (uppercase first letter).
    pub fn is_critical(&self) -> bool {
        self.kind[0].is_ascii_uppercase()
    }

    /// A malformed-chunk error for this chunk.
    pub fn malformed(&self, reason: impl Into<String>) -> ContainerError {
        ContainerError::Malformed {
            chunk: self.name(),
            offset: self.offset,
            reason: reason.into(),
        }
    }

    /// Decompresses `payload[skip..]`, which must hold exactly `expected` bytes.
    pub fn decompress(&self, skip: usize, expected: usize) -> Result<Vec<u8>, ContainerError> {
        let data = self
            .payload
            .get(skip..)
            .ok_or_else(|| self.malformed("payload too short"))?;
        // The frame's declared content size, when present, must be what the header implies.
        if let Ok(Some(size)) = zstd::zstd_safe::get_frame_content_size(data)
            && size != expected as u64
        {
            return Err(self.malformed(format!("holds {size} bytes, expected {expected}")));
        }
        let out = zstd::bulk::decompress(data, expected)
            .map_err(|e| self.malformed(format!("zstd: {e}")))?;
        if out.len() != expected {
            return Err(self.malformed(format!("holds {} bytes, expected {expected}", out.len())));
        }
        Ok(out)
    }
}

/// Reads the signature, the version and then chunks from a byte stream, checking CRCs and
/// lengths; reads exactly the bytes it needs, so a decoder on top can stream.
pub struct ChunkReader<R> {
    inner: R,
    offset: u64,
    version: (u16, u16),
}

impl<R: Read> ChunkReader<R> {
    /// Reads and checks the signature and version.
    pub fn new(inner: R) -> Result<ChunkReader<R>, ContainerError> {
        let mut r = ChunkReader {
            inner,
            offset: 0,
            version: (0, 0),
        };
        let mut start = [0u8; 12];
        r.fill(&mut start, "the signature")?;
        if start[..8] != SIGNATURE {
            return Err(ContainerError::NotFlatskin);
        }
        let major = u16::from_le_bytes([start[8], start[9]]);
        let minor = u16::from_le_bytes([start[10], start[11]]);
        if major != MAJOR {
            return Err(ContainerError::UnsupportedVersion { major, minor });
        }
        r.version = (major, minor);
        Ok(r)
    }

    /// The file's version.
    pub fn version(&self) -> (u16, u16) {
        self.version
    }

    /// Bytes consumed so far.
    pub fn offset(&self) -> u64 {
        self.offset
    }

    fn fill(&mut self, buf: &mut [u8], what: &str) -> Result<(), ContainerError> {
        let mut got = 0;
        while got < buf.len() {
            match self.inner.read(&mut buf[got..]) {
                Ok(0) => {
                    self.offset += got as u64;
                    return Err(ContainerError::Truncated {
                        offset: self.offset,
                        what: what.to_string(),
                    });
                }
                Ok(k) => got += k,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(source) => {
                    return Err(ContainerError::Io {
                        offset: self.offset + got as u64,
                        source,
                    });
                }
            }
        }
        self.offset += got as u64;
        Ok(())
    }

    /// Reads the next chunk (any type), checking its length limit and CRC.
    pub fn next_chunk(&mut self) -> Result<Chunk, ContainerError> {
        let offset = self.offset;
        let mut head = [0u8; 8];
        self.fill(&mut head, "a chunk header")?;
        let kind: [u8; 4] = head[..4].try_into().unwrap();
        if !kind.iter().all(u8::is_ascii_alphabetic) {
            return Err(ContainerError::Malformed {
                chunk: name(&kind),
                offset,
                reason: "chunk type is not four ASCII letters".into(),
            });
        }
        let len = u32::from_le_bytes(head[4..].try_into().unwrap()) as u64;
        limit("chunk length", len, 0, MAX_CHUNK)?;
        let what = format!("chunk {} at offset {offset}", name(&kind));
        // Grow the buffer as data arrives, so a lying length cannot force a large allocation.
        let mut payload = Vec::new();
        let mut remaining = len as usize;
        let mut buf = [0u8; 1 << 16];
        while remaining > 0 {
            let take = remaining.min(buf.len());
            self.fill(&mut buf[..take], &what)?;
            payload.extend_from_slice(&buf[..take]);
            remaining -= take;
        }
        let mut crc = [0u8; 4];
        self.fill(&mut crc, &what)?;
        let mut hasher = crc32fast::Hasher::new();
        hasher.update(&kind);
        hasher.update(&payload);
        if hasher.finalize() != u32::from_le_bytes(crc) {
            return Err(ContainerError::Crc {
                chunk: name(&kind),
                offset,
            });
        }
        Ok(Chunk {
            kind,
            offset,
            payload,
        })
    }

    /// The header chunk, which must come first.
    pub fn header(&mut self) -> Result<Header, ContainerError> {
        let c = self.next_chunk()?;
        if c.kind != HEAD {
            return Err(c.malformed("the first chunk must be HEAD"));
        }
        Header::parse(&c.payload, self.version, c.offset)
    }

    /// The underlying reader.
    pub fn get_mut(&mut self) -> &mut R {
        &mut self.inner
    }
}

impl<R: Read + Seek> ChunkReader<R> {
    /// Moves to `offset` (the start of a chunk).
    pub fn seek_to(&mut self, offset: u64) -> Result<(), ContainerError> {
        self.inner
            .seek(SeekFrom::Start(offset))
            .map_err(|source| ContainerError::Io { offset, source })?;
        self.offset = offset;
        Ok(())
    }
}

/// Decodes `bytes` little-endian f32 values, refusing NaN and infinity.
pub fn f32_values(chunk: &Chunk, bytes: &[u8]) -> Result<Vec<f32>, ContainerError> {
    let v: Vec<f32> = bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
        .collect();
    if v.iter().any(|x| !x.is_finite()) {
        return Err(chunk.malformed("non-finite value"));
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn varints_and_zigzag_by_hand() {
        let mut out = Vec::new();
        for v in [0u32, 1, 127, 128, 300, u32::MAX] {
            put_varint(&mut out, v);
        }
        // 300 = 0b10_0101100: low seven bits first, with the continuation bit.
        assert_eq!(
            out,
            [0, 1, 127, 0x80, 1, 0xAC, 2, 0xFF, 0xFF, 0xFF, 0xFF, 0x0F]
        );
        let mut r = VarintReader::new(&out);
        for v in [0u32, 1, 127, 128, 300, u32::MAX] {
            assert_eq!(r.next_unsigned(), Ok(v));
        }
        assert!(r.is_done());
        assert_eq!(
            [0, -1, 1, -2, i32::MAX, i32::MIN].map(zigzag),
            [0, 1, 2, 3, u32::MAX - 1, u32::MAX]
        );
        for v in [0, -1, 1, -2, 12345, -54321, i32::MAX, i32::MIN] {
            assert_eq!(unzigzag(zigzag(v)), v);
        }
        // Overlong, beyond 32 bits, and cut short.
        assert!(
            VarintReader::new(&[0x80, 0x80, 0x80, 0x80, 0x80, 0x01])
                .next_unsigned()
                .is_err()
        );
        assert!(
            VarintReader::new(&[0xFF, 0xFF, 0xFF, 0xFF, 0x1F])
                .next_unsigned()
                .is_err()
        );
        assert!(VarintReader::new(&[0x80]).next_unsigned().is_err());
    }

    #[test]
    fn matrix_prediction_orders() {
        // One handle, four frames of element values 10, 12, 14, 16 (a ramp): order 2 leaves
        // residuals 10, 2, 0, 0 for every element.
        let q: Vec<[i32; 12]> = (0..4).map(|f| [10 + 2 * f; 12]).collect();
        let raw = matrix_stream(&q, 1, 2);
        let mut r = VarintReader::new(&raw);
        let first: Vec<i32> = (0..12).map(|_| r.next_signed().unwrap()).collect();
        assert_eq!(first, vec![10; 12]);
        let second: Vec<i32> = (0..12).map(|_| r.next_signed().unwrap()).collect();
        assert_eq!(second, vec![2; 12]);
        let rest: Vec<i32> = (0..24).map(|_| r.next_signed().unwrap()).collect();
        assert_eq!(rest, vec![0; 24]);
        assert!(r.is_done());
    }
}
