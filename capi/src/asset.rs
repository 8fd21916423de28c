//! The asset a file carries besides the rig (format 1.4): its description as JSON, and the
//! arrays of its attributes, face materials and images.

use crate::{FSK_ERROR, FSK_NEED_DATA, FskDecoder, decoder};
use flatskin_player::{Asset, Header, ImageData, TrackTiming};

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

/// `x` as a JSON number (0 for what JSON cannot hold; the reader refuses non-finite times).
fn json_number(x: f32) -> String {
    if x.is_finite() {
        format!("{x}")
    } else {
        "0".into()
    }
}

/// A track as a JSON object.
fn track_json(t: &flatskin_player::Track) -> String {
    let timing = match t.timing() {
        TrackTiming::Uniform { fps, start } => format!(
            r#""fps":{},"start":{},"times":null"#,
            json_number(*fps),
            json_number(*start)
        ),
        TrackTiming::Times(times) => {
            let keys: Vec<String> = times.iter().map(|x| json_number(*x)).collect();
            format!(
                r#""fps":0,"start":{},"times":[{}]"#,
                json_number(times[0]),
                keys.join(",")
            )
        }
    };
    format!(
        r#"{{"name":{},"first":{},"frames":{},{timing}}}"#,
        json_string(t.name()),
        t.first(),
        t.frames()
    )
}

/// The description [`fsk_describe`] writes.
fn describe(header: &Header, a: &Asset) -> String {
    let codings = header.codings();
    let tracks: Vec<String> = a.tracks().iter().map(track_json).collect();
    let meshes: Vec<String> = a.parts().map_or(Vec::new(), |p| {
        p.names().iter().map(|n| json_string(n)).collect()
    });
    let attributes: Vec<String> = a
        .attributes()
        .iter()
        .map(|x| {
            let kind = x.kind().name();
            format!(
                r#"{{"name":{},"kind":"{kind}","components":{}}}"#,
                json_string(x.name()),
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
                ImageData::External(u) => json_string(u),
            };
            format!(
                r#"{{"name":{},"mime":{},"uri":{uri}}}"#,
                json_string(i.name()),
                json_string(i.mime())
            )
        })
        .collect();
    format!(
        concat!(
            r#"{{"codings":{{"weights":"{}","matrices":"{}","rest":"{}"}},"up":"{}","#,
            r#""tracks":[{}],"meshes":[{}],"attributes":[{}],"materials":{},"images":[{}]}}"#
        ),
        codings.weights.name(),
        codings.matrices.name(),
        codings.rest.name(),
        if header.z_up() { "Z" } else { "Y" },
        tracks.join(","),
        meshes.join(","),
        attributes.join(","),
        a.materials().unwrap_or("null"),
        images.join(",")
    )
}

/// Copies the file's description, as JSON (UTF-8, no terminating zero), into `buf` (at most
/// `cap` bytes) and returns its full length, or [`FSK_NEED_DATA`] before the rig is in.
///
/// The object has `codings` (the names of the `weights`, `matrices` and `rest` codings), `up`
/// (`"Z"` when the file says its coordinates are Z up, format 1.5, else `"Y"`),
/// `tracks` (`name`, `first` frame, `frames`, and `fps` with `start`, or every key time in
/// `times`), `meshes` (names), `attributes` (`name`, `kind` `uv` (glTF's texture
/// coordinates, V down from the image's top) / `uv_up` (USD's and Alembic's, V up from its
/// bottom; format 1.5) / `color` / `normal`, `components`; their arrays by index from [`fsk_attribute_values`] and
/// [`fsk_attribute_corners`]), `materials` (the glTF 2.0 materials document, or null) and
/// `images` (`name`, `mime`, an external `uri` or null; bytes from [`fsk_image_bytes`]).
/// The lists are empty for a file older than format 1.4.
///
/// # Safety
/// `d` is a live decoder; `buf` points at `cap` writable bytes (or `cap` is 0).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_describe(d: *mut FskDecoder, buf: *mut u8, cap: usize) -> i64 {
    let Some(d) = decoder(d) else {
        return FSK_ERROR;
    };
    let (Some(header), true) = (d.inner.header(), d.inner.has_rig()) else {
        return FSK_NEED_DATA;
    };
    let text = describe(header, d.inner.asset());
    if !buf.is_null() {
        // SAFETY: the caller guarantees cap writable bytes at buf.
        unsafe { std::ptr::copy_nonoverlapping(text.as_ptr(), buf, text.len().min(cap)) };
    }
    text.len() as i64
}

/// `items`' start, with its length written to `len` (null and 0 for none).
///
/// # Safety
/// `len` points at a writable usize, or is null.
unsafe fn array<T>(items: Option<&[T]>, len: *mut usize) -> *const T {
    let (ptr, n) = items.map_or((std::ptr::null(), 0), |s| (s.as_ptr(), s.len()));
    if !len.is_null() {
        // SAFETY: per the contract.
        unsafe { *len = n };
    }
    ptr
}

/// Attribute `i`'s distinct values (`components` f32 each, see [`fsk_describe`]) with their
/// count of f32 in `*len`; null for no such attribute. Valid until the decoder is freed.
///
/// # Safety
/// `d` is a live decoder; `len` points at a writable usize (or is null).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_attribute_values(
    d: *mut FskDecoder,
    i: usize,
    len: *mut usize,
) -> *const f32 {
    let values = decoder(d).and_then(|d| d.inner.asset().attributes().get(i).map(|a| a.values()));
    // SAFETY: per the contract.
    unsafe { array(values, len) }
}

/// Attribute `i`'s value index at every triangle corner (3T: corner `c` of triangle `t` at
/// `3t + c`), with 3T in `*len`; null for no such attribute.
///
/// # Safety
/// `d` is a live decoder; `len` points at a writable usize (or is null).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_attribute_corners(
    d: *mut FskDecoder,
    i: usize,
    len: *mut usize,
) -> *const u32 {
    let corners = decoder(d).and_then(|d| d.inner.asset().attributes().get(i).map(|a| a.corners()));
    // SAFETY: per the contract.
    unsafe { array(corners, len) }
}

/// Each triangle's material (an index into the description's `materials.materials`; 65535:
/// none), with T in `*len`; null when the file names no meshes.
///
/// # Safety
/// `d` is a live decoder; `len` points at a writable usize (or is null).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_face_materials(d: *mut FskDecoder, len: *mut usize) -> *const u16 {
    let faces = decoder(d).and_then(|d| d.inner.asset().parts().map(|p| p.face_material()));
    // SAFETY: per the contract.
    unsafe { array(faces, len) }
}

/// Image `i`'s bytes (PNG or JPEG) with their count in `*len`; null for an external image
/// (its `uri` is in the description) or no such image.
///
/// # Safety
/// `d` is a live decoder; `len` points at a writable usize (or is null).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_image_bytes(
    d: *mut FskDecoder,
    i: usize,
    len: *mut usize,
) -> *const u8 {
    let image = decoder(d).and_then(|d| match d.inner.asset().images().get(i)?.data() {
        ImageData::Embedded(b) => Some(b.as_slice()),
        ImageData::External(_) => None,
    });
    // SAFETY: per the contract.
    unsafe { array(image, len) }
}
