//! Quantisation of a fitted rig for the container's quantised codings (`format-spec.md`,
//! section 4.1), with the closed loop that lets the handle matrices absorb the error of the
//! quantised weights and rest pose.
//!
//! The steps, for [`Quantisation`] settings `(K, b_w, b_r, b_m)`:
//!
//! 1. The rest pose is centred on its bounding box (`r'_i = r_i - c`, and every matrix takes
//!    `t' = t + A c`, which skins to the same positions).
//! 2. Each vertex keeps its K largest weights, renormalised to sum to one.
//! 3. Closed loop (optional; [`prepare`]): the matrices are refitted by least squares given
//!    the rest pose and the sparse weights (the fit's global step,
//!    `min_T sum_ip |sum_j w_ij T_jp [r_i; 1] - v_ip|^2`), then, a few rounds, every vertex's
//!    weights are refitted among its candidate handles with at most K non-zero
//!    (`min |sum_j w_j T_jp [r_i; 1] - v_ip|^2`, `sum w = 1`, `w >= 0`), its rest position
//!    given those, and the matrices again.
//! 4. The rest pose is snapped to a grid of step `e / 2^b_r` (`e` the largest extent of its
//!    box); the weights are rounded on the simplex to multiples of `2^-b_w` (largest
//!    remainders, so the integers sum exactly to `2^b_w`) and, closed loop, moved one unit at
//!    a time between handles while that lowers the vertex's reconstruction error (error-aware
//!    rounding: the error is measured with the vertex's normal equations, not in weight space,
//!    which matters because handles far apart make some weight directions expensive and
//!    others free).
//! 5. Closed loop: the matrices are refitted once more, to the rounded weights and grid rest.
//! 6. Matrix elements are rounded to steps `s_t = d / 2^b_m` (translation, `d` the rest
//!    diagonal) and `s_t / R` (linear part, `R` the largest `|r'_i|`), so both contribute
//!    errors of the same size to a vertex. Each vertex's weights are predicted from a similar
//!    earlier neighbour ("parent") in the file.
//!
//! Steps 1-3 ([`prepare`]) do not depend on the precisions: a sweep prepares once per K and
//! rounds ([`quantise_prepared`]) at every precision.

use rayon::prelude::*;

use crate::animation::{Aabb, Animation};
use crate::coded::{QuantisedRig, RestData};
use crate::fit::frames::{self, Frames, projection, rest_from_products};
use crate::fit::handles::{RestSpan, WeightRows, complete_handles_f64, fit_handles};
use crate::fit::weights::{gram_on, nonnegative_solve, pair_moments};
use crate::player::coding::CodingError;
use crate::player::coding::matrices::{QuantisedMatrices, matrix_step};
use crate::player::coding::rest::QuantisedRest;
use crate::player::coding::weights::{QuantisedWeights, influence_starts};
use crate::player::header::{MAX_FINE_WEIGHT_BITS, MAX_QUANTISED};
pub use crate::rig::Influences;
use crate::rig::{Rig, Transform};
use crate::topology::OneRings;

/// Alternations of sparse weights and matrices in the closed loop.
const SPARSE_ROUNDS: usize = 6;

/// Quantisation settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Quantisation {
    /// K: at most this many weights per vertex (all handles: dense weights).
    pub influences: Influences,
    /// Weight precision b_w in bits (weights are multiples of `2^-b_w`), 1 ..= 16.
    pub weight_bits: u8,
    /// Rest-pose grid: `2^b_r` steps across the largest extent, 1 ..= 24; 0 keeps the rest
    /// pose in f32 (rest coding 0).
    pub rest_bits: u8,
    /// Matrix precision: translation step `d / 2^b_m`, 1 ..= 24.
    pub matrix_bits: u8,
    /// Refit the matrices (and the weights on their support) after quantising weights and
    /// rest pose; open-loop rounding otherwise.
    pub closed_loop: bool,
}

impl Default for Quantisation {
    fn default() -> Self {
        Quantisation {
            influences: Influences::All,
            weight_bits: 12,
            rest_bits: 13,
            matrix_bits: 13,
            closed_loop: true,
        }
    }
}

impl Quantisation {
    /// Checks every setting's range (what [`quantise`] would refuse), so a caller can refuse
    /// bad settings before the fit.
    pub fn validate(&self) -> Result<(), QuantiseError> {
        check(self)
    }
}

/// Why a rig cannot be quantised.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum QuantiseError {
    /// A setting out of range.
    #[error("{setting} = {value} is outside {range}")]
    Setting {
        /// Which setting.
        setting: &'static str,
        /// Its value.
        value: usize,
        /// The allowed range.
        range: &'static str,
    },
    /// The quantised data failed the format's checks (a bug in the quantiser).
    #[error("quantisation produced data a decoder would refuse: {0}")]
    Invalid(CodingError),
    /// The rig was not fitted to this animation.
    #[error(
        "the rig has {rig_vertices} vertices x {rig_frames} frames, the animation {vertices} x {frames}"
    )]
    Shape {
        /// Rig N.
        rig_vertices: usize,
        /// Rig P.
        rig_frames: usize,
        /// Animation N.
        vertices: usize,
        /// Animation P.
        frames: usize,
    },
}

impl From<CodingError> for QuantiseError {
    fn from(e: CodingError) -> Self {
        QuantiseError::Invalid(e)
    }
}

fn check(q: &Quantisation) -> Result<(), QuantiseError> {
    let bad = |setting, value: usize, lo: usize, hi: usize, range| {
        if value < lo || value > hi {
            Err(QuantiseError::Setting {
                setting,
                value,
                range,
            })
        } else {
            Ok(())
        }
    };
    if let Influences::AtMost(k) = q.influences {
        bad("influences", k, 1, 255, "1..=255")?;
    }
    bad(
        "weight bits",
        q.weight_bits as usize,
        1,
        MAX_FINE_WEIGHT_BITS as usize,
        "1..=24",
    )?;
    bad("rest bits", q.rest_bits as usize, 0, 24, "0..=24 (0: f32)")?;
    bad("matrix bits", q.matrix_bits as usize, 1, 24, "1..=24")
}

/// A rig made sparse (steps 1-3 of the module documentation), before rounding: what
/// [`quantise_prepared`] rounds at any precision. Preparing is the expensive part; one
/// preparation serves every precision of a sweep.
#[derive(Clone, Debug)]
pub struct Prepared {
    handles: usize,
    influences: usize,
    closed_loop: bool,
    kind: Transform,
    diagonal: f64,
    rest: Vec<[f64; 3]>,
    sparse: Packed,
    transforms: Vec<[f64; 12]>,
}

/// Sparse weights packed row after row, in f32 (the rig's own precision): vertex `i`'s
/// handles and weights at `starts[i] .. starts[i + 1]`. A dense 30-handle rig of 677k
/// vertices takes 160 MiB so, against 340 MiB as a vector of rows.
#[derive(Clone, Debug, PartialEq)]
struct Packed {
    starts: Vec<usize>,
    handles: Vec<u32>,
    weights: Vec<f32>,
}

impl Packed {
    /// No rows yet, with room for `rows` rows of `entries` weights in all.
    fn with_capacity(rows: usize, entries: usize) -> Packed {
        let mut starts = Vec::with_capacity(rows + 1);
        starts.push(0);
        Packed {
            starts,
            handles: Vec::with_capacity(entries),
            weights: Vec::with_capacity(entries),
        }
    }

    /// Appends one vertex's (handle, weight) pairs.
    fn push(&mut self, row: impl IntoIterator<Item = (u32, f64)>) {
        for (j, w) in row {
            self.handles.push(j);
            self.weights.push(w as f32);
        }
        self.starts.push(self.handles.len());
    }

    /// Appends every row of `other`.
    fn append(&mut self, other: &Packed) {
        let base = self.handles.len();
        self.handles.extend_from_slice(&other.handles);
        self.weights.extend_from_slice(&other.weights);
        self.starts
            .extend(other.starts[1..].iter().map(|s| base + s));
    }
}

impl WeightRows for Packed {
    fn vertices(&self) -> usize {
        self.starts.len() - 1
    }

    fn row(&self, i: usize) -> impl Iterator<Item = (u32, f64)> + Clone + '_ {
        let range = self.starts[i]..self.starts[i + 1];
        self.handles[range.clone()]
            .iter()
            .copied()
            .zip(self.weights[range].iter().map(|&w| w as f64))
    }
}

/// Rounded weights read as fractions `q / 2^bits`, for the matrices' refit.
struct Fractions<'a> {
    integers: &'a Integers,
    starts: Vec<usize>,
}

impl WeightRows for Fractions<'_> {
    fn vertices(&self) -> usize {
        self.integers.counts.len()
    }

    fn row(&self, i: usize) -> impl Iterator<Item = (u32, f64)> + Clone + '_ {
        let one = (1u64 << self.integers.bits) as f64;
        let range = self.starts[i]..self.starts[i + 1];
        self.integers.handles[range.clone()]
            .iter()
            .copied()
            .zip(self.integers.q[range].iter().map(move |&q| q as f64 / one))
    }
}

impl Prepared {
    /// K.
    pub fn influences(&self) -> usize {
        self.influences
    }

    /// Whether the weights, rest pose and matrices were refitted (closed loop).
    pub fn closed_loop(&self) -> bool {
        self.closed_loop
    }
}

/// Quantises a rig fitted to `animation` (see the module documentation).
pub fn quantise(
    rig: &Rig,
    animation: &Animation,
    settings: &Quantisation,
) -> Result<QuantisedRig, QuantiseError> {
    check(settings)?;
    let k = settings.influences.count(rig.handles());
    let prepared = prepare(rig, animation, k, settings.closed_loop)?;
    quantise_prepared(&prepared, animation, settings)
}

/// Steps 1-3 of the module documentation: centres the rest pose, keeps `influences` weights
/// per vertex and, closed-loop, alternates sparse weights, rest positions and matrices.
pub fn prepare(
    rig: &Rig,
    animation: &Animation,
    influences: usize,
    closed_loop: bool,
) -> Result<Prepared, QuantiseError> {
    check(&Quantisation {
        influences: Influences::AtMost(influences),
        ..Quantisation::default()
    })?;
    let (n, p, h) = (rig.vertices(), rig.frames(), rig.handles());
    let kind = rig.transform();
    if n != animation.vertices() || p != animation.frames() {
        return Err(QuantiseError::Shape {
            rig_vertices: n,
            rig_frames: p,
            vertices: animation.vertices(),
            frames: animation.frames(),
        });
    }
    let bounds = Aabb::of(rig.rest()).unwrap_or(Aabb {
        min: [0.0; 3],
        max: [0.0; 3],
    });
    let centre: [f64; 3] =
        std::array::from_fn(|a| 0.5 * (bounds.min[a] as f64 + bounds.max[a] as f64));
    // 1. The rest pose, centred, and the matrices for it: t' = t + A c.
    let mut rest_c: Vec<[f64; 3]> = rig
        .rest()
        .iter()
        .map(|r| std::array::from_fn(|a| r[a] as f64 - centre[a]))
        .collect();
    let mut transforms: Vec<[f64; 12]> = rig
        .transforms()
        .iter()
        .map(|m| {
            let mut t: [f64; 12] = std::array::from_fn(|e| m[e] as f64);
            for row in 0..3 {
                t[4 * row + 3] += (0..3)
                    .map(|c| m[4 * row + c] as f64 * centre[c])
                    .sum::<f64>();
            }
            t
        })
        .collect();

    // 2. K largest weights, renormalised.
    let mut sparse = Packed::with_capacity(n, n * influences.min(h));
    for row in rig.weights().chunks_exact(h) {
        sparse.push(top_k(row, influences));
    }

    // 3. Closed loop: alternate sparse weights, rest positions and matrices (a flat or
    // linear rest pose kept on its span, and the handles completed off it after each refit,
    // so they stay invertible: `fit::handles::complete_handles`).
    if closed_loop {
        let frames = Frames::Streamed(animation);
        let span = RestSpan::of(&rest_c);
        transforms = fit_handles(kind, &rest_c, &sparse, animation, frames, h, &transforms);
        complete_handles_f64(&rest_c, &sparse, h, &mut transforms);
        for _ in 0..SPARSE_ROUNDS {
            (sparse, rest_c) = weights_and_rest(
                frames,
                &rest_c,
                (rig.weights(), h),
                influences,
                &transforms,
                &sparse,
            );
            if let Some(span) = &span {
                for r in &mut rest_c {
                    *r = span.project(*r);
                }
            }
            transforms = fit_handles(kind, &rest_c, &sparse, animation, frames, h, &transforms);
            complete_handles_f64(&rest_c, &sparse, h, &mut transforms);
        }
    }

    Ok(Prepared {
        handles: h,
        influences,
        closed_loop,
        kind,
        diagonal: scale_of(bounds.diagonal(), animation),
        rest: rest_c,
        sparse,
        transforms,
    })
}

/// Steps 4-6 of the module documentation on a prepared rig, at the precisions of `settings`
/// (its `influences` and `closed_loop` are those of the preparation).
pub fn quantise_prepared(
    prepared: &Prepared,
    animation: &Animation,
    settings: &Quantisation,
) -> Result<QuantisedRig, QuantiseError> {
    check(settings)?;
    let h = prepared.handles;
    let rest_c = &prepared.rest;
    let sparse = &prepared.sparse;
    let mut transforms = prepared.transforms.clone();
    let closed_loop = prepared.closed_loop;
    // Rest pose on a grid (or kept in f32).
    let rest = if settings.rest_bits == 0 {
        RestData::Float(rest_c.iter().map(|r| r.map(|x| x as f32)).collect())
    } else {
        RestData::Grid(grid_rest(rest_c, settings.rest_bits)?)
    };
    let rest_hat: Vec<[f64; 3]> = rest
        .dequantise()
        .iter()
        .map(|r| r.map(|x| x as f64))
        .collect();

    // 4. Weights on the simplex grid; 5. matrices refitted to them.
    let mut weights = round_weights(sparse, settings.weight_bits);
    if closed_loop {
        refine_rounding(&mut weights, &rest_hat, animation, h, &transforms);
    }
    let parents = choose_parents(&weights, animation.triangles());
    if closed_loop {
        let rounded = Fractions {
            integers: &weights,
            starts: influence_starts(&weights.counts),
        };
        transforms = fit_handles(
            prepared.kind,
            &rest_hat,
            &rounded,
            animation,
            Frames::Streamed(animation),
            h,
            &transforms,
        );
        complete_handles_f64(&rest_hat, &rounded, h, &mut transforms);
    }
    // 6. Matrices.
    let diagonal = prepared.diagonal;
    let radius = rest_hat
        .iter()
        .map(|r| r.iter().map(|&x| x * x).sum::<f64>().sqrt())
        .fold(0.0, f64::max)
        .max(diagonal * 1e-6);
    let mut s_t = diagonal / (1u64 << settings.matrix_bits) as f64;
    let mut s_a = s_t / radius;
    // Every integer must fit in 2^24 steps.
    let (mut max_a, mut max_t) = (0f64, 0f64);
    for m in &transforms {
        for e in 0..12 {
            if e % 4 == 3 {
                max_t = max_t.max(m[e].abs());
            } else {
                max_a = max_a.max(m[e].abs());
            }
        }
    }
    s_a = s_a.max(max_a / MAX_QUANTISED as f64);
    s_t = s_t.max(max_t / MAX_QUANTISED as f64);
    let steps = [s_a as f32, s_t as f32];
    let q = transforms
        .iter()
        .map(|m| {
            std::array::from_fn(|e| {
                let s = matrix_step(steps, e) as f64;
                (m[e] / s)
                    .round()
                    .clamp(-(MAX_QUANTISED as f64), MAX_QUANTISED as f64) as i32
            })
        })
        .collect();
    let weights = QuantisedWeights::new(
        weights.bits,
        h,
        weights.counts,
        weights.handles,
        weights.q,
        parents,
    )?;
    Ok(QuantisedRig::new(
        rest,
        weights,
        QuantisedMatrices::new(steps, q)?,
    )?)
}

/// The length the matrices' steps are fractions of: the rest pose's diagonal `d`, or, for a
/// rest pose that is one point (`d = 0`, where a step of `0 / 2^bits` could code nothing), the
/// diagonal of the frames' box, or 1 when every frame is that point too. (Found by the
/// `roundtrip` fuzz target: eleven vertices at the origin failed to encode.)
fn scale_of(diagonal: f64, animation: &Animation) -> f64 {
    if diagonal > 0.0 {
        return diagonal;
    }
    let frames = animation.frame_bounds().diagonal();
    if frames > 0.0 { frames } else { 1.0 }
}

/// The rest pose on a grid of `2^bits` steps across its largest extent, from its box's corner.
fn grid_rest(rest: &[[f64; 3]], bits: u8) -> Result<QuantisedRest, CodingError> {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for r in rest {
        for a in 0..3 {
            lo[a] = lo[a].min(r[a]);
            hi[a] = hi[a].max(r[a]);
        }
    }
    let extent = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
    let step = if extent > 0.0 {
        (extent / (1u64 << bits) as f64) as f32
    } else {
        1.0
    };
    let origin: [f32; 3] = std::array::from_fn(|a| lo[a] as f32);
    let q = rest
        .iter()
        .map(|r| {
            std::array::from_fn(|a| {
                let x = (r[a] - origin[a] as f64) / step as f64;
                x.round()
                    .clamp(-(MAX_QUANTISED as f64), MAX_QUANTISED as f64) as i32
            })
        })
        .collect();
    QuantisedRest::new(origin, step, q)
}

/// The `k` largest positive weights of a row, renormalised to sum to one, in handle order.
fn top_k(row: &[f32], k: usize) -> Vec<(u32, f64)> {
    let mut order: Vec<usize> = (0..row.len()).filter(|&j| row[j] > 0.0).collect();
    order.sort_by(|&a, &b| row[b].total_cmp(&row[a]).then(a.cmp(&b)));
    order.truncate(k);
    if order.is_empty() {
        // No positive weight (cannot happen for a fitted rig): the largest one.
        let j = (0..row.len())
            .max_by(|&a, &b| row[a].total_cmp(&row[b]))
            .unwrap_or(0);
        return vec![(j as u32, 1.0)];
    }
    order.sort_unstable();
    let sum: f64 = order.iter().map(|&j| row[j] as f64).sum();
    order
        .into_iter()
        .map(|j| (j as u32, row[j] as f64 / sum))
        .collect()
}

/// Integer weights while they are rounded and refined: per vertex `counts[i]` influences,
/// their handles and integers (summing to `2^bits`), vertex after vertex. Becomes a
/// [`QuantisedWeights`] (checked) once its parents are chosen.
#[derive(Clone, Debug, PartialEq)]
struct Integers {
    bits: u8,
    counts: Vec<u8>,
    handles: Vec<u32>,
    q: Vec<u32>,
}

/// Rounds sparse weights to multiples of `2^-bits` that sum exactly to one: floor every
/// `w 2^bits`, then give the missing units to the largest remainders; zeros are dropped.
fn round_weights(sparse: &impl WeightRows, bits: u8) -> Integers {
    let one = 1u64 << bits;
    let mut out = Integers {
        bits,
        counts: Vec::with_capacity(sparse.vertices()),
        handles: Vec::new(),
        q: Vec::new(),
    };
    for i in 0..sparse.vertices() {
        let row: Vec<(u32, f64)> = sparse.row(i).collect();
        let sum: f64 = row.iter().map(|&(_, w)| w.max(0.0)).sum();
        let scaled: Vec<f64> = row
            .iter()
            .map(|&(_, w)| if sum > 0.0 { w.max(0.0) / sum } else { 1.0 / row.len() as f64 } * one as f64)
            .collect();
        let mut q: Vec<u64> = scaled.iter().map(|&x| x.floor() as u64).collect();
        let missing = one - q.iter().sum::<u64>().min(one);
        let mut by_remainder: Vec<usize> = (0..row.len()).collect();
        by_remainder.sort_by(|&a, &b| {
            (scaled[b] - q[b] as f64)
                .total_cmp(&(scaled[a] - q[a] as f64))
                .then(a.cmp(&b))
        });
        for &s in by_remainder.iter().cycle().take(missing as usize) {
            q[s] += 1;
        }
        let kept: Vec<(u32, u64)> = row
            .iter()
            .zip(&q)
            .filter(|&(_, &q)| q > 0)
            .map(|(&(j, _), &q)| (j, q))
            .collect();
        out.counts.push(kept.len() as u8);
        for (j, q) in kept {
            out.handles.push(j);
            out.q.push(q as u32);
        }
    }
    out
}

/// Picks each vertex's prediction parent among the earlier vertices it shares a triangle with
/// (and the previous vertex): the one whose weights predict its stored weights in the fewest
/// bits, `sum log2(1 + |q - q_parent|)`.
fn choose_parents(w: &Integers, triangles: &[[u32; 3]]) -> Vec<u32> {
    let n = w.counts.len();
    let rings = OneRings::new(n, triangles);
    let starts = influence_starts(&w.counts);
    let cost = |i: usize, p: usize| -> f64 {
        let (pi, pp) = (starts[i]..starts[i + 1] - 1, starts[p]..starts[p + 1]);
        pi.map(|s| {
            let j = w.handles[s];
            let pred = pp
                .clone()
                .find(|&t| w.handles[t] == j)
                .map(|t| w.q[t] as f64);
            let q = w.q[s] as f64;
            match pred {
                None => (q).log2() + 1.0,
                Some(p) => (1.0 + (q - p).abs()).log2() + 1.0,
            }
        })
        .sum()
    };
    (0..n)
        .into_par_iter()
        .map(|i| {
            if i == 0 {
                return 0;
            }
            let mut best = ((i - 1) as u32, cost(i, i - 1));
            for &p in rings.ring(i).iter().filter(|&&p| (p as usize) < i) {
                let c = cost(i, p as usize);
                if c < best.1 {
                    best = (p, c);
                }
            }
            best.0
        })
        .collect()
}

/// Error-aware rounding (the closed loop for the weights themselves): every vertex's integer
/// weights `q` (sum `2^b`, support fixed) are moved one unit at a time from one handle to
/// another while that lowers the vertex's reconstruction error
/// `E(x) = x^T G x - 2 b^T x` (`x = q / 2^b`, `G`, `b` its normal equations given the
/// matrices and its quantised rest position), starting from the largest-remainder rounding.
fn refine_rounding(
    w: &mut Integers,
    rest: &[[f64; 3]],
    animation: &Animation,
    h: usize,
    transforms: &[[f64; 12]],
) {
    let p = animation.frames();
    let m = pair_moments(transforms, h, p);
    let one = (1u64 << w.bits) as f64;
    let starts = influence_starts(&w.counts);
    let handles = &w.handles;
    // Vertex i's integers `out` (its range of `w.q`) refined in place.
    let refine = |i: usize, products: &nalgebra::DMatrix<f64>, row: usize, out: &mut [u32]| {
        let support = &handles[starts[i]..starts[i + 1]];
        let mut q: Vec<i64> = out.iter().map(|&v| v as i64).collect();
        let c = support.len();
        if c < 2 {
            return;
        }
        let support_idx: Vec<usize> = support.iter().map(|&j| j as usize).collect();
        let gram = gram_on(&m, h, &rest[i], &support_idx);
        let b: Vec<f64> = support_idx
            .iter()
            .map(|&j| projection(products, row, &rest[i], j))
            .collect();
        // Gradient of E at x: 2 (G x - b); a move of one unit from l to j changes E by
        // (2 g_j - 2 g_l) / Q' + (G_jj + G_ll - 2 G_jl) / Q'^2 with g = G x - b.
        let mut g: Vec<f64> = (0..c)
            .map(|x| {
                (0..c)
                    .map(|y| gram[x * c + y] * q[y] as f64 / one)
                    .sum::<f64>()
                    - b[x]
            })
            .collect();
        for _ in 0..64 * c {
            let mut best = (0.0, 0, 0);
            for j in 0..c {
                for l in 0..c {
                    if j == l || q[l] == 0 {
                        continue;
                    }
                    let delta = 2.0 * (g[j] - g[l]) / one
                        + (gram[j * c + j] + gram[l * c + l] - 2.0 * gram[j * c + l]) / (one * one);
                    if delta < best.0 {
                        best = (delta, j, l);
                    }
                }
            }
            if best.0 >= 0.0 {
                break;
            }
            let (_, j, l) = best;
            q[j] += 1;
            q[l] -= 1;
            for x in 0..c {
                g[x] += (gram[x * c + j] - gram[x * c + l]) / one;
            }
        }
        for (o, &v) in out.iter_mut().zip(&q) {
            *o = v as u32;
        }
    };
    // The integers refined in place, each block of vertices on its own range of `w.q`; then
    // the weights moved to zero leave the support.
    let n = w.counts.len();
    let mut parts = Vec::with_capacity(n.div_ceil(frames::BLOCK));
    let mut tail: &mut [u32] = &mut w.q;
    for s in (0..n).step_by(frames::BLOCK) {
        let end = (s + frames::BLOCK).min(n);
        let (part, rest) = tail.split_at_mut(starts[end] - starts[s]);
        parts.push(part);
        tail = rest;
    }
    Frames::Streamed(animation).per_block_with(transforms, h, parts, |s, len, products, part| {
        for r in 0..len {
            let i = s + r;
            refine(
                i,
                products,
                r,
                &mut part[starts[i] - starts[s]..starts[i + 1] - starts[s]],
            );
        }
    });
    let (mut read, mut write) = (0, 0);
    for count in w.counts.iter_mut() {
        let mut kept = 0u8;
        for _ in 0..*count {
            let v = w.q[read];
            if v > 0 {
                w.handles[write] = w.handles[read];
                w.q[write] = v;
                write += 1;
                kept += 1;
            }
            read += 1;
        }
        *count = kept;
    }
    w.handles.truncate(write);
    w.q.truncate(write);
}

/// One round of the closed loop's local steps, in one pass over the frames: every vertex's
/// weights, minimising `sum_p |sum_j w_j T_jp [r_i; 1] - v_ip|^2` with `sum_j w_j = 1`,
/// `w >= 0` and at most `k` non-zero weights, over the vertex's candidate handles (its 2k
/// largest fitted weights in `fitted`, N x h, and its current support), by backward
/// elimination (solve on the support, drop the most negative weight or, once none is
/// negative, the smallest while more than `k` remain, repeat); then its rest position given
/// those weights ([`rest_from_products`]).
///
/// Both come from the pair moments `M_jl = sum_p T_jp^T T_lp` (4x4 per handle pair, once: a
/// vertex's Gram matrix is `G_jl = [r; 1]^T M_jl [r; 1]`) and the vertex's trajectory
/// products ([`Frames::per_block`]), one matrix product per block of vertices. The weights
/// are packed block by block, so that no vector of rows is ever held.
fn weights_and_rest(
    frames: Frames,
    rest: &[[f64; 3]],
    (fitted, h): (&[f32], usize),
    k: usize,
    transforms: &[[f64; 12]],
    current: &Packed,
) -> (Packed, Vec<[f64; 3]>) {
    let m = pair_moments(transforms, h, frames.frames());
    let blocks = frames.per_block(transforms, h, |s, len, products| {
        let mut weights = Packed::with_capacity(len, len * k.min(h));
        let mut rests = Vec::with_capacity(len);
        for r in 0..len {
            let i = s + r;
            let mut cand: Vec<usize> = top_k(&fitted[i * h..(i + 1) * h], 2 * k)
                .iter()
                .map(|&(j, _)| j as usize)
                .collect();
            cand.extend(current.row(i).map(|(j, _)| j as usize));
            cand.sort_unstable();
            cand.dedup();
            let gram = gram_on(&m, h, &rest[i], &cand);
            let b: Vec<f64> = cand
                .iter()
                .map(|&j| projection(products, r, &rest[i], j))
                .collect();
            let w = nonnegative_solve(&gram, &b, &cand, k);
            rests.push(rest_from_products(&rest[i], &w, &m, h, products, r));
            weights.push(w);
        }
        (weights, rests)
    });
    let entries = blocks.iter().map(|(w, _)| w.handles.len()).sum();
    let mut weights = Packed::with_capacity(rest.len(), entries);
    let mut rests = Vec::with_capacity(rest.len());
    for (w, r) in blocks {
        weights.append(&w);
        rests.extend(r);
    }
    (weights, rests)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_round_to_exact_sums() {
        let sparse: crate::fit::handles::Sparse = vec![
            vec![(0, 1.0 / 3.0), (2, 1.0 / 3.0), (5, 1.0 / 3.0)],
            vec![(1, 0.999), (3, 0.001)],
            vec![(4, 1.0)],
        ];
        let q = round_weights(&sparse, 4);
        // 16/3 = 5.33 each: floors 5, 5, 5 and the one missing unit to the first (ties by order).
        assert_eq!(q.counts, vec![3, 1, 1]);
        assert_eq!(q.q, vec![6, 5, 5, 16, 16]);
        assert_eq!(q.handles, vec![0, 2, 5, 1, 4]);
        let w = QuantisedWeights::new(q.bits, 6, q.counts, q.handles, q.q, vec![0, 0, 1]).unwrap();
        let (k, _, values) = w.dequantise();
        for row in values.chunks_exact(k) {
            assert_eq!(row.iter().sum::<f32>(), 1.0);
        }
    }

    #[test]
    fn packed_and_rounded_weights_read_back_by_rows() {
        let rows = [vec![(0, 0.25), (2, 0.75)], vec![], vec![(1, 1.0)]];
        let mut packed = Packed::with_capacity(3, 3);
        for row in &rows {
            packed.push(row.iter().copied());
        }
        let mut twice = Packed::with_capacity(0, 0);
        twice.append(&packed);
        twice.append(&packed);
        assert_eq!(twice.vertices(), 6);
        for i in 0..6 {
            assert_eq!(twice.row(i).collect::<Vec<_>>(), rows[i % 3]);
        }
        let integers = Integers {
            bits: 4,
            counts: vec![2, 1],
            handles: vec![0, 3, 1],
            q: vec![4, 12, 16],
        };
        let fractions = Fractions {
            starts: influence_starts(&integers.counts),
            integers: &integers,
        };
        assert_eq!(fractions.vertices(), 2);
        assert_eq!(fractions.row(0).collect::<Vec<_>>(), [(0, 0.25), (3, 0.75)]);
        assert_eq!(fractions.row(1).collect::<Vec<_>>(), [(1, 1.0)]);
    }

    #[test]
    fn top_k_keeps_the_largest_in_handle_order() {
        let w = top_k(&[0.1, 0.4, 0.0, 0.3, 0.2], 3);
        let handles: Vec<u32> = w.iter().map(|e| e.0).collect();
        assert_eq!(handles, vec![1, 3, 4]);
        assert!((w.iter().map(|e| e.1).sum::<f64>() - 1.0).abs() < 1e-12);
        assert!((w[0].1 - 0.4 / 0.9).abs() < 1e-6);
    }
}
