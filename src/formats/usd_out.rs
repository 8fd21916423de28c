//! USD out, the text form (`.usda`): the stage `usd.rs` reads, as Pixar's `usd-core` and
//! Blender's importer read it.
//!
//! The layer: `upAxis` (Y, as flatskin's coordinates are), `metersPerUnit` 1,
//! `timeCodesPerSecond` and `framesPerSecond` (the file's rate), `startTimeCode` and
//! `endTimeCode`; under `/root`, a `Mesh` per mesh with time-sampled `points` and `extent`,
//! `faceVertexCounts` / `faceVertexIndices` (triangles, right-handed), `primvars:st` and
//! further UV sets (faceVarying, indexed, V up), `normals` (faceVarying), the first colour as
//! `primvars:displayColor` (and `displayOpacity`), a `GeomSubset` per material bound to a
//! `UsdPreviewSurface` under `/root/_materials`, and base-colour textures written beside the
//! layer (in `NAME_textures/`).
//!
//! Frame `p` is at time code `start_frame + p * sample_rate` (uniform timing) or at its key
//! time times the rate. Frames stream to one spool file per mesh beside the output (the
//! text form lists a prim's samples inside the prim); [`UsdaWriter::finish`] writes the
//! layer around them. Numbers are written in the shortest form that reads back as the same
//! f32.

use std::fmt::Write as _;
use std::io::Write;
use std::path::{Path, PathBuf};

use super::split::{OutMesh, OutScene, bounds, identifier, unique_name};
use super::writer::Partial;
use super::{FormatError, io_err};
use crate::animation::Timing;
use crate::player::AttributeKind;

/// A USD text layer written frame by frame (see the module documentation).
pub(crate) struct UsdaWriter {
    path: PathBuf,
    scene: OutScene,
    names: Vec<String>,
    timing: Timing,
    description: String,
    /// Each mesh's `points` samples so far, one line a frame.
    spools: Vec<Partial>,
    /// Each mesh's `extent` samples so far.
    extents: Vec<String>,
    frames: usize,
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

fn int_list(xs: impl IntoIterator<Item = u32>) -> String {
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

impl UsdaWriter {
    /// Starts writing `scene` to `path` at `timing`; `description` becomes the layer's `doc`.
    pub(crate) fn create(
        path: &Path,
        scene: OutScene,
        timing: &Timing,
        description: &str,
    ) -> Result<UsdaWriter, FormatError> {
        let mut names: Vec<String> = Vec::new();
        for mesh in &scene.meshes {
            let name = unique_name(&identifier(&mesh.name), |n| {
                names.iter().any(|m| m == n) || n == "_materials"
            });
            names.push(name);
        }
        let spools = scene
            .meshes
            .iter()
            .enumerate()
            .map(|(i, _)| Partial::create(&spool_path(path, i)))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(UsdaWriter {
            path: path.to_path_buf(),
            extents: vec![String::new(); scene.meshes.len()],
            scene,
            names,
            timing: timing.clone(),
            description: description.to_string(),
            spools,
            frames: 0,
        })
    }

    /// The time code of frame `p`.
    fn time_code(&self, p: usize) -> f64 {
        match &self.timing.frame_times {
            Some(t) if p < t.len() => t[p] as f64 * self.timing.fps as f64,
            _ => self.timing.frame_number(p),
        }
    }

    /// Writes the next frame (the file's every vertex) into each mesh's spool.
    pub(crate) fn write_frame(&mut self, frame: &[[f32; 3]]) -> Result<(), FormatError> {
        let t = self.time_code(self.frames);
        for (k, mesh) in self.scene.meshes.iter().enumerate() {
            let points = tuple_list(mesh.points.iter().map(|&v| frame[v as usize]));
            let line = format!("            {t}: {points},\n");
            self.spools[k]
                .file()
                .write_all(line.as_bytes())
                .map_err(|e| io_err(&self.path, e))?;
            let b = bounds(frame, &mesh.points).map(|x| x as f32);
            let _ = writeln!(
                self.extents[k],
                "            {t}: {},",
                tuple_list([&b[..3], &b[3..]])
            );
        }
        self.frames += 1;
        Ok(())
    }

    /// Writes the layer around the frames written, the textures beside it, and moves it into
    /// place.
    pub(crate) fn finish(mut self) -> Result<(), FormatError> {
        let path = self.path.clone();
        let err = |e| io_err(&path, e);
        let textures = write_textures(&self.path, &self.scene)?;
        let mut out = Partial::create(&self.path)?;
        let head = self.layer_head();
        out.file().write_all(head.as_bytes()).map_err(err)?;
        let spools = std::mem::take(&mut self.spools);
        for (k, mut spool) in spools.into_iter().enumerate() {
            let (before, after) = self.mesh_text(k);
            out.file().write_all(before.as_bytes()).map_err(err)?;
            spool.file().flush().map_err(err)?;
            let mut file = std::fs::File::open(spool.temporary()).map_err(err)?;
            std::io::copy(&mut file, out.file()).map_err(err)?;
            out.file().write_all(after.as_bytes()).map_err(err)?;
        }
        let tail = self.materials_text(&textures);
        out.file().write_all(tail.as_bytes()).map_err(err)?;
        out.commit().map_err(err)
    }

    fn layer_head(&self) -> String {
        let fps = self.timing.fps;
        let (start, end) = if self.frames == 0 {
            (0.0, 0.0)
        } else {
            (self.time_code(0), self.time_code(self.frames - 1))
        };
        format!(
            "#usda 1.0\n(\n    defaultPrim = \"root\"\n    doc = {}\n    endTimeCode = {end}\n    framesPerSecond = {}\n    metersPerUnit = 1\n    startTimeCode = {start}\n    timeCodesPerSecond = {}\n    upAxis = \"Y\"\n)\n\ndef Xform \"root\"\n{{\n",
            quoted(&self.description),
            num(fps),
            num(fps)
        )
    }

    /// Mesh `k`'s text before its points samples and after them.
    fn mesh_text(&self, k: usize) -> (String, String) {
        let mesh = &self.scene.meshes[k];
        let mut s = String::new();
        let _ = writeln!(
            s,
            "    def Mesh \"{}\" (\n        prepend apiSchemas = [\"MaterialBindingAPI\"]\n    )\n    {{",
            self.names[k]
        );
        let _ = writeln!(
            s,
            "        float3[] extent.timeSamples = {{\n{}        }}",
            self.extents[k]
        );
        let _ = writeln!(
            s,
            "        int[] faceVertexCounts = {}",
            int_list(std::iter::repeat_n(3, mesh.triangles.len()))
        );
        let _ = writeln!(
            s,
            "        int[] faceVertexIndices = {}",
            int_list(mesh.triangles.iter().flatten().copied())
        );
        attributes_text(&mut s, mesh);
        s.push_str("        point3f[] points.timeSamples = {\n");
        let mut after = String::from("        }\n");
        let _ = writeln!(after, "        uniform token subdivisionScheme = \"none\"");
        if !mesh.material_faces.is_empty() {
            let _ = writeln!(
                after,
                "        uniform token subsetFamily:materialBind:familyType = \"nonOverlapping\""
            );
        }
        for (m, faces) in &mesh.material_faces {
            let name = material_name(&self.scene, *m);
            let _ = write!(
                after,
                "\n        def GeomSubset \"{name}\" (\n            prepend apiSchemas = [\"MaterialBindingAPI\"]\n        )\n        {{\n            uniform token elementType = \"face\"\n            uniform token familyName = \"materialBind\"\n            int[] indices = {}\n            rel material:binding = </root/_materials/{name}>\n        }}\n",
                int_list(faces.iter().copied())
            );
        }
        after.push_str("    }\n\n");
        (s, after)
    }

    /// The materials scope and the end of the root prim.
    fn materials_text(&self, textures: &[Option<String>]) -> String {
        let mut s = String::new();
        let used: Vec<usize> = {
            let mut u: Vec<usize> = self
                .scene
                .meshes
                .iter()
                .flat_map(|m| m.material_faces.iter().map(|(k, _)| *k))
                .collect();
            u.sort_unstable();
            u.dedup();
            u
        };
        if !used.is_empty() {
            s.push_str("    def Scope \"_materials\"\n    {\n");
            for &m in &used {
                material_text(&mut s, &self.scene, m, textures);
            }
            s.push_str("    }\n");
        }
        s.push_str("}\n");
        s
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

/// The mesh's UV sets, normals and first colour.
fn attributes_text(s: &mut String, mesh: &OutMesh) {
    let mut uv_names: Vec<String> = Vec::new();
    let mut colored = false;
    let mut normals = false;
    for a in &mesh.attributes {
        let corners = || int_list(a.corners.iter().copied());
        match a.kind {
            AttributeKind::TexCoord => {
                let base = if uv_names.is_empty() {
                    "st".to_string()
                } else {
                    identifier(&a.name)
                };
                let name = unique_name(&base, |n| {
                    uv_names.iter().any(|u| u == n) || n == "displayColor"
                });
                uv_names.push(name.clone());
                // glTF's V runs down from the top, USD's up.
                let values = tuple_list(a.values.chunks_exact(2).map(|uv| [uv[0], 1.0 - uv[1]]));
                let _ = writeln!(
                    s,
                    "        texCoord2f[] primvars:{name} = {} (\n            interpolation = \"faceVarying\"\n        )\n        int[] primvars:{name}:indices = {}",
                    values,
                    corners()
                );
            }
            AttributeKind::Normal if !normals => {
                normals = true;
                let values = tuple_list(
                    a.corners
                        .iter()
                        .map(|&c| &a.values[3 * c as usize..3 * c as usize + 3]),
                );
                let _ = writeln!(
                    s,
                    "        normal3f[] normals = {} (\n            interpolation = \"faceVarying\"\n        )",
                    values
                );
            }
            AttributeKind::Color if !colored => {
                colored = true;
                let width = a.components;
                let rgb = tuple_list(a.values.chunks_exact(width).map(|c| &c[..3]));
                let _ = writeln!(
                    s,
                    "        color3f[] primvars:displayColor = {} (\n            interpolation = \"faceVarying\"\n        )\n        int[] primvars:displayColor:indices = {}",
                    rgb,
                    corners()
                );
                if width == 4 {
                    let alpha: Vec<String> = a.values.chunks_exact(4).map(|c| num(c[3])).collect();
                    let _ = writeln!(
                        s,
                        "        float[] primvars:displayOpacity = [{}] (\n            interpolation = \"faceVarying\"\n        )\n        int[] primvars:displayOpacity:indices = {}",
                        alpha.join(", "),
                        corners()
                    );
                }
            }
            _ => {}
        }
    }
}

/// A `Material` with a `UsdPreviewSurface`, and its base colour texture when it has one.
fn material_text(s: &mut String, scene: &OutScene, m: usize, textures: &[Option<String>]) {
    let name = material_name(scene, m);
    let root = format!("/root/_materials/{name}");
    let _ = writeln!(
        s,
        "        def Material \"{name}\"\n        {{\n            token outputs:surface.connect = <{root}/surface.outputs:surface>\n"
    );
    let (color, metallic, roughness, image) = match scene.materials.get(m) {
        Some(x) => (x.base_color, x.metallic, x.roughness, x.base_color_image),
        None => ([1.0; 4], 0.0, 0.5, None),
    };
    let texture = image.and_then(|i| textures.get(i).cloned().flatten());
    let _ = writeln!(
        s,
        "            def Shader \"surface\"\n            {{\n                uniform token info:id = \"UsdPreviewSurface\""
    );
    match &texture {
        Some(_) => {
            let _ = writeln!(
                s,
                "                color3f inputs:diffuseColor.connect = <{root}/texture.outputs:rgb>"
            );
        }
        None => {
            let _ = writeln!(
                s,
                "                color3f inputs:diffuseColor = {}",
                tuple(&color[..3])
            );
        }
    }
    let _ = writeln!(
        s,
        "                float inputs:metallic = {}\n                float inputs:opacity = {}\n                float inputs:roughness = {}\n                token outputs:surface\n            }}",
        num(metallic),
        num(color[3]),
        num(roughness)
    );
    if let Some(file) = texture {
        let _ = writeln!(
            s,
            "\n            def Shader \"texture\"\n            {{\n                uniform token info:id = \"UsdUVTexture\"\n                asset inputs:file = @{file}@\n                float2 inputs:st.connect = <{root}/uv.outputs:result>\n                float4 inputs:scale = {}\n                token inputs:wrapS = \"repeat\"\n                token inputs:wrapT = \"repeat\"\n                float3 outputs:rgb\n            }}\n\n            def Shader \"uv\"\n            {{\n                uniform token info:id = \"UsdPrimvarReader_float2\"\n                string inputs:varname = \"st\"\n                float2 outputs:result\n            }}",
            tuple(&color)
        );
    }
    s.push_str("        }\n\n");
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
