//! The web player's bindings: `flatskin-player`'s push decoder as a JavaScript class
//! (wasm-bindgen). JavaScript feeds the bytes of a `fetch` stream as they arrive and takes out
//! each frame's handle matrices (for GPU skinning) or skinned positions. Errors are thrown as
//! JavaScript `Error`s carrying the decoder's message.

use flatskin_player::{
    Affine, DecodeError, IndexEntry, Limits, Next, StreamDecoder, Weights, decoder,
};
use wasm_bindgen::prelude::*;

fn js(e: DecodeError) -> JsError {
    JsError::new(&e.to_string())
}

/// `s` as a JSON string.
fn json_string(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if (c as u32) < 0x20 => out.push_str(&format!("\\u{:04x}", c as u32)),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// Frame index results of [`FskDecoder::next_handles`] and friends.
const NEED_DATA: i32 = -1;
const END: i32 = -2;

/// A streaming `.fsk` decoder.
#[wasm_bindgen]
pub struct FskDecoder {
    inner: StreamDecoder,
    matrices: Vec<Affine>,
    positions: Vec<[f32; 3]>,
}

#[wasm_bindgen]
impl FskDecoder {
    /// A decoder; `max_bytes` bounds what a file may make it allocate (0: 1 GiB).
    #[wasm_bindgen(constructor)]
    pub fn new(max_bytes: f64) -> FskDecoder {
        let mut limits = Limits::default();
        if max_bytes > 0.0 {
            limits.max_bytes = max_bytes.min(usize::MAX as f64) as usize;
        }
        FskDecoder {
            inner: StreamDecoder::new(limits.into()),
            matrices: Vec::new(),
            positions: Vec::new(),
        }
    }

    /// Feeds the next bytes of the file (any size). Throws on a broken stream; frames before
    /// the break can still be taken out.
    pub fn push(&mut self, bytes: &[u8]) -> Result<(), JsError> {
        self.inner.push(bytes).map_err(js)
    }

    /// The input has ended; throws when the stream stopped before its end.
    pub fn finish(&mut self) -> Result<(), JsError> {
        self.inner.finish().map_err(js)
    }

    /// True once the header is in.
    #[wasm_bindgen(getter, js_name = hasHeader)]
    pub fn has_header(&self) -> bool {
        self.inner.header().is_some()
    }

    /// True once the rest pose, weights and triangles are in.
    #[wasm_bindgen(getter, js_name = hasRig)]
    pub fn has_rig(&self) -> bool {
        self.inner.has_rig()
    }

    /// True when the file has a position layer (known with the rig): its frames are then the
    /// layer's positions (`nextFrame`), and the rig is only what they were predicted from.
    #[wasm_bindgen(getter, js_name = hasPositions)]
    pub fn has_positions(&self) -> bool {
        self.inner.has_position_layer()
    }

    fn count(&self, f: impl Fn(&flatskin_player::Header) -> usize) -> u32 {
        self.inner.header().map_or(0, |h| f(h) as u32)
    }

    /// N (0 before the header).
    #[wasm_bindgen(getter)]
    pub fn vertices(&self) -> u32 {
        self.count(|h| h.vertices())
    }

    /// P.
    #[wasm_bindgen(getter)]
    pub fn frames(&self) -> u32 {
        self.count(|h| h.frames())
    }

    /// h.
    #[wasm_bindgen(getter)]
    pub fn handles(&self) -> u32 {
        self.count(|h| h.handles())
    }

    /// Frames per group.
    #[wasm_bindgen(getter, js_name = framesPerGroup)]
    pub fn frames_per_group(&self) -> u32 {
        self.count(|h| h.frames_per_group())
    }

    /// T, triangles.
    #[wasm_bindgen(getter, js_name = triangleCount)]
    pub fn triangle_count(&self) -> u32 {
        self.count(|h| h.triangles())
    }

    /// Frames per second (0 or less: unknown).
    #[wasm_bindgen(getter)]
    pub fn fps(&self) -> f32 {
        self.inner.header().map_or(0.0, |h| h.timing().fps)
    }

    /// The weight coding's name (`dense-f32`, `sparse-quantised`).
    #[wasm_bindgen(getter, js_name = weightCoding)]
    pub fn weight_coding(&self) -> String {
        self.inner
            .header()
            .map_or(String::new(), |h| h.codings().weights.name().into())
    }

    /// K: weight slots per vertex as stored (h for dense weights).
    #[wasm_bindgen(getter)]
    pub fn influences(&self) -> u32 {
        match self.inner.weights() {
            Some(Weights::Sparse { influences, .. }) => influences as u32,
            _ => self.handles(),
        }
    }

    /// Rest positions, 3N floats.
    pub fn rest(&self) -> Vec<f32> {
        self.inner
            .rest()
            .map_or(Vec::new(), |r| r.iter().flatten().copied().collect())
    }

    /// Triangles, 3T indices (empty without topology).
    pub fn triangles(&self) -> Vec<u32> {
        self.inner
            .triangles()
            .map_or(Vec::new(), |t| t.iter().flatten().copied().collect())
    }

    /// Weight slots, K per vertex (N x K handle indices): for dense weights, 0..h for every
    /// vertex.
    #[wasm_bindgen(js_name = slotHandles)]
    pub fn slot_handles(&self) -> Vec<u32> {
        match self.inner.weights() {
            None => Vec::new(),
            Some(Weights::Sparse { handles, .. }) => handles.to_vec(),
            Some(Weights::Dense(w)) => {
                let h = self.handles() as usize;
                (0..w.len()).map(|k| (k % h.max(1)) as u32).collect()
            }
        }
    }

    /// Weight slots' values, N x K.
    #[wasm_bindgen(js_name = slotWeights)]
    pub fn slot_weights(&self) -> Vec<f32> {
        match self.inner.weights() {
            None => Vec::new(),
            Some(Weights::Sparse { values, .. }) => values.to_vec(),
            Some(Weights::Dense(w)) => w.to_vec(),
        }
    }

    /// The file's asset (format 1.4) as JSON, once the rig is in: `tracks` (name, first frame,
    /// frames, `fps` and `start` or every key time in `times`), `meshes` (names), `attributes`
    /// (name, kind `uv`/`color`/`normal`, components), `materials` (the glTF 2.0 materials
    /// document, or null) and `images` (name, media type, external `uri` or null). Empty lists
    /// for older files.
    pub fn asset(&self) -> String {
        use flatskin_player::{AttributeKind, ImageData, TrackTiming};
        let a = self.inner.asset();
        let text = json_string;
        let number = |x: f32| {
            if x.is_finite() {
                format!("{x}")
            } else {
                "0".into()
            }
        };
        let tracks: Vec<String> = a
            .tracks()
            .iter()
            .map(|t| {
                let timing = match t.timing() {
                    TrackTiming::Uniform { fps, start } => {
                        format!(
                            r#""fps":{},"start":{},"times":null"#,
                            number(*fps),
                            number(*start)
                        )
                    }
                    TrackTiming::Times(times) => format!(
                        r#""fps":0,"start":{},"times":[{}]"#,
                        number(times[0]),
                        times
                            .iter()
                            .map(|x| number(*x))
                            .collect::<Vec<_>>()
                            .join(",")
                    ),
                };
                format!(
                    r#"{{"name":{},"first":{},"frames":{},{timing}}}"#,
                    text(t.name()),
                    t.first(),
                    t.frames()
                )
            })
            .collect();
        let meshes: Vec<String> = a
            .parts()
            .map_or(Vec::new(), |p| p.names().iter().map(|n| text(n)).collect());
        let attributes: Vec<String> = a
            .attributes()
            .iter()
            .map(|x| {
                let kind = match x.kind() {
                    AttributeKind::TexCoord => "uv",
                    AttributeKind::Color => "color",
                    AttributeKind::Normal => "normal",
                };
                format!(
                    r#"{{"name":{},"kind":"{kind}","components":{}}}"#,
                    text(x.name()),
                    x.components()
                )
            })
            .collect();
        let images: Vec<String> = a
            .images()
            .iter()
            .map(|i| {
                let uri = match i.data() {
                    ImageData::Embedded(_) => "null".to_string(),
                    ImageData::External(u) => text(u),
                };
                format!(
                    r#"{{"name":{},"mime":{},"uri":{uri}}}"#,
                    text(i.name()),
                    text(i.mime())
                )
            })
            .collect();
        format!(
            r#"{{"tracks":[{}],"meshes":[{}],"attributes":[{}],"materials":{},"images":[{}]}}"#,
            tracks.join(","),
            meshes.join(","),
            attributes.join(","),
            a.materials().unwrap_or("null"),
            images.join(",")
        )
    }

    /// Attribute `i`'s distinct values (`components` floats each).
    #[wasm_bindgen(js_name = attributeValues)]
    pub fn attribute_values(&self, i: usize) -> Vec<f32> {
        self.inner
            .asset()
            .attributes()
            .get(i)
            .map_or(Vec::new(), |a| a.values().to_vec())
    }

    /// Attribute `i`'s value index at every corner (3 per triangle).
    #[wasm_bindgen(js_name = attributeCorners)]
    pub fn attribute_corners(&self, i: usize) -> Vec<u32> {
        self.inner
            .asset()
            .attributes()
            .get(i)
            .map_or(Vec::new(), |a| a.corners().to_vec())
    }

    /// Each triangle's material (65535: none; empty without meshes).
    #[wasm_bindgen(js_name = faceMaterials)]
    pub fn face_materials(&self) -> Vec<u16> {
        self.inner
            .asset()
            .parts()
            .map_or(Vec::new(), |p| p.face_material().to_vec())
    }

    /// Image `i`'s bytes (empty for an external image).
    #[wasm_bindgen(js_name = imageBytes)]
    pub fn image_bytes(&self, i: usize) -> Vec<u8> {
        match self.inner.asset().images().get(i).map(|i| i.data()) {
            Some(flatskin_player::ImageData::Embedded(b)) => b.clone(),
            _ => Vec::new(),
        }
    }

    /// The offset right after the rig's chunks (-1 before the rig is in).
    #[wasm_bindgen(getter, js_name = rigEnd)]
    pub fn rig_end(&self) -> f64 {
        self.inner.rig_end().map_or(-1.0, |x| x as f64)
    }

    /// The next frame's h matrices (12h floats, row-major 3x4 each) into `out`: returns the
    /// frame's index, -1 when its group has not arrived, -2 after the last frame; throws on
    /// errors.
    #[wasm_bindgen(js_name = nextHandles)]
    pub fn next_handles(&mut self, out: &mut [f32]) -> Result<i32, JsError> {
        let h = self.handles() as usize;
        self.matrices.resize(h, [0.0; 12]);
        let r = self.inner.next_handles(&mut self.matrices).map_err(js)?;
        Ok(match r {
            Next::Frame(p) => {
                if out.len() != 12 * h {
                    return Err(JsError::new(&format!(
                        "a buffer of {} floats for {h} matrices",
                        out.len()
                    )));
                }
                out.copy_from_slice(self.matrices.as_flattened());
                p as i32
            }
            Next::NeedData => NEED_DATA,
            Next::End => END,
        })
    }

    /// Skins the next frame into `out` (3N floats): returns the frame's index, -1 when its
    /// group has not arrived, -2 after the last frame; throws on errors.
    #[wasm_bindgen(js_name = nextFrame)]
    pub fn next_frame(&mut self, out: &mut [f32]) -> Result<i32, JsError> {
        let n = self.vertices() as usize;
        if out.len() != 3 * n {
            return Err(JsError::new(&format!(
                "a buffer of {} floats for {n} positions",
                out.len()
            )));
        }
        self.positions.resize(n, [0.0; 3]);
        Ok(
            match self.inner.next_frame(&mut self.positions).map_err(js)? {
                Next::Frame(p) => {
                    out.copy_from_slice(self.positions.as_flattened());
                    p as i32
                }
                Next::NeedData => NEED_DATA,
                Next::End => END,
            },
        )
    }

    /// Skins h matrices (12h floats) with the rig into `out` (3N floats).
    pub fn skin(&mut self, matrices: &[f32], out: &mut [f32]) -> Result<(), JsError> {
        let (n, h) = (self.vertices() as usize, self.handles() as usize);
        if matrices.len() != 12 * h || out.len() != 3 * n {
            return Err(JsError::new(&format!(
                "{} matrix floats and {} position floats for {h} handles and {n} vertices",
                matrices.len(),
                out.len()
            )));
        }
        self.matrices.clear();
        self.matrices.extend(
            matrices
                .chunks_exact(12)
                .map(|m| <Affine>::try_from(m).expect("12 floats")),
        );
        self.positions.resize(n, [0.0; 3]);
        self.inner
            .skin(&self.matrices, &mut self.positions)
            .map_err(js)?;
        out.copy_from_slice(self.positions.as_flattened());
        Ok(())
    }

    /// The bytes pushed from now on start at the group at `offset` whose first frame is
    /// `first_frame` (a byte range fetched with the index); `frame` is handed out next.
    #[wasm_bindgen(js_name = seekToGroup)]
    pub fn seek_to_group(
        &mut self,
        first_frame: u32,
        offset: f64,
        frame: u32,
    ) -> Result<(), JsError> {
        let entry = IndexEntry {
            first_frame,
            offset: offset as u64,
        };
        self.inner.seek_to_group(entry, frame as usize).map_err(js)
    }
}

/// The offset of the `indx` chunk from a file's last 20 bytes (its `FEND`), or -1 without an
/// index.
#[wasm_bindgen(js_name = parseTail)]
pub fn parse_tail(tail: &[u8], file_len: f64) -> Result<f64, JsError> {
    Ok(decoder::parse_tail(tail, file_len as u64)
        .map_err(js)?
        .map_or(-1.0, |x| x as f64))
}

/// The entries of an `indx` chunk (the chunk's bytes, read at `offset`): first frame, then
/// offset, for every group.
#[wasm_bindgen(js_name = parseIndex)]
pub fn parse_index(bytes: &[u8], offset: f64) -> Result<Vec<f64>, JsError> {
    Ok(decoder::parse_index(bytes, offset as u64)
        .map_err(js)?
        .iter()
        .flat_map(|e| [e.first_frame as f64, e.offset as f64])
        .collect())
}
