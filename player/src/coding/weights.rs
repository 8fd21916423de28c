//! The weights (`WGHT`): dense N x h float32 (weight coding 0), or at most K influences per
//! vertex as integers on the simplex, predicted from an earlier "parent" vertex (weight
//! coding 1, `format-spec.md` section 4.1).

use super::{CodingError, invalid};
use crate::chunk::Chunk;
use crate::error::DecodeError;
use crate::header::{MAX_FINE_WEIGHT_BITS, WeightCoding};
use crate::stream::{self, Compress};
use crate::varint::{VarintReader, put_varint, zigzag};

/// Sparse quantised weights: vertex i has `counts[i]` influences on strictly increasing
/// handles, with integer weights `q >= 1` summing to `2^bits`, so `w = q / 2^bits` (exact in
/// f32) and a vertex's weights sum exactly to one. Each vertex's integers are predicted from
/// its parent's, an earlier vertex.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct QuantisedWeights {
    bits: u8,
    handles_in_rig: usize,
    counts: Vec<u8>,
    handles: Vec<u32>,
    q: Vec<u32>,
    parents: Vec<u32>,
}

/// Where each vertex's influences start in the flat handle and weight lists, with the total at
/// the end: `starts[i]..starts[i + 1]` are vertex i's.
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

/// Spreads each vertex's influences (`counts[i]` of them, packed one vertex after another)
/// to slots `i K ..`, the unused slots on handle 0 with weight 0, in the lists themselves:
/// vertex i moves from `starts[i]` to `i K >= starts[i]`, the last vertex first, so nothing is
/// overwritten before it has moved. The counts are at most K and sum to the lists' length
/// (checked by [`QuantisedWeights::new`]).
fn pad(
    counts: &[u8],
    k: usize,
    mut handles: Vec<u32>,
    mut values: Vec<f32>,
) -> (Vec<u32>, Vec<f32>) {
    let (mut end, padded) = (handles.len(), counts.len() * k);
    // Exactly N K (a plain resize would double the capacity).
    handles.reserve_exact(padded - end);
    values.reserve_exact(padded - end);
    handles.resize(padded, 0);
    values.resize(padded, 0.0);
    for (i, &c) in counts.iter().enumerate().rev() {
        let c = c as usize;
        let start = end - c;
        handles.copy_within(start..end, i * k);
        values.copy_within(start..end, i * k);
        handles[i * k + c..(i + 1) * k].fill(0);
        values[i * k + c..(i + 1) * k].fill(0.0);
        end = start;
    }
    (handles, values)
}

impl QuantisedWeights {
    /// Checks everything a decoder checks: `bits` in 1..=24 (1..=16 for weight coding 1, which
    /// [`WeightCoding::quantised`] picks when it can); N >= 1 vertices, each with 1 to
    /// min(h, 255) influences; handles strictly increasing per vertex and `< h`; integer
    /// weights `>= 1` summing to `2^bits` per vertex; `parents[i] < i` (vertex 0's entry is
    /// ignored and written as 0).
    pub fn new(
        bits: u8,
        handles_in_rig: usize,
        counts: Vec<u8>,
        handles: Vec<u32>,
        q: Vec<u32>,
        parents: Vec<u32>,
    ) -> Result<QuantisedWeights, CodingError> {
        let what = "quantised weights";
        if bits == 0 || bits > MAX_FINE_WEIGHT_BITS {
            return Err(invalid(
                what,
                format!("precision {bits} bits is outside 1..={MAX_FINE_WEIGHT_BITS}"),
            ));
        }
        let n = counts.len();
        if n == 0 {
            return Err(invalid(what, "no vertices"));
        }
        if parents.len() != n {
            return Err(invalid(
                what,
                format!("{} parents for {n} vertices", parents.len()),
            ));
        }
        let k_max = handles_in_rig.min(255);
        if let Some(i) = counts.iter().position(|&c| c == 0 || c as usize > k_max) {
            return Err(invalid(
                what,
                format!("vertex {i} has {} influences (1..={k_max})", counts[i]),
            ));
        }
        let starts = influence_starts(&counts);
        let total = starts[n];
        if handles.len() != total || q.len() != total {
            return Err(invalid(
                what,
                format!(
                    "{} handles and {} weights for {total} influences",
                    handles.len(),
                    q.len()
                ),
            ));
        }
        let one = 1u64 << bits;
        for i in 0..n {
            let range = starts[i]..starts[i + 1];
            let hs = &handles[range.clone()];
            if hs.windows(2).any(|w| w[0] >= w[1])
                || hs.iter().any(|&j| j as usize >= handles_in_rig)
            {
                return Err(invalid(
                    what,
                    format!("vertex {i}'s handles are not increasing and below {handles_in_rig}"),
                ));
            }
            let qs = &q[range];
            if qs.contains(&0) || qs.iter().map(|&v| v as u64).sum::<u64>() != one {
                return Err(invalid(
                    what,
                    format!("vertex {i}'s weights are not positive integers summing to 2^{bits}"),
                ));
            }
            if i > 0 && parents[i] as usize >= i {
                return Err(invalid(
                    what,
                    format!("vertex {i}'s parent {} is not earlier", parents[i]),
                ));
            }
        }
        let mut parents = parents;
        parents[0] = 0;
        Ok(QuantisedWeights {
            bits,
            handles_in_rig,
            counts,
            handles,
            q,
            parents,
        })
    }

    /// Precision b: weights are multiples of `2^-b`.
    pub fn bits(&self) -> u8 {
        self.bits
    }
    /// h, the rig's handle count.
    pub fn handles_in_rig(&self) -> usize {
        self.handles_in_rig
    }
    /// Influences per vertex.
    pub fn counts(&self) -> &[u8] {
        &self.counts
    }
    /// Handles of all influences, vertex after vertex.
    pub fn handles(&self) -> &[u32] {
        &self.handles
    }
    /// Integer weights of all influences, vertex after vertex.
    pub fn q(&self) -> &[u32] {
        &self.q
    }
    /// The earlier vertex each vertex is predicted from (vertex 0: 0, unused).
    pub fn parents(&self) -> &[u32] {
        &self.parents
    }
    /// N.
    pub fn vertices(&self) -> usize {
        self.counts.len()
    }
    /// K, the largest number of influences of a vertex.
    pub fn influences(&self) -> usize {
        self.counts.iter().copied().max().unwrap_or(0) as usize
    }

    /// The same weights predicted from other parents (checked as in [`QuantisedWeights::new`]).
    pub fn with_parents(self, parents: Vec<u32>) -> Result<QuantisedWeights, CodingError> {
        QuantisedWeights::new(
            self.bits,
            self.handles_in_rig,
            self.counts,
            self.handles,
            self.q,
            parents,
        )
    }

    /// The padded N x K layout the skinning routine takes: (K, handles, weights), each vertex's
    /// influences in handle order, then unused slots on handle 0 with weight 0. The weight of
    /// an influence is `q * 2^-b`, exact in f32.
    pub fn dequantise(&self) -> (usize, Vec<u32>, Vec<f32>) {
        let (scale, k) = (self.scale(), self.influences());
        let values = self.q.iter().map(|&q| q as f32 * scale).collect();
        let (handles, values) = pad(&self.counts, k, self.handles.clone(), values);
        (k, handles, values)
    }

    /// [`QuantisedWeights::dequantise`], reusing this value's own lists for the padded ones
    /// (what a decoder does: no second copy of the weights while it lays them out).
    pub fn into_dequantised(self) -> (usize, Vec<u32>, Vec<f32>) {
        let (scale, k) = (self.scale(), self.influences());
        // u32 to f32 of the same size: collected in place.
        let values = self.q.into_iter().map(|q| q as f32 * scale).collect();
        let (handles, values) = pad(&self.counts, k, self.handles, values);
        (k, handles, values)
    }

    /// `2^-b`.
    fn scale(&self) -> f32 {
        1.0 / (1u32 << self.bits) as f32
    }

    /// The weight-coding-1 `WGHT` payload: bits, K, then one integer stream of counts (one byte
    /// per vertex), handles (the first, then each gap minus one), parents (`i - 1 - p_i`) and
    /// weights (all but each vertex's last: against the parent's integer on the same handle,
    /// or `q - 1` where the parent has none).
    pub fn encode(&self, compress: &mut dyn Compress) -> std::io::Result<Vec<u8>> {
        let mut out = vec![self.bits, self.influences() as u8];
        let mut raw = self.counts.clone();
        let starts = influence_starts(&self.counts);
        let n = self.counts.len();
        for i in 0..n {
            let mut prev: Option<u32> = None;
            for &j in &self.handles[starts[i]..starts[i + 1]] {
                put_varint(&mut raw, prev.map_or(j, |p| j - p - 1));
                prev = Some(j);
            }
        }
        for i in 1..n {
            put_varint(&mut raw, (i - 1 - self.parents[i] as usize) as u32);
        }
        let mut pred = vec![0u32; self.handles_in_rig];
        for i in 0..n {
            let parent = (i > 0).then(|| self.parents[i] as usize);
            if let Some(p) = parent {
                for s in starts[p]..starts[p + 1] {
                    pred[self.handles[s] as usize] = self.q[s];
                }
            }
            for s in starts[i]..starts[i + 1] - 1 {
                let (j, q) = (self.handles[s] as usize, self.q[s]);
                match pred[j] {
                    0 => put_varint(&mut raw, q - 1),
                    p => put_varint(&mut raw, zigzag(q as i32 - p as i32)),
                }
            }
            if let Some(p) = parent {
                for s in starts[p]..starts[p + 1] {
                    pred[self.handles[s] as usize] = 0;
                }
            }
        }
        out.extend(stream::pack(&raw, compress)?);
        Ok(out)
    }

    /// Reads a `WGHT` chunk of weight coding 1 or 2 (`coding`, which bounds the precision) of
    /// a file with `vertices` vertices and `handles` handles.
    pub fn decode(
        chunk: &Chunk,
        coding: WeightCoding,
        vertices: usize,
        handles: usize,
    ) -> Result<QuantisedWeights, DecodeError> {
        let (bits, k) = match chunk.payload().get(..2) {
            Some(&[b, k]) => (b, k as usize),
            _ => return Err(chunk.malformed("payload too short")),
        };
        let most = coding.max_bits();
        if bits == 0 || bits > most {
            return Err(chunk.malformed(format!(
                "weight precision {bits} bits (1..={most} in weight coding {})",
                coding.name()
            )));
        }
        if k == 0 || k > handles {
            return Err(
                chunk.malformed(format!("{k} influences per vertex with {handles} handles"))
            );
        }
        let raw = stream::unpack(chunk, 2, vertices + 5 * vertices + 10 * vertices * k)?;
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
        if counts.iter().all(|&c| (c as usize) < k) {
            return Err(chunk.malformed(format!("K = {k}, but no vertex has {k} influences")));
        }
        Ok(QuantisedWeights {
            bits,
            handles_in_rig: handles,
            counts,
            handles: idx,
            q,
            parents,
        })
    }
}

/// The weight-coding-0 `WGHT` payload: N x h f32, row-major, compressed.
pub fn encode_dense(weights: &[f32], compress: &mut dyn Compress) -> std::io::Result<Vec<u8>> {
    compress.compress(&stream::f32_bytes(weights.iter().copied()))
}

/// Reads a weight-coding-0 `WGHT` chunk: the weights as stored (N x h, row-major).
pub fn decode_dense(
    chunk: &Chunk,
    vertices: usize,
    handles: usize,
) -> Result<Vec<f32>, DecodeError> {
    stream::f32_values(
        chunk,
        &stream::decompress_from(chunk, 0, 4 * vertices * handles)?,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn padded_weights_are_the_same_borrowed_or_in_place() {
        // Three vertices of 2, 1 and 3 influences over 5 handles, 2-bit weights (quarters).
        let w = QuantisedWeights::new(
            2,
            5,
            vec![2, 1, 3],
            vec![1, 4, 2, 0, 1, 3],
            vec![1, 3, 4, 2, 1, 1],
            vec![0, 0, 1],
        )
        .unwrap();
        let expected = (
            3,
            vec![1, 4, 0, 2, 0, 0, 0, 1, 3],
            vec![0.25, 0.75, 0.0, 1.0, 0.0, 0.0, 0.5, 0.25, 0.25],
        );
        assert_eq!(w.dequantise(), expected);
        assert_eq!(w.into_dequantised(), expected);
    }
}
