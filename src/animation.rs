//! The vertex animation: one mesh with fixed topology over P frames.

use std::fmt;

use crate::mapped::MappedFrames;
use crate::player::Asset;

/// Frame timing, kept as metadata so that writers can give it back.
///
/// Frame `p` (0-based) sits at frame number `start_frame + p * sample_rate`, that is at
/// `(start_frame + p * sample_rate) / fps` seconds.
#[derive(Clone, Debug, PartialEq)]
pub struct Timing {
    /// Number of the first frame (PC2 `startFrame`).
    pub start_frame: f32,
    /// Frames between two samples (PC2 `sampleRate`; 1 = every frame).
    pub sample_rate: f32,
    /// Frames per second, used to turn frame numbers into seconds (MDD stores seconds).
    pub fps: f32,
    /// Explicit per-sample times in seconds, when the source stored them (MDD). Writers of
    /// timed formats use them verbatim so that a round trip is exact.
    pub frame_times: Option<Vec<f32>>,
}

impl Default for Timing {
    fn default() -> Self {
        Timing {
            start_frame: 0.0,
            sample_rate: 1.0,
            fps: 24.0,
            frame_times: None,
        }
    }
}

impl From<flatskin_player::HeaderTiming> for Timing {
    /// The timing a `.fsk` header stores (no per-frame times).
    fn from(t: flatskin_player::HeaderTiming) -> Timing {
        Timing {
            start_frame: t.start_frame,
            sample_rate: t.sample_rate,
            fps: t.fps,
            frame_times: None,
        }
    }
}

impl Timing {
    /// Time of frame `p` in seconds: `frame_times[p]` when stored, else
    /// `(start_frame + p * sample_rate) / fps`.
    pub fn seconds(&self, p: usize) -> f32 {
        match &self.frame_times {
            Some(t) if p < t.len() => t[p],
            _ => (self.start_frame + p as f32 * self.sample_rate) / self.fps,
        }
    }

    /// Frame number of frame `p`: `start_frame + p * sample_rate`.
    pub fn frame_number(&self, p: usize) -> f64 {
        self.start_frame as f64 + p as f64 * self.sample_rate as f64
    }

    /// A track's timing as a cache keeps it: uniform, `start_frame = start * fps` at its rate;
    /// or its every key time, with the mean rate `(c - 1) / duration`.
    pub fn of_track(track: &flatskin_player::Track) -> Timing {
        match track.timing() {
            flatskin_player::TrackTiming::Uniform { fps, start } => Timing {
                start_frame: start * fps,
                sample_rate: 1.0,
                fps: *fps,
                frame_times: None,
            },
            flatskin_player::TrackTiming::Times(times) => Timing {
                start_frame: 0.0,
                sample_rate: 1.0,
                fps: (track.frames() - 1).max(1) as f32 / track.duration().max(f32::EPSILON),
                frame_times: Some(times.clone()),
            },
        }
    }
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

    /// The other axis.
    pub(crate) fn other(self) -> UpAxis {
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

/// A vertex cache: P frames of N positions, without topology (what PC2, MDD and OBJ sequences
/// hold). Positions are frame-major: vertex `i` of frame `p` is `positions[p * vertices + i]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Cache {
    /// Number of vertices N in every frame.
    pub vertices: usize,
    /// P * N positions, frame-major.
    pub positions: Vec<[f32; 3]>,
    /// Frame timing.
    pub timing: Timing,
}

impl Cache {
    /// Number of frames P.
    pub fn frames(&self) -> usize {
        self.positions.len().checked_div(self.vertices).unwrap_or(0)
    }

    /// The N positions of frame `p`.
    ///
    /// # Panics
    /// When `p >= self.frames()`.
    pub fn frame(&self, p: usize) -> &[[f32; 3]] {
        &self.positions[p * self.vertices..(p + 1) * self.vertices]
    }

    /// The first non-finite coordinate as `(frame, vertex)`, if any.
    pub fn first_non_finite(&self) -> Option<(usize, usize)> {
        first_non_finite(&self.positions)
            .map(|k| (k / self.vertices.max(1), k % self.vertices.max(1)))
    }
}

/// Index of the first position with a NaN or infinite coordinate.
pub(crate) fn first_non_finite(positions: &[[f32; 3]]) -> Option<usize> {
    positions
        .iter()
        .position(|v| !(v[0].is_finite() && v[1].is_finite() && v[2].is_finite()))
}

/// A triangle mesh: positions in file order and triangles indexing them (0-based).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions, in the order of the file's `v` lines.
    pub positions: Vec<[f32; 3]>,
    /// Triangles (polygons are fan-triangulated), 0-based vertex indices.
    pub triangles: Vec<[u32; 3]>,
}

/// Axis-aligned bounding box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    /// Per-axis minimum.
    pub min: [f32; 3],
    /// Per-axis maximum.
    pub max: [f32; 3],
}

impl Aabb {
    /// Bounding box of a set of points (`None` when empty).
    pub fn of(points: &[[f32; 3]]) -> Option<Aabb> {
        let first = *points.first()?;
        let mut b = Aabb {
            min: first,
            max: first,
        };
        for p in points {
            for a in 0..3 {
                b.min[a] = b.min[a].min(p[a]);
                b.max[a] = b.max[a].max(p[a]);
            }
        }
        Some(b)
    }

    /// Length of the diagonal, `|max - min|`, in f64.
    pub fn diagonal(&self) -> f64 {
        (0..3)
            .map(|a| {
                let e = self.max[a] as f64 - self.min[a] as f64;
                e * e
            })
            .sum::<f64>()
            .sqrt()
    }
}

impl fmt::Display for Aabb {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "[{:.6}, {:.6}, {:.6}] .. [{:.6}, {:.6}, {:.6}]",
            self.min[0], self.min[1], self.min[2], self.max[0], self.max[1], self.max[2]
        )
    }
}

/// Why an [`Animation`] could not be assembled.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AnimationError {
    /// The rest pose has no vertices.
    #[error("the mesh has no vertices")]
    NoVertices,
    /// The cache has no frames.
    #[error("the animation has no frames")]
    NoFrames,
    /// Frames and rest pose disagree on N.
    #[error("frames have {frames} vertices but the rest mesh has {rest}")]
    VertexCountMismatch {
        /// Vertices in the rest mesh.
        rest: usize,
        /// Vertices per frame.
        frames: usize,
    },
    /// A triangle references a vertex that does not exist.
    #[error("triangle {triangle} references vertex {index}, but there are only {vertices}")]
    FaceIndexOutOfRange {
        /// Index of the triangle.
        triangle: usize,
        /// The offending 0-based vertex index.
        index: u32,
        /// Number of vertices.
        vertices: usize,
    },
    /// The positions are not a whole number of frames.
    #[error("{positions} positions are not whole frames of {vertices} vertices")]
    PartialFrame {
        /// Positions given.
        positions: usize,
        /// Vertices per frame.
        vertices: usize,
    },
    /// Tracks, meshes or attributes that do not fit the frames or the triangles.
    #[error("{0}")]
    Asset(String),
    /// A coordinate is NaN or infinite.
    #[error("non-finite coordinate at frame {frame}, vertex {vertex}")]
    NonFinite {
        /// Frame (0-based), or `None` for the rest pose.
        frame: FrameRef,
        /// Vertex index (0-based).
        vertex: usize,
    },
}

/// Names either the rest pose or a frame, in messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameRef {
    /// The rest pose.
    Rest,
    /// Frame `p` (0-based).
    Frame(usize),
}

impl fmt::Display for FrameRef {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FrameRef::Rest => write!(f, "rest"),
            FrameRef::Frame(p) => write!(f, "{p}"),
        }
    }
}

/// A vertex animation: a rest pose with triangles (fixed topology) and P frames of the same N
/// vertices, plus frame timing. The frames are in memory, or read through a map of a file
/// ([`MappedFrames`], for clips larger than memory): [`Animation::positions`] and
/// [`Animation::frame`] serve both alike.
#[derive(Debug)]
pub struct Animation {
    /// Rest (reference) pose, N positions.
    rest: Vec<[f32; 3]>,
    /// Triangles over the N vertices (may be empty when the source had no faces).
    triangles: Vec<[u32; 3]>,
    /// P * N positions, frame-major: vertex `i` of frame `p` is `positions[p * N + i]`.
    positions: FrameStore,
    /// Frame timing.
    timing: Timing,
    /// Tracks, meshes, attributes, materials and images (empty: one unnamed animation of
    /// bare geometry).
    asset: Asset,
    /// The axis that points up in its coordinates.
    up: UpAxis,
}

/// Where an animation's frames are.
#[derive(Debug)]
enum FrameStore {
    Memory(Vec<[f32; 3]>),
    Mapped(MappedFrames),
}

impl FrameStore {
    fn positions(&self) -> &[[f32; 3]] {
        match self {
            FrameStore::Memory(v) => v,
            FrameStore::Mapped(m) => m.positions(),
        }
    }
}

/// A copy holds its frames in memory, whatever the original did.
impl Clone for Animation {
    fn clone(&self) -> Self {
        Animation {
            rest: self.rest.clone(),
            triangles: self.triangles.clone(),
            positions: FrameStore::Memory(self.positions().to_vec()),
            timing: self.timing.clone(),
            asset: self.asset.clone(),
            up: self.up,
        }
    }
}

/// Equal when the rest mesh, the frames, the timing, the asset and the up axis are, wherever
/// the frames are kept.
impl PartialEq for Animation {
    fn eq(&self, other: &Self) -> bool {
        self.rest == other.rest
            && self.triangles == other.triangles
            && self.positions() == other.positions()
            && self.timing == other.timing
            && self.asset == other.asset
            && self.up == other.up
    }
}

impl Animation {
    /// The rest (reference) pose: N positions.
    pub fn rest(&self) -> &[[f32; 3]] {
        &self.rest
    }

    /// The triangles over the N vertices (empty when the source had no faces).
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    /// The frame timing.
    pub fn timing(&self) -> &Timing {
        &self.timing
    }

    /// Assembles an animation from a rest mesh and a cache, checking that they agree
    /// (same N, triangle indices in range, every coordinate finite, at least one frame).
    pub fn new(mesh: Mesh, cache: Cache) -> Result<Animation, AnimationError> {
        let Cache {
            vertices,
            positions,
            timing,
        } = cache;
        Animation::assemble(mesh, vertices, FrameStore::Memory(positions), timing, true)
    }

    /// Assembles an animation whose frames (`vertices` positions each, frame-major) are read
    /// through a map, with the checks of [`Animation::new`]; also an error when the mapped
    /// positions are not whole frames.
    pub fn mapped(
        mesh: Mesh,
        vertices: usize,
        frames: MappedFrames,
        timing: Timing,
    ) -> Result<Animation, AnimationError> {
        Animation::mapped_with(mesh, vertices, frames, timing, true)
    }

    /// [`Animation::mapped`] for frames a reader has already checked to be finite: a second
    /// scan would read a file larger than memory from disk once more.
    pub(crate) fn mapped_finite(
        mesh: Mesh,
        vertices: usize,
        frames: MappedFrames,
        timing: Timing,
    ) -> Result<Animation, AnimationError> {
        Animation::mapped_with(mesh, vertices, frames, timing, false)
    }

    fn mapped_with(
        mesh: Mesh,
        vertices: usize,
        frames: MappedFrames,
        timing: Timing,
        scan: bool,
    ) -> Result<Animation, AnimationError> {
        let positions = frames.positions().len();
        if vertices > 0 && !positions.is_multiple_of(vertices) {
            return Err(AnimationError::PartialFrame {
                positions,
                vertices,
            });
        }
        Animation::assemble(mesh, vertices, FrameStore::Mapped(frames), timing, scan)
    }

    /// The checks of [`Animation::new`]; the frames' scan for non-finite values only with
    /// `scan`.
    fn assemble(
        mesh: Mesh,
        vertices: usize,
        positions: FrameStore,
        timing: Timing,
        scan: bool,
    ) -> Result<Animation, AnimationError> {
        let n = mesh.positions.len();
        if n == 0 {
            return Err(AnimationError::NoVertices);
        }
        if vertices != n {
            return Err(AnimationError::VertexCountMismatch {
                rest: n,
                frames: vertices,
            });
        }
        if positions.positions().is_empty() {
            return Err(AnimationError::NoFrames);
        }
        for (t, tri) in mesh.triangles.iter().enumerate() {
            if let Some(&index) = tri.iter().find(|&&k| k as usize >= n) {
                return Err(AnimationError::FaceIndexOutOfRange {
                    triangle: t,
                    index,
                    vertices: n,
                });
            }
        }
        if let Some(vertex) = first_non_finite(&mesh.positions) {
            return Err(AnimationError::NonFinite {
                frame: FrameRef::Rest,
                vertex,
            });
        }
        if let Some(k) = first_non_finite(positions.positions()).filter(|_| scan) {
            return Err(AnimationError::NonFinite {
                frame: FrameRef::Frame(k / n),
                vertex: k % n,
            });
        }
        Ok(Animation {
            rest: mesh.positions,
            triangles: mesh.triangles,
            positions,
            timing,
            asset: Asset::default(),
            up: UpAxis::Y,
        })
    }

    /// The same animation carrying `asset` (its tracks, meshes, attributes, materials and
    /// images), checked against its frames and triangles.
    pub fn with_asset(mut self, asset: Asset) -> Result<Animation, AnimationError> {
        asset
            .fits(self.frames(), self.triangles.len())
            .map_err(|e| AnimationError::Asset(e.to_string()))?;
        self.asset = asset;
        Ok(self)
    }

    /// Tracks, meshes, attributes, materials and images (empty for bare geometry).
    pub fn asset(&self) -> &Asset {
        &self.asset
    }

    /// The axis that points up in its coordinates (Y unless the source said Z, or the
    /// frames were turned to Z).
    pub fn up_axis(&self) -> UpAxis {
        self.up
    }

    /// The same animation with `up` as its up axis (its coordinates are not turned).
    pub fn with_up_axis(mut self, up: UpAxis) -> Animation {
        self.up = up;
        self
    }

    /// Track `name` of the asset alone: its frames, at its timing, with the asset less its
    /// tracks; `None` when the asset has no track of that name.
    pub fn track(&self, name: &str) -> Option<Animation> {
        let t = self.asset.track(name)?;
        let n = self.vertices();
        let cache = Cache {
            vertices: n,
            positions: self.positions()[t.first() * n..(t.first() + t.frames()) * n].to_vec(),
            timing: Timing::of_track(t),
        };
        let a = &self.asset;
        let asset = Asset::new(
            Vec::new(),
            a.parts().cloned(),
            a.attributes().to_vec(),
            a.materials().map(str::to_string),
            a.images().to_vec(),
            t.frames(),
            self.triangles.len(),
        )
        .expect("the asset fitted the whole animation");
        let one = Animation::new(self.mesh(), cache).expect("a part of a valid animation");
        let one = one
            .with_asset(asset)
            .expect("the asset fitted the whole animation");
        Some(one.with_up_axis(self.up))
    }

    /// All P * N positions, frame-major: vertex `i` of frame `p` is `positions()[p * N + i]`.
    pub fn positions(&self) -> &[[f32; 3]] {
        self.positions.positions()
    }

    /// True when the frames are read through a map of a file rather than held in memory.
    pub fn is_mapped(&self) -> bool {
        matches!(self.positions, FrameStore::Mapped(_))
    }

    /// Number of vertices N.
    pub fn vertices(&self) -> usize {
        self.rest.len()
    }

    /// Number of frames P.
    pub fn frames(&self) -> usize {
        self.positions().len() / self.rest.len().max(1)
    }

    /// The N positions of frame `p`.
    ///
    /// # Panics
    /// When `p >= self.frames()`.
    pub fn frame(&self, p: usize) -> &[[f32; 3]] {
        let n = self.vertices();
        &self.positions()[p * n..(p + 1) * n]
    }

    /// Bounding box of the rest pose.
    pub fn rest_bounds(&self) -> Aabb {
        Aabb::of(&self.rest).unwrap_or(Aabb {
            min: [0.0; 3],
            max: [0.0; 3],
        })
    }

    /// Bounding box over all frames.
    pub fn frame_bounds(&self) -> Aabb {
        Aabb::of(self.positions()).unwrap_or(self.rest_bounds())
    }

    /// The rest mesh (rest pose and triangles).
    pub fn mesh(&self) -> Mesh {
        Mesh {
            positions: self.rest.clone(),
            triangles: self.triangles.clone(),
        }
    }

    /// The frames as a cache (positions and timing, without topology).
    pub fn to_cache(&self) -> Cache {
        Cache {
            vertices: self.vertices(),
            positions: self.positions().to_vec(),
            timing: self.timing.clone(),
        }
    }
}
