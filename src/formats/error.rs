//! Errors of the readers and writers: every one names the file and the problem.

use std::path::{Path, PathBuf};

use crate::animation::AnimationError;

/// An error while reading or writing a file; it always names the file.
#[derive(Debug, thiserror::Error)]
pub enum FormatError {
    /// The operating system refused (missing file, permissions, ...).
    #[error("{}: {}", path.display(), describe(error))]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error (in the message: not also a `source()`, so it is said once).
        error: std::io::Error,
    },
    /// The file's content is invalid.
    #[error("{}: {problem}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        problem: Problem,
    },
    /// The rest mesh and the frames do not fit together.
    #[error("{} with {}: {problem}", frames.display(), rest.display())]
    Inconsistent {
        /// The rest mesh file.
        rest: PathBuf,
        /// The frames file or sequence.
        frames: PathBuf,
        /// What does not fit.
        problem: AnimationError,
    },
}

/// A [`ReadOptions`](super::ReadOptions) field, as errors and notes name it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum ReadOption {
    /// [`ReadOptions::animation`](super::ReadOptions::animation).
    Animation,
    /// [`ReadOptions::object`](super::ReadOptions::object).
    Object,
    /// [`ReadOptions::up`](super::ReadOptions::up).
    Up,
    /// [`ReadOptions::mdd_rest_frame`](super::ReadOptions::mdd_rest_frame).
    MddRestFrame,
}

impl ReadOption {
    /// The field's path: `ReadOptions::animation`.
    pub fn field(self) -> &'static str {
        match self {
            ReadOption::Animation => "ReadOptions::animation",
            ReadOption::Object => "ReadOptions::object",
            ReadOption::Up => "ReadOptions::up",
            ReadOption::MddRestFrame => "ReadOptions::mdd_rest_frame",
        }
    }
}

impl std::fmt::Display for ReadOption {
    /// The option's name in words: `animation`, `object`, `up axis`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ReadOption::Animation => "animation",
            ReadOption::Object => "object",
            ReadOption::Up => "up axis",
            ReadOption::MddRestFrame => "MDD rest frame",
        })
    }
}

/// Something a reader noticed, worth telling the user (not an error): its text, and what a
/// read option would do about it.
#[derive(Clone, Debug, PartialEq)]
pub struct ReadNote {
    text: String,
    hint: Option<Hint>,
}

/// What a read option would do about a [`ReadNote`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum Hint {
    /// The note lists what the file offers; the option reads one of them by name.
    PicksOne(ReadOption),
    /// The option, as given, changes nothing.
    ChangesNothing(ReadOption),
    /// The option ([`super::MddRestFrame::Skip`]) leaves the rest frame out.
    SkipsRestFrame(ReadOption),
}

impl ReadNote {
    /// A note with nothing to add.
    pub fn new(text: impl Into<String>) -> ReadNote {
        ReadNote {
            text: text.into(),
            hint: None,
        }
    }

    /// A note with what a read option would do.
    pub fn with_hint(text: impl Into<String>, hint: Hint) -> ReadNote {
        ReadNote {
            text: text.into(),
            hint: Some(hint),
        }
    }

    /// The note without its hint.
    pub fn text(&self) -> &str {
        &self.text
    }

    /// What a read option would do.
    pub fn hint(&self) -> Option<Hint> {
        self.hint
    }
}

impl From<String> for ReadNote {
    fn from(text: String) -> ReadNote {
        ReadNote::new(text)
    }
}

impl std::fmt::Display for ReadNote {
    /// The text, then the hint in library terms (`...; ReadOptions::object reads one`).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.text)?;
        match self.hint {
            None => Ok(()),
            Some(Hint::PicksOne(o)) => write!(f, "; {} reads one", o.field()),
            Some(Hint::ChangesNothing(o)) => write!(f, "; {} changes nothing", o.field()),
            Some(Hint::SkipsRestFrame(o)) => write!(f, "; {} skips the rest frame", o.field()),
        }
    }
}

/// What is wrong with a file's content.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Problem {
    /// Shorter than its fixed header.
    #[error("truncated {what}: needs {expected} bytes, the file has {actual}")]
    Truncated {
        /// What was cut off.
        what: &'static str,
        /// Bytes needed.
        expected: u64,
        /// Bytes present.
        actual: u64,
    },
    /// File size does not match what the header declares.
    #[error(
        "{} file: the header declares {expected} bytes ({layout}) but the file has {actual}",
        if (*actual as u128) < *expected { "truncated" } else { "oversized" }
    )]
    SizeMismatch {
        /// Size implied by the header (two 31-bit counts can claim more than 2^64 bytes).
        expected: u128,
        /// Actual size.
        actual: u64,
        /// How the expected size was computed.
        layout: String,
    },
    /// The signature bytes are wrong.
    #[error("not a {format} file (bad signature)")]
    BadSignature {
        /// Format name.
        format: &'static str,
    },
    /// Unknown format version.
    #[error("unsupported {format} version {version}")]
    UnsupportedVersion {
        /// Format name.
        format: &'static str,
        /// The version found.
        version: i64,
    },
    /// A count in the header is negative or too large.
    #[error("invalid {field} {value} in the header")]
    BadCount {
        /// Header field.
        field: &'static str,
        /// Its value.
        value: i64,
    },
    /// Nothing to read.
    #[error("no {what}")]
    Empty {
        /// What is missing.
        what: &'static str,
    },
    /// Start frame, sample rate or frame times are NaN or infinite.
    #[error("non-finite frame timing in the header")]
    BadTiming,
    /// A NaN or infinite coordinate in a cache.
    #[error("non-finite coordinate at frame {frame}, vertex {vertex}")]
    NonFinite {
        /// Frame (0-based).
        frame: usize,
        /// Vertex (0-based).
        vertex: usize,
    },
    /// A NaN or infinite coordinate in an OBJ file.
    #[error("line {line}: non-finite coordinate")]
    NonFiniteAt {
        /// Line number (1-based).
        line: usize,
    },
    /// A syntax error in a text format.
    #[error("line {line}: {message}")]
    Parse {
        /// Line number (1-based).
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A face corner outside the vertex list.
    #[error("line {line}: face index {index} is out of range (the file has {vertices} vertices)")]
    FaceIndex {
        /// Line number (1-based).
        line: usize,
        /// The index as written.
        index: i64,
        /// Vertices in the file.
        vertices: usize,
    },
    /// A frame of a sequence has another vertex count than the first one.
    #[error("has {found} vertices, but {} has {expected}", reference.display())]
    VertexCount {
        /// Vertices in the first frame.
        expected: usize,
        /// Vertices in this frame.
        found: usize,
        /// The first frame's file.
        reference: PathBuf,
    },
    /// A sequence file name without digits.
    #[error("no frame number in the file name (expected digits before the extension)")]
    NoFrameNumber,
    /// Two sequence files with one frame number.
    #[error("frame number {number} is also taken by {}", other.display())]
    DuplicateFrame {
        /// The shared number.
        number: i64,
        /// The other file.
        other: PathBuf,
    },
    /// A malformed glob.
    #[error("bad pattern: {message}")]
    Pattern {
        /// Why.
        message: String,
    },
    /// Neither a known extension nor a sequence.
    #[error("unknown format: {hint}")]
    UnknownFormat {
        /// What would be accepted.
        hint: &'static str,
    },
    /// A clip folder without frames.
    #[error(
        "clip folder without frames: expected frames.pc2, frames.mdd or a frames/ folder of OBJ files"
    )]
    NoFrames,
    /// A container's structure is broken (an offset outside the file, a count too large for
    /// the bytes that follow, a block of the wrong kind).
    #[error("malformed {format} file: {detail}")]
    Malformed {
        /// Format name.
        format: &'static str,
        /// What is wrong, with the offset or name where it is.
        detail: String,
    },
    /// A read option given for a file it does not apply to.
    #[error("the {option} option ({}) {detail}", option.field())]
    OptionNotApplicable {
        /// The option.
        option: ReadOption,
        /// What it does, and why not here.
        detail: String,
    },
    /// Valid, but holding something this reader does not take.
    #[error("{format}: {detail}")]
    Unsupported {
        /// Format name.
        format: &'static str,
        /// What was found, and what would be read instead.
        detail: String,
    },
    /// More than a header field can hold.
    #[error("too large for the format: {what} = {value}")]
    TooLarge {
        /// Field.
        what: &'static str,
        /// Value.
        value: usize,
    },
}

/// An i/o error in plain words: "not found" rather than "No such file or directory (os error
/// 2)".
pub(crate) fn describe(e: &std::io::Error) -> String {
    match e.kind() {
        std::io::ErrorKind::NotFound => "not found".into(),
        std::io::ErrorKind::PermissionDenied => "permission denied".into(),
        _ => e.to_string(),
    }
}

pub(crate) fn io_err(path: &Path, source: std::io::Error) -> FormatError {
    FormatError::Io {
        path: path.to_path_buf(),
        error: source,
    }
}

pub(crate) fn invalid(path: &Path, problem: Problem) -> FormatError {
    FormatError::Invalid {
        path: path.to_path_buf(),
        problem,
    }
}

/// A header count as u64, refusing negative values.
pub(crate) fn count(path: &Path, field: &'static str, value: i64) -> Result<u64, FormatError> {
    u64::try_from(value).map_err(|_| invalid(path, Problem::BadCount { field, value }))
}

/// A count as the i32 a header field holds.
pub(crate) fn header_count(
    path: &Path,
    what: &'static str,
    value: usize,
) -> Result<i32, FormatError> {
    i32::try_from(value).map_err(|_| invalid(path, Problem::TooLarge { what, value }))
}
