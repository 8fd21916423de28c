//! glTF 2.0 export of a `.fsk` rig: the file's meshes on one skin, with their attributes,
//! materials and images, and one animation per track, that engines and DCC tools play
//! (three.js, Babylon.js, Godot, Unity, Blender).
//!
//! What is written, from the decoded file:
//!
//! - the meshes: one glTF mesh per mesh of a 1.4 asset (one in all otherwise), a primitive per
//!   material, all on one set of vertices: the rest positions (`POSITION`), `JOINTS_0` /
//!   `WEIGHTS_0` (four influences) and, when a vertex has five to eight, `JOINTS_1` /
//!   `WEIGHTS_1`; the asset's UV sets (`TEXCOORD_n`), colours (`COLOR_n`) and normals, a rest
//!   vertex whose corners carry different values becoming one glTF vertex per combination;
//! - the materials, textures, samplers and images of the asset (images embedded in the buffer,
//!   or by their relative paths), with the extensions they use;
//! - the skin: a root joint with every handle's nodes below it; inverse bind matrices are the
//!   identity, since the rest positions are already in the handles' space;
//! - the animations: one per track, named as it is, with a LINEAR key per frame at the track's
//!   own times; a file without tracks gets one, "flatskin", at `(s + p d) / fps` seconds for
//!   the file's start frame `s`, frame step `d` and rate (24 frames per second when it has
//!   none).
//!
//! glTF animates translation, rotation and scale. A handle whose matrices are similarities
//! (`A = s R` within [`SIMILARITY_TOLERANCE`] of the rest diagonal on the vertices it moves)
//! is one joint: translation, rotation `R`, uniform scale `s`. Any other affine handle is a
//! chain of two nodes from the decomposition `A = U S V^T`: the parent carries the
//! translation, rotation `U` and scale `S`, the child (the joint the weights name) rotation
//! `V^T`, so that the child's world matrix is `[U S V^T | t] = [A | t]` exactly. Signs are
//! chosen so both rotations are proper (`det = +1`): a reflection (`det A < 0`) becomes a
//! negative third scale. From frame to frame the singular vectors keep their signs where
//! they can and quaternions take the sign nearest the previous frame's, so interpolation
//! between keys turns the short way.
//!
//! Non-uniform scale under a rotation is what an affine chain needs: three.js, Babylon.js
//! and Blender compose it; Unreal Engine does not (its bones carry no shear), so for it
//! encode with `--transform rigid` or `similarity`.

use std::io::Read;

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use serde_json::{Value, json};

use crate::animation::Aabb;
use crate::formats::gltf_bytes::{FLOAT, UNSIGNED_INT, UNSIGNED_SHORT, base64_encode, write_glb};
use crate::player::asset::{Asset, AttributeKind, ImageData, NO_MATERIAL};
use crate::player::skinning::{Affine, Weights};
use crate::player::{DecodeError, Decoder, Limits};

/// A handle is written as one joint when `max (s_max - s_min) * radius` over its frames (the
/// spread of its singular values times the reach of its vertices) is at most this fraction
/// of the rest pose's bounding-box diagonal.
pub const SIMILARITY_TOLERANCE: f64 = 5e-5;

/// The most influences per vertex glTF carries here (two sets of four).
pub const MAX_INFLUENCES: usize = 8;

/// Frames per second written when the file does not say.
pub const DEFAULT_FPS: f64 = 24.0;

/// Which glTF container to write.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Packing {
    /// Binary glTF (`.glb`): the JSON and one binary chunk.
    Glb,
    /// JSON glTF (`.gltf`) with its buffer embedded as a base64 data URI.
    Gltf,
}

/// Why a `.fsk` cannot be exported.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The file does not decode.
    #[error(transparent)]
    Decode(#[from] DecodeError),
    /// The file's frames come from a position layer, which glTF skinning cannot carry.
    #[error(
        "the file's frames are a position layer (chosen for a target error or a max error), which glTF skinning cannot carry: encode a rig (a handle count, at most 4 influences)"
    )]
    PositionLayer,
    /// More influences than glTF carries.
    #[error(
        "a vertex has {found} influences; glTF carries at most {MAX_INFLUENCES} (engines play 4): re-encode with at most 4 influences (or 8)"
    )]
    TooManyInfluences {
        /// The most influences of any vertex.
        found: usize,
    },
    /// No triangles.
    #[error("the file has no triangles: a glTF mesh needs faces")]
    NoTriangles,
    /// The decoded file ended before its header's frame count.
    #[error("the file ends after {decoded} of its {frames} frames")]
    Truncated {
        /// Frames decoded.
        decoded: usize,
        /// Frames the header announces.
        frames: usize,
    },
}

/// What was written.
#[derive(Clone, Debug, PartialEq)]
pub struct ExportReport {
    /// Handles of the rig.
    pub handles: usize,
    /// Handles written as one joint (similarities).
    pub single_joints: usize,
    /// Handles written as a two-node chain (general affine).
    pub chains: usize,
    /// Joints in the skin (with the root).
    pub joints: usize,
    /// Influence slots per vertex written: 4 or 8.
    pub influence_slots: usize,
    /// Frames (keys).
    pub frames: usize,
    /// Mean seconds between keys of the first animation.
    pub frame_seconds: f64,
    /// The animations written (one per track of the file).
    pub animations: Vec<String>,
}

/// One glTF animation to write: a track's frames and their times.
struct Clip {
    name: String,
    frames: std::ops::Range<usize>,
    times: Vec<f32>,
}

impl Clip {
    /// Mean seconds between its keys.
    fn seconds(&self) -> f64 {
        let n = self.times.len();
        if n < 2 {
            return 1.0 / DEFAULT_FPS;
        }
        (self.times[n - 1] as f64 - self.times[0] as f64) / (n - 1) as f64
    }
}

/// The animations of a file: one per track at the track's own times, or (a file without
/// tracks) one named "flatskin" with a key at `(s + p d) / fps` seconds for frame p (24 frames
/// per second when the file has no rate). Times before 0 move to start at 0 (glTF's keys are
/// not negative).
fn clips_of(header: &crate::player::Header, asset: &Asset) -> Vec<Clip> {
    let mut clips: Vec<Clip> = if asset.tracks().is_empty() {
        let timing = header.timing();
        let fps = if timing.fps > 0.0 && timing.fps.is_finite() {
            timing.fps as f64
        } else {
            DEFAULT_FPS
        };
        let step = if timing.sample_rate > 0.0 && timing.sample_rate.is_finite() {
            timing.sample_rate as f64
        } else {
            1.0
        };
        let start = timing.start_frame as f64;
        vec![Clip {
            name: "flatskin".into(),
            frames: 0..header.frames(),
            times: (0..header.frames())
                .map(|f| ((start + f as f64 * step) / fps) as f32)
                .collect(),
        }]
    } else {
        asset
            .tracks()
            .iter()
            .map(|t| Clip {
                name: t.name().to_string(),
                frames: t.range(),
                times: (0..t.frames()).map(|k| t.seconds(k)).collect(),
            })
            .collect()
    };
    for c in &mut clips {
        let first = c.times[0];
        if first < 0.0 {
            for t in &mut c.times {
                *t -= first;
            }
        }
    }
    clips
}

/// A key of a one-joint handle: translation, rotation (x, y, z, w), uniform scale.
type JointKey = ([f32; 3], [f32; 4], f32);

/// A key of a two-node chain: the parent's translation, rotation and scale, the child's
/// rotation.
type ChainKey = ([f32; 3], [f32; 4], [f32; 3], [f32; 4]);

/// One frame's `A = U S V^T` and translation.
struct Decomposed {
    u: Matrix3<f64>,
    s: Vector3<f64>,
    vt: Matrix3<f64>,
    t: Vector3<f64>,
}

/// A handle's key values, frame by frame.
enum Track {
    /// One joint.
    Joint(Vec<JointKey>),
    /// A parent and a child node.
    Chain(Vec<ChainKey>),
}

/// Reads a whole `.fsk` and writes it as glTF 2.0 (see the module documentation).
pub fn export<R: Read>(
    reader: R,
    packing: Packing,
) -> Result<(Vec<u8>, ExportReport), ExportError> {
    let mut decoder = Decoder::with_options(reader, Limits::none().into())?;
    let header = decoder.header().clone();
    if decoder.has_position_layer() {
        return Err(ExportError::PositionLayer);
    }
    let (n, p, h) = (header.vertices(), header.frames(), header.handles());
    let triangles = decoder
        .triangles()
        .filter(|t| !t.is_empty())
        .ok_or(ExportError::NoTriangles)?
        .to_vec();
    let rest = decoder.rest().to_vec();
    let influences = influences_of(decoder.weights(), n, h);
    let most = influences.iter().map(Vec::len).max().unwrap_or(0);
    if most > MAX_INFLUENCES {
        return Err(ExportError::TooManyInfluences { found: most });
    }
    let slots = if most <= 4 { 4 } else { 8 };
    let mut matrices = vec![[0f32; 12]; p * h];
    let mut decoded = 0;
    while decoded < p {
        match decoder.next_matrices(&mut matrices[decoded * h..(decoded + 1) * h])? {
            Some(_) => decoded += 1,
            None => break,
        }
    }
    if decoded < p {
        return Err(ExportError::Truncated { decoded, frames: p });
    }
    let asset = decoder.asset().clone();
    let clips = clips_of(&header, &asset);
    let diagonal = Aabb::of(&rest).map_or(0.0, |b| b.diagonal());
    let tracks: Vec<Track> = (0..h)
        .map(|j| {
            let frames: Vec<&Affine> = (0..p).map(|f| &matrices[f * h + j]).collect();
            let (centre, radius) = reach(&rest, &influences, j);
            track(&frames, centre, radius, diagonal)
        })
        .collect();
    let document = Builder::build(
        &Skinned {
            rest: &rest,
            triangles: &triangles,
            influences: &influences,
            slots,
        },
        &tracks,
        &clips,
        &asset,
    );
    let report = ExportReport {
        handles: h,
        single_joints: tracks
            .iter()
            .filter(|t| matches!(t, Track::Joint(_)))
            .count(),
        chains: tracks
            .iter()
            .filter(|t| matches!(t, Track::Chain(_)))
            .count(),
        joints: document.joints,
        influence_slots: slots,
        frames: p,
        frame_seconds: clips[0].seconds(),
        animations: clips.iter().map(|c| c.name.clone()).collect(),
    };
    Ok((document.pack(packing), report))
}

/// Every vertex's (handle, weight) pairs with weight > 0, renormalised to sum to one in f32.
fn influences_of(weights: Weights<'_>, n: usize, h: usize) -> Vec<Vec<(u32, f32)>> {
    let rows: Vec<Vec<(u32, f32)>> = match weights {
        Weights::Dense(w) => w
            .chunks_exact(h)
            .map(|row| {
                row.iter()
                    .enumerate()
                    .filter(|e| *e.1 > 0.0)
                    .map(|(j, &x)| (j as u32, x))
                    .collect()
            })
            .collect(),
        Weights::Sparse {
            influences,
            handles,
            values,
        } => (0..n)
            .map(|i| {
                let s = i * influences..(i + 1) * influences;
                handles[s.clone()]
                    .iter()
                    .zip(&values[s])
                    .filter(|e| *e.1 > 0.0)
                    .map(|(&j, &x)| (j, x))
                    .collect()
            })
            .collect(),
    };
    rows.into_iter()
        .map(|mut row| {
            // Largest first, so the first set holds the most important four.
            row.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
            let sum: f64 = row.iter().map(|e| e.1 as f64).sum();
            if sum > 0.0 {
                for e in &mut row {
                    e.1 = (e.1 as f64 / sum) as f32;
                }
                // The f32 sum exactly one where it can be: the rest on the largest.
                let rest: f32 = row[1..].iter().map(|e| e.1).sum();
                row[0].1 = 1.0 - rest;
            }
            row
        })
        .collect()
}

/// The centroid of the vertices handle `j` moves and their largest distance from it.
fn reach(rest: &[[f32; 3]], influences: &[Vec<(u32, f32)>], j: usize) -> (Vector3<f64>, f64) {
    let moved: Vec<Vector3<f64>> = rest
        .iter()
        .zip(influences)
        .filter(|(_, row)| row.iter().any(|e| e.0 as usize == j))
        .map(|(r, _)| Vector3::new(r[0] as f64, r[1] as f64, r[2] as f64))
        .collect();
    if moved.is_empty() {
        return (Vector3::zeros(), 0.0);
    }
    let centre = moved.iter().sum::<Vector3<f64>>() / moved.len() as f64;
    let radius = moved
        .iter()
        .map(|r| (r - centre).norm())
        .fold(0.0, f64::max);
    (centre, radius)
}

/// The 3x3 linear part and the translation of a 3x4 matrix.
fn split(m: &Affine) -> (Matrix3<f64>, Vector3<f64>) {
    (
        Matrix3::from_fn(|r, c| m[4 * r + c] as f64),
        Vector3::new(m[3] as f64, m[7] as f64, m[11] as f64),
    )
}

/// A proper rotation's quaternion as glTF writes it (x, y, z, w), on the side of `previous`.
fn quaternion(r: &Matrix3<f64>, previous: Option<[f32; 4]>) -> [f32; 4] {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    let mut c = [q.i as f32, q.j as f32, q.k as f32, q.w as f32];
    if let Some(prev) = previous
        && (0..4).map(|k| c[k] * prev[k]).sum::<f32>() < 0.0
    {
        c = c.map(|x| -x);
    }
    c
}

/// A handle's keys: one joint when its matrices are similarities (see
/// [`SIMILARITY_TOLERANCE`]), else a two-node chain from `A = U S V^T`.
fn track(frames: &[&Affine], centre: Vector3<f64>, radius: f64, diagonal: f64) -> Track {
    let svds: Vec<Decomposed> = frames
        .iter()
        .map(|m| {
            let (a, t) = split(m);
            let svd = a.svd(true, true);
            Decomposed {
                u: svd.u.unwrap_or_else(Matrix3::identity),
                s: svd.singular_values,
                vt: svd.v_t.unwrap_or_else(Matrix3::identity),
                t,
            }
        })
        .collect();
    let similar = svds.iter().all(|Decomposed { u, s, vt, .. }| {
        let spread = s.max() - s.min();
        (u * vt).determinant() > 0.0 && spread * radius <= SIMILARITY_TOLERANCE * diagonal
    });
    if similar {
        let mut previous = None;
        let keys = frames
            .iter()
            .zip(&svds)
            .map(|(m, Decomposed { u, s, vt, t })| {
                let (a, _) = split(m);
                let rotation = u * vt;
                let scale = s.mean();
                // The translation that best keeps the moved vertices where A puts them.
                let t = t + (a - rotation * scale) * centre;
                let q = quaternion(&rotation, previous);
                previous = Some(q);
                (t.map(|x| x as f32).into(), q, scale as f32)
            })
            .collect();
        return Track::Joint(keys);
    }
    let mut previous: Option<(Matrix3<f64>, [f32; 4], [f32; 4])> = None;
    let keys = svds
        .into_iter()
        .map(
            |Decomposed {
                 mut u,
                 mut s,
                 vt,
                 t,
             }| {
                let mut v = vt.transpose();
                // Column signs that follow the previous frame (u_k, v_k flip together).
                if let Some((prev_u, _, _)) = &previous {
                    for k in 0..3 {
                        if u.column(k).dot(&prev_u.column(k)) < 0.0 {
                            u.column_mut(k).neg_mut();
                            v.column_mut(k).neg_mut();
                        }
                    }
                }
                // Proper rotations: a reflection goes into the third scale.
                if u.determinant() < 0.0 {
                    u.column_mut(2).neg_mut();
                    s[2] = -s[2];
                }
                if v.determinant() < 0.0 {
                    v.column_mut(2).neg_mut();
                    s[2] = -s[2];
                }
                let qu = quaternion(&u, previous.as_ref().map(|p| p.1));
                let qv = quaternion(&v.transpose(), previous.as_ref().map(|p| p.2));
                previous = Some((u, qu, qv));
                (
                    t.map(|x| x as f32).into(),
                    qu,
                    s.map(|x| x as f32).into(),
                    qv,
                )
            },
        )
        .collect();
    Track::Chain(keys)
}

/// The skinned mesh to write: rest positions, triangles, each vertex's influences and the
/// influence slots (4 or 8).
struct Skinned<'a> {
    rest: &'a [[f32; 3]],
    triangles: &'a [[u32; 3]],
    influences: &'a [Vec<(u32, f32)>],
    slots: usize,
}

/// The glTF document being built: JSON parts and the one binary buffer (the reader's parsed
/// document is `formats::gltf`'s; both sides share the GLB container and base64 of
/// `formats::gltf_bytes`).
struct Builder {
    bin: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
    json: Value,
    joints: usize,
}

/// glTF's `ARRAY_BUFFER` and `ELEMENT_ARRAY_BUFFER` targets.
const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;

impl Builder {
    /// Appends a buffer view of `bytes` (4-byte aligned) and an accessor over it.
    fn accessor(
        &mut self,
        bytes: Vec<u8>,
        component: u32,
        count: usize,
        kind: &str,
        target: Option<u32>,
        bounds: Option<(Vec<f32>, Vec<f32>)>,
    ) -> usize {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        let mut view =
            json!({"buffer": 0, "byteOffset": self.bin.len(), "byteLength": bytes.len()});
        if let Some(t) = target {
            view["target"] = json!(t);
        }
        self.bin.extend_from_slice(&bytes);
        self.views.push(view);
        let mut acc = json!({"bufferView": self.views.len() - 1, "componentType": component,
            "count": count, "type": kind});
        if let Some((lo, hi)) = bounds {
            acc["min"] = json!(lo);
            acc["max"] = json!(hi);
        }
        self.accessors.push(acc);
        self.accessors.len() - 1
    }

    /// Appends a buffer view of `bytes` (4-byte aligned, no target: an image).
    fn view(&mut self, bytes: Vec<u8>) -> usize {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        self.views
            .push(json!({"buffer": 0, "byteOffset": self.bin.len(), "byteLength": bytes.len()}));
        self.bin.extend_from_slice(&bytes);
        self.views.len() - 1
    }

    /// A float accessor of `width`-component values, with bounds when asked.
    fn floats(
        &mut self,
        values: &[f32],
        width: usize,
        kind: &str,
        target: Option<u32>,
        bounds: bool,
    ) -> usize {
        let count = values.len() / width;
        let b = bounds.then(|| {
            let mut lo = vec![f32::INFINITY; width];
            let mut hi = vec![f32::NEG_INFINITY; width];
            for v in values.chunks_exact(width) {
                for k in 0..width {
                    lo[k] = lo[k].min(v[k]);
                    hi[k] = hi[k].max(v[k]);
                }
            }
            (lo, hi)
        });
        let bytes = values.iter().flat_map(|x| x.to_le_bytes()).collect();
        self.accessor(bytes, FLOAT, count, kind, target, b)
    }

    fn build(mesh: &Skinned, tracks: &[Track], clips: &[Clip], asset: &Asset) -> Builder {
        let mut d = Builder {
            bin: Vec::new(),
            views: Vec::new(),
            accessors: Vec::new(),
            json: Value::Null,
            joints: 0,
        };
        // Nodes: 0 the root joint, then per handle one node or a parent and child, then one
        // node per mesh.
        let mut nodes = vec![json!({"name": "flatskin rig", "children": []})];
        let mut joints = vec![0usize];
        let mut joint_of_handle = Vec::with_capacity(tracks.len());
        let mut root_children = Vec::new();
        // Per handle, the nodes its keys drive: (node, path, width, values a frame).
        let mut drives: Vec<(usize, &str, usize, Vec<f32>)> = Vec::new();
        for (j, track) in tracks.iter().enumerate() {
            match track {
                Track::Joint(keys) => {
                    let node = nodes.len();
                    nodes.push(json!({"name": format!("handle {j}")}));
                    root_children.push(node);
                    joint_of_handle.push(joints.len());
                    joints.push(node);
                    drives.push((
                        node,
                        "translation",
                        3,
                        keys.iter().flat_map(|k| k.0).collect(),
                    ));
                    drives.push((node, "rotation", 4, keys.iter().flat_map(|k| k.1).collect()));
                    drives.push((
                        node,
                        "scale",
                        3,
                        keys.iter().flat_map(|k| [k.2; 3]).collect(),
                    ));
                }
                Track::Chain(keys) => {
                    let (parent, child) = (nodes.len(), nodes.len() + 1);
                    nodes.push(json!({"name": format!("handle {j}"), "children": [child]}));
                    nodes.push(json!({"name": format!("handle {j} (linear)")}));
                    root_children.push(parent);
                    joints.push(parent);
                    joint_of_handle.push(joints.len());
                    joints.push(child);
                    drives.push((
                        parent,
                        "translation",
                        3,
                        keys.iter().flat_map(|k| k.0).collect(),
                    ));
                    drives.push((
                        parent,
                        "rotation",
                        4,
                        keys.iter().flat_map(|k| k.1).collect(),
                    ));
                    drives.push((parent, "scale", 3, keys.iter().flat_map(|k| k.2).collect()));
                    drives.push((
                        child,
                        "rotation",
                        4,
                        keys.iter().flat_map(|k| k.3).collect(),
                    ));
                }
            }
        }
        nodes[0]["children"] = json!(root_children);
        let animations: Vec<Value> = clips.iter().map(|c| d.animation(c, &drives)).collect();
        let (attributes, vertices) = d.vertex_attributes(mesh, &joint_of_handle, asset);
        let meshes = d.meshes(mesh.triangles, &vertices, attributes, asset);
        let mut scene = vec![0usize];
        for (k, m) in meshes.iter().enumerate() {
            scene.push(nodes.len());
            nodes.push(json!({"name": m["name"], "mesh": k, "skin": 0}));
        }
        d.joints = joints.len();
        d.json = json!({
            "asset": {"version": "2.0", "generator": concat!("flatskin ", env!("CARGO_PKG_VERSION"))},
            "scene": 0,
            "scenes": [{"nodes": scene}],
            "nodes": nodes,
            "meshes": meshes,
            "skins": [{"name": "flatskin rig", "skeleton": 0, "joints": joints}],
            "animations": animations,
        });
        d.materials(asset);
        d
    }

    /// A glTF animation of `clip`'s frames: a LINEAR key a frame on every driven node.
    fn animation(&mut self, clip: &Clip, drives: &[(usize, &str, usize, Vec<f32>)]) -> Value {
        let time = self.floats(&clip.times, 1, "SCALAR", None, true);
        let (mut samplers, mut channels) = (Vec::new(), Vec::new());
        for (node, path, width, values) in drives {
            let frames = &values[clip.frames.start * width..clip.frames.end * width];
            let kind = if *width == 3 { "VEC3" } else { "VEC4" };
            let out = self.floats(frames, *width, kind, None, false);
            samplers.push(json!({"input": time, "output": out, "interpolation": "LINEAR"}));
            channels.push(
                json!({"sampler": samplers.len() - 1, "target": {"node": node, "path": path}}),
            );
        }
        json!({"name": clip.name, "samplers": samplers, "channels": channels})
    }

    /// The glTF vertices: rest vertex i is glTF vertex i with its first corner's attribute
    /// values; a rest vertex whose corners carry other values (a UV seam) gets one more glTF
    /// vertex per other combination. Returns the attributes' accessors and each corner's
    /// glTF vertex.
    fn vertex_attributes(
        &mut self,
        mesh: &Skinned,
        joint_of_handle: &[usize],
        asset: &Asset,
    ) -> (Value, Vec<u32>) {
        let n = mesh.rest.len();
        let corner_attrs = asset.attributes();
        let key = |c: usize| -> Vec<u32> { corner_attrs.iter().map(|a| a.corners()[c]).collect() };
        let mut first: Vec<Option<Vec<u32>>> = vec![None; n];
        let mut extra: std::collections::HashMap<(u32, Vec<u32>), u32> = Default::default();
        let mut source: Vec<(usize, Option<usize>)> = (0..n).map(|v| (v, None)).collect();
        let mut corners = Vec::with_capacity(3 * mesh.triangles.len());
        for (c, &v) in mesh.triangles.iter().flatten().enumerate() {
            let k = key(c);
            let vertex = match &first[v as usize] {
                None => {
                    first[v as usize] = Some(k);
                    source[v as usize].1 = Some(c);
                    v
                }
                Some(f) if *f == k => v,
                Some(_) => *extra.entry((v, k)).or_insert_with(|| {
                    source.push((v as usize, Some(c)));
                    (source.len() - 1) as u32
                }),
            };
            corners.push(vertex);
        }
        let positions: Vec<f32> = source.iter().flat_map(|&(v, _)| mesh.rest[v]).collect();
        let position = self.floats(&positions, 3, "VEC3", Some(ARRAY_BUFFER), true);
        let mut attributes = json!({"POSITION": position});
        for set in 0..mesh.slots / 4 {
            let mut js = Vec::with_capacity(8 * source.len());
            let mut ws = Vec::with_capacity(4 * source.len());
            for &(v, _) in &source {
                for s in 4 * set..4 * set + 4 {
                    let (j, w) = mesh.influences[v]
                        .get(s)
                        .map(|&(j, w)| (joint_of_handle[j as usize] as u16, w))
                        .unwrap_or((0, 0.0));
                    js.extend_from_slice(&j.to_le_bytes());
                    ws.push(w);
                }
            }
            let ja = self.accessor(
                js,
                UNSIGNED_SHORT,
                source.len(),
                "VEC4",
                Some(ARRAY_BUFFER),
                None,
            );
            let wa = self.floats(&ws, 4, "VEC4", Some(ARRAY_BUFFER), false);
            attributes[format!("JOINTS_{set}")] = json!(ja);
            attributes[format!("WEIGHTS_{set}")] = json!(wa);
        }
        let (mut uv, mut colour, mut normal) = (0, 0, false);
        for a in corner_attrs {
            let name = match a.kind() {
                AttributeKind::TexCoord | AttributeKind::TexCoordUp => {
                    uv += 1;
                    format!("TEXCOORD_{}", uv - 1)
                }
                AttributeKind::Color => {
                    colour += 1;
                    format!("COLOR_{}", colour - 1)
                }
                AttributeKind::Normal if !normal => {
                    normal = true;
                    "NORMAL".to_string()
                }
                AttributeKind::Normal => continue,
            };
            let w = a.components();
            // glTF's texture coordinates run V down.
            let own = a
                .texcoords(true)
                .unwrap_or(std::borrow::Cow::Borrowed(a.values()));
            let values: Vec<f32> = source
                .iter()
                .flat_map(|&(_, c)| match c {
                    Some(c) => {
                        let i = a.corners()[c] as usize * w;
                        own[i..i + w].to_vec()
                    }
                    None => vec![0.0; w],
                })
                .collect();
            let kind = ["", "", "VEC2", "VEC3", "VEC4"][w];
            attributes[name] = json!(self.floats(&values, w, kind, Some(ARRAY_BUFFER), false));
        }
        (attributes, corners)
    }

    /// One glTF mesh per mesh of the asset (one in all without), its triangles split into
    /// one primitive per material, every primitive on the shared vertex accessors.
    fn meshes(
        &mut self,
        triangles: &[[u32; 3]],
        corners: &[u32],
        attributes: Value,
        asset: &Asset,
    ) -> Vec<Value> {
        let parts = asset.parts();
        let names: Vec<String> =
            parts.map_or_else(|| vec!["flatskin mesh".to_string()], |p| p.names().to_vec());
        // (mesh, material) -> indices, in order of first appearance.
        let mut groups: Vec<((u16, u16), Vec<u32>)> = Vec::new();
        for t in 0..triangles.len() {
            let id = parts.map_or((0, NO_MATERIAL), |p| {
                (p.face_mesh()[t], p.face_material()[t])
            });
            let k = match groups.iter().position(|g| g.0 == id) {
                Some(k) => k,
                None => {
                    groups.push((id, Vec::new()));
                    groups.len() - 1
                }
            };
            groups[k].1.extend_from_slice(&corners[3 * t..3 * t + 3]);
        }
        let mut meshes: Vec<Value> = Vec::new();
        let mut mesh_of = vec![None; names.len()];
        for ((mesh, material), indices) in groups {
            let bytes = indices.iter().flat_map(|i| i.to_le_bytes()).collect();
            let index = self.accessor(
                bytes,
                UNSIGNED_INT,
                indices.len(),
                "SCALAR",
                Some(ELEMENT_ARRAY_BUFFER),
                None,
            );
            let mut primitive = json!({"attributes": attributes, "indices": index, "mode": 4});
            if material != NO_MATERIAL {
                primitive["material"] = json!(material);
            }
            let k = *mesh_of[mesh as usize].get_or_insert_with(|| {
                let name = names[mesh as usize].clone();
                meshes.push(json!({"name": if name.is_empty() { format!("mesh {mesh}") } else { name }, "primitives": []}));
                meshes.len() - 1
            });
            meshes[k]["primitives"]
                .as_array_mut()
                .expect("an array")
                .push(primitive);
        }
        meshes
    }

    /// The asset's materials, textures, samplers and images (embedded in the buffer, or
    /// by their relative paths), and the extensions they use.
    fn materials(&mut self, asset: &Asset) {
        let Some(doc) = asset
            .materials()
            .and_then(|m| serde_json::from_str::<Value>(m).ok())
        else {
            return;
        };
        let mut images = Vec::new();
        for (i, image) in asset.images().iter().enumerate() {
            let mut entry = match image.data() {
                ImageData::Embedded(bytes) => {
                    let view = self.view(bytes.clone());
                    json!({"bufferView": view, "mimeType": image.mime()})
                }
                ImageData::External(uri) => json!({"uri": uri}),
            };
            let name = doc["images"][i]["name"].as_str().unwrap_or(image.name());
            if !name.is_empty() {
                entry["name"] = json!(name);
            }
            images.push(entry);
        }
        for key in ["materials", "textures", "samplers"] {
            if let Some(a) = doc[key].as_array().filter(|a| !a.is_empty()) {
                self.json[key] = json!(a);
            }
        }
        if !images.is_empty() {
            self.json["images"] = json!(images);
        }
        if let Some(used) = doc["extensionsUsed"].as_array().filter(|a| !a.is_empty()) {
            self.json["extensionsUsed"] = json!(used);
        }
    }

    /// The finished file.
    fn pack(mut self, packing: Packing) -> Vec<u8> {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        self.json["bufferViews"] = json!(self.views);
        self.json["accessors"] = json!(self.accessors);
        match packing {
            Packing::Gltf => {
                self.json["buffers"] = json!([{"byteLength": self.bin.len(),
                    "uri": format!("data:application/octet-stream;base64,{}", base64_encode(&self.bin))}]);
                serde_json::to_vec_pretty(&self.json).expect("JSON of plain values")
            }
            Packing::Glb => {
                self.json["buffers"] = json!([{"byteLength": self.bin.len()}]);
                let text = serde_json::to_vec(&self.json).expect("JSON of plain values");
                write_glb(&text, &self.bin)
            }
        }
    }
}
