//! Chunk framing (`format-spec.md`, section 3): `type (4 ASCII letters) | length u32 |
//! payload | CRC-32 of type and payload`, read from bytes pushed in pieces ([`Framer`]) or
//! pulled from a reader ([`read_chunk`]), and written ([`write_chunk`]).
//!
//! Built with `--cfg fuzzing` (as `cargo fuzz` does), CRCs are not checked, so that a fuzzer's
//! mutations reach the parsers behind them.

use std::io::Read;

use crate::decoder::IndexEntry;
use crate::error::DecodeError;
use crate::header::MAX_CHUNK;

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
/// The position layer's presence and coding (critical, static, version 1.2).
pub const PGRD: [u8; 4] = *b"PGRD";
/// A group of frames' positions (critical, right after its `GRUP`, version 1.2).
pub const PGRP: [u8; 4] = *b"PGRP";
/// Seek index (ancillary).
pub const INDX: [u8; 4] = *b"indx";
/// End marker.
pub const FEND: [u8; 4] = *b"FEND";

/// Bytes of a chunk around its payload: type, length and CRC.
pub const FRAMING: usize = 12;

/// A chunk type as text (non-letters shown as `?`).
pub fn name(kind: &[u8; 4]) -> String {
    kind.iter()
        .map(|&b| if b.is_ascii_graphic() { b as char } else { '?' })
        .collect()
}

/// CRC-32 (ISO-HDLC, as zlib and PNG) of the type bytes followed by the payload.
pub fn crc(kind: &[u8; 4], payload: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(kind);
    h.update(payload);
    h.finalize()
}

fn crc_matches(kind: &[u8; 4], payload: &[u8], stored: u32) -> bool {
    cfg!(fuzzing) || crc(kind, payload) == stored
}

/// A chunk as read: type, the offset of its first byte, and its CRC-checked payload.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Chunk {
    kind: [u8; 4],
    offset: u64,
    payload: Vec<u8>,
}

impl Chunk {
    /// The chunk type.
    pub fn kind(&self) -> [u8; 4] {
        self.kind
    }

    /// Offset of the chunk's type field in the file.
    pub fn offset(&self) -> u64 {
        self.offset
    }

    /// The payload.
    pub fn payload(&self) -> &[u8] {
        &self.payload
    }

    /// The type as text.
    pub fn name(&self) -> String {
        name(&self.kind)
    }

    /// True for critical chunks (uppercase first letter).
    pub fn is_critical(&self) -> bool {
        self.kind[0].is_ascii_uppercase()
    }

    /// A malformed-chunk error for this chunk.
    pub fn malformed(&self, reason: impl Into<String>) -> DecodeError {
        DecodeError::malformed(&self.kind, self.offset, reason)
    }
}

/// Checks a chunk's 8 header bytes at `offset`: the type is four ASCII letters and the length
/// within `max` (at most [`MAX_CHUNK`]). Returns the type and payload length.
fn parse_chunk_header(
    head: &[u8; 8],
    offset: u64,
    max: u64,
) -> Result<([u8; 4], usize), DecodeError> {
    let kind: [u8; 4] = head[..4].try_into().expect("4 bytes");
    if !kind.iter().all(u8::is_ascii_alphabetic) {
        return Err(DecodeError::malformed(
            &kind,
            offset,
            "chunk type is not four ASCII letters",
        ));
    }
    let len = u32::from_le_bytes(head[4..].try_into().expect("4 bytes")) as u64;
    let max = max.min(MAX_CHUNK);
    if len > max {
        return Err(DecodeError::Limit {
            field: "chunk length",
            value: len,
            limit: max,
        });
    }
    Ok((kind, len as usize))
}

/// Assembles chunks from bytes pushed in pieces of any size: the push side of the decoder.
/// Holds at most one incomplete chunk (plus what was pushed beyond it), growing only with the
/// bytes actually pushed, never with a length the stream claims.
#[derive(Debug, Default)]
pub struct Framer {
    buf: Vec<u8>,
    start: usize,
    /// File offset of `buf[start]`.
    offset: u64,
}

impl Framer {
    /// A framer whose next byte is at file offset `offset`.
    pub fn at(offset: u64) -> Framer {
        Framer {
            buf: Vec::new(),
            start: 0,
            offset,
        }
    }

    /// Appends bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        if self.start > 0 && self.start >= self.buf.len() / 2 {
            self.buf.drain(..self.start);
            self.start = 0;
        }
        self.buf.extend_from_slice(bytes);
    }

    /// Bytes waiting, not yet part of a whole chunk.
    pub fn buffered(&self) -> &[u8] {
        &self.buf[self.start..]
    }

    /// File offset of the first byte not yet consumed.
    pub fn offset(&self) -> u64 {
        self.offset
    }

    /// Takes `n` raw bytes (the file's first 12) when they are there.
    pub fn take(&mut self, n: usize) -> Option<Vec<u8>> {
        let avail = &self.buf[self.start..];
        if avail.len() < n {
            return None;
        }
        let out = avail[..n].to_vec();
        self.start += n;
        self.offset += n as u64;
        Some(out)
    }

    /// The next whole chunk, `None` until all its bytes (CRC included) are in, or the error
    /// that its header or CRC shows.
    pub fn next_chunk(&mut self, max_chunk: u64) -> Result<Option<Chunk>, DecodeError> {
        let avail = &self.buf[self.start..];
        if avail.len() < 8 {
            return Ok(None);
        }
        let head: [u8; 8] = avail[..8].try_into().expect("8 bytes");
        let (kind, len) = parse_chunk_header(&head, self.offset, max_chunk)?;
        if avail.len() < FRAMING + len {
            return Ok(None);
        }
        let payload = avail[8..8 + len].to_vec();
        let stored = u32::from_le_bytes(avail[8 + len..12 + len].try_into().expect("4 bytes"));
        let offset = self.offset;
        if !crc_matches(&kind, &payload, stored) {
            return Err(DecodeError::Crc {
                chunk: name(&kind),
                offset,
            });
        }
        self.start += FRAMING + len;
        self.offset += (FRAMING + len) as u64;
        Ok(Some(Chunk {
            kind,
            offset,
            payload,
        }))
    }

    /// What was being read when the bytes stopped: for a truncation error.
    pub fn pending(&self) -> String {
        let avail = self.buffered();
        if avail.len() >= 4 {
            let kind: [u8; 4] = avail[..4].try_into().expect("4 bytes");
            format!("chunk {} at offset {}", name(&kind), self.offset)
        } else {
            format!("a chunk header at offset {}", self.offset)
        }
    }
}

/// Fills `buf` from `r`, counting into `offset`; the stream ending first is a truncation
/// inside `what`.
pub fn read_exact_at<R: Read>(
    r: &mut R,
    buf: &mut [u8],
    offset: &mut u64,
    what: &dyn Fn() -> String,
) -> Result<(), DecodeError> {
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..]) {
            Ok(0) => {
                *offset += got as u64;
                return Err(DecodeError::Truncated {
                    offset: *offset,
                    what: what(),
                });
            }
            Ok(k) => got += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(source) => {
                return Err(DecodeError::Io {
                    offset: *offset + got as u64,
                    error: source.into(),
                });
            }
        }
    }
    *offset += got as u64;
    Ok(())
}

/// Reads one chunk from `r`, whose next byte is at `offset` (advanced past the chunk): exactly
/// its bytes, so a decoder on top streams. The payload buffer grows as data arrives, so a
/// lying length cannot force a large allocation.
pub fn read_chunk<R: Read>(
    r: &mut R,
    offset: &mut u64,
    max_chunk: u64,
) -> Result<Chunk, DecodeError> {
    let start = *offset;
    let mut head = [0u8; 8];
    read_exact_at(r, &mut head, offset, &|| {
        format!("a chunk header at offset {start}")
    })?;
    let (kind, len) = parse_chunk_header(&head, start, max_chunk)?;
    let what = || format!("chunk {} at offset {start}", name(&kind));
    let mut payload = Vec::new();
    let mut buf = [0u8; 1 << 16];
    let mut remaining = len;
    while remaining > 0 {
        let take = remaining.min(buf.len());
        read_exact_at(r, &mut buf[..take], offset, &what)?;
        payload.extend_from_slice(&buf[..take]);
        remaining -= take;
    }
    let mut stored = [0u8; 4];
    read_exact_at(r, &mut stored, offset, &what)?;
    if !crc_matches(&kind, &payload, u32::from_le_bytes(stored)) {
        return Err(DecodeError::Crc {
            chunk: name(&kind),
            offset: start,
        });
    }
    Ok(Chunk {
        kind,
        offset: start,
        payload,
    })
}

/// Reads only a chunk's header and the first `peek` bytes of its payload, then skips the rest
/// of it (CRC unchecked): for scanning a file's groups without an index. Returns the type, the
/// payload length and the bytes read.
pub fn peek_chunk<R: Read + std::io::Seek>(
    r: &mut R,
    offset: &mut u64,
    peek: usize,
    max_chunk: u64,
) -> Result<([u8; 4], usize, Vec<u8>), DecodeError> {
    let start = *offset;
    let mut head = [0u8; 8];
    read_exact_at(r, &mut head, offset, &|| {
        format!("a chunk header at offset {start}")
    })?;
    let (kind, len) = parse_chunk_header(&head, start, max_chunk)?;
    let mut first = vec![0u8; peek.min(len)];
    read_exact_at(r, &mut first, offset, &|| {
        format!("chunk {} at offset {start}", name(&kind))
    })?;
    let skip = (len - first.len() + 4) as i64;
    r.seek(std::io::SeekFrom::Current(skip))
        .map_err(|source| DecodeError::Io {
            offset: *offset,
            error: source.into(),
        })?;
    *offset += skip as u64;
    Ok((kind, len, first))
}

/// Appends a chunk (type, length, payload, CRC) to `out`; refuses a payload over
/// [`MAX_CHUNK`].
pub fn write_chunk(out: &mut Vec<u8>, kind: &[u8; 4], payload: &[u8]) -> Result<(), DecodeError> {
    let len = u32::try_from(payload.len())
        .ok()
        .filter(|&l| l as u64 <= MAX_CHUNK)
        .ok_or(DecodeError::Limit {
            field: "chunk length",
            value: payload.len() as u64,
            limit: MAX_CHUNK,
        })?;
    out.extend_from_slice(kind);
    out.extend_from_slice(&len.to_le_bytes());
    out.extend_from_slice(payload);
    out.extend_from_slice(&crc(kind, payload).to_le_bytes());
    Ok(())
}

/// Bytes that begin a `GRUP` or `PGRP` payload: the group's first frame and frame count, two
/// little-endian u32 (`format-spec.md`, sections 4.1 and 4.2).
pub const GROUP_PREFIX: usize = 8;

/// A group payload's prefix (see [`GROUP_PREFIX`]); [`group_range`] reads it.
pub fn group_prefix(first: usize, count: usize) -> [u8; GROUP_PREFIX] {
    let mut b = [0; GROUP_PREFIX];
    b[..4].copy_from_slice(&(first as u32).to_le_bytes());
    b[4..].copy_from_slice(&(count as u32).to_le_bytes());
    b
}

/// A `GRUP` or `PGRP` chunk's first frame and frame count ([`group_prefix`] writes them).
pub fn group_range(c: &Chunk) -> Result<(usize, usize), DecodeError> {
    let p = c.payload();
    if p.len() < GROUP_PREFIX {
        return Err(c.malformed("payload too short"));
    }
    let field = |k: usize| u32::from_le_bytes(p[4 * k..4 * k + 4].try_into().expect("4")) as usize;
    Ok((field(0), field(1)))
}

/// An `indx` payload: the entry count (u32), then each group's first frame (u32) and chunk
/// offset (u64); [`index_entries`] reads it.
pub fn index_payload(entries: &[IndexEntry]) -> Vec<u8> {
    let mut payload = Vec::with_capacity(4 + 12 * entries.len());
    payload.extend((entries.len() as u32).to_le_bytes());
    for e in entries {
        payload.extend(e.first_frame.to_le_bytes());
        payload.extend(e.offset.to_le_bytes());
    }
    payload
}

/// The entries of an `indx` chunk ([`index_payload`] writes them), checked in order: first
/// frames strictly increasing from 0, offsets increasing and before the index.
pub fn index_entries(c: &Chunk) -> Result<Vec<IndexEntry>, DecodeError> {
    let p = c.payload();
    let count = p
        .get(..4)
        .map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")) as usize)
        .ok_or_else(|| c.malformed("payload too short"))?;
    if p.len() as u64 != 4 + 12 * count as u64 {
        return Err(c.malformed(format!("{} bytes do not hold {count} entries", p.len())));
    }
    let entries: Vec<IndexEntry> = p[4..]
        .chunks_exact(12)
        .map(|e| IndexEntry {
            first_frame: u32::from_le_bytes(e[..4].try_into().expect("4 bytes")),
            offset: u64::from_le_bytes(e[4..].try_into().expect("8 bytes")),
        })
        .collect();
    let ordered = entries.first().is_none_or(|e| e.first_frame == 0)
        && entries
            .windows(2)
            .all(|w| w[0].first_frame < w[1].first_frame && w[0].offset < w[1].offset)
        && entries.last().is_none_or(|e| e.offset < c.offset());
    if !ordered {
        return Err(c.malformed("entries out of order"));
    }
    Ok(entries)
}

/// A `FEND` payload: the `indx` chunk's offset, u64 (0: the file has no index);
/// [`fend_index_offset`] reads it.
pub fn fend_payload(index_offset: Option<u64>) -> [u8; 8] {
    index_offset.unwrap_or(0).to_le_bytes()
}

/// The `indx` offset a `FEND` chunk holds, `None` for 0 ([`fend_payload`] writes it).
pub fn fend_index_offset(c: &Chunk) -> Result<Option<u64>, DecodeError> {
    let p: [u8; 8] = c.payload().try_into().map_err(|_| {
        c.malformed(format!(
            "payload of {} bytes, expected 8",
            c.payload().len()
        ))
    })?;
    Ok(match u64::from_le_bytes(p) {
        0 => None,
        x => Some(x),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_is_zlibs() {
        // CRC-32 of "IEND" with no payload, as every PNG file ends: ae 42 60 82.
        assert_eq!(crc(b"IEND", &[]), 0xAE42_6082);
    }

    #[test]
    fn framer_assembles_chunks_from_any_split() {
        let mut bytes = Vec::new();
        write_chunk(&mut bytes, b"abcd", &[1, 2, 3]).unwrap();
        write_chunk(&mut bytes, b"WXYZ", &[]).unwrap();
        for split in 1..bytes.len() {
            let mut f = Framer::at(100);
            let mut got = Vec::new();
            for piece in bytes.chunks(split) {
                f.push(piece);
                while let Some(c) = f.next_chunk(MAX_CHUNK).unwrap() {
                    got.push(c);
                }
            }
            assert_eq!(got.len(), 2);
            assert_eq!((got[0].offset(), got[0].payload()), (100, &[1u8, 2, 3][..]));
            assert_eq!((got[1].name(), got[1].offset()), ("WXYZ".to_string(), 115));
            assert_eq!(f.offset(), 127);
        }
    }
}
