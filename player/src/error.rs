//! The player's errors: what was wrong with the stream, and where ([`DecodeError`]), or with
//! the caller's request ([`UsageError`], inside [`DecodeError::Usage`]).

use std::sync::Arc;

/// An error reading a `.fsk` stream; offsets are bytes from the start of the file. Every
/// variant but [`DecodeError::Usage`] is the file's (or its reader's); `Usage` is the
/// caller's. A decoder reports its error again on every call after it (a clone).
#[derive(Debug, Clone, thiserror::Error)]
#[non_exhaustive]
pub enum DecodeError {
    /// The reader failed.
    #[error("i/o error at offset {offset}: {error}")]
    Io {
        /// Where.
        offset: u64,
        /// The underlying error (in the message: not also a `source()`, so it is said once);
        /// shared, so that the error can be reported again.
        error: Arc<std::io::Error>,
    },
    /// The stream ended early.
    #[error("truncated: the stream ends at offset {offset}, inside {what}")]
    Truncated {
        /// Where the data ended.
        offset: u64,
        /// What was being read.
        what: String,
    },
    /// Not a flatskin file.
    #[error("not a flatskin file (bad signature)")]
    NotFlatskin,
    /// A major version this decoder does not implement.
    #[error(
        "unsupported format version {major}.{minor} (this decoder reads {}.x)",
        crate::header::MAJOR
    )]
    UnsupportedVersion {
        /// Major version.
        major: u16,
        /// Minor version.
        minor: u16,
    },
    /// CRC mismatch.
    #[error("CRC mismatch in chunk {chunk} at offset {offset}: the file is corrupt")]
    Crc {
        /// Chunk type.
        chunk: String,
        /// Chunk offset.
        offset: u64,
    },
    /// An unknown critical chunk.
    #[error("unknown critical chunk {chunk} at offset {offset} (written by a newer encoder?)")]
    UnknownCritical {
        /// Chunk type.
        chunk: String,
        /// Chunk offset.
        offset: u64,
    },
    /// A value beyond the format's or the caller's limits, refused before allocating.
    #[error("{field} = {value} exceeds the limit {limit}")]
    Limit {
        /// Field.
        field: &'static str,
        /// Value.
        value: u64,
        /// Limit.
        limit: u64,
    },
    /// A chunk whose content breaks a rule of `format-spec.md`.
    #[error("malformed chunk {chunk} at offset {offset}: {reason}")]
    Malformed {
        /// Chunk type.
        chunk: String,
        /// Chunk offset.
        offset: u64,
        /// What is wrong.
        reason: String,
    },
    /// The caller's request, not the file, is wrong.
    #[error(transparent)]
    Usage(#[from] UsageError),
}

/// A caller's request that cannot be served (the file may be fine).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum UsageError {
    /// A caller's buffer of the wrong length (a programming error, reported, never a panic).
    #[error("buffer of {found} {what}, expected {expected}")]
    BufferLength {
        /// What the buffer holds.
        what: &'static str,
        /// Length needed.
        expected: usize,
        /// Length given.
        found: usize,
    },
    /// A seek that cannot be served: the frame is past the end, or the file has no usable
    /// index and cannot be scanned.
    #[error("cannot seek to frame {frame}: {reason}")]
    Seek {
        /// The frame asked for.
        frame: usize,
        /// Why not.
        reason: String,
    },
}

impl DecodeError {
    /// A malformed-chunk error.
    pub(crate) fn malformed(chunk: &[u8; 4], offset: u64, reason: impl Into<String>) -> Self {
        DecodeError::Malformed {
            chunk: crate::chunk::name(chunk),
            offset,
            reason: reason.into(),
        }
    }

    /// True for the caller's mistake ([`DecodeError::Usage`]), not the file's.
    pub fn is_usage(&self) -> bool {
        matches!(self, DecodeError::Usage(_))
    }

    /// True for an error that only says the stream stopped early (more bytes may still come).
    pub fn is_truncation(&self) -> bool {
        matches!(self, DecodeError::Truncated { .. })
    }
}
