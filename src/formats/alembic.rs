//! Alembic (`.abc`, the Ogawa flavour every current writer uses): the `P` samples of a
//! PolyMesh (or SubD) with its parents' transforms applied, as the writer meant them.
//!
//! On top of Ogawa (the container, `ogawa.rs`) an Alembic archive is: a root group with the archive
//! version, the library version, the top object, the archive metadata, the time samplings and
//! the indexed metadata. An object group holds its property compound (child 0), its child
//! objects (1..=k) and a data block of the children's headers (last). A compound holds its
//! properties and a data block of their headers (last); a scalar property holds one data block
//! per stored sample, an array property a (data, dimensions) pair per stored sample, each data
//! block starting with a 16-byte digest. Samples equal to their neighbours at the start and at
//! the end are not stored: sample `i` is stored sample `0` before `firstChanged`, `i -
//! firstChanged + 1` up to `lastChanged`, and the last stored one after it.
//!
//! What is read: the mesh's `P` (float32 x 3) at every sample, faces (`.faceIndices`,
//! `.faceCounts`) from its first sample, every ancestor Xform's operations (scale, translate,
//! axis-angle rotation, matrix, rotations about X, Y, Z; `.inherits` honoured) evaluated at the
//! nearest sample to each `P` time, and the timing of `P`'s time sampling. Faces are turned
//! from Alembic's clockwise order to counter-clockwise (as Blender's and Maya's importers do)
//! and fan-triangulated from their first corner. Coordinates come out as stored (Alembic is Y up).
//!
//! Refused with a message: HDF5-flavoured archives, unfinished files, meshes whose vertex count
//! changes over time, `P` of another type than float32 x 3, and any structure that does not
//! fit in the file.

use std::path::Path;

use nalgebra::{Matrix4, Rotation3, Unit, Vector3};

use super::ogawa::{Node, Ogawa};
use super::{
    FormatError, LoadedCache, Problem, SceneMesh, Source, choose_mesh, fan_polygons, invalid,
};
use crate::animation::Timing;

/// Nesting deeper than this is taken for a loop in the file.
const MAX_DEPTH: usize = 256;
/// Objects visited at most (a file with more is refused rather than walked forever).
const MAX_OBJECTS: usize = 1_000_000;
/// Header blocks (object, property, time sampling, metadata) larger than this are refused.
const MAX_HEADER_BYTES: u64 = 64 << 20;
/// Time per cycle that marks an acyclic sampling (Alembic's `DBL_MAX / 32`).
const ACYCLIC: f64 = f64::MAX / 32.0;

/// Alembic's plain old data types, by their code in a property header.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Pod {
    Bool,
    U8,
    I8,
    U16,
    I16,
    U32,
    I32,
    U64,
    I64,
    F16,
    F32,
    F64,
    String,
    Wstring,
}

impl Pod {
    fn from_code(code: u32) -> Option<Pod> {
        use Pod::*;
        Some(match code {
            0 => Bool,
            1 => U8,
            2 => I8,
            3 => U16,
            4 => I16,
            5 => U32,
            6 => I32,
            7 => U64,
            8 => I64,
            9 => F16,
            10 => F32,
            11 => F64,
            12 => String,
            13 => Wstring,
            _ => return None,
        })
    }

    /// Bytes of one value (strings: none fixed).
    fn bytes(self) -> Option<u64> {
        use Pod::*;
        match self {
            Bool | U8 | I8 => Some(1),
            U16 | I16 | F16 => Some(2),
            U32 | I32 | F32 => Some(4),
            U64 | I64 | F64 => Some(8),
            String | Wstring => None,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Compound,
    Scalar,
    Array,
}

/// One property header, with where its group is.
#[derive(Clone, Debug)]
struct Property {
    name: String,
    kind: Kind,
    pod: Pod,
    extent: u32,
    /// Samples in time (stored or repeated).
    samples: u32,
    first_changed: u32,
    last_changed: u32,
    sampling: u32,
    group: u64,
}

impl Property {
    /// The stored sample that sample `i` (in time) is.
    fn stored(&self, i: u32) -> u32 {
        if i < self.first_changed || (self.first_changed == 0 && self.last_changed == 0) {
            0
        } else if i >= self.last_changed {
            self.last_changed.saturating_sub(self.first_changed) + 1
        } else {
            i - self.first_changed + 1
        }
    }
}

/// A time sampling: uniform (one time, a period), cyclic (several times per period) or
/// acyclic (every time listed).
#[derive(Clone, Debug)]
struct TimeSampling {
    per_cycle: f64,
    times: Vec<f64>,
}

impl TimeSampling {
    fn is_acyclic(&self) -> bool {
        self.per_cycle >= ACYCLIC
    }

    /// Time in seconds of sample `i`, if the sampling defines one.
    fn time(&self, i: u32) -> Option<f64> {
        let n = self.times.len() as u32;
        if self.is_acyclic() {
            self.times.get(i as usize).copied()
        } else {
            Some(self.times[(i % n) as usize] + self.per_cycle * (i / n) as f64)
        }
    }

    /// The sample of `n` nearest to time `t` (Alembic's "near" selection).
    fn nearest(&self, n: u32, t: f64) -> u32 {
        if n <= 1 {
            return 0;
        }
        // Times increase with the index: find the first sample at or after t.
        let (mut lo, mut hi) = (0u32, n - 1);
        while lo < hi {
            let mid = lo + (hi - lo) / 2;
            if self.time(mid).is_some_and(|m| m < t) {
                lo = mid + 1;
            } else {
                hi = mid;
            }
        }
        if lo > 0 {
            let (a, b) = (self.time(lo - 1), self.time(lo));
            if let (Some(a), Some(b)) = (a, b)
                && (t - a).abs() <= (b - t).abs()
            {
                return lo - 1;
            }
        }
        lo
    }
}

/// An object's header, with its group.
#[derive(Clone, Debug)]
struct ObjectEntry {
    name: String,
    path: String,
    schema: String,
    group: u64,
}

/// A mesh found in the archive: its `.geom` compound and the `.xform` compounds of its Xform
/// ancestors, nearest first.
#[derive(Clone, Debug)]
struct MeshEntry {
    path: String,
    name: String,
    geom: Vec<Property>,
    xforms: Vec<Vec<Property>>,
    vertices: u64,
    /// Its face sets: name and the `.faces` property (face indices).
    face_sets: Vec<(String, Property)>,
}

struct Archive {
    o: Ogawa,
    /// The top object's group.
    top: u64,
    samplings: Vec<TimeSampling>,
    metadata: Vec<String>,
}

fn le_u32(b: &[u8], pos: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(pos..pos + 4)?.try_into().ok()?))
}

fn le_f64(b: &[u8], pos: usize) -> Option<f64> {
    Some(f64::from_le_bytes(b.get(pos..pos + 8)?.try_into().ok()?))
}

/// The value of `key` in an Alembic metadata string (`key=value;key=value`).
fn metadata_value<'a>(metadata: &'a str, key: &str) -> Option<&'a str> {
    metadata.split(';').find_map(|kv| {
        let (k, v) = kv.split_once('=')?;
        (k == key).then_some(v)
    })
}

impl Archive {
    fn open(path: &Path, source: Source) -> Result<Archive, FormatError> {
        let mut o = Ogawa::open(path, source)?;
        let root = o.group(o.root())?;
        let data = |i: usize| match root.get(i) {
            Some(Node::Data(d)) => Some(*d),
            _ => None,
        };
        let (Some(version), Some(_library), Some(Node::Group(top)), Some(_meta)) =
            (data(0), data(1), root.get(2).copied(), data(3))
        else {
            return Err(o.malformed("the root group is not an Alembic archive's"));
        };
        let (Some(samplings), Some(indexed)) = (data(4), data(5)) else {
            return Err(o.malformed("the root group lacks the time samplings or the metadata"));
        };
        let v = o.data(version, 4)?;
        let v = le_u32(&v, 0).map(|v| v as i32);
        if !matches!(v, Some(0..=1)) {
            return Err(invalid(
                o.path(),
                Problem::UnsupportedVersion {
                    format: "Alembic archive",
                    version: v.unwrap_or(-1) as i64,
                },
            ));
        }
        let samplings = {
            let b = o.data(samplings, MAX_HEADER_BYTES)?;
            parse_samplings(&b).ok_or_else(|| o.malformed("bad time sampling block"))?
        };
        let metadata = {
            let b = o.data(indexed, MAX_HEADER_BYTES)?;
            parse_indexed_metadata(&b).ok_or_else(|| o.malformed("bad indexed metadata block"))?
        };
        Ok(Archive {
            o,
            top,
            samplings,
            metadata,
        })
    }

    fn metadata_at(&self, index: u32, inline: Option<&[u8]>) -> Result<String, FormatError> {
        if let Some(bytes) = inline {
            return Ok(String::from_utf8_lossy(bytes).into_owned());
        }
        if index == 0 {
            return Ok(String::new());
        }
        self.metadata
            .get(index as usize - 1)
            .cloned()
            .ok_or_else(|| {
                self.o
                    .malformed(format!("metadata index {index} out of range"))
            })
    }

    /// The children of the object group `group`: (name, path, schema, group offset).
    fn children(&mut self, group: u64, parent: &str) -> Result<Vec<ObjectEntry>, FormatError> {
        let nodes = self.o.group(group)?;
        let Some(Node::Data(headers)) = nodes.last().copied() else {
            return Ok(Vec::new());
        };
        let buf = self.o.data(headers, MAX_HEADER_BYTES)?;
        // The last 32 bytes are digests.
        let buf = &buf[..buf.len().saturating_sub(32)];
        let mut out = Vec::new();
        let mut pos = 0;
        while pos < buf.len() {
            let bad = || {
                self.o
                    .malformed(format!("bad object headers in group {group}"))
            };
            let n = le_u32(buf, pos).ok_or_else(bad)? as usize;
            pos += 4;
            let name = buf.get(pos..pos.saturating_add(n)).ok_or_else(bad)?;
            let name = String::from_utf8_lossy(name).into_owned();
            pos += n;
            let index = *buf.get(pos).ok_or_else(bad)?;
            pos += 1;
            let metadata = if index == 0xff {
                let m = le_u32(buf, pos).ok_or_else(bad)? as usize;
                pos += 4;
                let bytes = buf.get(pos..pos.saturating_add(m)).ok_or_else(bad)?;
                pos += m;
                self.metadata_at(0, Some(bytes))?
            } else {
                self.metadata_at(index as u32, None)?
            };
            if n == 0 {
                return Err(bad());
            }
            let k = out.len() + 1;
            let Some(Node::Group(child)) = nodes.get(k).copied() else {
                return Err(self
                    .o
                    .malformed(format!("object {name:?} has no group in group {group}")));
            };
            out.push(ObjectEntry {
                path: format!("{parent}/{name}"),
                name,
                schema: metadata_value(&metadata, "schema")
                    .unwrap_or("")
                    .to_string(),
                group: child,
            });
        }
        Ok(out)
    }

    /// The property compound of the object group `group`.
    fn object_properties(&mut self, group: u64) -> Result<Vec<Property>, FormatError> {
        match self.o.group(group)?.first().copied() {
            Some(Node::Group(g)) => self.compound(g),
            _ => Ok(Vec::new()),
        }
    }

    /// The property headers of the compound group `group`.
    fn compound(&mut self, group: u64) -> Result<Vec<Property>, FormatError> {
        let nodes = self.o.group(group)?;
        let Some(Node::Data(headers)) = nodes.last().copied() else {
            return Ok(Vec::new());
        };
        let buf = self.o.data(headers, MAX_HEADER_BYTES)?;
        let bad = |what: &str| {
            self.o
                .malformed(format!("bad property header ({what}) in group {group}"))
        };
        let mut out = Vec::new();
        let mut pos = 0;
        while pos < buf.len() {
            let info = le_u32(&buf, pos).ok_or_else(|| bad("info"))?;
            pos += 4;
            let hint = (info & 0xc) >> 2;
            let read = |pos: &mut usize| -> Option<u32> {
                let v = match hint {
                    0 => *buf.get(*pos)? as u32,
                    1 => u16::from_le_bytes(buf.get(*pos..*pos + 2)?.try_into().ok()?) as u32,
                    2 => le_u32(&buf, *pos)?,
                    _ => return None,
                };
                *pos += 1 << hint;
                Some(v)
            };
            let kind = match info & 3 {
                0 => Kind::Compound,
                1 => Kind::Scalar,
                _ => Kind::Array,
            };
            let mut p = Property {
                name: String::new(),
                kind,
                pod: Pod::U8,
                extent: 0,
                samples: 0,
                first_changed: 0,
                last_changed: 0,
                sampling: 0,
                group: 0,
            };
            if kind != Kind::Compound {
                p.pod = Pod::from_code((info & 0xf0) >> 4).ok_or_else(|| bad("data type"))?;
                p.extent = (info & 0xff000) >> 12;
                p.samples = read(&mut pos).ok_or_else(|| bad("sample count"))?;
                if info & 0x200 != 0 {
                    p.first_changed = read(&mut pos).ok_or_else(|| bad("first change"))?;
                    p.last_changed = read(&mut pos).ok_or_else(|| bad("last change"))?;
                } else if info & 0x800 != 0 {
                    (p.first_changed, p.last_changed) = (0, 0);
                } else {
                    p.first_changed = 1;
                    p.last_changed = p.samples.saturating_sub(1);
                }
                if p.first_changed > p.last_changed.max(p.first_changed.min(1))
                    || p.last_changed > p.samples
                {
                    return Err(bad("changed samples"));
                }
                if info & 0x100 != 0 {
                    p.sampling = read(&mut pos).ok_or_else(|| bad("time sampling"))?;
                }
            }
            let n = read(&mut pos).ok_or_else(|| bad("name size"))? as usize;
            let name = buf
                .get(pos..pos.saturating_add(n))
                .ok_or_else(|| bad("name"))?;
            if n == 0 {
                return Err(bad("empty name"));
            }
            p.name = String::from_utf8_lossy(name).into_owned();
            pos += n;
            let index = (info & 0xff0_0000) >> 20;
            if index == 0xff {
                let m = read(&mut pos).ok_or_else(|| bad("metadata size"))? as usize;
                buf.get(pos..pos.saturating_add(m))
                    .ok_or_else(|| bad("metadata"))?;
                pos += m;
            } else if index as usize > self.metadata.len() {
                return Err(bad("metadata index"));
            }
            p.group = match nodes.get(out.len()).copied() {
                Some(Node::Group(g)) => g,
                _ => return Err(bad("no group for the property")),
            };
            out.push(p);
        }
        Ok(out)
    }

    fn sampling(&self, p: &Property) -> Result<&TimeSampling, FormatError> {
        self.samplings.get(p.sampling as usize).ok_or_else(|| {
            self.o.malformed(format!(
                "property {:?} names time sampling {} of {}",
                p.name,
                p.sampling,
                self.samplings.len()
            ))
        })
    }

    /// The data block of stored sample `k` of `p`, and for an array its dimensions block.
    fn sample_nodes(&mut self, p: &Property, k: u32) -> Result<(u64, Option<u64>), FormatError> {
        let nodes = self.o.group(p.group)?;
        let (d, dims) = match p.kind {
            Kind::Array => (
                nodes.get(2 * k as usize).copied(),
                nodes.get(2 * k as usize + 1).copied(),
            ),
            _ => (nodes.get(k as usize).copied(), None),
        };
        match (d, dims, p.kind) {
            (Some(Node::Data(d)), Some(Node::Data(m)), Kind::Array) => Ok((d, Some(m))),
            (Some(Node::Data(d)), None, Kind::Scalar) => Ok((d, None)),
            _ => Err(self
                .o
                .malformed(format!("property {:?} lacks its stored sample {k}", p.name))),
        }
    }

    /// The number of values (of `pod x extent`) in stored sample `k` of the array `p`.
    fn array_len(&mut self, p: &Property, k: u32) -> Result<u64, FormatError> {
        let (data, dims) = self.sample_nodes(p, k)?;
        let size = self.o.data_size(data)?;
        let unit = p.pod.bytes().unwrap_or(1) * p.extent.max(1) as u64;
        if size == 0 {
            return Ok(0);
        }
        if size < 16 || (size - 16) % unit != 0 {
            return Err(self.o.malformed(format!(
                "property {:?} sample {k}: {size} bytes is not a 16-byte key and whole values",
                p.name
            )));
        }
        let n = (size - 16) / unit;
        if let Some(dims) = dims {
            let d = self.o.data(dims, 8 * 16)?;
            let product = d
                .chunks_exact(8)
                .map(|c| u64::from_le_bytes(c.try_into().expect("8 bytes")))
                .try_fold(1u64, |a, b| a.checked_mul(b));
            if !d.is_empty() && product != Some(n) {
                return Err(self.o.malformed(format!(
                    "property {:?} sample {k}: its dimensions do not match its {n} values",
                    p.name
                )));
            }
        }
        Ok(n)
    }

    /// The raw values of stored sample `k` of `p` (without the key), checked to hold
    /// `expected` bytes when given.
    fn sample_bytes(
        &mut self,
        p: &Property,
        k: u32,
        expected: Option<u64>,
    ) -> Result<Vec<u8>, FormatError> {
        let (data, _) = self.sample_nodes(p, k)?;
        let size = self.o.data_size(data)?;
        if size == 0 && expected.is_none_or(|e| e == 0) {
            return Ok(Vec::new());
        }
        let bytes = size.checked_sub(16).ok_or_else(|| {
            self.o.malformed(format!(
                "property {:?} sample {k} is shorter than its key",
                p.name
            ))
        })?;
        if let Some(e) = expected
            && e != bytes
        {
            return Err(self.o.malformed(format!(
                "property {:?} sample {k} holds {bytes} bytes, expected {e}",
                p.name
            )));
        }
        let mut buf = vec![0u8; bytes as usize];
        self.o.read_data(data, 16, &mut buf)?;
        Ok(buf)
    }

    /// Every PolyMesh and SubD in the archive, with its Xform ancestors.
    fn meshes(&mut self) -> Result<Vec<MeshEntry>, FormatError> {
        let top = self.top;
        let mut out = Vec::new();
        let mut visited = 0usize;
        // (object group, path, xform ancestors nearest first, depth)
        let mut stack: Vec<(u64, String, Vec<Vec<Property>>, usize)> =
            vec![(top, String::new(), Vec::new(), 0)];
        while let Some((group, path, xforms, depth)) = stack.pop() {
            if depth > MAX_DEPTH {
                return Err(self.o.malformed("objects nested too deep (a loop?)"));
            }
            for child in self.children(group, &path)? {
                visited += 1;
                if visited > MAX_OBJECTS {
                    return Err(self.o.malformed("too many objects (a loop?)"));
                }
                let mut chain = xforms.clone();
                let schema = child.schema.as_str();
                if schema.starts_with("AbcGeom_Xform") {
                    let props = self.object_properties(child.group)?;
                    if let Some(x) = props.iter().find(|p| p.name == ".xform") {
                        let x = self.compound(x.group)?;
                        chain.insert(0, x);
                    }
                } else if schema.starts_with("AbcGeom_PolyMesh")
                    || schema.starts_with("AbcGeom_SubD")
                {
                    let props = self.object_properties(child.group)?;
                    if let Some(g) = props
                        .iter()
                        .find(|p| p.name == ".geom" && p.kind == Kind::Compound)
                    {
                        let geom = self.compound(g.group)?;
                        let vertices = match geom.iter().find(|p| p.name == "P") {
                            Some(p) if p.kind == Kind::Array && p.samples > 0 => {
                                let p = p.clone();
                                self.array_len(&p, 0)?
                            }
                            _ => 0,
                        };
                        out.push(MeshEntry {
                            path: child.path.clone(),
                            name: child.name.clone(),
                            geom,
                            xforms: chain.clone(),
                            vertices,
                            face_sets: Vec::new(),
                        });
                    }
                } else if schema.starts_with("AbcGeom_FaceSet") {
                    let props = self.object_properties(child.group)?;
                    if let Some(f) = props
                        .iter()
                        .find(|p| p.name == ".faceset" && p.kind == Kind::Compound)
                    {
                        let faceset = self.compound(f.group)?;
                        if let (Some(faces), Some(mesh)) = (
                            faceset.into_iter().find(|p| p.name == ".faces"),
                            out.iter_mut().find(|m| m.path == path),
                        ) {
                            mesh.face_sets.push((child.name.clone(), faces));
                        }
                    }
                }
                stack.push((child.group, child.path, chain, depth + 1));
            }
        }
        out.sort_by(|a, b| a.path.cmp(&b.path));
        Ok(out)
    }

    /// The local matrix (column vectors) of one Xform at time `t`, and whether it inherits its
    /// parent's.
    fn xform_at(&mut self, x: &[Property], t: f64) -> Result<(Matrix4<f64>, bool), FormatError> {
        let find = |name: &str| x.iter().find(|p| p.name == name).cloned();
        let mut inherits = true;
        if let Some(p) = find(".inherits")
            && p.kind == Kind::Scalar
            && p.pod == Pod::Bool
            && p.samples > 0
        {
            let i = self.sampling(&p)?.nearest(p.samples, t);
            let b = self.sample_bytes(&p, p.stored(i), Some(1))?;
            inherits = b[0] != 0;
        }
        let (Some(ops), Some(vals)) = (find(".ops"), find(".vals")) else {
            return Ok((Matrix4::identity(), inherits));
        };
        if ops.kind != Kind::Scalar
            || ops.pod != Pod::U8
            || ops.samples == 0
            || vals.pod != Pod::F64
        {
            return Err(self
                .o
                .malformed("an Xform's .ops or .vals has an unexpected type"));
        }
        let codes = self.sample_bytes(&ops, 0, Some(ops.extent as u64))?;
        let values = if vals.samples == 0 {
            Vec::new()
        } else {
            let i = self.sampling(&vals)?.nearest(vals.samples, t);
            let k = vals.stored(i);
            let expected = match vals.kind {
                Kind::Scalar => Some(8 * vals.extent as u64),
                _ => None,
            };
            if vals.kind == Kind::Array {
                let n = self.array_len(&vals, k)?;
                if n > 16 * 255 {
                    return Err(self
                        .o
                        .malformed("an Xform with more channels than operations"));
                }
            }
            let b = self.sample_bytes(&vals, k, expected)?;
            b.chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect()
        };
        let mut at = 0usize;
        let mut next = |n: usize| -> Vec<f64> {
            let v = (0..n)
                .map(|j| values.get(at + j).copied().unwrap_or(0.0))
                .collect();
            at += n;
            v
        };
        let mut m = Matrix4::identity();
        for code in codes {
            let op = match code >> 4 {
                0 => {
                    let s = next(3);
                    Matrix4::new_nonuniform_scaling(&Vector3::new(s[0], s[1], s[2]))
                }
                1 => {
                    let s = next(3);
                    Matrix4::new_translation(&Vector3::new(s[0], s[1], s[2]))
                }
                2 => {
                    let s = next(4);
                    rotation(Vector3::new(s[0], s[1], s[2]), s[3])
                }
                3 => {
                    let s = next(16);
                    // Imath's row-vector matrix, row-major: its transpose acts on columns.
                    Matrix4::from_row_slice(&s).transpose()
                }
                4 => rotation(Vector3::x(), next(1)[0]),
                5 => rotation(Vector3::y(), next(1)[0]),
                6 => rotation(Vector3::z(), next(1)[0]),
                other => {
                    return Err(self.o.malformed(format!("unknown Xform operation {other}")));
                }
            };
            // Alembic applies the last operation to the point first.
            m *= op;
        }
        Ok((m, inherits))
    }
}

/// A rotation by `degrees` about `axis` (identity about a zero axis).
fn rotation(axis: Vector3<f64>, degrees: f64) -> Matrix4<f64> {
    match Unit::try_new(axis, 1e-300) {
        Some(a) => Rotation3::from_axis_angle(&a, degrees.to_radians()).to_homogeneous(),
        None => Matrix4::identity(),
    }
}

fn parse_samplings(b: &[u8]) -> Option<Vec<TimeSampling>> {
    let mut out = Vec::new();
    let mut pos = 0;
    while pos < b.len() {
        let _max_sample = le_u32(b, pos)?;
        let per_cycle = le_f64(b, pos + 4)?;
        let n = le_u32(b, pos + 12)? as usize;
        pos += 16;
        if n == 0 || n > (b.len() - pos) / 8 || !per_cycle.is_finite() || per_cycle <= 0.0 {
            return None;
        }
        let times: Vec<f64> = (0..n)
            .map(|i| le_f64(b, pos + 8 * i))
            .collect::<Option<_>>()?;
        pos += 8 * n;
        if times.iter().any(|t| !t.is_finite()) {
            return None;
        }
        out.push(TimeSampling { per_cycle, times });
    }
    if out.is_empty() {
        // Sampling 0 is the identity one (one sample a second from 0).
        out.push(TimeSampling {
            per_cycle: 1.0,
            times: vec![0.0],
        });
    }
    Some(out)
}

fn parse_indexed_metadata(b: &[u8]) -> Option<Vec<String>> {
    let mut out = Vec::new();
    let mut pos = 0;
    while pos < b.len() {
        let n = b[pos] as usize;
        pos += 1;
        out.push(String::from_utf8_lossy(b.get(pos..pos + n)?).into_owned());
        pos += n;
    }
    Some(out)
}

/// Reads the animation of one mesh of an Alembic file: `object` names it (its name or its full
/// path, `/parent/name`), else the mesh with the most vertices. The first sample's positions
/// and faces are the rest mesh.
pub fn read_alembic(path: &Path, object: Option<&str>) -> Result<LoadedCache, FormatError> {
    read_alembic_from(path, Source::open(path)?, object)
}

/// [`read_alembic`] of bytes from `source`, named `path` in messages.
pub(crate) fn read_alembic_from(
    path: &Path,
    source: Source,
    object: Option<&str>,
) -> Result<LoadedCache, FormatError> {
    let mut a = Archive::open(path, source)?;
    let meshes = a.meshes()?;
    if meshes.is_empty() {
        return Err(invalid(
            path,
            Problem::Unsupported {
                format: "Alembic",
                detail: "no PolyMesh or SubD object in the archive".into(),
            },
        ));
    }
    let (chosen, notes) = chosen_meshes(path, &mut a, &meshes, object)?;
    // The frames: the clock of the chosen mesh with the most samples (its P's, or an
    // ancestor transform's when it has more: a rigid object moved by its Xform has one P).
    let mut clock: Option<(TimeSampling, u32)> = None;
    let mut vertices = 0u128;
    for m in &chosen {
        let c = a.clock(path, m)?;
        vertices += m.vertices as u128;
        if clock.as_ref().is_none_or(|best| c.1 > best.1) {
            clock = Some(c);
        }
    }
    let (sampling, frames) = clock.expect("at least one mesh");
    // The frames are held in memory: refuse what a file of this size cannot mean.
    let bound = (1u128 << 30) + 64 * a.o.len() as u128;
    let total = vertices * 12 * frames as u128;
    if total > bound {
        return Err(a.o.malformed(format!(
            "{frames} samples of {vertices} vertices ({total} bytes) from a file of {} bytes",
            a.o.len()
        )));
    }
    let times: Vec<f64> = (0..frames)
        .map(|i| sampling.time(i))
        .collect::<Option<_>>()
        .ok_or_else(|| a.o.malformed("more samples than the time sampling lists"))?;
    let parts = chosen
        .iter()
        .map(|m| read_mesh(&mut a, path, m, &times))
        .collect::<Result<Vec<_>, _>>()?;
    let timing = timing_of(&sampling, &times);
    LoadedCache::of_parts(path, parts, timing, notes, super::UpAxis::Y)
}

/// The meshes to read: the one `object` names; else every mesh that moves (its `P` or an
/// ancestor's transform has several samples), with a note naming the still ones left out;
/// when none moves, the largest.
fn chosen_meshes<'m>(
    path: &Path,
    a: &mut Archive,
    meshes: &'m [MeshEntry],
    object: Option<&str>,
) -> Result<(Vec<&'m MeshEntry>, Vec<super::ReadNote>), FormatError> {
    let offered: Vec<SceneMesh> = meshes
        .iter()
        .map(|m| SceneMesh {
            label: m.path.clone(),
            aliases: vec![m.name.clone()],
            vertices: m.vertices,
        })
        .collect();
    if object.is_none() && meshes.len() > 1 {
        let mut moving = Vec::new();
        let mut still = Vec::new();
        for m in meshes {
            let moves = match a.clock(path, m) {
                Ok((_, samples)) => samples > 1,
                Err(_) => false,
            };
            if moves {
                moving.push(m);
            } else {
                still.push(m.path.clone());
            }
        }
        if moving.len() > 1 {
            let paths: Vec<String> = moving.iter().map(|m| m.path.clone()).collect();
            let notes = super::moving_meshes_notes(path, &paths, &still);
            return Ok((moving, notes));
        }
    }
    let (chosen, notes) = choose_mesh(path, "Alembic", &offered, object)?;
    Ok((vec![&meshes[chosen]], notes))
}

/// A mesh's frames at `times`: `P` at the sample nearest each time, with its Xform ancestors
/// applied; its faces (from the first sample) and its asset.
fn read_mesh(
    a: &mut Archive,
    path: &Path,
    chosen: &MeshEntry,
    times: &[f64],
) -> Result<super::ScenePart, FormatError> {
    let geom = &chosen.geom;
    let find = |name: &str| geom.iter().find(|p| p.name == name).cloned();
    let no = |what: &str| no_part(path, chosen, what);
    let p = find("P").ok_or_else(|| no("P (positions)"))?;
    let n = chosen.vertices;
    if n == 0 {
        return Err(no("vertices"));
    }
    let p_sampling = a.sampling(&p)?.clone();
    // Faces from the first sample.
    let (counts, indices) = {
        let (fi, fc) = (
            find(".faceIndices").ok_or_else(|| no(".faceIndices"))?,
            find(".faceCounts").ok_or_else(|| no(".faceCounts"))?,
        );
        if fi.pod != Pod::I32
            || fc.pod != Pod::I32
            || fi.kind != Kind::Array
            || fc.kind != Kind::Array
        {
            return Err(no("int32 face arrays"));
        }
        let ni = a.array_len(&fi, 0)?;
        let nc = a.array_len(&fc, 0)?;
        let indices = a.sample_bytes(&fi, 0, Some(4 * ni))?;
        let counts = a.sample_bytes(&fc, 0, Some(4 * nc))?;
        (ints(&counts), ints(&indices))
    };
    // Written clockwise: reversed, as Blender's importer orders the corners.
    let triangles = fan_polygons(counts.iter().copied(), &indices, n, true)
        .map_err(|e| a.o.malformed(format!("mesh {}: {e}", chosen.path)))?;
    let corners = super::fan_corners(&counts, true);
    let asset = mesh_asset(a, chosen, &corners, times.len())?;

    let animated_xforms = !chosen.xforms.is_empty();
    let mut positions: Vec<[f32; 3]> = Vec::new();
    let mut last: Option<(u32, Vec<[f32; 3]>)> = None;
    for (i, &t) in times.iter().enumerate() {
        let k = p.stored(p_sampling.nearest(p.samples, t));
        let local = match &last {
            Some((lk, v)) if *lk == k => v.clone(),
            _ => {
                let count = a.array_len(&p, k)?;
                if count != n {
                    return Err(invalid(
                        path,
                        Problem::Unsupported {
                            format: "Alembic",
                            detail: format!(
                                "mesh {} has {count} vertices at sample {i} but {n} at the first: \
                                 the topology changes over time",
                                chosen.path
                            ),
                        },
                    ));
                }
                let b = a.sample_bytes(&p, k, Some(12 * n))?;
                let v: Vec<[f32; 3]> = b
                    .chunks_exact(12)
                    .map(|c| {
                        let f = |j: usize| f32::from_le_bytes(c[j..j + 4].try_into().expect("4"));
                        [f(0), f(4), f(8)]
                    })
                    .collect();
                last = Some((k, v.clone()));
                v
            }
        };
        if animated_xforms {
            let mut world = Matrix4::identity();
            for x in &chosen.xforms {
                let (m, inherits) = a.xform_at(x, t)?;
                world = m * world;
                if !inherits {
                    break;
                }
            }
            if world == Matrix4::identity() {
                positions.extend_from_slice(&local);
            } else {
                positions.extend(local.iter().map(|v| {
                    let q =
                        world * nalgebra::Vector4::new(v[0] as f64, v[1] as f64, v[2] as f64, 1.0);
                    [q.x as f32, q.y as f32, q.z as f32]
                }));
            }
        } else {
            positions.extend_from_slice(&local);
        }
    }
    Ok(super::ScenePart {
        name: chosen.name.clone(),
        vertices: n as usize,
        positions,
        triangles,
        asset,
    })
}

/// A mesh "has no" error.
fn no_part(path: &Path, mesh: &MeshEntry, what: &str) -> FormatError {
    invalid(
        path,
        Problem::Unsupported {
            format: "Alembic",
            detail: format!("mesh {} has no {what}", mesh.path),
        },
    )
}

impl Archive {
    /// A mesh's clock: the time sampling and count of its `P`'s samples, or of an ancestor
    /// transform's when it has more; an error when it has no float32 x 3 `P` with samples.
    fn clock(&mut self, path: &Path, m: &MeshEntry) -> Result<(TimeSampling, u32), FormatError> {
        let p = m
            .geom
            .iter()
            .find(|p| p.name == "P")
            .cloned()
            .ok_or_else(|| no_part(path, m, "P (positions)"))?;
        if p.kind != Kind::Array || p.pod != Pod::F32 || p.extent != 3 {
            return Err(no_part(path, m, "P of float32 x 3"));
        }
        if p.samples == 0 {
            return Err(no_part(path, m, "samples"));
        }
        let mut clock = (self.sampling(&p)?.clone(), p.samples);
        for x in &m.xforms {
            if let Some(v) = x.iter().find(|q| q.name == ".vals")
                && v.samples > clock.1
            {
                clock = (self.sampling(v)?.clone(), v.samples);
            }
        }
        Ok(clock)
    }
}

/// Little-endian int32 values.
fn ints(b: &[u8]) -> Vec<i64> {
    b.chunks_exact(4)
        .map(|c| i32::from_le_bytes(c.try_into().expect("4 bytes")) as i64)
        .collect()
}

/// The asset of one mesh: its UVs (`uv`: face-varying, indexed or not; kept V up, as
/// [`AttributeKind::TexCoordUp`](crate::player::AttributeKind::TexCoordUp)), its normals
/// (`N`, likewise indexed or not) and, with face sets, one material per face set and each
/// triangle's. Empty when it has neither.
fn mesh_asset(
    a: &mut Archive,
    mesh: &MeshEntry,
    corners: &[(usize, [usize; 3])],
    frames: usize,
) -> Result<crate::player::Asset, FormatError> {
    use crate::player::AttributeKind;
    use crate::player::asset::NO_MATERIAL;
    let file = a.o.path().to_path_buf();
    let bad = |what: String| a_malformed(&file, &mesh.path, what);
    let mut attributes = Vec::new();
    for (name, kind, width) in [
        // Alembic's V runs up: kept so (format 1.5), the UVs go back out bit for bit.
        ("uv", AttributeKind::TexCoordUp, 2u32),
        ("N", AttributeKind::Normal, 3),
    ] {
        let Some(param) = mesh.geom.iter().find(|p| p.name == name).cloned() else {
            continue;
        };
        let (vals, index) = match param.kind {
            Kind::Compound => {
                let parts = a.compound(param.group)?;
                let vals = parts.iter().find(|p| p.name == ".vals").cloned();
                let index = parts.iter().find(|p| p.name == ".indices").cloned();
                (vals, index)
            }
            _ => (Some(param), None),
        };
        let vals = vals.ok_or_else(|| bad(format!("{name} without .vals")))?;
        if vals.kind != Kind::Array
            || vals.pod != Pod::F32
            || vals.extent != width
            || vals.samples == 0
        {
            return Err(bad(format!("{name} values are not float32 x {width}")));
        }
        let count = a.array_len(&vals, 0)?;
        let raw = a.sample_bytes(&vals, 0, Some(4 * width as u64 * count))?;
        let values: Vec<f32> = raw
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().expect("4")))
            .collect();
        let per_corner: Vec<u32> = match index {
            Some(ix) => {
                if ix.kind != Kind::Array || ix.pod.bytes() != Some(4) {
                    return Err(bad(format!("{name} indices are not 32-bit")));
                }
                let len = a.array_len(&ix, 0)?;
                let raw = a.sample_bytes(&ix, 0, Some(4 * len))?;
                raw.chunks_exact(4)
                    .map(|c| u32::from_le_bytes(c.try_into().expect("4")))
                    .collect()
            }
            None => (0..count as u32).collect(),
        };
        attributes.push((kind, name.to_string(), width as usize, values, per_corner));
    }
    let polygons = corners.iter().map(|c| c.0).max().map_or(0, |m| m + 1);
    let mut of_face = vec![NO_MATERIAL; polygons];
    let mut names = Vec::new();
    for (k, (name, faces)) in mesh.face_sets.iter().enumerate() {
        if faces.kind != Kind::Array || faces.pod != Pod::I32 {
            return Err(bad(format!("face set {name}: faces are not int32")));
        }
        let len = a.array_len(faces, 0)?;
        let raw = a.sample_bytes(faces, 0, Some(4 * len))?;
        for f in ints(&raw) {
            let slot = usize::try_from(f)
                .ok()
                .and_then(|f| of_face.get_mut(f))
                .ok_or_else(|| bad(format!("face set {name}: face {f} is not a face")))?;
            *slot = k as u16;
        }
        names.push(name.clone());
    }
    super::scene_asset(
        &file, &mesh.name, attributes, &names, &of_face, corners, frames,
    )
}

/// A malformed-mesh error of the mesh at `mesh` in the archive `file`.
fn a_malformed(file: &Path, mesh: &str, what: String) -> FormatError {
    FormatError::Invalid {
        path: file.to_path_buf(),
        problem: Problem::Malformed {
            format: "Alembic",
            detail: format!("mesh {mesh}: {what}"),
        },
    }
}

/// The flatskin timing of samples at `times` seconds: uniform samplings keep their rate and
/// start; others keep every time.
fn timing_of(sampling: &TimeSampling, times: &[f64]) -> Timing {
    if !sampling.is_acyclic() && sampling.times.len() == 1 {
        let fps = 1.0 / sampling.per_cycle;
        // 1/24 stored as a double gives back 24 within rounding, and 1/30 computed in f32
        // (as some exporters do) 29.999998: say 24 and 30 (within 1e-5 of the rate, well
        // clear of 30000/1001 = 29.97).
        let fps = if (fps - fps.round()).abs() < 1e-5 * fps.abs().max(1.0) {
            fps.round()
        } else {
            fps
        };
        Timing {
            start_frame: (sampling.times[0] * fps) as f32,
            sample_rate: 1.0,
            fps: fps as f32,
            frame_times: None,
        }
    } else {
        Timing {
            frame_times: Some(times.iter().map(|&t| t as f32).collect()),
            ..Timing::default()
        }
    }
}
