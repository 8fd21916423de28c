//! Loading: a cache or a whole [`Animation`] from an [`Input`], oriented as asked
//! ([`ReadOptions::up`]), with its rest mesh, in memory or mapped.

use std::path::{Path, PathBuf};

use super::*;
use crate::animation::{Animation, AnimationError, Cache, Mesh};

/// Reads a PC2, MDD, Alembic, glTF or USD file or an OBJ sequence by its name (see
/// [`CacheKind::of`]), with `options`' axis changes applied.
pub fn read_cache(path: &Path, options: &ReadOptions) -> Result<LoadedCache, FormatError> {
    let loaded = read_cache_as_stored(path, options)?;
    Ok(oriented(loaded, path, options))
}

/// `loaded` with `options`' axis changes applied to its frames and its first mesh.
fn oriented(mut loaded: LoadedCache, path: &Path, options: &ReadOptions) -> LoadedCache {
    let orientation = Orientation::of(&mut loaded, path, options);
    orientation.apply(&mut loaded.cache.positions);
    if let Some(m) = &mut loaded.first_mesh {
        orientation.apply(&mut m.positions);
    }
    loaded
}

/// [`ReadOptions::animation`] is for glTF files only.
fn check_animation_option(
    path: &Path,
    kind: &CacheKind,
    options: &ReadOptions,
) -> Result<(), FormatError> {
    if options.animation.is_some() && *kind != CacheKind::Gltf {
        return Err(invalid(
            path,
            Problem::OptionNotApplicable {
                option: ReadOption::Animation,
                detail: "picks an animation of a glTF file".into(),
            },
        ));
    }
    Ok(())
}

/// [`ReadOptions::object`] is for files holding meshes (scenes) only.
fn check_object_option(
    path: &Path,
    has_mesh: bool,
    options: &ReadOptions,
) -> Result<(), FormatError> {
    if options.object.is_some() && !has_mesh {
        return Err(invalid(
            path,
            Problem::OptionNotApplicable {
                option: ReadOption::Object,
                detail: "picks a mesh in an Alembic, USD or glTF file; this file holds one".into(),
            },
        ));
    }
    Ok(())
}

/// Reads a PC2, MDD, Alembic, glTF or USD file held in memory, as [`read_cache`] reads one
/// on disk: `name`'s extension says the format, and messages name the file by it. Nothing
/// else is read: a glTF buffer in an external file is an error (a GLB, or a `.gltf` whose
/// buffers are `data:` URIs, is whole), and an external image stays a reference.
pub fn read_cache_bytes(
    name: &Path,
    bytes: Vec<u8>,
    options: &ReadOptions,
) -> Result<LoadedCache, FormatError> {
    let Some(kind) = CacheKind::of_file_name(name) else {
        return Err(invalid(
            name,
            Problem::UnknownFormat {
                hint: "bytes in memory are read by their name's extension: .pc2, .mdd, .abc, .gltf, .glb, .usd, .usda or .usdc",
            },
        ));
    };
    let loaded = read_stored(name, kind, Some(bytes), options)?;
    Ok(oriented(loaded, name, options))
}

fn read_cache_as_stored(path: &Path, options: &ReadOptions) -> Result<LoadedCache, FormatError> {
    read_stored(path, CacheKind::of(path)?, None, options)
}

/// Reads a cache of `kind` from `memory`, or from the file at `path` when `None`.
fn read_stored(
    path: &Path,
    kind: CacheKind,
    memory: Option<Vec<u8>>,
    options: &ReadOptions,
) -> Result<LoadedCache, FormatError> {
    check_animation_option(path, &kind, options)?;
    let source = || match memory {
        Some(bytes) => Ok(Source::Memory(std::io::Cursor::new(bytes))),
        None => Source::open(path),
    };
    let loaded = match kind {
        CacheKind::Pc2 => LoadedCache {
            cache: pc2::read_pc2_from(path, source()?)?,
            first_mesh: None,
            notes: Vec::new(),
            up: None,
            asset: Default::default(),
            skin: None,
        },
        CacheKind::Mdd => {
            let (cache, note) = mdd::read_mdd_from(path, source()?, options.mdd_rest_frame)?;
            LoadedCache {
                cache,
                first_mesh: None,
                notes: note.into_iter().collect(),
                up: None,
                asset: Default::default(),
                skin: None,
            }
        }
        CacheKind::ObjSequence => {
            let (cache, mesh, notes) = read_sequence(path)?;
            LoadedCache {
                cache,
                first_mesh: Some(mesh),
                notes,
                up: None,
                asset: Default::default(),
                skin: None,
            }
        }
        CacheKind::Alembic => {
            alembic::read_alembic_from(path, source()?, options.object.as_deref())?
        }
        CacheKind::Gltf => gltf::read_gltf_from(
            path,
            source()?,
            options.object.as_deref(),
            options.animation.as_deref(),
        )?,
        CacheKind::Usd => usd::read_usd_from(path, source()?, options.object.as_deref())?,
    };
    check_object_option(path, loaded.first_mesh.is_some(), options)?;
    Ok(loaded)
}

/// What [`ReadOptions::swap_yz`] and [`ReadOptions::up`] do to the positions of one input: worked out once from what the
/// frames file declares, then applied alike to its frames, its first mesh and a separate rest
/// mesh.
struct Orientation {
    swap_yz: bool,
    /// (from, to), when the up axis changes.
    turn: Option<(UpAxis, UpAxis)>,
}

impl Orientation {
    /// The orientation `options` ask of `loaded`; records the new up axis in it, or a note when
    /// [`ReadOptions::up`] asks for the axis the file already has.
    fn of(loaded: &mut LoadedCache, path: &Path, options: &ReadOptions) -> Orientation {
        Orientation::of_parts(&mut loaded.up, &mut loaded.notes, path, options)
    }

    /// [`Orientation::of`] for a file declaring `up`, noting in `notes`.
    fn of_parts(
        up: &mut Option<UpAxis>,
        notes: &mut Vec<ReadNote>,
        path: &Path,
        options: &ReadOptions,
    ) -> Orientation {
        let mut turn = None;
        if let Some(to) = options.up {
            let from = up.unwrap_or(to.other());
            if from == to {
                notes.push(ReadNote::with_hint(
                    format!("{}: already {to} up (as the file declares)", path.display()),
                    Hint::ChangesNothing(ReadOption::Up),
                ));
            } else {
                *up = Some(to);
                turn = Some((from, to));
            }
        }
        Orientation {
            swap_yz: options.swap_yz,
            turn,
        }
    }

    /// True when the positions stay as stored.
    fn is_identity(&self) -> bool {
        !self.swap_yz && self.turn.is_none()
    }

    fn apply(&self, positions: &mut [[f32; 3]]) {
        for v in positions {
            if self.swap_yz {
                v.swap(1, 2);
            }
            if let Some((from, to)) = self.turn {
                *v = from.rotate(to, *v);
            }
        }
    }
}

/// Writes a cache by the output's name (see [`CacheKind::of_output`]); OBJ sequences get
/// `triangles` as faces. Returns the files written.
pub fn write_cache(
    path: &Path,
    cache: &Cache,
    triangles: &[[u32; 3]],
) -> Result<Vec<PathBuf>, FormatError> {
    write_frames(
        CacheKind::of_output(path)?,
        path,
        cache,
        triangles,
        super::writer::Scene::bare(),
    )
}

/// Writes an animation by the output's name (see [`CacheKind::of_output`]): its frames, and
/// for Alembic and USD its asset (meshes, UV sets, materials) and up axis too. Returns the files written.
pub fn write_animation(
    path: &Path,
    animation: &crate::Animation,
) -> Result<Vec<PathBuf>, FormatError> {
    write_frames(
        CacheKind::of_output(path)?,
        path,
        &animation.to_cache(),
        animation.triangles(),
        super::writer::Scene {
            asset: Some(animation.asset()),
            up: animation.up_axis(),
        },
    )
}

/// Where an animation comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum Input {
    /// A clip folder: `mesh.obj` plus `frames.pc2`, `frames.mdd` or a `frames/` OBJ sequence.
    Clip(PathBuf),
    /// A frames file or sequence, with an optional rest mesh. Without one, the first frame is
    /// the rest pose (and, for an OBJ sequence, its faces the topology).
    Files {
        /// Rest mesh (OBJ).
        rest: Option<PathBuf>,
        /// PC2, MDD or OBJ sequence.
        frames: PathBuf,
    },
}

impl Input {
    /// A path given on the command line: a folder holding `mesh.obj` is a clip, anything else
    /// a frames file or sequence.
    pub fn from_path(path: &Path, rest: Option<&Path>) -> Input {
        if rest.is_none() && path.is_dir() && path.join("mesh.obj").is_file() {
            Input::Clip(path.to_path_buf())
        } else {
            Input::Files {
                rest: rest.map(Path::to_path_buf),
                frames: path.to_path_buf(),
            }
        }
    }

    /// The (rest, frames) files this input names.
    pub fn resolve(&self) -> Result<(Option<PathBuf>, PathBuf), FormatError> {
        match self {
            Input::Clip(dir) => {
                let mesh = dir.join("mesh.obj");
                let frames = ["frames.pc2", "frames.mdd", "frames"]
                    .iter()
                    .map(|f| dir.join(f))
                    .find(|p| p.exists())
                    .ok_or_else(|| invalid(dir, Problem::NoFrames))?;
                Ok((Some(mesh), frames))
            }
            Input::Files { rest, frames } => Ok((rest.clone(), frames.clone())),
        }
    }
}

/// An animation with what the readers noticed on the way.
#[derive(Clone, Debug)]
pub struct LoadedAnimation {
    animation: Animation,
    notes: Vec<ReadNote>,
    skin: Option<gltf::SkinSummary>,
}

impl LoadedAnimation {
    /// The animation.
    pub fn animation(&self) -> &Animation {
        &self.animation
    }

    /// The animation, kept.
    pub fn into_animation(self) -> Animation {
        self.animation
    }

    /// Notes for the user (not errors): defaults the reader took, what it left out.
    pub fn notes(&self) -> &[ReadNote] {
        &self.notes
    }

    /// The skin a glTF file's meshes use, when they use one (its joints are the handle count
    /// [`crate::pipeline::EncodeSettings::default`] takes for an animated asset).
    pub fn skin(&self) -> Option<&gltf::SkinSummary> {
        self.skin.as_ref()
    }
}

/// An animation made in memory: no notes, no skin.
impl From<Animation> for LoadedAnimation {
    fn from(animation: Animation) -> LoadedAnimation {
        LoadedAnimation {
            animation,
            notes: Vec::new(),
            skin: None,
        }
    }
}

/// Reads an animation (see [`Input`]).
pub fn load_animation(
    input: &Input,
    options: &ReadOptions,
) -> Result<LoadedAnimation, FormatError> {
    let (rest, frames) = input.resolve()?;
    let mut mapping_note = None;
    if let FrameStorage::Mapped { spool_dir } = &options.frames {
        let kind = CacheKind::of(&frames)?;
        if matches!(kind, CacheKind::Pc2 | CacheKind::Mdd) {
            return load_mapped(rest, &frames, kind, options, spool_dir);
        }
        mapping_note = Some(format!(
            "{}: only PC2 and MDD frames can be read through a map; these are read into memory \
             (convert them to PC2 first for a clip larger than memory)",
            frames.display()
        ));
    }
    let mut loaded = read_cache_as_stored(&frames, options)?;
    loaded.notes.extend(mapping_note.map(ReadNote::new));
    let orientation = Orientation::of(&mut loaded, &frames, options);
    let (mut mesh, rest_name, extras) = rest_mesh(
        rest.as_deref(),
        loaded.first_mesh,
        loaded.cache.frame(0),
        &frames,
    )?;
    // The rest mesh (from its own file, or the frames' first) and the frames, turned alike.
    orientation.apply(&mut mesh.positions);
    orientation.apply(&mut loaded.cache.positions);
    let mut asset = turn_normals(&frames, loaded.asset, &orientation)?;
    if asset.is_empty()
        && let Some(mut extras) = extras
    {
        if let Some((normals, _)) = &mut extras.normals {
            orientation.apply(normals);
        }
        asset = obj_asset(
            &rest_name,
            extras,
            loaded.cache.frames(),
            mesh.triangles.len(),
        )?;
    }
    let animation = Animation::new(mesh, loaded.cache)
        .and_then(|a| a.with_asset(asset))
        .map_err(|problem| inconsistent(rest_name, &frames, problem))?
        .with_up_axis(loaded.up.unwrap_or(UpAxis::Y));
    Ok(LoadedAnimation {
        animation,
        notes: loaded.notes,
        skin: loaded.skin,
    })
}

/// `asset` with its normals turned as the positions are ([`ReadOptions::up`],
/// [`ReadOptions::swap_yz`]).
fn turn_normals(
    path: &Path,
    asset: crate::player::Asset,
    orientation: &Orientation,
) -> Result<crate::player::Asset, FormatError> {
    use crate::player::{Asset, Attribute, AttributeKind};
    if orientation.is_identity()
        || !asset
            .attributes()
            .iter()
            .any(|a| a.kind() == AttributeKind::Normal)
    {
        return Ok(asset);
    }
    let bad = |e: crate::player::CodingError| malformed_asset(path, "scene", e.to_string());
    let mut attributes = Vec::new();
    for a in asset.attributes() {
        let mut values = a.values().to_vec();
        if a.kind() == AttributeKind::Normal {
            let mut normals: Vec<[f32; 3]> =
                values.chunks_exact(3).map(|v| [v[0], v[1], v[2]]).collect();
            orientation.apply(&mut normals);
            values = normals.into_iter().flatten().collect();
        }
        attributes.push(
            Attribute::new(
                a.kind(),
                a.name(),
                a.components(),
                values,
                a.corners().to_vec(),
            )
            .map_err(bad)?,
        );
    }
    let frames: usize = asset.tracks().iter().map(|t| t.frames()).sum();
    let triangles = asset
        .attributes()
        .first()
        .map_or(0, |a| a.corners().len() / 3);
    Asset::new(
        asset.tracks().to_vec(),
        asset.parts().cloned(),
        attributes,
        asset.materials().map(str::to_string),
        asset.images().to_vec(),
        frames,
        triangles,
    )
    .map_err(bad)
}

/// The rest mesh of an animation: from its own file, else the frames file's first mesh (a
/// scene's, an OBJ sequence's), else its first frame without faces; with the file that
/// messages about it name.
fn rest_mesh(
    rest: Option<&Path>,
    first_mesh: Option<Mesh>,
    first_frame: &[[f32; 3]],
    frames: &Path,
) -> Result<(Mesh, PathBuf, Option<obj::ObjExtras>), FormatError> {
    Ok(match (rest, first_mesh) {
        (Some(r), _) => {
            let (mesh, extras) = obj::read_obj_with_extras(r)?;
            (mesh, r.to_path_buf(), Some(extras))
        }
        (None, Some(first)) => (first, frames.to_path_buf(), None),
        (None, None) => (
            Mesh {
                positions: first_frame.to_vec(),
                triangles: Vec::new(),
            },
            frames.to_path_buf(),
            None,
        ),
    })
}

/// The asset of a rest OBJ: its UVs (`TEXCOORD_0`) and normals (`NORMAL`) per corner, and,
/// when it names materials, one mesh with each face's material; the materials document names
/// them and keeps the `mtllib` files as references (`extras.mtllib`). Empty when the file has
/// none of these.
fn obj_asset(
    path: &Path,
    extras: obj::ObjExtras,
    frames: usize,
    triangles: usize,
) -> Result<crate::player::Asset, FormatError> {
    use crate::player::{Asset, Attribute, AttributeKind, Parts};
    let bad = |e: crate::player::CodingError| malformed_asset(path, "OBJ", e.to_string());
    let mut attributes = Vec::new();
    if let Some((values, corners)) = extras.uv {
        let flat = values.into_iter().flatten().collect();
        attributes.push(
            Attribute::new(AttributeKind::TexCoord, "TEXCOORD_0", 2, flat, corners).map_err(bad)?,
        );
    }
    if let Some((values, corners)) = extras.normals {
        let flat = values.into_iter().flatten().collect();
        attributes
            .push(Attribute::new(AttributeKind::Normal, "NORMAL", 3, flat, corners).map_err(bad)?);
    }
    let named = !extras.materials.is_empty() || !extras.libraries.is_empty();
    let parts = (!extras.materials.is_empty())
        .then(|| {
            let name = path.file_stem().map_or_else(String::new, |s| {
                s.to_string_lossy().chars().take(64).collect()
            });
            Parts::new(
                vec![name],
                extras.materials.len(),
                vec![0; triangles],
                extras.face_material,
            )
        })
        .transpose()
        .map_err(bad)?;
    let materials = named.then(|| {
        let list: Vec<serde_json::Value> = extras
            .materials
            .iter()
            .map(|m| serde_json::json!({"name": m}))
            .collect();
        serde_json::json!({"materials": list, "textures": [], "samplers": [], "images": [],
            "extras": {"mtllib": extras.libraries}})
        .to_string()
    });
    Asset::new(
        Vec::new(),
        parts,
        attributes,
        materials,
        Vec::new(),
        frames,
        triangles,
    )
    .map_err(bad)
}

/// A rest mesh and frames that do not fit together.
fn inconsistent(rest: PathBuf, frames: &Path, problem: AnimationError) -> FormatError {
    FormatError::Inconsistent {
        rest,
        frames: frames.to_path_buf(),
        problem,
    }
}

/// [`load_animation`] for [`FrameStorage::Mapped`] and a PC2 or MDD file.
fn load_mapped(
    rest: Option<PathBuf>,
    frames_path: &Path,
    kind: CacheKind,
    options: &ReadOptions,
    spool_dir: &Path,
) -> Result<LoadedAnimation, FormatError> {
    check_animation_option(frames_path, &kind, options)?;
    check_object_option(frames_path, false, options)?;
    let (mut frames, n, timing, mut notes) = if kind == CacheKind::Mdd {
        let (frames, n, timing, note) =
            mdd::map_mdd(frames_path, options.mdd_rest_frame, spool_dir)?;
        (frames, n, timing, note.into_iter().collect())
    } else {
        let (frames, n, timing) = pc2::map_pc2(frames_path, spool_dir)?;
        (frames, n, timing, Vec::new())
    };
    // PC2 and MDD declare no axis: Y, unless `--up` turns them.
    let mut up = None;
    let orientation = Orientation::of_parts(&mut up, &mut notes, frames_path, options);
    let (mut mesh, rest_name, extras) =
        rest_mesh(rest.as_deref(), None, &frames.positions()[..n], frames_path)?;
    orientation.apply(&mut mesh.positions);
    let p = frames.positions().len() / n.max(1);
    let asset = match extras {
        Some(mut extras) => {
            if let Some((normals, _)) = &mut extras.normals {
                orientation.apply(normals);
            }
            obj_asset(&rest_name, extras, p, mesh.triangles.len())?
        }
        None => Default::default(),
    };
    if !orientation.is_identity() {
        if !frames.is_spool() {
            // The input is mapped read-only: turn a copy.
            let mut copy = spool(frames.positions().len(), spool_dir)?;
            if let Some(out) = copy.positions_mut() {
                out.copy_from_slice(frames.positions());
            }
            frames = copy;
        }
        if let Some(out) = frames.positions_mut() {
            orientation.apply(out);
        }
    }
    // The reader checked the frames to be finite (turning them keeps them so).
    let animation = Animation::mapped_finite(mesh, n, frames, timing)
        .and_then(|a| a.with_asset(asset))
        .map_err(|problem| inconsistent(rest_name, frames_path, problem))?
        .with_up_axis(up.unwrap_or(UpAxis::Y));
    Ok(LoadedAnimation {
        animation,
        notes,
        skin: None,
    })
}
