//! Compressed payloads (`format-spec.md`, section 3.1: one zstd frame whose decompressed size
//! is fixed by the spec, running to the end of its payload) and the integer streams of the
//! quantised codings (section 4.1: `u32` raw length, then a compressed payload of varints).
//!
//! Decompression is pure Rust (`ruzstd`) and never produces more than the size expected;
//! compression is the encoder's business, through [`Compress`].

use ruzstd::decoding::{BlockDecodingStrategy, FrameDecoder};

use crate::chunk::Chunk;
use crate::error::DecodeError;

/// Compresses one payload into one zstd frame (RFC 8878): what an encoder supplies to the
/// codings' writers (the player itself never compresses).
pub trait Compress {
    /// One zstd frame holding `raw`.
    fn compress(&mut self, raw: &[u8]) -> std::io::Result<Vec<u8>>;
}

/// Decompresses `data`, which must be exactly one zstd frame holding exactly `expected` bytes,
/// for `chunk`'s errors. Decoding stops as soon as the frame holds more than `expected`.
pub fn decompress(chunk: &Chunk, data: &[u8], expected: usize) -> Result<Vec<u8>, DecodeError> {
    let bad = |reason: String| chunk.malformed(reason);
    let mut src = data;
    let mut decoder = FrameDecoder::new();
    // A window larger than the content is legal but never needed: bound what it may allocate.
    decoder.set_max_window_size((expected as u64).max(1 << 23));
    decoder
        .reset(&mut src)
        .map_err(|e| bad(format!("zstd frame header: {e}")))?;
    let declared = decoder.content_size();
    if declared != 0 && declared != expected as u64 {
        return Err(bad(format!("holds {declared} bytes, expected {expected}")));
    }
    let mut out = Vec::with_capacity(expected);
    loop {
        decoder
            .decode_blocks(&mut src, BlockDecodingStrategy::UptoBytes(1 << 20))
            .map_err(|e| bad(format!("zstd: {e}")))?;
        if let Some(bytes) = decoder.collect() {
            if out.len() + bytes.len() > expected {
                return Err(bad(format!(
                    "holds more than the {expected} bytes expected"
                )));
            }
            out.extend_from_slice(&bytes);
        }
        if decoder.is_finished() {
            if let Some(bytes) = decoder.collect() {
                if out.len() + bytes.len() > expected {
                    return Err(bad(format!(
                        "holds more than the {expected} bytes expected"
                    )));
                }
                out.extend_from_slice(&bytes);
            }
            break;
        }
    }
    if !src.is_empty() {
        return Err(bad(format!(
            "{} bytes after the zstd frame (a compressed field runs to the end of its payload)",
            src.len()
        )));
    }
    if out.len() != expected {
        return Err(bad(format!(
            "holds {} bytes, expected {expected}",
            out.len()
        )));
    }
    Ok(out)
}

/// Decompresses `chunk.payload()[skip..]` (see [`decompress`]).
pub fn decompress_from(
    chunk: &Chunk,
    skip: usize,
    expected: usize,
) -> Result<Vec<u8>, DecodeError> {
    let data = chunk
        .payload()
        .get(skip..)
        .ok_or_else(|| chunk.malformed("payload too short"))?;
    decompress(chunk, data, expected)
}

/// Reads the integer stream at `payload[skip..]`: its `u32` raw length `L`, refused above
/// `max` before anything is decompressed, then the `L` bytes.
pub fn unpack(chunk: &Chunk, skip: usize, max: usize) -> Result<Vec<u8>, DecodeError> {
    let len = chunk
        .payload()
        .get(skip..skip + 4)
        .map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")) as usize)
        .ok_or_else(|| chunk.malformed("payload too short"))?;
    if len > max {
        return Err(chunk.malformed(format!(
            "integer stream of {len} bytes, at most {max} possible"
        )));
    }
    decompress_from(chunk, skip + 4, len)
}

/// An integer stream as written: `u32` raw length, then the compressed bytes.
pub fn pack(raw: &[u8], compress: &mut dyn Compress) -> std::io::Result<Vec<u8>> {
    let body = compress.compress(raw)?;
    let mut out = Vec::with_capacity(4 + body.len());
    out.extend((raw.len() as u32).to_le_bytes());
    out.extend(body);
    Ok(out)
}

/// Little-endian f32 values of `bytes`, refusing NaN and infinity (`format-spec.md`, section
/// 1).
pub fn f32_values(chunk: &Chunk, bytes: &[u8]) -> Result<Vec<f32>, DecodeError> {
    let v: Vec<f32> = bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().expect("4 bytes")))
        .collect();
    if v.iter().any(|x| !x.is_finite()) {
        return Err(chunk.malformed("non-finite value"));
    }
    Ok(v)
}

/// Little-endian bytes of f32 values.
pub fn f32_bytes(values: impl Iterator<Item = f32>) -> Vec<u8> {
    values.flat_map(f32::to_le_bytes).collect()
}
