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
use super::positions::{Anchor, Grid, RoundedMean, Traversal, spatial_class, temporal_class};
use super::rans::{
    BitReader, BitWriter, LANES, PRECISION, RansDecoder, RansEncoder, TOKENS, Tables, TokenEntry,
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

/// Which rules a segmented layer follows: section 4.2.1's (codings 3 and 4) or section
/// 4.2.2's (codings 5 and 6, [`super::fixed`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Rules {
    /// Codings 3 and 4 (version 1.6): every earlier neighbour, 90 tables.
    Segmented,
    /// Codings 5 and 6 (version 1.7): at most four earlier neighbours, 360 tables.
    Fixed,
}

impl Rules {
    /// The rules of position coding `coding`, when it is segmented (3 to 6).
    pub fn of(coding: u8) -> Option<Rules> {
        match coding {
            GRID_RANS_CODING | FLOAT_RANS_CODING => Some(Rules::Segmented),
            super::fixed::GRID_FIXED_CODING | super::fixed::FLOAT_FIXED_CODING => {
                Some(Rules::Fixed)
            }
            _ => None,
        }
    }

    /// Frequency tables of a `PGRP`: [`TABLES`], or [`super::fixed::TABLE_SETS`] times it.
    pub fn tables(self) -> usize {
        match self {
            Rules::Segmented => TABLES,
            Rules::Fixed => super::fixed::TABLE_SETS * TABLES,
        }
    }

    /// Codes segment `j` by these rules ([`code_segment`] or [`super::fixed::code_segment`]).
    fn code_segment<C: TokenCoder>(
        self,
        traversal: &Traversal,
        j: usize,
        frames: &Frames<'_>,
        q: &mut [[i32; 3]],
        coder: &mut C,
    ) -> Result<(), (usize, C::Error)> {
        match self {
            Rules::Segmented => code_segment(traversal, j, frames, q, coder),
            Rules::Fixed => super::fixed::code_segment(traversal, j, frames, q, coder),
        }
    }
}

/// What codes a vertex's residuals in a segment: the encoder records them (computed from
/// the values it has), the decoder reads them.
pub trait TokenCoder {
    /// What a failure is.
    type Error;
    /// Whether the values are the input (the encoder: residuals are computed before they
    /// are coded) or the output (the decoder: values are computed from decoded residuals).
    const KNOWS_VALUES: bool;
    /// Codes the residuals `r` of one vertex, in contexts `contexts` (< [`TABLES`]), each
    /// negated first where `flips` says (the encoder reads `r`, the decoder writes it). A
    /// failure is kept until [`TokenCoder::check`] (the residuals after it are then
    /// meaningless, but defined).
    fn code(&mut self, contexts: [usize; 3], flips: [bool; 3], r: &mut [i32; 3]);
    /// Whether decoded grid coordinates must be within 2^24 (a grid; not float32 keys).
    fn bounded(&self) -> bool;
    /// The first failure since the last check, if any, or a coordinate `beyond` 2^24
    /// (called after each frame).
    fn check(&mut self, beyond: Option<i64>) -> Result<(), Self::Error>;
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
///
/// Section 4.2.1 defines the result, not the order of the work, and a vertex's coding
/// splits in two: its contexts and residual depend on its neighbours' residuals only
/// (`code_residual`), its prediction and value on its neighbours' values and residuals
/// (`predict`). The encoder predicts a frame, then codes its residuals. The decoder reads
/// a frame's residuals while it computes the values of the frame before, vertex by vertex
/// in one loop, so that the arithmetic of one overlaps the other's chain of dependent
/// table lookups.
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
    let (start, near) = traversal.local(j);
    let near = Near { start, near };
    let mut field = vec![[0i32; 3]; len];
    // Residuals of two frames: this one's and the next's, or the last's.
    let mut residuals = [Residuals::new(len), Residuals::new(len)];
    let mut packed = vec![[0u32; 4]; len];
    let mut moved = vec![[0i64; 4]; len];
    if let (false, Some(&first)) = (C::KNOWS_VALUES, frames.anchors.first()) {
        let class = anchor_class(first) * MAGNITUDE_CLASSES;
        for i in 0..len {
            let now = &mut residuals[0];
            code_residual(i, near.of(i), class, [0; 3], now, &mut packed, coder);
        }
    }
    for (k, &mode) in frames.anchors.iter().enumerate() {
        let (before, now) = q.split_at_mut(k * len);
        let now = &mut now[..len];
        let before = &*before;
        let anchor = frame_anchor(mode, k, before, vertices, frames, &mut field);
        let [this, other] = &mut residuals;
        let (this, other) = if k % 2 == 0 {
            (this, other)
        } else {
            (other, this)
        };
        let class = anchor_class(mode) * MAGNITUDE_CLASSES;
        let mut beyond = None;
        if C::KNOWS_VALUES {
            // Values, then residuals, of this frame; `other` holds the last frame's.
            for i in 0..len {
                predict(i, near.of(i), anchor[i], now, this, &mut moved, None);
            }
            for i in 0..len {
                code_residual(i, near.of(i), class, other.r[i], this, &mut packed, coder);
            }
        } else {
            // This frame's values, and the next frame's residuals (`other`).
            let next = frames
                .anchors
                .get(k + 1)
                .map(|&a| anchor_class(a) * MAGNITUDE_CLASSES);
            let mut bound = Some(if coder.bounded() {
                Bound::Grid(&mut beyond)
            } else {
                Bound::Wrap
            });
            for i in 0..len {
                if let Some(class) = next {
                    code_residual(i, near.of(i), class, this.r[i], other, &mut packed, coder);
                }
                predict(
                    i,
                    near.of(i),
                    anchor[i],
                    now,
                    this,
                    &mut moved,
                    bound.as_mut(),
                );
            }
        }
        coder.check(beyond).map_err(|e| (k, e))?;
    }
    Ok(())
}

/// The earlier neighbours of a segment's vertices, as ranks in the segment
/// ([`Traversal::local`]).
struct Near<'a> {
    start: &'a [u32],
    near: &'a [u32],
}

impl Near<'_> {
    /// Vertex `i`'s.
    #[inline(always)]
    fn of(&self, i: usize) -> &[u32] {
        let base = self.start[0];
        &self.near[(self.start[i] - base) as usize..(self.start[i + 1] - base) as usize]
    }
}

/// The largest neighbour count whose sums [`code_residual`] packs in 32 bits; a vertex with
/// more is summed from the residuals themselves.
const PACKED_NEIGHBOURS: usize = 127;

/// Residual magnitudes as [`code_residual`] sums them: capped at 2^10, above 8 x 127, so
/// that a capped sum is above `8k` exactly when the true one is, for `k` up to
/// [`PACKED_NEIGHBOURS`].
pub(super) const ACTIVITY_CAP: u32 = 1 << 10;

/// Bits of a packed row below the magnitude: the sign plus 1, summed (at most 2 x 127).
pub(super) const SIGN_BITS: u32 = 8;

/// A frame's residuals by rank in the segment, as coded (`r`) and as the predictions sum
/// them (`wide`: 64 bits, 4 lanes, the fourth 0, so that a neighbour's row adds as whole
/// vectors).
struct Residuals {
    r: Vec<[i32; 3]>,
    wide: Vec<[i64; 4]>,
}

impl Residuals {
    fn new(len: usize) -> Residuals {
        Residuals {
            r: vec![[0; 3]; len],
            wide: vec![[0; 4]; len],
        }
    }

    /// Sets vertex `i`'s residuals.
    #[inline(always)]
    fn set(&mut self, i: usize, r: [i32; 3]) {
        self.r[i] = r;
        self.wide[i] = lanes(r.map(|r| r as i64));
    }
}

/// Three axes in four lanes, the fourth 0.
#[inline(always)]
fn lanes<T: Copy + Default>(v: [T; 3]) -> [T; 4] {
    [v[0], v[1], v[2], T::default()]
}

/// Vertex `i`'s contexts and flips from its earlier neighbours' residuals in this frame
/// (`residuals`, and `packed`: each residual's magnitude (capped) and sign packed as
/// `min(|r|, 2^10) << 8 | (sign(r) + 1)`, 4 lanes, so that a sum over up to 127 neighbours
/// stays below 2^25) and its own in the frame before (`before`), then its residuals coded
/// (section 4.2.1):
///
/// ```text
/// context = class + 5 temporal_class(before) + spatial_class(sum |r|, count)
/// flip    = sum sign(r) < 0, or sum sign(r) = 0 and before < 0
/// ```
#[inline(always)]
fn code_residual<C: TokenCoder>(
    i: usize,
    near: &[u32],
    class: usize,
    before: [i32; 3],
    residuals: &mut Residuals,
    packed: &mut [[u32; 4]],
    coder: &mut C,
) {
    let count = near.len() as i64;
    let (mut activity, mut signs) = ([0i64; 3], [0i64; 3]);
    if near.len() <= PACKED_NEIGHBOURS {
        let mut sums = [0u32; 4];
        for &u in near {
            let row = &packed[u as usize];
            for a in 0..4 {
                sums[a] += row[a];
            }
        }
        (activity, signs) = unpack(sums, count);
    } else {
        for a in 0..3 {
            let r = |u: &u32| residuals.r[*u as usize][a] as i64;
            activity[a] = near.iter().map(|u| r(u).abs()).sum();
            signs[a] = near.iter().map(|u| r(u).signum()).sum();
        }
    }
    let (contexts, flips) = contexts_and_flips(class, activity, signs, count, before);
    let mut r = residuals.r[i];
    coder.code(contexts, flips, &mut r);
    packed[i] = sign_row(r);
    // The encoder's residuals were set when they were predicted.
    if !C::KNOWS_VALUES {
        residuals.set(i, r);
    }
}

/// A vertex's packed row for its neighbours' contexts: `min(|r|, 2^10) << 8 | (sgn(r) + 1)`
/// an axis, 4 lanes.
#[inline(always)]
pub(super) fn sign_row(r: [i32; 3]) -> [u32; 4] {
    lanes(r.map(|r| r.unsigned_abs().min(ACTIVITY_CAP) << SIGN_BITS | (r.signum() + 1) as u32))
}

/// `sum |r|` (capped as [`sign_row`] caps each) and `sum sgn(r)` an axis, from the sum of
/// `count` neighbours' [`sign_row`]s.
#[inline(always)]
pub(super) fn unpack(sums: [u32; 4], count: i64) -> ([i64; 3], [i64; 3]) {
    (
        std::array::from_fn(|a| (sums[a] >> SIGN_BITS) as i64),
        std::array::from_fn(|a| (sums[a] & ((1 << SIGN_BITS) - 1)) as i64 - count),
    )
}

/// The contexts and flips of a vertex's three residuals (sections 4.2.1 and 4.2.2), from its
/// neighbours' `activity` (`sum |r|`) and `signs` (`sum sgn(r)`) over `count` of them, and
/// its own residuals in the frame before; `class` is the table offset of the frame.
#[inline(always)]
pub(super) fn contexts_and_flips(
    class: usize,
    activity: [i64; 3],
    signs: [i64; 3],
    count: i64,
    before: [i32; 3],
) -> ([usize; 3], [bool; 3]) {
    (
        std::array::from_fn(|a| {
            class + temporal_class(before[a]) * 5 + spatial_class(activity[a], count)
        }),
        std::array::from_fn(|a| (signs[a] < 0) | ((signs[a] == 0) & (before[a] < 0))),
    )
}

/// Frame `k`'s anchor field over a segment: an earlier frame of `before` is its own, the
/// others are computed into `field` ([`anchor_field`]).
pub(super) fn frame_anchor<'f>(
    mode: Anchor,
    k: usize,
    before: &'f [[i32; 3]],
    vertices: &[u32],
    frames: &Frames<'_>,
    field: &'f mut [[i32; 3]],
) -> &'f [[i32; 3]] {
    let len = field.len();
    match mode {
        Anchor::Frame(d) => &before[(k - d as usize) * len..(k - d as usize + 1) * len],
        _ => {
            anchor_field(mode, k, before, len, vertices, frames, field);
            field
        }
    }
}

/// How [`predict`] decodes: on a grid (keeping the first coordinate beyond 2^24) or on
/// float32 keys (modulo 2^32).
enum Bound<'b> {
    Grid(&'b mut Option<i64>),
    Wrap,
}

/// Vertex `i`'s prediction from its earlier neighbours' motion from the anchor (`moved`)
/// and their residuals in this frame, section 4.2.1:
///
/// ```text
/// prediction = anchor + rdiv(sum moved, count) + rdiv(sum r, 2 count)   (anchor when count = 0)
/// ```
///
/// then the encoder's residual `value - prediction` (`decode` is `None`; it sets vertex
/// `i`'s in `residuals`), or the decoder's value `prediction + r`; both modulo 2^32.
#[inline(always)]
fn predict(
    i: usize,
    near: &[u32],
    anchor: [i32; 3],
    now: &mut [[i32; 3]],
    residuals: &mut Residuals,
    moved: &mut [[i64; 4]],
    decode: Option<&mut Bound<'_>>,
) {
    let (mut motion, mut sum) = ([0i64; 4], [0i64; 4]);
    for &u in near {
        let (m, r) = (&moved[u as usize], &residuals.wide[u as usize]);
        for a in 0..4 {
            motion[a] += m[a];
            sum[a] += r[a];
        }
    }
    let means = RoundedMean::new(near.len() as i64)
        .sum_of_means([motion[0], motion[1], motion[2]], [sum[0], sum[1], sum[2]]);
    let prediction: [i64; 3] = std::array::from_fn(|a| anchor[a] as i64 + means[a]);
    match decode {
        None => {
            let r = std::array::from_fn(|a| (now[i][a] as i64 - prediction[a]) as i32);
            residuals.set(i, r);
        }
        Some(bound) => {
            let q: [i64; 3] = std::array::from_fn(|a| prediction[a] + residuals.r[i][a] as i64);
            if let Bound::Grid(beyond) = bound {
                let far = q.into_iter().max_by_key(|q| q.abs()).expect("3 axes");
                if far.abs() > MAX_QUANTISED {
                    beyond.get_or_insert(far);
                }
            }
            now[i] = q.map(|q| q as i32);
        }
    }
    moved[i] = lanes(std::array::from_fn(|a| now[i][a] as i64 - anchor[a] as i64));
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
    symbols: Vec<(u16, u8, u32)>,
    counts: &'a mut [[u64; TOKENS]],
}

impl TokenCoder for Recorder<'_> {
    type Error = std::convert::Infallible;
    const KNOWS_VALUES: bool = true;
    fn code(&mut self, contexts: [usize; 3], flips: [bool; 3], r: &mut [i32; 3]) {
        for a in 0..3 {
            let coded = if flips[a] { r[a].wrapping_neg() } else { r[a] };
            let (t, raw, _) = tokenize(coded);
            self.counts[contexts[a]][t as usize] += 1;
            self.symbols.push((contexts[a] as u16, t, raw));
        }
    }
    fn bounded(&self) -> bool {
        false
    }
    fn check(&mut self, _: Option<i64>) -> Result<(), Self::Error> {
        Ok(())
    }
}

/// The part of a `PGRP` payload after the anchors, by `rules` (codings 3 to 6): the
/// tables ([`Rules::tables`]), each segment's two stream lengths, then the streams. `q` holds the group's grid points
/// (frame-major, N each, by vertex index); `traversal` is in the segments of `PGRD`.
pub fn encode_streams(
    rules: Rules,
    traversal: &Traversal,
    frames_in: &Frames<'_>,
    q: &[[i32; 3]],
) -> Result<Vec<u8>, CodingError> {
    let order = traversal.order();
    let n = order.len();
    let s = traversal.segments();
    let c = frames_in.anchors.len();
    let mut counts = vec![[0u64; TOKENS]; rules.tables()];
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
        rules
            .code_segment(traversal, j, frames_in, &mut local, &mut recorder)
            .map_err(|(_, e)| match e {})?;
        coded.push(recorder.symbols);
    }
    let mut out = Vec::new();
    let mut tables = Tables::new(rules.tables());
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

/// The decoder's side of one segment. Its failures are kept, without branches in the way
/// of the tokens, until the frame's [`TokenCoder::check`].
struct Reader<'a> {
    tables: &'a Tables,
    rans: RansDecoder<'a>,
    raw: BitReader,
    float_bits: bool,
    /// A context used without a table.
    absent: Option<usize>,
}

impl TokenCoder for Reader<'_> {
    type Error = String;
    const KNOWS_VALUES: bool = false;
    #[inline(always)]
    fn code(&mut self, m: [usize; 3], flips: [bool; 3], r: &mut [i32; 3]) {
        if !(self.tables.present(m[0]) & self.tables.present(m[1]) & self.tables.present(m[2])) {
            let absent = m.into_iter().find(|&m| !self.tables.present(m));
            self.absent = self.absent.or(absent);
        }
        let t = self.rans.get3(self.tables, m).map(TokenEntry::of);
        let raw = self.raw.get3(t.map(TokenEntry::raw_bits));
        for a in 0..3 {
            let coded = t[a].residual(raw[a]);
            // Negated as (c ^ f) - f, f all ones when flipped.
            let f = (flips[a] as i32).wrapping_neg();
            r[a] = (coded ^ f).wrapping_sub(f);
        }
    }

    fn bounded(&self) -> bool {
        !self.float_bits
    }

    fn check(&mut self, beyond: Option<i64>) -> Result<(), String> {
        if let Some(context) = self.absent {
            return Err(format!(
                "a residual in context {context}, which has no table"
            ));
        }
        if self.rans.ended_early() {
            return Err("its rANS stream ends early".into());
        }
        if self.raw.ended_early() {
            return Err("its raw bits end early".into());
        }
        if let Some(q) = beyond {
            return Err(format!("a grid coordinate of {q} is beyond 2^24"));
        }
        Ok(())
    }
}

/// Decodes the part of a `PGRP` payload after the anchors, by `rules` (codings 3 to 6), into
/// the group's grid points, segment by segment, each frame-major (its vertices a frame, in
/// rank order); `traversal` is in the segments of `PGRD`. Segments decode on the threads of
/// the `parallel` feature. `Err` says what is wrong.
pub fn decode_streams(
    rules: Rules,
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
    let mut tables = Tables::new(rules.tables());
    for m in 0..rules.tables() {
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
            absent: None,
        };
        rules
            .code_segment(traversal, j, frames, local, &mut reader)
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
pub(super) mod tests {
    use super::*;

    /// A w x w sheet of vertices, two triangles per cell.
    pub(in crate::coding) fn sheet(w: u32) -> (usize, Vec<[u32; 3]>) {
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

    /// Decodes what the encoder writes of `q` (frame-major, N each) with `anchors`, by each
    /// rules in each of `segments`, and checks it is `q` again; cut short, an error.
    fn round_trip(t: &[[u32; 3]], q: &[[i32; 3]], anchors: &[Anchor], segments: &[usize]) {
        let c = anchors.len();
        let n = q.len() / c;
        let rig: Vec<[i32; 3]> = q.iter().map(|p| [p[0] + 3, p[1] - 2, p[2] / 2]).collect();
        let frames = Frames {
            anchors,
            rig: Some(&rig),
            vertices: n,
        };
        let grid = Grid::new([0.0; 3], 0.01).unwrap();
        for (rules, &s) in [Rules::Segmented, Rules::Fixed]
            .into_iter()
            .flat_map(|r| segments.iter().map(move |s| (r, s)))
        {
            let traversal = Traversal::in_segments(n, t, s);
            let bytes = encode_streams(rules, &traversal, &frames, q).unwrap();
            let back =
                decode_streams(rules, &bytes, &grid, &traversal, &frames, Vec::new()).unwrap();
            // Segment by segment, each frame-major in rank order.
            let mut expected = Vec::new();
            for j in 0..s {
                for k in 0..c {
                    for &v in &traversal.order()[traversal.ranks(j)] {
                        expected.push(q[k * n + v as usize]);
                    }
                }
            }
            assert_eq!(back, expected, "{rules:?}, {s} segments, {anchors:?}");
            // Cut short anywhere: an error, never a panic or a wrong answer accepted.
            for cut in [1, 10, bytes.len() / 2, bytes.len() - 1] {
                assert!(
                    decode_streams(rules, &bytes[..cut], &grid, &traversal, &frames, Vec::new())
                        .is_err()
                );
            }
        }
    }

    #[test]
    fn segments_round_trip_with_every_anchor() {
        let (n, t) = sheet(20);
        let q = wave(n, 6);
        use Anchor::*;
        round_trip(
            &t,
            &q,
            &[None, Frame(1), Linear, Rig, RigMotion, Frame(3)],
            &[1, 3, 7],
        );
        // The first frame's anchor sets its contexts too.
        round_trip(
            &t,
            &q,
            &[Rig, RigMotion, Frame(1), Linear, Frame(2), None],
            &[1, 2],
        );
    }

    /// Vertices 0 and 201 both touch the 200 rim vertices 1 ..= 200: coded from vertex 0,
    /// vertex 201 comes after all of them (200 earlier neighbours, past the packed sums'
    /// 127).
    pub(in crate::coding) fn hubs() -> (usize, Vec<[u32; 3]>) {
        let mut t = Vec::new();
        for i in 1..200u32 {
            t.push([0, i, i + 1]);
            t.push([201, i + 1, i]);
        }
        (202, t)
    }

    /// `c` frames of `n` values (so residuals) of every size below 2^24, signs mixed.
    pub(in crate::coding) fn mixed(n: usize, c: usize, seed: u64) -> Vec<[i32; 3]> {
        let mut s = seed;
        (0..c * n)
            .map(|_| {
                std::array::from_fn(|_| {
                    s = s
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    let v = (s >> 40) as i32 >> ((s >> 28) % 24);
                    if s & 1 == 1 { -v } else { v }
                })
            })
            .collect()
    }

    #[test]
    fn hubs_and_large_residuals_round_trip() {
        let (n, t) = hubs();
        let q = mixed(n, 4, 3);
        use Anchor::*;
        round_trip(&t, &q, &[None, Frame(1), Linear, Frame(2)], &[1, 2]);
    }

    /// Records what [`code_segment`] asks of an encoder.
    pub(in crate::coding) struct Spy(pub Vec<([usize; 3], [bool; 3], [i32; 3])>);

    impl TokenCoder for Spy {
        type Error = std::convert::Infallible;
        const KNOWS_VALUES: bool = true;
        fn code(&mut self, contexts: [usize; 3], flips: [bool; 3], r: &mut [i32; 3]) {
            self.0.push((contexts, flips, *r));
        }
        fn bounded(&self) -> bool {
            false
        }
        fn check(&mut self, _: Option<i64>) -> Result<(), Self::Error> {
            Ok(())
        }
    }

    #[test]
    fn contexts_are_section_4_2_1s_with_hubs_and_large_residuals() {
        let (n, t) = hubs();
        let q = mixed(n, 3, 11);
        let anchors = [Anchor::None, Anchor::Frame(1), Anchor::Linear];
        let frames = Frames {
            anchors: &anchors,
            rig: None,
            vertices: n,
        };
        let traversal = Traversal::in_segments(n, &t, 1);
        let q = &q;
        let mut local: Vec<[i32; 3]> = (0..3)
            .flat_map(|k| {
                traversal
                    .order()
                    .iter()
                    .map(move |&v| q[k * n + v as usize])
            })
            .collect();
        let mut spy = Spy(Vec::new());
        code_segment(&traversal, 0, &frames, &mut local, &mut spy).unwrap();
        // The classes from the recorded residuals, in i64 as the section states them.
        let (start, near) = traversal.local(0);
        assert!((0..n).any(|i| start[i + 1] - start[i] > 127));
        for (k, anchor) in anchors.iter().enumerate() {
            for i in 0..n {
                let (contexts, flips, _) = spy.0[k * n + i];
                let before = if k == 0 {
                    [0; 3]
                } else {
                    spy.0[(k - 1) * n + i].2
                };
                let near =
                    &near[(start[i] - start[0]) as usize..(start[i + 1] - start[0]) as usize];
                for a in 0..3 {
                    let r = |u: &u32| spy.0[k * n + *u as usize].2[a] as i64;
                    let activity: i64 = near.iter().map(|u| r(u).abs()).sum();
                    let signs: i64 = near.iter().map(|u| r(u).signum()).sum();
                    let kk = near.len() as i64;
                    let spatial = if kk == 0 {
                        0
                    } else {
                        [0, kk, 3 * kk, 8 * kk]
                            .iter()
                            .filter(|&&x| activity > x)
                            .count()
                    };
                    let temporal = [before[a] != 0, before[a].abs() > 2]
                        .iter()
                        .filter(|&&x| x)
                        .count();
                    let context = 15 * anchor_class(*anchor) + 5 * temporal + spatial;
                    assert_eq!(contexts[a], context, "frame {k}, vertex {i}, axis {a}");
                    let flip = signs < 0 || (signs == 0 && before[a] < 0);
                    assert_eq!(flips[a], flip, "frame {k}, vertex {i}, axis {a}");
                }
            }
        }
    }
}
