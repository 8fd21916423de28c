//! flatskin: mesh-animation compression by Linear Blend Skinning.
//!
//! A vertex animation ([`Animation`]: N vertices with fixed topology over P frames) becomes a
//! [`Rig`]: h handles, per-vertex weights and one affine 3x4 matrix per handle per frame, so
//! that `v_ip = sum_j w_ij T_jp [r_i; 1]` ([`skinning::skin`]).
//!
//! Data flows one way through the modules: [`formats`] (PC2, MDD, OBJ and OBJ sequences,
//! Alembic, USD, glTF; frames in memory or read through a map of the file, [`mapped`]) ->
//! [`Animation`] -> [`mod@fit`] -> [`Rig`] -> [`mod@quantise`] -> [`coded`] (the rig as
//! stored) -> [`container`] (writes the `.fsk` bitstream of `format-spec.md`) -> the player ([`player`], the crate
//! `flatskin-player`: container reading, the streaming [`Decoder`] and the one [`skinning`]
//! routine), with [`metrics`] measuring the result. The player depends on nothing here; the
//! encoder writes with the player's types. [`rate`] measures encodings by decoding them and
//! chooses settings for a target; [`pipeline`] is the one encode entry point (the CLI's
//! defaults); the rate-distortion sweep is the `flatskin-rd` crate;
//! [`export`] writes a `.fsk` rig as a skinned glTF 2.0 mesh for engines.
#![warn(missing_docs)]
// Index loops read like the equations in numeric code.
#![allow(clippy::needless_range_loop)]

pub mod animation;
pub mod coded;
pub mod container;
pub mod export;
pub mod fit;
pub mod formats;
pub mod mapped;
pub mod metrics;
pub mod pipeline;
pub mod positions;
pub mod progress;
pub mod quantise;
pub mod rate;
pub mod report;
pub mod rig;
pub mod topology;

/// The player crate, `flatskin-player`: everything playback needs, re-exported.
pub use flatskin_player as player;
/// The one skinning routine (from the player).
pub use flatskin_player::skinning;

pub use animation::{Aabb, Animation, AnimationError, Cache, Mesh, Timing, UpAxis};
pub use container::{EncodeError, EncodeOptions, encode};
pub use fit::{FitError, FitParams, fit};
pub use flatskin_player::{DecodeError, Decoder, Limits, StreamDecoder};
pub use formats::{FormatError, Input, ReadOptions, load_animation};
pub use metrics::{ErrorReport, bpfv, bpfv_his, compare};
pub use pipeline::{EncodeSettings, Encoded, Strategy};
pub use progress::{Note, Progress};
pub use quantise::{Quantisation, QuantiseError, quantise};
pub use rig::{Influences, Rig, RigError, Transform};
