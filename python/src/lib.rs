//! `flatskin._flatskin`: the Python binding of the flatskin library (PyO3, abi3). It is thin:
//! reading goes through `formats::load_animation`, encoding through `pipeline::encode` (the
//! CLI's one entry point, with its defaults), decoding through the player's decoders. Arrays
//! cross as native-endian bytes, which the package's Python side (`flatskin/__init__.py`)
//! views as numpy arrays.

use std::fs::File;
use std::io::{BufReader, Cursor};
use std::sync::Mutex;

use flatskin::formats::{self, Input, LoadedAnimation, MddRestFrame, ReadOptions, UpAxis};
use flatskin::pipeline::{self, EncodeSettings, Progress, Strategy};
use flatskin::player::{
    Affine, Asset, Attribute, AttributeKind, DecodeError, Decoder, DecoderOptions, Header,
    ImageData, Limits, Next, StreamDecoder, TrackTiming, Weights,
};
use flatskin::{Animation, Cache, FitParams, Influences, Mesh, Timing, Transform};
use pyo3::exceptions::PyException;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList};

pyo3::create_exception!(
    _flatskin,
    Error,
    PyException,
    "A flatskin error: a file that cannot be read or decoded, or settings that cannot be met; \
     its message is the library's."
);

fn error(e: impl std::fmt::Display) -> PyErr {
    Error::new_err(e.to_string())
}

/// `items` as their native-endian bytes.
fn bytes_of<'py, T: Copy, const W: usize>(
    py: Python<'py>,
    items: &[[T; W]],
) -> Bound<'py, PyBytes> {
    // SAFETY: [T; W] of f32 or u32 has no padding; any byte is a valid u8; the length is the
    // slice's size in bytes.
    let raw = unsafe {
        std::slice::from_raw_parts(items.as_ptr().cast::<u8>(), std::mem::size_of_val(items))
    };
    PyBytes::new(py, raw)
}

/// A flat slice of f32, u32 or u16 as its native-endian bytes.
fn flat_bytes<'py, T: Copy>(py: Python<'py>, items: &[T]) -> Bound<'py, PyBytes> {
    // SAFETY: as in bytes_of (the callers pass f32, u32 or u16).
    let raw = unsafe {
        std::slice::from_raw_parts(items.as_ptr().cast::<u8>(), std::mem::size_of_val(items))
    };
    PyBytes::new(py, raw)
}

/// Native-endian bytes as `[f32; 3]` (their length a multiple of 12, checked).
fn points_of(bytes: &[u8], what: &str) -> PyResult<Vec<[f32; 3]>> {
    if !bytes.len().is_multiple_of(12) {
        return Err(error(format!(
            "{what}: {} bytes are not whole xyz float32 points",
            bytes.len()
        )));
    }
    Ok(bytes
        .chunks_exact(12)
        .map(|c| {
            std::array::from_fn(|k| {
                f32::from_ne_bytes(c[4 * k..4 * k + 4].try_into().expect("4 bytes"))
            })
        })
        .collect())
}

/// A clip read from a file or made from arrays: the library's `LoadedAnimation`.
#[pyclass(frozen, module = "flatskin._flatskin")]
struct Clip {
    loaded: LoadedAnimation,
}

#[pymethods]
impl Clip {
    /// N.
    #[getter]
    fn vertices(&self) -> usize {
        self.loaded.animation().vertices()
    }

    /// P.
    #[getter]
    fn frames(&self) -> usize {
        self.loaded.animation().frames()
    }

    /// Every frame's positions, P x N x 3 float32 (native order), frame-major.
    fn positions<'py>(&self, py: Python<'py>) -> Bound<'py, PyBytes> {
        bytes_of(py, self.loaded.animation().positions())
    }

    /// The rest pose, N x 3 float32.
    fn rest<'py>(&self, py: Python<'py>) -> Bound<'py, PyBytes> {
        bytes_of(py, self.loaded.animation().rest())
    }

    /// Triangles, T x 3 uint32.
    fn triangles<'py>(&self, py: Python<'py>) -> Bound<'py, PyBytes> {
        bytes_of(py, self.loaded.animation().triangles())
    }

    /// The timing: `start_frame`, `sample_rate`, `fps`, and `times` (explicit key times in
    /// seconds, or None).
    fn timing<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let t = self.loaded.animation().timing();
        let d = PyDict::new(py);
        d.set_item("start_frame", t.start_frame)?;
        d.set_item("sample_rate", t.sample_rate)?;
        d.set_item("fps", t.fps)?;
        d.set_item("times", t.frame_times.clone())?;
        Ok(d)
    }

    /// What the reader noticed (not errors), as the library words it.
    fn notes(&self) -> Vec<String> {
        self.loaded
            .notes()
            .iter()
            .map(ToString::to_string)
            .collect()
    }

    /// Tracks, meshes, attributes, materials and images (see `asset_dict`).
    fn asset<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        asset_dict(py, self.loaded.animation().asset())
    }
}

/// An asset as a dict: `tracks` (`name`, `first`, `frames`, `fps` and `start`, or `times`),
/// `meshes` (names), `face_mesh` and `face_material` (uint16 bytes, T each, 65535: none),
/// `attributes` (`name`, `kind` uv / color / normal, `components`, `values` float32 bytes,
/// `corners` uint32 bytes, 3 per triangle), `materials` (the glTF 2.0 materials document as
/// JSON text, or None) and `images` (`name`, `mime`, `data` bytes or `uri`).
fn asset_dict<'py>(py: Python<'py>, a: &Asset) -> PyResult<Bound<'py, PyDict>> {
    let tracks = PyList::empty(py);
    for t in a.tracks() {
        let d = PyDict::new(py);
        d.set_item("name", t.name())?;
        d.set_item("first", t.first())?;
        d.set_item("frames", t.frames())?;
        match t.timing() {
            TrackTiming::Uniform { fps, start } => {
                d.set_item("fps", *fps)?;
                d.set_item("start", *start)?;
                d.set_item("times", py.None())?;
            }
            TrackTiming::Times(times) => {
                d.set_item("fps", py.None())?;
                d.set_item("start", times.first().copied())?;
                d.set_item("times", times.clone())?;
            }
        }
        tracks.append(d)?;
    }
    let attributes = PyList::empty(py);
    for x in a.attributes() {
        let d = PyDict::new(py);
        let kind = x.kind().name();
        d.set_item("name", x.name())?;
        d.set_item("kind", kind)?;
        d.set_item("components", x.components())?;
        d.set_item("values", flat_bytes(py, x.values()))?;
        d.set_item("corners", flat_bytes(py, x.corners()))?;
        attributes.append(d)?;
    }
    let images = PyList::empty(py);
    for i in a.images() {
        let d = PyDict::new(py);
        d.set_item("name", i.name())?;
        d.set_item("mime", i.mime())?;
        match i.data() {
            ImageData::Embedded(b) => d.set_item("data", PyBytes::new(py, b))?,
            ImageData::External(uri) => d.set_item("uri", uri)?,
        }
        images.append(d)?;
    }
    let out = PyDict::new(py);
    out.set_item("tracks", tracks)?;
    let parts = a.parts();
    out.set_item("meshes", parts.map_or(Vec::new(), |p| p.names().to_vec()))?;
    out.set_item("face_mesh", parts.map(|p| flat_bytes(py, p.face_mesh())))?;
    out.set_item(
        "face_material",
        parts.map(|p| flat_bytes(py, p.face_material())),
    )?;
    out.set_item("attributes", attributes)?;
    out.set_item("materials", a.materials())?;
    out.set_item("images", images)?;
    Ok(out)
}

/// Reads a clip: a clip folder, a cache file (PC2, MDD, Alembic, USD, glTF, OBJ sequence)
/// with an optional rest mesh, as `flatskin encode` reads its input.
#[pyfunction]
#[pyo3(signature = (path, rest=None, animation=None, object=None, up=None, swap_yz=false, mdd_skip_rest=false))]
#[allow(clippy::too_many_arguments)]
fn read(
    py: Python<'_>,
    path: std::path::PathBuf,
    rest: Option<std::path::PathBuf>,
    animation: Option<String>,
    object: Option<String>,
    up: Option<String>,
    swap_yz: bool,
    mdd_skip_rest: bool,
) -> PyResult<Clip> {
    let up = match up.as_deref().map(str::to_ascii_lowercase).as_deref() {
        None => None,
        Some("y") => Some(UpAxis::Y),
        Some("z") => Some(UpAxis::Z),
        Some(other) => return Err(error(format!("up = {other:?}: give \"y\" or \"z\""))),
    };
    let options = ReadOptions {
        mdd_rest_frame: if mdd_skip_rest {
            MddRestFrame::Skip
        } else {
            MddRestFrame::Keep
        },
        swap_yz,
        up,
        object,
        animation,
        ..ReadOptions::default()
    };
    let input = Input::from_path(&path, rest.as_deref());
    let loaded = py
        .detach(|| formats::load_animation(&input, &options))
        .map_err(error)?;
    Ok(Clip { loaded })
}

/// A clip from arrays: `positions` (P x N x 3 float32 bytes), `triangles` (T x 3 uint32
/// bytes), an optional `rest` pose (N x 3; else the first frame), the timing, and UV sets
/// (`(name, values, corners)`: M x 2 float32 bytes and T x 3 uint32 bytes, glTF's
/// coordinates).
#[pyfunction]
#[pyo3(signature = (positions, vertices, triangles, rest=None, fps=24.0, start_frame=1.0, sample_rate=1.0, times=None, uvs=Vec::new()))]
#[allow(clippy::too_many_arguments)]
fn clip_from_arrays(
    positions: &[u8],
    vertices: usize,
    triangles: &[u8],
    rest: Option<&[u8]>,
    fps: f32,
    start_frame: f32,
    sample_rate: f32,
    times: Option<Vec<f32>>,
    uvs: Vec<(String, Vec<u8>, Vec<u8>)>,
) -> PyResult<Clip> {
    let positions = points_of(positions, "positions")?;
    if vertices == 0 || !positions.len().is_multiple_of(vertices) {
        return Err(error(format!(
            "positions: {} points are not whole frames of {vertices} vertices",
            positions.len()
        )));
    }
    if !triangles.len().is_multiple_of(12) {
        return Err(error(format!(
            "triangles: {} bytes are not whole uint32 triples",
            triangles.len()
        )));
    }
    let triangles: Vec<[u32; 3]> = triangles
        .chunks_exact(12)
        .map(|c| {
            std::array::from_fn(|k| {
                u32::from_ne_bytes(c[4 * k..4 * k + 4].try_into().expect("4 bytes"))
            })
        })
        .collect();
    let rest = match rest {
        Some(r) => points_of(r, "rest")?,
        None => positions[..vertices].to_vec(),
    };
    let mesh = Mesh {
        positions: rest,
        triangles,
    };
    let cache = Cache {
        vertices,
        positions,
        timing: Timing {
            start_frame,
            sample_rate,
            fps,
            frame_times: times,
        },
    };
    let (frames, t) = (cache.frames(), mesh.triangles.len());
    let mut animation = Animation::new(mesh, cache).map_err(error)?;
    if !uvs.is_empty() {
        let mut attributes = Vec::with_capacity(uvs.len());
        for (name, values, corners) in uvs {
            let values: Vec<f32> = values
                .chunks_exact(4)
                .map(|c| f32::from_ne_bytes(c.try_into().expect("4 bytes")))
                .collect();
            let corners: Vec<u32> = corners
                .chunks_exact(4)
                .map(|c| u32::from_ne_bytes(c.try_into().expect("4 bytes")))
                .collect();
            let uv = Attribute::new(AttributeKind::TexCoord, name, 2, values, corners);
            attributes.push(uv.map_err(|e| error(format!("uvs: {e}")))?);
        }
        let asset = Asset::new(Vec::new(), None, attributes, None, Vec::new(), frames, t);
        animation = animation
            .with_asset(asset.map_err(|e| error(format!("uvs: {e}")))?)
            .map_err(error)?;
    }
    Ok(Clip {
        loaded: LoadedAnimation::from(animation),
    })
}

/// The strategy the keyword arguments ask for, as `flatskin encode` maps its flags.
fn strategy(
    lossless: bool,
    target_erms: Option<f64>,
    target_bpfv: Option<f64>,
    max_error: Option<f64>,
    bits: (Option<u8>, Option<u8>, Option<u8>),
) -> PyResult<Strategy> {
    let targets = [target_erms.is_some(), target_bpfv.is_some()];
    if lossless && (targets.contains(&true) || max_error.is_some()) {
        return Err(error(
            "lossless = True with a target or a max error: give one of them",
        ));
    }
    if target_bpfv.is_some() && (target_erms.is_some() || max_error.is_some()) {
        return Err(error(
            "target_bpfv with target_erms or max_error: give one target",
        ));
    }
    let explicit = bits.0.is_some() || bits.1.is_some() || bits.2.is_some();
    if explicit && (lossless || targets.contains(&true) || max_error.is_some()) {
        return Err(error(
            "precision bits with a target, a max error or lossless: they choose their own",
        ));
    }
    let fixed = flatskin::Quantisation::default();
    Ok(if let Some(percent) = max_error {
        Strategy::MaxError {
            percent,
            erms: target_erms,
        }
    } else if let Some(e) = target_erms {
        Strategy::TargetErms(e)
    } else if let Some(b) = target_bpfv {
        Strategy::TargetBpfv(b)
    } else if lossless {
        Strategy::Lossless
    } else if explicit {
        Strategy::Fixed {
            weight_bits: bits.0.unwrap_or(fixed.weight_bits),
            rest_bits: bits.1.unwrap_or(fixed.rest_bits),
            matrix_bits: bits.2.unwrap_or(fixed.matrix_bits),
            open_loop: false,
        }
    } else {
        Strategy::Automatic
    })
}

/// A progress event as `(kind, message)`: `note`, `fit` or `step` (`other` for a kind this
/// binding does not know).
fn progress_event(p: Progress) -> (&'static str, String) {
    match p {
        Progress::Note(n) => ("note", n.to_string()),
        Progress::Fit(f) => {
            let erms = f.erms.map_or(String::new(), |e| format!(", E_RMS {e:.4}"));
            let iteration = if f.max_iterations > 0 && f.iteration > 0 {
                format!(" {}/{}", f.iteration, f.max_iterations)
            } else {
                String::new()
            };
            ("fit", format!("{:?}{iteration}{erms}", f.stage))
        }
        Progress::Step(m) => ("step", m.to_string()),
        _ => ("other", String::new()),
    }
}

/// Encodes `clip` through the library's pipeline (the CLI's defaults, bit for bit) and
/// returns the file's bytes and the report (JSON text, what `flatskin encode --json` prints
/// but the wall time and memory). The GIL is released while it works; `progress(kind,
/// message)` is called with the GIL held.
#[pyfunction]
#[pyo3(signature = (clip, handles=None, influences=None, transform=None, target_erms=None, target_bpfv=None, max_error=None, lossless=false, weight_bits=None, rest_bits=None, matrix_bits=None, candidates=None, iterations=None, frames_per_group=None, progress=None))]
#[allow(clippy::too_many_arguments)]
fn encode<'py>(
    py: Python<'py>,
    clip: &Bound<'py, Clip>,
    handles: Option<usize>,
    influences: Option<Bound<'py, PyAny>>,
    transform: Option<String>,
    target_erms: Option<f64>,
    target_bpfv: Option<f64>,
    max_error: Option<f64>,
    lossless: bool,
    weight_bits: Option<u8>,
    rest_bits: Option<u8>,
    matrix_bits: Option<u8>,
    candidates: Option<Vec<usize>>,
    iterations: Option<usize>,
    frames_per_group: Option<usize>,
    progress: Option<Py<PyAny>>,
) -> PyResult<(Bound<'py, PyBytes>, String)> {
    let influences = match influences {
        None => None,
        Some(k) => Some(
            k.str()?
                .to_string()
                .parse::<Influences>()
                .map_err(|e| error(format!("influences: {e}")))?,
        ),
    };
    let transform = match transform {
        None => Transform::default(),
        Some(t) => t.parse().map_err(|e| error(format!("transform: {e}")))?,
    };
    let strategy = strategy(
        lossless,
        target_erms,
        target_bpfv,
        max_error,
        (weight_bits, rest_bits, matrix_bits),
    )?;
    let defaults = flatskin::EncodeOptions::default();
    let settings = EncodeSettings {
        handles,
        influences,
        fit: FitParams {
            max_iterations: iterations,
            transform,
            ..FitParams::default()
        },
        strategy,
        candidates,
        container: flatskin::EncodeOptions {
            frames_per_group: frames_per_group.unwrap_or(defaults.frames_per_group),
            position_frames_per_group: frames_per_group
                .unwrap_or(defaults.position_frames_per_group),
            ..defaults
        },
    };
    settings.check().map_err(error)?;
    let loaded = &clip.get().loaded;
    // The callback's first exception, raised once the encode is done.
    let raised: Mutex<Option<PyErr>> = Mutex::new(None);
    let encoded = py.detach(|| {
        pipeline::encode(loaded, &settings, &mut |p| {
            let Some(callback) = &progress else { return };
            let (kind, message) = progress_event(p);
            Python::attach(|py| {
                if let Err(e) = callback.call1(py, (kind, message)) {
                    raised.lock().expect("not poisoned").get_or_insert(e);
                }
            });
        })
    });
    if let Some(e) = raised.into_inner().expect("not poisoned") {
        return Err(e);
    }
    let encoded = encoded.map_err(error)?;
    let report = serde_json::Value::Object(encoded.report(loaded.animation(), &strategy));
    Ok((
        PyBytes::new(py, &encoded.measured.bytes),
        report.to_string(),
    ))
}

/// The header as a dict.
fn header_dict<'py>(py: Python<'py>, h: &Header, layer: bool) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("vertices", h.vertices())?;
    d.set_item("frames", h.frames())?;
    d.set_item("handles", h.handles())?;
    d.set_item("frames_per_group", h.frames_per_group())?;
    d.set_item("triangles", h.triangles())?;
    let t = h.timing();
    d.set_item("start_frame", t.start_frame)?;
    d.set_item("sample_rate", t.sample_rate)?;
    d.set_item("fps", t.fps)?;
    d.set_item("up", if h.z_up() { "Z" } else { "Y" })?;
    let c = h.codings();
    let codings = PyDict::new(py);
    codings.set_item("weights", c.weights.name())?;
    codings.set_item("matrices", c.matrices.name())?;
    codings.set_item("rest", c.rest.name())?;
    d.set_item("codings", codings)?;
    d.set_item("has_position_layer", layer)?;
    Ok(d)
}

/// Weights as `("dense", bytes)` (N x h float32) or `("sparse", K, handles, values)` (N x K
/// uint32 and float32).
fn weights_tuple<'py>(py: Python<'py>, w: Weights<'_>) -> PyResult<Bound<'py, PyAny>> {
    Ok(match w {
        Weights::Dense(values) => ("dense", flat_bytes(py, values))
            .into_pyobject(py)?
            .into_any(),
        Weights::Sparse {
            influences,
            handles,
            values,
        } => (
            "sparse",
            influences,
            flat_bytes(py, handles),
            flat_bytes(py, values),
        )
            .into_pyobject(py)?
            .into_any(),
    })
}

fn limits(max_bytes: Option<usize>) -> DecoderOptions {
    let mut limits = Limits::default();
    if let Some(m) = max_bytes {
        limits.max_bytes = m;
    }
    limits.into()
}

/// A pull decoder over a file or bytes in memory.
enum Pull {
    File(Decoder<BufReader<File>>),
    Memory(Decoder<Cursor<Vec<u8>>>),
}

macro_rules! with {
    ($pull:expr, $d:ident => $body:expr) => {
        match $pull {
            Pull::File($d) => $body,
            Pull::Memory($d) => $body,
        }
    };
}

/// A `.fsk` file being decoded (`Decoder` in the Python package).
#[pyclass(module = "flatskin._flatskin", name = "PullDecoder")]
struct PullDecoder {
    pull: Pull,
    name: String,
    positions: Vec<[f32; 3]>,
    matrices: Vec<Affine>,
}

impl PullDecoder {
    fn made(pull: Pull, name: String) -> PullDecoder {
        let (n, h) = with!(&pull, d => (d.header().vertices(), d.header().handles()));
        PullDecoder {
            pull,
            name,
            positions: vec![[0.0; 3]; n],
            matrices: vec![[0.0; 12]; h],
        }
    }

    fn fail(&self, e: DecodeError) -> PyErr {
        error(format!("{}: {e}", self.name))
    }
}

#[pymethods]
impl PullDecoder {
    /// Opens a `.fsk` file.
    #[staticmethod]
    #[pyo3(signature = (path, max_bytes=None))]
    fn open(path: std::path::PathBuf, max_bytes: Option<usize>) -> PyResult<PullDecoder> {
        let name = path.display().to_string();
        let file = File::open(&path).map_err(|e| error(format!("{name}: {e}")))?;
        let d = Decoder::with_options(BufReader::new(file), limits(max_bytes))
            .map_err(|e| error(format!("{name}: {e}")))?;
        Ok(PullDecoder::made(Pull::File(d), name))
    }

    /// Decodes `.fsk` bytes held in memory.
    #[staticmethod]
    #[pyo3(signature = (data, max_bytes=None))]
    fn from_bytes(data: Vec<u8>, max_bytes: Option<usize>) -> PyResult<PullDecoder> {
        let name = "the .fsk bytes".to_string();
        let d = Decoder::with_options(Cursor::new(data), limits(max_bytes))
            .map_err(|e| error(format!("{name}: {e}")))?;
        Ok(PullDecoder::made(Pull::Memory(d), name))
    }

    fn header<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        with!(&self.pull, d => header_dict(py, d.header(), d.has_position_layer()))
    }

    fn rest<'py>(&self, py: Python<'py>) -> Bound<'py, PyBytes> {
        with!(&self.pull, d => bytes_of(py, d.rest()))
    }

    fn triangles<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyBytes>> {
        with!(&self.pull, d => d.triangles().map(|t| bytes_of(py, t)))
    }

    fn weights<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        with!(&self.pull, d => weights_tuple(py, d.weights()))
    }

    fn asset<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        with!(&self.pull, d => asset_dict(py, d.asset()))
    }

    fn next_frame_index(&self) -> usize {
        with!(&self.pull, d => d.next_frame_index())
    }

    /// The next frame: `(index, N x 3 float32 bytes)`, or None after the last.
    fn next_frame<'py>(
        &mut self,
        py: Python<'py>,
    ) -> PyResult<Option<(usize, Bound<'py, PyBytes>)>> {
        let mut positions = std::mem::take(&mut self.positions);
        let r = with!(&mut self.pull, d => py.detach(|| d.next_frame(&mut positions)));
        let out = r.map(|p| p.map(|p| (p, bytes_of(py, &positions))));
        self.positions = positions;
        out.map_err(|e| self.fail(e))
    }

    /// The next frame's matrices: `(index, h x 12 float32 bytes)`, or None after the last.
    fn next_matrices<'py>(
        &mut self,
        py: Python<'py>,
    ) -> PyResult<Option<(usize, Bound<'py, PyBytes>)>> {
        let mut matrices = std::mem::take(&mut self.matrices);
        let r = with!(&mut self.pull, d => d.next_matrices(&mut matrices));
        let out = r.map(|p| p.map(|p| (p, bytes_of(py, &matrices))));
        self.matrices = matrices;
        out.map_err(|e| self.fail(e))
    }

    /// Makes `frame` the next frame handed out.
    fn seek(&mut self, frame: usize) -> PyResult<()> {
        let r = with!(&mut self.pull, d => d.seek(frame));
        r.map_err(|e| self.fail(e))
    }
}

/// A push decoder: bytes in as they arrive, frames out as their groups complete.
#[pyclass(module = "flatskin._flatskin", name = "PushDecoder")]
struct PushDecoder {
    inner: StreamDecoder,
    positions: Vec<[f32; 3]>,
    ended: bool,
}

#[pymethods]
impl PushDecoder {
    #[new]
    #[pyo3(signature = (max_bytes=None))]
    fn new(max_bytes: Option<usize>) -> PushDecoder {
        PushDecoder {
            inner: StreamDecoder::new(limits(max_bytes)),
            positions: Vec::new(),
            ended: false,
        }
    }

    fn push(&mut self, data: &[u8]) -> PyResult<()> {
        self.inner.push(data).map_err(error)
    }

    fn finish(&mut self) -> PyResult<()> {
        self.inner.finish().map_err(error)
    }

    fn header<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let layer = self.inner.has_rig() && self.inner.has_position_layer();
        self.inner
            .header()
            .map(|h| header_dict(py, h, layer))
            .transpose()
    }

    fn has_rig(&self) -> bool {
        self.inner.has_rig()
    }

    fn rest<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyBytes>> {
        self.inner.rest().map(|r| bytes_of(py, r))
    }

    fn triangles<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyBytes>> {
        self.inner.triangles().map(|t| bytes_of(py, t))
    }

    fn weights<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        self.inner
            .weights()
            .map(|w| weights_tuple(py, w))
            .transpose()
    }

    fn asset<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        if !self.inner.has_rig() {
            return Ok(None);
        }
        asset_dict(py, self.inner.asset()).map(Some)
    }

    /// True once every frame has been handed out.
    fn ended(&self) -> bool {
        self.ended
    }

    /// The next frame whose group has arrived: `(index, N x 3 float32 bytes)`, or None (its
    /// group is not in yet, or every frame has been handed out: see `ended`).
    fn next_frame<'py>(
        &mut self,
        py: Python<'py>,
    ) -> PyResult<Option<(usize, Bound<'py, PyBytes>)>> {
        let Some(n) = self.inner.header().map(Header::vertices) else {
            return Ok(None);
        };
        self.positions.resize(n, [0.0; 3]);
        match self.inner.next_frame(&mut self.positions).map_err(error)? {
            Next::Frame(p) => Ok(Some((p, bytes_of(py, &self.positions)))),
            Next::End => {
                self.ended = true;
                Ok(None)
            }
            _ => Ok(None),
        }
    }
}

/// flatskin's native module; the package `flatskin` wraps it with numpy.
#[pymodule]
fn _flatskin(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("Error", m.py().get_type::<Error>())?;
    m.add_class::<Clip>()?;
    m.add_class::<PullDecoder>()?;
    m.add_class::<PushDecoder>()?;
    m.add_function(wrap_pyfunction!(read, m)?)?;
    m.add_function(wrap_pyfunction!(clip_from_arrays, m)?)?;
    m.add_function(wrap_pyfunction!(encode, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
