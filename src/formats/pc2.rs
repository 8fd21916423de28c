//! Point Cache 2 (`.pc2`): 3ds Max, Blender's Mesh Cache modifier, FBX vertex caches.
//!
//! Little-endian: `char[12] "POINTCACHE2\0"`, `i32 version (1)`, `i32 numPoints`,
//! `f32 startFrame`, `f32 sampleRate`, `i32 numSamples`, then
//! `numSamples * numPoints * 3` f32. The file size is exactly `32 + 12 * numPoints * numSamples`.

use std::io::Read;
use std::path::Path;

use byteorder::{ByteOrder, LittleEndian};

use super::{FormatError, Problem, Source, invalid, io_err};
use crate::animation::{Cache, Timing};
use crate::mapped::MappedFrames;

const MAGIC: &[u8; 12] = b"POINTCACHE2\0";
const HEADER: u64 = 32;

/// A PC2 file opened and its header checked against its size.
struct Opened {
    file: Source,
    points: usize,
    samples: usize,
    timing: Timing,
}

/// Opens a PC2 file and checks its header against the file size, before anything is
/// allocated from it.
fn open(path: &Path, mut file: Source) -> Result<Opened, FormatError> {
    let len = file.len();
    if len < HEADER {
        return Err(invalid(
            path,
            Problem::Truncated {
                what: "PC2 header",
                expected: HEADER,
                actual: len,
            },
        ));
    }
    let mut header = [0u8; HEADER as usize];
    file.read_exact(&mut header).map_err(|e| io_err(path, e))?;
    if &header[..12] != MAGIC {
        return Err(invalid(path, Problem::BadSignature { format: "PC2" }));
    }
    let version = LittleEndian::read_i32(&header[12..16]);
    if version != 1 {
        return Err(invalid(
            path,
            Problem::UnsupportedVersion {
                format: "PC2",
                version: version as i64,
            },
        ));
    }
    let points = LittleEndian::read_i32(&header[16..20]);
    let start_frame = LittleEndian::read_f32(&header[20..24]);
    let sample_rate = LittleEndian::read_f32(&header[24..28]);
    let samples = LittleEndian::read_i32(&header[28..32]);
    let points = super::count(path, "numPoints", points as i64)?;
    let samples = super::count(path, "numSamples", samples as i64)?;
    if points == 0 {
        return Err(invalid(path, Problem::Empty { what: "points" }));
    }
    if samples == 0 {
        return Err(invalid(path, Problem::Empty { what: "samples" }));
    }
    // Both counts are below 2^31, so the product fits in u128; compare before allocating.
    let expected = HEADER as u128 + 12 * points as u128 * samples as u128;
    if len as u128 != expected {
        return Err(invalid(
            path,
            Problem::SizeMismatch {
                expected,
                actual: len,
                layout: format!("32 + 12 x {points} points x {samples} samples"),
            },
        ));
    }
    if !start_frame.is_finite() || !sample_rate.is_finite() {
        return Err(invalid(path, Problem::BadTiming));
    }
    Ok(Opened {
        file,
        points: points as usize,
        samples: samples as usize,
        timing: Timing {
            start_frame,
            sample_rate,
            ..Timing::default()
        },
    })
}

/// Reads a PC2 file, checking the header against the file size before allocating.
pub fn read_pc2(path: &Path) -> Result<Cache, FormatError> {
    read_pc2_from(path, Source::open(path)?)
}

/// [`read_pc2`] of bytes from `source`, named `path` in messages.
pub(crate) fn read_pc2_from(path: &Path, source: Source) -> Result<Cache, FormatError> {
    let opened = open(path, source)?;
    let mut reader = std::io::BufReader::new(opened.file);
    let positions =
        super::read_positions::<LittleEndian>(path, &mut reader, opened.points * opened.samples)?;
    let cache = Cache {
        vertices: opened.points,
        positions,
        timing: opened.timing,
    };
    super::check_finite(path, &cache)?;
    Ok(cache)
}

/// Maps a PC2 file's frames instead of reading them (see [`crate::mapped`]): the file's own
/// bytes on a little-endian machine, else a converted copy in a spool in `dir`. Returns the
/// frames, N and the timing; the positions are checked to be finite.
pub(crate) fn map_pc2(
    path: &Path,
    dir: &Path,
) -> Result<(MappedFrames, usize, Timing), FormatError> {
    let opened = open(path, Source::open(path)?)?;
    let count = opened.points * opened.samples;
    let frames =
        if let (true, Source::File(file, _)) = (cfg!(target_endian = "little"), &opened.file) {
            MappedFrames::map_input(file, HEADER, count).map_err(|e| io_err(path, e))?
        } else {
            let mut frames = super::spool(count, dir)?;
            if let Some(out) = frames.positions_mut() {
                let mut reader = std::io::BufReader::new(opened.file);
                super::read_positions_into::<LittleEndian>(path, &mut reader, out)?;
            }
            frames
        };
    if let Some(k) = crate::animation::first_non_finite(frames.positions()) {
        let (frame, vertex) = (k / opened.points, k % opened.points);
        return Err(invalid(path, Problem::NonFinite { frame, vertex }));
    }
    Ok((frames, opened.points, opened.timing))
}

/// Writes a PC2 file (version 1) with the cache's start frame and sample rate.
pub fn write_pc2(path: &Path, cache: &Cache) -> Result<(), FormatError> {
    let scene = super::writer::Scene::bare();
    super::write_frames(super::CacheKind::Pc2, path, cache, &[], scene).map(|_| ())
}
