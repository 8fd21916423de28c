//! The encode pipeline: an animation in, a `.fsk` file's bytes out, with what was measured,
//! chosen and tried. It is the one place the encoder's defaults and its choice among
//! strategies live: the `flatskin encode` command line maps its flags onto [`EncodeSettings`]
//! and prints the [`Encoded`] it gets back, so a program that encodes from memory with
//! `EncodeSettings::default()` writes the same bytes as `flatskin encode CLIP -o OUT.fsk`.
//!
//! ```no_run
//! use flatskin::formats::{Input, ReadOptions, load_animation};
//! use flatskin::pipeline::{self, EncodeSettings};
//!
//! let clip = load_animation(&Input::from_path("corpus/cloth-drape".as_ref(), None), &ReadOptions::default())?;
//! let encoded = pipeline::encode(&clip, &EncodeSettings::default(), &mut |_| {})?;
//! std::fs::write("cloth.fsk", &encoded.measured.bytes)?;
//! println!("{:.3} bpfv at E_RMS {:.4}", encoded.measured.bpfv, encoded.measured.errors.erms);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use crate::animation::Animation;
use crate::container::EncodeOptions;
use crate::export::gltf::MAX_INFLUENCES;
use crate::fit::{self, FitError, FitParams, FitReport};
use crate::formats::LoadedAnimation;
use crate::quantise::{Quantisation, QuantiseError};
use crate::rate::{self, Layout, LoopComparison, Measured, PrecisionReason, RateError, Trial};
use crate::rig::Influences;

pub use crate::progress::{Note, Progress};

/// Handles of a fit when none are asked for (and the asset does not say).
pub const DEFAULT_HANDLES: usize = 16;

/// Handle counts rate control tries when none are given, within the clip's limits (at most
/// N and 3P, and past 64 at most N / 20): about 1.25x apart from 64 up, so that the count
/// a rate needs is never far from one tried.
pub const DEFAULT_CANDIDATES: [usize; 16] = [
    6, 10, 16, 24, 32, 48, 64, 80, 96, 128, 160, 192, 256, 320, 384, 512,
];

/// How the encoder spends bits.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub enum Strategy {
    /// The default: one fitted rig, quantised closed-loop at the coarsest precision of
    /// [`rate::LADDER`] that decodes within [`rate::RIG_ERROR_BOUND`] of the float rig's error
    /// (or below [`rate::FLOOR_ERMS`], or where finer stops paying; see
    /// [`rate::encode_near_rig`]).
    #[default]
    Automatic,
    /// One fitted rig at exactly these precisions: closed and open loop both tried and the
    /// lower error kept, or, with `open_loop`, rounding only.
    Fixed {
        /// Weight bits, 1..=24.
        weight_bits: u8,
        /// Rest-pose grid bits, 0..=24 (0: float32).
        rest_bits: u8,
        /// Matrix bits, 1..=24.
        matrix_bits: u8,
        /// Round only, without the closed loop's refit.
        open_loop: bool,
    },
    /// One fitted rig with everything in float32 (dense weights; the paper's convention).
    Lossless,
    /// Rate control: the smallest file with E_RMS at most this (0: lossless positions).
    TargetErms(f64),
    /// Rate control: the lowest E_RMS within this many whole-file bits per vertex per frame.
    TargetBpfv(f64),
    /// Every decoded vertex within `percent` of the rest diagonal of its input, by
    /// construction (a position layer on a grid fine enough; 0: lossless), and with `erms`
    /// also at most that E_RMS.
    MaxError {
        /// The bound, percent of the rest pose's bounding-box diagonal.
        percent: f64,
        /// An E_RMS bound met as well.
        erms: Option<f64>,
    },
}

impl Strategy {
    /// Rate control's target, for the two rate-control strategies.
    pub fn target(&self) -> Option<rate::Target> {
        match *self {
            Strategy::TargetErms(e) => Some(rate::Target::Erms(e)),
            Strategy::TargetBpfv(b) => Some(rate::Target::Bpfv(b)),
            _ => None,
        }
    }
}

/// Everything an encode is asked for. `EncodeSettings::default()` is the command line's
/// default, bit for bit.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct EncodeSettings {
    /// Handles of the fit; `None`: [`DEFAULT_HANDLES`], or a skinned glTF asset's joints.
    /// Rate control and [`Strategy::MaxError`] choose it, and refuse one given.
    pub handles: Option<usize>,
    /// Influences per vertex; `None`: all (dense), or, for an animated asset, its skin's own
    /// count when at most [`MAX_INFLUENCES`], else 4, so that glTF export can write it.
    pub influences: Option<Influences>,
    /// The fit's other parameters (iterations, tolerance, transform, rest pose...); its
    /// `handles` and `influences` are replaced by the two settings above.
    pub fit: FitParams,
    /// How bits are spent.
    pub strategy: Strategy,
    /// Handle counts rate control tries; `None`: [`DEFAULT_CANDIDATES`] within the clip's
    /// limits.
    pub candidates: Option<Vec<usize>>,
    /// Container options (frames per group).
    pub container: EncodeOptions,
}

/// Why an encode could not be made.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PipelineError {
    /// A handle count given to a strategy that chooses its own.
    #[error(
        "{handles} handles given with {strategy}: it chooses the handle count itself (rate control tries the counts of `candidates`)"
    )]
    HandlesChosen {
        /// The count given.
        handles: usize,
        /// The strategy, in words.
        strategy: String,
    },
    /// Precisions out of range.
    #[error(transparent)]
    Quantise(#[from] QuantiseError),
    /// The fit failed.
    #[error(transparent)]
    Fit(#[from] FitError),
    /// Coding, measuring or choosing failed.
    #[error(transparent)]
    Rate(#[from] RateError),
}

/// `progress`, with each step of a search named with `search` in front ("rate control: h 16,
/// ...").
fn prefixed<'b>(
    search: &'b str,
    progress: &'b mut dyn FnMut(Progress),
) -> impl FnMut(Progress) + 'b {
    move |p| match p {
        Progress::Step(m) => progress(Progress::Step(&format!("{search}: {m}"))),
        other => progress(other),
    }
}

/// What an encoded file carries, as chosen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Coded {
    /// A fitted rig in float32 ([`Strategy::Lossless`]).
    Lossless,
    /// A fitted rig, quantised with these settings ([`Strategy::Automatic`],
    /// [`Strategy::Fixed`]).
    Quantised(Quantisation),
    /// What rate control or [`Strategy::MaxError`] chose.
    Chosen(Layout),
}

/// An encoded file with what was measured, chosen and tried.
#[derive(Clone, Debug)]
pub struct Encoded {
    /// The file's bytes, and the errors and rate of decoding them.
    pub measured: Measured,
    /// The rig's handles (1 for a position layer alone).
    pub handles: usize,
    /// What the file carries.
    pub coded: Coded,
    /// Why the automatic precision is what it is ([`Strategy::Automatic`]).
    pub precision: Option<PrecisionReason>,
    /// Every encoding tried, in order (rate control, automatic precision, max error).
    pub trials: Vec<Trial>,
    /// Both loops' errors ([`Strategy::Fixed`] without `open_loop`).
    pub loops: Option<LoopComparison>,
    /// The fit's report, for strategies that fit one rig.
    pub fit: Option<FitReport>,
}

impl Encoded {
    /// `lossless` or `quantised` (one fitted rig), else the chosen layout's name
    /// (`rig`, `positions`, `rig+positions`).
    pub fn coding_name(&self) -> &'static str {
        match self.coded {
            Coded::Lossless => "lossless",
            Coded::Quantised(_) => "quantised",
            Coded::Chosen(l) => l.name(),
        }
    }

    /// The rig's quantisation, when the file has a quantised rig.
    pub fn settings(&self) -> Option<Quantisation> {
        match self.coded {
            Coded::Lossless => None,
            Coded::Quantised(q) => Some(q),
            Coded::Chosen(l) => l.settings(),
        }
    }
}

impl EncodeSettings {
    /// Checks the settings alone (before reading or fitting anything): a handle count
    /// given to a strategy that chooses it, precisions out of range.
    pub fn check(&self) -> Result<(), PipelineError> {
        let chooses = match self.strategy {
            Strategy::TargetErms(_) | Strategy::TargetBpfv(_) => self
                .strategy
                .target()
                .map(|t| format!("rate control for {t}")),
            Strategy::MaxError { percent, .. } => Some(format!("a max error of {percent} %")),
            _ => None,
        };
        if let (Some(strategy), Some(handles)) = (chooses, self.handles) {
            return Err(PipelineError::HandlesChosen { handles, strategy });
        }
        if let Some(q) = self.quantisation(self.influences.unwrap_or_default()) {
            q.validate()?;
        }
        Ok(())
    }

    /// The fixed or default quantisation with `influences`, for the strategies that fit one
    /// rig and quantise it.
    fn quantisation(&self, influences: Influences) -> Option<Quantisation> {
        let mut q = Quantisation {
            influences,
            ..Quantisation::default()
        };
        match self.strategy {
            Strategy::Fixed {
                weight_bits,
                rest_bits,
                matrix_bits,
                open_loop,
            } => {
                q.weight_bits = weight_bits;
                q.rest_bits = rest_bits;
                q.matrix_bits = matrix_bits;
                q.closed_loop = !open_loop;
                Some(q)
            }
            Strategy::Automatic | Strategy::MaxError { .. } => Some(q),
            _ => None,
        }
    }

    /// The fit's parameters with the handles and influences given, else their plain
    /// defaults ([`DEFAULT_HANDLES`], dense): what a fit outside the pipeline uses.
    pub fn fit_params(&self) -> FitParams {
        self.params(self.handles, self.influences)
    }

    /// The fit's parameters with `handles` and `influences` resolved (or their plain
    /// defaults).
    fn params(&self, handles: Option<usize>, influences: Option<Influences>) -> FitParams {
        FitParams {
            handles: handles.unwrap_or(DEFAULT_HANDLES),
            influences: influences.unwrap_or_default(),
            ..self.fit.clone()
        }
    }

    /// Handles and influences for `loaded`: those given, else an animated asset's defaults
    /// (with a note), else none.
    fn for_asset(
        &self,
        loaded: &LoadedAnimation,
        progress: &mut dyn FnMut(Progress),
    ) -> (Option<usize>, Option<Influences>) {
        let (mut handles, mut influences) = (self.handles, self.influences);
        if loaded.animation().asset().is_empty() {
            return (handles, influences);
        }
        let mut note = (None, None);
        if let Some(skin) = loaded.skin()
            && handles.is_none()
        {
            let h = skin.joints.clamp(1, 4096);
            handles = Some(h);
            note.0 = Some(h);
        }
        if influences.is_none() {
            let k = loaded
                .skin()
                .map(|s| s.influences)
                .filter(|&k| (1..=MAX_INFLUENCES).contains(&k))
                .unwrap_or(4);
            influences = Some(Influences::AtMost(k));
            note.1 = Some(k);
        }
        if note != (None, None) {
            progress(Progress::Note(&Note::AssetDefaults {
                handles: note.0,
                influences: note.1,
            }));
        }
        (handles, influences)
    }
}

/// Encodes `loaded` as `settings` ask (see [`Strategy`]); the bytes are decoded and measured
/// before they are returned. `progress` hears notes, the fit's stages and each step of a
/// search.
pub fn encode(
    loaded: &LoadedAnimation,
    settings: &EncodeSettings,
    progress: &mut dyn FnMut(Progress),
) -> Result<Encoded, PipelineError> {
    settings.check()?;
    let a = loaded.animation();
    let options = &settings.container;
    let choice = match settings.strategy {
        Strategy::MaxError { percent, erms } => {
            let mut step = prefixed("max error", progress);
            rate::max_error(a, percent, erms, options, &mut step)?
        }
        Strategy::TargetErms(_) | Strategy::TargetBpfv(_) => {
            let target = settings.strategy.target().expect("a target");
            let candidates = settings
                .candidates
                .clone()
                .unwrap_or_else(|| default_candidates(a));
            let params = settings.params(None, settings.influences);
            let mut step = prefixed("rate control", progress);
            rate::control(a, target, &candidates, &params, options, &mut step)?
        }
        _ => return encode_one_rig(loaded, settings, progress),
    };
    Ok(Encoded {
        handles: choice.layout.handles(),
        coded: Coded::Chosen(choice.layout),
        measured: choice.measured,
        precision: None,
        trials: choice.trials,
        loops: None,
        fit: None,
    })
}

/// Handle counts rate control tries by default: [`DEFAULT_CANDIDATES`] within the clip's
/// limits.
pub fn default_candidates(a: &Animation) -> Vec<usize> {
    DEFAULT_CANDIDATES
        .into_iter()
        .filter(|&h| {
            h <= a.vertices() && h <= 3 * a.frames() && (h <= 64 || h <= a.vertices() / 20)
        })
        .collect()
}

/// The strategies that fit one rig: the fit, then its coding.
fn encode_one_rig(
    loaded: &LoadedAnimation,
    settings: &EncodeSettings,
    progress: &mut dyn FnMut(Progress),
) -> Result<Encoded, PipelineError> {
    let a = loaded.animation();
    let options = &settings.container;
    let (handles, influences) = settings.for_asset(loaded, progress);
    let params = settings.params(handles, influences);
    if let Influences::AtMost(k) = params.influences
        && k > params.handles
    {
        progress(Progress::Note(&Note::InfluencesAboveHandles {
            influences: k,
            handles: params.handles,
        }));
    }
    let fitted = fit::fit_with_progress(a, &params, &mut |p| progress(Progress::Fit(p)))?;
    let report = fitted.report;
    if report.handles < report.handles_requested {
        progress(Progress::Note(&Note::FewerHandles {
            asked: report.handles_requested,
            fitted: report.handles,
        }));
    }
    let rig = fitted.rig;
    let handles = rig.handles();
    let (mut precision, mut trials, mut loops) = (None, Vec::new(), None);
    let (measured, coded) = match (settings.strategy, settings.quantisation(params.influences)) {
        (Strategy::Lossless, _) => (
            rate::encode_and_measure(&rig, a, &rate::Coding::Lossless, options)?,
            Coded::Lossless,
        ),
        (Strategy::Fixed { .. }, Some(q)) if !q.closed_loop => (
            rate::encode_and_measure(&rig, a, &rate::Coding::Quantised(q), options)?,
            Coded::Quantised(q),
        ),
        (Strategy::Fixed { .. }, Some(q)) => {
            let (m, q, both) = rate::encode_best_loop(&rig, a, &q, options)?;
            loops = Some(both);
            (m, Coded::Quantised(q))
        }
        _ => {
            let k = params.influences.count(handles);
            let mut step = prefixed("quantising", progress);
            let bound = rate::RIG_ERROR_BOUND;
            let near = rate::encode_near_rig(rig, a, report.erms, k, bound, options, &mut step)?;
            precision = Some(near.reason);
            trials = near.trials;
            (near.measured, Coded::Quantised(near.settings))
        }
    };
    Ok(Encoded {
        measured,
        handles,
        coded,
        precision,
        trials,
        loops,
        fit: Some(report),
    })
}
