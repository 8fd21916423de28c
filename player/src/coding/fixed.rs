//! Position codings 5 and 6 (`format-spec.md`, section 4.2.2, version 1.7): codings 3 and 4
//! ([`super::segments`]) with a fixed amount of work a vertex.
//!
//! - A vertex reads at most four earlier neighbours, `D4(v)`, held as four slots padded
//!   with a row of zeros, so that its sums are four loads and adds without a loop.
//! - Its prediction's two means are one multiplication by a 16-bit reciprocal of the
//!   neighbour count and one shift, on motions taken modulo 2^32 and summed exactly.
//! - Each quarter of a group's frames has its own set of tables ([`table_set`]).
//!
//! The encoder and the decoder share [`code_segment`], as in coding 3.

use super::positions::Traversal;
use super::segments::{
    Frames, MAGNITUDE_CLASSES, TABLES, TokenCoder, anchor_class, contexts_and_flips, frame_anchor,
    sign_row, unpack,
};
use crate::header::MAX_QUANTISED;

/// Position coding 5 of `PGRD`: grid points (as coding 3), a fixed work a vertex.
pub const GRID_FIXED_CODING: u8 = 5;

/// Position coding 6 of `PGRD`: float32 keys (as coding 4, lossless), a fixed work a vertex.
pub const FLOAT_FIXED_CODING: u8 = 6;

/// Sets of tables a group: one a quarter of its frames.
pub const TABLE_SETS: usize = 4;

/// The most earlier neighbours a vertex's prediction and contexts read (`D4(v)`).
pub const NEIGHBOURS: usize = 4;

/// `W[k] = round(2^16 / k)`: `T W[k] / 2^17` is `T / 2k`, section 4.2.2.
pub const RECIPROCAL: [i64; NEIGHBOURS + 1] = [0, 65536, 32768, 21845, 16384];

/// The segment count the encoder writes for N vertices in coding 5 or 6: 2 from 4096
/// vertices (one a thread of a two-core player, each at least
/// [`super::segments::SEGMENT_VERTICES`] x 2), else 1. Fewer cuts than coding 3's
/// [`super::segments::segments_for`]: each costs about 1 per cent of the layer's bytes.
pub fn segments_for(n: usize) -> usize {
    (n / (2 * super::segments::SEGMENT_VERTICES)).clamp(1, 2)
}

/// The table set of frame `k` of a group of `c` frames: `floor(4 k / c)`.
#[inline]
pub fn table_set(k: usize, c: usize) -> usize {
    TABLE_SETS * k / c.max(1)
}

/// Each vertex of a segment's `D4(v)`, as ranks in the segment padded with `len` (the rank of
/// a row of zeros), and its count `k_v`.
struct Four {
    near: Vec<[u32; NEIGHBOURS]>,
    count: Vec<u8>,
}

impl Four {
    fn of(traversal: &Traversal, j: usize) -> Four {
        let len = traversal.ranks(j).len();
        let (start, near) = traversal.local(j);
        let base = start[0];
        let mut four = Four {
            near: vec![[len as u32; NEIGHBOURS]; len],
            count: vec![0; len],
        };
        for i in 0..len {
            let d = &near[(start[i] - base) as usize..(start[i + 1] - base) as usize];
            let k = d.len().min(NEIGHBOURS);
            four.near[i][..k].copy_from_slice(&d[..k]);
            four.count[i] = k as u8;
        }
        four
    }
}

/// Rows a frame leaves for the vertices after it, by rank, each with a last row of zeros
/// (the padding of [`Four`]); 4 lanes, the fourth 0, so that rows add as vectors.
struct Rows {
    /// For the contexts: each vertex's [`sign_row`] (a capped sum of four still compares
    /// exactly with `8 k_v <= 32`).
    signs: Vec<[u32; 4]>,
    /// Residuals of two frames (this one's and the next's, or the last's).
    residuals: [Vec<[i32; 4]>; 2],
    /// `2 m(u) + e(u)`, with `m(u) = q(u) - A(u)` modulo 2^32: a sum of four is `T`.
    terms: Vec<[i64; 4]>,
}

/// Codes segment `j` over every frame of the group in coding 5 or 6, as
/// [`super::segments::code_segment`] does in coding 3 or 4 (the same arguments, the same
/// split of the decoder's work: a frame's residuals read while the frame before is
/// predicted).
pub fn code_segment<C: TokenCoder>(
    traversal: &Traversal,
    j: usize,
    frames: &Frames<'_>,
    q: &mut [[i32; 3]],
    coder: &mut C,
) -> Result<(), (usize, C::Error)> {
    let ranks = traversal.ranks(j);
    let len = ranks.len();
    let vertices = &traversal.order()[ranks];
    let four = Four::of(traversal, j);
    let c = frames.anchors.len();
    let class =
        |k: usize| table_set(k, c) * TABLES + anchor_class(frames.anchors[k]) * MAGNITUDE_CLASSES;
    let mut field = vec![[0i32; 3]; len];
    let mut rows = Rows {
        signs: vec![[0; 4]; len + 1],
        residuals: [vec![[0; 4]; len + 1], vec![[0; 4]; len + 1]],
        terms: vec![[0; 4]; len + 1],
    };
    if !C::KNOWS_VALUES && c > 0 {
        let [now, _] = &mut rows.residuals;
        for i in 0..len {
            let (near, k) = (four.near[i], four.count[i]);
            code_residual(i, near, k, class(0), [0; 4], &mut rows.signs, now, coder);
        }
    }
    for (k, &mode) in frames.anchors.iter().enumerate() {
        let (before, now) = q.split_at_mut(k * len);
        let now = &mut now[..len];
        let before = &*before;
        let anchor = frame_anchor(mode, k, before, vertices, frames, &mut field);
        let [r0, r1] = &mut rows.residuals;
        let (this, other) = if k % 2 == 0 { (r0, r1) } else { (r1, r0) };
        let mut far = 0u32;
        if C::KNOWS_VALUES {
            // Residuals from values, then coded; `other` holds the last frame's.
            for i in 0..len {
                let (near, n) = (four.near[i], four.count[i]);
                predict(i, near, n, anchor[i], now, this, &mut rows.terms, false);
            }
            for i in 0..len {
                let (near, n) = (four.near[i], four.count[i]);
                let last = other[i];
                code_residual(i, near, n, class(k), last, &mut rows.signs, this, coder);
            }
        } else {
            // This frame's values, and the next frame's residuals (into `other`).
            let next = (k + 1 < c).then(|| class(k + 1));
            for i in 0..len {
                let (near, n) = (four.near[i], four.count[i]);
                if let Some(class) = next {
                    let last = this[i];
                    code_residual(i, near, n, class, last, &mut rows.signs, other, coder);
                }
                far = far.max(predict(
                    i,
                    near,
                    n,
                    anchor[i],
                    now,
                    this,
                    &mut rows.terms,
                    true,
                ));
            }
        }
        coder
            .check(beyond(coder.bounded(), far, now))
            .map_err(|e| (k, e))?;
    }
    Ok(())
}

/// The first grid coordinate beyond 2^24 of a decoded frame (on a grid), when `far` (the
/// largest `q + 2^24` seen, as u32) says there is one.
fn beyond(bounded: bool, far: u32, now: &[[i32; 3]]) -> Option<i64> {
    if !bounded || far <= 2 * MAX_QUANTISED as u32 {
        return None;
    }
    now.iter()
        .flatten()
        .map(|&x| x as i64)
        .find(|x| x.abs() > MAX_QUANTISED)
}

/// The sum of four rows (wrapping).
#[inline(always)]
fn sum4(rows: &[[u32; 4]], near: [u32; NEIGHBOURS]) -> [u32; 4] {
    let [a, b, c, d] = near.map(|u| rows[u as usize]);
    std::array::from_fn(|x| {
        a[x].wrapping_add(b[x])
            .wrapping_add(c[x].wrapping_add(d[x]))
    })
}

/// Vertex `i`'s contexts and flips from `D4(v)`'s residuals in this frame (their sign rows)
/// and its own in the frame before (`last`), then its residuals coded into `residuals[i]`
/// (section 4.2.2; the context's set and anchor class are in `class`):
///
/// ```text
/// context = class + 5 temporal_class(last) + spatial_class(sum |e|, k_v)
/// flip    = sum sgn(e) < 0, or sum sgn(e) = 0 and last < 0
/// ```
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn code_residual<C: TokenCoder>(
    i: usize,
    near: [u32; NEIGHBOURS],
    count: u8,
    class: usize,
    last: [i32; 4],
    signs: &mut [[u32; 4]],
    residuals: &mut [[i32; 4]],
    coder: &mut C,
) {
    let k = count as i64;
    let (activity, n) = unpack(sum4(signs, near), k);
    let last = [last[0], last[1], last[2]];
    let (contexts, flips) = contexts_and_flips(class, activity, n, k, last);
    let mut r = [residuals[i][0], residuals[i][1], residuals[i][2]];
    coder.code(contexts, flips, &mut r);
    signs[i] = sign_row(r);
    residuals[i] = [r[0], r[1], r[2], 0];
}

/// Vertex `i`'s prediction (section 4.2.2) from `D4(v)`'s terms `2 m(u) + e(u)` (`terms`,
/// this frame's, exact in 64 bits, so that their sum is `T` in one pass):
///
/// ```text
/// T          = 2 sum m(u) + sum e(u)
/// prediction = A + floor((T W[k_v] + 2^16) / 2^17)   (modulo 2^32)
/// ```
///
/// then the encoder's residual `value - prediction` (`decode` false: it sets
/// `residuals[i]`) or the decoder's value `prediction + r` (`r` from `residuals[i]`), both
/// modulo 2^32, and the vertex's term. Returns the decoded value's largest `q + 2^24` (as
/// u32), for the grid's bound.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn predict(
    i: usize,
    near: [u32; NEIGHBOURS],
    count: u8,
    anchor: [i32; 3],
    now: &mut [[i32; 3]],
    residuals: &mut [[i32; 4]],
    terms: &mut [[i64; 4]],
    decode: bool,
) -> u32 {
    let [a0, a1, a2, a3] = near.map(|u| terms[u as usize]);
    let w = RECIPROCAL[(count as usize).min(NEIGHBOURS)];
    let prediction: [i32; 3] = std::array::from_fn(|a| {
        let t = (a0[a] + a1[a]) + (a2[a] + a3[a]);
        anchor[a].wrapping_add(((t * w + (1 << 16)) >> 17) as i32)
    });
    let mut far = 0;
    let r = if decode {
        let r = residuals[i];
        now[i] = std::array::from_fn(|a| prediction[a].wrapping_add(r[a]));
        for a in 0..3 {
            far = far.max((now[i][a] as u32).wrapping_add(MAX_QUANTISED as u32));
        }
        [r[0], r[1], r[2]]
    } else {
        let r: [i32; 3] = std::array::from_fn(|a| now[i][a].wrapping_sub(prediction[a]));
        residuals[i] = [r[0], r[1], r[2], 0];
        r
    };
    terms[i] = std::array::from_fn(|a| {
        if a < 3 {
            2 * now[i][a].wrapping_sub(anchor[a]) as i64 + r[a] as i64
        } else {
            0
        }
    });
    far
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::coding::positions::Anchor;
    use crate::coding::segments::tests::{Spy, hubs, mixed, sheet};

    /// `x` reduced modulo 2^32 into an i32, in i64.
    fn wrap(x: i64) -> i64 {
        x as i32 as i64
    }

    /// What the encoder asks to code, against a plain transcription of section 4.2.2 in
    /// i64: on hubs with 200 earlier neighbours (four read) and on a sheet (every count 0 to
    /// 4), values of every size up to 2^31 (motions and sums that wrap), five frames (four
    /// table sets).
    #[test]
    fn residuals_and_contexts_are_section_4_2_2s() {
        let (n, t) = hubs();
        check_against_section_4_2_2(n, &t, 5, |i| i > 4);
        let (n, t) = sheet(12);
        check_against_section_4_2_2(n, &t, 7, |i| i == 3);
    }

    /// The check on one mesh, which has a vertex whose count of earlier neighbours `shown`.
    fn check_against_section_4_2_2(
        n: usize,
        t: &[[u32; 3]],
        seed: u64,
        shown: impl Fn(u32) -> bool,
    ) {
        let anchors = [
            Anchor::None,
            Anchor::Frame(1),
            Anchor::Linear,
            Anchor::Frame(2),
            Anchor::Frame(1),
        ];
        let c = anchors.len();
        let q: Vec<[i32; 3]> = mixed(n, c, seed)
            .into_iter()
            .map(|p| p.map(|x| x.wrapping_mul(97)))
            .collect();
        let frames = Frames {
            anchors: &anchors,
            rig: None,
            vertices: n,
        };
        let traversal = Traversal::in_segments(n, t, 1);
        let order = traversal.order();
        let local: Vec<[i32; 3]> = (0..c)
            .flat_map(|k| order.iter().map(move |&v| (k, v)))
            .map(|(k, v)| q[k * n + v as usize])
            .collect();
        let mut spy = Spy(Vec::new());
        code_segment(&traversal, 0, &frames, &mut local.clone(), &mut spy).unwrap();
        let (start, near) = traversal.local(0);
        let d4 = |i: usize| {
            let d = &near[(start[i] - start[0]) as usize..(start[i + 1] - start[0]) as usize];
            d[..d.len().min(4)].to_vec()
        };
        assert!((0..n).any(|i| shown(start[i + 1] - start[i])));
        let value = |k: usize, i: usize| local[k * n + i].map(|x| x as i64);
        let mut e = vec![[0i64; 3]; c * n];
        for (k, &anchor) in anchors.iter().enumerate() {
            let a = |i: usize| -> [i64; 3] {
                let clamp = |x: i64| x.clamp(i32::MIN as i64, i32::MAX as i64);
                match anchor {
                    Anchor::None => [0; 3],
                    Anchor::Frame(d) => value(k - d as usize, i),
                    Anchor::Linear => {
                        std::array::from_fn(|x| clamp(2 * value(k - 1, i)[x] - value(k - 2, i)[x]))
                    }
                    _ => unreachable!(),
                }
            };
            for i in 0..n {
                let (contexts, flips, r) = spy.0[k * n + i];
                let d = d4(i);
                let kv = d.len() as i64;
                for x in 0..3 {
                    let moved: i64 = d
                        .iter()
                        .map(|&u| wrap(value(k, u as usize)[x] - a(u as usize)[x]))
                        .sum();
                    let residuals: i64 = d.iter().map(|&u| e[k * n + u as usize][x]).sum();
                    let w = [0, 65536, 32768, 21845, 16384][kv as usize];
                    let mean = ((2 * moved + residuals) * w + (1 << 16)).div_euclid(1 << 17);
                    let prediction = wrap(a(i)[x] + mean);
                    let residual = wrap(value(k, i)[x] - prediction);
                    assert_eq!(r[x] as i64, residual, "frame {k}, vertex {i}, axis {x}");
                    e[k * n + i][x] = residual;
                    let before = if k == 0 { 0 } else { e[(k - 1) * n + i][x] };
                    let s: i64 = d.iter().map(|&u| e[k * n + u as usize][x].abs()).sum();
                    let signs: i64 = d.iter().map(|&u| e[k * n + u as usize][x].signum()).sum();
                    let spatial = if kv == 0 {
                        0
                    } else {
                        [0, kv, 3 * kv, 8 * kv].iter().filter(|&&b| s > b).count()
                    };
                    let temporal = (before != 0) as usize + (before.abs() > 2) as usize;
                    let table =
                        90 * (4 * k / c) + 15 * anchor_class(anchor) + 5 * temporal + spatial;
                    assert_eq!(contexts[x], table, "frame {k}, vertex {i}, axis {x}");
                    let flip = signs < 0 || (signs == 0 && before < 0);
                    assert_eq!(flips[x], flip, "frame {k}, vertex {i}, axis {x}");
                }
            }
        }
    }

    #[test]
    fn table_sets_are_quarters_of_the_group() {
        assert_eq!(
            (0..8).map(|k| table_set(k, 8)).collect::<Vec<_>>(),
            [0, 0, 1, 1, 2, 2, 3, 3]
        );
        assert_eq!(
            (0..3).map(|k| table_set(k, 3)).collect::<Vec<_>>(),
            [0, 1, 2]
        );
        assert_eq!(table_set(0, 1), 0);
    }
}
