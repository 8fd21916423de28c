//! glTF 2.0 input (`.gltf`, `.glb`): the whole asset. Every mesh node that deforms (skinned,
//! morphed by an animation's weights, or under an animated node), or the one `--object`
//! names, with its triangle primitives; every animation as a track (or the one `--animation`
//! names, or `all` played together as one), evaluated at its keys (the union of its
//! samplers' inputs); UV sets, colours and normals as face-varying attributes; the
//! materials, textures, samplers and images as they are.
//!
//! At a key time each vertex is `p = POSITION + sum_k w_k(t) * target_k.POSITION` (weights
//! from the animation, else the node's, else the mesh's), then, for a skinned node,
//! `sum_j W_j * (G_joint_j(t) * IBM_j) * p` with the joints' global matrices, otherwise
//! `G_node(t) * p`. The rest pose is the bind pose (every joint matrix the identity; a node's
//! rest transform for one that is not skinned). glTF vertices with the same node, position,
//! morph deltas and skin are one vertex (their corners keep their own attribute values).
//! Channels interpolate as the spec says (STEP, LINEAR with slerp for rotations,
//! CUBICSPLINE). Coordinates come out as stored: glTF is Y up, in metres.
//!
//! Buffers: the GLB's binary chunk, `data:` URIs (base64) and files next to the `.gltf`.
//! Every accessor is checked against its buffer view and buffer before anything is read;
//! sparse accessors and normalised integer components (KHR_mesh_quantization) are read.
//! Refused with a message: points and lines, no animation, more than 8 influences, and any
//! other required extension (Draco, meshopt: their geometry would read as zeros).

use std::path::{Path, PathBuf};

use nalgebra::{Matrix4, Quaternion, UnitQuaternion, Vector3, Vector4};
use serde_json::{Value, json};

use super::gltf_bytes::{GLB_MAGIC, GlbError, base64_decode, glb_chunks};
use super::{
    FormatError, Hint, LoadedCache, Problem, ReadNote, ReadOption, SceneMesh, Source, UpAxis,
    choose_mesh, invalid, io_err,
};
use crate::animation::{Cache, Timing};
use crate::player::CodingError;
use crate::player::asset::{
    Asset, Attribute, AttributeKind, Image, NO_MATERIAL, Parts, Track, TrackTiming,
};

/// Files larger than this are refused (glTF files are loaded whole, as their format intends).
const MAX_FILE: u64 = 1 << 34;

struct Document {
    path: PathBuf,
    /// Where its external files are (none for bytes in memory).
    folder: Option<PathBuf>,
    json: Value,
    buffers: Vec<Vec<u8>>,
}

fn unsupported(path: &Path, detail: impl Into<String>) -> FormatError {
    invalid(
        path,
        Problem::Unsupported {
            format: "glTF",
            detail: detail.into(),
        },
    )
}

fn malformed(path: &Path, detail: impl Into<String>) -> FormatError {
    invalid(
        path,
        Problem::Malformed {
            format: "glTF",
            detail: detail.into(),
        },
    )
}

impl Document {
    /// Reads a glTF or GLB file from `source` (named `path`); its external buffers and
    /// images are looked for beside it, or not at all when it is in memory.
    fn open(path: &Path, source: Source) -> Result<Document, FormatError> {
        let folder = source.folder(path).map(Path::to_path_buf);
        let bytes = source.into_bytes(path, "glTF", MAX_FILE)?;
        let (json, bin) = if bytes.starts_with(GLB_MAGIC) {
            let (json, bin) = glb_chunks(&bytes).map_err(|e| match e {
                GlbError::Truncated(actual) => invalid(
                    path,
                    Problem::Truncated {
                        what: "GLB header",
                        expected: 20,
                        actual: actual as u64,
                    },
                ),
                GlbError::Version(v) => invalid(
                    path,
                    Problem::UnsupportedVersion {
                        format: "GLB",
                        version: v as i64,
                    },
                ),
                GlbError::Malformed(m) => malformed(path, m),
            })?;
            (json.to_vec(), bin.map(<[u8]>::to_vec))
        } else {
            (bytes, None)
        };
        let json: Value = serde_json::from_slice(&json).map_err(|e| {
            invalid(
                path,
                Problem::Parse {
                    line: e.line(),
                    message: format!("not glTF JSON: {e}"),
                },
            )
        })?;
        let version = json["asset"]["version"].as_str().unwrap_or("");
        if !version.starts_with("2.") {
            return Err(unsupported(
                path,
                format!("asset version {version:?}; flatskin reads glTF 2.0"),
            ));
        }
        // Extensions a reader must understand: compressed geometry would read as zeros.
        let required: Vec<&str> = json["extensionsRequired"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(Value::as_str)
            .filter(|e| *e != "KHR_mesh_quantization")
            .collect();
        if !required.is_empty() {
            return Err(unsupported(
                path,
                format!(
                    "the file requires {}, which flatskin does not decode (re-export without \
                     mesh compression)",
                    required.join(", ")
                ),
            ));
        }
        let mut buffers = Vec::new();
        let mut bin = bin;
        for (i, b) in json["buffers"].as_array().into_iter().flatten().enumerate() {
            let declared = b["byteLength"].as_u64().unwrap_or(0);
            let data = match b["uri"].as_str() {
                None => bin.take().ok_or_else(|| {
                    malformed(path, format!("buffer {i} has no uri and no GLB chunk"))
                })?,
                Some(uri) if uri.starts_with("data:") => {
                    let comma = uri.find(',').unwrap_or(uri.len());
                    if !uri[..comma].ends_with(";base64") {
                        return Err(unsupported(
                            path,
                            format!("buffer {i}: a data URI not in base64"),
                        ));
                    }
                    base64_decode(&uri[comma + 1..])
                        .ok_or_else(|| malformed(path, format!("buffer {i}: bad base64")))?
                }
                Some(uri) => {
                    let Some(folder) = &folder else {
                        return Err(unsupported(
                            path,
                            format!(
                                "buffer {i} is an external file ({uri}), and a file read \
                                 from memory has no folder to find it in"
                            ),
                        ));
                    };
                    let file = folder.join(percent_decode(uri));
                    if std::fs::metadata(&file)
                        .map_err(|e| io_err(&file, e))?
                        .len()
                        > MAX_FILE
                    {
                        return Err(unsupported(&file, "a buffer too large"));
                    }
                    std::fs::read(&file).map_err(|e| io_err(&file, e))?
                }
            };
            if (data.len() as u64) < declared {
                return Err(malformed(
                    path,
                    format!(
                        "buffer {i} declares {declared} bytes but has {}",
                        data.len()
                    ),
                ));
            }
            buffers.push(data);
        }
        Ok(Document {
            path: path.to_path_buf(),
            folder,
            json,
            buffers,
        })
    }

    fn bad(&self, detail: impl Into<String>) -> FormatError {
        malformed(&self.path, detail)
    }

    /// Accessor `index` as floats (`components` per element), normalised integers turned to
    /// floats as the spec says; sparse substitutions applied.
    fn floats(&self, index: &Value, components: usize) -> Result<Vec<f32>, FormatError> {
        let index = index
            .as_u64()
            .ok_or_else(|| self.bad("an accessor index is missing"))?;
        let a = &self.json["accessors"][index as usize];
        if a.is_null() {
            return Err(self.bad(format!("accessor {index} does not exist")));
        }
        let count = a["count"].as_u64().unwrap_or(0) as usize;
        let have = match a["type"].as_str() {
            Some("SCALAR") => 1,
            Some("VEC2") => 2,
            Some("VEC3") => 3,
            Some("VEC4") => 4,
            Some("MAT4") => 16,
            other => return Err(self.bad(format!("accessor {index}: type {other:?}"))),
        };
        if have != components {
            return Err(self.bad(format!(
                "accessor {index} has {have} components, expected {components}"
            )));
        }
        let ct = a["componentType"].as_u64().unwrap_or(0);
        let normalized = a["normalized"].as_bool().unwrap_or(false);
        let size = match ct {
            5120 | 5121 => 1,
            5122 | 5123 => 2,
            5125 | 5126 => 4,
            _ => return Err(self.bad(format!("accessor {index}: component type {ct}"))),
        };
        let decode = |b: &[u8]| -> f32 {
            match (ct, normalized) {
                (5126, _) => f32::from_le_bytes(b.try_into().expect("4")),
                (5120, true) => (b[0] as i8 as f32 / 127.0).max(-1.0),
                (5121, true) => b[0] as f32 / 255.0,
                (5122, true) => (i16::from_le_bytes([b[0], b[1]]) as f32 / 32767.0).max(-1.0),
                (5123, true) => u16::from_le_bytes([b[0], b[1]]) as f32 / 65535.0,
                (5120, false) => b[0] as i8 as f32,
                (5121, false) => b[0] as f32,
                (5122, false) => i16::from_le_bytes([b[0], b[1]]) as f32,
                (5123, false) => u16::from_le_bytes([b[0], b[1]]) as f32,
                _ => u32::from_le_bytes(b.try_into().expect("4")) as f32,
            }
        };
        let element = size * components;
        // Bound the count by the bytes that could hold it (or, for a view-less accessor of
        // zeros, by the buffers' total size) before allocating.
        let total: usize = self.buffers.iter().map(Vec::len).sum();
        if count.saturating_mul(components) > total.max(1 << 20) * 4 {
            return Err(self.bad(format!("accessor {index}: {count} elements")));
        }
        let mut out = vec![0f32; count * components];
        if let Some(view) = a["bufferView"].as_u64() {
            let (bytes, stride) = self.view(view, a["byteOffset"].as_u64().unwrap_or(0))?;
            let stride = stride.unwrap_or(element);
            if stride < element
                || (count > 0
                    && (count - 1).saturating_mul(stride).saturating_add(element) > bytes.len())
            {
                return Err(self.bad(format!(
                    "accessor {index}: {count} elements do not fit in buffer view {view}"
                )));
            }
            for i in 0..count {
                for c in 0..components {
                    let at = i * stride + c * size;
                    out[i * components + c] = decode(&bytes[at..at + size]);
                }
            }
        }
        if let Some(sparse) = a.get("sparse") {
            let n = sparse["count"].as_u64().unwrap_or(0) as usize;
            let ix = &sparse["indices"];
            let (ib, _) = self.view(
                ix["bufferView"]
                    .as_u64()
                    .ok_or_else(|| self.bad("sparse indices"))?,
                ix["byteOffset"].as_u64().unwrap_or(0),
            )?;
            let isize = match ix["componentType"].as_u64() {
                Some(5121) => 1,
                Some(5123) => 2,
                Some(5125) => 4,
                _ => return Err(self.bad("sparse index type")),
            };
            let vs = &sparse["values"];
            let (vb, _) = self.view(
                vs["bufferView"]
                    .as_u64()
                    .ok_or_else(|| self.bad("sparse values"))?,
                vs["byteOffset"].as_u64().unwrap_or(0),
            )?;
            if n.saturating_mul(isize) > ib.len() || n.saturating_mul(element) > vb.len() {
                return Err(self.bad(format!("accessor {index}: sparse data out of range")));
            }
            for k in 0..n {
                let b = &ib[k * isize..(k + 1) * isize];
                let i = match isize {
                    1 => b[0] as usize,
                    2 => u16::from_le_bytes([b[0], b[1]]) as usize,
                    _ => u32::from_le_bytes(b.try_into().expect("4")) as usize,
                };
                if i >= count {
                    return Err(self.bad(format!("accessor {index}: sparse index {i} >= {count}")));
                }
                for c in 0..components {
                    let at = k * element + c * size;
                    out[i * components + c] = decode(&vb[at..at + size]);
                }
            }
        }
        Ok(out)
    }

    /// Accessor `index` as unsigned integers (indices, joints).
    fn integers(&self, index: &Value, components: usize) -> Result<Vec<u32>, FormatError> {
        let i = index
            .as_u64()
            .ok_or_else(|| self.bad("an accessor index is missing"))?;
        let a = &self.json["accessors"][i as usize];
        if !matches!(a["componentType"].as_u64(), Some(5121 | 5123 | 5125)) {
            return Err(self.bad(format!("accessor {i}: not unsigned integers")));
        }
        if a["normalized"].as_bool() == Some(true) {
            return Err(self.bad(format!("accessor {i}: normalised indices")));
        }
        // Exact below 2^24; glTF index and joint values are far below.
        Ok(self
            .floats(index, components)?
            .into_iter()
            .map(|f| f as u32)
            .collect())
    }

    /// The bytes of buffer view `view` from `offset`, and its stride.
    fn view(&self, view: u64, offset: u64) -> Result<(&[u8], Option<usize>), FormatError> {
        let v = &self.json["bufferViews"][view as usize];
        let buffer = v["buffer"]
            .as_u64()
            .and_then(|b| self.buffers.get(b as usize))
            .ok_or_else(|| self.bad(format!("buffer view {view}: no such buffer")))?;
        let start = v["byteOffset"].as_u64().unwrap_or(0);
        let len = v["byteLength"].as_u64().unwrap_or(0);
        let end = start.checked_add(len).filter(|&e| e <= buffer.len() as u64);
        let Some(end) = end else {
            return Err(self.bad(format!("buffer view {view} runs past its buffer")));
        };
        let from = start.saturating_add(offset).min(end);
        let stride = v["byteStride"].as_u64().map(|s| s as usize);
        Ok((&buffer[from as usize..end as usize], stride))
    }
}

fn percent_decode(uri: &str) -> String {
    let b = uri.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%'
            && i + 2 < b.len()
            && let Ok(v) = u8::from_str_radix(&uri[i + 1..(i + 3).min(uri.len())], 16)
        {
            out.push(v);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// One animation channel's keys.
struct Channel {
    node: usize,
    path: String,
    times: Vec<f32>,
    values: Vec<f32>,
    width: usize,
    interpolation: String,
}

impl Channel {
    /// The value at time `t` (clamped to the keys' range).
    fn sample(&self, t: f32) -> Vec<f32> {
        let w = self.width;
        let n = self.times.len();
        let cubic = self.interpolation == "CUBICSPLINE";
        // Cubic keys are (in-tangent, value, out-tangent) triples.
        let value = |k: usize| -> &[f32] {
            let k = if cubic { 3 * k + 1 } else { k };
            &self.values[k * w..(k + 1) * w]
        };
        if t <= self.times[0] || n == 1 {
            return value(0).to_vec();
        }
        if t >= self.times[n - 1] {
            return value(n - 1).to_vec();
        }
        let k = self.times.partition_point(|&x| x <= t) - 1;
        let (t0, t1) = (self.times[k], self.times[k + 1]);
        let dt = t1 - t0;
        let s = if dt > 0.0 { (t - t0) / dt } else { 0.0 };
        match self.interpolation.as_str() {
            "STEP" => value(k).to_vec(),
            "CUBICSPLINE" => {
                let (v0, v1) = (value(k), value(k + 1));
                let b0 = &self.values[(3 * k + 2) * w..(3 * k + 3) * w];
                let a1 = &self.values[(3 * (k + 1)) * w..(3 * (k + 1) + 1) * w];
                let (s2, s3) = (s * s, s * s * s);
                let mut out: Vec<f32> = (0..w)
                    .map(|c| {
                        (2.0 * s3 - 3.0 * s2 + 1.0) * v0[c]
                            + (s3 - 2.0 * s2 + s) * dt * b0[c]
                            + (-2.0 * s3 + 3.0 * s2) * v1[c]
                            + (s3 - s2) * dt * a1[c]
                    })
                    .collect();
                if self.path == "rotation" {
                    let q = Quaternion::new(out[3], out[0], out[1], out[2]).normalize();
                    out = vec![q.i, q.j, q.k, q.w];
                }
                out
            }
            _ if self.path == "rotation" => {
                let q = |v: &[f32]| {
                    UnitQuaternion::from_quaternion(Quaternion::new(v[3], v[0], v[1], v[2]))
                };
                let (a, b) = (q(value(k)), q(value(k + 1)));
                let r = a.try_slerp(&b, s, 1e-9).unwrap_or(a);
                vec![r.i, r.j, r.k, r.w]
            }
            _ => {
                let (v0, v1) = (value(k), value(k + 1));
                (0..w).map(|c| v0[c] + s * (v1[c] - v0[c])).collect()
            }
        }
    }
}

/// A node's rest transform parts.
#[derive(Clone)]
struct Trs {
    matrix: Option<Matrix4<f32>>,
    t: Vector3<f32>,
    r: UnitQuaternion<f32>,
    s: Vector3<f32>,
}

impl Trs {
    fn of(node: &Value) -> Trs {
        let v = |key: &str, n: usize| -> Option<Vec<f32>> {
            let a = node[key].as_array()?;
            (a.len() == n).then(|| a.iter().map(|x| x.as_f64().unwrap_or(0.0) as f32).collect())
        };
        let matrix = v("matrix", 16).map(|m| Matrix4::from_column_slice(&m));
        let t = v("translation", 3).map_or(Vector3::zeros(), |a| Vector3::new(a[0], a[1], a[2]));
        let r = v("rotation", 4).map_or(UnitQuaternion::identity(), |a| {
            UnitQuaternion::from_quaternion(Quaternion::new(a[3], a[0], a[1], a[2]))
        });
        let s = v("scale", 3).map_or(Vector3::new(1.0, 1.0, 1.0), |a| {
            Vector3::new(a[0], a[1], a[2])
        });
        Trs { matrix, t, r, s }
    }

    fn matrix(&self) -> Matrix4<f32> {
        if let Some(m) = self.matrix {
            return m;
        }
        Matrix4::new_translation(&self.t)
            * self.r.to_homogeneous()
            * Matrix4::new_nonuniform_scaling(&self.s)
    }
}

/// A skinned node's skin and each vertex's eight (joint, weight) slots.
struct NodeSkin {
    skin: usize,
    joints: Vec<[u32; 8]>,
    weights: Vec<[f32; 8]>,
}

/// A skin's joints (nodes) and their inverse bind matrices.
struct Skin {
    index: usize,
    joints: Vec<usize>,
    inverse_binds: Vec<Matrix4<f32>>,
}

/// Mesh nodes to read: (node, name).
type ChosenNodes = Vec<(usize, String)>;

/// A mesh node's glTF vertices (every triangle primitive's, one after the other), before
/// welding.
struct NodeMesh {
    node: usize,
    name: String,
    base: Vec<[f32; 3]>,
    targets: Vec<Vec<[f32; 3]>>,
    /// Eight (joint, weight) slots a vertex, when the node is skinned.
    skin: Option<NodeSkin>,
    default_weights: Vec<f32>,
    /// Triangles over the node's vertices, with their glTF material.
    triangles: Vec<[u32; 3]>,
    materials: Vec<Option<usize>>,
    /// Per-vertex attributes: glTF name, kind, components, values.
    attributes: Vec<(String, AttributeKind, usize, Vec<f32>)>,
}

impl NodeMesh {
    /// Identical for two vertices whose every frame is the same point: base position,
    /// morph deltas and skin, bit for bit.
    fn weld_key(&self, v: usize) -> Vec<u32> {
        let mut key: Vec<u32> = self.base[v].iter().map(|x| x.to_bits()).collect();
        for t in &self.targets {
            key.extend(t[v].iter().map(|x| x.to_bits()));
        }
        if let Some(skin) = &self.skin {
            key.extend(skin.joints[v]);
            key.extend(skin.weights[v].iter().map(|x| x.to_bits()));
        }
        key
    }

    /// The most joints with a weight above 0 at any vertex.
    fn influences(&self) -> usize {
        self.skin.as_ref().map_or(0, |skin| {
            skin.weights
                .iter()
                .map(|row| row.iter().filter(|&&x| x > 0.0).count())
                .max()
                .unwrap_or(0)
        })
    }
}

/// What a vertex attribute of this name is.
fn attribute_kind(name: &str) -> Option<AttributeKind> {
    if name.starts_with("TEXCOORD_") {
        Some(AttributeKind::TexCoord)
    } else if name.starts_with("COLOR_") {
        Some(AttributeKind::Color)
    } else if name == "NORMAL" {
        Some(AttributeKind::Normal)
    } else {
        None
    }
}

/// Node `node`'s mesh: positions, morph targets, skin, triangles, materials and attributes.
fn load_node_mesh(doc: &Document, node: usize, name: String) -> Result<NodeMesh, FormatError> {
    let path = doc.path.as_path();
    let n_json = &doc.json["nodes"][node];
    let mesh = &doc.json["meshes"][n_json["mesh"].as_u64().unwrap_or(0) as usize];
    let skin_index = n_json["skin"].as_u64().map(|s| s as usize);
    let mut m = NodeMesh {
        node,
        name,
        base: Vec::new(),
        targets: Vec::new(),
        skin: skin_index.map(|skin| NodeSkin {
            skin,
            joints: Vec::new(),
            weights: Vec::new(),
        }),
        default_weights: Vec::new(),
        triangles: Vec::new(),
        materials: Vec::new(),
        attributes: Vec::new(),
    };
    let prims = mesh["primitives"].as_array().cloned().unwrap_or_default();
    for (pi, prim) in prims.iter().enumerate() {
        let mode = prim["mode"].as_u64().unwrap_or(4);
        if mode != 4 {
            return Err(unsupported(
                path,
                format!(
                    "primitive {pi} of {} has mode {mode}; flatskin reads triangles (4)",
                    m.name
                ),
            ));
        }
        let first = m.base.len();
        let p = doc.floats(&prim["attributes"]["POSITION"], 3)?;
        let n = p.len() / 3;
        m.base.extend(p.chunks_exact(3).map(|c| [c[0], c[1], c[2]]));
        load_targets(doc, &mut m, prim, pi, n)?;
        if let Some(skin) = &mut m.skin {
            load_skin(doc, prim, pi, n, &mut skin.joints, &mut skin.weights)?;
        }
        load_attributes(doc, &mut m, prim, pi, first, n)?;
        let material = prim["material"].as_u64().map(|x| x as usize);
        let before = m.triangles.len();
        match prim.get("indices") {
            Some(ix) => {
                let ix = doc.integers(ix, 1)?;
                for t in ix.chunks_exact(3) {
                    if t.iter().any(|&i| i as usize >= n) {
                        return Err(
                            doc.bad(format!("primitive {pi}: an index past its {n} vertices"))
                        );
                    }
                    let f = first as u32;
                    m.triangles.push([f + t[0], f + t[1], f + t[2]]);
                }
            }
            None => {
                for t in 0..n / 3 {
                    let t = (first + 3 * t) as u32;
                    m.triangles.push([t, t + 1, t + 2]);
                }
            }
        }
        m.materials
            .extend(std::iter::repeat_n(material, m.triangles.len() - before));
    }
    if m.base.is_empty() {
        return Err(unsupported(path, format!("{} has no vertices", m.name)));
    }
    // A primitive without an attribute the others have gets zeros for it.
    let total = m.base.len();
    for a in &mut m.attributes {
        a.3.resize(total * a.2, 0.0);
    }
    m.default_weights = n_json["weights"]
        .as_array()
        .or(mesh["weights"].as_array())
        .map(|w| w.iter().map(|x| x.as_f64().unwrap_or(0.0) as f32).collect())
        .unwrap_or_else(|| vec![0.0; m.targets.len()]);
    Ok(m)
}

fn load_targets(
    doc: &Document,
    m: &mut NodeMesh,
    prim: &Value,
    pi: usize,
    n: usize,
) -> Result<(), FormatError> {
    let tgts = prim["targets"].as_array().cloned().unwrap_or_default();
    if pi == 0 {
        m.targets = vec![Vec::new(); tgts.len()];
    } else if tgts.len() != m.targets.len() {
        return Err(doc.bad(format!(
            "primitive {pi} has another number of morph targets"
        )));
    }
    for (k, t) in tgts.iter().enumerate() {
        let d = if t.get("POSITION").is_some() {
            doc.floats(&t["POSITION"], 3)?
        } else {
            vec![0.0; 3 * n]
        };
        if d.len() != 3 * n {
            return Err(doc.bad(format!("morph target {k} of primitive {pi}: wrong count")));
        }
        m.targets[k].extend(d.chunks_exact(3).map(|c| [c[0], c[1], c[2]]));
    }
    Ok(())
}

fn load_skin(
    doc: &Document,
    prim: &Value,
    pi: usize,
    n: usize,
    joints: &mut Vec<[u32; 8]>,
    weights: &mut Vec<[f32; 8]>,
) -> Result<(), FormatError> {
    let mut j = vec![[0u32; 8]; n];
    let mut w = vec![[0f32; 8]; n];
    let attributes = &prim["attributes"];
    for set in 0..2 {
        let (jk, wk) = (format!("JOINTS_{set}"), format!("WEIGHTS_{set}"));
        if attributes.get(&jk).is_none() {
            continue;
        }
        let jj = doc.integers(&attributes[&jk], 4)?;
        let ww = doc.floats(&attributes[&wk], 4)?;
        if jj.len() != 4 * n || ww.len() != 4 * n {
            return Err(doc.bad(format!("primitive {pi}: {jk}/{wk} counts")));
        }
        for v in 0..n {
            for c in 0..4 {
                j[v][4 * set + c] = jj[4 * v + c];
                w[v][4 * set + c] = ww[4 * v + c];
            }
        }
    }
    if attributes.get("JOINTS_2").is_some() {
        return Err(unsupported(
            &doc.path,
            "more than 8 joint influences (JOINTS_2)",
        ));
    }
    joints.extend(j);
    weights.extend(w);
    Ok(())
}

/// Appends primitive `pi`'s UV sets, colours and normals (its `n` vertices from `first`).
fn load_attributes(
    doc: &Document,
    m: &mut NodeMesh,
    prim: &Value,
    pi: usize,
    first: usize,
    n: usize,
) -> Result<(), FormatError> {
    let Some(attributes) = prim["attributes"].as_object() else {
        return Ok(());
    };
    let mut names: Vec<&String> = attributes.keys().collect();
    names.sort();
    for name in names {
        let Some(kind) = attribute_kind(name) else {
            continue;
        };
        let accessor =
            &doc.json["accessors"][attributes[name].as_u64().unwrap_or(u64::MAX) as usize];
        let components = match accessor["type"].as_str() {
            Some("VEC2") => 2,
            Some("VEC3") => 3,
            Some("VEC4") => 4,
            other => {
                return Err(doc.bad(format!("primitive {pi}: {name} of type {other:?}")));
            }
        };
        let values = doc.floats(&attributes[name], components)?;
        if values.len() != n * components {
            return Err(doc.bad(format!(
                "primitive {pi} of {}: {name} has {} values for its {n} vertices",
                m.name,
                values.len() / components
            )));
        }
        let slot = match m.attributes.iter().position(|a| &a.0 == name) {
            Some(k) if m.attributes[k].2 == components => k,
            Some(_) => {
                return Err(doc.bad(format!(
                    "primitive {pi} of {}: {name} with {components} components, another primitive's has {}",
                    m.name,
                    m.attributes.iter().find(|a| &a.0 == name).map_or(0, |a| a.2)
                )));
            }
            None => {
                m.attributes
                    .push((name.clone(), kind, components, Vec::new()));
                m.attributes.len() - 1
            }
        };
        let a = &mut m.attributes[slot].3;
        a.resize(first * components, 0.0);
        a.extend_from_slice(&values);
    }
    Ok(())
}

/// A chosen animation's channels and the union of their key times.
struct TrackChannels {
    name: String,
    channels: Vec<Channel>,
    keys: Vec<f32>,
}

/// The channels of animations `chosen`, each morph-weights channel as wide as the mesh of
/// the node it targets.
fn track_channels(
    doc: &Document,
    chosen: &[usize],
    name: String,
) -> Result<TrackChannels, FormatError> {
    let json = &doc.json;
    let nodes = json["nodes"].as_array().map_or(0, Vec::len);
    let targets_of = |node: usize| -> usize {
        json["nodes"][node]["mesh"]
            .as_u64()
            .and_then(|m| json["meshes"][m as usize]["primitives"][0]["targets"].as_array())
            .map_or(0, Vec::len)
    };
    let mut channels = Vec::new();
    let mut keys: Vec<f32> = Vec::new();
    for &a in chosen {
        let animation = &json["animations"][a];
        let samplers = animation["samplers"]
            .as_array()
            .cloned()
            .unwrap_or_default();
        for (ci, c) in animation["channels"]
            .as_array()
            .into_iter()
            .flatten()
            .enumerate()
        {
            let Some(target) = c["target"]["node"].as_u64().map(|t| t as usize) else {
                continue;
            };
            if target >= nodes {
                return Err(doc.bad(format!(
                    "animation {name:?}, channel {ci}: node {target} does not exist"
                )));
            }
            let path_name = c["target"]["path"].as_str().unwrap_or("").to_string();
            let width = match path_name.as_str() {
                "translation" | "scale" => 3,
                "rotation" => 4,
                "weights" => targets_of(target).max(1),
                _ => continue,
            };
            let s = c["sampler"]
                .as_u64()
                .and_then(|s| samplers.get(s as usize))
                .ok_or_else(|| doc.bad(format!("animation {name:?}, channel {ci}: no sampler")))?;
            let times = doc.floats(&s["input"], 1)?;
            let interpolation = s["interpolation"].as_str().unwrap_or("LINEAR").to_string();
            let per_key = if interpolation == "CUBICSPLINE" { 3 } else { 1 };
            let components = if path_name == "weights" { 1 } else { width };
            let values = doc.floats(&s["output"], components)?;
            if times.is_empty() || values.len() != times.len() * per_key * width {
                return Err(doc.bad(format!(
                    "animation {name:?}, channel {ci}: {} keys but {} values for {width} a key",
                    times.len(),
                    values.len()
                )));
            }
            if times.iter().any(|t| !t.is_finite()) || times.windows(2).any(|w| w[1] < w[0]) {
                return Err(doc.bad(format!(
                    "animation {name:?}, channel {ci}: key times not increasing"
                )));
            }
            keys.extend_from_slice(&times);
            channels.push(Channel {
                node: target,
                path: path_name,
                times,
                values,
                width,
                interpolation,
            });
        }
    }
    keys.sort_by(f32::total_cmp);
    keys.dedup_by(|a, b| (*a - *b).abs() <= 1e-6 * a.abs().max(1.0));
    if keys.is_empty() {
        return Err(unsupported(
            &doc.path,
            format!("animation {name:?} has no keys: a track needs at least one"),
        ));
    }
    Ok(TrackChannels {
        name,
        channels,
        keys,
    })
}

/// The node tree's rest transforms and parents, for global matrices at any time.
struct Scene {
    parent: Vec<Option<usize>>,
    rest: Vec<Trs>,
}

impl Scene {
    fn of(doc: &Document) -> Scene {
        let nodes = doc.json["nodes"].as_array().cloned().unwrap_or_default();
        let mut parent = vec![None; nodes.len()];
        for (i, n) in nodes.iter().enumerate() {
            for c in n["children"].as_array().into_iter().flatten() {
                if let Some(c) = c.as_u64().filter(|&c| (c as usize) < nodes.len()) {
                    parent[c as usize] = Some(i);
                }
            }
        }
        Scene {
            parent,
            rest: nodes.iter().map(Trs::of).collect(),
        }
    }

    /// Node `i`'s global matrix under the transforms `trs`.
    fn global(
        &self,
        doc: &Document,
        trs: &[Trs],
        mut i: usize,
    ) -> Result<Matrix4<f32>, FormatError> {
        let mut m = trs[i].matrix();
        let mut depth = 0;
        while let Some(p) = self.parent[i] {
            m = trs[p].matrix() * m;
            i = p;
            depth += 1;
            if depth > trs.len() {
                return Err(doc.bad("the node hierarchy has a loop"));
            }
        }
        Ok(m)
    }

    /// True when node `i` or one of its ancestors is moved by a channel of `channels`.
    fn moved(&self, channels: &[&Channel], mut i: usize) -> bool {
        for _ in 0..=self.rest.len() {
            if channels.iter().any(|c| c.node == i && c.path != "weights") {
                return true;
            }
            match self.parent[i] {
                Some(p) => i = p,
                None => return false,
            }
        }
        false
    }
}

/// A node that is not skinned has its rest pose in the scene (its global matrix applied):
/// its authored normals are turned alike (by the inverse transpose, renormalised; left as
/// stored, bit for bit, when the matrix has no rotation or scale).
fn rest_normals(doc: &Document, scene: &Scene, m: &mut NodeMesh) -> Result<(), FormatError> {
    if m.skin.is_some() {
        return Ok(());
    }
    let g = scene.global(doc, &scene.rest, m.node)?;
    let linear: nalgebra::Matrix3<f32> = g.fixed_view::<3, 3>(0, 0).into_owned();
    if linear == nalgebra::Matrix3::identity() {
        return Ok(());
    }
    let Some(turn) = linear.try_inverse().map(|i| i.transpose()) else {
        return Ok(());
    };
    for a in m
        .attributes
        .iter_mut()
        .filter(|a| a.1 == AttributeKind::Normal)
    {
        for v in a.3.chunks_exact_mut(3) {
            let n = turn * Vector3::new(v[0], v[1], v[2]);
            let n = n.try_normalize(0.0).unwrap_or(n);
            v.copy_from_slice(&[n.x, n.y, n.z]);
        }
    }
    Ok(())
}

/// A skin's joints and their inverse bind matrices.
fn skin_joints(doc: &Document, index: usize) -> Result<Skin, FormatError> {
    let nodes = doc.json["nodes"].as_array().map_or(0, Vec::len);
    let skin = &doc.json["skins"][index];
    let j: Vec<usize> = skin["joints"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|j| j.as_u64().map(|j| j as usize).filter(|&j| j < nodes))
        .collect::<Option<_>>()
        .ok_or_else(|| doc.bad("a skin joint is not a node"))?;
    let ibm = match skin.get("inverseBindMatrices") {
        Some(a) => doc
            .floats(a, 16)?
            .chunks_exact(16)
            .map(Matrix4::from_column_slice)
            .collect(),
        None => vec![Matrix4::identity(); j.len()],
    };
    if ibm.len() != j.len() {
        return Err(doc.bad("the skin's inverse bind matrices do not match its joints"));
    }
    Ok(Skin {
        index,
        joints: j,
        inverse_binds: ibm,
    })
}

/// The welded vertices: for every node's glTF vertex its welded index, and for every welded
/// vertex one (node, vertex) it stands for.
struct Weld {
    of: Vec<Vec<u32>>,
    representative: Vec<(usize, usize)>,
}

fn weld(meshes: &[NodeMesh]) -> Weld {
    let mut of = Vec::with_capacity(meshes.len());
    let mut representative = Vec::new();
    for (k, m) in meshes.iter().enumerate() {
        let mut seen: std::collections::HashMap<Vec<u32>, u32> = Default::default();
        of.push(
            (0..m.base.len())
                .map(|v| {
                    *seen.entry(m.weld_key(v)).or_insert_with(|| {
                        representative.push((k, v));
                        (representative.len() - 1) as u32
                    })
                })
                .collect(),
        );
    }
    Weld { of, representative }
}

/// The positions of every welded vertex at time `t` of `track` (rest: the bind pose, when
/// `track` is `None`).
fn evaluate(
    doc: &Document,
    scene: &Scene,
    meshes: &[NodeMesh],
    skins: &[Skin],
    weld: &Weld,
    track: Option<(&TrackChannels, f32)>,
    out: &mut Vec<[f32; 3]>,
) -> Result<(), FormatError> {
    let mut trs = scene.rest.clone();
    let mut morph: Vec<Vec<f32>> = meshes.iter().map(|m| m.default_weights.clone()).collect();
    if let Some((track, t)) = track {
        for c in &track.channels {
            let v = c.sample(t);
            let r = &mut trs[c.node];
            match c.path.as_str() {
                "translation" => r.t = Vector3::new(v[0], v[1], v[2]),
                "scale" => r.s = Vector3::new(v[0], v[1], v[2]),
                "rotation" => {
                    r.r = UnitQuaternion::from_quaternion(Quaternion::new(v[3], v[0], v[1], v[2]))
                }
                _ => {
                    for (k, m) in meshes.iter().enumerate() {
                        if m.node == c.node {
                            morph[k] = v.clone();
                        }
                    }
                }
            }
            if c.path != "weights" {
                r.matrix = None;
            }
        }
    }
    let mut skinning = Vec::with_capacity(skins.len());
    for skin in skins {
        let m: Vec<Matrix4<f32>> = match track {
            // At rest the skin is at its bind pose: every joint matrix is the identity.
            None => vec![Matrix4::identity(); skin.joints.len()],
            Some(_) => skin
                .joints
                .iter()
                .zip(&skin.inverse_binds)
                .map(|(&j, ibm)| scene.global(doc, &trs, j).map(|g| g * ibm))
                .collect::<Result<_, _>>()?,
        };
        skinning.push((skin.index, m));
    }
    let node_matrices: Vec<Matrix4<f32>> = meshes
        .iter()
        .map(|m| scene.global(doc, &trs, m.node))
        .collect::<Result<_, _>>()?;
    for &(k, v) in &weld.representative {
        let m = &meshes[k];
        let mut p = Vector3::new(m.base[v][0], m.base[v][1], m.base[v][2]);
        for (t, target) in m.targets.iter().enumerate() {
            let w = morph[k].get(t).copied().unwrap_or(0.0);
            p += w * Vector3::new(target[v][0], target[v][1], target[v][2]);
        }
        let h = Vector4::new(p.x, p.y, p.z, 1.0);
        let q = match &m.skin {
            Some(skin) => {
                let matrices = &skinning
                    .iter()
                    .find(|x| x.0 == skin.skin)
                    .expect("skin loaded")
                    .1;
                let mut b = Matrix4::zeros();
                for c in 0..8 {
                    let w = skin.weights[v][c];
                    if w != 0.0 {
                        b += matrices[skin.joints[v][c] as usize] * w;
                    }
                }
                b * h
            }
            None => node_matrices[k] * h,
        };
        out.push([q.x, q.y, q.z]);
    }
    Ok(())
}

/// The animations to read as tracks: every one (each a track), the one `animation` names,
/// or with `"all"` every one played together as one track.
fn chosen_tracks(
    doc: &Document,
    animation: Option<&str>,
) -> Result<Vec<(String, Vec<usize>)>, FormatError> {
    let count = doc.json["animations"].as_array().map_or(0, Vec::len);
    if count == 0 {
        return Err(unsupported(&doc.path, "no animation: nothing moves"));
    }
    let name_of = |i: usize| {
        doc.json["animations"][i]["name"]
            .as_str()
            .filter(|n| !n.is_empty())
            .map_or_else(|| format!("animation {i}"), str::to_string)
    };
    Ok(match animation {
        None => {
            let mut tracks: Vec<(String, Vec<usize>)> = Vec::new();
            for i in 0..count {
                let mut name = name_of(i);
                if tracks.iter().any(|t| t.0 == name) {
                    name = format!("{name} ({i})");
                }
                tracks.push((name, vec![i]));
            }
            tracks
        }
        Some("all") => vec![("all".to_string(), (0..count).collect())],
        Some(a) => {
            let i = (0..count)
                .find(|&i| name_of(i) == a || a.parse() == Ok(i))
                .ok_or_else(|| {
                    unsupported(
                        &doc.path,
                        format!(
                            "no animation {a:?}; the file has {} (or say all)",
                            (0..count).map(name_of).collect::<Vec<_>>().join(", ")
                        ),
                    )
                })?;
            vec![(name_of(i), vec![i])]
        }
    })
}

/// Key times as a track's timing: a rate (a whole number of frames a second when the keys are
/// within rounding of one) when `start + k / fps`, evaluated in f32 as players do, gives every
/// key bit for bit; otherwise every key time, as stored.
fn track_timing(keys: &[f32]) -> TrackTiming {
    let n = keys.len();
    if n >= 2 {
        let dt = (keys[n - 1] as f64 - keys[0] as f64) / (n - 1) as f64;
        let fps = 1.0 / dt;
        let candidates = [fps.round(), fps];
        for fps in candidates.map(|f| f as f32) {
            let timing = TrackTiming::Uniform {
                fps,
                start: keys[0],
            };
            let exact = fps.is_finite()
                && fps > 0.0
                && keys
                    .iter()
                    .enumerate()
                    .all(|(k, &t)| keys[0] + k as f32 / fps == t);
            if exact {
                return timing;
            }
        }
        return TrackTiming::Times(keys.to_vec());
    }
    TrackTiming::Uniform {
        fps: DEFAULT_FPS,
        start: keys[0],
    }
}

/// Frames per second of a track whose single key gives no rate.
const DEFAULT_FPS: f32 = 24.0;

/// The whole animation's timing (what PC2 and MDD writers keep): the first track's rate, or
/// every key time when the file is one track with uneven keys.
fn animation_timing(tracks: &[Track]) -> Timing {
    match tracks[0].timing() {
        TrackTiming::Uniform { fps, start } => Timing {
            start_frame: start * fps,
            sample_rate: 1.0,
            fps: *fps,
            frame_times: None,
        },
        TrackTiming::Times(t) => {
            let rate = (t.len() - 1).max(1) as f32 / (t[t.len() - 1] - t[0]).max(f32::EPSILON);
            Timing {
                start_frame: t[0] * rate,
                sample_rate: 1.0,
                fps: rate,
                frame_times: (tracks.len() == 1).then(|| t.clone()),
            }
        }
    }
}

/// Per-corner attributes of the welded asset: each glTF vertex attribute name becomes one
/// face-varying attribute, its distinct values (bit for bit) indexed by every corner. A node
/// without it gets zeros.
fn corner_attributes(meshes: &[NodeMesh]) -> Result<Vec<Attribute>, CodingError> {
    let mut names: Vec<(String, AttributeKind, usize)> = Vec::new();
    for m in meshes {
        for a in &m.attributes {
            if !names.iter().any(|n| n.0 == a.0) {
                names.push((a.0.clone(), a.1, a.2));
            }
        }
    }
    let mut out = Vec::new();
    for (name, kind, components) in names {
        let mut values: Vec<f32> = Vec::new();
        let mut index: std::collections::HashMap<Vec<u32>, u32> = Default::default();
        let mut corners = Vec::new();
        for m in meshes {
            let a = m
                .attributes
                .iter()
                .find(|a| a.0 == name && a.2 == components);
            for tri in &m.triangles {
                for &v in tri {
                    let value: Vec<f32> = match a {
                        Some(a) => {
                            a.3[v as usize * components..(v as usize + 1) * components].to_vec()
                        }
                        None => vec![0.0; components],
                    };
                    let key: Vec<u32> = value.iter().map(|x| x.to_bits()).collect();
                    let i = *index.entry(key).or_insert_with(|| {
                        values.extend_from_slice(&value);
                        (values.len() / components - 1) as u32
                    });
                    corners.push(i);
                }
            }
        }
        out.push(Attribute::new(kind, name, components, values, corners)?);
    }
    Ok(out)
}

/// The materials document (glTF's own `materials`, `textures`, `samplers` and `images`, the
/// material extensions it uses) and the images' bytes.
fn materials_of(doc: &Document) -> Result<(Option<String>, Vec<Image>), FormatError> {
    let json = &doc.json;
    let materials = json["materials"].as_array().cloned().unwrap_or_default();
    let mut images = Vec::new();
    let mut described = Vec::new();
    for (i, im) in json["images"].as_array().into_iter().flatten().enumerate() {
        let name = im["name"].as_str().unwrap_or("").to_string();
        let bad = |e: CodingError| {
            invalid(
                &doc.path,
                Problem::Unsupported {
                    format: "glTF",
                    detail: format!("image {i}: {}", e.problem),
                },
            )
        };
        let image = if let Some(view) = im["bufferView"].as_u64() {
            let (bytes, _) = doc.view(view, 0)?;
            Image::embedded(name, bytes.to_vec()).map_err(bad)?
        } else if let Some(uri) = im["uri"].as_str() {
            if uri.starts_with("data:") {
                let comma = uri.find(',').unwrap_or(uri.len());
                let bytes = base64_decode(&uri[comma + 1..])
                    .ok_or_else(|| doc.bad(format!("image {i}: bad base64")))?;
                Image::embedded(name, bytes).map_err(bad)?
            } else {
                let file = doc.folder.as_ref().map(|f| f.join(percent_decode(uri)));
                match file.map(std::fs::read) {
                    Some(Ok(bytes)) => Image::embedded(name, bytes).map_err(bad)?,
                    _ => Image::external(name, im["mimeType"].as_str().unwrap_or(""), uri)
                        .map_err(bad)?,
                }
            }
        } else {
            return Err(doc.bad(format!("image {i} has neither a buffer view nor a uri")));
        };
        described.push(json!({"name": image.name(), "mimeType": image.mime()}));
        images.push(image);
    }
    if materials.is_empty() && images.is_empty() {
        return Ok((None, images));
    }
    let used: Vec<Value> = json["extensionsUsed"]
        .as_array()
        .into_iter()
        .flatten()
        .filter(|e| {
            e.as_str().is_some_and(|e| {
                e.starts_with("KHR_materials_")
                    || e.starts_with("KHR_texture_")
                    || e.starts_with("EXT_texture_")
            })
        })
        .cloned()
        .collect();
    let mut document = json!({
        "materials": materials,
        "textures": json["textures"].as_array().cloned().unwrap_or_default(),
        "samplers": json["samplers"].as_array().cloned().unwrap_or_default(),
        "images": described,
    });
    if !used.is_empty() {
        document["extensionsUsed"] = json!(used);
    }
    Ok((Some(document.to_string()), images))
}

/// What a reader saw of a skin: the most influences of a vertex and the joints.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SkinSummary {
    /// The most joints with a weight above zero at one vertex.
    pub influences: usize,
    /// Joints of the skins the asset's meshes use.
    pub joints: usize,
}

/// Reads a glTF 2.0 file's animated meshes as one asset (see the module documentation).
///
/// `object` picks one mesh node (its name or its mesh's); `None` takes every node that
/// deforms (skinned, morphed by an animation, or moved by an animated node). `animation`
/// picks one animation by name or index, or `"all"` to play every one together as one track;
/// `None` reads every animation as a track.
pub fn read_gltf(
    path: &Path,
    object: Option<&str>,
    animation: Option<&str>,
) -> Result<LoadedCache, FormatError> {
    read_gltf_from(path, Source::open(path)?, object, animation)
}

/// [`read_gltf`] of bytes from `source`, named `path` in messages.
pub(crate) fn read_gltf_from(
    path: &Path,
    source: Source,
    object: Option<&str>,
    animation: Option<&str>,
) -> Result<LoadedCache, FormatError> {
    let doc = Document::open(path, source)?;
    let scene = Scene::of(&doc);
    let tracks: Vec<TrackChannels> = chosen_tracks(&doc, animation)?
        .into_iter()
        .map(|(name, chosen)| track_channels(&doc, &chosen, name))
        .collect::<Result<_, _>>()?;
    let all_channels: Vec<&Channel> = tracks.iter().flat_map(|t| &t.channels).collect();
    let (chosen, mut notes) = chosen_nodes(&doc, &scene, &all_channels, object)?;
    let mut meshes: Vec<NodeMesh> = chosen
        .into_iter()
        .map(|(node, name)| load_node_mesh(&doc, node, name))
        .collect::<Result<_, _>>()?;
    for m in &mut meshes {
        rest_normals(&doc, &scene, m)?;
    }
    let mut skins: Vec<Skin> = Vec::new();
    for m in &meshes {
        if let Some(node_skin) = &m.skin {
            let k = match skins.iter().position(|x| x.index == node_skin.skin) {
                Some(k) => k,
                None => {
                    skins.push(skin_joints(&doc, node_skin.skin)?);
                    skins.len() - 1
                }
            };
            let count = skins[k].joints.len();
            if node_skin
                .joints
                .iter()
                .flatten()
                .any(|&j| j as usize >= count)
            {
                return Err(doc.bad("a vertex names a joint the skin does not have"));
            }
        }
    }
    let weld = weld(&meshes);
    let n = weld.representative.len();
    let mut rest = Vec::with_capacity(n);
    evaluate(&doc, &scene, &meshes, &skins, &weld, None, &mut rest)?;
    let frames: usize = tracks.iter().map(|t| t.keys.len()).sum();
    let mut positions = Vec::with_capacity(n * frames);
    let mut stored = Vec::with_capacity(tracks.len());
    for t in &tracks {
        let first = positions.len() / n;
        for &key in &t.keys {
            evaluate(
                &doc,
                &scene,
                &meshes,
                &skins,
                &weld,
                Some((t, key)),
                &mut positions,
            )?;
        }
        let track = Track::new(t.name.clone(), first, t.keys.len(), track_timing(&t.keys))
            .map_err(|e| doc.bad(e.to_string()))?;
        stored.push(track);
    }
    let triangles: Vec<[u32; 3]> = meshes
        .iter()
        .zip(&weld.of)
        .flat_map(|(m, of)| m.triangles.iter().map(move |t| t.map(|v| of[v as usize])))
        .collect();
    let asset = asset_of(&doc, &meshes, stored, frames, triangles.len())?;
    if tracks.len() > 1 {
        notes.push(ReadNote::with_hint(
            format!(
                "{}: read {} tracks ({})",
                path.display(),
                tracks.len(),
                tracks
                    .iter()
                    .map(|t| t.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            Hint::PicksOne(ReadOption::Animation),
        ));
    }
    let skin = (!skins.is_empty()).then(|| SkinSummary {
        influences: meshes.iter().map(NodeMesh::influences).max().unwrap_or(0),
        joints: skins.iter().map(|s| s.joints.len()).sum(),
    });
    let cache = Cache {
        vertices: n,
        positions,
        timing: animation_timing(asset.tracks()),
    };
    let mut loaded = LoadedCache::scene(path, cache, triangles, notes, UpAxis::Y)?;
    if let Some(m) = &mut loaded.first_mesh {
        m.positions = rest;
    }
    loaded.asset = asset;
    loaded.skin = skin;
    Ok(loaded)
}

/// The asset's tracks, meshes with their faces' materials, attributes, materials and images.
fn asset_of(
    doc: &Document,
    meshes: &[NodeMesh],
    tracks: Vec<Track>,
    frames: usize,
    triangles: usize,
) -> Result<Asset, FormatError> {
    let bad = |e: CodingError| doc.bad(e.to_string());
    let (materials, images) = materials_of(doc)?;
    let material_count = doc.json["materials"].as_array().map_or(0, Vec::len);
    let mut names = Vec::new();
    let (mut face_mesh, mut face_material) = (Vec::new(), Vec::new());
    for (k, m) in meshes.iter().enumerate() {
        names.push(m.name.chars().take(64).collect());
        face_mesh.extend(std::iter::repeat_n(k as u16, m.triangles.len()));
        for &mat in &m.materials {
            face_material.push(match mat {
                Some(i) if i < material_count => i as u16,
                Some(i) => return Err(doc.bad(format!("{}: material {i} does not exist", m.name))),
                None => NO_MATERIAL,
            });
        }
    }
    let parts = Parts::new(names, material_count, face_mesh, face_material).map_err(bad)?;
    let attributes = corner_attributes(meshes).map_err(bad)?;
    Asset::new(
        tracks,
        Some(parts),
        attributes,
        materials,
        images,
        frames,
        triangles,
    )
    .map_err(bad)
}

/// The mesh nodes to read: the one `object` names, else every node that deforms under
/// `channels` (skinned, morphed, or moved by an animated node), with a note naming the
/// still ones left out; when none deforms, the largest.
fn chosen_nodes(
    doc: &Document,
    scene: &Scene,
    channels: &[&Channel],
    object: Option<&str>,
) -> Result<(ChosenNodes, Vec<ReadNote>), FormatError> {
    let json = &doc.json;
    let nodes = json["nodes"].as_array().cloned().unwrap_or_default();
    let meshes = json["meshes"].as_array().cloned().unwrap_or_default();
    let vertex_count = |mesh: &Value| -> u64 {
        mesh["primitives"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|p| {
                let a = p["attributes"]["POSITION"].as_u64()?;
                json["accessors"][a as usize]["count"].as_u64()
            })
            .sum()
    };
    let candidates: Vec<(usize, String, u64)> = nodes
        .iter()
        .enumerate()
        .filter_map(|(i, n)| {
            let m = meshes.get(n["mesh"].as_u64()? as usize)?;
            let name = n["name"]
                .as_str()
                .map(str::to_string)
                .unwrap_or_else(|| format!("node {i}"));
            Some((i, name, vertex_count(m)))
        })
        .collect();
    if candidates.is_empty() {
        return Err(unsupported(&doc.path, "no node with a mesh"));
    }
    let offered: Vec<SceneMesh> = candidates
        .iter()
        .map(|(i, name, vertices)| SceneMesh {
            label: name.clone(),
            aliases: meshes[nodes[*i]["mesh"].as_u64().unwrap_or(0) as usize]["name"]
                .as_str()
                .map(str::to_string)
                .into_iter()
                .collect(),
            vertices: *vertices,
        })
        .collect();
    if object.is_some() {
        let (k, notes) = choose_mesh(&doc.path, "glTF", &offered, object)?;
        return Ok((vec![(candidates[k].0, candidates[k].1.clone())], notes));
    }
    let deforms = |i: usize| {
        nodes[i].get("skin").is_some()
            || channels.iter().any(|c| c.node == i && c.path == "weights")
            || scene.moved(channels, i)
    };
    let (moving, still): (Vec<_>, Vec<_>) = candidates.iter().partition(|c| deforms(c.0));
    let mut notes = Vec::new();
    if moving.is_empty() {
        let (k, notes) = choose_mesh(&doc.path, "glTF", &offered, None)?;
        return Ok((vec![(candidates[k].0, candidates[k].1.clone())], notes));
    }
    if !still.is_empty() {
        notes.push(ReadNote::with_hint(
            format!(
                "{}: left out {} mesh{} that no animation moves: {}",
                doc.path.display(),
                still.len(),
                if still.len() == 1 { "" } else { "es" },
                still
                    .iter()
                    .map(|c| c.1.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            Hint::PicksOne(ReadOption::Object),
        ));
    }
    Ok((
        moving.into_iter().map(|c| (c.0, c.1.clone())).collect(),
        notes,
    ))
}
