//! What a file carries besides the rig (`format-spec.md`, section 4.3, version 1.4): named
//! tracks with their timing, the meshes the vertices belong to with per-face material ids,
//! face-varying attributes (UV sets, colours, normals), materials (glTF 2.0 JSON) and images.
//! Every chunk here is ancillary: a 1.3 decoder skips them and still plays every frame.
//!
//! Each part's decoder sits beside its encoder, so the encoder writes with these types. The
//! types keep their fields private behind checking constructors: a value that exists is one
//! a decoder accepts.

use crate::chunk::Chunk;
use crate::coding::{CodingError, invalid};
use crate::error::DecodeError;
use crate::stream::{self, Compress};

/// The longest name (track, mesh, attribute, image) in bytes of UTF-8.
pub const MAX_NAME: usize = 255;
/// The most meshes and the most materials a file names.
pub const MAX_PARTS: usize = 4096;
/// The largest materials document, in bytes.
pub const MAX_MATERIALS: usize = 1 << 24;
/// A face without a material.
pub const NO_MATERIAL: u16 = u16::MAX;

/// One named animation of the file: frames `first .. first + frames` of the file's frame
/// sequence, with its own timing. Tracks follow each other without gaps and every track starts
/// a frame group, so a player decodes or seeks one without the others.
#[derive(Clone, Debug, PartialEq)]
pub struct Track {
    name: String,
    first: usize,
    frames: usize,
    timing: TrackTiming,
}

/// When a track's frames play.
#[derive(Clone, Debug, PartialEq)]
pub enum TrackTiming {
    /// Frame `k` at `start + k / fps` seconds.
    Uniform {
        /// Frames per second, > 0.
        fps: f32,
        /// Seconds of the first frame.
        start: f32,
    },
    /// Frame `k` at `times[k]` seconds (strictly increasing): keys that are not evenly spaced.
    Times(Vec<f32>),
}

fn check_name(what: &'static str, name: &str) -> Result<(), CodingError> {
    if name.len() > MAX_NAME {
        return Err(invalid(
            what,
            format!("a name of {} bytes (at most {MAX_NAME})", name.len()),
        ));
    }
    Ok(())
}

impl Track {
    /// Checks the timing: a finite rate above 0 and a finite start, or one finite, strictly
    /// increasing time per frame; at least one frame; a name of at most [`MAX_NAME`] bytes.
    pub fn new(
        name: impl Into<String>,
        first: usize,
        frames: usize,
        timing: TrackTiming,
    ) -> Result<Track, CodingError> {
        let name = name.into();
        check_name("track", &name)?;
        if frames == 0 {
            return Err(invalid("track", format!("{name:?} has no frames")));
        }
        match &timing {
            TrackTiming::Uniform { fps, start } => {
                if !(fps.is_finite() && *fps > 0.0 && start.is_finite()) {
                    return Err(invalid(
                        "track",
                        format!("{name:?}: {fps} frames per second from {start} s"),
                    ));
                }
            }
            TrackTiming::Times(t) => {
                if t.len() != frames {
                    return Err(invalid(
                        "track",
                        format!("{name:?}: {} times for {frames} frames", t.len()),
                    ));
                }
                if t.iter().any(|x| !x.is_finite()) || t.windows(2).any(|w| w[1] <= w[0]) {
                    return Err(invalid(
                        "track",
                        format!("{name:?}: key times not finite and increasing"),
                    ));
                }
            }
        }
        Ok(Track {
            name,
            first,
            frames,
            timing,
        })
    }

    /// The track's name.
    pub fn name(&self) -> &str {
        &self.name
    }
    /// Its first frame in the file's frame sequence.
    pub fn first(&self) -> usize {
        self.first
    }
    /// Its number of frames.
    pub fn frames(&self) -> usize {
        self.frames
    }
    /// Its frames in the file's frame sequence.
    pub fn range(&self) -> std::ops::Range<usize> {
        self.first..self.first + self.frames
    }
    /// Its timing.
    pub fn timing(&self) -> &TrackTiming {
        &self.timing
    }
    /// Seconds of its frame `k` (0-based within the track): `start + k / fps`, or `times[k]`.
    pub fn seconds(&self, k: usize) -> f32 {
        match &self.timing {
            TrackTiming::Uniform { fps, start } => start + k as f32 / fps,
            TrackTiming::Times(t) => t[k.min(t.len() - 1)],
        }
    }
    /// Seconds from its first frame to its last.
    pub fn duration(&self) -> f32 {
        self.seconds(self.frames - 1) - self.seconds(0)
    }
}

/// The meshes an asset's vertices belong to, and the mesh and material of every triangle.
#[derive(Clone, Debug, PartialEq)]
pub struct Parts {
    names: Vec<String>,
    materials: usize,
    face_mesh: Vec<u16>,
    face_material: Vec<u16>,
}

impl Parts {
    /// Checks the ids: one mesh and one material id per triangle, each mesh id below the
    /// number of names and each material id below `materials` or [`NO_MATERIAL`]; at most
    /// [`MAX_PARTS`] meshes and materials.
    pub fn new(
        names: Vec<String>,
        materials: usize,
        face_mesh: Vec<u16>,
        face_material: Vec<u16>,
    ) -> Result<Parts, CodingError> {
        if names.is_empty() || names.len() > MAX_PARTS || materials > MAX_PARTS {
            return Err(invalid(
                "meshes",
                format!(
                    "{} meshes and {materials} materials (1..={MAX_PARTS} and at most {MAX_PARTS})",
                    names.len()
                ),
            ));
        }
        for n in &names {
            check_name("meshes", n)?;
        }
        if face_mesh.len() != face_material.len() {
            return Err(invalid(
                "meshes",
                format!(
                    "{} mesh ids but {} material ids",
                    face_mesh.len(),
                    face_material.len()
                ),
            ));
        }
        if let Some(t) = face_mesh.iter().position(|&m| m as usize >= names.len()) {
            return Err(invalid(
                "meshes",
                format!("triangle {t} names mesh {}", face_mesh[t]),
            ));
        }
        if let Some(t) = face_material
            .iter()
            .position(|&m| m != NO_MATERIAL && m as usize >= materials)
        {
            return Err(invalid(
                "meshes",
                format!("triangle {t} names material {}", face_material[t]),
            ));
        }
        Ok(Parts {
            names,
            materials,
            face_mesh,
            face_material,
        })
    }

    /// The meshes' names.
    pub fn names(&self) -> &[String] {
        &self.names
    }
    /// How many materials the ids index (the materials document's `materials` array).
    pub fn materials(&self) -> usize {
        self.materials
    }
    /// Each triangle's mesh.
    pub fn face_mesh(&self) -> &[u16] {
        &self.face_mesh
    }
    /// Each triangle's material, or [`NO_MATERIAL`].
    pub fn face_material(&self) -> &[u16] {
        &self.face_material
    }
}

/// What a face-varying attribute holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AttributeKind {
    /// Texture coordinates (2 components), as glTF's `TEXCOORD_n`: `(0, 0)` the image's
    /// top-left corner, V running down.
    TexCoord,
    /// Texture coordinates (2 components) as USD's `st`, Alembic's `uv` and Blender keep
    /// them: `(0, 0)` the image's bottom-left corner, V running up (format 1.5). Kept so, a
    /// UV set from those files is written back to them bit for bit; `1 - v` of the one is
    /// the other (see [`Attribute::texcoords`]).
    TexCoordUp,
    /// Linear RGB or RGBA colour (3 or 4 components), as glTF's `COLOR_n`.
    Color,
    /// Rest-pose normals (3 components), as glTF's `NORMAL`.
    Normal,
}

impl AttributeKind {
    fn code(self) -> u8 {
        match self {
            AttributeKind::TexCoord => 0,
            AttributeKind::Color => 1,
            AttributeKind::Normal => 2,
            AttributeKind::TexCoordUp => 3,
        }
    }

    /// Its name in descriptions (the C ABI's, Python's, `flatskin info --json`'s): `uv`,
    /// `uv_up`, `color` or `normal`.
    pub fn name(self) -> &'static str {
        match self {
            AttributeKind::TexCoord => "uv",
            AttributeKind::TexCoordUp => "uv_up",
            AttributeKind::Color => "color",
            AttributeKind::Normal => "normal",
        }
    }

    /// Texture coordinates, whichever way V runs.
    pub fn is_texcoord(self) -> bool {
        matches!(self, AttributeKind::TexCoord | AttributeKind::TexCoordUp)
    }

    fn components_allowed(self, c: usize) -> bool {
        match self {
            AttributeKind::TexCoord | AttributeKind::TexCoordUp => c == 2,
            AttributeKind::Color => c == 3 || c == 4,
            AttributeKind::Normal => c == 3,
        }
    }
}

/// A face-varying attribute: distinct values, and for every corner of every triangle (corner
/// `3 t + c` is corner `c` of triangle `t`) the index of its value. Values are kept as f32,
/// bit for bit.
#[derive(Clone, Debug, PartialEq)]
pub struct Attribute {
    kind: AttributeKind,
    name: String,
    components: usize,
    values: Vec<f32>,
    corners: Vec<u32>,
}

impl Attribute {
    /// Checks the layout: a component count the kind allows, whole values, finite values and
    /// every corner's index below the number of values.
    pub fn new(
        kind: AttributeKind,
        name: impl Into<String>,
        components: usize,
        values: Vec<f32>,
        corners: Vec<u32>,
    ) -> Result<Attribute, CodingError> {
        let name = name.into();
        check_name("attribute", &name)?;
        if !kind.components_allowed(components) || !values.len().is_multiple_of(components) {
            return Err(invalid(
                "attribute",
                format!(
                    "{name:?}: {} values of {components} components for {kind:?}",
                    values.len()
                ),
            ));
        }
        if values.iter().any(|x| !x.is_finite()) {
            return Err(invalid(
                "attribute",
                format!("{name:?}: a non-finite value"),
            ));
        }
        let count = values.len() / components;
        if let Some(c) = corners.iter().position(|&i| i as usize >= count) {
            return Err(invalid(
                "attribute",
                format!(
                    "{name:?}: corner {c} indexes value {} of {count}",
                    corners[c]
                ),
            ));
        }
        Ok(Attribute {
            kind,
            name,
            components,
            values,
            corners,
        })
    }

    /// What it holds.
    pub fn kind(&self) -> AttributeKind {
        self.kind
    }
    /// Its name (a UV set's name, `COLOR_0`, ...).
    pub fn name(&self) -> &str {
        &self.name
    }
    /// Components per value.
    pub fn components(&self) -> usize {
        self.components
    }
    /// The distinct values, `components` floats each.
    pub fn values(&self) -> &[f32] {
        &self.values
    }
    /// Every corner's value index (3 per triangle).
    pub fn corners(&self) -> &[u32] {
        &self.corners
    }
    /// Texture coordinates' values with V running down from the image's top (glTF's
    /// convention) when `v_down`, else up from its bottom (USD's, Alembic's, Blender's):
    /// `(u, 1 - v)` of the values as stored when they run the other way, the values
    /// themselves when not. `None` for a colour or normal.
    pub fn texcoords(&self, v_down: bool) -> Option<std::borrow::Cow<'_, [f32]>> {
        let stored_down = match self.kind {
            AttributeKind::TexCoord => true,
            AttributeKind::TexCoordUp => false,
            _ => return None,
        };
        if stored_down == v_down {
            return Some(std::borrow::Cow::Borrowed(&self.values));
        }
        let flipped = self
            .values
            .chunks_exact(2)
            .flat_map(|uv| [uv[0], 1.0 - uv[1]])
            .collect();
        Some(std::borrow::Cow::Owned(flipped))
    }

    /// The value of corner `k`.
    pub fn corner(&self, k: usize) -> &[f32] {
        let i = self.corners[k] as usize * self.components;
        &self.values[i..i + self.components]
    }
}

/// An image a material uses: its bytes as the source had them (PNG, JPEG, WebP, KTX2), or a
/// path relative to the asset for an image kept beside it.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    name: String,
    mime: String,
    data: ImageData,
}

/// Where an image's pixels are.
#[derive(Clone, Debug, PartialEq)]
pub enum ImageData {
    /// The image file's bytes, embedded.
    Embedded(Vec<u8>),
    /// A relative path (URI) to a file kept beside the asset.
    External(String),
}

/// The media types an embedded image may have.
pub const IMAGE_TYPES: [&str; 4] = ["image/png", "image/jpeg", "image/webp", "image/ktx2"];

/// The media type of image bytes, from their signature.
pub fn sniff_image(bytes: &[u8]) -> Option<&'static str> {
    if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        Some("image/png")
    } else if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
        Some("image/jpeg")
    } else if bytes.len() >= 12 && &bytes[..4] == b"RIFF" && &bytes[8..12] == b"WEBP" {
        Some("image/webp")
    } else if bytes.starts_with(b"\xABKTX 20\xBB\r\n\x1A\n") {
        Some("image/ktx2")
    } else {
        None
    }
}

impl Image {
    /// An embedded image: its media type is one of [`IMAGE_TYPES`] and its bytes start with
    /// that type's signature.
    pub fn embedded(name: impl Into<String>, bytes: Vec<u8>) -> Result<Image, CodingError> {
        let name = name.into();
        check_name("image", &name)?;
        let mime = sniff_image(&bytes).ok_or_else(|| {
            invalid(
                "image",
                format!("{name:?} is not a PNG, JPEG, WebP or KTX2 image"),
            )
        })?;
        Ok(Image {
            name,
            mime: mime.into(),
            data: ImageData::Embedded(bytes),
        })
    }

    /// An image kept beside the asset, at the relative path `uri`, of media type `mime`
    /// (may be empty when unknown).
    pub fn external(
        name: impl Into<String>,
        mime: impl Into<String>,
        uri: impl Into<String>,
    ) -> Result<Image, CodingError> {
        let (name, mime, uri) = (name.into(), mime.into(), uri.into());
        check_name("image", &name)?;
        check_name("image", &mime)?;
        if uri.is_empty() || uri.len() > 4096 {
            return Err(invalid(
                "image",
                format!("{name:?}: a path of {} bytes", uri.len()),
            ));
        }
        Ok(Image {
            name,
            mime,
            data: ImageData::External(uri),
        })
    }

    /// Its name.
    pub fn name(&self) -> &str {
        &self.name
    }
    /// Its media type (`image/png`, ...; may be empty for an external image).
    pub fn mime(&self) -> &str {
        &self.mime
    }
    /// Its bytes or its path.
    pub fn data(&self) -> &ImageData {
        &self.data
    }
}

/// Everything a file carries besides the rig and its frames (empty for a 1.3 file).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Asset {
    tracks: Vec<Track>,
    parts: Option<Parts>,
    attributes: Vec<Attribute>,
    materials: Option<String>,
    images: Vec<Image>,
}

impl Asset {
    /// Checks the parts against a file of `vertices` vertices, `frames` frames and
    /// `triangles` triangles: tracks cover the frames in order without gaps or overlap, with
    /// distinct names; mesh ids and attributes have one entry per triangle (corner); the
    /// materials document is at most [`MAX_MATERIALS`] bytes.
    pub fn new(
        tracks: Vec<Track>,
        parts: Option<Parts>,
        attributes: Vec<Attribute>,
        materials: Option<String>,
        images: Vec<Image>,
        frames: usize,
        triangles: usize,
    ) -> Result<Asset, CodingError> {
        if materials.as_ref().is_some_and(|m| m.len() > MAX_MATERIALS) {
            return Err(invalid("materials", "a document over 16 MiB"));
        }
        let asset = Asset {
            tracks,
            parts,
            attributes,
            materials,
            images,
        };
        asset.fits(frames, triangles)?;
        Ok(asset)
    }

    /// Checks that the tracks cover `frames` frames and that the face ids and attributes
    /// have one entry per triangle (corner) of `triangles`.
    pub fn fits(&self, frames: usize, triangles: usize) -> Result<(), CodingError> {
        check_tracks(&self.tracks, frames)?;
        if let Some(p) = &self.parts
            && p.face_mesh.len() != triangles
        {
            return Err(invalid(
                "meshes",
                format!("{} face ids for {triangles} triangles", p.face_mesh.len()),
            ));
        }
        if let Some(a) = self
            .attributes
            .iter()
            .find(|a| a.corners.len() != 3 * triangles)
        {
            return Err(invalid(
                "attribute",
                format!(
                    "{:?}: {} corners for {triangles} triangles",
                    a.name,
                    a.corners.len()
                ),
            ));
        }
        Ok(())
    }

    /// True when there is nothing beyond the rig (a 1.3 file).
    pub fn is_empty(&self) -> bool {
        self.tracks.is_empty()
            && self.parts.is_none()
            && self.attributes.is_empty()
            && self.materials.is_none()
            && self.images.is_empty()
    }
    /// The named tracks, in frame order (none: the file is one unnamed animation).
    pub fn tracks(&self) -> &[Track] {
        &self.tracks
    }
    /// The track named `name`.
    pub fn track(&self, name: &str) -> Option<&Track> {
        self.tracks.iter().find(|t| t.name == name)
    }
    /// The meshes and each face's mesh and material.
    pub fn parts(&self) -> Option<&Parts> {
        self.parts.as_ref()
    }
    /// The face-varying attributes.
    pub fn attributes(&self) -> &[Attribute] {
        &self.attributes
    }
    /// The materials: a glTF 2.0 JSON object with `materials`, `textures`, `samplers` and
    /// `images` arrays, whose image `i` is [`Asset::images`]`[i]`.
    pub fn materials(&self) -> Option<&str> {
        self.materials.as_deref()
    }
    /// The images, in the order the materials document indexes them.
    pub fn images(&self) -> &[Image] {
        &self.images
    }
    /// The first frame of every track but the first: where a frame group must start.
    pub fn track_starts(&self) -> Vec<usize> {
        self.tracks.iter().skip(1).map(|t| t.first).collect()
    }
}

fn check_tracks(tracks: &[Track], frames: usize) -> Result<(), CodingError> {
    let mut next = 0;
    for (k, t) in tracks.iter().enumerate() {
        if t.first != next {
            return Err(invalid(
                "tracks",
                format!(
                    "track {:?} starts at frame {}, expected {next}",
                    t.name, t.first
                ),
            ));
        }
        if tracks[..k].iter().any(|u| u.name == t.name) {
            return Err(invalid("tracks", format!("two tracks named {:?}", t.name)));
        }
        next += t.frames;
    }
    if !tracks.is_empty() && next != frames {
        return Err(invalid(
            "tracks",
            format!("tracks cover {next} frames of {frames}"),
        ));
    }
    Ok(())
}

/// Bytes of a name: a `u8` length, then UTF-8.
fn put_name(out: &mut Vec<u8>, name: &str) {
    out.push(name.len() as u8);
    out.extend_from_slice(name.as_bytes());
}

/// Reads the fields of a decompressed body in order, refusing to run past its end.
struct Body<'a> {
    chunk: &'a Chunk,
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Body<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], DecodeError> {
        let end = self
            .at
            .checked_add(n)
            .filter(|&e| e <= self.bytes.len())
            .ok_or_else(|| self.chunk.malformed("the body ends early"))?;
        let s = &self.bytes[self.at..end];
        self.at = end;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, DecodeError> {
        Ok(self.take(1)?[0])
    }
    fn u32(&mut self) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().expect("4")))
    }
    fn f32s(&mut self, n: usize) -> Result<Vec<f32>, DecodeError> {
        let bytes = self.take(n.saturating_mul(4))?;
        stream::f32_values(self.chunk, bytes)
    }
    fn name(&mut self) -> Result<String, DecodeError> {
        let n = self.u8()? as usize;
        let b = self.take(n)?;
        String::from_utf8(b.to_vec()).map_err(|_| self.chunk.malformed("a name not in UTF-8"))
    }
    fn end(&self) -> Result<(), DecodeError> {
        if self.at != self.bytes.len() {
            return Err(self.chunk.malformed(format!(
                "{} bytes after the body's last field",
                self.bytes.len() - self.at
            )));
        }
        Ok(())
    }
}

/// Decompresses a chunk's body (`u32` raw length `L <= max`, then one zstd frame of `L`
/// bytes) and hands it to `read`, which must read it to its end.
fn read_body<T>(
    c: &Chunk,
    max: usize,
    read: impl FnOnce(&mut Body) -> Result<T, DecodeError>,
) -> Result<T, DecodeError> {
    let raw = stream::unpack(c, 0, max)?;
    let mut body = Body {
        chunk: c,
        bytes: &raw,
        at: 0,
    };
    let value = read(&mut body)?;
    body.end()?;
    Ok(value)
}

/// The `trak` payload of `tracks`.
pub fn encode_tracks(tracks: &[Track], z: &mut dyn Compress) -> std::io::Result<Vec<u8>> {
    let mut raw = Vec::new();
    raw.extend((tracks.len() as u32).to_le_bytes());
    for t in tracks {
        put_name(&mut raw, &t.name);
        raw.extend((t.first as u32).to_le_bytes());
        raw.extend((t.frames as u32).to_le_bytes());
        match &t.timing {
            TrackTiming::Uniform { fps, start } => {
                raw.push(0);
                raw.extend(fps.to_le_bytes());
                raw.extend(start.to_le_bytes());
            }
            TrackTiming::Times(times) => {
                raw.push(1);
                raw.extend(stream::f32_bytes(times.iter().copied()));
            }
        }
    }
    stream::pack(&raw, z)
}

/// Reads a `trak` chunk of a file of `frames` frames.
pub fn decode_tracks(c: &Chunk, frames: usize) -> Result<Vec<Track>, DecodeError> {
    let max = 4 + frames.saturating_mul(273);
    read_body(c, max, |b| {
        let count = b.u32()? as usize;
        if count == 0 || count > frames {
            return Err(c.malformed(format!("{count} tracks for {frames} frames")));
        }
        let mut tracks = Vec::with_capacity(count);
        for _ in 0..count {
            let name = b.name()?;
            let first = b.u32()? as usize;
            let n = b.u32()? as usize;
            if n == 0 || n > frames {
                return Err(c.malformed(format!("track {name:?} of {n} frames")));
            }
            let timing = match b.u8()? {
                0 => {
                    let v = b.f32s(2)?;
                    TrackTiming::Uniform {
                        fps: v[0],
                        start: v[1],
                    }
                }
                1 => TrackTiming::Times(b.f32s(n)?),
                k => return Err(c.malformed(format!("track timing {k}"))),
            };
            tracks.push(Track::new(name, first, n, timing).map_err(|e| c.malformed(e.problem))?);
        }
        check_tracks(&tracks, frames).map_err(|e| c.malformed(e.problem))?;
        Ok(tracks)
    })
}

/// The `mesh` payload of `parts`.
pub fn encode_parts(parts: &Parts, z: &mut dyn Compress) -> std::io::Result<Vec<u8>> {
    let mut raw = Vec::new();
    raw.extend((parts.names.len() as u32).to_le_bytes());
    for n in &parts.names {
        put_name(&mut raw, n);
    }
    raw.extend((parts.materials as u32).to_le_bytes());
    for ids in [&parts.face_mesh, &parts.face_material] {
        raw.extend(ids.iter().flat_map(|i| i.to_le_bytes()));
    }
    stream::pack(&raw, z)
}

/// Reads a `mesh` chunk of a file of `triangles` triangles.
pub fn decode_parts(c: &Chunk, triangles: usize) -> Result<Parts, DecodeError> {
    let max = 8 + MAX_PARTS * (1 + MAX_NAME) + 4 * triangles;
    read_body(c, max, |b| {
        let count = b.u32()? as usize;
        if count == 0 || count > MAX_PARTS {
            return Err(c.malformed(format!("{count} meshes")));
        }
        let names = (0..count).map(|_| b.name()).collect::<Result<_, _>>()?;
        let materials = b.u32()? as usize;
        let mut ids = || -> Result<Vec<u16>, DecodeError> {
            Ok(b.take(2 * triangles)?
                .chunks_exact(2)
                .map(|x| u16::from_le_bytes([x[0], x[1]]))
                .collect())
        };
        let face_mesh = ids()?;
        let face_material = ids()?;
        Parts::new(names, materials, face_mesh, face_material).map_err(|e| c.malformed(e.problem))
    })
}

/// The `attr` payload of one attribute.
pub fn encode_attribute(a: &Attribute, z: &mut dyn Compress) -> std::io::Result<Vec<u8>> {
    let mut raw = vec![a.kind.code(), a.components as u8];
    put_name(&mut raw, &a.name);
    raw.extend(((a.values.len() / a.components) as u32).to_le_bytes());
    raw.extend(stream::f32_bytes(a.values.iter().copied()));
    raw.extend(a.corners.iter().flat_map(|i| i.to_le_bytes()));
    stream::pack(&raw, z)
}

/// Reads an `attr` chunk of a file of `triangles` triangles, marked `version`.
pub fn decode_attribute(
    c: &Chunk,
    triangles: usize,
    version: (u16, u16),
) -> Result<Attribute, DecodeError> {
    // At most one value a corner, of at most 4 components, and an index a corner.
    let max = 2 + 1 + MAX_NAME + 4 + 3 * triangles * (16 + 4);
    read_body(c, max, |b| {
        let kind = match b.u8()? {
            0 => AttributeKind::TexCoord,
            1 => AttributeKind::Color,
            2 => AttributeKind::Normal,
            3 if version >= (1, 5) => AttributeKind::TexCoordUp,
            3 => {
                return Err(c.malformed(format!(
                    "attribute kind 3 (texture coordinates, V up) is 1.5, in a file marked {}.{}",
                    version.0, version.1
                )));
            }
            k => return Err(c.malformed(format!("attribute kind {k}"))),
        };
        let components = b.u8()? as usize;
        let name = b.name()?;
        let count = b.u32()? as usize;
        if count > 3 * triangles || !kind.components_allowed(components) {
            return Err(c.malformed(format!(
                "{name:?}: {count} values of {components} components for {triangles} triangles"
            )));
        }
        let values = b.f32s(count * components)?;
        let corners = b
            .take(12 * triangles)?
            .chunks_exact(4)
            .map(|x| u32::from_le_bytes(x.try_into().expect("4")))
            .collect();
        Attribute::new(kind, name, components, values, corners).map_err(|e| c.malformed(e.problem))
    })
}

/// The `matl` payload of a materials document.
pub fn encode_materials(json: &str, z: &mut dyn Compress) -> std::io::Result<Vec<u8>> {
    stream::pack(json.as_bytes(), z)
}

/// Reads a `matl` chunk: UTF-8 text of at most [`MAX_MATERIALS`] bytes.
pub fn decode_materials(c: &Chunk) -> Result<String, DecodeError> {
    let raw = stream::unpack(c, 0, MAX_MATERIALS)?;
    String::from_utf8(raw).map_err(|_| c.malformed("materials not in UTF-8"))
}

/// The `imag` payload of one image (not compressed: image files are).
pub fn encode_image(image: &Image) -> Vec<u8> {
    let mut out = Vec::new();
    put_name(&mut out, &image.name);
    put_name(&mut out, &image.mime);
    match &image.data {
        ImageData::Embedded(bytes) => {
            out.push(0);
            out.extend_from_slice(bytes);
        }
        ImageData::External(uri) => {
            out.push(1);
            out.extend_from_slice(uri.as_bytes());
        }
    }
    out
}

/// Reads an `imag` chunk.
pub fn decode_image(c: &Chunk) -> Result<Image, DecodeError> {
    let mut b = Body {
        chunk: c,
        bytes: c.payload(),
        at: 0,
    };
    let name = b.name()?;
    let mime = b.name()?;
    let kind = b.u8()?;
    let rest = b.take(c.payload().len() - b.at)?.to_vec();
    let image = match kind {
        0 => {
            let image = Image::embedded(name, rest).map_err(|e| c.malformed(e.problem))?;
            if image.mime != mime {
                return Err(c.malformed(format!(
                    "declared {mime:?}, but the bytes are {}",
                    image.mime
                )));
            }
            image
        }
        1 => {
            let uri =
                String::from_utf8(rest).map_err(|_| c.malformed("an image path not in UTF-8"))?;
            Image::external(name, mime, uri).map_err(|e| c.malformed(e.problem))?
        }
        k => return Err(c.malformed(format!("image storage {k}"))),
    };
    Ok(image)
}

/// Collects a file's asset chunks as a decoder meets them (in the static part).
#[derive(Debug, Default)]
pub(crate) struct AssetReader {
    pub(crate) asset: Asset,
    seen_tracks: bool,
}

impl AssetReader {
    /// Takes in an asset chunk of a file of `frames` frames and `triangles` triangles;
    /// `false` when `c` is not one.
    pub(crate) fn take(
        &mut self,
        c: &Chunk,
        version: (u16, u16),
        frames: usize,
        triangles: usize,
    ) -> Result<bool, DecodeError> {
        let kind = c.kind();
        if ![TRAK, MESH, ATTR, MATL, IMAG].contains(&kind) {
            return Ok(false);
        }
        if version < (1, 4) {
            return Err(c.malformed(format!(
                "{} is a 1.4 chunk, in a file marked {}.{}",
                c.name(),
                version.0,
                version.1
            )));
        }
        let once = |present: bool| {
            if present {
                Err(c.malformed(format!("a second {} chunk", c.name())))
            } else {
                Ok(())
            }
        };
        let a = &mut self.asset;
        match kind {
            TRAK => {
                once(self.seen_tracks)?;
                self.seen_tracks = true;
                a.tracks = decode_tracks(c, frames)?;
            }
            MESH => {
                once(a.parts.is_some())?;
                a.parts = Some(decode_parts(c, triangles)?);
            }
            ATTR => a.attributes.push(decode_attribute(c, triangles, version)?),
            MATL => {
                once(a.materials.is_some())?;
                a.materials = Some(decode_materials(c)?);
            }
            _ => a.images.push(decode_image(c)?),
        }
        Ok(true)
    }
}

/// Tracks (`trak`, ancillary, 1.4).
pub const TRAK: [u8; 4] = *b"trak";
/// Meshes and per-face ids (`mesh`, ancillary, 1.4).
pub const MESH: [u8; 4] = *b"mesh";
/// A face-varying attribute (`attr`, ancillary, 1.4).
pub const ATTR: [u8; 4] = *b"attr";
/// Materials (`matl`, ancillary, 1.4).
pub const MATL: [u8; 4] = *b"matl";
/// An image (`imag`, ancillary, 1.4).
pub const IMAG: [u8; 4] = *b"imag";
