//! flatskin: mesh-animation compression by Linear Blend Skinning.
//!
//! A vertex animation ([`Animation`]: N vertices with fixed topology over P frames) becomes a
//! [`Rig`]: h handles, per-vertex weights and one affine 3x4 matrix per handle per frame, so
//! that `v_ip = sum_j w_ij T_jp [r_i; 1]` ([`skinning::skin`]).
//!
//! Data flows one way through the modules: [`formats`] (PC2, MDD, OBJ and OBJ sequences) ->
//! [`Animation`] -> [`mod@fit`] -> [`Rig`] -> [`mod@quantise`] -> [`container`] (the `.fsk` bitstream, see
//! `format-spec.md`) -> [`decoder`] -> [`skinning`], with [`metrics`] measuring the result.
//! The decoder depends on the container and the skinning only, never on the fit. [`rate`]
//! measures encodings by decoding them and chooses settings for a target; [`rd`] is the
//! rate-distortion sweep with its baselines.
#![warn(missing_docs)]
// Index loops read like the equations in numeric code.
#![allow(clippy::needless_range_loop)]

pub mod animation;
pub mod container;
pub mod decoder;
pub mod fit;
pub mod formats;
pub mod metrics;
pub mod quantise;
pub mod rate;
pub mod rd;
pub mod rig;
pub mod skinning;
pub mod topology;

pub use animation::{Aabb, Animation, AnimationError, Cache, Mesh, Timing};
pub use container::{ContainerError, EncodeOptions, encode};
pub use decoder::Decoder;
pub use fit::{FitError, FitParams, fit};
pub use formats::{FormatError, Input, ReadOptions, load_animation};
pub use metrics::{ErrorReport, bpfv, bpfv_his, compare};
pub use quantise::{Quantisation, QuantiseError, quantise};
pub use rig::{Rig, RigError};
