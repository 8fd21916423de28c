//! flatskin-player: plays `.fsk` mesh animations (Linear Blend Skinning rigs: `v_ip = sum_j
//! w_ij T_jp [r_i; 1]`) anywhere: a game engine, a browser (wasm32), a DCC plug-in. It holds
//! only what playback needs: container reading, the streaming decoder and the one skinning
//! routine, with no encoder, no C code, and threads only with the `parallel` feature. Its C
//! ABI (engines, and the `.wasm` build) is the crate `flatskin-capi` (`capi/`).
//!
//! The modules follow the format (`format-spec.md`, normative):
//!
//! - [`asset`]: what a file carries besides the rig (1.4): tracks, meshes, face-varying
//!   attributes, materials and images;
//! - [`header`]: signature, version rule, `HEAD`, the format's limits;
//! - `chunk`: chunk framing and CRCs, pushed or pulled;
//! - `stream`: compressed payloads and integer streams; `varint`: their integers;
//! - `coding`: one module per payload coding (rest, weights, matrices, triangles), each
//!   decoder beside its encoder, so the encoder writes with these types (these four are
//!   public only with the `encoder` feature, which the `flatskin` encoder enables);
//! - [`decoder`]: [`StreamDecoder`] (push: bytes in pieces of any size) and [`Decoder`] (pull,
//!   with seeking), the rig in the file's own layout for GPU skinning;
//! - [`skinning`]: the one skinning routine, bit-exact across CPUs and wasm;
//!
//! ```no_run
//! # fn main() -> Result<(), flatskin_player::DecodeError> {
//! let file = std::io::BufReader::new(std::fs::File::open("clip.fsk").unwrap());
//! let mut decoder = flatskin_player::Decoder::new(file)?;     // header + rig
//! let mut positions = vec![[0f32; 3]; decoder.header().vertices()];
//! while let Some(p) = decoder.next_frame(&mut positions)? {
//!     // frame p is in `positions` as soon as its group's bytes have been read
//! }
//! # Ok(()) }
//! ```
//!
//! A GPU skins with the rig as stored: upload [`Decoder::rest`], [`Decoder::weights`] (K
//! (handle, weight) slots per vertex, or dense) once, and each frame's h matrices from
//! [`Decoder::next_matrices`]; the vertex shader computes, for vertex i,
//!
//! ```text
//! mat3x4 B = sum over slots s of w[i][s] * T[handle[i][s]];   // 12 multiply-adds per slot
//! position = B * vec4(rest[i], 1.0);                          // rows of B dotted with (r, 1)
//! ```
//!
//! which is the CPU's formula up to the fused multiply-adds and summation order of GPUs (see
//! `format-spec.md`, section 6, for the conformance tolerance).
#![warn(missing_docs)]
// Index loops read like the equations in numeric code.
#![allow(clippy::needless_range_loop)]

pub mod asset;
pub mod decoder;
pub mod error;
pub mod header;
pub mod skinning;

// The encoder's side of the format: public only with the `encoder` feature (the `flatskin`
// crate writes with these types); without it their encoders are unused.
#[cfg(feature = "encoder")]
pub mod chunk;
#[cfg(not(feature = "encoder"))]
#[allow(dead_code)]
mod chunk;
#[cfg(feature = "encoder")]
pub mod coding;
#[cfg(not(feature = "encoder"))]
#[allow(dead_code)]
mod coding;
#[cfg(feature = "encoder")]
pub mod stream;
#[cfg(not(feature = "encoder"))]
#[allow(dead_code)]
mod stream;
#[cfg(feature = "encoder")]
pub mod varint;
#[cfg(not(feature = "encoder"))]
#[allow(dead_code)]
mod varint;

pub use asset::{Asset, Attribute, AttributeKind, Image, ImageData, Parts, Track, TrackTiming};
pub use coding::CodingError;
pub use decoder::{Decoder, DecoderOptions, IndexEntry, Limits, Next, StreamDecoder, WeightLayout};
pub use error::{DecodeError, UsageError};
pub use header::{Codings, Header, HeaderTiming, MatrixCoding, RestCoding, WeightCoding};
pub use skinning::{Affine, CpuWeights, IDENTITY, Weights, skin};
