//! Sparse rigs fitted as such: at most K influences per vertex and handles of one kind
//! ([`Transform`]: affine, similarity or rigid), the rig an engine plays.
//!
//! The flat-intersection fit finds the best dense rig, whose handles sit at the corners of a
//! simplex around the data; truncating its weights to K loses much (horse-gallop, h = 30:
//! E_RMS 0.16 dense, 2.3 at K = 4). A sparse rig wants handles that each follow one part of
//! the mesh, so this fit starts from a clustering of the vertices by their motion and
//! alternates cheap steps on the sparse problem itself, as Smooth Skinning Decomposition with
//! Rigid Bones (Le and Deng 2012) and Kavan et al. (2010) do:
//!
//! 1. **Seeds**: k-means++ over the vertices, where a seed is the rigid motion of a vertex's
//!    one-ring (Procrustes, frame by frame) and a vertex's distance to it is its error
//!    `e(i, T) = sum_p |T_p [r_i; 1] - v_ip|^2`.
//! 2. **Clusters**: Lloyd rounds: every vertex goes to the handle that explains it best, every
//!    handle is refitted to its vertices (rigid, or similarity for the other kinds).
//! 3. **Alternation** from one-hot weights, until the energy stops falling:
//!    - weights: per vertex, `min sum_p |sum_j w_j T_jp [r_i; 1] - v_ip|^2` with `w >= 0`,
//!      `sum w = 1`, at most K non-zero, among the handles of its own and its neighbours'
//!      supports and the four that explain it best alone; a vertex keeps its weights when the
//!      new support does worse (the support search is greedy), so no step raises the energy;
//!    - then one Levenberg-Marquardt step on rest positions (once they move), weights on those
//!      supports and handles together ([`newton`](super::newton)), kept when it lowers the
//!      energy. Moving one block at a time (rest positions, then handles given weights:
//!      affine by least squares, rigid and similarity by block coordinate descent on weighted
//!      Procrustes problems, [`handles`](super::handles)) crawls along the valleys that couple
//!      them: on crane (h = 40, rigid, K = 4) that alternation, Anderson-accelerated, reached
//!      E_RMS 2.02 in 40 iterations and 1.96 in 120; with the joint step, 1.94 in 40 and 1.90
//!      in 60. Past [`NEWTON_HANDLES`] handles the fit alternates the blocks with Anderson
//!      acceleration.
//!
//!    - when the energy settles (or every [`RESEED_AFTER`] iterations), the least used
//!      handle moves to the one-ring the rig explains worst, with that ring's rigid motion;
//!      a move that does not pay is undone and the next tries another handle. The rest
//!      positions join only after these re-seedings (a rest pose bent around a misplaced
//!      handle hides it), and a rest pose that spans fewer than three directions keeps its
//!      rest positions on its span. A fit that reaches a rig reproducing the clip to f32
//!      round-off stops there: on the fox (made by 24 rigid bones) and on random rigid
//!      four-influence rigs this finds a rig as good as the one that made the frames.
//!
//!    The alternation reads the frames in their principal temporal directions, as many as
//!    leave out a thousandth of the error when the basis is made (and again each time the
//!    error falls tenfold): on crane (3P = 525) 192 directions, so that its products cost a
//!    third; the last handle step reads the frames themselves.

use nalgebra::{DMatrix, Matrix3, Vector3};
use rayon::prelude::*;

use super::anderson::Anderson;
use super::frames::{Frames, Reduced, projection, rest_from_products, trajectory_products};
use super::handles::{
    DENSE_PAIRS, RestSpan, Sparse, apply, fit_handles, procrustes, rigid_handles,
};
use super::linalg::SplitMix;
use super::newton::Linearised;
use super::problem::principal_directions;
use super::weights::{gram_on, moment_form, nonnegative_solve, pair_moments};
use crate::animation::Animation;
use crate::rig::Transform;
use crate::topology::OneRings;

/// Seeds drawn per handle by greedy k-means++.
const SEED_DRAWS: usize = 4;

/// An alternation has settled when an iteration gains less than this share of the energy.
const SETTLED: f64 = 2e-3;

/// Iterations between re-seedings at most.
const RESEED_AFTER: usize = 10;

/// Re-seedings in a row that do not pay end them.
const RESEED_FAILURES: usize = 3;

/// The rest pose joins the alternation after the re-seedings, or once `1 / REST_AFTER` of the
/// iterations are spent.
const REST_AFTER: usize = 3;

/// Lloyd rounds of the clustering.
const LLOYD_ROUNDS: usize = 12;

/// Handles that explain a vertex best alone among its candidates in the weight step.
const SINGLES: usize = 4;

/// Past steps mixed by Anderson acceleration.
const ANDERSON_DEPTH: usize = 5;

/// The most handles for which the fit takes Levenberg-Marquardt steps ([`Linearised`]: its
/// products keep h^2 pair moments); past them it alternates with Anderson acceleration.
const NEWTON_HANDLES: usize = DENSE_PAIRS;

/// The Levenberg-Marquardt damping at the start, its floor, and its factors after a step that
/// lowers the energy and after one that does not; tries per iteration at most.
const LM_START: f64 = 1e-3;
const LM_FLOOR: f64 = 1e-9;
const LM_FALL: f64 = 0.3;
const LM_RISE: f64 = 10.0;
const LM_TRIES: usize = 4;

/// Conjugate-gradient iterations of a Levenberg-Marquardt step at most. On crane (rigid, K = 4)
/// 10 leave about half of the residual and reach E_RMS 1.90 in 60 iterations, and more do
/// better per iteration and worse per second; but near an exact rig the steps' accuracy
/// decides whether the fit gets there (fox-skinned, rigid K = 4, h = 24, 60 iterations:
/// E_RMS 0.24 with 10, 0.0024 with 20), and 20 cost crane about a third more time.
const LM_CONJUGATE_GRADIENTS: usize = 20;

/// What the sparse fit produced (in the input's coordinates, f64).
pub(crate) struct SparseRig {
    pub rest: Vec<[f64; 3]>,
    pub sparse: Sparse,
    pub transforms: Vec<[f64; 12]>,
    pub iterations: usize,
    pub accelerated: usize,
    pub energy: f64,
}

/// A rig during the alternation: rest positions, weights, handles and its energy.
type State = (Vec<[f64; 3]>, Sparse, Vec<[f64; 12]>, f64);

/// What the weight and rest steps need of the handles: their pair moments and the trajectory
/// products.
struct Moments {
    m: Vec<[f64; 16]>,
    products: DMatrix<f64>,
}

/// Vertex `i`'s squared error over all frames from the moments:
/// `w^T G w - 2 b . w + |v_i|^2` (`norm = |v_i|^2`).
fn vertex_energy(
    moments: &Moments,
    rest: &[f64; 3],
    row: &[(u32, f64)],
    norm: f64,
    i: usize,
    h: usize,
) -> f64 {
    let support: Vec<usize> = row.iter().map(|e| e.0 as usize).collect();
    let gram = gram_on(&moments.m, h, rest, &support);
    let c = support.len();
    let mut e = norm;
    for x in 0..c {
        let wx = row[x].1;
        e -= 2.0 * wx * projection(&moments.products, i, rest, support[x]);
        for y in 0..c {
            e += wx * row[y].1 * gram[x * c + y];
        }
    }
    e.max(0.0)
}

/// The sum of squared errors over every vertex and frame ([`vertex_energy`]).
fn energy_from(
    moments: &Moments,
    rest: &[[f64; 3]],
    sparse: &Sparse,
    norms: &[f64],
    h: usize,
) -> f64 {
    (0..rest.len())
        .into_par_iter()
        .map(|i| vertex_energy(moments, &rest[i], &sparse[i], norms[i], i, h))
        .sum()
}

/// The rigid motion of vertex `i`'s one-ring (with `i`), frame by frame (Procrustes), and
/// the mean squared error it leaves on the ring.
fn ring_motion_of(
    rest: &[[f64; 3]],
    rings: &OneRings,
    animation: &Animation,
    i: usize,
) -> (Vec<[f64; 12]>, f64) {
    let members: Vec<usize> = std::iter::once(i)
        .chain(rings.ring(i).iter().map(|&k| k as usize))
        .collect();
    let mass = members.len() as f64;
    let mut c = [0f64; 3];
    for &k in &members {
        for a in 0..3 {
            c[a] += rest[k][a] / mass;
        }
    }
    let spread: f64 = members
        .iter()
        .map(|&k| (0..3).map(|a| (rest[k][a] - c[a]).powi(2)).sum::<f64>())
        .sum();
    let mut misfit = 0.0;
    let motion = (0..animation.frames())
        .map(|f| {
            let v = animation.frame(f);
            let mut cross = Matrix3::<f64>::zeros();
            let mut target = Vector3::<f64>::zeros();
            for &k in &members {
                let q = Vector3::from_fn(|a, _| v[k][a] as f64);
                let d = Vector3::from_fn(|a, _| rest[k][a] - c[a]);
                cross += q * d.transpose();
                target += q / mass;
            }
            let t = procrustes(Transform::Rigid, &cross, &target, &c, spread).unwrap_or(IDENTITY);
            for &k in &members {
                let y = apply(&t, &rest[k]);
                misfit += (0..3).map(|a| (y[a] - v[k][a] as f64).powi(2)).sum::<f64>();
            }
            t
        })
        .collect();
    (motion, misfit / mass)
}

/// A seed near vertex `i`: the rigid motion of the one-ring, among `i`'s and its
/// neighbours', that fits its own ring best (a vertex on the border of two parts moves with
/// neither; a neighbour inside one of them does).
fn ring_motion(
    rest: &[[f64; 3]],
    rings: &OneRings,
    animation: &Animation,
    i: usize,
) -> Vec<[f64; 12]> {
    std::iter::once(i)
        .chain(rings.ring(i).iter().map(|&k| k as usize))
        .map(|k| ring_motion_of(rest, rings, animation, k))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|m| m.0)
        .unwrap_or_default()
}

/// The identity 3x4 matrix.
const IDENTITY: [f64; 12] = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];

/// Every vertex's error under one handle's motion `t` (P matrices), from the frames held
/// (3P x N: a vertex's trajectory is one contiguous column).
fn errors_under(rest: &[[f64; 3]], frames: &DMatrix<f64>, t: &[[f64; 12]]) -> Vec<f64> {
    (0..rest.len())
        .into_par_iter()
        .map(|i| {
            let v = frames.column(i);
            t.iter()
                .enumerate()
                .map(|(f, tf)| {
                    let y = apply(tf, &rest[i]);
                    (0..3).map(|a| (y[a] - v[3 * f + a]).powi(2)).sum::<f64>()
                })
                .sum()
        })
        .collect()
}

/// Steps 1 and 2: h handles from a clustering of the vertices by motion, and every vertex's
/// cluster.
fn cluster(
    rest: &[[f64; 3]],
    rings: &OneRings,
    animation: &Animation,
    (frames, norms): (&DMatrix<f64>, &[f64]),
    h: usize,
    kind: Transform,
) -> (Vec<[f64; 12]>, Vec<u32>) {
    let (n, p) = (rest.len(), animation.frames());
    let mut rng = SplitMix(0x5EED_F1A7);
    // Handle-major while seeding: motion[j] = P matrices.
    let mut motion: Vec<Vec<[f64; 12]>> = Vec::with_capacity(h);
    let mut best = vec![f64::INFINITY; n];
    let mut label = vec![0u32; n];
    while motion.len() < h {
        let total: f64 = best.iter().filter(|e| e.is_finite()).sum();
        // Greedy k-means++: of a few seeds drawn in proportion to the error, the one that
        // lowers the total most.
        let draws = if motion.is_empty() || total <= 0.0 {
            1
        } else {
            SEED_DRAWS
        };
        let mut chosen: Option<(f64, Vec<[f64; 12]>, Vec<f64>)> = None;
        for _ in 0..draws {
            let seed = if motion.is_empty() || total <= 0.0 {
                (rng.next_u64() % n as u64) as usize
            } else {
                let mut x = rng.uniform() * total;
                let mut pick = n - 1;
                for (i, &e) in best.iter().enumerate() {
                    x -= e;
                    if x <= 0.0 {
                        pick = i;
                        break;
                    }
                }
                pick
            };
            let t = ring_motion(rest, rings, animation, seed);
            let e = errors_under(rest, frames, &t);
            let after: f64 = e.iter().zip(&best).map(|(a, b)| a.min(*b)).sum();
            if chosen.as_ref().is_none_or(|c| after < c.0) {
                chosen = Some((after, t, e));
            }
        }
        let (_, t, e) = chosen.expect("at least one draw");
        let j = motion.len() as u32;
        for i in 0..n {
            if e[i] < best[i] {
                best[i] = e[i];
                label[i] = j;
            }
        }
        motion.push(t);
    }
    let cluster_kind = if kind == Transform::Rigid {
        Transform::Rigid
    } else {
        Transform::Similarity
    };
    // Frame-major from here on.
    let mut transforms: Vec<[f64; 12]> = (0..p * h).map(|x| motion[x % h][x / h]).collect();
    for _ in 0..LLOYD_ROUNDS {
        let sparse: Sparse = label.iter().map(|&j| vec![(j, 1.0)]).collect();
        transforms = rigid_handles(cluster_kind, rest, &sparse, animation, h, &transforms, 1);
        // Reassign; an emptied handle takes the worst-explained vertex's ring.
        let m = pair_moments(&transforms, h, p);
        let products = trajectory_products(Frames::Held(frames), &transforms, h);
        let errors: Vec<(u32, f64)> = (0..n)
            .into_par_iter()
            .map(|i| {
                let b = projections(&products, &rest[i], i, h);
                let e = |j: usize| {
                    (moment_form(&m[j * h + j], &rest[i]) - 2.0 * b[j] + norms[i]).max(0.0)
                };
                let j = (0..h).min_by(|&x, &y| e(x).total_cmp(&e(y))).unwrap_or(0);
                (j as u32, e(j))
            })
            .collect();
        let changed = errors
            .iter()
            .zip(&label)
            .filter(|(e, l)| e.0 != **l)
            .count();
        for (l, e) in label.iter_mut().zip(&errors) {
            *l = e.0;
        }
        let mut count = vec![0usize; h];
        for &l in &label {
            count[l as usize] += 1;
        }
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| errors[b].1.total_cmp(&errors[a].1));
        let mut worst = order.into_iter();
        let mut reseeded = false;
        for j in 0..h {
            if count[j] == 0
                && let Some(i) = worst.next()
            {
                let t = ring_motion(rest, rings, animation, i);
                for f in 0..p {
                    transforms[f * h + j] = t[f];
                }
                count[label[i] as usize] -= 1;
                label[i] = j as u32;
                reseeded = true;
            }
        }
        if changed == 0 && !reseeded {
            break;
        }
    }
    (transforms, label)
}

/// Candidate handles of vertex `i` for the weight step: its own and its neighbours' supports
/// and the handles `single` that explain it best alone (sorted, without repeats).
fn candidates(sparse: &Sparse, rings: &OneRings, i: usize, single: &[u32]) -> Vec<usize> {
    let mut c: Vec<usize> = sparse[i].iter().map(|e| e.0 as usize).collect();
    for &k in rings.ring(i) {
        c.extend(sparse[k as usize].iter().map(|e| e.0 as usize));
    }
    c.extend(single.iter().map(|&j| j as usize));
    c.sort_unstable();
    c.dedup();
    c
}

/// `w^T G w - 2 b^T w` for weights `row` over handles among the candidates `cand`, with `G`
/// and `b` over `cand` (a vertex's error up to a constant).
fn objective(gram: &[f64], b: &[f64], cand: &[usize], row: &[(u32, f64)]) -> f64 {
    let c = cand.len();
    let at: Vec<(usize, f64)> = row
        .iter()
        .filter_map(|&(j, w)| cand.binary_search(&(j as usize)).ok().map(|x| (x, w)))
        .collect();
    let mut e = 0.0;
    for &(x, wx) in &at {
        e -= 2.0 * b[x] * wx;
        for &(y, wy) in &at {
            e += wx * wy * gram[x * c + y];
        }
    }
    e
}

/// Vertex `i`'s `b_j` for every handle ([`projection`]).
fn projections(products: &DMatrix<f64>, rest: &[f64; 3], i: usize, h: usize) -> Vec<f64> {
    (0..h).map(|j| projection(products, i, rest, j)).collect()
}

/// The `count` handles that explain a vertex best alone, by
/// `e(i, T_j) = [r; 1]^T M_jj [r; 1] - 2 b_j + const`.
fn best_singles(m: &[[f64; 16]], rest: &[f64; 3], b: &[f64], h: usize, count: usize) -> Vec<u32> {
    let e: Vec<f64> = (0..h)
        .map(|j| moment_form(&m[j * h + j], rest) - 2.0 * b[j])
        .collect();
    let mut order: Vec<u32> = (0..h as u32).collect();
    order.sort_by(|&x, &y| e[x as usize].total_cmp(&e[y as usize]));
    order.truncate(count);
    order
}

/// True when an iteration from `before` to `after` gained at most `tolerance` of it.
fn next_stops(before: f64, after: f64, tolerance: f64) -> bool {
    before - after <= tolerance * before
}

/// Moves the handle of least total weight, among those not in `skip`, to the vertex whose
/// one-ring the rig explains worst ([`vertex_energy`] from the handles' moments), with that
/// one-ring's rigid motion (the next weight step picks it up there); returns the handle.
fn reseed(
    (rest, sparse): (&[[f64; 3]], &Sparse),
    (moments, norms): (&Moments, &[f64]),
    rings: &OneRings,
    animation: &Animation,
    (h, skip): (usize, &[usize]),
    transforms: &mut [[f64; 12]],
) -> Option<usize> {
    let p = animation.frames();
    let errors: Vec<f64> = (0..rest.len())
        .into_par_iter()
        .map(|i| vertex_energy(moments, &rest[i], &sparse[i], norms[i], i, h))
        .collect();
    let ring_error = |i: usize| {
        errors[i]
            + rings
                .ring(i)
                .iter()
                .map(|&k| errors[k as usize])
                .sum::<f64>()
    };
    let worst = (0..rest.len()).max_by(|&a, &b| ring_error(a).total_cmp(&ring_error(b)))?;
    let mut mass = vec![0f64; h];
    for row in sparse {
        for &(j, w) in row {
            mass[j as usize] += w;
        }
    }
    let least = (0..h)
        .filter(|j| !skip.contains(j))
        .min_by(|&a, &b| mass[a].total_cmp(&mass[b]))?;
    let t = ring_motion(rest, rings, animation, worst);
    for f in 0..p {
        transforms[f * h + least] = t[f];
    }
    Some(least)
}

/// The share of the error that the temporal basis of the alternation may leave out when it is
/// made ([`reduced_frames`]).
const REDUCED_ALLOWANCE: f64 = 1e-3;

/// The basis is made again once the error falls below this share of the one it was made for
/// (its truncation is then 1% of the error).
const REBUILD_FALL: f64 = 0.1;

/// The frames (3P x N) in their principal temporal directions, as many as leave out at most
/// `allowance` of their energy ([`principal_directions`]), or `None` when that is nearly all
/// of them.
fn reduced_frames(frames: &DMatrix<f64>, allowance: f64) -> Option<Reduced> {
    let (rows, n) = frames.shape();
    let basis = principal_directions(n, rows, |i, row| frames[(row, i)], allowance)?;
    Some(Reduced::new(frames, basis))
}

/// The frames the alternation reads: in the basis when there is one.
fn data_of<'a>(reduced: &'a Option<(Reduced, f64)>, frames: &'a DMatrix<f64>) -> Frames<'a> {
    match reduced {
        Some((r, _)) => Frames::Reduced(r),
        None => Frames::Held(frames),
    }
}

/// Settings of the sparse fit.
pub(crate) struct SparseParams {
    pub handles: usize,
    pub influences: usize,
    pub kind: Transform,
    pub iterations: usize,
    pub tolerance: f64,
    pub rest_update: bool,
    pub acceleration: bool,
    /// The energy at or below which the rig counts as exact and the fit stops.
    pub exact: f64,
}

/// What the alternation holds fixed: the clip, its frames (3P x N) and their squared norms,
/// the one-rings, the rest pose's span and the settings.
struct Alternation<'a> {
    animation: &'a Animation,
    frames: DMatrix<f64>,
    norms: Vec<f64>,
    rings: OneRings,
    span: Option<RestSpan>,
    kind: Transform,
    h: usize,
    k: usize,
}

impl<'a> Alternation<'a> {
    fn new(animation: &'a Animation, rest: &[[f64; 3]], params: &SparseParams) -> Self {
        let p = animation.frames();
        let frames = DMatrix::<f64>::from_fn(3 * p, rest.len(), |row, i| {
            animation.frame(row / 3)[i][row % 3] as f64
        });
        let norms = (0..rest.len())
            .map(|i| frames.column(i).norm_squared())
            .collect();
        Alternation {
            animation,
            frames,
            norms,
            rings: OneRings::new(rest.len(), animation.triangles()),
            // A rest pose that spans fewer than three directions (a flat sheet) stays on its
            // span: moved off it, the rest positions give the handles' normal columns data to
            // fit, and the alternation drifts to handles that collapse the normal
            // (cloth-drape, affine K = 4).
            span: RestSpan::of(rest),
            kind: params.kind,
            h: params.handles,
            k: params.influences.max(1),
        }
    }

    /// Keeps rest positions on the rest pose's span, when it has fewer than three directions.
    fn on_span(&self, rest: &mut [[f64; 3]]) {
        if let Some(span) = &self.span {
            rest.iter_mut().for_each(|r| *r = span.project(*r));
        }
    }

    /// The handle step on the frames themselves.
    fn exact_handles(
        &self,
        rest: &[[f64; 3]],
        sparse: &Sparse,
        transforms: &[[f64; 12]],
    ) -> Vec<[f64; 12]> {
        let data = Frames::Held(&self.frames);
        fit_handles(
            self.kind,
            rest,
            sparse,
            self.animation,
            data,
            self.h,
            transforms,
        )
    }

    fn moments_of(&self, data: Frames, transforms: &[[f64; 12]]) -> Moments {
        Moments {
            m: pair_moments(transforms, self.h, self.animation.frames()),
            products: trajectory_products(data, transforms, self.h),
        }
    }

    fn energy(&self, moments: &Moments, rest: &[[f64; 3]], sparse: &Sparse) -> f64 {
        energy_from(moments, rest, sparse, &self.norms, self.h)
    }

    /// The frames the alternation reads: in the basis when there is one.
    fn data<'b>(&'b self, reduced: &'b Option<(Reduced, f64)>) -> Frames<'b> {
        data_of(reduced, &self.frames)
    }

    /// The weight step: per vertex, the best weights on at most K of its candidates, given
    /// the handles (whose moments are `at`) and rest positions.
    fn weight_step(&self, rest: &[[f64; 3]], sparse: &Sparse, at: &Moments) -> Sparse {
        let (m, products, h) = (&at.m, &at.products, self.h);
        (0..rest.len())
            .into_par_iter()
            .map(|i| {
                let b = projections(products, &rest[i], i, h);
                let single = best_singles(m, &rest[i], &b, h, SINGLES);
                let cand = candidates(sparse, &self.rings, i, &single);
                let gram = gram_on(m, h, &rest[i], &cand);
                let bc: Vec<f64> = cand.iter().map(|&j| b[j]).collect();
                let w = nonnegative_solve(&gram, &bc, &cand, self.k);
                // The support search is greedy: keep the vertex's weights when they still do
                // better, so that no step raises the energy.
                if objective(&gram, &bc, &cand, &sparse[i]) < objective(&gram, &bc, &cand, &w) {
                    sparse[i].clone()
                } else {
                    w
                }
            })
            .collect()
    }

    /// One alternation (weights, rest positions when they move, handles) from `from`, whose
    /// handles have the moments `from.moments`.
    fn step(&self, data: Frames, from: Borrowed, moments: &Moments, rest_update: bool) -> Rig {
        let (m, products) = (&moments.m, &moments.products);
        let next = self.weight_step(from.rest, from.sparse, moments);
        let mut rest = from.rest.to_vec();
        if rest_update {
            rest.par_iter_mut().enumerate().for_each(|(i, r)| {
                *r = rest_from_products(r, &next[i], m, self.h, products, i);
            });
            self.on_span(&mut rest);
        }
        let transforms = fit_handles(
            self.kind,
            &rest,
            &next,
            self.animation,
            data,
            self.h,
            from.transforms,
        );
        let moments = self.moments_of(data, &transforms);
        let e = self.energy(&moments, &rest, &next);
        Rig {
            rest,
            sparse: next,
            transforms,
            e,
            moments,
        }
    }

    /// A Levenberg-Marquardt step from `from`: the damping `lambda` falls after a step that
    /// lowers the energy and rises until one does (at most LM_TRIES times; `None` when none
    /// did).
    fn levenberg_marquardt(
        &self,
        data: Frames,
        from: &Rig,
        rest_moving: bool,
        lambda: &mut f64,
    ) -> Option<Rig> {
        let linear = Linearised::new(
            self.kind,
            data,
            (&from.rest, &from.sparse, &from.transforms),
            (&from.moments.m, &from.moments.products),
            self.h,
            rest_moving,
        );
        for _ in 0..LM_TRIES {
            let (mut rest, sparse, transforms) = linear.propose(*lambda, LM_CONJUGATE_GRADIENTS);
            self.on_span(&mut rest);
            // A step too long for the linearisation may overflow (a similarity's scale is an
            // exponential): it is refused like any that does not lower the energy.
            let finite = transforms.iter().flatten().all(|x| x.is_finite())
                && rest.iter().flatten().all(|x| x.is_finite());
            let moments = self.moments_of(data, &transforms);
            let e = self.energy(&moments, &rest, &sparse);
            if finite && e.is_finite() && e < from.e {
                *lambda = (*lambda * LM_FALL).max(LM_FLOOR);
                return Some(Rig {
                    rest,
                    sparse,
                    transforms,
                    e,
                    moments,
                });
            }
            *lambda *= LM_RISE;
        }
        None
    }

    /// An iteration for at most [`NEWTON_HANDLES`] handles: the weights first (the handles
    /// and their moments stay), then rest positions, weights and handles together.
    fn newton_iteration(&self, data: Frames, rig: &mut Rig, run: &mut Run) {
        rig.sparse = self.weight_step(&rig.rest, &rig.sparse, &rig.moments);
        rig.e = self.energy(&rig.moments, &rig.rest, &rig.sparse);
        if let Some(next) = self.levenberg_marquardt(data, rig, run.rest_moving, &mut run.lambda) {
            *rig = next;
            run.accelerated += 1;
        }
    }

    /// An iteration past [`NEWTON_HANDLES`] handles: an alternation, Anderson-accelerated when
    /// `acceleration`, kept when it does not raise the energy.
    fn accelerated_iteration(
        &self,
        data: Frames,
        rig: &mut Rig,
        run: &mut Run,
        acceleration: bool,
    ) {
        let p = self.animation.frames();
        let before = rig.e;
        let mut next = self.step(data, rig.borrowed(), &rig.moments, run.rest_moving);
        if acceleration
            && let Some(x) = run.anderson.propose(
                &pack(&rig.rest, &rig.transforms),
                &pack(&next.rest, &next.transforms),
            )
        {
            let (rx, tx) = unpack(&x, p, self.h);
            let from = Borrowed {
                rest: &rx,
                sparse: &next.sparse,
                transforms: &tx,
            };
            let mixed = self.step(data, from, &self.moments_of(data, &tx), run.rest_moving);
            if mixed.e < next.e {
                next = mixed;
                run.accelerated += 1;
            } else {
                run.anderson.reset();
            }
        }
        if next.e <= before {
            *rig = next;
        }
    }

    /// The end of the re-seedings' round: a re-seeding that did not pay is undone (the
    /// alternation goes on from the best rig) and the next moves another handle; the least
    /// used handle of the best rig so far moves to where that rig explains the mesh worst (at
    /// most h times), until RESEED_FAILURES in a row did not pay.
    fn reseed_round(&self, data: Frames, rig: &mut Rig, run: &mut Run) {
        match &run.best {
            Some(b) if b.3 <= rig.e => {
                (rig.rest, rig.sparse, rig.transforms) = (b.0.clone(), b.1.clone(), b.2.clone());
                rig.moments = self.moments_of(data, &rig.transforms);
                rig.e = b.3;
                run.failed.extend(run.moved);
            }
            _ => {
                let (rest, sparse, transforms) =
                    (rig.rest.clone(), rig.sparse.clone(), rig.transforms.clone());
                run.best = Some((rest, sparse, transforms, rig.e));
                run.failed.clear();
            }
        }
        run.anderson.reset();
        run.lambda = LM_START;
        if run.reseeds >= self.h || run.failed.len() >= RESEED_FAILURES {
            run.reseeding = false;
            return;
        }
        run.moved = reseed(
            (&rig.rest, &rig.sparse),
            (&rig.moments, &self.norms),
            &self.rings,
            self.animation,
            (self.h, &run.failed),
            &mut rig.transforms,
        );
        rig.moments = self.moments_of(data, &rig.transforms);
        rig.e = self.energy(&rig.moments, &rig.rest, &rig.sparse);
        run.reseeds += 1;
        run.since = 0;
    }
}

/// A rig during the alternation: rest positions, weights, handles, its energy and its
/// handles' moments.
struct Rig {
    rest: Vec<[f64; 3]>,
    sparse: Sparse,
    transforms: Vec<[f64; 12]>,
    e: f64,
    moments: Moments,
}

/// A rig's rest positions, weights and handles, borrowed.
#[derive(Clone, Copy)]
struct Borrowed<'a> {
    rest: &'a [[f64; 3]],
    sparse: &'a Sparse,
    transforms: &'a [[f64; 12]],
}

impl Rig {
    fn borrowed(&self) -> Borrowed<'_> {
        Borrowed {
            rest: &self.rest,
            sparse: &self.sparse,
            transforms: &self.transforms,
        }
    }
}

/// The alternation's schedule: iterations, re-seedings, the rest pose joining, acceleration.
struct Run {
    iterations: usize,
    accelerated: usize,
    anderson: Anderson,
    lambda: f64,
    /// The best state before the latest re-seeding (the alternation itself never rises).
    best: Option<State>,
    reseeds: usize,
    /// Iterations since the latest re-seeding (or the rest pose joining).
    since: usize,
    reseeding: bool,
    /// The handle the latest re-seeding moved, and those whose re-seedings did not pay since
    /// the last that did.
    moved: Option<usize>,
    failed: Vec<usize>,
    rest_moving: bool,
}

impl Run {
    fn new() -> Run {
        Run {
            iterations: 0,
            accelerated: 0,
            anderson: Anderson::new(ANDERSON_DEPTH),
            lambda: LM_START,
            best: None,
            reseeds: 0,
            since: 0,
            reseeding: true,
            moved: None,
            failed: Vec::new(),
            rest_moving: false,
        }
    }

    /// Whether the rest pose joins now: once weights and handles have settled on the input's
    /// and the re-seedings are over (or a third of the iterations are spent). A rig that
    /// reproduces the clip exactly from its own rest pose is found that way, and moving the
    /// rest from there only lowers the error. Moved before, the rest pose bends around a
    /// misplaced handle, and a re-seeding pays less (fox-skinned, rigid K = 4, h = 24, 300
    /// iterations: E_RMS 0.065 with the rest moving from the first settling, 0.0001 after 223
    /// with it joining later).
    fn rest_joins(&self, settled: bool, params: &SparseParams) -> bool {
        settled
            && params.rest_update
            && !self.rest_moving
            && (!self.reseeding || REST_AFTER * self.iterations >= params.iterations)
    }
}

/// Rest positions and handles as one column (Anderson acceleration's unknowns).
fn pack(rest: &[[f64; 3]], transforms: &[[f64; 12]]) -> DMatrix<f64> {
    let v: Vec<f64> = transforms
        .iter()
        .flatten()
        .chain(rest.iter().flatten())
        .copied()
        .collect();
    DMatrix::from_vec(v.len(), 1, v)
}

/// [`pack`]'s column back as rest positions and the P h handles.
fn unpack(x: &DMatrix<f64>, p: usize, h: usize) -> (Vec<[f64; 3]>, Vec<[f64; 12]>) {
    let s = x.as_slice();
    let t = p * h * 12;
    let transforms: Vec<[f64; 12]> = s[..t]
        .chunks_exact(12)
        .map(|c| std::array::from_fn(|e| c[e]))
        .collect();
    let rest: Vec<[f64; 3]> = s[t..].chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    (rest, transforms)
}

/// Fits a sparse rig (see the module documentation); `progress(iteration, energy)` after
/// the clustering (iteration 0) and every alternation.
pub(crate) fn fit(
    animation: &Animation,
    rest: &[[f32; 3]],
    params: &SparseParams,
    progress: &mut dyn FnMut(usize, f64),
) -> SparseRig {
    let rest: Vec<[f64; 3]> = rest.iter().map(|r| r.map(f64::from)).collect();
    let alt = Alternation::new(animation, &rest, params);
    let (mut rig, mut reduced) = start(&alt, rest);
    progress(0, rig.e);
    let mut run = Run::new();
    while run.iterations < params.iterations {
        run.iterations += 1;
        run.since += 1;
        if let Some((_, made_at)) = &reduced
            && rig.e < REBUILD_FALL * made_at
        {
            // The error fell well below the one the basis was made for: the basis is made
            // again for it (all of the frames once that is nearly every direction).
            reduced = reduced_frames(&alt.frames, REDUCED_ALLOWANCE * rig.e).map(|r| (r, rig.e));
            rig.moments = alt.moments_of(alt.data(&reduced), &rig.transforms);
            rig.e = alt.energy(&rig.moments, &rig.rest, &rig.sparse);
            run.anderson.reset();
        }
        let data = alt.data(&reduced);
        let before = rig.e;
        if alt.h <= NEWTON_HANDLES {
            alt.newton_iteration(data, &mut rig, &mut run);
        } else {
            alt.accelerated_iteration(data, &mut rig, &mut run, params.acceleration);
        }
        let e = rig.e;
        let settled = e >= before || before - e <= SETTLED * before || run.since >= RESEED_AFTER;
        progress(run.iterations, e);
        if e <= params.exact {
            break;
        }
        if run.rest_joins(settled, params) {
            run.rest_moving = true;
            run.anderson.reset();
            run.since = 0;
            continue;
        }
        if settled && run.reseeding && alt.h > 1 {
            // Escape the local minimum (see Alternation::reseed_round).
            alt.reseed_round(data, &mut rig, &mut run);
            continue;
        }
        if next_stops(before, e, params.tolerance) {
            break;
        }
    }
    finish(&alt, rig, &reduced, run)
}

/// The alternation's start: the clustering's one-hot rig, its handles fitted to the frames,
/// and the frames' temporal basis when one pays.
fn start(alt: &Alternation, rest: Vec<[f64; 3]>) -> (Rig, Option<(Reduced, f64)>) {
    let (transforms, label) = cluster(
        &rest,
        &alt.rings,
        alt.animation,
        (&alt.frames, &alt.norms),
        alt.h,
        alt.kind,
    );
    let sparse: Sparse = label.iter().map(|&j| vec![(j, 1.0)]).collect();
    let transforms = alt.exact_handles(&rest, &sparse, &transforms);
    let moments = alt.moments_of(Frames::Held(&alt.frames), &transforms);
    let e = alt.energy(&moments, &rest, &sparse);
    let mut rig = Rig {
        rest,
        sparse,
        transforms,
        e,
        moments,
    };
    // The alternation runs on the frames in a temporal basis that leaves out at most
    // REDUCED_ALLOWANCE of the error when it is made, made again as the error falls.
    let reduced = reduced_frames(&alt.frames, REDUCED_ALLOWANCE * e).map(|r| (r, e));
    if reduced.is_some() {
        rig.moments = alt.moments_of(alt.data(&reduced), &rig.transforms);
        rig.e = alt.energy(&rig.moments, &rig.rest, &rig.sparse);
    }
    (rig, reduced)
}

/// The fitted rig: the best state, with handles for the frames themselves when the
/// alternation read them in a basis (a handle step on them only lowers the error: every block
/// of it is solved exactly), and the energy without the basis.
fn finish(alt: &Alternation, rig: Rig, reduced: &Option<(Reduced, f64)>, run: Run) -> SparseRig {
    let (mut rest, mut sparse, mut transforms, mut e) =
        (rig.rest, rig.sparse, rig.transforms, rig.e);
    if let Some(b) = run.best
        && b.3 < e
    {
        (rest, sparse, transforms, e) = b;
    }
    if reduced.is_some() {
        transforms = alt.exact_handles(&rest, &sparse, &transforms);
        let moments = alt.moments_of(Frames::Held(&alt.frames), &transforms);
        e = alt.energy(&moments, &rest, &sparse);
    }
    SparseRig {
        rest,
        sparse,
        transforms,
        iterations: run.iterations,
        accelerated: run.accelerated,
        energy: e,
    }
}
