//! Alembic out (`.abc`, Ogawa): the layout `alembic.rs` reads, written as Alembic's own
//! library writes it (AbcCoreOgawa: `WritePropertyInfo`, `WriteObjectHeader`,
//! `WriteTimeSampling`), so Maya, Houdini and Blender read it.
//!
//! The archive: a PolyMesh object under the top object per mesh, its `.geom` compound holding
//! `.selfBnds` and `P` at every frame, `.faceIndices` / `.faceCounts` (constant, triangles
//! listed clockwise: Alembic's winding), `uv` and `N` (face-varying, indexed) for the first
//! UV set and the normals, further UV sets and colours under `.arbGeomParams`, and a FaceSet
//! child per material. Time sampling 1 is the frames' (uniform at the file's rate, or every
//! key time listed); the archive's metadata names the application, the date and the rate.
//!
//! Frames are written as they come: each one's `P` and bounds go straight to the file, and
//! the groups that point at them are written by [`AlembicWriter::finish`]. What is held is a
//! few offsets a frame.

use std::path::Path;

use super::FormatError;
use super::ogawa::{Node, OgawaWriter};
use super::split::{OutAttribute, OutScene, bounds};
use crate::animation::Timing;
use crate::player::AttributeKind;

/// Alembic's plain old data codes.
const POD_U32: u8 = 5;
const POD_I32: u8 = 6;
const POD_F32: u8 = 10;
const POD_F64: u8 = 11;
/// The time per cycle of an acyclic sampling (Alembic's `DBL_MAX / 32`).
const ACYCLIC: f64 = f64::MAX / 32.0;

const POLY_MESH: &str = "schema=AbcGeom_PolyMesh_v1;schemaBaseType=AbcGeom_GeomBase_v1";
const FACE_SET: &str = "schema=AbcGeom_FaceSet_v1;schemaBaseType=AbcGeom_GeomBase_v1";
const BOX: &str = "interpretation=box";

/// One property being written: its header and its samples (or sub-properties).
struct Property {
    name: String,
    metadata: String,
    shape: Shape,
    /// Samples in time: every frame's for a sampled property, else the frames' count (a
    /// constant property on the frames' sampling) or 1.
    samples: u32,
    sampling: u32,
    /// Written samples: one data block each (scalar) or a data and a dimensions block each
    /// (array); for a compound, nothing.
    children: Vec<Node>,
    properties: Vec<Property>,
}

#[derive(Clone, Copy, PartialEq)]
enum Shape {
    Compound,
    Scalar { pod: u8, extent: u8 },
    Array { pod: u8, extent: u8 },
}

impl Property {
    fn compound(name: &str, metadata: &str, properties: Vec<Property>) -> Property {
        Property {
            name: name.into(),
            metadata: metadata.into(),
            shape: Shape::Compound,
            samples: 0,
            sampling: 0,
            children: Vec::new(),
            properties,
        }
    }

    fn sampled(name: &str, metadata: &str, shape: Shape) -> Property {
        Property {
            name: name.into(),
            metadata: metadata.into(),
            shape,
            samples: 0,
            sampling: 1,
            children: Vec::new(),
            properties: Vec::new(),
        }
    }

    /// A property with one stored sample, `bytes`, on sampling `sampling`.
    fn constant(
        w: &mut OgawaWriter,
        name: &str,
        metadata: &str,
        shape: Shape,
        sampling: u32,
        bytes: &[u8],
    ) -> Result<Property, FormatError> {
        let mut p = Property::sampled(name, metadata, shape);
        p.sampling = sampling;
        p.add(w, bytes)?;
        Ok(p)
    }

    /// Writes the next sample.
    fn add(&mut self, w: &mut OgawaWriter, bytes: &[u8]) -> Result<(), FormatError> {
        let key = digest(bytes);
        self.children.push(w.data(&[&key, bytes])?);
        if matches!(self.shape, Shape::Array { .. }) {
            // Rank 1: the dimensions follow from the size (an empty block).
            self.children.push(Node::Data(0));
        }
        self.samples += 1;
        Ok(())
    }

    /// Writes this property's group (its sub-properties' first) and returns it.
    fn write(&self, w: &mut OgawaWriter) -> Result<Node, FormatError> {
        match self.shape {
            Shape::Compound => {
                let mut nodes = Vec::with_capacity(self.properties.len() + 1);
                let mut headers = Vec::new();
                for p in &self.properties {
                    nodes.push(p.write(w)?);
                    p.header(&mut headers);
                }
                if !headers.is_empty() {
                    nodes.push(w.data(&[&headers])?);
                }
                w.group(&nodes)
            }
            _ => w.group(&self.children),
        }
    }

    /// Alembic's property header (`WritePropertyInfo`), metadata inline.
    fn header(&self, out: &mut Vec<u8>) {
        let stored = match self.shape {
            Shape::Array { .. } => self.children.len() / 2,
            _ => self.children.len(),
        } as u32;
        let widest = [
            self.metadata.len() as u32,
            self.name.len() as u32,
            self.samples,
            self.sampling,
        ]
        .into_iter()
        .max()
        .unwrap_or(0);
        let hint = match widest {
            0..=255 => 0u32,
            256..=65535 => 1,
            _ => 2,
        };
        let push = |out: &mut Vec<u8>, v: u32| {
            let b = v.to_le_bytes();
            out.extend_from_slice(&b[..1 << hint]);
        };
        let mut info = hint << 2;
        if !self.metadata.is_empty() {
            info |= 0xff << 20;
        }
        let (kind, pod, extent) = match self.shape {
            Shape::Compound => (0, 0, 0),
            Shape::Scalar { pod, extent } => (1, pod, extent),
            Shape::Array { pod, extent } => (2, pod, extent),
        };
        let mut first_last = None;
        if kind != 0 {
            info |= kind | (pod as u32) << 4 | (extent as u32) << 12 | 0x400;
            if self.sampling != 0 {
                info |= 0x100;
            }
            if stored <= 1 {
                info |= 0x800;
            } else if stored != self.samples {
                // Stored samples 1.. changed; the rest repeat the last.
                info |= 0x200;
                first_last = Some((1, stored - 1));
            }
        }
        out.extend_from_slice(&info.to_le_bytes());
        if kind != 0 {
            push(out, self.samples);
            if let Some((first, last)) = first_last {
                push(out, first);
                push(out, last);
            }
            if self.sampling != 0 {
                push(out, self.sampling);
            }
        }
        push(out, self.name.len() as u32);
        out.extend_from_slice(self.name.as_bytes());
        if !self.metadata.is_empty() {
            push(out, self.metadata.len() as u32);
            out.extend_from_slice(self.metadata.as_bytes());
        }
    }
}

/// A 16-byte sample key. Alembic's readers take it as given (caches compare keys, nothing
/// recomputes them), so any 128-bit hash of the bytes serves; this is two 64-bit
/// multiply-rotate lanes with a final mix.
fn digest(bytes: &[u8]) -> [u8; 16] {
    let mut a: u64 = 0x9e37_79b9_7f4a_7c15 ^ bytes.len() as u64;
    let mut b: u64 = 0xc2b2_ae3d_27d4_eb4f;
    let mix = |h: u64, x: u64, k: u64| (h ^ x.wrapping_mul(k)).rotate_left(31).wrapping_mul(5);
    let mut words = bytes.chunks_exact(8);
    for w in words.by_ref() {
        let x = u64::from_le_bytes(w.try_into().expect("8"));
        a = mix(a, x, 0x87c3_7b91_1142_53d5);
        b = mix(b, x.rotate_left(17), 0x4cf5_ad43_2745_937f);
    }
    let mut tail = [0u8; 8];
    tail[..words.remainder().len()].copy_from_slice(words.remainder());
    let x = u64::from_le_bytes(tail);
    a = mix(a, x, 0x87c3_7b91_1142_53d5);
    b = mix(b, x, 0x4cf5_ad43_2745_937f);
    let fin = |mut h: u64| {
        h ^= h >> 33;
        h = h.wrapping_mul(0xff51_afd7_ed55_8ccd);
        h ^= h >> 33;
        h = h.wrapping_mul(0xc4ce_b9fe_1a85_ec53);
        h ^ (h >> 33)
    };
    let (a, b) = (fin(a ^ b.rotate_left(29)), fin(b ^ a));
    let mut out = [0u8; 16];
    out[..8].copy_from_slice(&a.to_le_bytes());
    out[8..].copy_from_slice(&b.to_le_bytes());
    out
}

fn f32_bytes(values: impl IntoIterator<Item = f32>) -> Vec<u8> {
    values.into_iter().flat_map(f32::to_le_bytes).collect()
}

fn u32_bytes(values: impl IntoIterator<Item = u32>) -> Vec<u8> {
    values.into_iter().flat_map(u32::to_le_bytes).collect()
}

fn f64_bytes(values: &[f64]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// One mesh being written: its points, its `.geom` compound (with `.selfBnds` first and `P`
/// second, sampled) and its face sets.
struct MeshObject {
    name: String,
    points: Vec<u32>,
    geom: Property,
    face_sets: Vec<(String, Property)>,
}

/// An Alembic archive written frame by frame (see the module documentation).
pub(crate) struct AlembicWriter {
    w: OgawaWriter,
    meshes: Vec<MeshObject>,
    timing: Timing,
    frames: usize,
    description: String,
}

impl AlembicWriter {
    /// Starts `path` with `scene`'s constant properties; frames follow at `timing`.
    /// `description` goes into the archive's metadata (where the frames came from).
    pub(crate) fn create(
        path: &Path,
        scene: &OutScene,
        timing: &Timing,
        description: &str,
    ) -> Result<AlembicWriter, FormatError> {
        let mut w = OgawaWriter::create(path)?;
        let mut meshes = Vec::new();
        for mesh in &scene.meshes {
            let geom = geom_compound(&mut w, mesh)?;
            // Face sets are named after their materials, uniquely among the mesh's children.
            let mut taken: Vec<String> = Vec::new();
            let mut face_sets = Vec::new();
            for (m, faces) in &mesh.material_faces {
                let name = scene
                    .materials
                    .get(*m)
                    .map_or_else(|| format!("material_{m}"), |x| x.name.replace('/', "_"));
                let name = if taken.contains(&name) || name.is_empty() {
                    format!("{name}_{m}")
                } else {
                    name
                };
                taken.push(name.clone());
                let faces = Property::constant(
                    &mut w,
                    ".faces",
                    "",
                    Shape::Array {
                        pod: POD_I32,
                        extent: 1,
                    },
                    0,
                    &u32_bytes(faces.iter().copied()),
                )?;
                let bnds = Property::constant(
                    &mut w,
                    ".selfBnds",
                    BOX,
                    Shape::Scalar {
                        pod: POD_F64,
                        extent: 6,
                    },
                    0,
                    &f64_bytes(&[0.0; 6]),
                )?;
                face_sets.push((
                    name,
                    Property::compound(".faceset", FACE_SET, vec![bnds, faces]),
                ));
            }
            meshes.push(MeshObject {
                name: mesh.name.replace('/', "_"),
                points: mesh.points.clone(),
                geom,
                face_sets,
            });
        }
        Ok(AlembicWriter {
            w,
            meshes,
            timing: timing.clone(),
            frames: 0,
            description: description.to_string(),
        })
    }

    /// Writes the next frame (the file's every vertex): each mesh's `P` and bounds.
    pub(crate) fn write_frame(&mut self, frame: &[[f32; 3]]) -> Result<(), FormatError> {
        for mesh in &mut self.meshes {
            let b = bounds(frame, &mesh.points);
            mesh.geom.properties[0].add(&mut self.w, &f64_bytes(&b))?;
            let p = f32_bytes(mesh.points.iter().flat_map(|&v| frame[v as usize]));
            mesh.geom.properties[1].add(&mut self.w, &p)?;
        }
        self.frames += 1;
        Ok(())
    }

    /// Writes the tree over the frames written, the time samplings and the metadata, and
    /// moves the archive into place.
    pub(crate) fn finish(mut self) -> Result<(), FormatError> {
        let frames = self.frames as u32;
        let mut meshes = Vec::new();
        for mut mesh in std::mem::take(&mut self.meshes) {
            for p in &mut mesh.geom.properties {
                if p.sampling == 1 {
                    p.samples = p.samples.max(frames);
                }
            }
            let props = Property::compound("", "", vec![mesh.geom]).write(&mut self.w)?;
            let mut sets = Vec::new();
            for (name, set) in mesh.face_sets {
                let set_props = Property::compound("", "", vec![set]).write(&mut self.w)?;
                let meta = format!("{FACE_SET};schemaObjTitle=AbcGeom_FaceSet_v1:.faceset");
                sets.push((object(&mut self.w, set_props, Vec::new())?, name, meta));
            }
            let meta = format!("{POLY_MESH};schemaObjTitle=AbcGeom_PolyMesh_v1:.geom");
            meshes.push((object(&mut self.w, props, sets)?, mesh.name, meta));
        }
        let top = object(&mut self.w, Node::Group(0), meshes)?;
        let version = self.w.data(&[&0i32.to_le_bytes()])?;
        let library = self.w.data(&[&10812i32.to_le_bytes()])?;
        let metadata = archive_metadata(&self.timing, &self.description);
        let metadata = self.w.data(&[metadata.as_bytes()])?;
        let samplings = self.w.data(&[&samplings(&self.timing, frames)])?;
        let indexed = Node::Data(0);
        self.w
            .finish(&[version, library, top, metadata, samplings, indexed])
    }
}

/// An object's group: its property compound `props` (written), its child objects (written:
/// group, name, metadata) and their headers, followed by the 32 bytes of hashes Alembic
/// keeps there (zero: nothing reads them back).
fn object(
    w: &mut OgawaWriter,
    props: Node,
    children: Vec<(Node, String, String)>,
) -> Result<Node, FormatError> {
    let mut nodes = vec![props];
    let mut headers = Vec::new();
    for (group, name, metadata) in children {
        nodes.push(group);
        object_header(&mut headers, &name, &metadata);
    }
    headers.extend_from_slice(&[0u8; 32]);
    nodes.push(w.data(&[&headers])?);
    w.group(&nodes)
}

/// Alembic's object header (`WriteObjectHeader`), metadata inline.
fn object_header(out: &mut Vec<u8>, name: &str, metadata: &str) {
    out.extend_from_slice(&(name.len() as u32).to_le_bytes());
    out.extend_from_slice(name.as_bytes());
    out.push(0xff);
    out.extend_from_slice(&(metadata.len() as u32).to_le_bytes());
    out.extend_from_slice(metadata.as_bytes());
}

/// The mesh's `.geom`: `.selfBnds` and `P` (sampled, filled frame by frame), the faces and
/// the attributes (constant).
fn geom_compound(
    w: &mut OgawaWriter,
    mesh: &super::split::OutMesh,
) -> Result<Property, FormatError> {
    let constant = |w: &mut OgawaWriter, name: &str, meta: &str, shape, bytes: &[u8]| {
        Property::constant(w, name, meta, shape, 1, bytes)
    };
    let mut props = vec![
        Property::sampled(
            ".selfBnds",
            BOX,
            Shape::Scalar {
                pod: POD_F64,
                extent: 6,
            },
        ),
        Property::sampled(
            "P",
            "geoScope=vtx;interpretation=point",
            Shape::Array {
                pod: POD_F32,
                extent: 3,
            },
        ),
    ];
    // Alembic lists a face's corners clockwise: triangle (a, b, c) is written (c, b, a).
    let indices = u32_bytes(mesh.triangles.iter().flat_map(|t| [t[2], t[1], t[0]]));
    props.push(constant(
        w,
        ".faceIndices",
        "",
        Shape::Array {
            pod: POD_I32,
            extent: 1,
        },
        &indices,
    )?);
    let counts = u32_bytes(std::iter::repeat_n(3, mesh.triangles.len()));
    props.push(constant(
        w,
        ".faceCounts",
        "",
        Shape::Array {
            pod: POD_I32,
            extent: 1,
        },
        &counts,
    )?);
    let first_uv = mesh.attributes.iter().position(|a| a.kind.is_texcoord());
    let first_normal = mesh
        .attributes
        .iter()
        .position(|a| a.kind == AttributeKind::Normal);
    let mut arbitrary = Vec::new();
    for (i, a) in mesh.attributes.iter().enumerate() {
        if Some(i) == first_uv {
            props.push(geom_param(w, "uv", a)?);
        } else if Some(i) == first_normal {
            props.push(geom_param(w, "N", a)?);
        } else if a.kind != AttributeKind::Normal {
            arbitrary.push(geom_param(w, &a.name.replace('/', "_"), a)?);
        }
    }
    if !arbitrary.is_empty() {
        props.push(Property::compound(".arbGeomParams", "", arbitrary));
    }
    Ok(Property::compound(".geom", POLY_MESH, props))
}

/// An indexed face-varying geometry parameter: `.vals` and `.indices` in Alembic's corner
/// order, UVs with V up.
fn geom_param(w: &mut OgawaWriter, name: &str, a: &OutAttribute) -> Result<Property, FormatError> {
    let (interpretation, extent) = match a.kind {
        AttributeKind::TexCoord | AttributeKind::TexCoordUp => ("vector", 2),
        AttributeKind::Normal => ("normal", 3),
        AttributeKind::Color if a.components == 4 => ("rgba", 4),
        AttributeKind::Color => ("rgb", 3),
    };
    let mut meta = format!(
        "arrayExtent=1;geoScope=fvr;interpretation={interpretation};isGeomParam=true;podExtent={extent};podName=float32_t"
    );
    if a.kind.is_texcoord() {
        meta.push_str(&format!(";sourceName={}", a.name.replace([';', '='], "_")));
    }
    // Texture coordinates come V up from split.rs, as Alembic keeps them.
    let values = a.values.clone();
    let vals = Property::constant(
        w,
        ".vals",
        &meta,
        Shape::Array {
            pod: POD_F32,
            extent: extent as u8,
        },
        1,
        &f32_bytes(values),
    )?;
    let corners = a.corners.chunks_exact(3).flat_map(|c| [c[2], c[1], c[0]]);
    let indices = Property::constant(
        w,
        ".indices",
        "",
        Shape::Array {
            pod: POD_U32,
            extent: 1,
        },
        1,
        &u32_bytes(corners),
    )?;
    Ok(Property::compound(name, &meta, vec![vals, indices]))
}

/// The time samplings block: sampling 0 (Alembic's identity) and the frames'.
fn samplings(timing: &Timing, frames: u32) -> Vec<u8> {
    let mut out = Vec::new();
    let mut one = |max: u32, per_cycle: f64, times: &[f64]| {
        out.extend_from_slice(&max.to_le_bytes());
        out.extend_from_slice(&per_cycle.to_le_bytes());
        out.extend_from_slice(&(times.len() as u32).to_le_bytes());
        out.extend_from_slice(&f64_bytes(times));
    };
    one(1, 1.0, &[0.0]);
    match &timing.frame_times {
        Some(times) if !times.is_empty() => {
            let times: Vec<f64> = times
                .iter()
                .take(frames as usize)
                .map(|&t| t as f64)
                .collect();
            one(frames, ACYCLIC, &times)
        }
        _ => {
            let fps = timing.fps as f64;
            let step = timing.sample_rate as f64 / fps;
            one(frames, step, &[timing.start_frame as f64 / fps])
        }
    }
    out
}

/// The archive's metadata, as Alembic's writers set it: application, date, description and
/// the rate (`_ai_DCC_FPS`).
fn archive_metadata(timing: &Timing, description: &str) -> String {
    let clean = |s: &str| s.replace([';', '='], "_");
    format!(
        "_ai_Application=flatskin {};_ai_DateWritten={};_ai_Description={};_ai_DCC_FPS={}",
        env!("CARGO_PKG_VERSION"),
        date_written(),
        clean(description),
        timing.fps
    )
}

/// Now in ctime's form (`Thu Dec 24 21:16:38 2026`, UTC), as Alembic's writers date a file.
fn date_written() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let days = (secs / 86_400) as i64;
    let (h, m, s) = (secs % 86_400 / 3600, secs % 3600 / 60, secs % 60);
    // Civil from days (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    const WEEK: [&str; 7] = ["Thu", "Fri", "Sat", "Sun", "Mon", "Tue", "Wed"];
    const MONTHS: [&str; 12] = [
        "Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec",
    ];
    format!(
        "{} {} {day:2} {h:02}:{m:02}:{s:02} {year}",
        WEEK[days.rem_euclid(7) as usize],
        MONTHS[month as usize - 1]
    )
}
