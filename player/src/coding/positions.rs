//! The position layer (`PGRD`, `PGRP`; `format-spec.md` section 4.2, version 1.2): every
//! frame's positions on a uniform grid, `x = o + s q` per axis, predicted in time and in
//! space and range-coded (section [`super::range`]).
//!
//! Vertices are coded in a breadth-first traversal of the mesh ([`Traversal`]). Frame `k` of
//! a group names an *anchor* `A` ([`Anchor`]): nothing, an earlier frame of the group, the
//! linear extrapolation of the two before it, the rig's own frame on the grid, or the previous
//! frame moved by the rig. Vertex `v`'s prediction corrects the anchor by how its already
//! decoded neighbours `D(v)` moved away from theirs:
//!
//! ```text
//! pred(v) = A(v) + rdiv(sum_{u in D(v)} (q(u) - A(u)), |D(v)|) + rdiv(sum_{u in D(v)} e(u), 2 |D(v)|)
//! rdiv(x, k) = floor((2x + k) / 2k)
//! ```
//!
//! (`pred(v) = A(v)` when `D(v)` is empty; `e(u)` the neighbours' residuals in this frame:
//! half their mean is what the motion correction left over), per axis in exact integers.
//! The residual `q(v) - pred(v)` is coded in one of 45 adaptive magnitude contexts (the axis,
//! how large the neighbours' residuals were, how large this vertex's was in the frame before)
//! and one of 27 sign contexts (the axis, the neighbours' signs, the vertex's sign before).
//! The encoder and the decoder ([`code_frame`]) and the encoder's estimates
//! ([`estimate_frame`]) share one prediction, so they cannot differ.

use super::range::{Decoder as RangeDecoder, Encoder as RangeEncoder, Integers};
use super::{CodingError, invalid};
use crate::chunk::{Chunk, group_prefix, group_range};
use crate::error::DecodeError;
use crate::header::MAX_QUANTISED;

pub use super::fixed::{FLOAT_FIXED_CODING, GRID_FIXED_CODING};
pub use super::segments::{FLOAT_RANS_CODING, GRID_RANS_CODING, MAX_SEGMENTS, Rules};
use super::segments::{Frames, decode_streams, encode_streams};

/// Position coding 1 of `PGRD`: positions on a uniform grid, `x = o + s q`.
pub const GRID_CODING: u8 = 1;

/// Position coding 2 of `PGRD`: the float32 positions themselves, bit for bit (lossless): `q`
/// is the order-preserving integer [`float_key`] of each coordinate's bits.
pub const FLOAT_CODING: u8 = 2;

/// The farthest back a [`Anchor::Frame`] reaches.
pub const MAX_DISTANCE: usize = 255;

/// Bytes of a `PGRP` payload before its frames' anchors: first frame, count, origin, step.
pub const GROUP_HEAD: usize = 24;

/// Magnitude contexts of the residual coder: 3 temporal classes x 5 spatial classes x 3 axes.
pub const CONTEXTS: usize = 45;

/// Sign contexts: 3 classes of the neighbours' residual signs x 3 of the vertex's sign in the
/// frame before x 3 axes.
pub const SIGN_CONTEXTS: usize = 27;

/// What frame `k` of a group is predicted from, before the spatial correction.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Anchor {
    /// `A = 0`: the frame from its own decoded neighbours alone (mode 0).
    None,
    /// `A = q_(k-d)`: an earlier frame of the group, `1 <= d <= min(k, 255)` (mode 1).
    Frame(u8),
    /// `A = 2 q_(k-1) - q_(k-2)`: linear extrapolation, `k >= 2` (mode 2).
    Linear,
    /// `A = R_k`: the rig's frame on the grid (mode 3).
    Rig,
    /// `A = q_(k-1) + R_k - R_(k-1)`: the previous frame moved as the rig moves, `k >= 1`
    /// (mode 4).
    RigMotion,
}

impl Anchor {
    /// The two bytes of the anchor in `PGRP`: mode, then distance (0 unless mode 1).
    pub fn to_bytes(self) -> [u8; 2] {
        match self {
            Anchor::None => [0, 0],
            Anchor::Frame(d) => [1, d],
            Anchor::Linear => [2, 0],
            Anchor::Rig => [3, 0],
            Anchor::RigMotion => [4, 0],
        }
    }

    /// Reads an anchor of frame `k` (0-based in its group); `Err` says what is wrong.
    pub fn from_bytes(bytes: [u8; 2], k: usize) -> Result<Anchor, String> {
        let a = match bytes {
            [0, 0] => Anchor::None,
            [1, d] => Anchor::Frame(d),
            [2, 0] => Anchor::Linear,
            [3, 0] => Anchor::Rig,
            [4, 0] => Anchor::RigMotion,
            [m @ 0..=4, d] => return Err(format!("mode {m} with distance {d} (must be 0)")),
            [m, _] => return Err(format!("unknown anchor mode {m}")),
        };
        a.check(k)?;
        Ok(a)
    }

    /// Whether frame `k` of a group may use this anchor (the frames it reads exist).
    pub fn check(self, k: usize) -> Result<(), String> {
        let ok = match self {
            Anchor::None | Anchor::Rig => true,
            Anchor::Frame(d) => d >= 1 && d as usize <= k,
            Anchor::Linear => k >= 2,
            Anchor::RigMotion => k >= 1,
        };
        if ok {
            Ok(())
        } else {
            Err(format!("anchor {self:?} for frame {k} of its group"))
        }
    }

    /// Whether the anchor reads the rig's frames.
    pub fn uses_rig(self) -> bool {
        matches!(self, Anchor::Rig | Anchor::RigMotion)
    }
}

/// The order-preserving integer of an f32's bits: `b` for a sign bit of 0, `!(b & 0x7FFFFFFF)`
/// (that is `-(b & 0x7FFFFFFF) - 1`) for a sign bit of 1, so that -0 (key -1) and +0 (key 0)
/// stay apart and larger floats have larger keys.
#[inline]
pub fn float_key(x: f32) -> i32 {
    let b = x.to_bits();
    if b >> 31 == 0 {
        b as i32
    } else {
        !((b & 0x7FFF_FFFF) as i32)
    }
}

/// The f32 of a key (the inverse of [`float_key`] on every i32).
#[inline]
pub fn key_float(k: i32) -> f32 {
    if k >= 0 {
        f32::from_bits(k as u32)
    } else {
        f32::from_bits((!k) as u32 | 0x8000_0000)
    }
}

/// The grid of a group: `x[a] = origin[a] + step * q[a]` (position coding 1), or the
/// float32 keys themselves, `x[a] = key_float(q[a])` (position coding 2, lossless).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grid {
    origin: [f32; 3],
    step: f32,
    float_bits: bool,
}

impl Grid {
    /// Checks that the origin is finite and the step finite and positive.
    pub fn new(origin: [f32; 3], step: f32) -> Result<Grid, CodingError> {
        if !(origin.iter().all(|x| x.is_finite()) && step.is_finite() && step > 0.0) {
            return Err(invalid(
                "position grid",
                format!("origin {origin:?} and step {step} must be finite, the step positive"),
            ));
        }
        Ok(Grid {
            origin,
            step,
            float_bits: false,
        })
    }

    /// The lossless "grid" of position coding 2: every f32 is a point (origin 0, step 1 in
    /// `PGRP`, unused).
    pub fn float32() -> Grid {
        Grid {
            origin: [0.0; 3],
            step: 1.0,
            float_bits: true,
        }
    }

    /// The `PGRD` position coding this grid belongs to: [`GRID_CODING`] or [`FLOAT_CODING`].
    pub fn coding(&self) -> u8 {
        if self.float_bits {
            FLOAT_CODING
        } else {
            GRID_CODING
        }
    }

    /// Whether `q` is a point of this grid: within 2^24 steps (coding 1); any i32 (coding 2).
    #[inline]
    pub fn holds(&self, q: i64) -> bool {
        if self.float_bits {
            i32::try_from(q).is_ok()
        } else {
            q.abs() <= MAX_QUANTISED
        }
    }

    /// Origin `o`.
    pub fn origin(&self) -> [f32; 3] {
        self.origin
    }
    /// Step `s`.
    pub fn step(&self) -> f32 {
        self.step
    }

    /// The position of grid point `q`: `o[a] + s * q[a]`, an f32 product then an f32 sum.
    #[inline]
    pub fn position(&self, q: [i32; 3]) -> [f32; 3] {
        if self.float_bits {
            return q.map(key_float);
        }
        std::array::from_fn(|a| self.origin[a] + self.step * q[a] as f32)
    }

    /// The grid point nearest `x` as a decoder computes it for the rig anchor:
    /// `round_half_even((x[a] - o[a]) / s)` in f32, clamped to `[-2^24, 2^24]`, and 0 for a
    /// NaN. On the float32 grid: the key of `x` ([`float_key`]), 0 for a NaN.
    #[inline]
    pub fn nearest(&self, x: [f32; 3]) -> [i32; 3] {
        if self.float_bits {
            return x.map(|v| if v.is_nan() { 0 } else { float_key(v) });
        }
        std::array::from_fn(|a| {
            let g = (x[a] - self.origin[a]) / self.step;
            if g.is_nan() {
                0
            } else {
                g.round_ties_even()
                    .clamp(-(MAX_QUANTISED as f32), MAX_QUANTISED as f32) as i32
            }
        })
    }
}

/// The coding order of the vertices and each vertex's already-coded neighbours: a
/// breadth-first traversal of the triangles' edges, from the lowest-numbered unvisited vertex,
/// neighbours visited in increasing index.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Traversal {
    order: Vec<u32>,
    /// Segment `j` is `order[bounds[j]..bounds[j + 1]]`.
    bounds: Vec<u32>,
    /// `earlier[start[k]..start[k + 1]]`: the neighbours of `order[k]` coded before it.
    start: Vec<u32>,
    earlier: Vec<u32>,
    /// The same neighbours as ranks from the start of their segment.
    local: Vec<u32>,
}

impl Traversal {
    /// The traversal of N vertices over `triangles` (indices `>= n` and repeated corners add
    /// no edge), in one segment (position codings 1 and 2).
    pub fn new(n: usize, triangles: &[[u32; 3]]) -> Traversal {
        Traversal::in_segments(n, triangles, 1)
    }

    /// The traversal in `segments` (`1 ..= N`, or 1 when N = 0) of `floor((j + 1) N / S) -
    /// floor(j N / S)` vertices each, for position codings 3 and 4: each segment breadth
    /// first from the lowest-numbered vertex not yet in the order (again whenever its queue
    /// runs dry), its neighbours queued in increasing index, its earlier neighbours only
    /// those of its own segment. One segment is [`Traversal::new`].
    pub fn in_segments(n: usize, triangles: &[[u32; 3]], segments: usize) -> Traversal {
        let segments = segments.clamp(1, n.max(1));
        // Undirected edges, as a CSR of sorted, distinct neighbour lists.
        let edges = |t: &[u32; 3]| {
            [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])]
                .into_iter()
                .filter(move |&(a, b)| a != b && (a as usize) < n && (b as usize) < n)
        };
        let mut degree = vec![0u32; n + 1];
        for t in triangles {
            for (a, b) in edges(t) {
                degree[a as usize] += 1;
                degree[b as usize] += 1;
            }
        }
        let mut offsets = vec![0usize; n + 1];
        for v in 0..n {
            offsets[v + 1] = offsets[v] + degree[v] as usize;
        }
        let mut fill = offsets.clone();
        let mut adjacency = vec![0u32; offsets[n]];
        for t in triangles {
            for (a, b) in edges(t) {
                adjacency[fill[a as usize]] = b;
                fill[a as usize] += 1;
                adjacency[fill[b as usize]] = a;
                fill[b as usize] += 1;
            }
        }
        // Sort and deduplicate each list in place, compacting.
        let mut compact = vec![0usize; n + 1];
        let mut w = 0;
        for v in 0..n {
            let list = &mut adjacency[offsets[v]..offsets[v + 1]];
            list.sort_unstable();
            let start = w;
            let mut last = u32::MAX;
            for k in offsets[v]..offsets[v + 1] {
                let u = adjacency[k];
                if u != last {
                    adjacency[w] = u;
                    w += 1;
                    last = u;
                }
            }
            compact[v] = start;
        }
        compact[n] = w;
        let neighbours = |v: usize| &adjacency[compact[v]..compact[v + 1]];
        // Breadth first, segment by segment: a vertex is free, queued or in the order; a
        // segment's leftover queue is free again for the next.
        const FREE: u8 = 0;
        const QUEUED: u8 = 1;
        const ORDERED: u8 = 2;
        let mut state = vec![FREE; n];
        let mut order: Vec<u32> = Vec::with_capacity(n);
        let mut bounds = Vec::with_capacity(segments + 1);
        bounds.push(0u32);
        let mut queue = std::collections::VecDeque::new();
        let mut seed = 0;
        for j in 0..segments {
            let end = (j + 1) * n / segments;
            while order.len() < end {
                if queue.is_empty() {
                    while state[seed] != FREE {
                        seed += 1;
                    }
                    state[seed] = QUEUED;
                    queue.push_back(seed as u32);
                }
                let v = queue.pop_front().expect("a queued vertex");
                state[v as usize] = ORDERED;
                order.push(v);
                for &u in neighbours(v as usize) {
                    if state[u as usize] == FREE {
                        state[u as usize] = QUEUED;
                        queue.push_back(u);
                    }
                }
            }
            for v in queue.drain(..) {
                state[v as usize] = FREE;
            }
            bounds.push(order.len() as u32);
        }
        let mut rank = vec![0u32; n];
        for (k, &v) in order.iter().enumerate() {
            rank[v as usize] = k as u32;
        }
        let mut start = Vec::with_capacity(n + 1);
        let mut earlier = Vec::new();
        let mut local = Vec::new();
        start.push(0u32);
        for j in 0..segments {
            let first = bounds[j];
            for &v in &order[bounds[j] as usize..bounds[j + 1] as usize] {
                let v = v as usize;
                for &u in neighbours(v) {
                    let r = rank[u as usize];
                    if r < rank[v] && r >= first {
                        earlier.push(u);
                        local.push(r - first);
                    }
                }
                start.push(earlier.len() as u32);
            }
        }
        Traversal {
            order,
            bounds,
            start,
            earlier,
            local,
        }
    }

    /// The segments of the traversal (1 for position codings 1 and 2): segment `j` is the
    /// order's ranks `bounds[j] .. bounds[j + 1]`.
    pub fn segments(&self) -> usize {
        self.bounds.len() - 1
    }

    /// The ranks of segment `j`.
    pub fn ranks(&self, j: usize) -> std::ops::Range<usize> {
        self.bounds[j] as usize..self.bounds[j + 1] as usize
    }

    /// The vertices in coding order.
    pub fn order(&self) -> &[u32] {
        &self.order
    }

    /// The neighbours coded before the `k`-th vertex of the order, in increasing index.
    #[inline]
    pub fn earlier(&self, k: usize) -> &[u32] {
        &self.earlier[self.start[k] as usize..self.start[k + 1] as usize]
    }

    /// [`Traversal::earlier`] of segment `j`'s vertices as ranks from the segment's start:
    /// `(start, near)`, vertex `i` of the segment (rank `ranks(j).start + i`) having
    /// `near[start[i] - start[0]..start[i + 1] - start[0]]`.
    pub fn local(&self, j: usize) -> (&[u32], &[u32]) {
        let r = self.ranks(j);
        let start = &self.start[r.start..=r.end];
        (
            start,
            &self.local[start[0] as usize..start[r.len()] as usize],
        )
    }

    /// Bytes a traversal of N vertices and T triangles may allocate, at most.
    pub fn bytes_needed(n: u64, t: u64) -> u64 {
        // Degrees, offsets (twice), compact offsets, rank, order, start: about 40 N; the
        // adjacency 24 T, the earlier lists at most as much, and their local ranks again.
        40 * n + 72 * t
    }
}

/// `floor((2x + k) / 2k)`: `x / k` rounded to nearest, halves up ([`quotient`]).
#[inline]
pub(crate) fn rdiv(x: i64, k: i64) -> i64 {
    quotient(2 * x + k, 2 * k)
}

/// `rdiv(x, k)` and `rdiv(x, 2k)` for one count `k >= 0` (the neighbours of a vertex), with
/// the divisors' constants looked up once; both are 0 when `k = 0`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct RoundedMean {
    k: i64,
    /// [`MAGIC`] of `2k` and `4k`, when within it.
    magic: Option<[(u64, u32); 2]>,
}

impl RoundedMean {
    /// The means over `k` neighbours.
    #[inline]
    pub(crate) fn new(k: i64) -> RoundedMean {
        let magic = (k >= 1 && 4 * k <= MAGIC_DIVISORS as i64)
            .then(|| [MAGIC[2 * k as usize], MAGIC[4 * k as usize]]);
        RoundedMean { k, magic }
    }

    /// `rdiv(x[a], k) + rdiv(y[a], 2k)` for each axis `a` (0 when `k = 0`): by [`MAGIC`]'s
    /// multiplications when every `|2x + k|` and `|2y + 2k|` is below 2^30, with one check
    /// for all six.
    #[inline]
    pub(crate) fn sum_of_means(&self, x: [i64; 3], y: [i64; 3]) -> [i64; 3] {
        let k = self.k;
        if let Some([(m2, s2), (m4, s4)]) = self.magic {
            let ys = [
                2 * x[0] + k,
                2 * x[1] + k,
                2 * x[2] + k,
                2 * y[0] + 2 * k,
                2 * y[1] + 2 * k,
                2 * y[2] + 2 * k,
            ];
            let any = ys.iter().fold(0u64, |acc, y| acc | y.unsigned_abs());
            if any < 1 << 30 {
                return std::array::from_fn(|a| {
                    floor_by_magic(ys[a], 2 * k, (m2, s2))
                        + floor_by_magic(ys[3 + a], 4 * k, (m4, s4))
                });
            }
        }
        if k == 0 {
            return [0; 3];
        }
        std::array::from_fn(|a| rdiv(x[a], k) + rdiv(y[a], 2 * k))
    }
}

/// The divisors [`quotient`] divides by a multiplication: `1 ..= MAGIC_DIVISORS`.
const MAGIC_DIVISORS: usize = 1024;

/// Multiply-shift constants of `floor(a / d)` for `0 <= a < 2^31`, `d` in
/// `1 ..= 1024`: `(m, s)` with `s = 31 + ceil(log2 d)` and `m = ceil(2^s / d)`. Then
/// `m d - 2^s < d <= 2^(s - 31)`, so `floor(a m / 2^s) = floor(a / d)` for every
/// `a < 2^31` (Granlund and Montgomery 1994, theorem 4.2), and `a m < 2^63`.
static MAGIC: [(u64, u32); MAGIC_DIVISORS + 1] = {
    let mut t = [(0u64, 0u32); MAGIC_DIVISORS + 1];
    let mut d = 1;
    while d <= MAGIC_DIVISORS {
        let l = if d == 1 {
            0
        } else {
            64 - (d as u64 - 1).leading_zeros()
        };
        let s = 31 + l;
        t[d] = ((1u64 << s).div_ceil(d as u64), s);
        d += 1;
    }
    t
};

/// `floor(y / d)` (`d >= 1`), as [`rdiv`] needs it: by a multiplication and a shift when
/// `d <= 1024` and `|y| < 2^31 - 1024` ([`MAGIC`]; a negative `y` as
/// `-floor((|y| + d - 1) / d)`), else by integer division. Without branches on `y`'s sign
/// (it would mispredict).
#[inline]
fn quotient(y: i64, d: i64) -> i64 {
    if d >= 1 && d as u64 <= MAGIC_DIVISORS as u64 {
        quotient_by(y, d, MAGIC[d as usize])
    } else {
        y.div_euclid(d)
    }
}

/// [`quotient`] with `d`'s [`MAGIC`] constants `(m, s)`.
#[inline]
fn quotient_by(y: i64, d: i64, magic: (u64, u32)) -> i64 {
    if y.unsigned_abs() < (1 << 31) - MAGIC_DIVISORS as u64 {
        floor_by_magic(y, d, magic)
    } else {
        y.div_euclid(d)
    }
}

/// `floor(y / d)` by `d`'s [`MAGIC`] constants `(m, s)`, for `|y| + d - 1 < 2^31`:
/// `floor(|y| m / 2^s)` for `y >= 0`, `-floor((|y| + d - 1) m / 2^s)` for `y < 0`, as one
/// 32 x 32-bit product (`m < 2^32`).
#[inline]
fn floor_by_magic(y: i64, d: i64, (m, s): (u64, u32)) -> i64 {
    let negative = ((y < 0) as u64).wrapping_neg();
    let a = y.unsigned_abs() + ((d as u64 - 1) & negative);
    let q = ((a as u32 as u64) * (m as u32 as u64)) >> s;
    ((q ^ negative).wrapping_sub(negative)) as i64
}

/// Spatial class of a residual from the neighbours' residual magnitudes `sum` over `k`: 0
/// when `k = 0` or `sum = 0`, then one more for each of `sum > k`, `sum > 3k`, `sum > 8k`.
/// Counted without branches (which would mispredict).
#[inline]
pub(crate) fn spatial_class(sum: i64, k: i64) -> usize {
    let counted =
        (sum > 0) as usize + (sum > k) as usize + (sum > 3 * k) as usize + (sum > 8 * k) as usize;
    counted * (k > 0) as usize
}

/// Temporal class from the vertex's residual in the frame before: 0 for 0, 1 up to 2 in
/// magnitude, 2 above; without branches.
#[inline]
pub(crate) fn temporal_class(previous: i32) -> usize {
    (previous != 0) as usize + (previous.unsigned_abs() > 2) as usize
}

/// What codes one residual: the encoder writes `value - prediction`, the decoder reads the
/// residual and sets `value`, an estimator counts.
pub trait ResidualCoder {
    /// What a failure is.
    type Error;
    /// Codes the residual of `value` (the encoder's target, or the decoder's output) given
    /// the prediction, in magnitude context `context` (< [`CONTEXTS`]) and sign context
    /// `sign` (< [`SIGN_CONTEXTS`]); returns the residual.
    fn code(
        &mut self,
        context: usize,
        sign: usize,
        prediction: i64,
        value: &mut i32,
    ) -> Result<i32, Self::Error>;
}

/// Codes one frame: every vertex in traversal order, axes x, y, z, with the prediction of the
/// module documentation. `anchor` is the frame's anchor field (N); `previous` the residuals of
/// the frame before in the group (zeros for its first); `residual` receives this frame's.
pub fn code_frame<C: ResidualCoder>(
    traversal: &Traversal,
    anchor: &[[i32; 3]],
    q: &mut [[i32; 3]],
    previous: &[[i32; 3]],
    residual: &mut [[i32; 3]],
    coder: &mut C,
) -> Result<(), C::Error> {
    for (k, &v) in traversal.order.iter().enumerate() {
        let v = v as usize;
        let near = traversal.earlier(k);
        let count = near.len() as i64;
        for a in 0..3 {
            let prediction = predict(near, anchor, q, v, a);
            let (mut activity, mut signs, mut sum) = (0i64, 0i64, 0i64);
            for &u in near {
                let r = residual[u as usize][a] as i64;
                activity += r.abs();
                signs += r.signum();
                sum += r;
            }
            // Half the neighbours' mean residual: what the motion correction left over.
            let prediction = if count == 0 {
                prediction
            } else {
                prediction + rdiv(sum, 2 * count)
            };
            let before = previous[v][a];
            let context = (temporal_class(before) * 5 + spatial_class(activity, count)) * 3 + a;
            let sign = (((signs.signum() + 1) * 3 + before.signum() as i64 + 1) * 3) as usize + a;
            residual[v][a] = coder.code(context, sign, prediction, &mut q[v][a])?;
        }
    }
    Ok(())
}

/// The prediction of axis `a` of vertex `v` from its coded neighbours `near`:
/// `A(v) + rdiv(sum (q(u) - A(u)), |near|)`.
#[inline]
fn predict(near: &[u32], anchor: &[[i32; 3]], q: &[[i32; 3]], v: usize, a: usize) -> i64 {
    if near.is_empty() {
        return anchor[v][a] as i64;
    }
    let moved: i64 = near
        .iter()
        .map(|&u| q[u as usize][a] as i64 - anchor[u as usize][a] as i64)
        .sum();
    anchor[v][a] as i64 + rdiv(moved, near.len() as i64)
}

/// The encoder's cost estimate of coding frame `q` with anchor field `anchor`: about
/// `1 + 2 log2 |r|` bits a residual, summed over every `stride`-th vertex of the traversal
/// (the prediction needs only `q`, which the encoder knows whole).
pub fn estimate_frame(
    traversal: &Traversal,
    anchor: &[[i32; 3]],
    q: &[[i32; 3]],
    stride: usize,
) -> f64 {
    let mut bits = 0u64;
    for k in (0..traversal.order.len()).step_by(stride.max(1)) {
        let v = traversal.order[k] as usize;
        let near = traversal.earlier(k);
        for a in 0..3 {
            let r = q[v][a] as i64 - predict(near, anchor, q, v, a);
            bits += 1 + 2 * (64 - r.unsigned_abs().leading_zeros()) as u64;
        }
    }
    bits as f64
}

/// The rig's frames `k` and `k - 1` on the grid, where an anchor reads them.
pub type RigPoints<'a> = (Option<&'a [[i32; 3]]>, Option<&'a [[i32; 3]]>);

/// Fills `out` (N) with frame `k`'s anchor field: `frames` holds the group's frames before
/// `k` (frame-major, N each), `rig` the rig's frames `k` and `k - 1` on the grid where the
/// anchor reads them.
pub fn anchor_field(
    anchor: Anchor,
    k: usize,
    frames: &[[i32; 3]],
    rig: RigPoints<'_>,
    out: &mut [[i32; 3]],
) {
    let n = out.len();
    let frame = |back: usize| &frames[(k - back) * n..(k - back + 1) * n];
    let combine = |out: &mut [[i32; 3]], f: &dyn Fn(usize, usize) -> i64| {
        for (v, o) in out.iter_mut().enumerate() {
            for a in 0..3 {
                // Within 3 * 2^24 on a grid; float keys are clamped to i32.
                o[a] = f(v, a).clamp(i32::MIN as i64, i32::MAX as i64) as i32;
            }
        }
    };
    match anchor {
        Anchor::None => out.fill([0; 3]),
        Anchor::Frame(d) => out.copy_from_slice(frame(d as usize)),
        Anchor::Linear => {
            let (a1, a2) = (frame(1), frame(2));
            combine(out, &|v, a| 2 * a1[v][a] as i64 - a2[v][a] as i64);
        }
        Anchor::Rig => out.copy_from_slice(rig.0.expect("the rig frame")),
        Anchor::RigMotion => {
            let (now, before, last) = (rig.0.expect("rig k"), rig.1.expect("rig k-1"), frame(1));
            combine(out, &|v, a| {
                last[v][a] as i64 + now[v][a] as i64 - before[v][a] as i64
            });
        }
    }
}

/// The range encoder behind [`encode_group`].
struct Writer {
    encoder: RangeEncoder,
    models: Integers,
}

impl ResidualCoder for Writer {
    type Error = CodingError;
    fn code(
        &mut self,
        context: usize,
        sign: usize,
        prediction: i64,
        value: &mut i32,
    ) -> Result<i32, CodingError> {
        // Modulo 2^32 (section 4.2): exact on a grid (|q| <= 2^24), the wrapped difference of
        // two keys in coding 2.
        let r = (*value as i64 - prediction) as i32;
        self.models.encode(&mut self.encoder, context, sign, r);
        Ok(r)
    }
}

/// The range decoder behind [`PositionGroup::decode`].
struct Reader<'a> {
    decoder: RangeDecoder<'a>,
    models: Integers,
    /// Position coding 2: keys wrap modulo 2^32 instead of being bounded by 2^24.
    float_bits: bool,
}

impl ResidualCoder for Reader<'_> {
    type Error = String;
    fn code(
        &mut self,
        context: usize,
        sign: usize,
        prediction: i64,
        value: &mut i32,
    ) -> Result<i32, String> {
        let r = self.models.decode(&mut self.decoder, context, sign);
        let q = prediction + r as i64;
        // Coding 2 keys wrap modulo 2^32; grid points must lie within 2^24.
        if !self.float_bits && q.abs() > MAX_QUANTISED {
            return Err(format!("a grid coordinate of {q} is beyond 2^24"));
        }
        *value = q as i32;
        Ok(r)
    }
}

/// Converts a rig frame to the grid ([`Grid::nearest`]).
pub fn rig_on_grid(grid: &Grid, rig: &[[f32; 3]], out: &mut Vec<[i32; 3]>) {
    out.clear();
    out.extend(rig.iter().map(|&x| grid.nearest(x)));
}

/// Supplies the rig's frame `k` of a group (N positions, as the decoder skins them).
pub type RigFrames<'a, E> = &'a mut dyn FnMut(usize, &mut [[f32; 3]]) -> Result<(), E>;

/// Codes frames `frames` (N each, the group's, frame-major) with their anchors as a `PGRP`
/// payload of position coding 1 or 2 (one range-coded stream) starting at frame `first`.
/// `rig` skins the group's frame k, for the rig anchors.
pub fn encode_group(
    first: usize,
    grid: &Grid,
    anchors: &[Anchor],
    frames: &[[i32; 3]],
    traversal: &Traversal,
    rig: RigFrames<'_, CodingError>,
) -> Result<Vec<u8>, CodingError> {
    let mut out = group_head(first, grid, anchors, frames, traversal)?;
    let n = traversal.order.len();
    let mut writer = Writer {
        encoder: RangeEncoder::new(),
        models: Integers::new(CONTEXTS, SIGN_CONTEXTS),
    };
    let mut scratch = FrameScratch::new(n);
    for (k, &anchor) in anchors.iter().enumerate() {
        scratch.anchor(anchor, k, frames, grid, &mut *rig)?;
        let mut q = frames[k * n..(k + 1) * n].to_vec();
        scratch.code(traversal, &mut q, &mut writer)?;
    }
    out.extend(writer.encoder.finish());
    Ok(out)
}

/// [`encode_group`] in a segmented position coding: 3 or 4 (by the grid) for
/// [`Rules::Segmented`], 5 or 6 for [`Rules::Fixed`]. `traversal` is in the segments `PGRD`
/// states ([`Traversal::in_segments`], [`super::segments::segments_for`]), each rANS-coded
/// on its own.
pub fn encode_segmented_group(
    rules: Rules,
    first: usize,
    grid: &Grid,
    anchors: &[Anchor],
    frames: &[[i32; 3]],
    traversal: &Traversal,
    rig: RigFrames<'_, CodingError>,
) -> Result<Vec<u8>, CodingError> {
    let mut out = group_head(first, grid, anchors, frames, traversal)?;
    let n = traversal.order.len();
    let rig = rig_frames_on_grid(grid, anchors, n, rig)?;
    let view = Frames {
        anchors,
        rig: rig.as_deref(),
        vertices: n,
    };
    out.extend(encode_streams(rules, traversal, &view, frames)?);
    Ok(out)
}

/// A `PGRP` payload up to its residuals (first frame, count, grid, anchors), after checking
/// that the frames fit the traversal and the grid.
fn group_head(
    first: usize,
    grid: &Grid,
    anchors: &[Anchor],
    frames: &[[i32; 3]],
    traversal: &Traversal,
) -> Result<Vec<u8>, CodingError> {
    let n = traversal.order.len();
    let c = anchors.len();
    if frames.len() != n * c || c == 0 {
        return Err(invalid(
            "positions",
            format!(
                "{} grid points for {c} frames of {n} vertices",
                frames.len()
            ),
        ));
    }
    if let Some(p) = frames
        .iter()
        .position(|q| q.iter().any(|&x| !grid.holds(x as i64)))
    {
        return Err(invalid(
            "positions",
            format!("grid point {p} is beyond 2^24 steps"),
        ));
    }
    let mut out = Vec::with_capacity(GROUP_HEAD + 2 * c + n * c);
    out.extend(group_prefix(first, c));
    for o in grid.origin {
        out.extend(o.to_le_bytes());
    }
    out.extend(grid.step.to_le_bytes());
    for (k, a) in anchors.iter().enumerate() {
        a.check(k).map_err(|e| invalid("positions", e))?;
        out.extend(a.to_bytes());
    }
    Ok(out)
}

/// Buffers of one frame's coding: the anchor field, the rig frames on the grid, residuals.
struct FrameScratch {
    anchor: Vec<[i32; 3]>,
    rig_now: Vec<[i32; 3]>,
    rig_before: Vec<[i32; 3]>,
    /// Which group frame `rig_now` / `rig_before` hold.
    rig_frames: (Option<usize>, Option<usize>),
    skinned: Vec<[f32; 3]>,
    previous: Vec<[i32; 3]>,
    residual: Vec<[i32; 3]>,
}

impl FrameScratch {
    fn new(n: usize) -> FrameScratch {
        FrameScratch {
            anchor: vec![[0; 3]; n],
            rig_now: Vec::new(),
            rig_before: Vec::new(),
            rig_frames: (None, None),
            skinned: vec![[0.0; 3]; n],
            previous: vec![[0; 3]; n],
            residual: vec![[0; 3]; n],
        }
    }

    /// Makes `rig_now` the rig's frame `k` on the grid, keeping the frame it held before in
    /// `rig_before` (so `k - 1` then `k` leaves both).
    fn rig<E>(&mut self, k: usize, grid: &Grid, rig: RigFrames<'_, E>) -> Result<(), E> {
        if self.rig_frames.0 == Some(k) {
            return Ok(());
        }
        if self.rig_frames.1 != Some(k) {
            rig(k, &mut self.skinned)?;
            rig_on_grid(grid, &self.skinned, &mut self.rig_before);
            self.rig_frames.1 = Some(k);
        }
        std::mem::swap(&mut self.rig_now, &mut self.rig_before);
        self.rig_frames = (self.rig_frames.1, self.rig_frames.0);
        Ok(())
    }

    fn anchor<E>(
        &mut self,
        anchor: Anchor,
        k: usize,
        frames: &[[i32; 3]],
        grid: &Grid,
        rig: RigFrames<'_, E>,
    ) -> Result<(), E> {
        if anchor == Anchor::RigMotion {
            self.rig(k - 1, grid, &mut *rig)?;
            self.rig(k, grid, &mut *rig)?;
            debug_assert_eq!(self.rig_frames, (Some(k), Some(k - 1)));
        } else if anchor == Anchor::Rig {
            self.rig(k, grid, rig)?;
        }
        anchor_field(
            anchor,
            k,
            frames,
            (Some(&self.rig_now[..]), Some(&self.rig_before[..])),
            &mut self.anchor,
        );
        Ok(())
    }

    fn code<C: ResidualCoder>(
        &mut self,
        traversal: &Traversal,
        q: &mut [[i32; 3]],
        coder: &mut C,
    ) -> Result<(), C::Error> {
        code_frame(
            traversal,
            &self.anchor,
            q,
            &self.previous,
            &mut self.residual,
            coder,
        )?;
        std::mem::swap(&mut self.previous, &mut self.residual);
        Ok(())
    }
}

/// A decoded `PGRP`: the group's frames on its grid.
#[derive(Clone, Debug, PartialEq)]
pub struct PositionGroup {
    first: usize,
    grid: Grid,
    anchors: Vec<Anchor>,
    /// Codings 1 and 2: frame-major, N a frame by vertex index. Codings 3 and 4: segment
    /// by segment, each frame-major in rank order (as they decode).
    q: Vec<[i32; 3]>,
    /// Codings 3 and 4: the traversal order and its segments' bounds.
    segments: Option<(Vec<u32>, Vec<u32>)>,
}

impl PositionGroup {
    /// Decodes a `PGRP` chunk of a group of `count` frames of `traversal`'s N vertices, in
    /// position `coding` ([`GRID_CODING`] or [`FLOAT_CODING`], from `PGRD`); `rig`
    /// skins the group's frame k for the rig anchors. The caller has checked the first frame
    /// and count against the group's `GRUP`. The grid points go into `buffer` (a group's
    /// that is done with, [`PositionGroup::into_buffer`], or an empty one), so that a player
    /// streaming group after group reuses its memory.
    pub fn decode(
        c: &Chunk,
        coding: u8,
        count: usize,
        traversal: &Traversal,
        rig: RigFrames<'_, DecodeError>,
        buffer: Vec<[i32; 3]>,
    ) -> Result<PositionGroup, DecodeError> {
        let p = c.payload();
        let (first, c_stored) = group_range(c)?;
        if p.len() < GROUP_HEAD {
            return Err(c.malformed("payload too short"));
        }
        if c_stored != count {
            return Err(c.malformed(format!("{c_stored} frames, but its group has {count}")));
        }
        let f = |k: usize| f32::from_le_bytes(p[8 + 4 * k..12 + 4 * k].try_into().expect("4"));
        let grid = if is_float_coding(coding) {
            if [f(0), f(1), f(2), f(3)].map(f32::to_bits) != [0, 0, 0, 1f32.to_bits()] {
                return Err(c.malformed(format!(
                    "position coding {coding} (float32) needs grid origin 0, 0, 0 and step 1"
                )));
            }
            Grid::float32()
        } else {
            Grid::new([f(0), f(1), f(2)], f(3)).map_err(|e| c.malformed(e.problem))?
        };
        let body = GROUP_HEAD + 2 * count;
        if p.len() < body {
            return Err(c.malformed("payload too short for its anchors"));
        }
        let anchors = (0..count)
            .map(|k| Anchor::from_bytes([p[GROUP_HEAD + 2 * k], p[GROUP_HEAD + 2 * k + 1]], k))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| c.malformed(e))?;
        let failure = |e| match e {
            Failure::Decode(e) => e,
            Failure::Stream(e) => c.malformed(e),
        };
        let (q, segments) = if let Some(rules) = Rules::of(coding) {
            let q = decode_segmented(rules, &p[body..], &grid, &anchors, traversal, rig, buffer)
                .map_err(failure)?;
            (q, Some((traversal.order.clone(), traversal.bounds.clone())))
        } else {
            let q = decode_range_coded(&p[body..], &grid, &anchors, traversal, rig, first, buffer)
                .map_err(failure)?;
            (q, None)
        };
        let group = PositionGroup {
            first,
            grid,
            anchors,
            q,
            segments,
        };
        group.check_finite().map_err(|(v, k)| {
            c.malformed(format!(
                "position o + s * q of vertex {v} in frame {} overflows f32",
                first + k
            ))
        })?;
        Ok(group)
    }

    /// Every position of the group is finite, or the first that is not (vertex, frame). The
    /// position is monotone in each coordinate of `q` (a product by `s > 0` and a sum, each
    /// rounded; or the f32 of a key), so each axis's smallest and largest `q` decide.
    fn check_finite(&self) -> Result<(), (usize, usize)> {
        let finite = |q: [i32; 3]| self.grid.position(q).iter().all(|v| v.is_finite());
        // On a grid every decoded |q| is at most 2^24: when both ends are finite, all are.
        let end = MAX_QUANTISED as i32;
        if self.grid.coding() == GRID_CODING && finite([end; 3]) && finite([-end; 3]) {
            return Ok(());
        }
        let (mut low, mut high) = ([i32::MAX; 3], [i32::MIN; 3]);
        for x in &self.q {
            for a in 0..3 {
                low[a] = low[a].min(x[a]);
                high[a] = high[a].max(x[a]);
            }
        }
        if self.q.is_empty() || (finite(low) && finite(high)) {
            return Ok(());
        }
        let n = self.q.len() / self.count();
        let mut frame = vec![[0f32; 3]; n];
        for k in 0..self.count() {
            self.frame(k, &mut frame);
            if let Some(v) = frame.iter().position(|x| x.iter().any(|v| !v.is_finite())) {
                return Err((v, k));
            }
        }
        Ok(())
    }

    /// The memory of the grid points, for the next group's [`PositionGroup::decode`].
    pub fn into_buffer(self) -> Vec<[i32; 3]> {
        self.q
    }

    /// The group's first frame.
    pub fn first(&self) -> usize {
        self.first
    }
    /// Frames in the group.
    pub fn count(&self) -> usize {
        self.anchors.len()
    }
    /// The group's grid.
    pub fn grid(&self) -> &Grid {
        &self.grid
    }
    /// Each frame's anchor.
    pub fn anchors(&self) -> &[Anchor] {
        &self.anchors
    }
    /// Writes frame `k` of the group (0-based) into `positions` (N).
    pub fn frame(&self, k: usize, positions: &mut [[f32; 3]]) {
        let n = positions.len();
        let Some((order, bounds)) = &self.segments else {
            for (x, &q) in positions.iter_mut().zip(&self.q[k * n..(k + 1) * n]) {
                *x = self.grid.position(q);
            }
            return;
        };
        let c = self.count();
        let mut at = 0;
        for w in bounds.windows(2) {
            let (first, len) = (w[0] as usize, (w[1] - w[0]) as usize);
            let block = &self.q[at + k * len..at + (k + 1) * len];
            for (&v, &q) in order[first..first + len].iter().zip(block) {
                positions[v as usize] = self.grid.position(q);
            }
            at += c * len;
        }
    }
}

/// Why a group's residuals did not decode: the rig's frames failed, or the stream is bad
/// (said in words; the caller names the chunk).
enum Failure {
    Decode(DecodeError),
    Stream(String),
}

impl From<DecodeError> for Failure {
    fn from(e: DecodeError) -> Failure {
        Failure::Decode(e)
    }
}

/// The residuals of position codings 1 and 2: one range-coded stream, frame by frame.
fn decode_range_coded(
    stream: &[u8],
    grid: &Grid,
    anchors: &[Anchor],
    traversal: &Traversal,
    rig: RigFrames<'_, DecodeError>,
    first: usize,
    mut q: Vec<[i32; 3]>,
) -> Result<Vec<[i32; 3]>, Failure> {
    let n = traversal.order.len();
    let decoder = RangeDecoder::new(stream)
        .ok_or_else(|| Failure::Stream("the range-coded stream must start with a 0 byte".into()))?;
    let mut reader = Reader {
        decoder,
        models: Integers::new(CONTEXTS, SIGN_CONTEXTS),
        float_bits: grid.coding() == FLOAT_CODING,
    };
    q.clear();
    q.resize(n * anchors.len(), [0; 3]);
    let mut scratch = FrameScratch::new(n);
    for (k, &anchor) in anchors.iter().enumerate() {
        let (before, now) = q.split_at_mut(k * n);
        scratch.anchor(anchor, k, before, grid, &mut *rig)?;
        scratch
            .code(traversal, &mut now[..n], &mut reader)
            .map_err(|e| Failure::Stream(format!("frame {}: {e}", first + k)))?;
        if reader.decoder.overrun() > 0 {
            return Err(Failure::Stream(format!(
                "the range-coded stream ends inside frame {}",
                first + k
            )));
        }
    }
    if reader.decoder.unread() > 0 {
        return Err(Failure::Stream(format!(
            "{} bytes after the last residual",
            reader.decoder.unread()
        )));
    }
    Ok(q)
}

/// The rig's frames of a group on the grid, frame-major (N each), when an anchor reads them.
fn rig_frames_on_grid<E>(
    grid: &Grid,
    anchors: &[Anchor],
    n: usize,
    rig: RigFrames<'_, E>,
) -> Result<Option<Vec<[i32; 3]>>, E> {
    if !anchors.iter().any(|a| a.uses_rig()) {
        return Ok(None);
    }
    let mut skinned = vec![[0f32; 3]; n];
    let mut out = Vec::with_capacity(n * anchors.len());
    for k in 0..anchors.len() {
        rig(k, &mut skinned)?;
        out.extend(skinned.iter().map(|&x| grid.nearest(x)));
    }
    Ok(Some(out))
}

/// The residuals of position codings 3 to 6: segments of rANS-coded tokens
/// ([`super::segments`], [`super::fixed`]).
fn decode_segmented(
    rules: Rules,
    streams: &[u8],
    grid: &Grid,
    anchors: &[Anchor],
    traversal: &Traversal,
    rig: RigFrames<'_, DecodeError>,
    buffer: Vec<[i32; 3]>,
) -> Result<Vec<[i32; 3]>, Failure> {
    let n = traversal.order.len();
    let rig = rig_frames_on_grid(grid, anchors, n, rig)?;
    let frames = Frames {
        anchors,
        rig: rig.as_deref(),
        vertices: n,
    };
    decode_streams(rules, streams, grid, traversal, &frames, buffer).map_err(Failure::Stream)
}

/// Parses a `PGRD` payload: the position coding ([`GRID_CODING`] or [`FLOAT_CODING`], one
/// byte; from version 1.6 also [`GRID_RANS_CODING`] or [`FLOAT_RANS_CODING`], from 1.7
/// [`GRID_FIXED_CODING`] or [`FLOAT_FIXED_CODING`], each then the segment count `S`,
/// `1 ..= min(N, 64)`), in a file of version `1.minor` with N vertices. Returns the coding
/// and the segment count (1 for codings 1 and 2).
pub fn parse_layer(c: &Chunk, minor: u16, n: usize) -> Result<(u8, usize), DecodeError> {
    let since = |k: u8| match k {
        GRID_RANS_CODING | FLOAT_RANS_CODING => 6,
        GRID_FIXED_CODING | FLOAT_FIXED_CODING => 7,
        _ => 0,
    };
    match c.payload() {
        [GRID_CODING] => Ok((GRID_CODING, 1)),
        [FLOAT_CODING] => Ok((FLOAT_CODING, 1)),
        [k, ..] if Rules::of(*k).is_some() && minor < since(*k) => Err(c.malformed(format!(
            "position coding {k} in a version 1.{minor} file (coding {k} is 1.{})",
            since(*k)
        ))),
        [k, s] if Rules::of(*k).is_some() => {
            let s = *s as usize;
            if !(1..=MAX_SEGMENTS.min(n)).contains(&s) {
                return Err(c.malformed(format!(
                    "{s} segments for {n} vertices (1 ..= min(N, {MAX_SEGMENTS}))"
                )));
            }
            Ok((*k, s))
        }
        [k, ..] if Rules::of(*k).is_some() => Err(c.malformed(format!(
            "payload of {} bytes (position coding {k} has 2)",
            c.payload().len()
        ))),
        [GRID_CODING | FLOAT_CODING, ..] => Err(c.malformed(format!(
            "payload of {} bytes (position codings 1 and 2 have 1)",
            c.payload().len()
        ))),
        [other, ..] => Err(c.malformed(format!(
            "unknown position coding {other} (this decoder knows 1 to 6)"
        ))),
        [] => Err(c.malformed("an empty payload (the position coding is 1 byte)")),
    }
}

/// Whether a position coding keeps float32 keys ([`FLOAT_CODING`], [`FLOAT_RANS_CODING`],
/// [`FLOAT_FIXED_CODING`]).
pub fn is_float_coding(coding: u8) -> bool {
    coding == FLOAT_CODING || coding == FLOAT_RANS_CODING || coding == FLOAT_FIXED_CODING
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chunk::Framer;
    use crate::chunk::{PGRP, write_chunk};

    /// A 6 x 6 grid of vertices, two triangles per cell.
    fn sheet() -> (usize, Vec<[u32; 3]>) {
        let w = 6u32;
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

    #[test]
    fn classes_are_section_4_2s() {
        // Section 4.2's classes as its text states them.
        let spatial = |sum: i64, k: i64| {
            if k == 0 || sum == 0 {
                0
            } else if sum <= k {
                1
            } else if sum <= 3 * k {
                2
            } else if sum <= 8 * k {
                3
            } else {
                4
            }
        };
        for k in 0..20i64 {
            for sum in 0..200i64 {
                assert_eq!(spatial_class(sum, k), spatial(sum, k), "{sum} {k}");
            }
        }
        for p in -10..10i32 {
            let temporal = match p.unsigned_abs() {
                0 => 0,
                1..=2 => 1,
                _ => 2,
            };
            assert_eq!(temporal_class(p), temporal, "{p}");
        }
    }

    #[test]
    fn quotients_are_exact() {
        let mut ys: Vec<i64> = vec![
            0,
            1,
            -1,
            (1 << 40) - 1,
            -(1 << 40) + 1,
            1 << 40,
            i64::MIN / 4,
            (1 << 31) - 1025,
            (1 << 31) - 1024,
            -(1 << 31) + 1025,
            -(1 << 31) + 1024,
        ];
        let mut s = 99u64;
        for _ in 0..200_000 {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let bits = (s >> 58) as u32; // 0 ..= 63
            let y = ((s >> 1) as i64) >> (63 - bits.min(62));
            ys.push(y);
        }
        for &y in &ys {
            for d in (1..=300).chain([511, 512, 513, 767, 1000, 1023, 1024, 1025, 4096]) {
                // The multiples and their neighbours, where a floor can go wrong.
                for y in [y, y / d * d, y / d * d - 1, y / d * d + 1] {
                    assert_eq!(quotient(y, d), y.div_euclid(d), "{y} / {d}");
                }
            }
        }
    }

    #[test]
    fn means_are_rdivs() {
        // The multipliers are 32-bit (floor_by_magic multiplies 32 by 32 bits).
        assert!(MAGIC[1..].iter().all(|&(m, _)| m < 1 << 32));
        let mut s = 5u64;
        let mut next = |bits: u32| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 1) as i64) >> (63 - bits)
        };
        for round in 0..200_000 {
            let k = [0, 1, 2, 3, 5, 7, 64, 255, 256, 257, 1000][round % 11];
            let bits = [3, 12, 28, 29, 30, 31, 40][round % 7];
            let (x, y) = (
                [next(bits), next(bits), next(bits)],
                [next(bits), next(3), next(30)],
            );
            let expected: [i64; 3] = std::array::from_fn(|a| {
                if k == 0 {
                    0
                } else {
                    (2 * x[a] + k).div_euclid(2 * k) + (2 * y[a] + 2 * k).div_euclid(4 * k)
                }
            });
            assert_eq!(
                RoundedMean::new(k).sum_of_means(x, y),
                expected,
                "{x:?} {y:?} {k}"
            );
        }
    }

    #[test]
    fn traversal_is_breadth_first_with_earlier_neighbours() {
        // A fan around vertex 2 plus an isolated vertex 5: 0-1-2, 2-3-4 and 2-4-0.
        let t = Traversal::new(6, &[[0, 1, 2], [2, 3, 4], [2, 4, 0]]);
        // From 0: neighbours 1, 2, 4 (sorted); then from 1: none new; from 2: 3; then 5.
        assert_eq!(t.order(), &[0, 1, 2, 4, 3, 5]);
        assert_eq!(t.earlier(0), &[] as &[u32]);
        assert_eq!(t.earlier(1), &[0]);
        assert_eq!(t.earlier(2), &[0, 1]);
        assert_eq!(t.earlier(3), &[0, 2]); // vertex 4
        assert_eq!(t.earlier(4), &[2, 4]); // vertex 3
        assert_eq!(t.earlier(5), &[] as &[u32]);
    }

    #[test]
    fn prediction_by_hand() {
        // Vertex order 0, 1, 2 on one triangle; anchor 10 everywhere; q = 13, 16, 20 on x.
        let t = Traversal::new(3, &[[0, 1, 2]]);
        let anchor = vec![[10, 0, 0]; 3];
        let mut q = vec![[13, 0, 0], [16, 0, 0], [20, 0, 0]];
        struct Record(Vec<i64>);
        impl ResidualCoder for Record {
            type Error = ();
            fn code(&mut self, _: usize, _: usize, p: i64, v: &mut i32) -> Result<i32, ()> {
                self.0.push(p);
                Ok(*v - p as i32)
            }
        }
        let mut r = Record(Vec::new());
        let (prev, mut res) = (vec![[0; 3]; 3], vec![[0; 3]; 3]);
        code_frame(&t, &anchor, &mut q, &prev, &mut res, &mut r).unwrap();
        // x predictions: vertex 0: the anchor, 10 (residual 3); vertex 1: 10 + (13 - 10) plus
        // half the neighbours' mean residual, rdiv(3, 2) = floor(8 / 4) = 2: 15 (residual 1);
        // vertex 2: 10 + rdiv((13 - 10) + (16 - 10), 2) = 10 + floor(20 / 4) = 15 (4.5 rounds
        // up), plus rdiv(3 + 1, 4) = floor(12 / 8) = 1: 16 (residual 4).
        assert_eq!(r.0[0], 10);
        assert_eq!(r.0[3], 15);
        assert_eq!(r.0[6], 16);
        assert_eq!(res[2][0], 4);
        // The estimate leaves the residual correction out: residuals 3, 3, 5 on x cost
        // (1 + 2 * 2) + (1 + 2 * 2) + (1 + 2 * 3); y and z are 0 (1 bit each).
        assert_eq!(estimate_frame(&t, &anchor, &q, 1), 17.0 + 6.0);
        assert_eq!(rdiv(-3, 2), -1); // -1.5 rounds up to -1
        assert_eq!(rdiv(-5, 2), -2);
        assert_eq!(rdiv(7, 3), 2);
    }

    /// Frames of a wave on the sheet, on the grid.
    fn wave(n: usize, frames: usize) -> Vec<[i32; 3]> {
        (0..frames * n)
            .map(|i| {
                let (k, v) = ((i / n) as f64, (i % n) as f64);
                let (x, y) = (v % 6.0, (v / 6.0).floor());
                [
                    (x * 100.0) as i32,
                    (y * 100.0 + 7.0 * k) as i32,
                    (30.0 * (x * 0.7 + k * 0.4).sin()) as i32 - 5 * k as i32,
                ]
            })
            .collect()
    }

    #[test]
    fn groups_round_trip_with_every_anchor() {
        let (n, tri) = sheet();
        let t = Traversal::new(n, &tri);
        let grid = Grid::new([0.5, -1.0, 2.0], 0.01).unwrap();
        let q = wave(n, 6);
        let anchors = [
            Anchor::Rig,
            Anchor::RigMotion,
            Anchor::Linear,
            Anchor::Frame(3),
            Anchor::None,
            Anchor::Frame(1),
        ];
        // A rig that is the data moved by 0.003 in z: the rig anchors see it on the grid.
        let truth = q.clone();
        let mut rig = |k: usize, out: &mut [[f32; 3]]| -> Result<(), CodingError> {
            for (v, o) in out.iter_mut().enumerate() {
                let mut x = grid.position(truth[k * n + v]);
                x[2] += 0.003;
                *o = x;
            }
            Ok(())
        };
        let payload = encode_group(32, &grid, &anchors, &q, &t, &mut rig).unwrap();
        let mut framed = Vec::new();
        write_chunk(&mut framed, &PGRP, &payload).unwrap();
        let mut framer = Framer::at(100);
        framer.push(&framed);
        let chunk = framer.next_chunk(1 << 30).unwrap().unwrap();
        let mut rig_d = |k: usize, out: &mut [[f32; 3]]| -> Result<(), DecodeError> {
            rig(k, out).map_err(|e| DecodeError::malformed(&PGRP, 0, e.problem))
        };
        let g = PositionGroup::decode(&chunk, GRID_CODING, 6, &t, &mut rig_d, Vec::new()).unwrap();
        assert_eq!(g.first(), 32);
        assert_eq!(g.anchors(), &anchors);
        let mut x = vec![[0f32; 3]; n];
        for k in 0..6 {
            g.frame(k, &mut x);
            for v in 0..n {
                assert_eq!(x[v], grid.position(q[k * n + v]));
            }
        }
        // Truncated or padded streams are refused, naming the problem.
        for (cut, word) in [
            (payload.len() - 1, "ends inside"),
            (payload.len() + 1, "after the last"),
        ] {
            let mut p = payload.clone();
            p.resize(cut, 0);
            let mut framed = Vec::new();
            write_chunk(&mut framed, &PGRP, &p).unwrap();
            let mut framer = Framer::at(0);
            framer.push(&framed);
            let chunk = framer.next_chunk(1 << 30).unwrap().unwrap();
            let e = PositionGroup::decode(&chunk, GRID_CODING, 6, &t, &mut rig_d, Vec::new())
                .unwrap_err();
            assert!(e.to_string().contains(word), "{e}");
        }
    }

    #[test]
    fn repeated_frames_cost_almost_nothing() {
        let (n, tri) = sheet();
        let t = Traversal::new(n, &tri);
        let grid = Grid::new([0.0; 3], 1.0).unwrap();
        let once = wave(n, 4);
        let mut q = once.clone();
        q.extend_from_slice(&once);
        let mut none = |_: usize, _: &mut [[f32; 3]]| -> Result<(), CodingError> { unreachable!() };
        let first = [
            Anchor::None,
            Anchor::Frame(1),
            Anchor::Linear,
            Anchor::Linear,
        ];
        let a: Vec<Anchor> = first.iter().copied().chain([Anchor::Frame(4); 4]).collect();
        let both = encode_group(0, &grid, &a, &q, &t, &mut none).unwrap().len();
        let half = encode_group(0, &grid, &first, &once, &t, &mut none)
            .unwrap()
            .len();
        // The repeats' 432 coordinates cost under half a bit each (every residual is 0).
        assert!(
            both < half + 27,
            "{both} bytes for 8 frames, {half} for the first 4"
        );
    }

    #[test]
    fn anchors_are_checked() {
        assert!(Anchor::from_bytes([1, 0], 3).is_err());
        assert!(Anchor::from_bytes([1, 4], 3).is_err());
        assert_eq!(Anchor::from_bytes([1, 3], 3), Ok(Anchor::Frame(3)));
        assert!(Anchor::from_bytes([2, 0], 1).is_err());
        assert!(Anchor::from_bytes([4, 0], 0).is_err());
        assert!(Anchor::from_bytes([3, 1], 0).is_err());
        assert!(Anchor::from_bytes([5, 0], 9).is_err());
        assert_eq!(Anchor::from_bytes([3, 0], 0), Ok(Anchor::Rig));
    }

    #[test]
    fn float_keys_keep_the_order_and_every_bit() {
        // Hand-computed keys: +0 is 0, -0 is -1, 1.0 is its bits 0x3F800000, -1.0 is
        // -(0x3F800000) - 1.
        assert_eq!(float_key(0.0), 0);
        assert_eq!(float_key(-0.0), -1);
        assert_eq!(float_key(1.0), 0x3F80_0000);
        assert_eq!(float_key(-1.0), -0x3F80_0001);
        let xs = [
            f32::MIN,
            -1e30,
            -1.0,
            -1e-40,
            -0.0,
            0.0,
            1e-45,
            1e-40,
            0.5,
            1.0,
            3.0e7,
            f32::MAX,
        ];
        for w in xs.windows(2) {
            assert!(float_key(w[0]) < float_key(w[1]), "{w:?}");
        }
        for x in xs {
            assert_eq!(key_float(float_key(x)).to_bits(), x.to_bits());
        }
        let g = Grid::float32();
        assert_eq!(g.nearest([f32::NAN, -0.0, 2.0]), [0, -1, 0x4000_0000]);
        assert_eq!(
            g.position([-1, 0, 0x4000_0000]).map(f32::to_bits),
            [0x8000_0000, 0, 2f32.to_bits()]
        );
    }

    #[test]
    fn nearest_grid_point_rounds_half_to_even_and_clamps() {
        let g = Grid::new([0.0; 3], 0.5).unwrap();
        assert_eq!(g.nearest([0.25, 0.75, -0.25]), [0, 2, 0]);
        assert_eq!(
            g.nearest([f32::INFINITY, f32::NAN, -1e30]),
            [1 << 24, 0, -(1 << 24)]
        );
    }
}
