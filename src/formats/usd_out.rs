//! USD out: the stage `usd.rs` reads, as Pixar's `usd-core` and Blender's importer read it, in
//! the text form (`.usda`) or the binary crate form (`.usdc`, and `.usd` as USD itself
//! writes it), the same stage in both.
//!
//! The layer: `upAxis` (the file's: Y, or Z when it says so), `metersPerUnit` 1,
//! `timeCodesPerSecond` and `framesPerSecond` (the file's rate), `startTimeCode` and
//! `endTimeCode`; under `/root`, a `Mesh` per mesh with time-sampled `points` and `extent`,
//! `faceVertexCounts` / `faceVertexIndices` (triangles, right-handed), `primvars:st` and
//! further UV sets (faceVarying, indexed, V up), `normals` (faceVarying), the first colour as
//! `primvars:displayColor` (and `displayOpacity`), a `GeomSubset` per material bound to a
//! `UsdPreviewSurface` under `/root/_materials`, and base-colour textures written beside the
//! layer (in `NAME_textures/`).
//!
//! The stage is described once, as [`Prim`]s holding [`Property`]s; the text form is written
//! here and the crate form by `usd/crate_writer.rs`. Frame `p` is at time code
//! `start_frame + p * sample_rate` (uniform timing) or at its key time times the rate. Frames
//! stream: the text form spools each mesh's `points` samples to a file beside the output (text
//! lists a prim's samples inside the prim) and [`UsdWriter::finish`] writes the layer around
//! them; the crate form writes each sample's array into the layer as it comes and the specs at
//! the end. Text numbers are the shortest decimals that read back as the same f32.

use std::fmt::Write as _;
use std::io::Write;
use std::path::{Path, PathBuf};

use super::split::{OutMesh, OutScene, bounds, identifier, unique_name};
use super::usd::crate_writer::CrateWriter;
use super::writer::Partial;
use super::{FormatError, io_err};
use crate::animation::{Timing, UpAxis};
use crate::player::AttributeKind;

/// A value a property holds.
pub(crate) enum UsdValue {
    Token(String),
    /// A `string`.
    Text(String),
    Asset(String),
    Float(f32),
    /// A `float2`, `float3`, `float4` or `color3f`.
    Vector(Vec<f32>),
    /// An array of `width`-float items (`float[]`, `texCoord2f[]`, `normal3f[]`, ...).
    Array {
        width: usize,
        data: Vec<f32>,
    },
    Ints(Vec<i32>),
}

/// The time-sampled arrays, which the writers keep as frames come.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(crate) enum Sampled {
    /// Mesh `k`'s `points`.
    Points(usize),
    /// Mesh `k`'s `extent`.
    Extent(usize),
}

/// What a property holds.
pub(crate) enum Content {
    /// Nothing (a shader output).
    Empty,
    Value(UsdValue),
    /// A connection to the property at this path.
    Connection(String),
    Sampled(Sampled),
    /// A relationship to this path.
    Target(String),
}

/// An attribute (or, holding a [`Content::Target`], a relationship) of a prim.
pub(crate) struct Property {
    pub name: String,
    /// The USD value type name (`int[]`, `token`, ...).
    pub type_name: &'static str,
    pub uniform: bool,
    pub content: Content,
    /// A primvar's interpolation.
    pub interpolation: Option<&'static str>,
}

/// A prim, defined, of a schema type.
pub(crate) struct Prim {
    pub name: String,
    pub type_name: &'static str,
    /// Prepends `MaterialBindingAPI` to the prim's API schemas.
    pub binding_api: bool,
    pub properties: Vec<Property>,
    pub children: Vec<Prim>,
}

/// The layer's metadata.
pub(crate) struct LayerInfo {
    pub doc: String,
    pub up: UpAxis,
    pub fps: f64,
    pub start: f64,
    pub end: f64,
}

impl Property {
    fn new(name: &str, type_name: &'static str, content: Content) -> Property {
        Property {
            name: name.to_string(),
            type_name,
            uniform: false,
            content,
            interpolation: None,
        }
    }

    fn uniform(mut self) -> Property {
        self.uniform = true;
        self
    }

    fn face_varying(mut self) -> Property {
        self.interpolation = Some("faceVarying");
        self
    }
}

fn token(s: &str) -> Content {
    Content::Value(UsdValue::Token(s.to_string()))
}

fn ints(xs: impl IntoIterator<Item = u32>) -> Content {
    Content::Value(UsdValue::Ints(xs.into_iter().map(|x| x as i32).collect()))
}

fn floats(width: usize, data: Vec<f32>) -> Content {
    Content::Value(UsdValue::Array { width, data })
}

/// Appends a number as USD text: the shortest decimal that reads back as the same f32.
fn push_num(out: &mut String, x: f32) {
    if x.is_finite() {
        let _ = write!(out, "{x}");
    } else if x.is_nan() {
        out.push_str("nan");
    } else if x > 0.0 {
        out.push_str("inf");
    } else {
        out.push_str("-inf");
    }
}

fn num(x: f32) -> String {
    let mut s = String::new();
    push_num(&mut s, x);
    s
}

/// Appends `(x, y, ...)`.
fn push_tuple(out: &mut String, xs: &[f32]) {
    out.push('(');
    for (i, &x) in xs.iter().enumerate() {
        if i > 0 {
            out.push_str(", ");
        }
        push_num(out, x);
    }
    out.push(')');
}

fn tuple(xs: &[f32]) -> String {
    let mut s = String::new();
    push_tuple(&mut s, xs);
    s
}

/// `[(..), (..), ...]`: a list of tuples, written into one string.
fn tuple_list<T: AsRef<[f32]>>(items: impl IntoIterator<Item = T>) -> String {
    let mut s = String::from("[");
    for (i, item) in items.into_iter().enumerate() {
        if i > 0 {
            s.push_str(", ");
        }
        push_tuple(&mut s, item.as_ref());
    }
    s.push(']');
    s
}

fn int_list(xs: impl IntoIterator<Item = i64>) -> String {
    let parts: Vec<String> = xs.into_iter().map(|x| x.to_string()).collect();
    format!("[{}]", parts.join(", "))
}

/// A string as a USD quoted string.
fn quoted(s: &str) -> String {
    let mut out = String::from("\"");
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// The stage's `/root` prim for `scene`, its meshes named `names`; `textures` holds each
/// image's path from the layer.
pub(crate) fn root_prim(scene: &OutScene, names: &[String], textures: &[Option<String>]) -> Prim {
    let mut children: Vec<Prim> = scene
        .meshes
        .iter()
        .enumerate()
        .map(|(k, mesh)| mesh_prim(scene, k, mesh, &names[k]))
        .collect();
    let mut used: Vec<usize> = scene
        .meshes
        .iter()
        .flat_map(|m| m.material_faces.iter().map(|(k, _)| *k))
        .collect();
    used.sort_unstable();
    used.dedup();
    if !used.is_empty() {
        children.push(Prim {
            name: "_materials".into(),
            type_name: "Scope",
            binding_api: false,
            properties: Vec::new(),
            children: used
                .iter()
                .map(|&m| material_prim(scene, m, textures))
                .collect(),
        });
    }
    Prim {
        name: "root".into(),
        type_name: "Xform",
        binding_api: false,
        properties: Vec::new(),
        children,
    }
}

/// Mesh `k`: its faces, attributes, sampled points and extent, and a subset per material.
fn mesh_prim(scene: &OutScene, k: usize, mesh: &OutMesh, name: &str) -> Prim {
    let mut properties = vec![
        Property::new("extent", "float3[]", Content::Sampled(Sampled::Extent(k))),
        Property::new(
            "faceVertexCounts",
            "int[]",
            ints(std::iter::repeat_n(3, mesh.triangles.len())),
        ),
        Property::new(
            "faceVertexIndices",
            "int[]",
            ints(mesh.triangles.iter().flatten().copied()),
        ),
    ];
    properties.extend(attribute_properties(mesh));
    properties.push(Property::new(
        "points",
        "point3f[]",
        Content::Sampled(Sampled::Points(k)),
    ));
    properties.push(Property::new("subdivisionScheme", "token", token("none")).uniform());
    if !mesh.material_faces.is_empty() {
        properties.push(
            Property::new(
                "subsetFamily:materialBind:familyType",
                "token",
                token("nonOverlapping"),
            )
            .uniform(),
        );
    }
    let children = mesh
        .material_faces
        .iter()
        .map(|(m, faces)| {
            let material = material_name(scene, *m);
            Prim {
                name: material.clone(),
                type_name: "GeomSubset",
                binding_api: true,
                properties: vec![
                    Property::new("elementType", "token", token("face")).uniform(),
                    Property::new("familyName", "token", token("materialBind")).uniform(),
                    Property::new("indices", "int[]", ints(faces.iter().copied())),
                    Property::new(
                        "material:binding",
                        "",
                        Content::Target(format!("/root/_materials/{material}")),
                    ),
                ],
                children: Vec::new(),
            }
        })
        .collect();
    Prim {
        name: name.to_string(),
        type_name: "Mesh",
        binding_api: true,
        properties,
        children,
    }
}

/// A face-varying primvar `primvars:NAME` of `width`-float `values`, indexed by each corner
/// (`primvars:NAME:indices`).
fn indexed_primvar(
    out: &mut Vec<Property>,
    name: &str,
    type_name: &'static str,
    width: usize,
    values: Vec<f32>,
    corners: &[u32],
) {
    let primvar = format!("primvars:{name}");
    out.push(Property::new(&primvar, type_name, floats(width, values)).face_varying());
    out.push(Property::new(
        &format!("{primvar}:indices"),
        "int[]",
        ints(corners.iter().copied()),
    ));
}

/// The mesh's UV sets (V up), normals and first colour, as primvars.
fn attribute_properties(mesh: &OutMesh) -> Vec<Property> {
    let mut out = Vec::new();
    let mut uv_names: Vec<String> = Vec::new();
    let (mut colored, mut normals) = (false, false);
    for a in &mesh.attributes {
        match a.kind {
            AttributeKind::TexCoord | AttributeKind::TexCoordUp => {
                let base = if uv_names.is_empty() {
                    "st".to_string()
                } else {
                    identifier(&a.name)
                };
                let name = unique_name(&base, |n| {
                    uv_names.iter().any(|u| u == n) || n == "displayColor"
                });
                // V up, as split.rs hands texture coordinates out and USD keeps them.
                indexed_primvar(
                    &mut out,
                    &name,
                    "texCoord2f[]",
                    2,
                    a.values.clone(),
                    &a.corners,
                );
                uv_names.push(name);
            }
            AttributeKind::Normal if !normals => {
                normals = true;
                let values = a
                    .corners
                    .iter()
                    .flat_map(|&c| a.values[3 * c as usize..3 * c as usize + 3].iter().copied())
                    .collect();
                out.push(Property::new("normals", "normal3f[]", floats(3, values)).face_varying());
            }
            AttributeKind::Color if !colored => {
                colored = true;
                let width = a.components;
                let rgb = a
                    .values
                    .chunks_exact(width)
                    .flat_map(|c| c[..3].iter().copied())
                    .collect();
                indexed_primvar(&mut out, "displayColor", "color3f[]", 3, rgb, &a.corners);
                if width == 4 {
                    let alpha = a.values.chunks_exact(4).map(|c| c[3]).collect();
                    indexed_primvar(&mut out, "displayOpacity", "float[]", 1, alpha, &a.corners);
                }
            }
            _ => {}
        }
    }
    out
}

/// A `Material` with a `UsdPreviewSurface`, and its base colour texture when it has one.
fn material_prim(scene: &OutScene, m: usize, textures: &[Option<String>]) -> Prim {
    let name = material_name(scene, m);
    let root = format!("/root/_materials/{name}");
    let (color, metallic, roughness, image) = match scene.materials.get(m) {
        Some(x) => (x.base_color, x.metallic, x.roughness, x.base_color_image),
        None => ([1.0; 4], 0.0, 0.5, None),
    };
    let texture = image.and_then(|i| textures.get(i).cloned().flatten());
    let shader = |name: &str, id: &str, mut properties: Vec<Property>| {
        properties.insert(0, Property::new("info:id", "token", token(id)).uniform());
        Prim {
            name: name.to_string(),
            type_name: "Shader",
            binding_api: false,
            properties,
            children: Vec::new(),
        }
    };
    let diffuse = match &texture {
        Some(_) => Content::Connection(format!("{root}/texture.outputs:rgb")),
        None => Content::Value(UsdValue::Vector(color[..3].to_vec())),
    };
    let float = |x| Content::Value(UsdValue::Float(x));
    let mut children = vec![shader(
        "surface",
        "UsdPreviewSurface",
        vec![
            Property::new("inputs:diffuseColor", "color3f", diffuse),
            Property::new("inputs:metallic", "float", float(metallic)),
            Property::new("inputs:opacity", "float", float(color[3])),
            Property::new("inputs:roughness", "float", float(roughness)),
            Property::new("outputs:surface", "token", Content::Empty),
        ],
    )];
    if let Some(file) = texture {
        children.push(shader(
            "texture",
            "UsdUVTexture",
            vec![
                Property::new(
                    "inputs:file",
                    "asset",
                    Content::Value(UsdValue::Asset(file)),
                ),
                Property::new(
                    "inputs:st",
                    "float2",
                    Content::Connection(format!("{root}/uv.outputs:result")),
                ),
                Property::new(
                    "inputs:scale",
                    "float4",
                    Content::Value(UsdValue::Vector(color.to_vec())),
                ),
                Property::new("inputs:wrapS", "token", token("repeat")),
                Property::new("inputs:wrapT", "token", token("repeat")),
                Property::new("outputs:rgb", "float3", Content::Empty),
            ],
        ));
        children.push(shader(
            "uv",
            "UsdPrimvarReader_float2",
            vec![
                Property::new(
                    "inputs:varname",
                    "string",
                    Content::Value(UsdValue::Text("st".into())),
                ),
                Property::new("outputs:result", "float2", Content::Empty),
            ],
        ));
    }
    Prim {
        name,
        type_name: "Material",
        binding_api: false,
        properties: vec![Property::new(
            "outputs:surface",
            "token",
            Content::Connection(format!("{root}/surface.outputs:surface")),
        )],
        children,
    }
}

/// The layer's form.
enum Form {
    /// Text: each mesh's `points` samples spooled, its `extent` samples in memory.
    Text {
        spools: Vec<Partial>,
        extents: Vec<String>,
    },
    Crate(CrateWriter),
}

/// A USD layer written frame by frame (see the module documentation).
pub(crate) struct UsdWriter {
    path: PathBuf,
    scene: OutScene,
    names: Vec<String>,
    timing: Timing,
    description: String,
    form: Form,
    frames: usize,
    up: UpAxis,
}

impl UsdWriter {
    /// Starts writing `scene` to `path` at `timing`, as a crate file when `binary`, else as
    /// text; `description` becomes the layer's `doc`.
    pub(crate) fn create(
        path: &Path,
        scene: OutScene,
        timing: &Timing,
        description: &str,
        binary: bool,
        up: UpAxis,
    ) -> Result<UsdWriter, FormatError> {
        let mut names: Vec<String> = Vec::new();
        for mesh in &scene.meshes {
            let name = unique_name(&identifier(&mesh.name), |n| {
                names.iter().any(|m| m == n) || n == "_materials"
            });
            names.push(name);
        }
        let form = if binary {
            Form::Crate(CrateWriter::create(path)?)
        } else {
            Form::Text {
                spools: (0..scene.meshes.len())
                    .map(|i| Partial::create(&spool_path(path, i)))
                    .collect::<Result<Vec<_>, _>>()?,
                extents: vec![String::new(); scene.meshes.len()],
            }
        };
        Ok(UsdWriter {
            path: path.to_path_buf(),
            scene,
            names,
            timing: timing.clone(),
            description: description.to_string(),
            form,
            frames: 0,
            up,
        })
    }

    /// The time code of frame `p`.
    fn time_code(&self, p: usize) -> f64 {
        match &self.timing.frame_times {
            Some(t) if p < t.len() => t[p] as f64 * self.timing.fps as f64,
            _ => self.timing.frame_number(p),
        }
    }

    /// Writes the next frame (the file's every vertex): each mesh's points and extent.
    pub(crate) fn write_frame(&mut self, frame: &[[f32; 3]]) -> Result<(), FormatError> {
        let t = self.time_code(self.frames);
        for (k, mesh) in self.scene.meshes.iter().enumerate() {
            let b = bounds(frame, &mesh.points).map(|x| x as f32);
            match &mut self.form {
                Form::Text { spools, extents } => {
                    let points = tuple_list(mesh.points.iter().map(|&v| frame[v as usize]));
                    let line = format!("            {t}: {points},\n");
                    spools[k]
                        .file()
                        .write_all(line.as_bytes())
                        .map_err(|e| io_err(&self.path, e))?;
                    let _ = writeln!(
                        extents[k],
                        "            {t}: {},",
                        tuple_list([&b[..3], &b[3..]])
                    );
                }
                Form::Crate(w) => {
                    let points = mesh.points.iter().map(|&v| frame[v as usize]);
                    w.write_sample(Sampled::Points(k), points)?;
                    let extent = [[b[0], b[1], b[2]], [b[3], b[4], b[5]]];
                    w.write_sample(Sampled::Extent(k), extent.into_iter())?;
                }
            }
        }
        if let Form::Crate(w) = &mut self.form {
            w.push_time(t);
        }
        self.frames += 1;
        Ok(())
    }

    /// Writes the layer around the frames written, the textures beside it, and moves it into
    /// place.
    pub(crate) fn finish(self) -> Result<(), FormatError> {
        let textures = write_textures(&self.path, &self.scene)?;
        let root = root_prim(&self.scene, &self.names, &textures);
        let (start, end) = if self.frames == 0 {
            (0.0, 0.0)
        } else {
            (self.time_code(0), self.time_code(self.frames - 1))
        };
        let info = LayerInfo {
            doc: self.description.clone(),
            up: self.up,
            fps: self.timing.fps as f64,
            start,
            end,
        };
        let path = self.path;
        let err = |e| io_err(&path, e);
        match self.form {
            Form::Crate(w) => w.finish(&info, &root),
            Form::Text {
                mut spools,
                extents,
            } => {
                let mut out = Partial::create(&path)?;
                let mut sampled = |which: Sampled, w: &mut dyn Write| match which {
                    Sampled::Extent(k) => w.write_all(extents[k].as_bytes()),
                    Sampled::Points(k) => {
                        spools[k].file().flush()?;
                        let mut file = std::fs::File::open(spools[k].temporary())?;
                        std::io::copy(&mut file, w).map(|_| ())
                    }
                };
                write_text(out.file(), &info, &root, &mut sampled).map_err(err)?;
                drop(spools);
                out.commit().map_err(err)
            }
        }
    }
}

/// The text layer: its metadata, then `root` with its descendants; `sampled` writes a
/// sampled array's `time: value,` lines.
fn write_text(
    out: &mut dyn Write,
    info: &LayerInfo,
    root: &Prim,
    sampled: &mut dyn FnMut(Sampled, &mut dyn Write) -> std::io::Result<()>,
) -> std::io::Result<()> {
    let fps = num(info.fps as f32);
    write!(
        out,
        "#usda 1.0\n(\n    defaultPrim = \"{}\"\n    doc = {}\n    endTimeCode = {}\n    framesPerSecond = {fps}\n    metersPerUnit = 1\n    startTimeCode = {}\n    timeCodesPerSecond = {fps}\n    upAxis = \"{}\"\n)\n\n",
        root.name,
        quoted(&info.doc),
        info.end,
        info.start,
        info.up,
    )?;
    prim_text(out, root, 0, sampled)
}

/// A prim and its descendants, `depth` levels in.
fn prim_text(
    out: &mut dyn Write,
    prim: &Prim,
    depth: usize,
    sampled: &mut dyn FnMut(Sampled, &mut dyn Write) -> std::io::Result<()>,
) -> std::io::Result<()> {
    let pad = "    ".repeat(depth);
    write!(out, "{pad}def {} \"{}\"", prim.type_name, prim.name)?;
    if prim.binding_api {
        write!(
            out,
            " (\n{pad}    prepend apiSchemas = [\"MaterialBindingAPI\"]\n{pad})"
        )?;
    }
    write!(out, "\n{pad}{{\n")?;
    for p in &prim.properties {
        let head = format!(
            "{pad}    {}{} {}",
            if p.uniform { "uniform " } else { "" },
            p.type_name,
            p.name
        );
        match &p.content {
            Content::Empty => writeln!(out, "{head}")?,
            Content::Value(v) => {
                write!(out, "{head} = {}", value_text(v))?;
                if let Some(i) = p.interpolation {
                    write!(out, " (\n{pad}        interpolation = \"{i}\"\n{pad}    )")?;
                }
                writeln!(out)?;
            }
            Content::Connection(to) => writeln!(out, "{head}.connect = <{to}>")?,
            Content::Target(to) => writeln!(out, "{pad}    rel {} = <{to}>", p.name)?,
            Content::Sampled(which) => {
                writeln!(out, "{head}.timeSamples = {{")?;
                sampled(*which, out)?;
                writeln!(out, "{pad}    }}")?;
            }
        }
    }
    for child in &prim.children {
        writeln!(out)?;
        prim_text(out, child, depth + 1, sampled)?;
    }
    writeln!(out, "{pad}}}")
}

/// A value as USD text.
fn value_text(v: &UsdValue) -> String {
    match v {
        UsdValue::Token(s) | UsdValue::Text(s) => quoted(s),
        UsdValue::Asset(s) => format!("@{s}@"),
        UsdValue::Float(x) => num(*x),
        UsdValue::Vector(xs) => tuple(xs),
        UsdValue::Array { width: 1, data } => {
            let mut s = String::from("[");
            for (i, &x) in data.iter().enumerate() {
                if i > 0 {
                    s.push_str(", ");
                }
                push_num(&mut s, x);
            }
            s.push(']');
            s
        }
        UsdValue::Array { width, data } => tuple_list(data.chunks_exact(*width)),
        UsdValue::Ints(xs) => int_list(xs.iter().map(|&x| x as i64)),
    }
}

/// Where mesh `i`'s samples are spooled while `path` is written.
fn spool_path(path: &Path, i: usize) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!("{name}.points{i}"))
}

fn material_name(scene: &OutScene, m: usize) -> String {
    let base = scene
        .materials
        .get(m)
        .map_or_else(|| format!("material_{m}"), |x| identifier(&x.name));
    // Two materials may have one name: the id keeps them apart.
    let clash = scene
        .materials
        .iter()
        .enumerate()
        .any(|(k, x)| k != m && identifier(&x.name) == base);
    if clash { format!("{base}_{m}") } else { base }
}

/// Writes the embedded images beside `layer` (in `NAME_textures/`) and returns each image's
/// path relative to the layer (an external image keeps its own).
fn write_textures(layer: &Path, scene: &OutScene) -> Result<Vec<Option<String>>, FormatError> {
    let stem = layer
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "layer".into());
    let folder_name = format!("{stem}_textures");
    let folder = layer.with_file_name(&folder_name);
    let mut out = Vec::new();
    for (name, bytes) in &scene.images {
        match bytes {
            None => out.push(Some(name.clone())),
            Some(bytes) => {
                if !folder.is_dir() {
                    std::fs::create_dir_all(&folder).map_err(|e| io_err(&folder, e))?;
                }
                let target = folder.join(name);
                super::write_file(&target, |w| w.write_all(bytes))?;
                out.push(Some(format!("./{folder_name}/{name}")));
            }
        }
    }
    Ok(out)
}
