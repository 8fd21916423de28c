//! glTF 2.0's byte-level pieces, shared by the reader ([`super::gltf`]) and the exporter
//! ([`crate::export::gltf`]), each side beside the other: base64 for `data:` URIs, the GLB
//! container (header, `JSON` and `BIN\0` chunks), and accessor component types.

/// GLB's magic, its first four bytes.
pub(crate) const GLB_MAGIC: &[u8; 4] = b"glTF";
/// The GLB container version this crate reads and writes.
pub(crate) const GLB_VERSION: u32 = 2;
/// The `JSON` chunk's type, as a little-endian u32.
pub(crate) const JSON_CHUNK: u32 = 0x4E4F_534A;
/// The `BIN\0` chunk's type, as a little-endian u32.
pub(crate) const BIN_CHUNK: u32 = 0x004E_4942;
/// GLB's header: magic, version, total length.
pub(crate) const GLB_HEADER: usize = 12;

/// Accessor component types (glTF 2.0, 3.6.2.2) the exporter writes.
pub(crate) const UNSIGNED_SHORT: u32 = 5123;
/// 32-bit unsigned integers.
pub(crate) const UNSIGNED_INT: u32 = 5125;
/// 32-bit floats.
pub(crate) const FLOAT: u32 = 5126;

const TABLE: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";

/// Standard base64 with padding (RFC 4648); [`base64_decode`] reads it.
pub(crate) fn base64_encode(bytes: &[u8]) -> String {
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            *chunk.get(1).unwrap_or(&0),
            *chunk.get(2).unwrap_or(&0),
        ];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for k in 0..4 {
            if k <= chunk.len() {
                out.push(TABLE[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// Decodes standard base64 (RFC 4648, with or without padding; the URL-safe alphabet's two
/// letters too); `None` for any other character. [`base64_encode`] writes it.
pub(crate) fn base64_decode(text: &str) -> Option<Vec<u8>> {
    let mut out = Vec::with_capacity(text.len() / 4 * 3);
    let mut acc = 0u32;
    let mut bits = 0;
    for c in text.bytes() {
        let v = match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' | b'-' => 62,
            b'/' | b'_' => 63,
            b'=' => break,
            b'\r' | b'\n' | b' ' => continue,
            _ => return None,
        };
        acc = (acc << 6) | v as u32;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
        }
    }
    Some(out)
}

/// A GLB file: the header, the JSON chunk (padded with spaces to 4 bytes) and the binary
/// chunk (`bin`, which the caller has padded to 4 bytes); [`glb_chunks`] reads it.
pub(crate) fn write_glb(json: &[u8], bin: &[u8]) -> Vec<u8> {
    let mut text = json.to_vec();
    while !text.len().is_multiple_of(4) {
        text.push(b' ');
    }
    let total = GLB_HEADER + 8 + text.len() + 8 + bin.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(GLB_MAGIC);
    out.extend_from_slice(&GLB_VERSION.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(text.len() as u32).to_le_bytes());
    out.extend_from_slice(&JSON_CHUNK.to_le_bytes());
    out.extend_from_slice(&text);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(&BIN_CHUNK.to_le_bytes());
    out.extend_from_slice(bin);
    out
}

/// Why GLB bytes could not be split into chunks.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum GlbError {
    /// Fewer bytes than the header and one chunk header.
    Truncated(usize),
    /// A container version other than 2.
    Version(u32),
    /// Anything else, in words.
    Malformed(String),
}

/// The chunks of a GLB file (written by [`write_glb`]): its `JSON` chunk and its `BIN\0`
/// chunk, when there is one. `bytes` starts with [`GLB_MAGIC`].
pub(crate) fn glb_chunks(bytes: &[u8]) -> Result<(&[u8], Option<&[u8]>), GlbError> {
    if bytes.len() < GLB_HEADER + 8 {
        return Err(GlbError::Truncated(bytes.len()));
    }
    let u = |i: usize| u32::from_le_bytes(bytes[i..i + 4].try_into().expect("4 bytes"));
    if u(4) != GLB_VERSION {
        return Err(GlbError::Version(u(4)));
    }
    if u(8) as usize != bytes.len() {
        return Err(GlbError::Malformed(format!(
            "the header says {} bytes, the file has {}",
            u(8),
            bytes.len()
        )));
    }
    let mut chunks = Vec::new();
    let mut at = GLB_HEADER;
    while at + 8 <= bytes.len() {
        let n = u(at) as usize;
        let kind = u(at + 4);
        let end = (at + 8)
            .checked_add(n)
            .filter(|&e| e <= bytes.len())
            .ok_or_else(|| GlbError::Malformed(format!("chunk at {at} runs past the end")))?;
        chunks.push((kind, &bytes[at + 8..end]));
        at = end;
    }
    let json = chunks
        .iter()
        .find(|c| c.0 == JSON_CHUNK)
        .ok_or_else(|| GlbError::Malformed("no JSON chunk".into()))?;
    let bin = chunks.iter().find(|c| c.0 == BIN_CHUNK).map(|c| c.1);
    Ok((json.1, bin))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_rfc_4648_vectors() {
        for (plain, coded) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64_encode(plain.as_bytes()), coded);
            assert_eq!(base64_decode(coded).unwrap(), plain.as_bytes());
        }
    }
}
