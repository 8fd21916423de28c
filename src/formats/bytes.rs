//! Byte helpers shared by the readers and writers: the input [`Source`], positions from
//! raw floats, spooled frames, and writing a file in one piece.

use std::path::{Path, PathBuf};

use byteorder::ByteOrder;

use super::*;
use crate::animation::Cache;
use crate::mapped::MappedFrames;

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

/// Writes a whole cache in the format `kind` through a [`CacheWriter`], with `scene` for the
/// formats that carry one.
pub(crate) fn write_frames(
    kind: CacheKind,
    path: &Path,
    cache: &Cache,
    triangles: &[[u32; 3]],
    scene: super::writer::Scene<'_>,
) -> Result<Vec<PathBuf>, FormatError> {
    let mut w = CacheWriter::of_kind(
        kind,
        path,
        cache.vertices,
        cache.frames(),
        &cache.timing,
        triangles,
        scene,
    )?;
    for p in 0..cache.frames() {
        w.write_frame(cache.frame(p))?;
    }
    w.finish()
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
