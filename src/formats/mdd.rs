//! MDD point caches (LightWave, Blender, Max, Maya, Houdini).
//!
//! Big-endian, no signature: `i32 numFrames F`, `i32 numPoints N`, `f32 x F` frame times in
//! seconds, then `F * N * 3` f32. Size `8 + 4F + 12NF`. Older Blender exporters wrote one extra
//! rest block (size `8 + 4F + 12N(F+1)`); newer ones (2.8 and later, with their "rest frame"
//! option) count it in `F`, and it equals the next block bit for bit. Either is detected and
//! kept as frame 0 (with a note) or skipped.

use std::io::Read;
use std::path::Path;

use byteorder::{BigEndian, ByteOrder};

use super::{
    FormatError, Hint, MddRestFrame, Problem, ReadNote, ReadOption, Source, invalid, io_err,
};
use crate::animation::{Cache, Timing};
use crate::mapped::MappedFrames;

/// An MDD file opened, its header checked against its size and its frame times read.
struct Opened {
    reader: std::io::BufReader<Source>,
    /// Declared frames F.
    frames: usize,
    /// N.
    points: usize,
    /// Position blocks stored: F, or F + 1 with an extra rest block.
    blocks: usize,
    /// The F frame times.
    times: Vec<f32>,
}

fn open(path: &Path, mut file: Source) -> Result<Opened, FormatError> {
    let len = file.len();
    if len < 8 {
        return Err(invalid(
            path,
            Problem::Truncated {
                what: "MDD header",
                expected: 8,
                actual: len,
            },
        ));
    }
    let mut header = [0u8; 8];
    file.read_exact(&mut header).map_err(|e| io_err(path, e))?;
    let frames = super::count(path, "numFrames", BigEndian::read_i32(&header[0..4]) as i64)?;
    let points = super::count(path, "numPoints", BigEndian::read_i32(&header[4..8]) as i64)?;
    if frames == 0 {
        return Err(invalid(path, Problem::Empty { what: "frames" }));
    }
    if points == 0 {
        return Err(invalid(path, Problem::Empty { what: "points" }));
    }
    // Counts are below 2^31: the sizes fit in u128; compare before allocating.
    let (f, n, l) = (frames as u128, points as u128, len as u128);
    let plain = 8 + 4 * f + 12 * n * f;
    let blocks = if l == plain {
        frames
    } else if l == plain + 12 * n {
        frames + 1
    } else {
        return Err(invalid(
            path,
            Problem::SizeMismatch {
                expected: plain,
                actual: len,
                layout: format!("8 + 4 x {frames} frames + 12 x {points} points x {frames} frames"),
            },
        ));
    };
    let mut reader = std::io::BufReader::new(file);
    let mut raw_times = vec![0u8; 4 * frames as usize];
    reader
        .read_exact(&mut raw_times)
        .map_err(|e| io_err(path, e))?;
    let mut times = vec![0f32; frames as usize];
    BigEndian::read_f32_into(&raw_times, &mut times);
    Ok(Opened {
        reader,
        frames: frames as usize,
        points: points as usize,
        blocks: blocks as usize,
        times,
    })
}

/// Positions a reader can drop a leading rest block from: a vector, or a spool.
trait Blocks {
    fn positions(&self) -> &[[f32; 3]];
    fn drop_front(&mut self, count: usize);
}

impl Blocks for Vec<[f32; 3]> {
    fn positions(&self) -> &[[f32; 3]] {
        self
    }
    fn drop_front(&mut self, count: usize) {
        self.drain(..count);
    }
}

impl Blocks for MappedFrames {
    fn positions(&self) -> &[[f32; 3]] {
        MappedFrames::positions(self)
    }
    fn drop_front(&mut self, count: usize) {
        self.skip_front(count);
    }
}

/// Reads an MDD file. Returns the cache and, when the file held an extra rest block, a note
/// saying what was done with it.
pub fn read_mdd(
    path: &Path,
    rest_frame: MddRestFrame,
) -> Result<(Cache, Option<ReadNote>), FormatError> {
    read_mdd_from(path, Source::open(path)?, rest_frame)
}

/// [`read_mdd`] of bytes from `source`, named `path` in messages.
pub(crate) fn read_mdd_from(
    path: &Path,
    source: Source,
    rest_frame: MddRestFrame,
) -> Result<(Cache, Option<ReadNote>), FormatError> {
    let mut opened = open(path, source)?;
    let mut positions = super::read_positions::<BigEndian>(
        path,
        &mut opened.reader,
        opened.blocks * opened.points,
    )?;
    let points = opened.points;
    let (timing, note) = settle(path, rest_frame, opened, &mut positions)?;
    let cache = Cache {
        vertices: points,
        positions,
        timing,
    };
    super::check_finite(path, &cache)?;
    Ok((cache, note))
}

/// What the header's counts and the first blocks say about a rest block: drops it from
/// `positions` when asked, and returns the timing and a note.
fn settle(
    path: &Path,
    rest_frame: MddRestFrame,
    opened: Opened,
    positions: &mut impl Blocks,
) -> Result<(Timing, Option<ReadNote>), FormatError> {
    let Opened {
        frames,
        points,
        blocks,
        mut times,
        ..
    } = opened;
    let mut note = None;
    let mut frame_times = Some(times.clone());
    if blocks > frames {
        match rest_frame {
            MddRestFrame::Keep => {
                note = Some(ReadNote::with_hint(
                    format!(
                        "{}: holds {} position blocks for {} declared frames (an extra rest \
                         block, as older Blender exporters wrote); kept it as frame 0",
                        path.display(),
                        blocks,
                        frames
                    ),
                    Hint::SkipsRestFrame(ReadOption::MddRestFrame),
                ));
                frame_times = None;
            }
            MddRestFrame::Skip => {
                positions.drop_front(points);
                note = Some(ReadNote::new(format!(
                    "{}: skipped the extra rest block before the {} declared frames",
                    path.display(),
                    frames
                )));
            }
        }
    }
    // Blender's exporter (2.8 and later, "rest frame" ticked) counts its rest block in the
    // header: a well-formed file whose first block, evaluated at the first frame, equals the
    // second bit for bit.
    let n = points;
    let counted_rest = blocks == frames
        && frames >= 2
        && positions.positions()[..n]
            .iter()
            .zip(&positions.positions()[n..2 * n])
            .all(|(a, b)| a.map(f32::to_bits) == b.map(f32::to_bits));
    if counted_rest {
        match rest_frame {
            MddRestFrame::Keep => {
                note = Some(ReadNote::with_hint(
                    format!(
                        "{}: frames 0 and 1 are identical, as Blender's exporter writes its \
                         rest frame; kept both",
                        path.display()
                    ),
                    Hint::SkipsRestFrame(ReadOption::MddRestFrame),
                ));
            }
            MddRestFrame::Skip => {
                positions.drop_front(n);
                times.remove(0);
                frame_times = Some(times.clone());
                note = Some(ReadNote::new(format!(
                    "{}: skipped frame 0, Blender's rest frame (identical to frame 1)",
                    path.display()
                )));
            }
        }
    } else if blocks == frames && rest_frame == MddRestFrame::Skip {
        note = Some(ReadNote::with_hint(
            format!(
                "{}: no rest block to skip (as many blocks as frames, and the first two differ)",
                path.display()
            ),
            Hint::ChangesNothing(ReadOption::MddRestFrame),
        ));
    }
    if times.iter().any(|t| !t.is_finite()) {
        return Err(invalid(path, Problem::BadTiming));
    }
    let timing = timing_from_times(&times, frame_times);
    Ok((timing, note))
}

/// Maps an MDD file's frames (see [`crate::mapped`]): its big-endian floats are converted
/// into a spool in `dir`, and a rest block is dealt with as [`read_mdd`] does. Returns the
/// frames, N, the timing and the note; the positions are checked to be finite.
pub(crate) fn map_mdd(
    path: &Path,
    rest_frame: MddRestFrame,
    dir: &Path,
) -> Result<(MappedFrames, usize, Timing, Option<ReadNote>), FormatError> {
    let mut opened = open(path, Source::open(path)?)?;
    let points = opened.points;
    let mut frames = super::spool(opened.blocks * points, dir)?;
    if let Some(out) = frames.positions_mut() {
        super::read_positions_into::<BigEndian>(path, &mut opened.reader, out)?;
    }
    let (timing, note) = settle(path, rest_frame, opened, &mut frames)?;
    if let Some(k) = crate::animation::first_non_finite(frames.positions()) {
        let (frame, vertex) = (k / points, k % points);
        return Err(invalid(path, Problem::NonFinite { frame, vertex }));
    }
    Ok((frames, points, timing, note))
}
/// Infers frame rate and start frame from MDD times: `fps = 1 / (t1 - t0)` (snapped to a whole
/// number within 1e-3), `start_frame = t0 * fps` (snapped likewise), `sample_rate = 1`.
fn timing_from_times(times: &[f32], frame_times: Option<Vec<f32>>) -> Timing {
    let snap = |x: f64| {
        let r = x.round();
        if (x - r).abs() < 1e-3 { r } else { x }
    };
    let mut timing = Timing::default();
    if times.len() >= 2 {
        let dt = times[1] as f64 - times[0] as f64;
        if dt > 0.0 {
            timing.fps = snap(1.0 / dt) as f32;
        }
    }
    if let Some(&t0) = times.first() {
        timing.start_frame = snap(t0 as f64 * timing.fps as f64) as f32;
    }
    timing.frame_times = frame_times;
    timing
}

/// Writes an MDD file. Frame times are the stored ones when the cache came from an MDD with
/// as many times as frames, else `Timing::seconds(p)`.
pub fn write_mdd(path: &Path, cache: &Cache) -> Result<(), FormatError> {
    let scene = super::writer::Scene::bare();
    super::write_frames(super::CacheKind::Mdd, path, cache, &[], scene).map(|_| ())
}
