//! The fit: turns an [`Animation`] into a [`Rig`] with h handles by the flat-intersection
//! method of *Hyperspectral Inverse Skinning* (Liu, Tan, Deng, Gingold 2020):
//!
//! 1. per-vertex affine maps from one-rings (`init`),
//! 2. a PCA start for the handle flat (`init`),
//! 3. alternating local/global optimisation of the flat (`flat`), with the rest pose updated
//!    in the same sweep, accelerated by Anderson mixing with a monotone safeguard (`anderson`),
//! 4. a minimum-volume enclosing simplex that makes every weight non-negative without changing
//!    the reconstruction (`simplex`).
//!
//! Only the fit depends on this module; decoders and readers know nothing of it.

mod anderson;
pub mod bound;
mod dense;
mod flat;
pub(crate) mod frames;
pub(crate) mod handles;
mod init;
mod linalg;
mod newton;
mod problem;
mod simplex;
mod sparse;
pub(crate) mod weights;

use std::time::Instant;

use nalgebra::DMatrix;

use crate::animation::Animation;
use crate::metrics;
use crate::rig::{Influences, Rig, RigError, Transform};
use crate::skinning::Affine;
use crate::topology::OneRings;
use problem::Problem;

/// Past steps mixed by Anderson acceleration.
const ANDERSON_DEPTH: usize = 10;

/// The global step's first damping (relative to the mean diagonal of its normal matrix) when a
/// plain step raises the energy, and the largest tried before the fit counts as converged.
const FIRST_DAMPING: f64 = 1e-12;
const MAX_DAMPING: f64 = 1e-4;

/// Frames past which the sparse fit's iteration cap no longer grows
/// ([`FitParams::sparse_iteration_cap`]).
const SPARSE_FRAMES: usize = 256;

/// The work (`N P h` times iterations) that the sparse fit's iteration cap allows a small
/// clip ([`FitParams::sparse_iteration_cap`]).
const SPARSE_WORK: f64 = 3e8;

/// The E_RMS at which a sparse fit stops: its rig reproduces the clip to about the
/// round-off of the f32 input (a ten-millionth of the half diagonal is `E_RMS 1e-4`).
pub const EXACT_ERMS: f64 = 1e-4;

/// Which rest pose the rig uses. Only decoded frames count, so this is the codec's choice.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum RestPose {
    /// The input's rest mesh.
    #[default]
    Input,
    /// Frame `p` of the animation.
    Frame(usize),
}

/// Parameters of the fit.
#[derive(Clone, Debug, PartialEq)]
pub struct FitParams {
    /// Number of handles h (at least 1, at most N, at most 3P).
    pub handles: usize,
    /// Cap on local/global iterations of step 3; `None` picks it from the problem's size
    /// ([`FitParams::iteration_cap`]).
    pub max_iterations: Option<usize>,
    /// Stop when an iteration lowers the energy by less than this fraction.
    pub tolerance: f64,
    /// Weigh each vertex by the smallest eigenvalue of its Gram matrix (HIS's `s_i`) instead
    /// of uniformly.
    pub vertex_weighting: bool,
    /// Anderson acceleration of the alternation, keeping a mixed step only if the energy drops.
    pub acceleration: bool,
    /// The rig's starting rest pose.
    pub rest_pose: RestPose,
    /// Optimise the rest positions too, alternating with weights and handles (Kavan et al.
    /// 2010): the codec stores whatever rest pose fits best.
    pub rest_update: bool,
    /// At most this many weights per vertex, fitted as a sparse rig (the `sparse` fit:
    /// clustering, then alternating K-sparse weights and handles) instead of the dense flat
    /// intersection; [`Influences::All`]: dense.
    pub influences: Influences,
    /// The kind of the handles. Anything but [`Transform::Affine`] takes the sparse fit (with
    /// K = h when `influences` is [`Influences::All`]).
    pub transform: Transform,
}

impl FitParams {
    /// True when the sparse fit serves these parameters.
    pub fn is_sparse(&self) -> bool {
        self.influences != Influences::All || self.transform != Transform::Affine
    }

    /// The sparse fit's iteration cap: the one given, or the larger of
    /// `h sqrt(min(P, 256) / K) / 4` and (rigid and similarity handles) `3e8 / (N P h)`,
    /// clamped to 20..=300. The first keeps
    /// the fit's time near a fixed share of the dense fit's on the bench's clips (a
    /// Levenberg-Marquardt iteration costs about `N h` in its products and `N K^2` in its
    /// conjugate gradients; the dense fit's iterations cost `N h^2`, and it has more work per
    /// frame): crane (h = 40, P = 175, K = 4) gets 66, samba (h = 30) 49, horse-gallop
    /// (h = 30, P = 48) 25 at K = 4. It stops growing at 256 frames, past which an iteration's
    /// own cost grows with P, so that the fit's time grows at most linearly in P. The second,
    /// for rigid and similarity handles, gives small clips, whose iterations cost little (about
    /// `N P h`), the iterations that finding a true rig takes (fox-skinned, 290 vertices:
    /// 300); affine handles, which can mirror, overfit into mirrored ones on such runs. Past 256 handles, where the
    /// fit alternates without that step, `1e8 / (N P h)` clamped to 40..=300. A fit whose rig
    /// is exact (E_RMS [`EXACT_ERMS`]) stops there.
    pub fn sparse_iteration_cap(&self, vertices: usize, frames: usize) -> usize {
        self.max_iterations.unwrap_or_else(|| {
            let cost = (vertices * frames * self.handles) as f64;
            if self.handles <= 256 {
                let k = self
                    .influences
                    .asked(self.handles)
                    .clamp(1, self.handles.max(1));
                let f = frames.min(SPARSE_FRAMES) as f64;
                let share = self.handles as f64 * (f / k as f64).sqrt() / 4.0;
                // Affine handles are free to mirror, and a long run on a small clip overfits
                // into handles that do (fox-skinned, h = 12, K = 4, 300 iterations: 1.5% of
                // the blended matrices flip, some det -28; 0.1% after 100, 0.24% after 33).
                let small = if self.transform == Transform::Affine {
                    0.0
                } else {
                    SPARSE_WORK / cost.max(1.0)
                };
                (share.max(small) as usize).clamp(20, 300)
            } else {
                ((1e8 / cost.max(1.0)) as usize).clamp(40, 300)
            }
        })
    }
}

impl FitParams {
    /// The iteration cap: the one given, or automatically `1.3e8 / (N h^2)` clamped to
    /// 20..=200. An iteration costs about `N h^2` in its per-vertex solves, so small problems,
    /// whose iterations are cheap and which often converge slowly (elastic deformation, small
    /// true rigs), get more of them, and large ones a bounded time.
    pub fn iteration_cap(&self, vertices: usize) -> usize {
        self.max_iterations.unwrap_or_else(|| {
            let cost = vertices as f64 * (self.handles as f64).powi(2);
            ((1.3e8 / cost.max(1.0)) as usize).clamp(20, 200)
        })
    }
}

impl Default for FitParams {
    fn default() -> Self {
        FitParams {
            handles: 16,
            max_iterations: None,
            tolerance: 1e-6,
            vertex_weighting: false,
            acceleration: true,
            rest_pose: RestPose::Input,
            rest_update: true,
            influences: Influences::All,
            transform: Transform::Affine,
        }
    }
}

/// Why a fit could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    /// h = 0.
    #[error("the number of handles must be at least 1")]
    NoHandles,
    /// h > N.
    #[error("{handles} handles for {vertices} vertices: use at most one handle per vertex")]
    TooManyHandles {
        /// h.
        handles: usize,
        /// N.
        vertices: usize,
    },
    /// 3P < h: the per-vertex weight systems would be singular.
    #[error("{handles} handles need at least {} frames (3P >= h), the animation has {frames}", handles.div_ceil(3))]
    TooFewFrames {
        /// h.
        handles: usize,
        /// P.
        frames: usize,
    },
    /// The mesh has no triangles, so no one-rings.
    #[error(
        "the mesh has no triangles: the fit finds each vertex's neighbours from its faces; give a rest mesh with faces"
    )]
    NoFaces,
    /// The rest frame does not exist.
    #[error("rest frame {frame} does not exist (the animation has {frames} frames)")]
    NoSuchFrame {
        /// Requested frame.
        frame: usize,
        /// P.
        frames: usize,
    },
    /// An internal inconsistency (a bug): please report it.
    #[error("internal error in the fit")]
    Internal,
    /// The fitted rig is not valid (non-finite values: degenerate input).
    #[error("the fit produced an invalid rig: {0}")]
    Rig(RigError),
}

/// A stage of the fit, for progress reports.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// Step 1: one-ring fits.
    LocalFits,
    /// Step 2: PCA start.
    Pca,
    /// Step 3: local/global iterations.
    Flat,
    /// Step 4: minimum-volume simplex.
    Simplex,
    /// Sparse fit: clustering the vertices by motion.
    Clustering,
    /// Sparse fit: alternating sparse weights, rest positions and handles.
    Sparse,
}

/// A progress report.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Progress {
    /// Current stage.
    pub stage: Stage,
    /// Iteration within step 3 (0 elsewhere).
    pub iteration: usize,
    /// The iteration cap.
    pub max_iterations: usize,
    /// Current E_RMS, when known.
    pub erms: Option<f64>,
}

/// What the fit did, next to the rig.
#[derive(Clone, Debug, PartialEq)]
pub struct FitReport {
    /// Handles asked for.
    pub handles_requested: usize,
    /// Handles in the rig (fewer when the data has fewer independent motions).
    pub handles: usize,
    /// Vertices used for the PCA start, and how many of them passed HIS's test.
    pub pca_vertices: (usize, usize),
    /// Local/global iterations run.
    pub iterations: usize,
    /// Anderson steps accepted (in a sparse fit of at most 256 handles: Levenberg-Marquardt
    /// steps kept).
    pub accelerated_steps: usize,
    /// E_RMS after step 3 (affine weights), from the fit's own energy.
    pub erms_flat: f64,
    /// E_RMS of the final rig, by skinning it (f32) and comparing with the input.
    pub erms: f64,
    /// Volume of the final simplex relative to the feasible start simplex (1 for a sparse fit).
    pub simplex_volume_ratio: f64,
    /// Newton iterations of the simplex solve.
    pub simplex_iterations: usize,
    /// Vertices left outside the simplex (wild affine weights far from the others), whose
    /// weights were then fitted on their own, non-negative, against the final handles.
    pub simplex_outside: usize,
    /// Seconds per stage: local fits, PCA, flat, simplex (sparse fit: clustering, 0,
    /// alternation, 0).
    pub seconds: [f64; 4],
}

impl From<RigError> for FitError {
    fn from(e: RigError) -> Self {
        FitError::Rig(e)
    }
}

/// A fitted rig with its report.
#[derive(Clone, Debug)]
pub struct Fitted {
    /// The rig.
    pub rig: Rig,
    /// What happened.
    pub report: FitReport,
}

/// Fits a rig to an animation (see the module documentation).
pub fn fit(animation: &Animation, params: &FitParams) -> Result<Rig, FitError> {
    fit_with_progress(animation, params, &mut |_| {}).map(|f| f.rig)
}

fn check(animation: &Animation, params: &FitParams) -> Result<(), FitError> {
    let (n, p, h) = (animation.vertices(), animation.frames(), params.handles);
    if h == 0 {
        return Err(FitError::NoHandles);
    }
    if h > n {
        return Err(FitError::TooManyHandles {
            handles: h,
            vertices: n,
        });
    }
    if 3 * p < h {
        return Err(FitError::TooFewFrames {
            handles: h,
            frames: p,
        });
    }
    if animation.triangles().is_empty() {
        return Err(FitError::NoFaces);
    }
    if let RestPose::Frame(f) = params.rest_pose
        && f >= p
    {
        return Err(FitError::NoSuchFrame {
            frame: f,
            frames: p,
        });
    }
    Ok(())
}

/// Fits a rig, reporting progress to `progress` and returning what happened.
pub fn fit_with_progress(
    animation: &Animation,
    params: &FitParams,
    progress: &mut dyn FnMut(&Progress),
) -> Result<Fitted, FitError> {
    check(animation, params)?;
    if let Some(fitted) = static_clip(animation, params) {
        return Ok(fitted);
    }
    let rest: Vec<[f32; 3]> = match params.rest_pose {
        RestPose::Input => animation.rest().to_vec(),
        RestPose::Frame(f) => animation.frame(f).to_vec(),
    };
    let mut fitted = if params.handles == 1 {
        single_handle(animation, &rest, params)?
    } else if params.is_sparse() {
        fit_sparse(animation, &rest, params, progress)?
    } else {
        dense::fit_dense(animation, rest, params, progress)?
    };
    // A flat or linear rest pose leaves the handles singular off its span: complete them.
    let h = fitted.rig.handles();
    let (rest, weights, transforms) = fitted.rig.parts_mut();
    handles::complete_handles(rest, weights, h, transforms);
    Ok(fitted)
}

/// One handle, in closed form: every frame's best motion of the rest pose of the handles'
/// kind (affine: `T_p = argmin sum_i |T_p [r_i; 1] - v_ip|^2`, the normal equations of
/// [`handles::affine_handles`] with every weight 1; rigid or similarity: the Procrustes
/// solution). No iteration can do better with one handle and this rest pose.
fn single_handle(
    animation: &Animation,
    rest: &[[f32; 3]],
    params: &FitParams,
) -> Result<Fitted, FitError> {
    let clock = Instant::now();
    let (n, p) = (animation.vertices(), animation.frames());
    let rest64: Vec<[f64; 3]> = rest.iter().map(|r| r.map(f64::from)).collect();
    let identity: [f64; 12] = crate::skinning::IDENTITY.map(f64::from);
    let transforms = handles::fit_handles(
        params.transform,
        &rest64,
        &handles::OneHandle(n),
        animation,
        frames::Frames::Streamed(animation),
        1,
        &vec![identity; p],
    );
    let rig = Rig::new(
        rest.to_vec(),
        1,
        vec![1.0; n],
        transforms.iter().map(|t| t.map(|x| x as f32)).collect(),
    )?
    .with_transform(params.transform);
    let erms = rig_erms(&rig, animation)?;
    Ok(Fitted {
        rig,
        report: FitReport::one_handle(params.handles, erms, clock.elapsed().as_secs_f64()),
    })
}

impl FitReport {
    /// The report of a one-handle rig made without iterating (a closed form): its error and
    /// the seconds it took.
    fn one_handle(handles_requested: usize, erms: f64, seconds: f64) -> FitReport {
        FitReport {
            handles_requested,
            handles: 1,
            pca_vertices: (0, 0),
            iterations: 0,
            accelerated_steps: 0,
            erms_flat: erms,
            erms,
            simplex_volume_ratio: 1.0,
            simplex_iterations: 0,
            simplex_outside: 0,
            seconds: [0.0, 0.0, seconds, 0.0],
        }
    }
}

/// The sparse fit (module `sparse`), reported like the dense one.
fn fit_sparse(
    animation: &Animation,
    rest: &[[f32; 3]],
    params: &FitParams,
    progress: &mut dyn FnMut(&Progress),
) -> Result<Fitted, FitError> {
    let h = params.handles;
    let k = params.influences.asked(h).clamp(1, h);
    let cap = params.sparse_iteration_cap(animation.vertices(), animation.frames());
    let d = animation.rest_bounds().diagonal().max(f64::MIN_POSITIVE);
    let scale =
        1000.0 / (d / 2.0) / (3.0 * (animation.vertices() * animation.frames()) as f64).sqrt();
    let pb = sparse::SparseParams {
        handles: h,
        influences: k,
        kind: params.transform,
        iterations: cap,
        tolerance: params.tolerance,
        rest_update: params.rest_update,
        acceleration: params.acceleration,
        exact: (EXACT_ERMS / scale).powi(2),
    };
    progress(&Progress {
        stage: Stage::Clustering,
        iteration: 0,
        max_iterations: cap,
        erms: None,
    });
    let clock = Instant::now();
    let mut clustered = 0.0;
    let fitted = sparse::fit(animation, rest, &pb, &mut |iteration, energy| {
        if iteration == 0 {
            clustered = clock.elapsed().as_secs_f64();
        }
        progress(&Progress {
            stage: Stage::Sparse,
            iteration,
            max_iterations: cap,
            erms: Some(energy.max(0.0).sqrt() * scale),
        });
    });
    let seconds = [
        clustered,
        0.0,
        clock.elapsed().as_secs_f64() - clustered,
        0.0,
    ];
    let mut weights = vec![0f32; animation.vertices() * h];
    for (i, row) in fitted.sparse.iter().enumerate() {
        for &(j, w) in row {
            weights[i * h + j as usize] = w as f32;
        }
    }
    let rig = Rig::new(
        fitted.rest.iter().map(|r| r.map(|x| x as f32)).collect(),
        h,
        weights,
        fitted
            .transforms
            .iter()
            .map(|t| t.map(|x| x as f32))
            .collect(),
    )?
    .with_transform(params.transform);
    let erms = rig_erms(&rig, animation)?;
    Ok(Fitted {
        rig,
        report: FitReport {
            handles_requested: h,
            handles: h,
            pca_vertices: (0, 0),
            iterations: fitted.iterations,
            accelerated_steps: fitted.accelerated,
            erms_flat: fitted.energy.max(0.0).sqrt() * scale,
            erms,
            simplex_volume_ratio: 1.0,
            simplex_iterations: 0,
            simplex_outside: 0,
            seconds,
        },
    })
}

/// The encoder's error check: E_RMS of a rig, skinning every frame with the one skinning
/// routine.
fn rig_erms(rig: &Rig, animation: &Animation) -> Result<f64, FitError> {
    let mut acc = metrics::ErrorAccumulator::for_animation(animation);
    let mut frame = vec![[0f32; 3]; animation.vertices()];
    for p in 0..rig.frames() {
        rig.skin_frame(p, &mut frame);
        acc.add_frame(animation.frame(p), &frame)
            .map_err(|_| FitError::Internal)?;
    }
    Ok(acc.report().erms)
}

/// A clip whose frames are all the same, bit for bit: one identity handle, with that frame
/// as the rest pose (exact; no other rig is smaller).
fn static_clip(animation: &Animation, params: &FitParams) -> Option<Fitted> {
    let first = animation.frame(0);
    if (1..animation.frames()).any(|p| animation.frame(p) != first) {
        return None;
    }
    let n = animation.vertices();
    let rig = Rig::new(
        first.to_vec(),
        1,
        vec![1.0; n],
        vec![crate::skinning::IDENTITY; animation.frames()],
    )
    .ok()?;
    Some(Fitted {
        rig,
        report: FitReport::one_handle(params.handles, 0.0, 0.0),
    })
}

/// The share of the flat's energy that the vertices left outside the simplex may add in all:
/// their own non-negative weights raise E_RMS by at most sqrt(1.1) - 1 = 4.9%. The costlier
/// ones are enclosed, and every point enclosed beyond the cloud widens the simplex, whose
/// width sets the weight precision a file needs (a weight step moves a vertex by the step
/// times the distance between the handles it blends). On elephant-gallop subdivided to 677k
/// vertices (1,904 wild points, costing 2% of the energy with their own weights) a budget of
/// 1% enclosed the 83 costliest: the handles went from at most 1,550 to 8,160 mesh extents
/// away, and the default encode decoded at E_RMS 0.503 instead of 0.374 (16-bit weights),
/// from a float rig at 0.2506 instead of 0.2489. The corpus's clips leave at most four points
/// outside either way.
const OUTSIDE_BUDGET: f64 = 0.1;

/// For the vertices `outside` the simplex of `rig` (with their affine weights over its
/// handles), their best non-negative weights ([`weights::nonnegative_weights`], least squares
/// against the animation) and what those cost over the affine weights. The cheapest stay
/// outside while their added energy stays within `budget`; returns the others (to enclose)
/// and the weights of those that stay.
#[allow(clippy::type_complexity)]
fn settle_outside(
    rig: &Rig,
    animation: &Animation,
    outside: &[(usize, Vec<f64>)],
    budget: f64,
) -> (Vec<usize>, Vec<(usize, Vec<(u32, f64)>)>) {
    use rayon::prelude::*;
    let (h, p) = (rig.handles(), rig.frames());
    let transforms: Vec<[f64; 12]> = rig
        .transforms()
        .iter()
        .map(|m| m.map(|x| x as f64))
        .collect();
    let moments = weights::pair_moments(&transforms, h, p);
    let all: Vec<usize> = (0..h).collect();
    let mut solved: Vec<(f64, usize, Vec<(u32, f64)>)> = outside
        .par_iter()
        .map(|(i, affine)| {
            let r = rig.rest()[*i].map(|x| x as f64);
            let w =
                weights::nonnegative_weights(&moments, h, &r, &all, animation, *i, &transforms, h);
            // Error difference from the normal equations (the constant v^T v cancels).
            let (gram, b) =
                weights::normal_equations(&moments, h, &r, &all, animation, *i, &transforms);
            let cost = |x: &[f64]| -> f64 {
                let mut e = 0.0;
                for j in 0..h {
                    let gx: f64 = (0..h).map(|l| gram[j * h + l] * x[l]).sum();
                    e += x[j] * gx - 2.0 * b[j] * x[j];
                }
                e
            };
            let mut dense = vec![0f64; h];
            for &(j, x) in &w {
                dense[j as usize] = x;
            }
            ((cost(&dense) - cost(affine)).max(0.0), *i, w)
        })
        .collect();
    solved.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let mut spent = 0.0;
    let mut forced = Vec::new();
    let mut stay = Vec::new();
    for (cost, i, w) in solved {
        if spent + cost <= budget {
            spent += cost;
            stay.push((i, w));
        } else {
            forced.push(i);
        }
    }
    forced.sort_unstable();
    (forced, stay)
}

/// `rig` with the weights of some vertices replaced.
fn with_weights(rig: Rig, rows: &[(usize, Vec<(u32, f64)>)]) -> Result<Rig, FitError> {
    let h = rig.handles();
    let mut w = rig.weights().to_vec();
    for (i, row) in rows {
        let dst = &mut w[i * h..(i + 1) * h];
        dst.fill(0.0);
        for &(j, x) in row {
            dst[j as usize] = x as f32;
        }
    }
    Rig::new(rig.rest().to_vec(), h, w, rig.transforms().to_vec()).map_err(FitError::from)
}

/// New handles `F S` in flat form: `W'[:, b h' + j] = sum_k W[:, b h + k] S[k, j]`, with
/// `S` h x h' (h' <= h when handles were redundant).
fn reparameterise(w: &DMatrix<f64>, s: &DMatrix<f64>) -> DMatrix<f64> {
    let (h, hp) = (s.nrows(), s.ncols());
    let mut out = DMatrix::zeros(w.nrows(), 4 * hp);
    for b in 0..4 {
        let block = w.columns(b * h, h) * s;
        out.columns_mut(b * hp, hp).copy_from(&block);
    }
    out
}

/// Converts the normalised flat and weights into a rig in the input's coordinates:
/// `T_jp = [A' | s t' + c - A' c]` for the normalised `T'_jp = [A' | t']`.
fn to_rig(
    pb: &Problem<'_>,
    rest: &[[f32; 3]],
    w: &DMatrix<f64>,
    weights: &[f64],
) -> Result<Rig, FitError> {
    let h = w.ncols() / 4;
    let (c, s) = (pb.center, pb.scale);
    let mut transforms: Vec<Affine> = Vec::with_capacity(pb.frames * h);
    for p in 0..pb.frames {
        for j in 0..h {
            let mut m = [0f32; 12];
            for a in 0..3 {
                let row = 3 * p + a;
                let lin = [w[(row, j)], w[(row, h + j)], w[(row, 2 * h + j)]];
                let t = w[(row, 3 * h + j)];
                let shift = s * t + c[a] - (lin[0] * c[0] + lin[1] * c[1] + lin[2] * c[2]);
                for b in 0..3 {
                    m[4 * a + b] = lin[b] as f32;
                }
                m[4 * a + 3] = shift as f32;
            }
            transforms.push(m);
        }
    }
    let weights: Vec<f32> = weights.iter().map(|&x| x as f32).collect();
    Ok(Rig::new(rest.to_vec(), h, weights, transforms)?)
}

/// A clip of `n` vertices over `p` frames with standard normal coordinates (the first frame
/// is the rest pose), from `seed`: test data for the fit's steps.
#[cfg(test)]
pub(crate) fn random_clip(n: usize, p: usize, seed: u64) -> Animation {
    let mut rng = linalg::SplitMix(seed);
    let frames: Vec<[f32; 3]> = (0..n * p)
        .map(|_| std::array::from_fn(|_| rng.normal() as f32))
        .collect();
    clip_of(frames[..n].to_vec(), frames)
}

/// A clip without triangles: the rest pose `rest` and the frames `positions` (frame after
/// frame, `rest.len()` vertices each).
#[cfg(test)]
pub(crate) fn clip_of(rest: Vec<[f32; 3]>, positions: Vec<[f32; 3]>) -> Animation {
    use crate::animation::{Cache, Mesh, Timing};
    let vertices = rest.len();
    Animation::new(
        Mesh {
            positions: rest,
            triangles: vec![],
        },
        Cache {
            vertices,
            positions,
            timing: Timing::default(),
        },
    )
    .unwrap()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skinning;

    #[test]
    fn the_cheapest_wild_points_stay_outside_within_the_budget() {
        // Two handles: the identity and a unit translation along x in every frame. Vertex i
        // moves by alpha_i along x, beyond handle 1 (alpha > 1): its affine weights
        // (1 - alpha, alpha) are exact, its best non-negative ones are (0, 1), which miss by
        // alpha - 1 in each of the 4 frames: cost 4 (alpha - 1)^2 = 0.16, 1, 4.
        let alphas = [1.2f32, 1.5, 2.0];
        let rest: Vec<[f32; 3]> = vec![[0.0, 0.0, 0.0], [1.0, 2.0, 0.0], [0.0, 1.0, 3.0]];
        let p = 4;
        let mut translate = skinning::IDENTITY;
        translate[3] = 1.0;
        let transforms: Vec<Affine> = (0..p)
            .flat_map(|_| [skinning::IDENTITY, translate])
            .collect();
        let rig = Rig::new(rest.clone(), 2, vec![0.5; 6], transforms).unwrap();
        let positions: Vec<[f32; 3]> = (0..p)
            .flat_map(|_| {
                rest.iter()
                    .zip(&alphas)
                    .map(|(r, a)| [r[0] + a, r[1], r[2]])
            })
            .collect();
        let animation = clip_of(rest, positions);
        let outside: Vec<(usize, Vec<f64>)> = alphas
            .iter()
            .enumerate()
            .map(|(i, &a)| (i, vec![1.0 - a as f64, a as f64]))
            .collect();
        let (forced, stay) = settle_outside(&rig, &animation, &outside, 1.2);
        assert_eq!(forced, vec![2]);
        let kept: Vec<usize> = stay.iter().map(|(i, _)| *i).collect();
        assert_eq!(kept, vec![0, 1]);
        for (_, w) in &stay {
            let on = |j: u32| w.iter().find(|e| e.0 == j).map_or(0.0, |e| e.1);
            assert!((on(1) - 1.0).abs() < 1e-9 && on(0).abs() < 1e-9, "{w:?}");
        }
        // A budget below the cheapest cost encloses all three.
        let (forced, stay) = settle_outside(&rig, &animation, &outside, 0.1);
        assert_eq!((forced, stay.len()), (vec![0, 1, 2], 0));
    }
}
