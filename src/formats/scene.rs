//! Meshes of a scene (Alembic, USD, glTF): which to read, polygons fanned into triangles,
//! several merged into one asset ([`LoadedCache`]).

use std::path::Path;

use super::*;
use crate::animation::{Cache, Mesh, Timing};

/// A cache read from a file, with what the reader noticed.
#[derive(Clone, Debug)]
pub struct LoadedCache {
    /// The frames.
    pub cache: Cache,
    /// For an OBJ sequence, the first frame as a mesh (its faces are the topology).
    pub first_mesh: Option<Mesh>,
    /// Things worth telling the user (gaps, an MDD rest block), not errors.
    pub notes: Vec<ReadNote>,
    /// The up axis the file declares, if its format has one.
    pub up: Option<UpAxis>,
    /// Tracks, meshes, attributes, materials and images, from formats that carry them.
    pub asset: crate::player::Asset,
    /// The skin a glTF file's meshes use, when they use one.
    pub skin: Option<gltf::SkinSummary>,
}

/// A mesh a scene file (Alembic, USD, glTF) offers, for [`choose_mesh`].
pub(crate) struct SceneMesh {
    /// How messages name it (its path in the file).
    pub label: String,
    /// Other names `--object` may give for it (its plain name).
    pub aliases: Vec<String>,
    /// Its vertex count.
    pub vertices: u64,
}

/// The mesh `object` names (its label or an alias), else the one with the most vertices, and a
/// note listing the others when there are several. `meshes` must not be empty.
pub(crate) fn choose_mesh(
    path: &Path,
    format: &'static str,
    meshes: &[SceneMesh],
    object: Option<&str>,
) -> Result<(usize, Vec<ReadNote>), FormatError> {
    let list = || {
        meshes
            .iter()
            .map(|m| format!("{} ({} vertices)", m.label, m.vertices))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let chosen = match object {
        Some(name) => meshes
            .iter()
            .position(|m| {
                m.label == name
                    || m.label.trim_start_matches('/') == name
                    || m.aliases.iter().any(|a| a == name)
            })
            .ok_or_else(|| {
                invalid(
                    path,
                    Problem::Unsupported {
                        format,
                        detail: format!("no mesh named {name:?}; the file has {}", list()),
                    },
                )
            })?,
        None => (0..meshes.len())
            .max_by_key(|&i| meshes[i].vertices)
            .ok_or_else(|| {
                invalid(
                    path,
                    Problem::Unsupported {
                        format,
                        detail: "no mesh".into(),
                    },
                )
            })?,
    };
    let mut notes = Vec::new();
    if meshes.len() > 1 {
        notes.push(ReadNote::with_hint(
            format!(
                "{}: read {} ({} vertices){}; its meshes: {}",
                path.display(),
                meshes[chosen].label,
                meshes[chosen].vertices,
                if object.is_none() {
                    ", the largest"
                } else {
                    ""
                },
                list()
            ),
            Hint::PicksOne(ReadOption::Object),
        ));
    }
    Ok((chosen, notes))
}

/// The triangles of polygons stored as corner counts and one list of vertex indices (Alembic,
/// USD): each polygon's corners reversed when `reverse` (a clockwise writer), then fanned from
/// its first corner, as an OBJ of that polygon would be. Polygons of fewer than 3 corners give
/// none. The error says what is wrong (the caller names the file and the mesh).
pub(crate) fn fan_polygons(
    counts: impl IntoIterator<Item = i64>,
    indices: &[i64],
    vertices: u64,
    reverse: bool,
) -> Result<Vec<[u32; 3]>, String> {
    let mut triangles = Vec::new();
    let mut at = 0usize;
    for c in counts {
        let c = usize::try_from(c).map_err(|_| format!("a face with {c} corners"))?;
        let face = at
            .checked_add(c)
            .and_then(|end| indices.get(at..end))
            .ok_or("face counts add up to more than the face indices")?;
        at += c;
        let mut face: Vec<u32> = face
            .iter()
            .map(|&i| {
                u32::try_from(i)
                    .ok()
                    .filter(|&i| (i as u64) < vertices)
                    .ok_or_else(|| format!("face index {i} outside its {vertices} vertices"))
            })
            .collect::<Result<_, _>>()?;
        if reverse {
            face.reverse();
        }
        for k in 1..c.saturating_sub(1) {
            triangles.push([face[0], face[k], face[k + 1]]);
        }
    }
    Ok(triangles)
}

/// Asset data (attributes, face ids, materials) of `path` that does not hold together.
pub(crate) fn malformed_asset(path: &Path, format: &'static str, detail: String) -> FormatError {
    invalid(path, Problem::Malformed { format, detail })
}

/// The notes of a scene file read as the meshes that move (`moving`, by path) with the still
/// ones left out (`still`).
pub(crate) fn moving_meshes_notes(
    path: &Path,
    moving: &[String],
    still: &[String],
) -> Vec<ReadNote> {
    let mut notes = vec![ReadNote::with_hint(
        format!(
            "{}: read {} meshes that move as one asset: {}",
            path.display(),
            moving.len(),
            moving.join(", ")
        ),
        Hint::PicksOne(ReadOption::Object),
    )];
    if !still.is_empty() {
        notes.push(ReadNote::new(format!(
            "{}: left out {} that no sample moves: {}",
            path.display(),
            if still.len() == 1 { "a mesh" } else { "meshes" },
            still.join(", ")
        )));
    }
    notes
}

/// For every triangle of [`fan_polygons`]`(counts, .., reverse)`, its polygon and the
/// positions of its three corners in the file's face-varying order (the order of the face
/// indices): what face-varying data (UVs, normals) and per-face data index.
pub(crate) fn fan_corners(counts: &[i64], reverse: bool) -> Vec<(usize, [usize; 3])> {
    let mut out = Vec::new();
    let mut at = 0usize;
    for (face, &c) in counts.iter().enumerate() {
        let c = c.max(0) as usize;
        let corner = |k: usize| if reverse { at + c - 1 - k } else { at + k };
        for k in 1..c.saturating_sub(1) {
            out.push((face, [corner(0), corner(k), corner(k + 1)]));
        }
        at += c;
    }
    out
}

/// A face-varying attribute of a scene mesh as read: kind, name, components, values and the
/// value of each of the file's corners (in face-index order).
pub(crate) type SceneAttribute = (
    crate::player::AttributeKind,
    String,
    usize,
    Vec<f32>,
    Vec<u32>,
);

/// The asset of one mesh of a scene file (Alembic, USD): its face-varying attributes at the
/// triangles' corners (`corners` from [`fan_corners`]) and, when `materials` is not empty,
/// the mesh with each triangle's material (`polygon_material`, per polygon: an index into
/// `materials` or `NO_MATERIAL`), the materials document naming them.
pub(crate) fn scene_asset(
    path: &Path,
    mesh: &str,
    attributes: Vec<SceneAttribute>,
    materials: &[String],
    polygon_material: &[u16],
    corners: &[(usize, [usize; 3])],
    frames: usize,
) -> Result<crate::player::Asset, FormatError> {
    use crate::player::{Asset, Attribute, Parts};
    let bad = |detail: String| malformed_asset(path, "scene", format!("mesh {mesh}: {detail}"));
    let mut out = Vec::new();
    for (kind, name, components, values, per_corner) in attributes {
        let at = |k: usize| {
            per_corner
                .get(k)
                .copied()
                .ok_or_else(|| bad(format!("{name} has {} corners", per_corner.len())))
        };
        let indices = corners
            .iter()
            .flat_map(|(_, c)| c.map(at))
            .collect::<Result<Vec<u32>, _>>()?;
        let a = Attribute::new(kind, name, components, values, indices)
            .map_err(|e| bad(e.to_string()))?;
        out.push(a);
    }
    let (parts, document) = if materials.is_empty() {
        (None, None)
    } else {
        let face_material = corners
            .iter()
            .map(|(p, _)| {
                polygon_material
                    .get(*p)
                    .copied()
                    .unwrap_or(crate::player::asset::NO_MATERIAL)
            })
            .collect();
        let parts = Parts::new(
            vec![mesh.chars().take(64).collect()],
            materials.len(),
            vec![0; corners.len()],
            face_material,
        )
        .map_err(|e| bad(e.to_string()))?;
        let list: Vec<serde_json::Value> = materials
            .iter()
            .map(|m| serde_json::json!({"name": m}))
            .collect();
        let doc =
            serde_json::json!({"materials": list, "textures": [], "samplers": [], "images": []});
        (Some(parts), Some(doc.to_string()))
    };
    Asset::new(
        Vec::new(),
        parts,
        out,
        document,
        Vec::new(),
        frames,
        corners.len(),
    )
    .map_err(|e| bad(e.to_string()))
}

/// One mesh of a scene file as read: its name, its frames (frame-major, `vertices` a frame),
/// its triangles and its asset (attributes, materials; no tracks).
pub(crate) struct ScenePart {
    pub name: String,
    pub vertices: usize,
    pub positions: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
    pub asset: crate::player::Asset,
}

/// Several meshes of one scene as one asset (a part named by the first): their vertices one
/// mesh after the other, every frame; their triangles; each face's mesh; attributes of the
/// same name joined (a mesh without one gets a zero value); materials joined by name. One
/// mesh comes back as it is.
pub(crate) fn merge_parts(
    path: &Path,
    mut parts: Vec<ScenePart>,
    frames: usize,
) -> Result<ScenePart, FormatError> {
    use crate::player::asset::NO_MATERIAL;
    use crate::player::{Asset, Attribute, Parts};
    if parts.len() == 1 {
        return Ok(parts.pop().expect("one part"));
    }
    let bad = |e: crate::player::CodingError| malformed_asset(path, "scene", e.to_string());
    let n: usize = parts.iter().map(|p| p.vertices).sum();
    let mut positions = Vec::with_capacity(n * frames);
    for f in 0..frames {
        for p in &parts {
            positions.extend_from_slice(&p.positions[f * p.vertices..(f + 1) * p.vertices]);
        }
    }
    let (mut triangles, mut face_mesh, mut face_material) = (Vec::new(), Vec::new(), Vec::new());
    let mut materials: Vec<String> = Vec::new();
    let mut offset = 0u32;
    for (k, p) in parts.iter().enumerate() {
        triangles.extend(p.triangles.iter().map(|t| t.map(|v| v + offset)));
        offset += p.vertices as u32;
        face_mesh.extend(std::iter::repeat_n(k as u16, p.triangles.len()));
        let names: Vec<String> = p
            .asset
            .materials()
            .and_then(|m| serde_json::from_str::<serde_json::Value>(m).ok())
            .and_then(|m| m["materials"].as_array().cloned())
            .unwrap_or_default()
            .iter()
            .map(|m| m["name"].as_str().unwrap_or("").to_string())
            .collect();
        let ids: Vec<u16> = names
            .into_iter()
            .map(|name| match materials.iter().position(|m| *m == name) {
                Some(i) => i as u16,
                None => {
                    materials.push(name);
                    (materials.len() - 1) as u16
                }
            })
            .collect();
        match p.asset.parts() {
            Some(own) => face_material.extend(
                own.face_material()
                    .iter()
                    .map(|&m| ids.get(m as usize).copied().unwrap_or(NO_MATERIAL)),
            ),
            None => face_material.extend(std::iter::repeat_n(NO_MATERIAL, p.triangles.len())),
        }
    }
    // Attributes by (kind, name, components), in order of first appearance.
    let mut keys: Vec<(crate::player::AttributeKind, String, usize)> = Vec::new();
    for p in &parts {
        for a in p.asset.attributes() {
            let key = (a.kind(), a.name().to_string(), a.components());
            if !keys.contains(&key) {
                keys.push(key);
            }
        }
    }
    let mut attributes = Vec::new();
    for (kind, name, components) in keys {
        let (mut values, mut corners) = (Vec::new(), Vec::new());
        for p in &parts {
            let base = (values.len() / components) as u32;
            match p
                .asset
                .attributes()
                .iter()
                .find(|a| a.kind() == kind && a.name() == name && a.components() == components)
            {
                Some(a) => {
                    values.extend_from_slice(a.values());
                    corners.extend(a.corners().iter().map(|&c| c + base));
                }
                None => {
                    values.extend(std::iter::repeat_n(0.0, components));
                    corners.extend(std::iter::repeat_n(base, 3 * p.triangles.len()));
                }
            }
        }
        attributes.push(Attribute::new(kind, name, components, values, corners).map_err(bad)?);
    }
    let name = parts[0].name.clone();
    let names = parts
        .iter()
        .map(|p| p.name.chars().take(64).collect())
        .collect();
    let parts = Parts::new(names, materials.len(), face_mesh, face_material).map_err(bad)?;
    let document = (!materials.is_empty()).then(|| {
        let list: Vec<serde_json::Value> = materials
            .iter()
            .map(|m| serde_json::json!({"name": m}))
            .collect();
        serde_json::json!({"materials": list, "textures": [], "samplers": [], "images": []})
            .to_string()
    });
    let asset = Asset::new(
        Vec::new(),
        Some(parts),
        attributes,
        document,
        Vec::new(),
        frames,
        triangles.len(),
    )
    .map_err(bad)?;
    Ok(ScenePart {
        name,
        vertices: n,
        positions,
        triangles,
        asset,
    })
}

impl LoadedCache {
    /// What a scene reader returns for the meshes `parts` it read at the same `timing`: one
    /// asset of them all ([`merge_parts`]), through [`LoadedCache::scene`].
    pub(crate) fn of_parts(
        path: &Path,
        parts: Vec<ScenePart>,
        timing: Timing,
        notes: Vec<ReadNote>,
        up: UpAxis,
    ) -> Result<LoadedCache, FormatError> {
        let frames = parts
            .first()
            .map_or(0, |p| p.positions.len() / p.vertices.max(1));
        let merged = merge_parts(path, parts, frames)?;
        let cache = Cache {
            vertices: merged.vertices,
            positions: merged.positions,
            timing,
        };
        let mut loaded = LoadedCache::scene(path, cache, merged.triangles, notes, up)?;
        loaded.asset = merged.asset;
        Ok(loaded)
    }

    /// What a scene reader returns: `cache` checked for non-finite coordinates, its first frame
    /// with `triangles` as the rest mesh.
    pub(crate) fn scene(
        path: &Path,
        cache: Cache,
        triangles: Vec<[u32; 3]>,
        notes: Vec<ReadNote>,
        up: UpAxis,
    ) -> Result<LoadedCache, FormatError> {
        check_finite(path, &cache)?;
        Ok(LoadedCache {
            first_mesh: Some(Mesh {
                positions: cache.frame(0).to_vec(),
                triangles,
            }),
            cache,
            notes,
            up: Some(up),
            asset: Default::default(),
            skin: None,
        })
    }
}
