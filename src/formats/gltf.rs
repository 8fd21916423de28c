//! glTF 2.0 input (`.gltf`, `.glb`): a mesh animated by morph-target weights, by a skin, or by
//! its nodes, evaluated at every key time of the file's first animation.
//!
//! The mesh is the node with the most vertices (all its triangle primitives, their vertices
//! one after the other, as stored: glTF keeps one vertex per distinct corner attribute set),
//! or the node or mesh that `--object` names. At each key time (the union of the first
//! animation's sampler inputs) its positions are
//! `p = POSITION + sum_k w_k(t) * target_k.POSITION` (weights from the animation, else the
//! node's, else the mesh's), then, for a skinned node,
//! `sum_j W_j * (G_joint_j(t) * IBM_j) * p` with the joints' global matrices, otherwise
//! `G_node(t) * p`. Channels interpolate as the spec says (STEP, LINEAR with slerp for
//! rotations, CUBICSPLINE). Coordinates come out as stored: glTF is Y up, in metres.
//!
//! Buffers: the GLB's binary chunk, `data:` URIs (base64) and files next to the `.gltf`.
//! Every accessor is checked against its buffer view and buffer before anything is read;
//! sparse accessors and normalised integer components (KHR_mesh_quantization) are read.
//! Refused with a message: points and lines, no animation, more than 8 influences, and any
//! other required extension (Draco, meshopt: their geometry would read as zeros).

use std::path::{Path, PathBuf};

use nalgebra::{Matrix4, Quaternion, UnitQuaternion, Vector3, Vector4};
use serde_json::Value;

use super::{FormatError, LoadedCache, Problem, SceneMesh, UpAxis, choose_mesh, invalid, io_err};
use crate::animation::{Cache, Timing};

/// Files larger than this are refused (glTF files are loaded whole, as their format intends).
const MAX_FILE: u64 = 1 << 34;

struct Document {
    path: PathBuf,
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

/// Decodes standard base64 (RFC 4648, with or without padding).
fn base64_decode(text: &str) -> Option<Vec<u8>> {
    let mut out = Vec::with_capacity(text.len() / 4 * 3);
    let mut acc = 0u32;
    let mut bits = 0;
    for c in text.bytes() {
        let v = match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' | b'-' => 62,
            b'/' | b'_' => 63,
            b'=' => break,
            b'\r' | b'\n' | b' ' => continue,
            _ => return None,
        };
        acc = (acc << 6) | v as u32;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
        }
    }
    Some(out)
}

impl Document {
    fn open(path: &Path) -> Result<Document, FormatError> {
        let len = std::fs::metadata(path).map_err(|e| io_err(path, e))?.len();
        if len > MAX_FILE {
            return Err(unsupported(path, format!("a file of {len} bytes")));
        }
        let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
        let (json, bin) = if bytes.starts_with(b"glTF") {
            if bytes.len() < 20 {
                return Err(invalid(
                    path,
                    Problem::Truncated {
                        what: "GLB header",
                        expected: 20,
                        actual: bytes.len() as u64,
                    },
                ));
            }
            let u = |i: usize| u32::from_le_bytes(bytes[i..i + 4].try_into().expect("4 bytes"));
            if u(4) != 2 {
                return Err(invalid(
                    path,
                    Problem::UnsupportedVersion {
                        format: "GLB",
                        version: u(4) as i64,
                    },
                ));
            }
            if u(8) as usize != bytes.len() {
                return Err(malformed(
                    path,
                    format!(
                        "the header says {} bytes, the file has {}",
                        u(8),
                        bytes.len()
                    ),
                ));
            }
            let mut chunks = Vec::new();
            let mut at = 12usize;
            while at + 8 <= bytes.len() {
                let n = u(at) as usize;
                let kind = u(at + 4);
                let end = (at + 8)
                    .checked_add(n)
                    .filter(|&e| e <= bytes.len())
                    .ok_or_else(|| malformed(path, format!("chunk at {at} runs past the end")))?;
                chunks.push((kind, at + 8..end));
                at = end;
            }
            let json = chunks
                .iter()
                .find(|c| c.0 == 0x4E4F_534A)
                .ok_or_else(|| malformed(path, "no JSON chunk"))?;
            let bin = chunks.iter().find(|c| c.0 == 0x004E_4942);
            (
                bytes[json.1.clone()].to_vec(),
                bin.map(|b| bytes[b.1.clone()].to_vec()),
            )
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
                    let file = path
                        .parent()
                        .unwrap_or(Path::new("."))
                        .join(percent_decode(uri));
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

/// Reads a glTF 2.0 file's mesh animation (see the module documentation).
///
/// `animation` picks the animation by name or index, or `"all"` to play every one together;
/// `None` plays the first.
pub fn read_gltf(
    path: &Path,
    object: Option<&str>,
    animation: Option<&str>,
) -> Result<LoadedCache, FormatError> {
    let doc = Document::open(path)?;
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
        return Err(unsupported(path, "no node with a mesh"));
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
    let (chosen, mut notes) = choose_mesh(path, "glTF", &offered, object)?;
    let chosen = &candidates[chosen];
    let node_index = chosen.0;
    let node = &nodes[node_index];
    let mesh = &meshes[node["mesh"].as_u64().unwrap_or(0) as usize];

    // The mesh: every triangle primitive, one after the other.
    let mut base: Vec<[f32; 3]> = Vec::new();
    let mut targets: Vec<Vec<[f32; 3]>> = Vec::new();
    let mut joints: Vec<[u32; 8]> = Vec::new();
    let mut weights: Vec<[f32; 8]> = Vec::new();
    let mut triangles = Vec::new();
    let skinned = node["skin"].as_u64();
    for (pi, prim) in mesh["primitives"]
        .as_array()
        .into_iter()
        .flatten()
        .enumerate()
    {
        let mode = prim["mode"].as_u64().unwrap_or(4);
        if mode != 4 {
            return Err(unsupported(
                path,
                format!(
                    "primitive {pi} of {} has mode {mode}; flatskin reads triangles (4)",
                    chosen.1
                ),
            ));
        }
        let first = base.len() as u32;
        let p = doc.floats(&prim["attributes"]["POSITION"], 3)?;
        let n = p.len() / 3;
        base.extend(p.chunks_exact(3).map(|c| [c[0], c[1], c[2]]));
        let tgts = prim["targets"].as_array().cloned().unwrap_or_default();
        if pi == 0 {
            targets = vec![Vec::new(); tgts.len()];
        } else if tgts.len() != targets.len() {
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
            targets[k].extend(d.chunks_exact(3).map(|c| [c[0], c[1], c[2]]));
        }
        if skinned.is_some() {
            let mut j = vec![[0u32; 8]; n];
            let mut w = vec![[0f32; 8]; n];
            for set in 0..2 {
                let (jk, wk) = (format!("JOINTS_{set}"), format!("WEIGHTS_{set}"));
                let attributes = &prim["attributes"];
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
            if prim["attributes"].get("JOINTS_2").is_some() {
                return Err(unsupported(path, "more than 8 joint influences (JOINTS_2)"));
            }
            joints.extend(j);
            weights.extend(w);
        }
        match prim.get("indices") {
            Some(ix) => {
                let ix = doc.integers(ix, 1)?;
                for t in ix.chunks_exact(3) {
                    if t.iter().any(|&i| i as usize >= n) {
                        return Err(
                            doc.bad(format!("primitive {pi}: an index past its {n} vertices"))
                        );
                    }
                    triangles.push([first + t[0], first + t[1], first + t[2]]);
                }
            }
            None => {
                for t in 0..n / 3 {
                    let t = first + 3 * t as u32;
                    triangles.push([t, t + 1, t + 2]);
                }
            }
        }
    }
    if base.is_empty() {
        return Err(unsupported(path, format!("{} has no vertices", chosen.1)));
    }

    // The chosen animations' channels and key times.
    let animations = json["animations"].as_array().cloned().unwrap_or_default();
    if animations.is_empty() {
        return Err(unsupported(path, "no animation: nothing moves"));
    }
    let name_of = |i: usize| {
        animations[i]["name"]
            .as_str()
            .map_or_else(|| format!("{i}"), str::to_string)
    };
    let chosen_animations: Vec<usize> = match animation {
        None => vec![0],
        Some("all") => (0..animations.len()).collect(),
        Some(a) => vec![
            (0..animations.len())
                .find(|&i| name_of(i) == a || a.parse() == Ok(i))
                .ok_or_else(|| {
                    unsupported(
                        path,
                        format!(
                            "no animation {a:?}; the file has {} (or say all)",
                            (0..animations.len())
                                .map(name_of)
                                .collect::<Vec<_>>()
                                .join(", ")
                        ),
                    )
                })?,
        ],
    };
    if animations.len() > 1 && chosen_animations.len() == 1 {
        notes.push(format!(
            "{}: played animation {} of {} ({}); --animation NAME picks another, --animation all \
             plays them together (Blender writes one per action)",
            path.display(),
            name_of(chosen_animations[0]),
            animations.len(),
            (0..animations.len())
                .map(name_of)
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    let mut channels = Vec::new();
    let mut keys: Vec<f32> = Vec::new();
    for (animation, ci, c) in chosen_animations.iter().flat_map(|&a| {
        animations[a]["channels"]
            .as_array()
            .into_iter()
            .flatten()
            .enumerate()
            .map(move |(ci, c)| (a, ci, c))
    }) {
        let samplers = animations[animation]["samplers"]
            .as_array()
            .cloned()
            .unwrap_or_default();
        let Some(target) = c["target"]["node"].as_u64() else {
            continue;
        };
        let path_name = c["target"]["path"].as_str().unwrap_or("").to_string();
        let s = c["sampler"]
            .as_u64()
            .and_then(|s| samplers.get(s as usize))
            .ok_or_else(|| doc.bad(format!("channel {ci}: no sampler")))?;
        let times = doc.floats(&s["input"], 1)?;
        let width = match path_name.as_str() {
            "translation" | "scale" => 3,
            "rotation" => 4,
            "weights" => targets.len().max(1),
            _ => continue,
        };
        let interpolation = s["interpolation"].as_str().unwrap_or("LINEAR").to_string();
        let per_key = if interpolation == "CUBICSPLINE" { 3 } else { 1 };
        // Weights come as one scalar per target per key.
        let components = match path_name.as_str() {
            "weights" => 1,
            _ => width,
        };
        let values = doc.floats(&s["output"], components)?;
        if times.is_empty() || values.len() != times.len() * per_key * width {
            return Err(doc.bad(format!(
                "channel {ci}: {} keys but {} values",
                times.len(),
                values.len()
            )));
        }
        if times.iter().any(|t| !t.is_finite()) || times.windows(2).any(|w| w[1] < w[0]) {
            return Err(doc.bad(format!("channel {ci}: key times not increasing")));
        }
        if (target as usize) >= nodes.len() {
            return Err(doc.bad(format!("channel {ci}: node {target} does not exist")));
        }
        keys.extend_from_slice(&times);
        channels.push(Channel {
            node: target as usize,
            path: path_name,
            times,
            values,
            width,
            interpolation,
        });
    }
    keys.sort_by(f32::total_cmp);
    keys.dedup_by(|a, b| (*a - *b).abs() <= 1e-6 * a.abs().max(1.0));
    if keys.is_empty() {
        return Err(unsupported(path, "the first animation has no keys"));
    }

    // Parents, for global matrices.
    let mut parent = vec![None; nodes.len()];
    for (i, n) in nodes.iter().enumerate() {
        for c in n["children"].as_array().into_iter().flatten() {
            if let Some(c) = c.as_u64().filter(|&c| (c as usize) < nodes.len()) {
                parent[c as usize] = Some(i);
            }
        }
    }
    let rest: Vec<Trs> = nodes.iter().map(Trs::of).collect();
    let skin = skinned.map(|s| &json["skins"][s as usize]);
    let (joint_nodes, inverse_binds): (Vec<usize>, Vec<Matrix4<f32>>) = match skin {
        Some(skin) => {
            let j: Vec<usize> = skin["joints"]
                .as_array()
                .into_iter()
                .flatten()
                .map(|j| j.as_u64().map(|j| j as usize).filter(|&j| j < nodes.len()))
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
            if joints.iter().flatten().any(|&k| k as usize >= j.len()) {
                return Err(doc.bad("a vertex names a joint the skin does not have"));
            }
            (j, ibm)
        }
        None => (Vec::new(), Vec::new()),
    };
    let default_weights: Vec<f32> = node["weights"]
        .as_array()
        .or(mesh["weights"].as_array())
        .map(|w| w.iter().map(|x| x.as_f64().unwrap_or(0.0) as f32).collect())
        .unwrap_or_else(|| vec![0.0; targets.len()]);

    let n = base.len();
    let mut positions = Vec::with_capacity(n * keys.len());
    for &t in &keys {
        let mut trs = rest.clone();
        let mut morph = default_weights.clone();
        for c in &channels {
            let v = c.sample(t);
            let r = &mut trs[c.node];
            match c.path.as_str() {
                "translation" => r.t = Vector3::new(v[0], v[1], v[2]),
                "scale" => r.s = Vector3::new(v[0], v[1], v[2]),
                "rotation" => {
                    r.r = UnitQuaternion::from_quaternion(Quaternion::new(v[3], v[0], v[1], v[2]))
                }
                _ if c.node == node_index => morph = v,
                _ => {}
            }
            if c.path != "weights" {
                r.matrix = None;
            }
        }
        let global = |mut i: usize| -> Result<Matrix4<f32>, FormatError> {
            let mut m = trs[i].matrix();
            let mut depth = 0;
            while let Some(p) = parent[i] {
                m = trs[p].matrix() * m;
                i = p;
                depth += 1;
                if depth > nodes.len() {
                    return Err(doc.bad("the node hierarchy has a loop"));
                }
            }
            Ok(m)
        };
        let skinning: Vec<Matrix4<f32>> = joint_nodes
            .iter()
            .zip(&inverse_binds)
            .map(|(&j, ibm)| global(j).map(|g| g * ibm))
            .collect::<Result<_, _>>()?;
        let node_matrix = global(node_index)?;
        for v in 0..n {
            let mut p = Vector3::new(base[v][0], base[v][1], base[v][2]);
            for (k, target) in targets.iter().enumerate() {
                let w = morph.get(k).copied().unwrap_or(0.0);
                p += w * Vector3::new(target[v][0], target[v][1], target[v][2]);
            }
            let h = Vector4::new(p.x, p.y, p.z, 1.0);
            let q = if skin.is_some() {
                let mut m = Matrix4::zeros();
                for c in 0..8 {
                    let w = weights[v][c];
                    if w != 0.0 {
                        m += skinning[joints[v][c] as usize] * w;
                    }
                }
                m * h
            } else {
                node_matrix * h
            };
            positions.push([q.x, q.y, q.z]);
        }
    }
    let cache = Cache {
        vertices: n,
        positions,
        timing: timing_of(&keys),
    };
    LoadedCache::scene(path, cache, triangles, notes, UpAxis::Y)
}

/// Key times as flatskin timing: evenly spaced keys keep a rate (a whole number of frames a
/// second when they are within rounding of one), others every time.
fn timing_of(keys: &[f32]) -> Timing {
    if keys.len() >= 2 {
        let dt = (keys[keys.len() - 1] - keys[0]) as f64 / (keys.len() - 1) as f64;
        let even = keys
            .windows(2)
            .all(|w| ((w[1] - w[0]) as f64 - dt).abs() <= 1e-3 * dt);
        if even && dt > 0.0 {
            let fps = 1.0 / dt;
            let fps = if (fps - fps.round()).abs() < 1e-3 {
                fps.round()
            } else {
                fps
            };
            return Timing {
                start_frame: (keys[0] as f64 * fps) as f32,
                sample_rate: 1.0,
                fps: fps as f32,
                frame_times: None,
            };
        }
    }
    Timing {
        frame_times: Some(keys.to_vec()),
        ..Timing::default()
    }
}
