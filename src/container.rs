//! The `.fsk` container (see `format-spec.md`, the normative description): signature and
//! version, then CRC-checked chunks `HEAD`, `topo`, `REST`, `WGHT`, `GRUP`..., `indx`, `FEND`.
//!
//! This module writes containers and reads chunks; it knows nothing of skinning (see
//! [`crate::decoder`]) and nothing of the fit.

use std::io::{Read, Seek, SeekFrom, Write};

use crate::animation::Timing;
use crate::rig::Rig;

/// The 8 signature bytes.
pub const SIGNATURE: [u8; 8] = [0x89, b'F', b'S', b'K', 0x0D, 0x0A, 0x1A, 0x0A];
/// Major version written and read.
pub const MAJOR: u16 = 1;
/// Minor version written.
pub const MINOR: u16 = 0;

/// Header chunk.
pub const HEAD: [u8; 4] = *b"HEAD";
/// Rest positions.
pub const REST: [u8; 4] = *b"REST";
/// Weights.
pub const WGHT: [u8; 4] = *b"WGHT";
/// Triangles (ancillary).
pub const TOPO: [u8; 4] = *b"topo";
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
        b.extend([0u8, 0, 0, 0]); // codings: dense f32 weights, f32 matrices, f32 rest; reserved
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
        if payload[32..35] != [0, 0, 0] {
            return Err(bad(&format!(
                "unknown coding (weights {}, matrices {}, rest {})",
                payload[32], payload[33], payload[34]
            )));
        }
        Ok(Header {
            version,
            vertices: n as usize,
            frames: p as usize,
            handles: h as usize,
            frames_per_group: g as usize,
            triangles: t as usize,
            timing,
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

/// Writes a rig as a version 1.0 container. Returns the bytes written.
pub fn encode<W: Write>(
    writer: W,
    rig: &Rig,
    timing: &Timing,
    triangles: &[[u32; 3]],
    options: &EncodeOptions,
) -> Result<u64, ContainerError> {
    let g = options.frames_per_group.clamp(1, MAX_GROUP as usize);
    let header = Header {
        version: (MAJOR, MINOR),
        vertices: rig.vertices(),
        frames: rig.frames(),
        handles: rig.handles(),
        frames_per_group: g,
        triangles: triangles.len(),
        timing: timing.clone(),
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
        let raw: Vec<u8> = triangles
            .iter()
            .flatten()
            .flat_map(|k| k.to_le_bytes())
            .collect();
        let payload = compress(&raw, level, w.written)?;
        w.chunk(&TOPO, &payload)?;
    }
    let raw = f32_bytes(rig.rest().iter().flatten().copied());
    let payload = compress(&raw, level, w.written)?;
    w.chunk(&REST, &payload)?;
    let raw = f32_bytes(rig.weights().iter().copied());
    let payload = compress(&raw, level, w.written)?;
    w.chunk(&WGHT, &payload)?;
    let mut index = Vec::new();
    let h = rig.handles();
    for first in (0..rig.frames()).step_by(g) {
        let count = g.min(rig.frames() - first);
        let matrices = &rig.transforms()[first * h..(first + count) * h];
        let raw = f32_bytes(matrices.iter().flatten().copied());
        let mut payload = Vec::with_capacity(raw.len() / 2 + 8);
        payload.extend((first as u32).to_le_bytes());
        payload.extend((count as u32).to_le_bytes());
        payload.extend(compress(&raw, level, w.written)?);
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
