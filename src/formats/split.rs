//! The asset taken apart again for the scene writers (Alembic and USD out): one mesh per mesh
//! the file names (the inverse of `scene.rs`'s merge), each with its own points, triangles,
//! face-varying attributes and per-material face lists, and the materials document read as
//! what a preview surface needs.
//!
//! A mesh's points are the vertices its triangles use, in the file's order; a vertex no
//! triangle uses stays with the mesh of the vertex before it (mesh 0 at the start), so no
//! vertex is lost. Triangles keep the file's counter-clockwise order; a writer turns them into
//! its format's winding.

use crate::player::asset::NO_MATERIAL;
use crate::player::{Asset, AttributeKind, ImageData};

/// One mesh to write.
pub(crate) struct OutMesh {
    /// Its name (the file's, or `mesh` for a file that names none).
    pub name: String,
    /// The file's vertex index of each of its points.
    pub points: Vec<u32>,
    /// Its triangles, indexing `points`.
    pub triangles: Vec<[u32; 3]>,
    /// Its attributes, corner `3 t + c` of its triangle `t`.
    pub attributes: Vec<OutAttribute>,
    /// Each material used and the mesh's triangles (indices into `triangles`) that use it.
    pub material_faces: Vec<(usize, Vec<u32>)>,
}

impl OutScene {
    /// Turns the normals from `from` up to `to` up, as the frames are turned.
    pub(crate) fn turn(&mut self, from: crate::UpAxis, to: crate::UpAxis) {
        for a in self.meshes.iter_mut().flat_map(|m| m.attributes.iter_mut()) {
            if a.kind == AttributeKind::Normal {
                for n in a.values.chunks_exact_mut(3) {
                    let t = from.rotate(to, [n[0], n[1], n[2]]);
                    n.copy_from_slice(&t);
                }
            }
        }
    }
}

/// A face-varying attribute of one mesh: distinct values and each corner's value.
pub(crate) struct OutAttribute {
    /// Texture coordinates are [`AttributeKind::TexCoordUp`] here, whichever way the file
    /// keeps them.
    pub kind: AttributeKind,
    pub name: String,
    pub components: usize,
    pub values: Vec<f32>,
    pub corners: Vec<u32>,
}

/// A material as a preview surface reads it.
pub(crate) struct OutMaterial {
    pub name: String,
    /// Linear RGBA.
    pub base_color: [f32; 4],
    pub metallic: f32,
    pub roughness: f32,
    /// The image of the base colour texture, by index into the file's images.
    pub base_color_image: Option<usize>,
}

/// The scene to write: meshes, materials, and the images' file names and bytes.
pub(crate) struct OutScene {
    pub meshes: Vec<OutMesh>,
    pub materials: Vec<OutMaterial>,
    /// Each image's file name (unique, with its type's extension) and bytes (none for an
    /// image the file keeps by a path: its path is the name).
    pub images: Vec<(String, Option<Vec<u8>>)>,
}

impl OutScene {
    /// Takes `vertices` points and `triangles` with `asset` apart.
    pub(crate) fn new(vertices: usize, triangles: &[[u32; 3]], asset: &Asset) -> OutScene {
        let (names, face_mesh, face_material) = match asset.parts() {
            Some(p) => (
                p.names().to_vec(),
                p.face_mesh().to_vec(),
                p.face_material().to_vec(),
            ),
            None => (
                vec!["mesh".to_string()],
                vec![0; triangles.len()],
                vec![NO_MATERIAL; triangles.len()],
            ),
        };
        let home = vertex_homes(vertices, triangles, &face_mesh);
        // Each mesh's vertices and triangles, in one pass over each.
        let mut points = vec![Vec::new(); names.len()];
        for (v, &h) in home.iter().enumerate() {
            points[h as usize].push(v as u32);
        }
        let mut faces = vec![Vec::new(); names.len()];
        for (t, &m) in face_mesh.iter().enumerate() {
            faces[m as usize].push(t);
        }
        let meshes = names
            .iter()
            .zip(points)
            .zip(&faces)
            .map(|((name, points), faces)| {
                out_mesh(name, points, faces, triangles, &face_material, asset)
            })
            .filter(|mesh| !mesh.points.is_empty())
            .collect();
        OutScene {
            meshes: unique_names(meshes),
            materials: materials_of(asset),
            images: image_files(asset),
        }
    }
}

/// Each vertex's mesh: that of the first triangle using it, else that of the vertex before.
fn vertex_homes(vertices: usize, triangles: &[[u32; 3]], face_mesh: &[u16]) -> Vec<u16> {
    let mut home = vec![u16::MAX; vertices];
    for (t, tri) in triangles.iter().enumerate() {
        for &v in tri {
            if home[v as usize] == u16::MAX {
                home[v as usize] = face_mesh[t];
            }
        }
    }
    let mut last = 0;
    for h in &mut home {
        if *h == u16::MAX {
            *h = last;
        }
        last = *h;
    }
    home
}

/// The mesh of triangles `faces`, whose own vertices are `points` (sorted): its points are
/// those and any other vertex its triangles use (a vertex two meshes share).
fn out_mesh(
    name: &str,
    mut points: Vec<u32>,
    faces: &[usize],
    triangles: &[[u32; 3]],
    face_material: &[u16],
    asset: &Asset,
) -> OutMesh {
    points.extend(faces.iter().flat_map(|&t| triangles[t]));
    points.sort_unstable();
    points.dedup();
    let local = |v: u32| points.binary_search(&v).expect("a point of the mesh") as u32;
    let mesh_triangles = faces.iter().map(|&t| triangles[t].map(local)).collect();
    let attributes = asset
        .attributes()
        .iter()
        .map(|a| {
            let corners = faces
                .iter()
                .flat_map(|&t| (0..3).map(move |c| 3 * t + c))
                .map(|k| a.corners()[k])
                .collect();
            // Texture coordinates go out V up, as Alembic and USD keep them.
            let (kind, values) = match a.texcoords(false) {
                Some(uv) => (AttributeKind::TexCoordUp, uv.into_owned()),
                None => (a.kind(), a.values().to_vec()),
            };
            OutAttribute {
                kind,
                name: a.name().to_string(),
                components: a.components(),
                values,
                corners,
            }
        })
        .collect();
    let mut material_faces: Vec<(usize, Vec<u32>)> = Vec::new();
    for (i, &t) in faces.iter().enumerate() {
        let id = face_material[t];
        if id == NO_MATERIAL {
            continue;
        }
        match material_faces.iter_mut().find(|(k, _)| *k == id as usize) {
            Some((_, list)) => list.push(i as u32),
            None => material_faces.push((id as usize, vec![i as u32])),
        }
    }
    material_faces.sort_by_key(|(k, _)| *k);
    OutMesh {
        name: name.to_string(),
        points,
        triangles: mesh_triangles,
        attributes,
        material_faces,
    }
}

/// `base`, or the first of `base_2`, `base_3`, ... that `taken` does not hold.
pub(crate) fn unique_name(base: &str, taken: impl Fn(&str) -> bool) -> String {
    let mut name = base.to_string();
    let mut k = 2;
    while taken(&name) {
        name = format!("{base}_{k}");
        k += 1;
    }
    name
}

/// Meshes with the same name get `_2`, `_3`, ... (writers address meshes by name).
fn unique_names(mut meshes: Vec<OutMesh>) -> Vec<OutMesh> {
    let mut seen: Vec<String> = Vec::new();
    for mesh in &mut meshes {
        let base = if mesh.name.is_empty() {
            "mesh"
        } else {
            &mesh.name
        };
        let name = unique_name(base, |n| seen.iter().any(|s| s == n));
        seen.push(name.clone());
        mesh.name = name;
    }
    meshes
}

/// The materials document's materials as preview surfaces (glTF's defaults where a field is
/// absent: white, metallic 1, roughness 1).
fn materials_of(asset: &Asset) -> Vec<OutMaterial> {
    let Some(doc) = asset
        .materials()
        .and_then(|m| serde_json::from_str::<serde_json::Value>(m).ok())
    else {
        return Vec::new();
    };
    let empty = Vec::new();
    let list = doc["materials"].as_array().unwrap_or(&empty);
    let textures = doc["textures"].as_array().unwrap_or(&empty);
    let number = |v: &serde_json::Value, default: f32| v.as_f64().map_or(default, |x| x as f32);
    list.iter()
        .enumerate()
        .map(|(i, m)| {
            let pbr = &m["pbrMetallicRoughness"];
            let mut base_color = [1.0f32; 4];
            if let Some(c) = pbr["baseColorFactor"].as_array() {
                for (k, x) in c.iter().take(4).enumerate() {
                    base_color[k] = number(x, 1.0);
                }
            }
            let base_color_image = pbr["baseColorTexture"]["index"]
                .as_u64()
                .and_then(|t| textures.get(t as usize))
                .and_then(|t| t["source"].as_u64())
                .map(|s| s as usize)
                .filter(|&s| s < asset.images().len());
            OutMaterial {
                name: m["name"]
                    .as_str()
                    .map_or_else(|| format!("material_{i}"), str::to_string),
                base_color,
                metallic: number(&pbr["metallicFactor"], 1.0),
                roughness: number(&pbr["roughnessFactor"], 1.0),
                base_color_image,
            }
        })
        .collect()
}

/// A file name for every image: its own name (made safe), or `image_i`, with the media
/// type's extension; unique.
fn image_files(asset: &Asset) -> Vec<(String, Option<Vec<u8>>)> {
    let mut out: Vec<(String, Option<Vec<u8>>)> = Vec::new();
    for (i, image) in asset.images().iter().enumerate() {
        match image.data() {
            ImageData::External(uri) => out.push((uri.clone(), None)),
            ImageData::Embedded(bytes) => {
                let ext = match image.mime() {
                    "image/jpeg" => "jpg",
                    "image/webp" => "webp",
                    "image/ktx2" => "ktx2",
                    _ => "png",
                };
                let stem: String = std::path::Path::new(image.name())
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default()
                    .chars()
                    .map(|c| {
                        if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                            c
                        } else {
                            '_'
                        }
                    })
                    .collect();
                let stem = if stem.is_empty() {
                    format!("image_{i}")
                } else {
                    stem
                };
                let stem = unique_name(&stem, |s| {
                    out.iter().any(|(n, _)| *n == format!("{s}.{ext}"))
                });
                out.push((format!("{stem}.{ext}"), Some(bytes.clone())));
            }
        }
    }
    out
}

/// `name` as an identifier (USD prim names): letters, digits and `_`, not starting with a
/// digit.
pub(crate) fn identifier(name: &str) -> String {
    let mut s: String = name
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    if s.is_empty() || s.starts_with(|c: char| c.is_ascii_digit()) {
        s.insert(0, '_');
    }
    s
}

/// The bounding box of `points` of `frame`: min xyz, max xyz.
pub(crate) fn bounds(frame: &[[f32; 3]], points: &[u32]) -> [f64; 6] {
    let mut b = [f64::MAX, f64::MAX, f64::MAX, f64::MIN, f64::MIN, f64::MIN];
    for &v in points {
        let p = frame[v as usize];
        for a in 0..3 {
            b[a] = b[a].min(p[a] as f64);
            b[a + 3] = b[a + 3].max(p[a] as f64);
        }
    }
    b
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::player::{Attribute, Parts};

    #[test]
    fn two_meshes_come_apart_with_their_corners_and_materials() {
        // Mesh a: triangles 0 and 2 over vertices 0..4; mesh b: triangle 1 over 4..7; vertex 7
        // is used by none and stays with b.
        let triangles = [[0, 1, 2], [4, 5, 6], [0, 2, 3]];
        let parts = Parts::new(
            vec!["a".into(), "b".into()],
            2,
            vec![0, 1, 0],
            vec![1, 0, NO_MATERIAL],
        )
        .unwrap();
        let uv = Attribute::new(
            AttributeKind::TexCoord,
            "uv",
            2,
            (0..18).map(|x| x as f32).collect(),
            (0..9).collect(),
        )
        .unwrap();
        let asset = Asset::new(Vec::new(), Some(parts), vec![uv], None, Vec::new(), 1, 3).unwrap();
        let s = OutScene::new(8, &triangles, &asset);
        assert_eq!(s.meshes.len(), 2);
        let (a, b) = (&s.meshes[0], &s.meshes[1]);
        assert_eq!(a.points, [0, 1, 2, 3]);
        assert_eq!(a.triangles, [[0, 1, 2], [0, 2, 3]]);
        assert_eq!(a.attributes[0].corners, [0, 1, 2, 6, 7, 8]);
        assert_eq!(a.material_faces, [(1, vec![0])]);
        assert_eq!(b.points, [4, 5, 6, 7]);
        assert_eq!(b.triangles, [[0, 1, 2]]);
        assert_eq!(b.attributes[0].corners, [3, 4, 5]);
        assert_eq!(b.material_faces, [(0, vec![0])]);
    }

    #[test]
    fn identifiers_are_usd_names() {
        assert_eq!(identifier("Fox mesh.001"), "Fox_mesh_001");
        assert_eq!(identifier("3d"), "_3d");
        assert_eq!(identifier(""), "_");
    }
}
