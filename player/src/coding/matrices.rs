//! The handle matrices of a group of frames (`GRUP`, after its first frame and count):
//! float32 (matrix coding 0), or integers on two steps predicted within the group (matrix
//! coding 1, `format-spec.md` section 4.1).

use super::{CodingError, invalid};
use crate::chunk::Chunk;
use crate::error::DecodeError;
use crate::header::MAX_QUANTISED;
use crate::skinning::Affine;
use crate::stream::{self, Compress};
use crate::varint::{VarintReader, put_varint, zigzag};

/// Quantised handle matrices: element e is `q * steps[0]` in the linear part (columns 0..3) and
/// `q * steps[1]` in the translation (column 3).
#[derive(Clone, Debug, PartialEq)]
pub struct QuantisedMatrices {
    steps: [f32; 2],
    q: Vec<[i32; 12]>,
}

/// The step of matrix element `e` (row-major 3x4): `steps[1]` for the translation column.
#[inline]
pub fn matrix_step(steps: [f32; 2], e: usize) -> f32 {
    if e % 4 == 3 { steps[1] } else { steps[0] }
}

impl QuantisedMatrices {
    /// Checks that both steps are finite and positive and every integer within `2^24`.
    pub fn new(steps: [f32; 2], q: Vec<[i32; 12]>) -> Result<QuantisedMatrices, CodingError> {
        if !steps.iter().all(|s| s.is_finite() && *s > 0.0) {
            return Err(invalid(
                "quantised matrices",
                format!("steps {steps:?} are not positive and finite"),
            ));
        }
        if let Some(k) = q
            .iter()
            .position(|m| m.iter().any(|&x| (x as i64).abs() > MAX_QUANTISED))
        {
            return Err(invalid(
                "quantised matrices",
                format!("matrix {k} has an element beyond 2^24 steps"),
            ));
        }
        Ok(QuantisedMatrices { steps, q })
    }

    /// Steps of the linear part and of the translation.
    pub fn steps(&self) -> [f32; 2] {
        self.steps
    }
    /// Integer matrices, frame-major (`q[p * h + j]`).
    pub fn q(&self) -> &[[i32; 12]] {
        &self.q
    }

    /// The matrices a decoder reconstructs: `q * s`, one f32 product per element.
    pub fn dequantise(&self) -> Vec<Affine> {
        self.q
            .iter()
            .map(|q| std::array::from_fn(|e| q[e] as f32 * matrix_step(self.steps, e)))
            .collect()
    }
}

/// Prediction of a quantised matrix element from the group's earlier frames, in exact integer
/// arithmetic: order 0 (none), 1 (previous frame) or 2 (`2 q_(k-1) - q_(k-2)`); a frame with
/// fewer earlier frames in its group uses the highest order it can.
#[inline]
pub fn predict(order: u8, history: &[[i32; 12]], h: usize, f: usize, j: usize, e: usize) -> i64 {
    let at = |back: usize| history[(f - back) * h + j][e] as i64;
    match (order as usize).min(f) {
        0 => 0,
        1 => at(1),
        _ => 2 * at(1) - at(2),
    }
}

/// A group's integers as the varint stream of residuals with prediction `order`.
pub fn residual_stream(q: &[[i32; 12]], h: usize, order: u8) -> Vec<u8> {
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

/// The matrix-coding-1 body of a group (after its first frame and count): the two steps, the
/// prediction order, the integer stream of residuals. `order` forces a prediction order;
/// `None` picks the one whose stream compresses smallest.
pub fn encode_quantised_group(
    steps: [f32; 2],
    group: &[[i32; 12]],
    h: usize,
    order: Option<u8>,
    compress: &mut dyn Compress,
) -> std::io::Result<Vec<u8>> {
    let orders: Vec<u8> = match order {
        Some(o) => vec![o.min(2)],
        None => vec![0, 1, 2],
    };
    let mut best: Option<(u8, Vec<u8>)> = None;
    for o in orders {
        let body = stream::pack(&residual_stream(group, h, o), compress)?;
        if best.as_ref().is_none_or(|(_, b)| body.len() < b.len()) {
            best = Some((o, body));
        }
    }
    let (order, body) = best.expect("at least one order");
    let mut out = Vec::with_capacity(9 + body.len());
    for s in steps {
        out.extend(s.to_le_bytes());
    }
    out.push(order);
    out.extend(body);
    Ok(out)
}

/// The matrix-coding-0 body of a group: `count * h * 12` f32, compressed.
pub fn encode_f32_group(group: &[Affine], compress: &mut dyn Compress) -> std::io::Result<Vec<u8>> {
    compress.compress(&stream::f32_bytes(group.iter().flatten().copied()))
}

/// Decodes a quantised group body (at payload offset 8) into `count * h` matrices.
pub fn decode_quantised_group(
    chunk: &Chunk,
    handles: usize,
    count: usize,
) -> Result<Vec<Affine>, DecodeError> {
    let head = chunk
        .payload()
        .get(8..17)
        .ok_or_else(|| chunk.malformed("payload too short"))?;
    let steps = stream::f32_values(chunk, &head[..8])?;
    let steps = [steps[0], steps[1]];
    if steps.iter().any(|&s| s <= 0.0) {
        return Err(chunk.malformed("matrix step is not positive"));
    }
    let order = head[8];
    if order > 2 {
        return Err(chunk.malformed(format!("unknown prediction order {order}")));
    }
    let raw = stream::unpack(chunk, 17, 5 * 12 * handles * count)?;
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
    let m = QuantisedMatrices { steps, q }.dequantise();
    if m.iter().flatten().any(|x| !x.is_finite()) {
        return Err(chunk.malformed("a matrix element q * s overflows f32"));
    }
    Ok(m)
}

/// Decodes a float32 group body (at payload offset 8) into `count * h` matrices.
pub fn decode_f32_group(
    chunk: &Chunk,
    handles: usize,
    count: usize,
) -> Result<Vec<Affine>, DecodeError> {
    let raw = stream::decompress_from(chunk, 8, 48 * handles * count)?;
    let v = stream::f32_values(chunk, &raw)?;
    Ok(v.chunks_exact(12)
        .map(|m| m.try_into().expect("12 values"))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prediction_orders_by_hand() {
        // One handle, four frames of element values 10, 12, 14, 16 (a ramp): order 2 leaves
        // residuals 10, 2, 0, 0 for every element.
        let q: Vec<[i32; 12]> = (0..4).map(|f| [10 + 2 * f; 12]).collect();
        let raw = residual_stream(&q, 1, 2);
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
