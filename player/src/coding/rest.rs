//! The rest pose (`REST`): float32 positions (rest coding 0), or a uniform grid (rest coding 1):
//! `r_i = o + s q_i` per axis, the grid coordinates delta-coded in vertex order.

use super::{CodingError, invalid};
use crate::chunk::Chunk;
use crate::error::DecodeError;
use crate::header::MAX_QUANTISED;
use crate::stream::{self, Compress};
use crate::varint::{VarintReader, put_varint, zigzag};

/// Rest positions on a grid: `r_i = origin + step * q_i` per axis.
#[derive(Clone, Debug, PartialEq)]
pub struct QuantisedRest {
    origin: [f32; 3],
    step: f32,
    q: Vec<[i32; 3]>,
}

impl QuantisedRest {
    /// Checks that the origin is finite, the step finite and positive, and every grid
    /// coordinate within `2^24` steps.
    pub fn new(
        origin: [f32; 3],
        step: f32,
        q: Vec<[i32; 3]>,
    ) -> Result<QuantisedRest, CodingError> {
        if !origin.iter().all(|x| x.is_finite()) {
            return Err(invalid("rest grid", "non-finite origin"));
        }
        if !(step.is_finite() && step > 0.0) {
            return Err(invalid(
                "rest grid",
                format!("step {step} is not positive and finite"),
            ));
        }
        if let Some(i) = q
            .iter()
            .position(|v| v.iter().any(|&x| (x as i64).abs() > MAX_QUANTISED))
        {
            return Err(invalid(
                "rest grid",
                format!("vertex {i} is beyond 2^24 steps"),
            ));
        }
        Ok(QuantisedRest { origin, step, q })
    }

    /// Grid origin `o`.
    pub fn origin(&self) -> [f32; 3] {
        self.origin
    }
    /// Grid step `s`.
    pub fn step(&self) -> f32 {
        self.step
    }
    /// Grid coordinates `q_i`.
    pub fn q(&self) -> &[[i32; 3]] {
        &self.q
    }
    /// N.
    pub fn len(&self) -> usize {
        self.q.len()
    }
    /// True without vertices.
    pub fn is_empty(&self) -> bool {
        self.q.is_empty()
    }

    /// The rest positions a decoder reconstructs, `o[a] + s * (f32) q[a]`: an f32 product,
    /// then an f32 sum (two roundings, never fused).
    pub fn dequantise(&self) -> Vec<[f32; 3]> {
        self.q
            .iter()
            .map(|q| std::array::from_fn(|a| self.origin[a] + self.step * q[a] as f32))
            .collect()
    }

    /// The `REST` payload: origin, step, then the integer stream of `q_i - q_(i-1)`.
    pub fn encode(&self, compress: &mut dyn Compress) -> std::io::Result<Vec<u8>> {
        let mut out = Vec::new();
        for v in self.origin.iter().chain([&self.step]) {
            out.extend(v.to_le_bytes());
        }
        let mut raw = Vec::with_capacity(self.q.len() * 4);
        let mut prev = [0i32; 3];
        for q in &self.q {
            for a in 0..3 {
                put_varint(&mut raw, zigzag(q[a] - prev[a]));
            }
            prev = *q;
        }
        out.extend(stream::pack(&raw, compress)?);
        Ok(out)
    }

    /// Reads a rest-coding-1 `REST` chunk of a file with `vertices` vertices.
    pub fn decode(chunk: &Chunk, vertices: usize) -> Result<QuantisedRest, DecodeError> {
        let head = chunk
            .payload()
            .get(..16)
            .ok_or_else(|| chunk.malformed("payload too short"))?;
        let f = stream::f32_values(chunk, head)?;
        if f[3] <= 0.0 {
            return Err(chunk.malformed("grid step is not positive"));
        }
        let raw = stream::unpack(chunk, 16, 15 * vertices)?;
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
}

/// The rest-coding-0 `REST` payload: `3N` f32, compressed.
pub fn encode_f32(rest: &[[f32; 3]], compress: &mut dyn Compress) -> std::io::Result<Vec<u8>> {
    compress.compress(&stream::f32_bytes(rest.iter().flatten().copied()))
}

/// Reads a rest-coding-0 `REST` chunk.
pub fn decode_f32(chunk: &Chunk, vertices: usize) -> Result<Vec<[f32; 3]>, DecodeError> {
    let v = stream::f32_values(chunk, &stream::decompress_from(chunk, 0, 12 * vertices)?)?;
    Ok(v.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect())
}
