//! Rate and distortion of an encoding: write a rig at chosen settings, decode the bytes as a
//! player would and measure the errors ([`encode_and_measure`]); keep the better of open- and
//! closed-loop quantisation ([`encode_best_loop`]); choose handles and precisions for a target
//! error or bit rate ([`control`]).

use std::io::Cursor;
use std::time::Instant;

use crate::animation::Animation;
use crate::coded::{DecodedRig, QuantisedRig, RigData};
use crate::container::{self, EncodeError, EncodeOptions};
use crate::fit::bound::RankBound;
use crate::fit::{self, FitError, FitParams};
use crate::metrics::{self, ErrorAccumulator, ErrorReport, MetricsError};
use crate::player::coding::positions::{Grid, Traversal};
use crate::player::{DecodeError, Decoder, DecoderOptions, Limits, WeightLayout};
use crate::positions::{self as layer, PositionError, PositionLayer};
use crate::progress::Progress;
use crate::quantise::{self, Influences, Quantisation, QuantiseError};
use crate::rig::Rig;
use crate::rig::Transform;

/// How a rig is coded in the container.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Coding {
    /// f32 everything (the paper's convention, plus the rest pose and topology).
    Lossless,
    /// Quantised weights, matrices and rest pose.
    Quantised(Quantisation),
}

/// Why an encoding could not be made or measured.
#[derive(Debug, thiserror::Error)]
pub enum RateError {
    /// Quantisation settings refused.
    #[error(transparent)]
    Quantise(#[from] QuantiseError),
    /// Writing the container failed.
    #[error(transparent)]
    Encode(#[from] EncodeError),
    /// Decoding the container written failed (a bug: the encoder wrote what the player
    /// refuses).
    #[error("decoding the encoder's own file: {0}")]
    Decode(DecodeError),
    /// Decoded and reference shapes differ (a bug).
    #[error(transparent)]
    Metrics(#[from] MetricsError),
    /// The fit failed.
    #[error(transparent)]
    Fit(#[from] FitError),
    /// The position layer could not be made.
    #[error(transparent)]
    Positions(#[from] PositionError),
    /// No setting reaches the target.
    #[error("no encoding tried reaches {target} (best: {best})")]
    Unreachable {
        /// The target, as text.
        target: String,
        /// The closest encoding, as text.
        best: String,
    },
}

impl From<DecodeError> for RateError {
    fn from(e: DecodeError) -> Self {
        RateError::Decode(e)
    }
}

/// An encoding and what decoding it gives.
#[derive(Clone, Debug)]
pub struct Measured {
    /// The container bytes.
    pub bytes: Vec<u8>,
    /// Errors of the decoded frames against the animation.
    pub errors: ErrorReport,
    /// Whole-file bits per vertex per frame.
    pub bpfv: f64,
    /// Seconds to decode every frame (opening included).
    pub decode_seconds: f64,
}

/// Decodes a container held in memory and measures it against `animation`.
pub fn measure(bytes: Vec<u8>, animation: &Animation) -> Result<Measured, RateError> {
    let clock = Instant::now();
    // The weights in the file's layout only: the encoder's own peak is here.
    let mut decoder = Decoder::with_options(
        Cursor::new(&bytes[..]),
        DecoderOptions {
            limits: Limits::none(),
            weight_layout: WeightLayout::File,
        },
    )?;
    let mut acc = ErrorAccumulator::for_animation(animation);
    let mut frame = vec![[0f32; 3]; animation.vertices()];
    let mut decoded = 0;
    while let Some(p) = decoder.next_frame(&mut frame)? {
        acc.add_frame(animation.frame(p), &frame)?;
        decoded += 1;
    }
    let decode_seconds = clock.elapsed().as_secs_f64();
    if decoded != animation.frames() {
        return Err(MetricsError::Frames {
            reference: animation.frames(),
            decoded,
        }
        .into());
    }
    Ok(Measured {
        bpfv: metrics::bpfv(bytes.len() as u64, animation.vertices(), animation.frames()),
        bytes,
        errors: acc.report(),
        decode_seconds,
    })
}

/// Encodes `rig` (fitted to `animation`) with `coding`, then decodes and measures it.
pub fn encode_and_measure(
    rig: &Rig,
    animation: &Animation,
    coding: &Coding,
    options: &EncodeOptions,
) -> Result<Measured, RateError> {
    match coding {
        Coding::Lossless => write_and_measure(rig.into(), animation, options),
        Coding::Quantised(q) => {
            write_quantised_and_measure(quantise::quantise(rig, animation, q), animation, options)
        }
    }
}

/// Writes a quantised rig in memory, then decodes and measures it. The rig goes before the
/// decoder comes (each is O(N K)).
fn write_quantised_and_measure(
    quantised: Result<QuantisedRig, QuantiseError>,
    animation: &Animation,
    options: &EncodeOptions,
) -> Result<Measured, RateError> {
    let bytes = write((&quantised?).into(), animation, options)?;
    measure(bytes, animation)
}

/// Writes a container in memory, then decodes and measures it.
fn write_and_measure(
    rig: RigData,
    animation: &Animation,
    options: &EncodeOptions,
) -> Result<Measured, RateError> {
    measure(write(rig, animation, options)?, animation)
}

/// Writes a container in memory.
fn write(
    rig: RigData,
    animation: &Animation,
    options: &EncodeOptions,
) -> Result<Vec<u8>, RateError> {
    let mut bytes = Vec::new();
    container::encode_animation(&mut bytes, rig, None, animation, options)?;
    Ok(bytes)
}

/// Encodes a prepared rig ([`quantise::prepare`]) at the precisions of `settings`, then
/// decodes and measures it.
pub fn encode_prepared(
    prepared: &quantise::Prepared,
    animation: &Animation,
    settings: &Quantisation,
    options: &EncodeOptions,
) -> Result<Measured, RateError> {
    write_quantised_and_measure(
        quantise::quantise_prepared(prepared, animation, settings),
        animation,
        options,
    )
}

/// Encodes the animation's positions on a grid of `step` as a position layer on top of `rig`
/// (the layer then also predicts from the rig's motion), or alone on the one-handle rig of
/// [`QuantisedRig::for_positions`], in groups of `options.position_frames_per_group`; then
/// decodes and measures it.
pub fn encode_positions(
    animation: &Animation,
    step: f64,
    rig: Option<RigData>,
    options: &EncodeOptions,
) -> Result<Measured, RateError> {
    let frames_per_group = options.position_frames_per_group;
    let (n, p) = (animation.vertices(), animation.frames());
    let grid = if step == 0.0 {
        Grid::float32()
    } else {
        layer::grid_for(animation, step)?
    };
    let points = layer::quantise_frames(animation, &grid);
    let traversal = Traversal::new(n, animation.triangles());
    let alone;
    let (rig, rig_points) = match rig {
        Some(r) => {
            let decoded = DecodedRig::new(r).map_err(EncodeError::from)?;
            let points = layer::rig_points(&grid, n, p, &mut |f, out| decoded.frame(f, out));
            (r, Some(points))
        }
        None => {
            alone = QuantisedRig::for_positions(n, p, &grid).map_err(EncodeError::from)?;
            (RigData::Quantised(&alone), None)
        }
    };
    let spans = container::group_spans(p, frames_per_group, &animation.asset().track_starts());
    let anchors = layer::choose_anchors_in(&points, n, &spans, &traversal, rig_points.as_deref());
    let layer = PositionLayer::in_groups(grid, n, points, anchors, spans)?;
    let mut bytes = Vec::new();
    container::encode_animation(&mut bytes, rig, Some(&layer), animation, options)?;
    measure(bytes, animation)
}

/// Open- and closed-loop E_RMS of one setting.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LoopComparison {
    /// E_RMS with every part rounded independently.
    pub open_loop_erms: f64,
    /// E_RMS with the matrices (and weights on their support) refitted after quantisation.
    pub closed_loop_erms: f64,
}

/// Encodes with `settings` both open- and closed-loop and keeps the lower error; returns the
/// kept encoding, the settings it used and both errors.
pub fn encode_best_loop(
    rig: &Rig,
    animation: &Animation,
    settings: &Quantisation,
    options: &EncodeOptions,
) -> Result<(Measured, Quantisation, LoopComparison), RateError> {
    let open = Quantisation {
        closed_loop: false,
        ..*settings
    };
    let closed = Quantisation {
        closed_loop: true,
        ..*settings
    };
    let a = encode_and_measure(rig, animation, &Coding::Quantised(open), options)?;
    let b = encode_and_measure(rig, animation, &Coding::Quantised(closed), options)?;
    let cmp = LoopComparison {
        open_loop_erms: a.errors.erms,
        closed_loop_erms: b.errors.erms,
    };
    Ok(if b.errors.erms <= a.errors.erms {
        (b, closed, cmp)
    } else {
        (a, open, cmp)
    })
}

/// How far above the float rig's E_RMS the default encoding may decode: the quantised file
/// costs at most this much of the quality the fit paid for.
pub const RIG_ERROR_BOUND: f64 = 1.2;

/// The least matrix precision of the default encoding for rigid and similarity rigs: their
/// decoded matrices stay similarities within [`crate::export::gltf::SIMILARITY_TOLERANCE`], so that
/// glTF export writes each handle as one joint.
pub const SIMILARITY_MATRIX_BITS: u8 = 16;

/// The rung of [`LADDER`] the default encoding starts from: 12-bit weights.
pub const DEFAULT_RUNG: usize = 6;

/// Decoded E_RMS below which the default encoding stops refining: an RMS error of 1e-5 of
/// the bounding-box diagonal (E_RMS is `1000 RMS / (d / 2)`). That is 10 µm on a character
/// 1 m across, and a 26th of a pixel when the diagonal spans the width of a 4K frame (3,840
/// pixels): nothing a render shows, and finer than any published rate-distortion point (the
/// literature's finest is E_RMS 0.03). Without it a near-exact rig (a clip its own skeleton
/// made) would drive the weights to 20 bits to stay within [`RIG_ERROR_BOUND`] of an error
/// nobody can see; a user who wants less asks for it (`--target-erms`, `--lossless`).
pub const FLOOR_ERMS: f64 = 0.02;

/// Why the default encoding kept the precision it kept.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PrecisionReason {
    /// Decoded within the bound times the float rig's error.
    NearRig,
    /// Decoded below [`FLOOR_ERMS`], though not yet near a rig finer still.
    Floor,
    /// Finer weights stopped paying (an improvement below 2%, [`PLATEAU`]).
    Plateau,
    /// The finest rung of [`LADDER`], still above the bound.
    Finest,
}

impl std::fmt::Display for PrecisionReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let bound = RIG_ERROR_BOUND;
        match self {
            PrecisionReason::NearRig => write!(
                f,
                "the coarsest near the float rig's error (within {bound}x)"
            ),
            PrecisionReason::Floor => write!(
                f,
                "the coarsest below E_RMS {FLOOR_ERMS} (1e-5 of the diagonal: finer is invisible)"
            ),
            PrecisionReason::Plateau => write!(
                f,
                "finer weights improved the error by less than {:.0}%",
                100.0 * (1.0 - PLATEAU)
            ),
            PrecisionReason::Finest => write!(
                f,
                "the finest precision, still above {bound}x the rig's error"
            ),
        }
    }
}

/// What [`encode_near_rig`] kept, and why.
#[derive(Clone, Debug)]
pub struct NearRig {
    /// The encoding kept.
    pub measured: Measured,
    /// Its settings.
    pub settings: Quantisation,
    /// Every rung tried, in order.
    pub trials: Vec<Trial>,
    /// Why these settings.
    pub reason: PrecisionReason,
}

/// The default encoding: closed-loop quantisation with `influences` weights per vertex at the
/// coarsest rung of [`LADDER`], from [`DEFAULT_RUNG`] up, whose decoded E_RMS is at most
/// `bound` times `rig_erms` (the float rig's) or below [`FLOOR_ERMS`], or where finer rungs
/// stop paying (an improvement below 2%, [`PLATEAU`]: the sparse rig's own model error), or
/// the last rung.
///
/// The weight precision a rig needs is not a constant: it grows with the spread of the
/// handles around the data (a weight step moves a vertex by the step times the distance
/// between the handles it blends), which a fixed default cannot know. Returns the kept
/// encoding, its settings, every trial and the reason. The rig is taken, so that its weights
/// (N x h) go once the closed loop has made its own.
pub fn encode_near_rig(
    rig: Rig,
    animation: &Animation,
    rig_erms: f64,
    influences: usize,
    bound: f64,
    options: &EncodeOptions,
    progress: &mut dyn FnMut(Progress),
) -> Result<NearRig, RateError> {
    tell(progress, &format!("closed loop, K = {influences}"));
    let prepared = quantise::prepare(&rig, animation, influences, true)?;
    let (handles, transform) = (rig.handles(), rig.transform());
    drop(rig);
    let mut trials = Vec::new();
    let mut kept: Option<(Measured, Quantisation)> = None;
    let mut reason = PrecisionReason::Finest;
    let mut k = DEFAULT_RUNG;
    while k < LADDER.len() {
        let settings = transform_rung(transform, k, influences);
        tell(
            progress,
            &format!(
                "{}-bit weights, {}-bit rest, {}-bit matrices",
                settings.weight_bits, settings.rest_bits, settings.matrix_bits
            ),
        );
        let m = encode_prepared(&prepared, animation, &settings, options)?;
        trials.push(Trial::of(Layout::Rig { handles, settings }, &m));
        let previous = kept.as_ref().map_or(f64::INFINITY, |(b, _)| b.errors.erms);
        if m.errors.erms > PLATEAU * previous {
            // Finer weights no longer help: keep the coarser encoding unless this one is
            // still lower.
            if m.errors.erms < previous {
                kept = Some((m, settings));
            }
            reason = PrecisionReason::Plateau;
            break;
        }
        let erms = m.errors.erms;
        kept = Some((m, settings));
        if erms <= bound * rig_erms {
            reason = PrecisionReason::NearRig;
            break;
        }
        if erms <= FLOOR_ERMS {
            reason = PrecisionReason::Floor;
            break;
        }
        k = next_rung(k, erms, rig_erms, bound);
    }
    let (measured, settings) = kept.expect("at least one rung");
    Ok(NearRig {
        measured,
        settings,
        trials,
        reason,
    })
}

/// The rung to try after rung `k` decoded at `erms`, above the target `e* = max(bound
/// rig_erms, FLOOR_ERMS)` (`bound` times the float rig's error, or the floor below which
/// nothing shows, [`FLOOR_ERMS`]). The quantisation error `q = sqrt(erms^2 - rig_erms^2)`
/// falls at most twofold per rung (every step halves), so reaching `q* = sqrt(e*^2 -
/// rig_erms^2)` needs at least `log2(q / q*)` more rungs: the search skips all but the last of those it is sure
/// to need, `max(1, floor(log2(q / q*)) - 1)` rungs ahead. A dense mesh whose handles spread
/// far (12-bit weights at 18x the rig's error) then tries 12, 15 and 16 bits, not all five.
/// A skip never passes the last rung of [`LADDER`]: the finest precision is always tried
/// before the search gives up (past the last rung, the next is `LADDER.len()`).
pub fn next_rung(k: usize, erms: f64, rig_erms: f64, bound: f64) -> usize {
    let quantisation = (erms * erms - rig_erms * rig_erms).max(0.0).sqrt();
    let target = (bound * rig_erms).max(FLOOR_ERMS);
    let wanted = (target * target - rig_erms * rig_erms).max(0.0).sqrt();
    let ratio = quantisation / wanted;
    let sure = if ratio.is_finite() && ratio > 1.0 {
        ratio.log2().floor() as usize
    } else {
        0
    };
    (k + sure.saturating_sub(1).max(1))
        .min(LADDER.len() - 1)
        .max(k + 1)
}

/// What rate control aims at.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Target {
    /// The smallest file with E_RMS at most this.
    Erms(f64),
    /// The lowest E_RMS within this many whole-file bits per vertex per frame.
    Bpfv(f64),
}

impl std::fmt::Display for Target {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Target::Erms(e) => write!(f, "E_RMS <= {e}"),
            Target::Bpfv(b) => write!(f, "<= {b} bpfv"),
        }
    }
}

/// What a file carries.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Layout {
    /// A quantised rig alone.
    Rig {
        /// Handles.
        handles: usize,
        /// Quantisation.
        settings: Quantisation,
    },
    /// A position layer alone on a grid of this step (on the one-handle rig); step 0: the
    /// float32 positions bit for bit (position coding 2, lossless).
    Positions {
        /// Grid step (0: lossless).
        step: f64,
    },
    /// A quantised rig with a position layer on top, which also predicts from the rig.
    RigAndPositions {
        /// Handles.
        handles: usize,
        /// Quantisation of the rig.
        settings: Quantisation,
        /// Grid step of the layer.
        step: f64,
    },
}

impl Layout {
    /// The rig's handles (1 for positions alone).
    pub fn handles(&self) -> usize {
        match self {
            Layout::Rig { handles, .. } | Layout::RigAndPositions { handles, .. } => *handles,
            Layout::Positions { .. } => 1,
        }
    }
    /// The rig's quantisation, when the file has a fitted rig.
    pub fn settings(&self) -> Option<Quantisation> {
        match self {
            Layout::Rig { settings, .. } | Layout::RigAndPositions { settings, .. } => {
                Some(*settings)
            }
            Layout::Positions { .. } => None,
        }
    }
    /// The layer's grid step, when the file has a position layer.
    pub fn step(&self) -> Option<f64> {
        match self {
            Layout::Positions { step } | Layout::RigAndPositions { step, .. } => Some(*step),
            Layout::Rig { .. } => None,
        }
    }
    /// `rig`, `positions` or `rig+positions`.
    pub fn name(&self) -> &'static str {
        match self {
            Layout::Rig { .. } => "rig",
            Layout::Positions { .. } => "positions",
            Layout::RigAndPositions { .. } => "rig+positions",
        }
    }
}

/// One encoding rate control tried.
#[derive(Clone, Debug, PartialEq)]
pub struct Trial {
    /// What the file carried.
    pub layout: Layout,
    /// Whole-file bytes.
    pub bytes: usize,
    /// Whole-file bpfv.
    pub bpfv: f64,
    /// Decoded E_RMS.
    pub erms: f64,
    /// Decoded worst vertex error, percent of the rest diagonal.
    pub max_error: f64,
}

impl Trial {
    fn of(layout: Layout, m: &Measured) -> Trial {
        Trial {
            layout,
            bytes: m.bytes.len(),
            bpfv: m.bpfv,
            erms: m.errors.erms,
            max_error: m.errors.max_err_pct_diag,
        }
    }
}

/// Rate control's result.
#[derive(Clone, Debug)]
pub struct Choice {
    /// What the chosen file carries.
    pub layout: Layout,
    /// The chosen encoding.
    pub measured: Measured,
    /// Everything tried, in order.
    pub trials: Vec<Trial>,
}

/// Tells `progress` of a step of a search (a fit or a trial).
fn tell(progress: &mut dyn FnMut(Progress), message: &str) {
    progress(Progress::Step(message));
}

/// The precision ladder rate control and the `rd` sweep walk: `(b_w, b_r, b_m)` (weight,
/// rest and matrix bits) from coarse to fine, the rest grid two bits and the matrices one bit
/// finer than the weights (weight rounding dominates the error at equal bits). Its last
/// [`FINE_RUNGS`] rungs are finer than 16 bits (weight coding 2, format 1.3): a dense mesh
/// whose handles spread far needs them to decode within the bound (elephant-gallop
/// subdivided to 2.7M vertices: 16-bit weights decode at 6x the float rig's error).
pub const LADDER: [(u8, u8, u8); 15] = [
    (6, 8, 7),
    (7, 9, 8),
    (8, 10, 9),
    (9, 11, 10),
    (10, 12, 11),
    (11, 13, 12),
    (12, 14, 13),
    (13, 15, 14),
    (14, 16, 15),
    (15, 17, 16),
    (16, 18, 17),
    (17, 19, 18),
    (18, 20, 19),
    (19, 21, 20),
    (20, 22, 21),
];

/// The rungs of [`LADDER`] past 16-bit weights, at its end. The `rd` sweep leaves them out
/// (at those rates a position layer is the better coding on the corpus).
pub const FINE_RUNGS: usize = 4;

/// Rate control leaves a precision ladder once a rung lowers the error by less than 2%.
pub const PLATEAU: f64 = 0.98;

/// Influences per vertex rate control tries.
pub const INFLUENCES: [usize; 2] = [4, 8];

/// The influence counts tried with `h` handles: those of `sparse` below h, then dense (K = h,
/// at most 255).
pub fn influence_counts(sparse: &[usize], h: usize) -> Vec<usize> {
    let mut ks: Vec<usize> = sparse.iter().copied().filter(|&k| k < h).collect();
    ks.push(h.min(255));
    ks
}

/// Closed-loop ladder rung `k` for `rig` ([`rung`]), with matrices of at least
/// [`SIMILARITY_MATRIX_BITS`] when its handles are rigid or similarities.
pub fn rig_rung(rig: &Rig, k: usize, influences: usize) -> Quantisation {
    transform_rung(rig.transform(), k, influences)
}

/// [`rig_rung`] for a rig whose handles are of kind `transform`.
fn transform_rung(transform: Transform, k: usize, influences: usize) -> Quantisation {
    let mut settings = rung(k, influences, true);
    if transform != Transform::Affine {
        settings.matrix_bits = settings.matrix_bits.max(SIMILARITY_MATRIX_BITS);
    }
    settings
}

/// The quantisation of ladder rung `k` with `influences` weights per vertex.
pub fn rung(k: usize, influences: usize, closed_loop: bool) -> Quantisation {
    let (weight_bits, rest_bits, matrix_bits) = LADDER[k.min(LADDER.len() - 1)];
    Quantisation {
        influences: quantise::Influences::AtMost(influences),
        weight_bits,
        rest_bits,
        matrix_bits,
        closed_loop,
    }
}

/// Whether an encoding of `bpfv` bits per vertex per frame decoding at `erms` meets `target`.
fn meets(target: Target, bpfv: f64, erms: f64) -> bool {
    match target {
        Target::Erms(e) => erms <= e,
        Target::Bpfv(r) => bpfv <= r,
    }
}

/// Whether `m` (meeting the target) is better than `than`: smaller for an error target,
/// lower error for a rate target.
fn better(target: Target, m: &Measured, than: &Measured) -> bool {
    smaller_or_lower(
        target,
        (m.bytes.len(), m.errors.erms),
        (than.bytes.len(), than.errors.erms),
    )
}

/// [`better`] on (bytes, E_RMS) pairs.
fn smaller_or_lower(target: Target, (bytes, erms): (usize, f64), than: (usize, f64)) -> bool {
    match target {
        Target::Erms(_) => bytes < than.0,
        Target::Bpfv(_) => erms < than.1,
    }
}

/// A rig within this factor of an error target is tried as the base of a position layer.
pub const BASE_ERROR: f64 = 4.0;

/// Tries of the step searches.
const STEP_TRIES: usize = 8;

/// The position layer alone, at the coarsest grid meeting `target`: for an error, the step of
/// [`layer::step_for_erms`] scaled by the error it gave (the error is proportional to the
/// step); for a rate, a secant search on `log2 s` (about 3 bpfv a halving). Returns the
/// best encoding meeting the target, if any, and the closest tried.
pub fn positions_search(
    animation: &Animation,
    target: Target,
    options: &EncodeOptions,
    progress: &mut dyn FnMut(Progress),
    trials: &mut Vec<Trial>,
) -> Result<(Option<(f64, Measured)>, Trial), RateError> {
    let mut best: Option<(f64, Measured)> = None;
    let mut closest: Option<Trial> = None;
    let finest = layer::finest_step(animation);
    let mut try_step = |step: f64,
                        trials: &mut Vec<Trial>,
                        progress: &mut dyn FnMut(Progress)|
     -> Result<(f64, Measured), RateError> {
        // Finer than a grid can be: the float32 positions themselves.
        let step = if step < finest { 0.0 } else { step };
        let m = encode_positions(animation, step, None, options)?;
        tell(
            progress,
            &format!(
                "positions, {}: {:.3} bpfv, E_RMS {:.4}",
                if step == 0.0 {
                    "float32 (lossless)".to_string()
                } else {
                    format!("step {step:.3e}")
                },
                m.bpfv,
                m.errors.erms
            ),
        );
        let t = Trial::of(Layout::Positions { step }, &m);
        let dist = |t: &Trial| match target {
            Target::Erms(e) => (t.erms / e).ln().abs(),
            Target::Bpfv(b) => (t.bpfv / b).ln().abs(),
        };
        if closest.as_ref().is_none_or(|c| dist(&t) < dist(c)) {
            closest = Some(t.clone());
        }
        trials.push(t);
        Ok((step, m))
    };
    let keep = |step: f64, m: Measured, best: &mut Option<(f64, Measured)>| {
        if meets(target, m.bpfv, m.errors.erms)
            && best.as_ref().is_none_or(|(_, b)| better(target, &m, b))
        {
            *best = Some((step, m));
        }
    };
    match target {
        Target::Erms(e) => {
            let mut step = layer::step_for_erms(animation, e);
            for _ in 0..STEP_TRIES {
                let (used, m) = try_step(step, trials, progress)?;
                let ratio = e / m.errors.erms.max(f64::MIN_POSITIVE);
                let done = m.errors.erms <= e && (ratio < 1.002 || used == 0.0);
                keep(used, m, &mut best);
                if done {
                    break;
                }
                // Aim just under the target.
                step *= ratio * 0.999;
            }
        }
        Target::Bpfv(rate) => {
            // (log2 step, bpfv) of the tries; bits fall as the step grows.
            let mut tried: Vec<(f64, f64)> = Vec::new();
            let mut x = layer::step_for_erms(animation, 0.1).log2();
            for _ in 0..STEP_TRIES {
                let (used, m) = try_step(x.exp2(), trials, progress)?;
                let b = m.bpfv;
                keep(used, m, &mut best);
                tried.push((x, b));
                // Within the rate and as fine as it gets (lossless).
                if b <= rate && (b > rate * 0.995 || used == 0.0) {
                    break;
                }
                let aim = rate * 0.998;
                // The closest tries on either side of the rate, else the last two.
                let over = tried
                    .iter()
                    .filter(|t| t.1 > rate)
                    .min_by(|a, b| a.1.total_cmp(&b.1));
                let under = tried
                    .iter()
                    .filter(|t| t.1 <= rate)
                    .max_by(|a, b| a.1.total_cmp(&b.1));
                x = match (over, under) {
                    (Some(&(x0, b0)), Some(&(x1, b1))) => {
                        let t = ((b0 - aim) / (b0 - b1)).clamp(0.05, 0.95);
                        x0 + t * (x1 - x0)
                    }
                    _ => {
                        // Extrapolate along the last slope (at least 0.25 bpfv a doubling),
                        // at most four doublings at a time.
                        let slope = match tried.as_slice() {
                            [.., (x0, b0), (x1, b1)] if (x1 - x0).abs() > 1e-12 => {
                                ((b1 - b0) / (x1 - x0)).min(-0.25)
                            }
                            _ => -3.0,
                        };
                        x + ((aim - b) / slope).clamp(-4.0, 4.0)
                    }
                };
            }
        }
    }
    Ok((best, closest.expect("at least one try")))
}

/// The rig's float E_RMS (skinned with the fitted rig, before quantisation): a floor no
/// quantisation of it goes below.
fn float_erms(rig: &Rig, animation: &Animation) -> Result<f64, RateError> {
    Ok(metrics::compare(animation, &rig.skin_all())?.erms)
}

/// The steepest fall of a rig's error with handles, `E ∝ h^-MAX_FALL`, that the rank bound may
/// stand in for.
const MAX_FALL: f64 = 4.0;

/// The steepest fall of a sparse rig's error with handles at a fixed K, `E ∝ h^-2`, that the
/// dense rigs' fall may stand in for (twice the steepest on the corpus: K = 4 and 8 fall at
/// h^-0.5 to h^-1.2 from 24 to 32 and 128 to 160 handles, where dense rigs fall at h^-2 to
/// h^-4.4).
const MAX_SPARSE_FALL: f64 = 2.0;

/// The float rigs' errors for [`Carried`]: those fitted, or with one fit only, that one and
/// the count before it among `handles` at the error the rank bound's fall between the two
/// says, at most [`MAX_FALL`] (the bound falls at least as fast as rigs do on the corpus: an
/// optimist's guess), and that steepest fall where the bound is 0.
fn float_falls(
    fits: &[(usize, f64)],
    handles: &[usize],
    bound: Option<&RankBound>,
) -> Vec<(usize, f64)> {
    if let ([(h1, e1)], Some(bound)) = (fits, bound)
        && let Some(at) = handles.iter().position(|h| h == h1)
        && at > 0
    {
        let h0 = handles[at - 1];
        let (b0, b1) = (bound.erms(h0), bound.erms(*h1));
        if h0 < *h1 {
            // Near the frames' full rank the bound falls to 0 (and is 0 past it): a fall no
            // faster than h^-MAX_FALL (the steepest the corpus shows is chicken-crossing's
            // 4.4, its own skeleton's clip).
            let steepest = (*h1 as f64 / h0 as f64).powf(MAX_FALL);
            let fall = if b1 > 0.0 {
                (b0 / b1).min(steepest)
            } else {
                steepest
            };
            return vec![(h0, e1 * fall.max(1.0)), (*h1, *e1)];
        }
    }
    fits.to_vec()
}

/// Which weights a ladder codes: a sparse refit at K, or dense (K = h, at most 255).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Sparsity {
    /// At most K weights a vertex.
    Sparse(usize),
    /// Every handle (capped at 255).
    Dense,
}

impl Sparsity {
    /// The sparsities coded with `h` handles: each of `sparse` below h, then dense.
    fn for_handles(params: &FitParams, h: usize) -> Vec<Sparsity> {
        match params.influences {
            Influences::AtMost(k) => vec![Sparsity::Sparse(k.clamp(1, h))],
            Influences::All => influence_counts(&INFLUENCES, h)
                .into_iter()
                .map(|k| {
                    if k < h.min(255) {
                        Sparsity::Sparse(k)
                    } else {
                        Sparsity::Dense
                    }
                })
                .collect(),
        }
    }

    /// Influences per vertex with `h` handles.
    fn influences(self, h: usize) -> usize {
        match self {
            Sparsity::Sparse(k) => k,
            Sparsity::Dense => h.min(255),
        }
    }
}

/// One measured rung of a ladder.
#[derive(Clone, Copy, Debug)]
struct Rung {
    rung: usize,
    bytes: usize,
    bpfv: f64,
    erms: f64,
}

/// The rungs measured on one handle count's ladder at one sparsity, and the one kept (the
/// best meeting the target, if any).
#[derive(Clone, Debug)]
struct Walked {
    handles: usize,
    sparsity: Sparsity,
    rungs: Vec<Rung>,
    kept: Option<usize>,
}

impl Walked {
    /// The lowest error measured: the ladder's estimate of the rig's own (float) error.
    fn floor(&self) -> f64 {
        self.rungs
            .iter()
            .map(|r| r.erms)
            .fold(f64::INFINITY, f64::min)
    }

    /// The rung `rung`, when measured.
    fn at(&self, rung: usize) -> Option<&Rung> {
        self.rungs.iter().find(|r| r.rung == rung)
    }

    /// Where the next handle count's ladder at this sparsity starts: the rung kept, else the
    /// last one measured.
    fn next_start(&self) -> usize {
        self.kept.or(self.rungs.last().map(|r| r.rung)).unwrap_or(0)
    }
}

/// What a sparsity's ladders so far say about `h` handles: each rung's size and error there.
///
/// A rung's bytes grow as a power of h, `bytes ∝ h^γ`, with γ from the two largest counts
/// that measured a common rung (else 1 dense and 1/2 sparse: the matrices grow with h, and
/// dense weights too); its error is the rig's own floor (the ladder's lowest error) and the
/// quantisation on top, `q^2 = e^2 - floor^2`, which stays, while the floor falls as a power
/// law from the last two ladders, one step further than h (the optimist's guess: more
/// handles may help more than they did); with one ladder, as the float rigs' error fell
/// (for a sparse ladder, at most [`MAX_SPARSE_FALL`]). A rung between two measured ones is carried on the
/// line between their bytes, with a quantisation error half the one below's a rung (each rung
/// is a bit more of every field), but no lower than the one above's.
struct Carried {
    /// (rung, predicted bytes, predicted bpfv, predicted E_RMS), by rung.
    rungs: Vec<(usize, f64, f64, f64)>,
}

impl Carried {
    /// `history`: the sparsity's ladders in increasing h; `fits`: the float rigs' errors so
    /// far, whose last fall stands in for the floor's when one ladder is all there is.
    /// `None` without a ladder, or with one and fewer than two fits.
    fn to(history: &[&Walked], fits: &[(usize, f64)], h: usize) -> Option<Carried> {
        let last = history.last()?;
        let (prev_h, prev_floor) = match (history, fits) {
            ([.., prev, _], _) => (prev.handles, prev.floor()),
            (_, [.., (h0, e0), (h1, e1)]) if h0 < h1 => {
                // The float error's fall from h0 to h1, carried to the ladder's floor.
                let h0 = *h0 as f64 * last.handles as f64 / *h1 as f64;
                (h0.round().max(1.0) as usize, last.floor() * e0 / e1)
            }
            _ => return None,
        };
        let dense = last.sparsity == Sparsity::Dense;
        let ratio = |a: usize, b: usize| (a as f64 / b as f64).ln();
        // The growth exponent from the last pair of ladders with a rung in common.
        let gamma = history
            .iter()
            .rev()
            .enumerate()
            .flat_map(|(i, b)| history.iter().rev().skip(i + 1).map(move |a| (*a, *b)))
            .find_map(|(a, b)| {
                let g = b
                    .rungs
                    .iter()
                    .filter_map(|r| a.at(r.rung).map(|p| (r.bytes as f64 / p.bytes as f64).ln()))
                    .reduce(f64::min)?;
                Some((g / ratio(b.handles, a.handles)).max(0.0))
            })
            .unwrap_or(if dense { 1.0 } else { 0.5 });
        let alpha = if prev_h < last.handles {
            ((prev_floor / last.floor()).ln() / ratio(last.handles, prev_h)).max(0.0)
        } else {
            0.0
        };
        // A sparse ladder alone borrows the dense rigs' fall, at most MAX_SPARSE_FALL.
        let alpha = match history {
            [_] if !dense => alpha.min(MAX_SPARSE_FALL),
            _ => alpha,
        };
        // The fall carried to h, and one step more.
        let steps = (h as f64 / last.handles as f64) * (last.handles as f64 / prev_h as f64);
        let floor = last.floor() * steps.powf(-alpha);
        // Each rung from the latest ladder that measured it: (rung, bytes, bpfv, q).
        let mut known: Vec<(usize, f64, f64, f64)> = Vec::new();
        for w in history.iter().rev() {
            for r in &w.rungs {
                if known.iter().any(|c| c.0 == r.rung) {
                    continue;
                }
                let growth = (h as f64 / w.handles as f64).powf(gamma);
                let q = (r.erms * r.erms - w.floor() * w.floor()).max(0.0).sqrt();
                known.push((r.rung, r.bytes as f64 * growth, r.bpfv * growth, q));
            }
        }
        known.sort_by_key(|c| c.0);
        // The rungs between two known ones: bytes on the line between them, and the
        // quantisation error halving a rung (a bit more of every field) from the one below,
        // no lower than the one above.
        let mut rungs: Vec<(usize, f64, f64, f64)> = Vec::new();
        for (i, &(rung, bytes, bpfv, q)) in known.iter().enumerate() {
            if let Some(&(r0, bytes0, bpfv0, q0)) = i.checked_sub(1).map(|b| &known[b]) {
                for r in r0 + 1..rung {
                    let t = (r - r0) as f64 / (rung - r0) as f64;
                    let qr = (q0 * 0.5f64.powi((r - r0) as i32)).max(q);
                    rungs.push((
                        r,
                        bytes0 + t * (bytes - bytes0),
                        bpfv0 + t * (bpfv - bpfv0),
                        qr.hypot(floor),
                    ));
                }
            }
            rungs.push((rung, bytes, bpfv, q.hypot(floor)));
        }
        Some(Carried { rungs })
    }

    /// Whether some rung can beat `best` at `target`: within the rate below the best error
    /// (at an error target: within the error below the best size), or, below the first rung
    /// known when it is not rung 0, below the best error (a coarser rung might be small
    /// enough).
    fn can_win(&self, target: Target, best: &Measured) -> bool {
        // Below the first rung known (when it is not rung 0): any size, no better than it.
        let coarser = self
            .rungs
            .first()
            .filter(|c| c.0 > 0)
            .map(|&(_, _, _, erms)| (0.0, 0.0, erms));
        let rungs = self
            .rungs
            .iter()
            .map(|&(_, bytes, bpfv, erms)| (bytes, bpfv, erms));
        rungs
            .chain(coarser)
            .any(|(bytes, bpfv, erms)| match target {
                Target::Bpfv(b) => erms < best.errors.erms && bpfv <= b,
                Target::Erms(e) => erms <= e && bytes < best.bytes.len() as f64,
            })
    }

    /// The rung a ladder should start from: at a rate, the finest predicted within it; at an
    /// error, the coarsest predicted to meet it.
    fn start(&self, target: Target) -> Option<usize> {
        match target {
            Target::Bpfv(b) => self.rungs.iter().rev().find(|c| c.2 <= b),
            Target::Erms(e) => self.rungs.iter().find(|c| c.3 <= e),
        }
        .map(|c| c.0)
    }
}

/// Chooses what to write for `target`, over the whole rate-distortion curve: the position
/// layer alone ([`positions_search`]), quantised rigs (each handle count of `handles` fitted
/// with the other fields of `params`, each K of [`INFLUENCES`] and K = h, closed loop, on the
/// precision ladder [`LADDER`]), and a rig with a layer on top. Keeps the smallest file
/// reaching the error, or the lowest error within the rate; every candidate is measured by
/// decoding its bytes.
///
/// Rigs are only fitted while they can win: a rig must beat the layer alone (be smaller at an
/// error target, lower at a rate target). Handle counts go up in order. A count is skipped
/// when the frames' rank bound ([`RankBound`]) says no rig of that many handles reaches the
/// error a rig needs. Otherwise it is fitted only when some sparsity's ladders below it,
/// carried to it (bytes grow and the rig's own error falls as they did, one step further;
/// see `Carried`), say it can beat the best so far, there or at a count above; a sparsity
/// that cannot stays out from then on, and the fits end when none is left, or after two counts in a row that reach the
/// error a rig needs and do not improve on the best. A count whose float rig misses that
/// error still walks its ladders, to measure for the counts above. Each ladder starts at the
/// rung so predicted best (else the rung the count below kept, else [`DEFAULT_RUNG`]) and is
/// searched, in steps of 1, 2, 4... then by halving, for the last rung within the rate (the
/// first under the error), stopping where a finer rung improves the error by less than 2%
/// ([`PLATEAU`]) or, at an error, is no smaller than the best.
pub fn control(
    animation: &Animation,
    target: Target,
    handles: &[usize],
    params: &FitParams,
    options: &EncodeOptions,
    progress: &mut dyn FnMut(Progress),
) -> Result<Choice, RateError> {
    let mut trials = Vec::new();
    let (positions, closest) =
        positions_search(animation, target, options, &mut *progress, &mut trials)?;
    let mut search = Search {
        animation,
        options,
        target,
        best: positions.map(|(step, m)| (Layout::Positions { step }, m)),
        trials,
        closest,
        base: None,
    };
    // What a rig must beat: below the layer's rate at an error target; below its error at a
    // rate target.
    let needed = match (target, &search.best) {
        (Target::Erms(e), _) => e,
        (Target::Bpfv(_), Some((_, m))) => m.errors.erms,
        (Target::Bpfv(_), None) => f64::INFINITY,
    };
    // The float32 positions are exact: nothing beats an error of 0.
    if needed == 0.0 && search.best.is_some() {
        return search.finish();
    }
    // What no rig of h handles can beat, from the frames' rank.
    let bound = (!handles.is_empty())
        .then(|| RankBound::of(animation))
        .flatten();
    let mut fits: Vec<(usize, f64)> = Vec::new();
    let mut walked: Vec<Walked> = Vec::new();
    // Sparsities predicted unable to win at a count below: they stay out.
    let mut dropped: Vec<Sparsity> = Vec::new();
    let mut strikes = 0;
    for (at, &h) in handles.iter().enumerate() {
        // Two handle counts in a row that did not improve on the best: more will not.
        if strikes >= 2 {
            break;
        }
        if let Some(least) = bound.as_ref().map(|b| b.erms(h))
            && least > needed
        {
            tell(
                progress,
                &format!(
                    "h {h}: no rig of {h} handles reaches E_RMS {needed:.4} (the frames' rank bound: {least:.4})"
                ),
            );
            continue;
        }
        // Each sparsity that can still win, with the rung its ladder starts from.
        let best = search.best.as_ref().map(|(_, m)| m);
        let falls = float_falls(&fits, handles, bound.as_ref());
        let sparsities: Vec<(Sparsity, usize)> = Sparsity::for_handles(params, h)
            .into_iter()
            .filter_map(|s| {
                if dropped.contains(&s) {
                    return None;
                }
                let history: Vec<&Walked> = walked.iter().filter(|w| w.sparsity == s).collect();
                let carried = Carried::to(&history, &falls, h);
                // Some count from h up must be able to win: more handles cost more bytes
                // but lower the rig's own error.
                let can_win = |c: Option<&Carried>| {
                    c.zip(best).is_none_or(|(c, best)| c.can_win(target, best))
                };
                let later = |&l: &usize| can_win(Carried::to(&history, &falls, l).as_ref());
                if !can_win(carried.as_ref()) && !handles[at + 1..].iter().any(later) {
                    // It stays out: the best only gets better.
                    dropped.push(s);
                    return None;
                }
                let start = carried
                    .and_then(|c| c.start(target))
                    .or(history.last().map(|w| w.next_start()))
                    .unwrap_or(DEFAULT_RUNG);
                Some((s, start))
            })
            .collect();
        if sparsities.is_empty() {
            tell(
                progress,
                &format!(
                    "h {h} and more: the ladders so far, carried to {h} handles, cannot beat the best"
                ),
            );
            break;
        }
        let best_before = search.best_size();
        tell(progress, &format!("fitting {h} handles"));
        let rig = match fit::fit(
            animation,
            &FitParams {
                handles: h,
                ..*params
            },
        ) {
            Ok(r) => r,
            // With one candidate and nothing else, its failure is the answer.
            Err(e) if handles.len() == 1 && search.best.is_none() => return Err(e.into()),
            Err(_) => continue,
        };
        let floor = float_erms(&rig, animation)?;
        fits.push((h, floor));
        if floor > needed {
            tell(
                progress,
                &format!(
                    "h {h}: the float rig's E_RMS {floor:.4} misses {needed:.4}; its ladders only measure, for the counts above"
                ),
            );
        }
        for (sparsity, start) in sparsities {
            let influences = sparsity.influences(h);
            tell(progress, &format!("h {h}: sparse refit, K = {influences}"));
            let w = search.ladder(&rig, h, sparsity, start, &mut *progress)?;
            walked.push(w);
        }
        // A count that cannot reach the error a rig needs is no strike: the counts above may.
        if floor <= needed && best_before.is_some() && best_before == search.best_size() {
            strikes += 1;
        } else {
            strikes = 0;
        }
    }
    search.layer_on_base(progress)?;
    search.finish()
}

impl Search<'_> {
    /// Searches [`LADDER`] for `rig` (fitted with `h` handles asked) at `sparsity` from rung
    /// `start`, in steps of 1, 2, 4... then by halving (see [`control`]); returns the rungs
    /// measured and the one kept.
    fn ladder(
        &mut self,
        rig: &Rig,
        h: usize,
        sparsity: Sparsity,
        start: usize,
        progress: &mut dyn FnMut(Progress),
    ) -> Result<Walked, RateError> {
        let influences = sparsity.influences(h);
        let ladder = Ladder {
            rig,
            prepared: quantise::prepare(rig, self.animation, influences, true)?,
            handles: h,
            influences,
        };
        let mut walked = Walked {
            handles: h,
            sparsity,
            rungs: Vec::new(),
            kept: None,
        };
        let last = LADDER.len() - 1;
        let target = self.target;
        let meets = |r: &Rung| meets(target, r.bpfv, r.erms);
        // The rungs are searched for where they start or stop meeting the target (finer
        // rungs are larger and, up to the plateau, lower): at a rate the last within it, at an
        // error the first under it. A rung is on the coarse side when it is within the rate,
        // or over the error. From `start`, steps of 1, 2, 4... until the side changes, then
        // halving the bracket.
        let coarse_side = |r: &Rung| meets(r) == matches!(target, Target::Bpfv(_));
        let first = self.rung(&ladder, start.min(last), progress)?;
        walked.rungs.push(first);
        let (mut coarse, mut fine) = if coarse_side(&first) {
            (Some(first), None)
        } else {
            (None, Some(first))
        };
        let mut step = 1;
        loop {
            let k = match (coarse, fine) {
                (Some(c), Some(f)) if f.rung - c.rung <= 1 => break,
                (Some(c), Some(f)) => (c.rung + f.rung) / 2,
                (Some(c), None) if c.rung < last => (c.rung + step).min(last),
                (None, Some(f)) if f.rung > 0 => f.rung.saturating_sub(step),
                _ => break,
            };
            step *= 2;
            let r = self.rung(&ladder, k, progress)?;
            walked.rungs.push(r);
            if coarse_side(&r) {
                // Finer on the coarse side, but improving by less than 2%: at a rate, finer
                // weights stopped paying; at an error, it will not be reached.
                let plateau = coarse.is_some_and(|c| c.rung < k && r.erms > PLATEAU * c.erms);
                // At an error, finer and already no smaller than the best: it cannot win.
                let too_big = matches!(target, Target::Erms(_))
                    && self.best_size().is_some_and(|(bytes, _)| r.bytes >= bytes);
                if fine.is_none() && (plateau || too_big) {
                    break;
                }
                coarse = Some(r);
            } else {
                fine = Some(r);
            }
        }
        let size = |r: &Rung| (r.bytes, r.erms);
        walked.kept = walked
            .rungs
            .iter()
            .filter(|r| meets(r))
            .reduce(|a, b| {
                if smaller_or_lower(target, size(b), size(a)) {
                    b
                } else {
                    a
                }
            })
            .map(|r| r.rung);
        Ok(walked)
    }

    /// Codes and measures rung `k` of `ladder`, and considers it.
    fn rung(
        &mut self,
        ladder: &Ladder<'_>,
        k: usize,
        progress: &mut dyn FnMut(Progress),
    ) -> Result<Rung, RateError> {
        let (h, influences) = (ladder.handles, ladder.influences);
        let settings = rig_rung(ladder.rig, k, influences);
        let quantised = quantise::quantise_prepared(&ladder.prepared, self.animation, &settings)?;
        let m = write_and_measure((&quantised).into(), self.animation, self.options)?;
        tell(
            progress,
            &format!(
                "h {h}, K {influences}, rung {k}: {:.3} bpfv, E_RMS {:.4}",
                m.bpfv, m.errors.erms
            ),
        );
        if let Target::Erms(e) = self.target
            && m.errors.erms > e
            && m.errors.erms <= BASE_ERROR * e
            && self.base.as_ref().is_none_or(|b| m.bytes.len() < b.3)
        {
            self.base = Some((h, settings, quantised, m.bytes.len()));
        }
        let rung = Rung {
            rung: k,
            bytes: m.bytes.len(),
            bpfv: m.bpfv,
            erms: m.errors.erms,
        };
        self.consider(
            Layout::Rig {
                handles: h,
                settings,
            },
            m,
        );
        Ok(rung)
    }
}

/// A rig being walked up [`LADDER`]: prepared for `influences` weights a vertex, fitted with
/// `handles` asked.
struct Ladder<'r> {
    rig: &'r Rig,
    prepared: quantise::Prepared,
    handles: usize,
    influences: usize,
}

/// Rate control's state: the best encoding that meets the target, everything tried, the
/// trial closest to the target (for the error when none meets it), and the base for a rig
/// with a position layer on top.
struct Search<'a> {
    animation: &'a Animation,
    options: &'a EncodeOptions,
    target: Target,
    best: Option<(Layout, Measured)>,
    trials: Vec<Trial>,
    closest: Trial,
    /// The smallest rig within [`BASE_ERROR`] times the error the target needs: handles,
    /// settings, the rig, its bytes.
    base: Option<(usize, Quantisation, QuantisedRig, usize)>,
}

impl Search<'_> {
    /// Records a trial, and keeps it when it meets the target better than the best so far.
    fn consider(&mut self, layout: Layout, m: Measured) {
        let t = Trial::of(layout, &m);
        let dist = |t: &Trial| match self.target {
            Target::Erms(e) => (t.erms / e).ln().abs(),
            Target::Bpfv(b) => (t.bpfv / b).ln().abs(),
        };
        if dist(&t) < dist(&self.closest) {
            self.closest = t.clone();
        }
        self.trials.push(t);
        if meets(self.target, m.bpfv, m.errors.erms)
            && self
                .best
                .as_ref()
                .is_none_or(|(_, b)| better(self.target, &m, b))
        {
            self.best = Some((layout, m));
        }
    }

    /// The best's bytes and error, to tell whether a handle count improved on it.
    fn best_size(&self) -> Option<(usize, f64)> {
        self.best
            .as_ref()
            .map(|(_, m)| (m.bytes.len(), m.errors.erms))
    }

    /// When the layer alone is the best, tries it on top of the base rig (whose anchors then
    /// predict the residual motion).
    fn layer_on_base(&mut self, progress: &mut dyn FnMut(Progress)) -> Result<(), RateError> {
        let Some(Layout::Positions { step }) = self.best.as_ref().map(|(l, _)| *l) else {
            return Ok(());
        };
        let Some((handles, settings, rig, _)) = self.base.take() else {
            return Ok(());
        };
        tell(
            progress,
            &format!("h {handles} with a position layer on top"),
        );
        let m = encode_positions(self.animation, step, Some((&rig).into()), self.options)?;
        tell(
            progress,
            &format!(
                "h {handles} + positions: {:.3} bpfv, E_RMS {:.4}",
                m.bpfv, m.errors.erms
            ),
        );
        let layout = Layout::RigAndPositions {
            handles,
            settings,
            step,
        };
        self.consider(layout, m);
        Ok(())
    }

    /// The best, or the error naming the closest trial.
    fn finish(self) -> Result<Choice, RateError> {
        match self.best {
            Some((layout, measured)) => Ok(Choice {
                layout,
                measured,
                trials: self.trials,
            }),
            None => Err(RateError::Unreachable {
                target: self.target.to_string(),
                best: format!(
                    "{} ({} handles), {:.3} bpfv, E_RMS {:.4}",
                    self.closest.layout.name(),
                    self.closest.layout.handles(),
                    self.closest.bpfv,
                    self.closest.erms
                ),
            }),
        }
    }
}

/// The position layer alone with every vertex within `percent` of the rest diagonal of its
/// reference (`--max-error`), by construction: the grid step of
/// [`layer::step_for_max_error`], checked by decoding (and refined should f32 rounding
/// ever cross the bound). With `erms`, also at most that E_RMS (the finer grid of the two).
pub fn max_error(
    animation: &Animation,
    percent: f64,
    erms: Option<f64>,
    options: &EncodeOptions,
    progress: &mut dyn FnMut(Progress),
) -> Result<Choice, RateError> {
    let mut trials = Vec::new();
    let mut step = layer::step_for_max_error(animation, percent);
    if let Some(e) = erms {
        step = step.min(layer::step_for_erms(animation, e) * 0.999);
    }
    for _ in 0..STEP_TRIES {
        let m = encode_positions(animation, step, None, options)?;
        tell(
            progress,
            &format!(
                "positions, step {step:.3e}: {:.3} bpfv, max error {:.5} %",
                m.bpfv, m.errors.max_err_pct_diag
            ),
        );
        trials.push(Trial::of(Layout::Positions { step }, &m));
        let within =
            m.errors.max_err_pct_diag <= percent && erms.is_none_or(|e| m.errors.erms <= e);
        if within {
            return Ok(Choice {
                layout: Layout::Positions { step },
                measured: m,
                trials,
            });
        }
        step *= 0.99;
    }
    Err(RateError::Unreachable {
        target: format!("max error <= {percent} %"),
        best: trials.last().map_or("nothing".into(), |t| {
            format!("max error {:.6} %", t.max_error)
        }),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_precision_search_skips_only_rungs_it_is_sure_to_need() {
        // Elephant s2 at 12 bits (rung 6): 4.48 against a rig of 0.25 with the 1.2 bound:
        // q = 4.473, q* = 0.1658, ratio 26.97, log2 4.75: three rungs ahead (15 bits).
        assert_eq!(next_rung(6, 4.48, 0.25, 1.2), 9);
        // Then 0.83 at 15 bits: q = 0.791, ratio 4.77, log2 2.25: the next rung.
        assert_eq!(next_rung(9, 0.83, 0.25, 1.2), 10);
        assert_eq!(next_rung(6, 2.0, 0.25, 1.2), 8);
        assert_eq!(next_rung(6, 0.31, 0.25, 1.2), 7);
        // An exact float rig: the floor is the target (q* = 0.02, ratio 50, log2 5.6: four
        // rungs ahead).
        assert_eq!(next_rung(6, 1.0, 0.0, 1.2), 10);
        // A bound of 1: no quantisation error to aim at, one rung at a time.
        assert_eq!(next_rung(6, 1.0, 0.5, 1.0), 7);
        // Elephant s3 at 12 bits: 14.61 against 0.337, ratio 65.3, log2 6.03: five rungs
        // ahead (17 bits); from 17 bits five more would pass the last (20 bits), which is
        // tried instead; after it, none.
        assert_eq!(next_rung(6, 14.61, 0.337, 1.2), 11);
        assert_eq!(LADDER[11].0, 17);
        assert_eq!(next_rung(11, 14.61, 0.337, 1.2), LADDER.len() - 1);
        assert_eq!(LADDER[LADDER.len() - 1].0, 20);
        assert_eq!(next_rung(LADDER.len() - 1, 14.61, 0.337, 1.2), LADDER.len());
        // Whenever the quantisation error halves per rung (the fastest it can fall), the
        // coarsest rung within the bound is visited.
        for &rig in &[0.0f64, 0.001, 0.01, 0.2, 1.0] {
            let target = (1.2 * rig).max(FLOOR_ERMS);
            for step in 0..300 {
                let q0 = rig.max(0.001) * 0.05 * 1.07f64.powi(step);
                let erms = |k: usize| (q0.powi(2) / 4f64.powi(k as i32 - 6) + rig * rig).sqrt();
                let first = (6..LADDER.len()).find(|&k| erms(k) <= target);
                let mut visited = vec![];
                let mut k = 6;
                while k < LADDER.len() {
                    visited.push(k);
                    if erms(k) <= target {
                        break;
                    }
                    k = next_rung(k, erms(k), rig, 1.2);
                }
                // The coarsest rung within the target, or else the finest.
                let expected = first.unwrap_or(LADDER.len() - 1);
                assert_eq!(
                    visited.last(),
                    Some(&expected),
                    "rig {rig}, q0 {q0}: {visited:?}"
                );
            }
        }
    }

    /// A measured encoding of `bytes` bytes (and as many bpfv) at `erms`.
    fn measured(bytes: usize, erms: f64) -> Measured {
        Measured {
            bytes: vec![0; bytes],
            errors: ErrorReport {
                erms,
                erms_centered: erms,
                kg: 0.0,
                max_err_pct_diag: 0.0,
            },
            bpfv: bytes as f64,
            decode_seconds: 0.0,
        }
    }

    #[test]
    fn carried_rungs_fill_gaps_and_follow_the_fall() {
        // One dense ladder at h = 10: rung 6 at q = 0.4 over a floor of 0.1, rung 9 at the
        // floor; the float rigs fell by half from 5 to 10 handles (E ∝ h^-1).
        let rung = |rung, bytes: usize, erms: f64| Rung {
            rung,
            bytes,
            bpfv: bytes as f64 / 1000.0,
            erms,
        };
        let ladder = Walked {
            handles: 10,
            sparsity: Sparsity::Dense,
            rungs: vec![rung(6, 1000, 0.4f64.hypot(0.1)), rung(9, 1600, 0.1)],
            kept: None,
        };
        let c = Carried::to(&[&ladder], &[(5, 0.2), (10, 0.1)], 20).unwrap();
        // At 20 handles, one step further than the fall: floor 0.1 / 4; dense bytes double.
        let floor = 0.025;
        let expect = [
            (6, 2000.0, 0.4f64.hypot(floor)),
            (7, 2400.0, 0.2f64.hypot(floor)),
            (8, 2800.0, 0.1f64.hypot(floor)),
            (9, 3200.0, floor),
        ];
        assert_eq!(c.rungs.len(), expect.len());
        for (got, want) in c.rungs.iter().zip(expect) {
            assert_eq!(got.0, want.0);
            assert!((got.1 - want.1).abs() < 1e-9, "{got:?} against {want:?}");
            assert!((got.2 - want.1 / 1000.0).abs() < 1e-12);
            assert!((got.3 - want.2).abs() < 1e-12, "{got:?} against {want:?}");
        }
        // Within 2.5 bpfv the best rung left is 7 (E 0.2016): it cannot beat 0.11; within 3
        // the interpolated rung 8 (0.103, 2.8 bpfv) can.
        let best = measured(1, 0.11);
        assert!(!c.can_win(Target::Bpfv(2.5), &best));
        assert!(c.can_win(Target::Bpfv(3.0), &best));
        // At an error of 0.15: rung 8 (2800 bytes) is the smallest that reaches it.
        assert!(c.can_win(Target::Erms(0.15), &measured(2801, 0.1)));
        assert!(!c.can_win(Target::Erms(0.15), &measured(2800, 0.1)));
        assert_eq!(c.start(Target::Erms(0.15)), Some(8));
        assert_eq!(c.start(Target::Bpfv(3.0)), Some(8));
    }
}
