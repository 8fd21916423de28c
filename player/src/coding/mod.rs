//! The payload codings (`format-spec.md`, sections 4 and 4.1), one module per part of the rig,
//! each with its encoder beside its decoder: the decoder reads these types and the encoder
//! writes them, so the bitstream has one definition.
//!
//! The quantised types keep their fields private behind checking constructors: a value that
//! exists is one a decoder accepts.

pub mod fixed;
pub mod matrices;
pub mod positions;
pub mod range;
pub mod rans;
pub mod rest;
pub mod segments;
pub mod triangles;
pub mod weights;

/// Why quantised rig data cannot be written: a value a decoder would refuse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{what}: {problem}")]
pub struct CodingError {
    /// Which data.
    pub what: &'static str,
    /// What is wrong with it.
    pub problem: String,
}

pub(crate) fn invalid(what: &'static str, problem: impl Into<String>) -> CodingError {
    CodingError {
        what,
        problem: problem.into(),
    }
}
