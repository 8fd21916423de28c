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
    let (head, mut src) = frame_header(data, expected).map_err(|e| bad(e.into()))?;
    let mut decoder = FrameDecoder::new();
    decoder.set_max_window_size(history(expected));
    decoder
        .reset(&mut head.as_slice())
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

/// The history a frame of `expected` bytes can need: its size, at least zstd's smallest
/// window (1 KiB), rounded up to a power of two.
fn history(expected: usize) -> u64 {
    (expected as u64).max(1 << 10).next_power_of_two()
}

/// Splits a zstd frame into its header, as the decoder is to read it, and its blocks,
/// applying section 3.2's rules on the header: a frame that names a dictionary is refused,
/// and a window larger than the frame's `expected` content is lowered to [`history`] (no
/// match can reach further back than the content itself), so that a legal but large window
/// never makes the decoder reserve more than the content needs.
fn frame_header(data: &[u8], expected: usize) -> Result<(Vec<u8>, &[u8]), &'static str> {
    const MAGIC: [u8; 4] = [0x28, 0xB5, 0x2F, 0xFD];
    if data.len() < 5 || data[..4] != MAGIC {
        return Err("not a zstd frame (a compressed field is exactly one zstd frame)");
    }
    let descriptor = data[4];
    let single_segment = descriptor & 0x20 != 0;
    let dictionary_bytes = [0, 1, 2, 4][usize::from(descriptor & 3)];
    let content_bytes = match descriptor >> 6 {
        0 => usize::from(single_segment),
        1 => 2,
        2 => 4,
        _ => 8,
    };
    let window_at = 5;
    let dictionary_at = window_at + usize::from(!single_segment);
    let len = dictionary_at + dictionary_bytes + content_bytes;
    let mut head = data
        .get(..len)
        .ok_or("zstd frame header cut short")?
        .to_vec();
    if head[dictionary_at..dictionary_at + dictionary_bytes]
        .iter()
        .any(|&b| b != 0)
    {
        return Err("the zstd frame names a dictionary (compressed fields use none)");
    }
    if !single_segment {
        let exponent = u32::from(head[window_at] >> 3);
        let base = 1u64 << (10 + exponent);
        let window = base + base / 8 * u64::from(head[window_at] & 7);
        let needed = history(expected);
        if window > needed {
            // needed = 2^(10 + e): exponent e, mantissa 0.
            head[window_at] = ((needed.trailing_zeros() - 10) as u8) << 3;
        }
    }
    Ok((head, &data[len..]))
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
