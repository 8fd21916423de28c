//! Rate and distortion of an encoding: write a rig at chosen settings, decode the bytes as a
//! player would and measure the errors ([`encode_and_measure`]); keep the better of open- and
//! closed-loop quantisation ([`encode_best_loop`]); choose handles and precisions for a target
//! error or bit rate ([`control`]).

use std::io::Cursor;
use std::time::Instant;

use crate::animation::Animation;
use crate::container::{self, EncodeError, EncodeOptions};
use crate::fit::{self, FitError, FitParams};
use crate::metrics::{self, ErrorAccumulator, ErrorReport, MetricsError};
use crate::player::{DecodeError, Decoder, Limits};
use crate::quantise::{self, Quantisation, QuantiseError};
use crate::rig::Rig;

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
    let mut decoder = Decoder::with_limits(Cursor::new(&bytes[..]), Limits::none())?;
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
            let quantised = quantise::quantise(rig, animation, q)?;
            write_and_measure((&quantised).into(), animation, options)
        }
    }
}

/// Writes a container in memory, then decodes and measures it.
fn write_and_measure(
    rig: container::RigData,
    animation: &Animation,
    options: &EncodeOptions,
) -> Result<Measured, RateError> {
    let mut bytes = Vec::new();
    container::encode(
        &mut bytes,
        rig,
        &animation.timing,
        &animation.triangles,
        options,
    )?;
    measure(bytes, animation)
}

/// Encodes a prepared rig ([`quantise::prepare`]) at the precisions of `settings`, then
/// decodes and measures it.
pub fn encode_prepared(
    prepared: &quantise::Prepared,
    animation: &Animation,
    settings: &Quantisation,
    options: &EncodeOptions,
) -> Result<Measured, RateError> {
    let quantised = quantise::quantise_prepared(prepared, animation, settings)?;
    write_and_measure((&quantised).into(), animation, options)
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

/// The rung of [`LADDER`] the default encoding starts from: 12-bit weights.
pub const DEFAULT_RUNG: usize = 6;

/// The default encoding: closed-loop quantisation with `influences` weights per vertex at the
/// coarsest rung of [`LADDER`], from [`DEFAULT_RUNG`] up, whose decoded E_RMS is at most
/// `bound` times `rig_erms` (the float rig's), or where finer rungs stop paying (an
/// improvement below 2%, [`PLATEAU`]: the sparse rig's own model error), or the last rung.
///
/// The weight precision a rig needs is not a constant: it grows with the spread of the
/// handles around the data (a weight step moves a vertex by the step times the distance
/// between the handles it blends), which a fixed default cannot know. Returns the kept
/// encoding, its settings and every trial.
pub fn encode_near_rig(
    rig: &Rig,
    animation: &Animation,
    rig_erms: f64,
    influences: usize,
    bound: f64,
    options: &EncodeOptions,
    progress: ControlProgress,
) -> Result<(Measured, Quantisation, Vec<Trial>), RateError> {
    progress(&format!("closed loop, K = {influences}"));
    let prepared = quantise::prepare(rig, animation, influences, true)?;
    let mut trials = Vec::new();
    let mut kept: Option<(Measured, Quantisation)> = None;
    for k in DEFAULT_RUNG..LADDER.len() {
        let settings = rung(k, influences, true);
        progress(&format!(
            "{}-bit weights, {}-bit rest, {}-bit matrices",
            settings.weight_bits, settings.rest_bits, settings.matrix_bits
        ));
        let m = encode_prepared(&prepared, animation, &settings, options)?;
        trials.push(Trial {
            handles: rig.handles(),
            settings,
            bytes: m.bytes.len(),
            bpfv: m.bpfv,
            erms: m.errors.erms,
        });
        let previous = kept.as_ref().map_or(f64::INFINITY, |(b, _)| b.errors.erms);
        let plateau = m.errors.erms > PLATEAU * previous;
        let within = m.errors.erms <= bound * rig_erms;
        if plateau {
            // Finer weights no longer help: keep the coarser encoding unless this one is
            // still lower.
            if m.errors.erms < previous {
                kept = Some((m, settings));
            }
            break;
        }
        kept = Some((m, settings));
        if within {
            break;
        }
    }
    let (m, q) = kept.expect("at least one rung");
    Ok((m, q, trials))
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

/// One encoding rate control tried.
#[derive(Clone, Debug, PartialEq)]
pub struct Trial {
    /// Handles.
    pub handles: usize,
    /// Quantisation.
    pub settings: Quantisation,
    /// Whole-file bytes.
    pub bytes: usize,
    /// Whole-file bpfv.
    pub bpfv: f64,
    /// Decoded E_RMS.
    pub erms: f64,
}

/// Rate control's result.
#[derive(Clone, Debug)]
pub struct Choice {
    /// Handles chosen.
    pub handles: usize,
    /// Quantisation chosen.
    pub settings: Quantisation,
    /// The chosen encoding.
    pub measured: Measured,
    /// Everything tried, in order.
    pub trials: Vec<Trial>,
}

/// Progress of rate control: a message per fit or trial.
pub type ControlProgress<'a> = &'a mut dyn FnMut(&str);

/// The precision ladder rate control and the `rd` sweep walk: `(b_w, b_r, b_m)` (weight,
/// rest and matrix bits) from coarse to fine, the rest grid two bits and the matrices one bit
/// finer than the weights (weight rounding dominates the error at equal bits).
pub const LADDER: [(u8, u8, u8); 11] = [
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
];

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

/// Chooses handles and precisions for `target`: for each handle count of `handles` (fitted with
/// the other fields of `params`) and each K of [`INFLUENCES`] and K = h (closed loop), walks the
/// precision ladder ([`LADDER`]) and keeps, over all, the smallest file reaching the error (or
/// the lowest error within the rate). Every candidate is measured by decoding its bytes. A
/// ladder is left at the first rung over the rate, under the error, or improving the error by
/// less than 2% ([`PLATEAU`]: the rig's model error is reached). The
/// handle counts are tried in order, stopping after two in a row that do not improve on the
/// best encoding so far.
pub fn control(
    animation: &Animation,
    target: Target,
    handles: &[usize],
    params: &FitParams,
    options: &EncodeOptions,
    progress: ControlProgress,
) -> Result<Choice, RateError> {
    let mut trials = Vec::new();
    let mut best: Option<(usize, Quantisation, Measured)> = None;
    let better = |m: &Measured, b: &Option<(usize, Quantisation, Measured)>| -> bool {
        let ok = match target {
            Target::Erms(e) => m.errors.erms <= e,
            Target::Bpfv(r) => m.bpfv <= r,
        };
        ok && b.as_ref().is_none_or(|(_, _, b)| match target {
            Target::Erms(_) => m.bytes.len() < b.bytes.len(),
            Target::Bpfv(_) => m.errors.erms < b.errors.erms,
        })
    };
    let mut closest: Option<Trial> = None;
    let mut strikes = 0;
    for &h in handles {
        // Two handle counts in a row that did not improve on the best: more handles will not.
        if strikes >= 2 {
            break;
        }
        let best_before = best
            .as_ref()
            .map(|(_, _, m)| (m.bytes.len(), m.errors.erms));
        progress(&format!("fitting {h} handles"));
        let rig = match fit::fit(
            animation,
            &FitParams {
                handles: h,
                ..*params
            },
        ) {
            Ok(r) => r,
            // With one candidate its failure is the answer; with several, try the others.
            Err(e) if handles.len() == 1 => return Err(e.into()),
            Err(_) => continue,
        };
        for influences in influence_counts(&INFLUENCES, h) {
            progress(&format!("h {h}: sparse refit, K = {influences}"));
            let prepared = quantise::prepare(&rig, animation, influences, true)?;
            let mut previous = f64::INFINITY;
            for k in 0..LADDER.len() {
                let settings = rung(k, influences, true);
                let m = encode_prepared(&prepared, animation, &settings, options)?;
                // The rig's model error reached: finer rungs only add bits.
                let plateau = m.errors.erms > PLATEAU * previous;
                previous = m.errors.erms;
                progress(&format!(
                    "h {h}, K {influences}, rung {k}: {:.3} bpfv, E_RMS {:.4}",
                    m.bpfv, m.errors.erms
                ));
                let trial = Trial {
                    handles: h,
                    settings,
                    bytes: m.bytes.len(),
                    bpfv: m.bpfv,
                    erms: m.errors.erms,
                };
                let dist = |t: &Trial| match target {
                    Target::Erms(e) => t.erms / e,
                    Target::Bpfv(b) => t.bpfv / b,
                };
                if closest.as_ref().is_none_or(|c| dist(&trial) < dist(c)) {
                    closest = Some(trial.clone());
                }
                trials.push(trial);
                let over_rate = matches!(target, Target::Bpfv(b) if m.bpfv > b);
                let reached_error = matches!(target, Target::Erms(e) if m.errors.erms <= e);
                if better(&m, &best) {
                    best = Some((h, settings, m));
                }
                // Finer rungs only cost more bits: stop at the first over the rate or under
                // the error.
                if over_rate || reached_error || plateau {
                    break;
                }
            }
        }
        let best_after = best
            .as_ref()
            .map(|(_, _, m)| (m.bytes.len(), m.errors.erms));
        if best_before.is_some() && best_before == best_after {
            strikes += 1;
        } else {
            strikes = 0;
        }
    }
    match best {
        Some((handles, settings, measured)) => Ok(Choice {
            handles,
            settings,
            measured,
            trials,
        }),
        None => Err(RateError::Unreachable {
            target: target.to_string(),
            best: closest.map_or("nothing".into(), |c| {
                format!(
                    "{} handles, {:.3} bpfv, E_RMS {:.4}",
                    c.handles, c.bpfv, c.erms
                )
            }),
        }),
    }
}
