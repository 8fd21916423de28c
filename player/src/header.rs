//! The file's start and its `HEAD` chunk (`format-spec.md`, sections 2 and 4): signature,
//! version rule, the counts N, P, h, G, T with the format's limits, timing, and the codings.

use crate::error::DecodeError;

/// The 8 signature bytes, `\x89FSK\r\n\x1a\n`.
pub const SIGNATURE: [u8; 8] = [0x89, b'F', b'S', b'K', 0x0D, 0x0A, 0x1A, 0x0A];
/// Major version written and read.
pub const MAJOR: u16 = 1;
/// Minor version written: 1.1 adds the quantised codings and the `tric` topology chunk, 1.2
/// the position layer, 1.3 weight coding 2 (quantised weights finer than 16 bits), 1.4 the
/// asset chunks (tracks, meshes, attributes, materials, images), 1.5 texture coordinates
/// kept V up (attribute kind 3) and the up axis (`HEAD` byte 35), 1.6 position codings 3 and
/// 4 (segmented, rANS-coded), 1.7 position codings 5 and 6 (segmented, a fixed work a
/// vertex). An encoder marks each file with the oldest version that holds what it uses
/// ([`MINOR_WITH_SEGMENTS`], [`MINOR_WITH_UP`], [`MINOR_WITH_ASSET`],
/// [`MINOR_WITHOUT_ASSET`]), so older decoders read them as before.
pub const MINOR: u16 = 7;

/// Minor version of a file with position coding 3 or 4 and no 1.7 position coding.
pub const MINOR_WITH_SEGMENTS: u16 = 6;

/// Minor version of a file with V-up texture coordinates or a Z up axis, and no 1.6
/// position coding.
pub const MINOR_WITH_UP: u16 = 5;

/// Minor version of a file with asset chunks, neither 1.5 addition (V-up texture
/// coordinates, a Z up axis) and no 1.6 position coding.
pub const MINOR_WITH_ASSET: u16 = 4;

/// Minor version of a file without the 1.4 asset chunks.
pub const MINOR_WITHOUT_ASSET: u16 = 3;

/// Largest vertex count N.
pub const MAX_VERTICES: u64 = 1 << 26;
/// Largest frame count P.
pub const MAX_FRAMES: u64 = 1 << 24;
/// Largest handle count h.
pub const MAX_HANDLES: u64 = 4096;
/// Largest `N * h`.
pub const MAX_WEIGHTS: u64 = 1 << 28;
/// Largest group size G.
pub const MAX_GROUP: u64 = 4096;
/// Largest triangle count T.
pub const MAX_TRIANGLES: u64 = 1 << 28;
/// Largest chunk payload, bytes.
pub const MAX_CHUNK: u64 = 1 << 30;
/// Bytes of the `HEAD` payload in version 1.x (a later minor may write more; readers read
/// these).
pub const HEAD_LEN: usize = 36;
/// Largest magnitude of a quantised integer (rest grid, matrices): values stay exact in f32.
pub const MAX_QUANTISED: i64 = 1 << 24;
/// Largest weight precision of weight coding 1, bits.
pub const MAX_WEIGHT_BITS: u8 = 16;
/// Largest weight precision of weight coding 2, bits: `q 2^-b` stays exact in f32.
pub const MAX_FINE_WEIGHT_BITS: u8 = 24;

/// How the weights are stored (`HEAD` byte 32).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum WeightCoding {
    /// Coding 0: dense N x h float32.
    DenseF32,
    /// Coding 1 (1.1): at most K influences per vertex, integers on the simplex, precision
    /// 1 ..= 16 bits.
    SparseQuantised,
    /// Coding 2 (1.3): coding 1's payload with precision 1 ..= 24 bits, for rigs whose handles
    /// spread far around the mesh (a weight step moves a vertex by the step times the
    /// distance between the handles it blends).
    SparseQuantisedFine,
}

/// How the handle matrices are stored (`HEAD` byte 33).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MatrixCoding {
    /// Coding 0: float32.
    F32,
    /// Coding 1 (1.1): integers on per-group steps, predicted within the group.
    Quantised,
}

/// How the rest positions are stored (`HEAD` byte 34).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum RestCoding {
    /// Coding 0: float32.
    F32,
    /// Coding 1 (1.1): a uniform grid.
    Grid,
}

impl WeightCoding {
    /// The coding's name: `dense-f32`, `sparse-quantised` or `sparse-quantised-fine`.
    pub fn name(self) -> &'static str {
        match self {
            WeightCoding::DenseF32 => "dense-f32",
            WeightCoding::SparseQuantised => "sparse-quantised",
            WeightCoding::SparseQuantisedFine => "sparse-quantised-fine",
        }
    }

    /// The largest weight precision of a quantised coding, bits (0 for dense f32).
    pub fn max_bits(self) -> u8 {
        match self {
            WeightCoding::DenseF32 => 0,
            WeightCoding::SparseQuantised => MAX_WEIGHT_BITS,
            WeightCoding::SparseQuantisedFine => MAX_FINE_WEIGHT_BITS,
        }
    }

    /// The quantised coding for weights of `bits` bits: coding 1 when it can hold them (so
    /// that 1.1 and 1.2 decoders read the file), else coding 2.
    pub fn quantised(bits: u8) -> WeightCoding {
        if bits <= MAX_WEIGHT_BITS {
            WeightCoding::SparseQuantised
        } else {
            WeightCoding::SparseQuantisedFine
        }
    }
}

impl MatrixCoding {
    /// The coding's name: `f32` or `quantised-predicted`.
    pub fn name(self) -> &'static str {
        match self {
            MatrixCoding::F32 => "f32",
            MatrixCoding::Quantised => "quantised-predicted",
        }
    }
}

impl RestCoding {
    /// The coding's name: `f32` or `grid`.
    pub fn name(self) -> &'static str {
        match self {
            RestCoding::F32 => "f32",
            RestCoding::Grid => "grid",
        }
    }
}

/// The coding of each part of the rig (`HEAD` bytes 32..35).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Codings {
    /// Weights.
    pub weights: WeightCoding,
    /// Handle matrices.
    pub matrices: MatrixCoding,
    /// Rest positions.
    pub rest: RestCoding,
}

impl Codings {
    /// Everything float32 (the 1.0 codings).
    pub const F32: Codings = Codings {
        weights: WeightCoding::DenseF32,
        matrices: MatrixCoding::F32,
        rest: RestCoding::F32,
    };

    /// The three coding bytes.
    pub fn to_bytes(self) -> [u8; 3] {
        [
            match self.weights {
                WeightCoding::DenseF32 => 0,
                WeightCoding::SparseQuantised => 1,
                WeightCoding::SparseQuantisedFine => 2,
            },
            match self.matrices {
                MatrixCoding::F32 => 0,
                MatrixCoding::Quantised => 1,
            },
            match self.rest {
                RestCoding::F32 => 0,
                RestCoding::Grid => 1,
            },
        ]
    }

    /// True when any part uses a coding that version 1.0 did not have.
    pub fn needs_minor_1(self) -> bool {
        self.to_bytes().iter().any(|&c| c > 0)
    }
}

/// Frame timing as the file stores it: metadata for writers and players, never used to
/// decode (`format-spec.md`, `HEAD`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeaderTiming {
    /// Number of the first frame (PC2 `startFrame`).
    pub start_frame: f32,
    /// Frames between samples (PC2 `sampleRate`); 0 means unknown.
    pub sample_rate: f32,
    /// Frames per second; 0 or less means unknown (a player picks its own rate).
    pub fps: f32,
}

/// The `HEAD` chunk: counts, timing and codings, checked against the format's limits.
#[derive(Clone, Debug, PartialEq)]
pub struct Header {
    version: (u16, u16),
    vertices: usize,
    frames: usize,
    handles: usize,
    frames_per_group: usize,
    triangles: usize,
    timing: HeaderTiming,
    codings: Codings,
    z_up: bool,
}

fn limit(field: &'static str, value: u64, min: u64, max: u64) -> Result<u64, DecodeError> {
    if value < min || value > max {
        Err(DecodeError::Limit {
            field,
            value,
            limit: max,
        })
    } else {
        Ok(value)
    }
}

/// The format's ranges of N, P, h, G and T (and N h).
fn check_counts([n, p, h, g, t]: [u64; 5]) -> Result<(), DecodeError> {
    limit("vertices", n, 1, MAX_VERTICES)?;
    limit("frames", p, 1, MAX_FRAMES)?;
    limit("handles", h, 1, MAX_HANDLES)?;
    limit("vertices x handles", n * h, 1, MAX_WEIGHTS)?;
    limit("frames per group", g, 1, MAX_GROUP)?;
    limit("triangles", t, 0, MAX_TRIANGLES)?;
    Ok(())
}

impl Header {
    /// A header for version `MAJOR.MINOR` (what the encoder writes), checking every count against the format's limits (N, P, h >= 1, G >= 1) and that the timing is
    /// finite.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        vertices: usize,
        frames: usize,
        handles: usize,
        frames_per_group: usize,
        triangles: usize,
        timing: HeaderTiming,
        codings: Codings,
    ) -> Result<Header, DecodeError> {
        check_counts([vertices, frames, handles, frames_per_group, triangles].map(|x| x as u64))?;
        if !(timing.start_frame.is_finite()
            && timing.sample_rate.is_finite()
            && timing.fps.is_finite())
        {
            return Err(DecodeError::malformed(
                &crate::chunk::HEAD,
                12,
                "non-finite timing",
            ));
        }
        Ok(Header {
            version: (MAJOR, MINOR),
            vertices,
            frames,
            handles,
            frames_per_group,
            triangles,
            timing,
            codings,
            z_up: false,
        })
    }

    /// The same header stating that the coordinates are Z up (`z_up`) or Y up (1.5, `HEAD`
    /// byte 35).
    pub fn with_z_up(mut self, z_up: bool) -> Header {
        self.z_up = z_up;
        self
    }

    /// The coordinates are Z up (Blender's, USD stages that say so); `false`: Y up (glTF's,
    /// Alembic's), or a file older than 1.5, which does not say.
    pub fn z_up(&self) -> bool {
        self.z_up
    }

    /// Format version (major, minor) of the file.
    pub fn version(&self) -> (u16, u16) {
        self.version
    }
    /// N, vertices.
    pub fn vertices(&self) -> usize {
        self.vertices
    }
    /// P, frames.
    pub fn frames(&self) -> usize {
        self.frames
    }
    /// h, handles.
    pub fn handles(&self) -> usize {
        self.handles
    }
    /// G, frames per group (the last group may hold fewer).
    pub fn frames_per_group(&self) -> usize {
        self.frames_per_group
    }
    /// T, triangles (0: the file carries no topology).
    pub fn triangles(&self) -> usize {
        self.triangles
    }
    /// Frame timing.
    pub fn timing(&self) -> HeaderTiming {
        self.timing
    }
    /// The codings of weights, matrices and rest pose.
    pub fn codings(&self) -> Codings {
        self.codings
    }

    /// The `HEAD` payload (36 bytes).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(HEAD_LEN);
        for v in [
            self.vertices,
            self.frames,
            self.handles,
            self.frames_per_group,
            self.triangles,
        ] {
            b.extend((v as u32).to_le_bytes());
        }
        for v in [
            self.timing.start_frame,
            self.timing.sample_rate,
            self.timing.fps,
        ] {
            b.extend(v.to_le_bytes());
        }
        b.extend(self.codings.to_bytes());
        b.push(self.z_up as u8);
        b
    }

    /// Parses a `HEAD` payload of a file of `version`, at `offset` (the chunk's). The limits
    /// are the format's; a decoder checks the caller's [`crate::Limits`] afterwards.
    pub fn parse(payload: &[u8], version: (u16, u16), offset: u64) -> Result<Header, DecodeError> {
        let bad = |reason: String| DecodeError::malformed(&crate::chunk::HEAD, offset, reason);
        if payload.len() < HEAD_LEN {
            return Err(bad(format!(
                "{} bytes, shorter than {HEAD_LEN}",
                payload.len()
            )));
        }
        let u = |k: usize| u32::from_le_bytes(payload[4 * k..4 * k + 4].try_into().unwrap()) as u64;
        let f = |k: usize| f32::from_le_bytes(payload[4 * k..4 * k + 4].try_into().unwrap());
        let [n, p, h, g, t] = [u(0), u(1), u(2), u(3), u(4)];
        check_counts([n, p, h, g, t])?;
        let timing = HeaderTiming {
            start_frame: f(5),
            sample_rate: f(6),
            fps: f(7),
        };
        if !(timing.start_frame.is_finite()
            && timing.sample_rate.is_finite()
            && timing.fps.is_finite())
        {
            return Err(bad("non-finite timing".into()));
        }
        // The codings each part knows, with the minor version that brought each one.
        let coding = |k: usize, what: &str, known: &[u16]| -> Result<u8, DecodeError> {
            let c = payload[32 + k];
            match known.get(c as usize) {
                Some(&since) if version.1 < since => Err(bad(format!(
                    "{what} coding {c} in a version 1.{} file (coding {c} is 1.{since})",
                    version.1
                ))),
                Some(_) => Ok(c),
                None => Err(bad(format!(
                    "unknown {what} coding {c} (this decoder knows 0 to {})",
                    known.len() - 1
                ))),
            }
        };
        let codings = Codings {
            weights: match coding(0, "weight", &[0, 1, 3])? {
                0 => WeightCoding::DenseF32,
                1 => WeightCoding::SparseQuantised,
                _ => WeightCoding::SparseQuantisedFine,
            },
            matrices: match coding(1, "matrix", &[0, 1])? {
                0 => MatrixCoding::F32,
                _ => MatrixCoding::Quantised,
            },
            rest: match coding(2, "rest", &[0, 1])? {
                0 => RestCoding::F32,
                _ => RestCoding::Grid,
            },
        };
        // Byte 35: the up axis from 1.5, reserved (ignored) before.
        let z_up = match (version >= (1, 5), payload[35]) {
            (false, _) | (true, 0) => false,
            (true, 1) => true,
            (true, k) => return Err(bad(format!("up axis {k} (0: Y, 1: Z)"))),
        };
        Ok(Header {
            version,
            vertices: n as usize,
            frames: p as usize,
            handles: h as usize,
            frames_per_group: g as usize,
            triangles: t as usize,
            timing,
            codings,
            z_up,
        })
    }
}

/// Checks the 12 bytes that open a file (signature, major, minor) and returns the version.
pub fn parse_start(start: &[u8; 12]) -> Result<(u16, u16), DecodeError> {
    if start[..8] != SIGNATURE {
        return Err(DecodeError::NotFlatskin);
    }
    let major = u16::from_le_bytes([start[8], start[9]]);
    let minor = u16::from_le_bytes([start[10], start[11]]);
    if major != MAJOR {
        return Err(DecodeError::UnsupportedVersion { major, minor });
    }
    Ok((major, minor))
}

/// The 12 bytes that open a file of version `1.minor`.
pub fn start_bytes(minor: u16) -> [u8; 12] {
    let mut b = [0u8; 12];
    b[..8].copy_from_slice(&SIGNATURE);
    b[8..10].copy_from_slice(&MAJOR.to_le_bytes());
    b[10..12].copy_from_slice(&minor.to_le_bytes());
    b
}
