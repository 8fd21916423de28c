//! Point Cache 2 (`.pc2`): 3ds Max, Blender's Mesh Cache modifier, FBX vertex caches.
//!
//! Little-endian: `char[12] "POINTCACHE2\0"`, `i32 version (1)`, `i32 numPoints`,
//! `f32 startFrame`, `f32 sampleRate`, `i32 numSamples`, then
//! `numSamples * numPoints * 3` f32. The file size is exactly `32 + 12 * numPoints * numSamples`.

use std::fs::File;
use std::io::Read;
use std::path::Path;

use byteorder::{ByteOrder, LittleEndian};

use super::{FormatError, Problem, invalid, io_err};
use crate::animation::{Cache, Timing};

const MAGIC: &[u8; 12] = b"POINTCACHE2\0";
const HEADER: u64 = 32;

/// Reads a PC2 file, checking the header against the file size before allocating.
pub fn read_pc2(path: &Path) -> Result<Cache, FormatError> {
    let mut file = File::open(path).map_err(|e| io_err(path, e))?;
    let len = file.metadata().map_err(|e| io_err(path, e))?.len();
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
    let mut reader = std::io::BufReader::new(file);
    let positions =
        super::read_positions::<LittleEndian>(path, &mut reader, (points * samples) as usize)?;
    let cache = Cache {
        vertices: points as usize,
        positions,
        timing: Timing {
            start_frame,
            sample_rate,
            ..Timing::default()
        },
    };
    super::check_finite(path, &cache)?;
    Ok(cache)
}

/// Writes a PC2 file (version 1) with the cache's start frame and sample rate.
pub fn write_pc2(path: &Path, cache: &Cache) -> Result<(), FormatError> {
    super::write_frames(super::CacheKind::Pc2, path, cache, &[]).map(|_| ())
}
