//! Position codings 3 and 4 (`format-spec.md`, section 4.2.1, version 1.6): the grid points
//! of codings 1 and 2 with the same anchors and the same spatial prediction, coded for speed.
//!
//! - The traversal order is cut into `S` *segments* of consecutive vertices
//!   ([`Traversal::in_segments`]); a vertex's prediction uses only the earlier neighbours of its own
//!   segment, so every segment of a group decodes on its own, on its own thread.
//! - Each residual `r` becomes a token of [`super::rans`] coded with one of 45 static
//!   frequency tables (the magnitude context of coding 1), plus raw bits. The sign context of
//!   coding 1 becomes a *flip*: `r` is negated before coding when the neighbours' residuals
//!   lean negative (or, when they do not lean, the vertex's own residual in the frame before
//!   was negative), so the tables learn how often a residual agrees with its surroundings.
//!
//! The encoder ([`encode_streams`]) and the decoder ([`decode_streams`]) share one routine,
//! [`code_segment`], so their predictions cannot differ.

use super::CodingError;
use super::positions::{Anchor, Grid, Traversal, rdiv, spatial_class, temporal_class};
use super::rans::{
    BitReader, BitWriter, LANES, PRECISION, RansDecoder, RansEncoder, TOKENS, Tables, detokenize,
    normalise_to, raw_bits, tokenize,
};
use crate::header::MAX_QUANTISED;
use crate::varint::{VarintReader, put_varint};

/// Position coding 3 of `PGRD`: grid points (as coding 1), in segments, rANS-coded.
pub const GRID_RANS_CODING: u8 = 3;

/// Position coding 4 of `PGRD`: float32 keys (as coding 2, lossless), in segments, rANS-coded.
pub const FLOAT_RANS_CODING: u8 = 4;

/// The most segments a file may have (`PGRD`'s second byte).
pub const MAX_SEGMENTS: usize = 64;

/// Vertices a segment should have at least, when the encoder picks the segment count.
pub const SEGMENT_VERTICES: usize = 2048;

/// The segment count the encoder writes for N vertices: one per [`SEGMENT_VERTICES`], at
/// least 1 and at most 8 (enough for the threads of a player, few enough that the cuts
/// cost little: each cut costs a few per cent of the layer's bytes).
pub fn segments_for(n: usize) -> usize {
    (n / SEGMENT_VERTICES).clamp(1, 8)
}

/// What codes one residual of a segment: the encoder records `value - prediction`, the
/// decoder reads it and sets `value`.
pub trait TokenCoder {
    /// What a failure is.
    type Error;
    /// Codes the residual of `value` on axis `axis` given `prediction`, in context
    /// `context` (< [`TABLES`]), negated first when `flip`; returns the residual (not
    /// negated).
    fn code(
        &mut self,
        axis: usize,
        context: usize,
        flip: bool,
        prediction: i64,
        value: &mut i32,
    ) -> Result<i32, Self::Error>;
}

/// The grid's view of a segment's group: its anchors, and the rig's frames on the grid where
/// an anchor reads them (frame-major, N each, by vertex index).
pub struct Frames<'a> {
    /// Each frame's anchor.
    pub anchors: &'a [Anchor],
    /// The rig's frames of the group on the grid, when an anchor uses them.
    pub rig: Option<&'a [[i32; 3]]>,
    /// N.
    pub vertices: usize,
}

/// Codes segment `j` over every frame of the group: `q` holds its grid points, frame-major,
/// `len` per frame in rank order (the encoder's input, the decoder's output); `order` the
/// traversal order (for the rig's frames, which are by vertex index).
pub fn code_segment<C: TokenCoder>(
    traversal: &Traversal,
    j: usize,
    frames: &Frames<'_>,
    q: &mut [[i32; 3]],
    coder: &mut C,
) -> Result<(), (usize, C::Error)> {
    let ranks = traversal.ranks(j);
    let len = ranks.len();
    let vertices = &traversal.order()[ranks.clone()];
    let (start, near_all) = traversal.local(j);
    let base = start[0];
    let mut field = vec![[0i32; 3]; len];
    let mut previous = vec![[0i32; 3]; len];
    let mut residual = vec![[0i32; 3]; len];
    for (k, &mode) in frames.anchors.iter().enumerate() {
        let (before, now) = q.split_at_mut(k * len);
        let now = &mut now[..len];
        let before = &*before;
        // An earlier frame is its own anchor field; the others are computed.
        let anchor: &[[i32; 3]] = match mode {
            Anchor::Frame(d) => &before[(k - d as usize) * len..(k - d as usize + 1) * len],
            _ => {
                anchor_field(mode, k, before, len, vertices, frames, &mut field);
                &field
            }
        };
        let class = anchor_class(mode) * MAGNITUDE_CLASSES;
        for i in 0..len {
            let near = &near_all[(start[i] - base) as usize..(start[i + 1] - base) as usize];
            let count = near.len() as i64;
            let (mut moved, mut sum, mut activity, mut signs) =
                ([0i64; 3], [0i64; 3], [0i64; 3], [0i64; 3]);
            for &u in near {
                let u = u as usize;
                for a in 0..3 {
                    moved[a] += now[u][a] as i64 - anchor[u][a] as i64;
                    let r = residual[u][a] as i64;
                    sum[a] += r;
                    activity[a] += r.abs();
                    signs[a] += r.signum();
                }
            }
            for a in 0..3 {
                let prediction = if count == 0 {
                    anchor[i][a] as i64
                } else {
                    anchor[i][a] as i64 + rdiv(moved[a], count) + rdiv(sum[a], 2 * count)
                };
                let before = previous[i][a];
                let context =
                    class + temporal_class(before) * 5 + spatial_class(activity[a], count);
                let flip = (signs[a] < 0) | ((signs[a] == 0) & (before < 0));
                residual[i][a] = coder
                    .code(a, context, flip, prediction, &mut now[i][a])
                    .map_err(|e| (k, e))?;
            }
        }
        std::mem::swap(&mut previous, &mut residual);
    }
    Ok(())
}

/// Classes of a residual's size (as coding 1's magnitude contexts, without the axis): 3
/// temporal x 5 spatial.
pub const MAGNITUDE_CLASSES: usize = 15;

/// Classes of a frame's anchor: none, the frame before, linear, an earlier frame, the rig,
/// the rig's motion (residuals after each differ in size).
pub const ANCHOR_CLASSES: usize = 6;

/// Frequency tables of a group: one a magnitude class and anchor class,
/// `context = 15 * anchor class + 5 * temporal class + spatial class`.
pub const TABLES: usize = ANCHOR_CLASSES * MAGNITUDE_CLASSES;

/// The class of an anchor: 0 none, 1 the frame before (`Frame(1)`), 2 linear, 3 an earlier
/// frame (`Frame(d)`, `d >= 2`), 4 the rig, 5 the rig's motion.
#[inline]
pub fn anchor_class(a: Anchor) -> usize {
    match a {
        Anchor::None => 0,
        Anchor::Frame(1) => 1,
        Anchor::Linear => 2,
        Anchor::Frame(_) => 3,
        Anchor::Rig => 4,
        Anchor::RigMotion => 5,
    }
}

/// Frame `k`'s anchor field over a segment (`len` vertices): `before` holds the segment's
/// frames before `k` (frame-major, `len` each).
fn anchor_field(
    mode: Anchor,
    k: usize,
    before: &[[i32; 3]],
    len: usize,
    vertices: &[u32],
    frames: &Frames<'_>,
    out: &mut [[i32; 3]],
) {
    let frame = |back: usize| &before[(k - back) * len..(k - back + 1) * len];
    let n = frames.vertices;
    let rig =
        |f: usize, i: usize| frames.rig.expect("the rig on the grid")[f * n + vertices[i] as usize];
    let clamp = |x: i64| x.clamp(i32::MIN as i64, i32::MAX as i64) as i32;
    match mode {
        Anchor::None => out.fill([0; 3]),
        Anchor::Frame(d) => out.copy_from_slice(frame(d as usize)),
        Anchor::Linear => {
            let (a1, a2) = (frame(1), frame(2));
            for i in 0..len {
                out[i] = std::array::from_fn(|a| clamp(2 * a1[i][a] as i64 - a2[i][a] as i64));
            }
        }
        Anchor::Rig => {
            for i in 0..len {
                out[i] = rig(k, i);
            }
        }
        Anchor::RigMotion => {
            let last = frame(1);
            for i in 0..len {
                let (now, then) = (rig(k, i), rig(k - 1, i));
                out[i] = std::array::from_fn(|a| {
                    clamp(last[i][a] as i64 + now[a] as i64 - then[a] as i64)
                });
            }
        }
    }
}

/// The encoder's side: residuals as (context, token, raw bits) in decoding order.
struct Recorder<'a> {
    symbols: Vec<(u8, u8, u32)>,
    counts: &'a mut [[u64; TOKENS]],
}

impl TokenCoder for Recorder<'_> {
    type Error = std::convert::Infallible;
    fn code(
        &mut self,
        _axis: usize,
        context: usize,
        flip: bool,
        prediction: i64,
        value: &mut i32,
    ) -> Result<i32, Self::Error> {
        // Modulo 2^32, as in coding 1 and 2.
        let r = (*value as i64 - prediction) as i32;
        let coded = if flip { r.wrapping_neg() } else { r };
        let (t, raw, _) = tokenize(coded);
        self.counts[context][t as usize] += 1;
        self.symbols.push((context as u8, t, raw));
        Ok(r)
    }
}

/// The part of a `PGRP` payload after the anchors, in coding 3 or 4: the 45 tables, each
/// segment's two stream lengths, then the streams. `q` holds the group's grid points
/// (frame-major, N each, by vertex index); `traversal` is in the segments of `PGRD`.
pub fn encode_streams(
    traversal: &Traversal,
    frames_in: &Frames<'_>,
    q: &[[i32; 3]],
) -> Result<Vec<u8>, CodingError> {
    let order = traversal.order();
    let n = order.len();
    let s = traversal.segments();
    let c = frames_in.anchors.len();
    let mut counts = vec![[0u64; TOKENS]; TABLES];
    let mut coded = Vec::with_capacity(s);
    for j in 0..s {
        let ranks = traversal.ranks(j);
        let mut local: Vec<[i32; 3]> = (0..c)
            .flat_map(|k| {
                order[ranks.clone()]
                    .iter()
                    .map(move |&v| q[k * n + v as usize])
            })
            .collect();
        let mut recorder = Recorder {
            symbols: Vec::with_capacity(3 * local.len()),
            counts: &mut counts,
        };
        code_segment(traversal, j, frames_in, &mut local, &mut recorder)
            .map_err(|(_, e)| match e {})?;
        coded.push(recorder.symbols);
    }
    let mut out = Vec::new();
    let mut tables = Tables::new(TABLES);
    for (m, c) in counts.iter().enumerate() {
        let total: u64 = c.iter().sum();
        if total == 0 {
            out.push(0);
            continue;
        }
        // As fine as the counts warrant: the bit length of their total, at most 12.
        let bits = (64 - total.leading_zeros()).min(PRECISION);
        let f = normalise_to(c, bits).expect("counted");
        out.push(f.len() as u8);
        out.push(bits as u8);
        for &x in &f {
            put_varint(&mut out, x as u32);
        }
        let scaled: Vec<u16> = f.iter().map(|&x| x << (PRECISION - bits)).collect();
        tables.set(m, &scaled).expect("normalised");
    }
    let mut streams = Vec::with_capacity(s);
    for symbols in &coded {
        let mut rans = RansEncoder::new();
        // Three symbols a vertex, axis by axis: lane = axis.
        for (k, &(m, t, _)) in symbols.iter().enumerate().rev() {
            let (f, c) = tables.range(m as usize, t);
            rans.put(k % LANES, f, c);
        }
        let mut bits = BitWriter::default();
        for &(_, t, raw) in symbols {
            bits.put(raw, raw_bits(t));
        }
        streams.push((rans.finish(), bits.finish()));
    }
    for (rans, raw) in &streams {
        out.extend((rans.len() as u32).to_le_bytes());
        out.extend((raw.len() as u32).to_le_bytes());
    }
    for (rans, raw) in streams {
        out.extend(rans);
        out.extend(raw);
    }
    Ok(out)
}

/// The decoder's side of one segment.
struct Reader<'a> {
    tables: &'a Tables,
    rans: RansDecoder<'a>,
    raw: BitReader,
    float_bits: bool,
}

impl TokenCoder for Reader<'_> {
    type Error = String;
    #[inline]
    fn code(
        &mut self,
        axis: usize,
        context: usize,
        flip: bool,
        prediction: i64,
        value: &mut i32,
    ) -> Result<i32, String> {
        if !self.tables.present(context) {
            return Err(format!(
                "a residual in context {context}, which has no table"
            ));
        }
        let t = self
            .rans
            .get(axis, self.tables, context)
            .ok_or("its rANS stream ends early")?;
        let raw = self.raw.get(raw_bits(t)).ok_or("its raw bits end early")?;
        let coded = detokenize(t, raw);
        let r = if flip { coded.wrapping_neg() } else { coded };
        let q = prediction + r as i64;
        if !self.float_bits && q.abs() > MAX_QUANTISED {
            return Err(format!("a grid coordinate of {q} is beyond 2^24"));
        }
        // Coding 4 wraps modulo 2^32; on a grid q is within 2^24.
        *value = q as i32;
        Ok(r)
    }
}

/// Decodes the part of a `PGRP` payload after the anchors (coding 3 or 4) into the group's
/// grid points, segment by segment, each frame-major (its vertices a frame, in rank order);
/// `traversal` is in the segments of `PGRD`. Segments decode on the threads of the `parallel` feature. `Err` says what is
/// wrong.
pub fn decode_streams(
    bytes: &[u8],
    grid: &Grid,
    traversal: &Traversal,
    frames: &Frames<'_>,
    mut q: Vec<[i32; 3]>,
) -> Result<Vec<[i32; 3]>, String> {
    let order = traversal.order();
    let n = order.len();
    let c = frames.anchors.len();
    let s = traversal.segments();
    let mut rest = bytes;
    let mut tables = Tables::new(TABLES);
    for m in 0..TABLES {
        let (&len, after) = rest.split_first().ok_or("the frequency tables end early")?;
        rest = after;
        if len == 0 {
            continue;
        }
        if len as usize > TOKENS {
            return Err(format!("table {m} has {len} tokens (at most {TOKENS})"));
        }
        let (&bits, after) = rest.split_first().ok_or("the frequency tables end early")?;
        rest = after;
        if !(1..=PRECISION as u8).contains(&bits) {
            return Err(format!(
                "table {m} has a precision of {bits} bits (1 ..= 12)"
            ));
        }
        let mut r = VarintReader::new(rest);
        let mut freq = Vec::with_capacity(len as usize);
        for _ in 0..len {
            let f = r.next_unsigned().map_err(|e| format!("table {m}: {e}"))?;
            if f > 1 << bits {
                return Err(format!("table {m}: a frequency of {f} in {bits} bits"));
            }
            freq.push((f << (PRECISION - bits as u32)) as u16);
        }
        rest = &rest[r.position()..];
        tables
            .set(m, &freq)
            .map_err(|e| format!("table {m}: {e}"))?;
    }
    if rest.len() < 8 * s {
        return Err("the stream lengths end early".into());
    }
    let (lengths, mut data) = rest.split_at(8 * s);
    let mut streams = Vec::with_capacity(s);
    for j in 0..s {
        let l = |k: usize| {
            u32::from_le_bytes(
                lengths[8 * j + 4 * k..8 * j + 4 * k + 4]
                    .try_into()
                    .expect("4"),
            ) as usize
        };
        let (a, b) = (l(0), l(1));
        if data.len() < a || data.len() - a < b {
            return Err(format!("segment {j}'s streams run past the payload"));
        }
        let (rans, after) = data.split_at(a);
        let (raw, after) = after.split_at(b);
        data = after;
        streams.push((rans, raw));
    }
    if !data.is_empty() {
        return Err(format!(
            "{} bytes after the last segment's streams",
            data.len()
        ));
    }
    let float_bits = grid.coding() == super::positions::FLOAT_CODING;
    let decode = |(j, local): (usize, &mut [[i32; 3]])| -> Result<(), String> {
        let (rans, raw) = streams[j];
        let mut reader = Reader {
            tables: &tables,
            rans: RansDecoder::new(rans).map_err(|e| format!("segment {j}: {e}"))?,
            raw: BitReader::new(raw),
            float_bits,
        };
        code_segment(traversal, j, frames, local, &mut reader)
            .map_err(|(k, e)| format!("segment {j}, frame {k} of the group: {e}"))?;
        reader
            .rans
            .finished()
            .map_err(|e| format!("segment {j}: {e}"))?;
        reader
            .raw
            .finished()
            .map_err(|e| format!("segment {j}: {e}"))
    };
    q.clear();
    q.resize(n * c, [0; 3]);
    let mut blocks = Vec::with_capacity(s);
    let mut rest = &mut q[..];
    for j in 0..s {
        let (block, after) = rest.split_at_mut(c * traversal.ranks(j).len());
        blocks.push((j, block));
        rest = after;
    }
    #[cfg(feature = "parallel")]
    {
        use rayon::prelude::*;
        blocks.into_par_iter().try_for_each(decode)?;
    }
    #[cfg(not(feature = "parallel"))]
    blocks.into_iter().try_for_each(decode)?;
    Ok(q)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A w x w sheet of vertices, two triangles per cell.
    fn sheet(w: u32) -> (usize, Vec<[u32; 3]>) {
        let mut t = Vec::new();
        for y in 0..w - 1 {
            for x in 0..w - 1 {
                let v = y * w + x;
                t.push([v, v + 1, v + w]);
                t.push([v + 1, v + w + 1, v + w]);
            }
        }
        ((w * w) as usize, t)
    }

    /// A wave over the sheet, on a grid.
    fn wave(n: usize, c: usize) -> Vec<[i32; 3]> {
        let w = (n as f64).sqrt() as usize;
        (0..c * n)
            .map(|i| {
                let (k, v) = (i / n, i % n);
                let (x, y) = ((v % w) as f64, (v / w) as f64);
                let z = 40.0 * ((x * 0.3 + k as f64 * 0.2).sin() + (y * 0.2).cos());
                [(x * 100.0) as i32, (y * 100.0) as i32, z as i32]
            })
            .collect()
    }

    #[test]
    fn segments_round_trip_with_every_anchor() {
        let (n, t) = sheet(20);
        let c = 6;
        let q = wave(n, c);
        let rig: Vec<[i32; 3]> = q.iter().map(|p| [p[0] + 3, p[1] - 2, p[2] / 2]).collect();
        let anchors = [
            Anchor::None,
            Anchor::Frame(1),
            Anchor::Linear,
            Anchor::Rig,
            Anchor::RigMotion,
            Anchor::Frame(3),
        ];
        let frames = Frames {
            anchors: &anchors,
            rig: Some(&rig),
            vertices: n,
        };
        let grid = Grid::new([0.0; 3], 0.01).unwrap();
        for s in [1, 3, 7] {
            let traversal = Traversal::in_segments(n, &t, s);
            let bytes = encode_streams(&traversal, &frames, &q).unwrap();
            let back = decode_streams(&bytes, &grid, &traversal, &frames, Vec::new()).unwrap();
            // Segment by segment, each frame-major in rank order.
            let mut expected = Vec::new();
            for j in 0..s {
                for k in 0..c {
                    for &v in &traversal.order()[traversal.ranks(j)] {
                        expected.push(q[k * n + v as usize]);
                    }
                }
            }
            assert_eq!(back, expected, "{s} segments");
            // Cut short anywhere: an error, never a panic or a wrong answer accepted.
            for cut in [1, 10, bytes.len() / 2, bytes.len() - 1] {
                assert!(
                    decode_streams(&bytes[..cut], &grid, &traversal, &frames, Vec::new()).is_err()
                );
            }
        }
    }
}
