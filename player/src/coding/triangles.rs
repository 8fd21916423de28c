//! The topology: `tric` (1.1, delta-coded: per triangle `a - a_prev`, `b - a`, `c - a`, an
//! integer stream) and `topo` (1.0, raw u32). Present so a player can draw or write meshes;
//! skinning does not need it.

use super::{CodingError, invalid};
use crate::chunk::Chunk;
use crate::error::DecodeError;
use crate::stream::{self, Compress};
use crate::varint::{VarintReader, put_varint, zigzag};

/// Checks that every index is `< vertices`.
pub fn check(triangles: &[[u32; 3]], vertices: usize) -> Result<(), CodingError> {
    match triangles
        .iter()
        .position(|t| t.iter().any(|&k| k as usize >= vertices))
    {
        Some(t) => Err(invalid(
            "triangles",
            format!(
                "triangle {t} ({:?}) indexes past the {vertices} vertices",
                triangles[t]
            ),
        )),
        None => Ok(()),
    }
}

/// The `tric` payload (after [`check`]).
pub fn encode(triangles: &[[u32; 3]], compress: &mut dyn Compress) -> std::io::Result<Vec<u8>> {
    let mut raw = Vec::with_capacity(triangles.len() * 4);
    let mut prev = 0i64;
    for t in triangles {
        let a = t[0] as i64;
        for d in [a - prev, t[1] as i64 - a, t[2] as i64 - a] {
            put_varint(&mut raw, zigzag(d as i32));
        }
        prev = a;
    }
    stream::pack(&raw, compress)
}

/// Reads a `tric` chunk of `triangles` triangles over `vertices` vertices.
pub fn decode(
    chunk: &Chunk,
    triangles: usize,
    vertices: usize,
) -> Result<Vec<[u32; 3]>, DecodeError> {
    let raw = stream::unpack(chunk, 0, 15 * triangles)?;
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

/// Reads a `topo` chunk (1.0): `3T` u32, compressed.
pub fn decode_topo(
    chunk: &Chunk,
    triangles: usize,
    vertices: usize,
) -> Result<Vec<[u32; 3]>, DecodeError> {
    let raw = stream::decompress_from(chunk, 0, 12 * triangles)?;
    let t: Vec<[u32; 3]> = raw
        .chunks_exact(12)
        .map(|b| {
            std::array::from_fn(|k| {
                u32::from_le_bytes(b[4 * k..4 * k + 4].try_into().expect("4 bytes"))
            })
        })
        .collect();
    if t.iter().flatten().any(|&k| k as usize >= vertices) {
        return Err(chunk.malformed("triangle index out of range"));
    }
    Ok(t)
}
