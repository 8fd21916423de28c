//! Writing a cache frame by frame ([`CacheWriter`]): PC2, MDD and OBJ sequences, with no
//! more than one frame held, so a decoder can write frames as they come out. Files appear
//! whole or not at all: PC2 and MDD are written to a temporary file beside the target and
//! renamed into place by [`CacheWriter::finish`] (dropped unfinished, the temporary is
//! removed); an OBJ sequence writes each frame's file the same way.
//!
//! A writer declares its frame count up front (PC2 and MDD headers carry it). When fewer
//! frames arrive, for instance because the decoding stopped at a truncated file, `finish`
//! writes a file of the frames that did arrive: PC2 has its sample count rewritten in place;
//! MDD, whose frame times precede the positions, is copied once more with the shorter table.

use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use byteorder::{BigEndian, LittleEndian, WriteBytesExt};

use super::alembic_out::AlembicWriter;
use super::sequence::sequence_names;
use super::split::OutScene;
use super::usd_out::UsdWriter;
use super::{CacheKind, FormatError, Problem, invalid, io_err};
use crate::animation::{Timing, UpAxis};
use crate::player::Asset;

/// A file being written under a temporary name beside its target.
pub(crate) struct Partial {
    target: PathBuf,
    temporary: PathBuf,
    file: Option<BufWriter<File>>,
    /// Renamed into place: nothing to clean up.
    committed: bool,
}

impl Partial {
    /// Creates the temporary file for `target`.
    pub(crate) fn create(target: &Path) -> Result<Partial, FormatError> {
        let name = target
            .file_name()
            .ok_or_else(|| {
                io_err(
                    target,
                    std::io::Error::new(std::io::ErrorKind::InvalidInput, "not a file name"),
                )
            })?
            .to_string_lossy();
        let folder = target
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        // Unique within the process too: a writer may copy one temporary into another.
        static SERIAL: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let serial = SERIAL.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let temporary = folder.join(format!(".{name}.{}.{serial}.partial", std::process::id()));
        let file = File::create(&temporary).map_err(|e| io_err(target, e))?;
        Ok(Partial {
            target: target.to_path_buf(),
            temporary,
            file: Some(BufWriter::new(file)),
            committed: false,
        })
    }

    /// Where the file is until it is committed.
    pub(crate) fn temporary(&self) -> &Path {
        &self.temporary
    }

    /// The buffered file.
    pub(crate) fn file(&mut self) -> &mut BufWriter<File> {
        self.file.as_mut().expect("open until committed")
    }

    /// Overwrites bytes already written, from offset `at`, with `bytes` (a header field known
    /// only at the end); writing carries on at the end of the file.
    pub(crate) fn patch(&mut self, at: u64, bytes: &[u8]) -> std::io::Result<()> {
        let w = self.file();
        w.flush()?;
        let f = w.get_mut();
        f.seek(SeekFrom::Start(at))?;
        f.write_all(bytes)?;
        f.seek(SeekFrom::End(0))?;
        Ok(())
    }

    /// Flushes, syncs and renames the file into place.
    pub(crate) fn commit(mut self) -> std::io::Result<()> {
        let mut w = self.file.take().expect("open until committed");
        w.flush()?;
        w.get_ref().sync_all()?;
        drop(w);
        std::fs::rename(&self.temporary, &self.target)?;
        self.committed = true;
        Ok(())
    }
}

impl Drop for Partial {
    fn drop(&mut self) {
        if !self.committed {
            drop(self.file.take());
            let _ = std::fs::remove_file(&self.temporary);
        }
    }
}

/// Where the frames go.
enum Sink {
    Pc2(Partial),
    Mdd(Partial),
    /// A stream (standard output): PC2 or MDD, its header written first, never revisited.
    Stream {
        out: Box<dyn Write>,
        big_endian: bool,
    },
    Sequence {
        names: Vec<PathBuf>,
        triangles: Vec<[u32; 3]>,
    },
    /// With `true`: Z-up frames, turned to Alembic's Y up.
    Alembic(super::alembic_out::AlembicWriter, bool),
    Usd(UsdWriter),
}

/// What the scene formats (Alembic, USD) write besides the frames and faces: the asset, and
/// the axis up in the frames' coordinates.
pub(crate) struct Scene<'a> {
    /// `None`: bare geometry.
    pub asset: Option<&'a Asset>,
    pub up: UpAxis,
}

impl Scene<'static> {
    /// No asset, Y up: for the formats that keep positions alone.
    pub(crate) fn bare() -> Scene<'static> {
        Scene {
            asset: None,
            up: UpAxis::Y,
        }
    }
}

/// A cache written frame by frame (see the module documentation).
pub struct CacheWriter {
    path: PathBuf,
    sink: Sink,
    vertices: usize,
    declared: usize,
    written: usize,
}

/// PC2 header bytes before the sample count.
const PC2_SAMPLES_AT: u64 = 28;

impl CacheWriter {
    /// Starts writing `frames` frames of `vertices` vertices to `path` (PC2, MDD, or an OBJ
    /// sequence, which takes `triangles`; by the path as [`CacheKind::of_output`] reads it),
    /// with the frame timing `timing` (PC2: start frame and rate; MDD: each frame's time;
    /// a sequence: the frame numbers in its names). Alembic and USD get the faces and no
    /// more: [`CacheWriter::create_scene`] gives them the asset.
    pub fn create(
        path: &Path,
        vertices: usize,
        frames: usize,
        timing: &Timing,
        triangles: &[[u32; 3]],
    ) -> Result<CacheWriter, FormatError> {
        let kind = CacheKind::of_output(path)?;
        let scene = Scene::bare();
        CacheWriter::of_kind(kind, path, vertices, frames, timing, triangles, scene)
    }

    /// [`CacheWriter::create`] with the asset the frames belong to and the axis up in their
    /// coordinates: Alembic (`.abc`) and USD (`.usda` text, `.usdc` and `.usd` binary) write
    /// the asset's meshes, UV sets, normals, colours and materials (USD also
    /// its textures, beside the layer); the other formats take the positions alone. USD says
    /// `up` as its `upAxis`; Alembic files are Y up, so Z-up frames (and normals) are turned
    /// to Y up there, `(x, y, z) -> (x, z, -y)`.
    pub fn create_scene(
        path: &Path,
        vertices: usize,
        frames: usize,
        timing: &Timing,
        triangles: &[[u32; 3]],
        asset: &Asset,
        up: UpAxis,
    ) -> Result<CacheWriter, FormatError> {
        let kind = CacheKind::of_output(path)?;
        let scene = Scene {
            asset: Some(asset),
            up,
        };
        CacheWriter::of_kind(kind, path, vertices, frames, timing, triangles, scene)
    }

    /// [`CacheWriter::create`] in the format `kind`, whatever the path's extension.
    pub(crate) fn of_kind(
        kind: CacheKind,
        path: &Path,
        vertices: usize,
        frames: usize,
        timing: &Timing,
        triangles: &[[u32; 3]],
        scene: Scene<'_>,
    ) -> Result<CacheWriter, FormatError> {
        let empty = Asset::default();
        let (asset, up) = (scene.asset.unwrap_or(&empty), scene.up);
        let count = |what, value| super::header_count(path, what, value);
        let description = format!("flatskin {}", env!("CARGO_PKG_VERSION"));
        let sink = match kind {
            CacheKind::Pc2 => {
                let (points, samples) =
                    (count("numPoints", vertices)?, count("numSamples", frames)?);
                let mut partial = Partial::create(path)?;
                pc2_header(partial.file(), points, samples, timing).map_err(|e| io_err(path, e))?;
                Sink::Pc2(partial)
            }
            CacheKind::Mdd => {
                let (points, count) = (count("numPoints", vertices)?, count("numFrames", frames)?);
                let mut partial = Partial::create(path)?;
                mdd_header(partial.file(), points, count, frames, timing)
                    .map_err(|e| io_err(path, e))?;
                Sink::Mdd(partial)
            }
            CacheKind::ObjSequence => Sink::Sequence {
                names: sequence_names(path, frames, timing),
                triangles: triangles.to_vec(),
            },
            CacheKind::Alembic => {
                // Alembic has no up axis: its files are Y up, so Z-up frames are turned.
                let mut scene = OutScene::new(vertices, triangles, asset);
                let turn = up == UpAxis::Z;
                if turn {
                    scene.turn(UpAxis::Z, UpAxis::Y);
                }
                let w = AlembicWriter::create(path, &scene, timing, &description)?;
                Sink::Alembic(w, turn)
            }
            CacheKind::Usd => {
                let scene = OutScene::new(vertices, triangles, asset);
                // Text for `.usda`; the crate form for `.usdc` and `.usd`, as USD writes it.
                let text = super::detection::lowercase_extension(path).as_deref() == Some("usda");
                let w = UsdWriter::create(path, scene, timing, &description, !text, up)?;
                Sink::Usd(w)
            }
            CacheKind::Gltf => {
                return Err(invalid(
                    path,
                    Problem::UnknownFormat {
                        hint: "flatskin reads glTF caches but writes a skinned glTF with `flatskin export`: write .abc, .usda, .pc2, .mdd or an OBJ sequence here",
                    },
                ));
            }
        };
        Ok(CacheWriter {
            path: path.to_path_buf(),
            sink,
            vertices,
            declared: frames,
            written: 0,
        })
    }

    /// Starts writing `frames` frames of `vertices` vertices to a stream, `out` (standard
    /// output, named `name` in messages), as PC2, or as MDD when `mdd`. The header declares
    /// `frames` frames and cannot be corrected later: if fewer arrive, the stream is short,
    /// and the caller must say so (a failing exit).
    pub fn to_stream(
        out: Box<dyn Write>,
        name: &Path,
        mdd: bool,
        vertices: usize,
        frames: usize,
        timing: &Timing,
    ) -> Result<CacheWriter, FormatError> {
        let count = |what, value| super::header_count(name, what, value);
        let mut out = out;
        if mdd {
            let (points, count) = (count("numPoints", vertices)?, count("numFrames", frames)?);
            mdd_header(&mut out, points, count, frames, timing).map_err(|e| io_err(name, e))?;
        } else {
            let (points, samples) = (count("numPoints", vertices)?, count("numSamples", frames)?);
            pc2_header(&mut out, points, samples, timing).map_err(|e| io_err(name, e))?;
        }
        Ok(CacheWriter {
            path: name.to_path_buf(),
            sink: Sink::Stream {
                out,
                big_endian: mdd,
            },
            vertices,
            declared: frames,
            written: 0,
        })
    }

    /// Frames written so far.
    pub fn written(&self) -> usize {
        self.written
    }

    /// Writes the next frame (`vertices` positions); refuses a frame of another size or one
    /// past the declared count.
    pub fn write_frame(&mut self, frame: &[[f32; 3]]) -> Result<(), FormatError> {
        if frame.len() != self.vertices || self.written >= self.declared {
            return Err(io_err(
                &self.path,
                std::io::Error::new(
                    std::io::ErrorKind::InvalidInput,
                    format!(
                        "frame {} of {} vertices, for a cache of {} frames of {} vertices",
                        self.written,
                        frame.len(),
                        self.declared,
                        self.vertices
                    ),
                ),
            ));
        }
        let path = &self.path;
        match &mut self.sink {
            Sink::Pc2(partial) => {
                write_floats::<LittleEndian>(partial.file(), frame).map_err(|e| io_err(path, e))?
            }
            Sink::Mdd(partial) => {
                write_floats::<BigEndian>(partial.file(), frame).map_err(|e| io_err(path, e))?
            }
            Sink::Stream { out, big_endian } => if *big_endian {
                write_floats::<BigEndian>(out, frame)
            } else {
                write_floats::<LittleEndian>(out, frame)
            }
            .map_err(|e| io_err(path, e))?,
            Sink::Sequence { names, triangles } => {
                let name = &names[self.written];
                if let Some(parent) = name.parent().filter(|p| !p.as_os_str().is_empty())
                    && (self.written == 0 || !parent.is_dir())
                {
                    std::fs::create_dir_all(parent).map_err(|e| io_err(parent, e))?;
                }
                super::obj::write_obj(name, frame, triangles)?;
            }
            Sink::Alembic(w, false) => w.write_frame(frame)?,
            Sink::Alembic(w, true) => {
                let turned: Vec<[f32; 3]> = frame
                    .iter()
                    .map(|&v| UpAxis::Z.rotate(UpAxis::Y, v))
                    .collect();
                w.write_frame(&turned)?
            }
            Sink::Usd(w) => w.write_frame(frame)?,
        }
        self.written += 1;
        Ok(())
    }

    /// Completes the cache with the frames written (a shorter header when fewer than declared
    /// arrived) and returns the files written.
    pub fn finish(self) -> Result<Vec<PathBuf>, FormatError> {
        let CacheWriter {
            path,
            sink,
            vertices,
            declared,
            written,
        } = self;
        let short = written < declared;
        let err = |e| io_err(&path, e);
        match sink {
            Sink::Stream { mut out, .. } => {
                out.flush().map_err(err)?;
                Ok(vec![path])
            }
            Sink::Pc2(mut partial) => {
                if short {
                    partial
                        .patch(PC2_SAMPLES_AT, &(written as i32).to_le_bytes())
                        .map_err(err)?;
                }
                partial.commit().map_err(err)?;
                Ok(vec![path])
            }
            Sink::Mdd(mut partial) => {
                if !short {
                    partial.commit().map_err(err)?;
                    return Ok(vec![path]);
                }
                // Copy header, the first `written` times and the frames into a new file.
                partial.file().flush().map_err(err)?;
                let mut old = File::open(&partial.temporary).map_err(err)?;
                let mut times = vec![0u8; 4 * written];
                old.seek(SeekFrom::Start(8)).map_err(err)?;
                std::io::Read::read_exact(&mut old, &mut times).map_err(err)?;
                old.seek(SeekFrom::Start(8 + 4 * declared as u64))
                    .map_err(err)?;
                drop(partial.file.take());
                let mut fresh = Partial::create(&path)?;
                let w = fresh.file();
                w.write_i32::<BigEndian>(written as i32).map_err(err)?;
                w.write_i32::<BigEndian>(vertices as i32).map_err(err)?;
                w.write_all(&times).map_err(err)?;
                let bytes = 12 * (vertices * written) as u64;
                let copied =
                    std::io::copy(&mut std::io::Read::take(&mut old, bytes), w).map_err(err)?;
                if copied != bytes {
                    return Err(err(std::io::ErrorKind::UnexpectedEof.into()));
                }
                drop(old);
                drop(partial);
                fresh.commit().map_err(err)?;
                Ok(vec![path])
            }
            Sink::Sequence { mut names, .. } => {
                names.truncate(written);
                Ok(names)
            }
            Sink::Alembic(w, _) => {
                w.finish()?;
                Ok(vec![path])
            }
            Sink::Usd(w) => {
                w.finish()?;
                Ok(vec![path])
            }
        }
    }
}

/// A PC2 header: signature, version 1, the counts and the timing.
fn pc2_header(
    w: &mut impl Write,
    points: i32,
    samples: i32,
    timing: &Timing,
) -> std::io::Result<()> {
    w.write_all(b"POINTCACHE2\0")?;
    w.write_i32::<LittleEndian>(1)?;
    w.write_i32::<LittleEndian>(points)?;
    w.write_f32::<LittleEndian>(timing.start_frame)?;
    w.write_f32::<LittleEndian>(timing.sample_rate)?;
    w.write_i32::<LittleEndian>(samples)
}

/// An MDD header: the counts, then every frame's time in seconds.
fn mdd_header(
    w: &mut impl Write,
    points: i32,
    count: i32,
    frames: usize,
    timing: &Timing,
) -> std::io::Result<()> {
    w.write_i32::<BigEndian>(count)?;
    w.write_i32::<BigEndian>(points)?;
    for p in 0..frames {
        w.write_f32::<BigEndian>(timing.seconds(p))?;
    }
    Ok(())
}

/// A frame's coordinates as f32 in byte order `B`, into one buffer and one write.
fn write_floats<B: byteorder::ByteOrder>(
    w: &mut impl Write,
    frame: &[[f32; 3]],
) -> std::io::Result<()> {
    let mut bytes = vec![0u8; 12 * frame.len()];
    for (chunk, v) in bytes.chunks_exact_mut(12).zip(frame) {
        for a in 0..3 {
            B::write_f32(&mut chunk[4 * a..4 * a + 4], v[a]);
        }
    }
    w.write_all(&bytes)
}
