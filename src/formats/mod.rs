//! Input and output formats: OBJ meshes, OBJ sequences, Point Cache 2 and MDD; Alembic,
//! glTF 2.0 and text USD in.
//!
//! Readers know no solver: they turn files into a [`Mesh`], a [`Cache`] or a whole
//! [`Animation`], checking sizes against headers before allocating, and every error names the
//! file and the problem.

pub mod alembic;
pub mod gltf;
pub(crate) mod gltf_bytes;
pub mod mdd;
pub mod obj;
mod ogawa;
pub mod pc2;
pub mod sequence;
pub mod usd;
mod writer;

use std::fmt;
use std::path::{Path, PathBuf};

use byteorder::ByteOrder;

use crate::animation::{Animation, AnimationError, Cache, Mesh, Timing};
use crate::mapped::MappedFrames;

pub use alembic::read_alembic;
pub use gltf::read_gltf;
pub use mdd::{read_mdd, write_mdd};
pub use obj::{read_obj, write_obj};
pub use pc2::{read_pc2, write_pc2};
pub use sequence::{read_sequence, write_sequence};
pub use usd::read_usd;
pub use writer::CacheWriter;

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

/// A [`ReadOptions`] field, as errors and notes name it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum ReadOption {
    /// [`ReadOptions::animation`].
    Animation,
    /// [`ReadOptions::object`].
    Object,
    /// [`ReadOptions::up`].
    Up,
}

impl ReadOption {
    /// The field's path: `ReadOptions::animation`.
    pub fn field(self) -> &'static str {
        match self {
            ReadOption::Animation => "ReadOptions::animation",
            ReadOption::Object => "ReadOptions::object",
            ReadOption::Up => "ReadOptions::up",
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
        })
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
fn describe(e: &std::io::Error) -> String {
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

/// Writes a file whole or not at all: the bytes go to a temporary file in the same folder,
/// which is renamed over `path` only once everything is written and flushed to disk. A
/// failure (a full disk, an interrupted run) leaves any earlier file at `path` untouched and
/// removes the temporary file. Errors name `path`.
pub fn write_file<T>(
    path: &Path,
    write: impl FnOnce(&mut std::io::BufWriter<std::fs::File>) -> std::io::Result<T>,
) -> Result<T, FormatError> {
    let mut partial = writer::Partial::create(path)?;
    let value = write(partial.file()).map_err(|e| io_err(path, e))?;
    partial.commit().map_err(|e| io_err(path, e))?;
    Ok(value)
}

/// Writes a whole cache in the format `kind` through a [`CacheWriter`].
pub(crate) fn write_frames(
    kind: CacheKind,
    path: &Path,
    cache: &Cache,
    triangles: &[[u32; 3]],
) -> Result<Vec<PathBuf>, FormatError> {
    let mut w = CacheWriter::of_kind(
        kind,
        path,
        cache.vertices,
        cache.frames(),
        &cache.timing,
        triangles,
    )?;
    for p in 0..cache.frames() {
        w.write_frame(cache.frame(p))?;
    }
    w.finish()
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

/// Reads `count` packed xyz f32 triples in byte order `B`, a chunk at a time, so the file is
/// never held twice in memory. The caller has checked `count` against the file size.
pub(crate) fn read_positions<B: ByteOrder>(
    path: &Path,
    reader: &mut impl std::io::Read,
    count: usize,
) -> Result<Vec<[f32; 3]>, FormatError> {
    let mut out = vec![[0f32; 3]; count];
    read_positions_into::<B>(path, reader, &mut out)?;
    Ok(out)
}

/// Fills `out` with packed xyz f32 triples in byte order `B`, a chunk at a time.
pub(crate) fn read_positions_into<B: ByteOrder>(
    path: &Path,
    reader: &mut impl std::io::Read,
    out: &mut [[f32; 3]],
) -> Result<(), FormatError> {
    const CHUNK: usize = 1 << 16; // positions per read
    let mut buf = vec![0u8; 12 * CHUNK.min(out.len())];
    for part in out.chunks_mut(CHUNK) {
        let bytes = &mut buf[..12 * part.len()];
        reader.read_exact(bytes).map_err(|e| io_err(path, e))?;
        for (v, c) in part.iter_mut().zip(bytes.chunks_exact(12)) {
            *v = [
                B::read_f32(&c[0..4]),
                B::read_f32(&c[4..8]),
                B::read_f32(&c[8..12]),
            ];
        }
    }
    Ok(())
}

/// A spool for `count` positions in `dir` (see [`MappedFrames::spool`]); errors name the
/// folder and say what it was for.
pub(crate) fn spool(count: usize, dir: &Path) -> Result<MappedFrames, FormatError> {
    MappedFrames::spool(count, dir).map_err(|e| {
        io_err(
            dir,
            std::io::Error::other(format!(
                "cannot keep {} MiB of frames in a temporary file here ({}); set TMPDIR to a \
                 folder with room",
                (12 * count as u64) >> 20,
                describe(&e)
            )),
        )
    })
}

pub(crate) fn check_finite(path: &Path, cache: &Cache) -> Result<(), FormatError> {
    match cache.first_non_finite() {
        Some((frame, vertex)) => Err(invalid(path, Problem::NonFinite { frame, vertex })),
        None => Ok(()),
    }
}

/// What to do with the extra rest block some MDD files carry.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum MddRestFrame {
    /// Keep it as frame 0 (nothing is lost; the default).
    #[default]
    Keep,
    /// Drop it.
    Skip,
}

/// Which axis points up in a file's coordinates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UpAxis {
    /// Y up (Alembic, glTF, Maya, most engines).
    Y,
    /// Z up (Blender, 3ds Max, Unreal).
    Z,
}

impl UpAxis {
    /// The proper rotation taking coordinates with `self` up to coordinates with `to` up
    /// (Y to Z: `(x, y, z) -> (x, -z, y)`; Z to Y: `(x, y, z) -> (x, z, -y)`), a turn of 90
    /// degrees about X that keeps handedness and face orientation (unlike swapping Y and Z).
    pub fn rotate(self, to: UpAxis, v: [f32; 3]) -> [f32; 3] {
        match (self, to) {
            (UpAxis::Y, UpAxis::Z) => [v[0], -v[2], v[1]],
            (UpAxis::Z, UpAxis::Y) => [v[0], v[2], -v[1]],
            _ => v,
        }
    }

    fn other(self) -> UpAxis {
        match self {
            UpAxis::Y => UpAxis::Z,
            UpAxis::Z => UpAxis::Y,
        }
    }
}

impl fmt::Display for UpAxis {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            UpAxis::Y => "Y",
            UpAxis::Z => "Z",
        })
    }
}

/// The bytes of one input file: the file itself, read as needed, or a copy in memory (see
/// [`read_cache_bytes`]). Readers take one, so that what they do to untrusted bytes does not
/// depend on where the bytes are.
pub(crate) enum Source {
    /// An open file and its length.
    File(std::fs::File, u64),
    /// Bytes in memory.
    Memory(std::io::Cursor<Vec<u8>>),
}

impl Source {
    /// Opens `path`.
    pub(crate) fn open(path: &Path) -> Result<Source, FormatError> {
        let file = std::fs::File::open(path).map_err(|e| io_err(path, e))?;
        let len = file.metadata().map_err(|e| io_err(path, e))?.len();
        Ok(Source::File(file, len))
    }

    /// The input's length in bytes.
    pub(crate) fn len(&self) -> u64 {
        match self {
            Source::File(_, len) => *len,
            Source::Memory(c) => c.get_ref().len() as u64,
        }
    }

    /// The folder an input's relative references are found in: a file's own, none in memory.
    pub(crate) fn folder<'a>(&self, path: &'a Path) -> Option<&'a Path> {
        match self {
            Source::File(..) => Some(path.parent().unwrap_or(Path::new("."))),
            Source::Memory(_) => None,
        }
    }

    /// All the bytes (read from the start), refusing inputs above `max` bytes first.
    pub(crate) fn into_bytes(
        self,
        path: &Path,
        format: &'static str,
        max: u64,
    ) -> Result<Vec<u8>, FormatError> {
        let len = self.len();
        if len > max {
            return Err(invalid(
                path,
                Problem::Unsupported {
                    format,
                    detail: format!("a file of {len} bytes (at most {max} are read)"),
                },
            ));
        }
        match self {
            Source::File(mut file, _) => {
                use std::io::Read;
                let mut bytes = Vec::with_capacity(len as usize);
                file.read_to_end(&mut bytes).map_err(|e| io_err(path, e))?;
                Ok(bytes)
            }
            Source::Memory(c) => Ok(c.into_inner()),
        }
    }
}

impl std::io::Read for Source {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        match self {
            Source::File(f, _) => f.read(buf),
            Source::Memory(c) => c.read(buf),
        }
    }
}

impl std::io::Seek for Source {
    fn seek(&mut self, pos: std::io::SeekFrom) -> std::io::Result<u64> {
        match self {
            Source::File(f, _) => f.seek(pos),
            Source::Memory(c) => c.seek(pos),
        }
    }
}

/// Options for reading inputs.
#[derive(Clone, Debug, Default)]
pub struct ReadOptions {
    /// MDD extra rest block handling.
    pub mdd_rest_frame: MddRestFrame,
    /// Swap Y and Z of every frame position (a mirror: for files an old exporter wrote with
    /// the two swapped; to change the up axis use [`ReadOptions::up`]).
    pub swap_yz: bool,
    /// The up axis wanted: positions are rotated into it from the axis the file declares
    /// (Alembic and glTF: Y; USD: its stage's `upAxis`), or, for formats that declare none
    /// (PC2, MDD, OBJ), from the other axis. `None` keeps the coordinates as stored.
    pub up: Option<UpAxis>,
    /// The object to read from a file holding several meshes (Alembic, USD, glTF): its name
    /// or its path; `None` reads the one with the most vertices.
    pub object: Option<String>,
    /// The glTF animation to play: its name or index, or `all` for every one at once;
    /// `None` plays the first.
    pub animation: Option<String>,
    /// Where [`load_animation`] keeps the frames.
    pub frames: FrameStorage,
}

/// Where [`load_animation`] keeps an animation's frames.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum FrameStorage {
    /// Read into memory (the default).
    #[default]
    Memory,
    /// Read through a memory map ([`crate::mapped`]), for clips larger than memory: a PC2
    /// file's own bytes, or (MDD, or axes turned by [`ReadOptions::up`] or
    /// [`ReadOptions::swap_yz`]) a converted copy in a temporary file in `spool_dir`. The
    /// other formats are read into memory, with a note saying so.
    Mapped {
        /// The folder for temporary copies (the frames' size in bytes may be needed there).
        spool_dir: PathBuf,
    },
}

/// The kind of a frames file or sequence, from its name.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CacheKind {
    /// Point Cache 2.
    Pc2,
    /// MDD.
    Mdd,
    /// OBJ sequence (folder, glob or printf pattern).
    ObjSequence,
    /// Alembic (`.abc`, Ogawa): a mesh with its faces and every sample.
    Alembic,
    /// glTF 2.0 (`.gltf`, `.glb`): a mesh evaluated at its first animation's keys.
    Gltf,
    /// USD (`.usd`, `.usda`, `.usdc`): a mesh's points samples, text or binary layers.
    Usd,
}

fn lowercase_extension(path: &Path) -> Option<String> {
    path.extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
}

impl CacheKind {
    /// Classifies a path: `.pc2`, `.mdd`, else a folder or a glob / printf pattern is an OBJ
    /// sequence. An existing single `.obj` file is not a cache.
    pub fn of(path: &Path) -> Result<CacheKind, FormatError> {
        let s = path.to_string_lossy();
        match CacheKind::of_file_name(path) {
            Some(kind) => Ok(kind),
            _ if path.is_dir() || sequence::is_printf_pattern(&s) || sequence::is_glob(&s) => {
                Ok(CacheKind::ObjSequence)
            }
            _ if !path.exists() => Err(io_err(
                path,
                std::io::Error::new(std::io::ErrorKind::NotFound, "not found"),
            )),
            _ => Err(invalid(
                path,
                Problem::UnknownFormat {
                    hint: "expected a .pc2, .mdd, .abc, .gltf, .glb, .usd, .usda or .usdc file, or an OBJ sequence (a folder, a glob or a %d pattern)",
                },
            )),
        }
    }

    /// The kind a single file's name says (its extension), without looking at the disk.
    fn of_file_name(path: &Path) -> Option<CacheKind> {
        match lowercase_extension(path).as_deref()? {
            "pc2" => Some(CacheKind::Pc2),
            "mdd" => Some(CacheKind::Mdd),
            "abc" => Some(CacheKind::Alembic),
            "gltf" | "glb" => Some(CacheKind::Gltf),
            "usd" | "usda" | "usdc" | "usdz" => Some(CacheKind::Usd),
            _ => None,
        }
    }

    /// Classifies an output path: `.pc2`, `.mdd`, a `%d` pattern, or a folder (existing, ending
    /// in `/`, or without an extension) for an OBJ sequence.
    pub fn of_output(path: &Path) -> Result<CacheKind, FormatError> {
        let s = path.to_string_lossy();
        let ext = lowercase_extension(path);
        match ext.as_deref() {
            Some("pc2") => Ok(CacheKind::Pc2),
            Some("mdd") => Ok(CacheKind::Mdd),
            _ if sequence::is_printf_pattern(&s)
                || path.is_dir()
                || s.ends_with('/')
                || ext.is_none() =>
            {
                Ok(CacheKind::ObjSequence)
            }
            _ => Err(invalid(
                path,
                Problem::UnknownFormat {
                    hint: "write .pc2, .mdd, an OBJ sequence pattern with %d (frame_%04d.obj) or a folder",
                },
            )),
        }
    }
}

/// A cache read from a file, with what the reader noticed.
#[derive(Clone, Debug)]
pub struct LoadedCache {
    /// The frames.
    pub cache: Cache,
    /// For an OBJ sequence, the first frame as a mesh (its faces are the topology).
    pub first_mesh: Option<Mesh>,
    /// Things worth telling the user (gaps, an MDD rest block), not errors.
    pub notes: Vec<String>,
    /// The up axis the file declares, if its format has one.
    pub up: Option<UpAxis>,
    /// Tracks, meshes, attributes, materials and images, from formats that carry them.
    pub asset: crate::player::Asset,
    /// The skin a glTF file's meshes use, when they use one.
    pub skin: Option<gltf::SkinSummary>,
}

/// A mesh a scene file (Alembic, USD, glTF) offers, for [`choose_mesh`].
pub(crate) struct SceneMesh {
    /// How messages name it (its path in the file).
    pub label: String,
    /// Other names `--object` may give for it (its plain name).
    pub aliases: Vec<String>,
    /// Its vertex count.
    pub vertices: u64,
}

/// The mesh `object` names (its label or an alias), else the one with the most vertices, and a
/// note listing the others when there are several. `meshes` must not be empty.
pub(crate) fn choose_mesh(
    path: &Path,
    format: &'static str,
    meshes: &[SceneMesh],
    object: Option<&str>,
) -> Result<(usize, Vec<String>), FormatError> {
    let list = || {
        meshes
            .iter()
            .map(|m| format!("{} ({} vertices)", m.label, m.vertices))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let chosen = match object {
        Some(name) => meshes
            .iter()
            .position(|m| {
                m.label == name
                    || m.label.trim_start_matches('/') == name
                    || m.aliases.iter().any(|a| a == name)
            })
            .ok_or_else(|| {
                invalid(
                    path,
                    Problem::Unsupported {
                        format,
                        detail: format!("no mesh named {name:?}; the file has {}", list()),
                    },
                )
            })?,
        None => (0..meshes.len())
            .max_by_key(|&i| meshes[i].vertices)
            .ok_or_else(|| {
                invalid(
                    path,
                    Problem::Unsupported {
                        format,
                        detail: "no mesh".into(),
                    },
                )
            })?,
    };
    let mut notes = Vec::new();
    if meshes.len() > 1 {
        notes.push(format!(
            "{}: read {} ({} vertices){}; its meshes: {} (pick one with --object)",
            path.display(),
            meshes[chosen].label,
            meshes[chosen].vertices,
            if object.is_none() {
                ", the largest"
            } else {
                ""
            },
            list()
        ));
    }
    Ok((chosen, notes))
}

/// The triangles of polygons stored as corner counts and one list of vertex indices (Alembic,
/// USD): each polygon's corners reversed when `reverse` (a clockwise writer), then fanned from
/// its first corner, as an OBJ of that polygon would be. Polygons of fewer than 3 corners give
/// none. The error says what is wrong (the caller names the file and the mesh).
pub(crate) fn fan_polygons(
    counts: impl IntoIterator<Item = i64>,
    indices: &[i64],
    vertices: u64,
    reverse: bool,
) -> Result<Vec<[u32; 3]>, String> {
    let mut triangles = Vec::new();
    let mut at = 0usize;
    for c in counts {
        let c = usize::try_from(c).map_err(|_| format!("a face with {c} corners"))?;
        let face = at
            .checked_add(c)
            .and_then(|end| indices.get(at..end))
            .ok_or("face counts add up to more than the face indices")?;
        at += c;
        let mut face: Vec<u32> = face
            .iter()
            .map(|&i| {
                u32::try_from(i)
                    .ok()
                    .filter(|&i| (i as u64) < vertices)
                    .ok_or_else(|| format!("face index {i} outside its {vertices} vertices"))
            })
            .collect::<Result<_, _>>()?;
        if reverse {
            face.reverse();
        }
        for k in 1..c.saturating_sub(1) {
            triangles.push([face[0], face[k], face[k + 1]]);
        }
    }
    Ok(triangles)
}

/// Asset data (attributes, face ids, materials) of `path` that does not hold together.
fn malformed_asset(path: &Path, format: &'static str, detail: String) -> FormatError {
    invalid(path, Problem::Malformed { format, detail })
}

/// The notes of a scene file read as the meshes that move (`moving`, by path) with the still
/// ones left out (`still`).
pub(crate) fn moving_meshes_notes(path: &Path, moving: &[String], still: &[String]) -> Vec<String> {
    let mut notes = vec![format!(
        "{}: read {} meshes that move as one asset: {} (--object NAME reads one)",
        path.display(),
        moving.len(),
        moving.join(", ")
    )];
    if !still.is_empty() {
        notes.push(format!(
            "{}: left out {} that no sample moves: {}",
            path.display(),
            if still.len() == 1 { "a mesh" } else { "meshes" },
            still.join(", ")
        ));
    }
    notes
}

/// For every triangle of [`fan_polygons`]`(counts, .., reverse)`, its polygon and the
/// positions of its three corners in the file's face-varying order (the order of the face
/// indices): what face-varying data (UVs, normals) and per-face data index.
pub(crate) fn fan_corners(counts: &[i64], reverse: bool) -> Vec<(usize, [usize; 3])> {
    let mut out = Vec::new();
    let mut at = 0usize;
    for (face, &c) in counts.iter().enumerate() {
        let c = c.max(0) as usize;
        let corner = |k: usize| if reverse { at + c - 1 - k } else { at + k };
        for k in 1..c.saturating_sub(1) {
            out.push((face, [corner(0), corner(k), corner(k + 1)]));
        }
        at += c;
    }
    out
}

/// A face-varying attribute of a scene mesh as read: kind, name, components, values and the
/// value of each of the file's corners (in face-index order).
pub(crate) type SceneAttribute = (
    crate::player::AttributeKind,
    String,
    usize,
    Vec<f32>,
    Vec<u32>,
);

/// The asset of one mesh of a scene file (Alembic, USD): its face-varying attributes at the
/// triangles' corners (`corners` from [`fan_corners`]) and, when `materials` is not empty,
/// the mesh with each triangle's material (`polygon_material`, per polygon: an index into
/// `materials` or `NO_MATERIAL`), the materials document naming them.
pub(crate) fn scene_asset(
    path: &Path,
    mesh: &str,
    attributes: Vec<SceneAttribute>,
    materials: &[String],
    polygon_material: &[u16],
    corners: &[(usize, [usize; 3])],
    frames: usize,
) -> Result<crate::player::Asset, FormatError> {
    use crate::player::{Asset, Attribute, Parts};
    let bad = |detail: String| malformed_asset(path, "scene", format!("mesh {mesh}: {detail}"));
    let mut out = Vec::new();
    for (kind, name, components, values, per_corner) in attributes {
        let at = |k: usize| {
            per_corner
                .get(k)
                .copied()
                .ok_or_else(|| bad(format!("{name} has {} corners", per_corner.len())))
        };
        let indices = corners
            .iter()
            .flat_map(|(_, c)| c.map(at))
            .collect::<Result<Vec<u32>, _>>()?;
        let a = Attribute::new(kind, name, components, values, indices)
            .map_err(|e| bad(e.to_string()))?;
        out.push(a);
    }
    let (parts, document) = if materials.is_empty() {
        (None, None)
    } else {
        let face_material = corners
            .iter()
            .map(|(p, _)| {
                polygon_material
                    .get(*p)
                    .copied()
                    .unwrap_or(crate::player::asset::NO_MATERIAL)
            })
            .collect();
        let parts = Parts::new(
            vec![mesh.chars().take(64).collect()],
            materials.len(),
            vec![0; corners.len()],
            face_material,
        )
        .map_err(|e| bad(e.to_string()))?;
        let list: Vec<serde_json::Value> = materials
            .iter()
            .map(|m| serde_json::json!({"name": m}))
            .collect();
        let doc =
            serde_json::json!({"materials": list, "textures": [], "samplers": [], "images": []});
        (Some(parts), Some(doc.to_string()))
    };
    Asset::new(
        Vec::new(),
        parts,
        out,
        document,
        Vec::new(),
        frames,
        corners.len(),
    )
    .map_err(|e| bad(e.to_string()))
}

/// One mesh of a scene file as read: its name, its frames (frame-major, `vertices` a frame),
/// its triangles and its asset (attributes, materials; no tracks).
pub(crate) struct ScenePart {
    pub name: String,
    pub vertices: usize,
    pub positions: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
    pub asset: crate::player::Asset,
}

/// Several meshes of one scene as one asset (a part named by the first): their vertices one
/// mesh after the other, every frame; their triangles; each face's mesh; attributes of the
/// same name joined (a mesh without one gets a zero value); materials joined by name. One
/// mesh comes back as it is.
pub(crate) fn merge_parts(
    path: &Path,
    mut parts: Vec<ScenePart>,
    frames: usize,
) -> Result<ScenePart, FormatError> {
    use crate::player::asset::NO_MATERIAL;
    use crate::player::{Asset, Attribute, Parts};
    if parts.len() == 1 {
        return Ok(parts.pop().expect("one part"));
    }
    let bad = |e: crate::player::CodingError| malformed_asset(path, "scene", e.to_string());
    let n: usize = parts.iter().map(|p| p.vertices).sum();
    let mut positions = Vec::with_capacity(n * frames);
    for f in 0..frames {
        for p in &parts {
            positions.extend_from_slice(&p.positions[f * p.vertices..(f + 1) * p.vertices]);
        }
    }
    let (mut triangles, mut face_mesh, mut face_material) = (Vec::new(), Vec::new(), Vec::new());
    let mut materials: Vec<String> = Vec::new();
    let mut offset = 0u32;
    for (k, p) in parts.iter().enumerate() {
        triangles.extend(p.triangles.iter().map(|t| t.map(|v| v + offset)));
        offset += p.vertices as u32;
        face_mesh.extend(std::iter::repeat_n(k as u16, p.triangles.len()));
        let names: Vec<String> = p
            .asset
            .materials()
            .and_then(|m| serde_json::from_str::<serde_json::Value>(m).ok())
            .and_then(|m| m["materials"].as_array().cloned())
            .unwrap_or_default()
            .iter()
            .map(|m| m["name"].as_str().unwrap_or("").to_string())
            .collect();
        let ids: Vec<u16> = names
            .into_iter()
            .map(|name| match materials.iter().position(|m| *m == name) {
                Some(i) => i as u16,
                None => {
                    materials.push(name);
                    (materials.len() - 1) as u16
                }
            })
            .collect();
        match p.asset.parts() {
            Some(own) => face_material.extend(
                own.face_material()
                    .iter()
                    .map(|&m| ids.get(m as usize).copied().unwrap_or(NO_MATERIAL)),
            ),
            None => face_material.extend(std::iter::repeat_n(NO_MATERIAL, p.triangles.len())),
        }
    }
    // Attributes by (kind, name, components), in order of first appearance.
    let mut keys: Vec<(crate::player::AttributeKind, String, usize)> = Vec::new();
    for p in &parts {
        for a in p.asset.attributes() {
            let key = (a.kind(), a.name().to_string(), a.components());
            if !keys.contains(&key) {
                keys.push(key);
            }
        }
    }
    let mut attributes = Vec::new();
    for (kind, name, components) in keys {
        let (mut values, mut corners) = (Vec::new(), Vec::new());
        for p in &parts {
            let base = (values.len() / components) as u32;
            match p
                .asset
                .attributes()
                .iter()
                .find(|a| a.kind() == kind && a.name() == name && a.components() == components)
            {
                Some(a) => {
                    values.extend_from_slice(a.values());
                    corners.extend(a.corners().iter().map(|&c| c + base));
                }
                None => {
                    values.extend(std::iter::repeat_n(0.0, components));
                    corners.extend(std::iter::repeat_n(base, 3 * p.triangles.len()));
                }
            }
        }
        attributes.push(Attribute::new(kind, name, components, values, corners).map_err(bad)?);
    }
    let name = parts[0].name.clone();
    let names = parts
        .iter()
        .map(|p| p.name.chars().take(64).collect())
        .collect();
    let parts = Parts::new(names, materials.len(), face_mesh, face_material).map_err(bad)?;
    let document = (!materials.is_empty()).then(|| {
        let list: Vec<serde_json::Value> = materials
            .iter()
            .map(|m| serde_json::json!({"name": m}))
            .collect();
        serde_json::json!({"materials": list, "textures": [], "samplers": [], "images": []})
            .to_string()
    });
    let asset = Asset::new(
        Vec::new(),
        Some(parts),
        attributes,
        document,
        Vec::new(),
        frames,
        triangles.len(),
    )
    .map_err(bad)?;
    Ok(ScenePart {
        name,
        vertices: n,
        positions,
        triangles,
        asset,
    })
}

impl LoadedCache {
    /// What a scene reader returns for the meshes `parts` it read at the same `timing`: one
    /// asset of them all ([`merge_parts`]), through [`LoadedCache::scene`].
    pub(crate) fn of_parts(
        path: &Path,
        parts: Vec<ScenePart>,
        timing: Timing,
        notes: Vec<String>,
        up: UpAxis,
    ) -> Result<LoadedCache, FormatError> {
        let frames = parts
            .first()
            .map_or(0, |p| p.positions.len() / p.vertices.max(1));
        let merged = merge_parts(path, parts, frames)?;
        let cache = Cache {
            vertices: merged.vertices,
            positions: merged.positions,
            timing,
        };
        let mut loaded = LoadedCache::scene(path, cache, merged.triangles, notes, up)?;
        loaded.asset = merged.asset;
        Ok(loaded)
    }

    /// What a scene reader returns: `cache` checked for non-finite coordinates, its first frame
    /// with `triangles` as the rest mesh.
    pub(crate) fn scene(
        path: &Path,
        cache: Cache,
        triangles: Vec<[u32; 3]>,
        notes: Vec<String>,
        up: UpAxis,
    ) -> Result<LoadedCache, FormatError> {
        check_finite(path, &cache)?;
        Ok(LoadedCache {
            first_mesh: Some(Mesh {
                positions: cache.frame(0).to_vec(),
                triangles,
            }),
            cache,
            notes,
            up: Some(up),
            asset: Default::default(),
            skin: None,
        })
    }
}

/// Reads a PC2, MDD, Alembic, glTF or USD file or an OBJ sequence by its name (see
/// [`CacheKind::of`]), with `options`' axis changes applied.
pub fn read_cache(path: &Path, options: &ReadOptions) -> Result<LoadedCache, FormatError> {
    let loaded = read_cache_as_stored(path, options)?;
    Ok(oriented(loaded, path, options))
}

/// `loaded` with `options`' axis changes applied to its frames and its first mesh.
fn oriented(mut loaded: LoadedCache, path: &Path, options: &ReadOptions) -> LoadedCache {
    let orientation = Orientation::of(&mut loaded, path, options);
    orientation.apply(&mut loaded.cache.positions);
    if let Some(m) = &mut loaded.first_mesh {
        orientation.apply(&mut m.positions);
    }
    loaded
}

/// [`ReadOptions::animation`] is for glTF files only.
fn check_animation_option(
    path: &Path,
    kind: &CacheKind,
    options: &ReadOptions,
) -> Result<(), FormatError> {
    if options.animation.is_some() && *kind != CacheKind::Gltf {
        return Err(invalid(
            path,
            Problem::OptionNotApplicable {
                option: ReadOption::Animation,
                detail: "picks an animation of a glTF file".into(),
            },
        ));
    }
    Ok(())
}

/// [`ReadOptions::object`] is for files holding meshes (scenes) only.
fn check_object_option(
    path: &Path,
    has_mesh: bool,
    options: &ReadOptions,
) -> Result<(), FormatError> {
    if options.object.is_some() && !has_mesh {
        return Err(invalid(
            path,
            Problem::OptionNotApplicable {
                option: ReadOption::Object,
                detail: "picks a mesh in an Alembic, USD or glTF file; this file holds one".into(),
            },
        ));
    }
    Ok(())
}

/// Reads a PC2, MDD, Alembic, glTF or USD file held in memory, as [`read_cache`] reads one
/// on disk: `name`'s extension says the format, and messages name the file by it. Nothing
/// else is read: a glTF buffer in an external file is an error (a GLB, or a `.gltf` whose
/// buffers are `data:` URIs, is whole), and an external image stays a reference.
pub fn read_cache_bytes(
    name: &Path,
    bytes: Vec<u8>,
    options: &ReadOptions,
) -> Result<LoadedCache, FormatError> {
    let Some(kind) = CacheKind::of_file_name(name) else {
        return Err(invalid(
            name,
            Problem::UnknownFormat {
                hint: "bytes in memory are read by their name's extension: .pc2, .mdd, .abc, .gltf, .glb, .usd, .usda or .usdc",
            },
        ));
    };
    let loaded = read_stored(name, kind, Some(bytes), options)?;
    Ok(oriented(loaded, name, options))
}

fn read_cache_as_stored(path: &Path, options: &ReadOptions) -> Result<LoadedCache, FormatError> {
    read_stored(path, CacheKind::of(path)?, None, options)
}

/// Reads a cache of `kind` from `memory`, or from the file at `path` when `None`.
fn read_stored(
    path: &Path,
    kind: CacheKind,
    memory: Option<Vec<u8>>,
    options: &ReadOptions,
) -> Result<LoadedCache, FormatError> {
    check_animation_option(path, &kind, options)?;
    let source = || match memory {
        Some(bytes) => Ok(Source::Memory(std::io::Cursor::new(bytes))),
        None => Source::open(path),
    };
    let loaded = match kind {
        CacheKind::Pc2 => LoadedCache {
            cache: pc2::read_pc2_from(path, source()?)?,
            first_mesh: None,
            notes: Vec::new(),
            up: None,
            asset: Default::default(),
            skin: None,
        },
        CacheKind::Mdd => {
            let (cache, note) = mdd::read_mdd_from(path, source()?, options.mdd_rest_frame)?;
            LoadedCache {
                cache,
                first_mesh: None,
                notes: note.into_iter().collect(),
                up: None,
                asset: Default::default(),
                skin: None,
            }
        }
        CacheKind::ObjSequence => {
            let (cache, mesh, notes) = read_sequence(path)?;
            LoadedCache {
                cache,
                first_mesh: Some(mesh),
                notes,
                up: None,
                asset: Default::default(),
                skin: None,
            }
        }
        CacheKind::Alembic => {
            alembic::read_alembic_from(path, source()?, options.object.as_deref())?
        }
        CacheKind::Gltf => gltf::read_gltf_from(
            path,
            source()?,
            options.object.as_deref(),
            options.animation.as_deref(),
        )?,
        CacheKind::Usd => usd::read_usd_from(path, source()?, options.object.as_deref())?,
    };
    check_object_option(path, loaded.first_mesh.is_some(), options)?;
    Ok(loaded)
}

/// What [`ReadOptions::swap_yz`] and [`ReadOptions::up`] do to the positions of one input: worked out once from what the
/// frames file declares, then applied alike to its frames, its first mesh and a separate rest
/// mesh.
struct Orientation {
    swap_yz: bool,
    /// (from, to), when the up axis changes.
    turn: Option<(UpAxis, UpAxis)>,
}

impl Orientation {
    /// The orientation `options` ask of `loaded`; records the new up axis in it, or a note when
    /// [`ReadOptions::up`] asks for the axis the file already has.
    fn of(loaded: &mut LoadedCache, path: &Path, options: &ReadOptions) -> Orientation {
        Orientation::of_parts(&mut loaded.up, &mut loaded.notes, path, options)
    }

    /// [`Orientation::of`] for a file declaring `up`, noting in `notes`.
    fn of_parts(
        up: &mut Option<UpAxis>,
        notes: &mut Vec<String>,
        path: &Path,
        options: &ReadOptions,
    ) -> Orientation {
        let mut turn = None;
        if let Some(to) = options.up {
            let from = up.unwrap_or(to.other());
            if from == to {
                notes.push(format!(
                    "{}: already {to} up (as the file declares); the up axis option changes nothing",
                    path.display(),
                ));
            } else {
                *up = Some(to);
                turn = Some((from, to));
            }
        }
        Orientation {
            swap_yz: options.swap_yz,
            turn,
        }
    }

    /// True when the positions stay as stored.
    fn is_identity(&self) -> bool {
        !self.swap_yz && self.turn.is_none()
    }

    fn apply(&self, positions: &mut [[f32; 3]]) {
        for v in positions {
            if self.swap_yz {
                v.swap(1, 2);
            }
            if let Some((from, to)) = self.turn {
                *v = from.rotate(to, *v);
            }
        }
    }
}

/// Writes a cache by the output's name (see [`CacheKind::of_output`]); OBJ sequences get
/// `triangles` as faces. Returns the files written.
pub fn write_cache(
    path: &Path,
    cache: &Cache,
    triangles: &[[u32; 3]],
) -> Result<Vec<PathBuf>, FormatError> {
    write_frames(CacheKind::of_output(path)?, path, cache, triangles)
}

/// Where an animation comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum Input {
    /// A clip folder: `mesh.obj` plus `frames.pc2`, `frames.mdd` or a `frames/` OBJ sequence.
    Clip(PathBuf),
    /// A frames file or sequence, with an optional rest mesh. Without one, the first frame is
    /// the rest pose (and, for an OBJ sequence, its faces the topology).
    Files {
        /// Rest mesh (OBJ).
        rest: Option<PathBuf>,
        /// PC2, MDD or OBJ sequence.
        frames: PathBuf,
    },
}

impl Input {
    /// A path given on the command line: a folder holding `mesh.obj` is a clip, anything else
    /// a frames file or sequence.
    pub fn from_path(path: &Path, rest: Option<&Path>) -> Input {
        if rest.is_none() && path.is_dir() && path.join("mesh.obj").is_file() {
            Input::Clip(path.to_path_buf())
        } else {
            Input::Files {
                rest: rest.map(Path::to_path_buf),
                frames: path.to_path_buf(),
            }
        }
    }

    /// The (rest, frames) files this input names.
    pub fn resolve(&self) -> Result<(Option<PathBuf>, PathBuf), FormatError> {
        match self {
            Input::Clip(dir) => {
                let mesh = dir.join("mesh.obj");
                let frames = ["frames.pc2", "frames.mdd", "frames"]
                    .iter()
                    .map(|f| dir.join(f))
                    .find(|p| p.exists())
                    .ok_or_else(|| invalid(dir, Problem::NoFrames))?;
                Ok((Some(mesh), frames))
            }
            Input::Files { rest, frames } => Ok((rest.clone(), frames.clone())),
        }
    }
}

/// An animation with what the readers noticed on the way.
#[derive(Clone, Debug)]
pub struct LoadedAnimation {
    /// The animation.
    pub animation: Animation,
    /// Notes for the user (not errors).
    pub notes: Vec<String>,
    /// The skin a glTF file's meshes use, when they use one.
    pub skin: Option<gltf::SkinSummary>,
}

/// Reads an animation (see [`Input`]).
pub fn load_animation(
    input: &Input,
    options: &ReadOptions,
) -> Result<LoadedAnimation, FormatError> {
    let (rest, frames) = input.resolve()?;
    let mut mapping_note = None;
    if let FrameStorage::Mapped { spool_dir } = &options.frames {
        let kind = CacheKind::of(&frames)?;
        if matches!(kind, CacheKind::Pc2 | CacheKind::Mdd) {
            return load_mapped(rest, &frames, kind, options, spool_dir);
        }
        mapping_note = Some(format!(
            "{}: only PC2 and MDD frames can be read through a map; these are read into memory \
             (convert them to PC2 first with `flatskin convert` for a clip larger than memory)",
            frames.display()
        ));
    }
    let mut loaded = read_cache_as_stored(&frames, options)?;
    loaded.notes.extend(mapping_note);
    let orientation = Orientation::of(&mut loaded, &frames, options);
    let (mut mesh, rest_name, extras) = rest_mesh(
        rest.as_deref(),
        loaded.first_mesh,
        loaded.cache.frame(0),
        &frames,
    )?;
    // The rest mesh (from its own file, or the frames' first) and the frames, turned alike.
    orientation.apply(&mut mesh.positions);
    orientation.apply(&mut loaded.cache.positions);
    let mut asset = turn_normals(&frames, loaded.asset, &orientation)?;
    if asset.is_empty()
        && let Some(mut extras) = extras
    {
        if let Some((normals, _)) = &mut extras.normals {
            orientation.apply(normals);
        }
        asset = obj_asset(
            &rest_name,
            extras,
            loaded.cache.frames(),
            mesh.triangles.len(),
        )?;
    }
    let animation = Animation::new(mesh, loaded.cache)
        .and_then(|a| a.with_asset(asset))
        .map_err(|problem| inconsistent(rest_name, &frames, problem))?;
    Ok(LoadedAnimation {
        animation,
        notes: loaded.notes,
        skin: loaded.skin,
    })
}

/// `asset` with its normals turned as the positions are ([`ReadOptions::up`],
/// [`ReadOptions::swap_yz`]).
fn turn_normals(
    path: &Path,
    asset: crate::player::Asset,
    orientation: &Orientation,
) -> Result<crate::player::Asset, FormatError> {
    use crate::player::{Asset, Attribute, AttributeKind};
    if orientation.is_identity()
        || !asset
            .attributes()
            .iter()
            .any(|a| a.kind() == AttributeKind::Normal)
    {
        return Ok(asset);
    }
    let bad = |e: crate::player::CodingError| malformed_asset(path, "scene", e.to_string());
    let mut attributes = Vec::new();
    for a in asset.attributes() {
        let mut values = a.values().to_vec();
        if a.kind() == AttributeKind::Normal {
            let mut normals: Vec<[f32; 3]> =
                values.chunks_exact(3).map(|v| [v[0], v[1], v[2]]).collect();
            orientation.apply(&mut normals);
            values = normals.into_iter().flatten().collect();
        }
        attributes.push(
            Attribute::new(
                a.kind(),
                a.name(),
                a.components(),
                values,
                a.corners().to_vec(),
            )
            .map_err(bad)?,
        );
    }
    let frames: usize = asset.tracks().iter().map(|t| t.frames()).sum();
    let triangles = asset
        .attributes()
        .first()
        .map_or(0, |a| a.corners().len() / 3);
    Asset::new(
        asset.tracks().to_vec(),
        asset.parts().cloned(),
        attributes,
        asset.materials().map(str::to_string),
        asset.images().to_vec(),
        frames,
        triangles,
    )
    .map_err(bad)
}

/// The rest mesh of an animation: from its own file, else the frames file's first mesh (a
/// scene's, an OBJ sequence's), else its first frame without faces; with the file that
/// messages about it name.
fn rest_mesh(
    rest: Option<&Path>,
    first_mesh: Option<Mesh>,
    first_frame: &[[f32; 3]],
    frames: &Path,
) -> Result<(Mesh, PathBuf, Option<obj::ObjExtras>), FormatError> {
    Ok(match (rest, first_mesh) {
        (Some(r), _) => {
            let (mesh, extras) = obj::read_obj_with_extras(r)?;
            (mesh, r.to_path_buf(), Some(extras))
        }
        (None, Some(first)) => (first, frames.to_path_buf(), None),
        (None, None) => (
            Mesh {
                positions: first_frame.to_vec(),
                triangles: Vec::new(),
            },
            frames.to_path_buf(),
            None,
        ),
    })
}

/// The asset of a rest OBJ: its UVs (`TEXCOORD_0`) and normals (`NORMAL`) per corner, and,
/// when it names materials, one mesh with each face's material; the materials document names
/// them and keeps the `mtllib` files as references (`extras.mtllib`). Empty when the file has
/// none of these.
fn obj_asset(
    path: &Path,
    extras: obj::ObjExtras,
    frames: usize,
    triangles: usize,
) -> Result<crate::player::Asset, FormatError> {
    use crate::player::{Asset, Attribute, AttributeKind, Parts};
    let bad = |e: crate::player::CodingError| malformed_asset(path, "OBJ", e.to_string());
    let mut attributes = Vec::new();
    if let Some((values, corners)) = extras.uv {
        let flat = values.into_iter().flatten().collect();
        attributes.push(
            Attribute::new(AttributeKind::TexCoord, "TEXCOORD_0", 2, flat, corners).map_err(bad)?,
        );
    }
    if let Some((values, corners)) = extras.normals {
        let flat = values.into_iter().flatten().collect();
        attributes
            .push(Attribute::new(AttributeKind::Normal, "NORMAL", 3, flat, corners).map_err(bad)?);
    }
    let named = !extras.materials.is_empty() || !extras.libraries.is_empty();
    let parts = (!extras.materials.is_empty())
        .then(|| {
            let name = path.file_stem().map_or_else(String::new, |s| {
                s.to_string_lossy().chars().take(64).collect()
            });
            Parts::new(
                vec![name],
                extras.materials.len(),
                vec![0; triangles],
                extras.face_material,
            )
        })
        .transpose()
        .map_err(bad)?;
    let materials = named.then(|| {
        let list: Vec<serde_json::Value> = extras
            .materials
            .iter()
            .map(|m| serde_json::json!({"name": m}))
            .collect();
        serde_json::json!({"materials": list, "textures": [], "samplers": [], "images": [],
            "extras": {"mtllib": extras.libraries}})
        .to_string()
    });
    Asset::new(
        Vec::new(),
        parts,
        attributes,
        materials,
        Vec::new(),
        frames,
        triangles,
    )
    .map_err(bad)
}

/// A rest mesh and frames that do not fit together.
fn inconsistent(rest: PathBuf, frames: &Path, problem: AnimationError) -> FormatError {
    FormatError::Inconsistent {
        rest,
        frames: frames.to_path_buf(),
        problem,
    }
}

/// [`load_animation`] for [`FrameStorage::Mapped`] and a PC2 or MDD file.
fn load_mapped(
    rest: Option<PathBuf>,
    frames_path: &Path,
    kind: CacheKind,
    options: &ReadOptions,
    spool_dir: &Path,
) -> Result<LoadedAnimation, FormatError> {
    check_animation_option(frames_path, &kind, options)?;
    check_object_option(frames_path, false, options)?;
    let (mut frames, n, timing, mut notes) = if kind == CacheKind::Mdd {
        let (frames, n, timing, note) =
            mdd::map_mdd(frames_path, options.mdd_rest_frame, spool_dir)?;
        (frames, n, timing, note.into_iter().collect())
    } else {
        let (frames, n, timing) = pc2::map_pc2(frames_path, spool_dir)?;
        (frames, n, timing, Vec::new())
    };
    let orientation = Orientation::of_parts(&mut None, &mut notes, frames_path, options);
    let (mut mesh, rest_name, extras) =
        rest_mesh(rest.as_deref(), None, &frames.positions()[..n], frames_path)?;
    orientation.apply(&mut mesh.positions);
    let p = frames.positions().len() / n.max(1);
    let asset = match extras {
        Some(mut extras) => {
            if let Some((normals, _)) = &mut extras.normals {
                orientation.apply(normals);
            }
            obj_asset(&rest_name, extras, p, mesh.triangles.len())?
        }
        None => Default::default(),
    };
    if !orientation.is_identity() {
        if !frames.is_spool() {
            // The input is mapped read-only: turn a copy.
            let mut copy = spool(frames.positions().len(), spool_dir)?;
            if let Some(out) = copy.positions_mut() {
                out.copy_from_slice(frames.positions());
            }
            frames = copy;
        }
        if let Some(out) = frames.positions_mut() {
            orientation.apply(out);
        }
    }
    // The reader checked the frames to be finite (turning them keeps them so).
    let animation = Animation::mapped_finite(mesh, n, frames, timing)
        .and_then(|a| a.with_asset(asset))
        .map_err(|problem| inconsistent(rest_name, frames_path, problem))?;
    Ok(LoadedAnimation {
        animation,
        notes,
        skin: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_write_leaves_the_old_file_and_no_temporary() {
        let dir = std::env::temp_dir().join(format!("flatskin-write-file-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("out.pc2");
        std::fs::write(&path, b"old").unwrap();
        let e = write_file(&path, |w| {
            std::io::Write::write_all(w, b"half of the new")?;
            Err::<(), _>(std::io::Error::other("disk full"))
        })
        .unwrap_err();
        assert!(e.to_string().contains("out.pc2") && e.to_string().contains("disk full"));
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        write_file(&path, |w| std::io::Write::write_all(w, b"new")).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
        let left: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
        assert_eq!(left.len(), 1, "a temporary file was left behind");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
