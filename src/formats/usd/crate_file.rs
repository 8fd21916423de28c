//! The binary form of a USD layer (`.usdc`, "crate" files, versions 0.4 to 0.10), read into the
//! same [`Layer`] as the text form.
//!
//! Layout (little-endian): an 88-byte bootstrap (`"PXR-USDC"`, version major/minor/patch, the
//! table of contents' offset), the table of contents (`u64 n`, then `n` sections: a 16-byte
//! name, `u64 start`, `u64 size`), and six sections: TOKENS (LZ4, NUL-separated), STRINGS (token
//! indices), FIELDS (a token and an 8-byte value representation each), FIELDSETS (runs of field
//! indices ended by `!0`), PATHS (a tree coded as path indices, element tokens and jumps) and
//! SPECS (path, field set and spec type). Integer arrays are delta-coded with 2-bit widths and
//! LZ4-compressed; a value representation carries a type, flags (array, inlined, compressed)
//! and a 48-bit payload (the value itself, or the offset of its bytes).
//!
//! Every count is checked against the bytes that could hold it and every offset against the
//! file before anything is allocated or read; LZ4 output is bounded by the size the section
//! declares.

use std::path::Path;

use super::crate_coding::{
    ARRAY, COMPRESSED, INLINED, MIN_COMPRESSED_ARRAY, PAYLOAD, SPEC_ATTRIBUTE, SPEC_PRIM,
    SPEC_PSEUDO_ROOT, SPEC_RELATIONSHIP, decode_ints, lz4_block, ty,
};
use super::{Attribute, Layer, Value, malformed};
use crate::formats::FormatError;

struct Crate<'a> {
    path: &'a Path,
    b: &'a [u8],
    version: (u8, u8),
    tokens: Vec<String>,
    strings: Vec<u32>,
}

impl<'a> Crate<'a> {
    fn bad(&self, detail: impl Into<String>) -> FormatError {
        malformed(self.path, detail)
    }

    fn bytes(&self, at: u64, n: u64) -> Result<&'a [u8], FormatError> {
        let end = at.checked_add(n).filter(|&e| e <= self.b.len() as u64);
        match end {
            Some(end) => Ok(&self.b[at as usize..end as usize]),
            None => Err(self.bad(format!(
                "{n} bytes at offset {at} run past the end of the file"
            ))),
        }
    }

    fn u64_at(&self, at: u64) -> Result<u64, FormatError> {
        Ok(u64::from_le_bytes(
            self.bytes(at, 8)?.try_into().expect("8"),
        ))
    }

    fn u32_at(&self, at: u64) -> Result<u32, FormatError> {
        Ok(u32::from_le_bytes(
            self.bytes(at, 4)?.try_into().expect("4"),
        ))
    }

    /// A count that `unit`-byte items after `at` must fit in the file.
    fn count_at(&self, at: u64, unit: u64) -> Result<u64, FormatError> {
        let n = self.u64_at(at)?;
        let room = (self.b.len() as u64).saturating_sub(at + 8) / unit.max(1);
        if n > room {
            return Err(self.bad(format!(
                "a count of {n} at offset {at}, more than the file holds"
            )));
        }
        Ok(n)
    }

    /// `u64 compressed size`, then a TfFastCompression buffer (a chunk count byte: 0 for one
    /// LZ4 block, else that many `i32 size` + block chunks) decoding to at most `limit` bytes.
    /// Returns the bytes and the offset after the buffer.
    fn compressed(&self, at: u64, limit: usize) -> Result<(Vec<u8>, u64), FormatError> {
        let size = self.u64_at(at)?;
        let data = self.bytes(at + 8, size)?;
        let bad = || self.bad(format!("bad compressed data at offset {at}"));
        let (&chunks, rest) = data.split_first().ok_or_else(bad)?;
        let out = if chunks == 0 {
            lz4_block(rest, limit).ok_or_else(bad)?
        } else {
            let mut out = Vec::new();
            let mut r = rest;
            for _ in 0..chunks {
                if r.len() < 4 {
                    return Err(bad());
                }
                let n = i32::from_le_bytes(r[..4].try_into().expect("4"));
                let n = usize::try_from(n)
                    .ok()
                    .filter(|&n| n <= r.len() - 4)
                    .ok_or_else(bad)?;
                let part = lz4_block(&r[4..4 + n], limit - out.len()).ok_or_else(bad)?;
                out.extend(part);
                r = &r[4 + n..];
            }
            out
        };
        Ok((out, at + 8 + size))
    }

    /// `count` integers coded by USD's integer compression (a common delta, 2-bit codes, then
    /// the other deltas at 8/16/32 bits, or 16/32/64 for 64-bit integers), after LZ4.
    fn ints(&self, at: u64, count: u64, wide: bool) -> Result<(Vec<i64>, u64), FormatError> {
        let w = if wide { 8 } else { 4 };
        let codes = count.div_ceil(4);
        // Bounded by what the section could decode to (LZ4 expands at most 255 times).
        if count > 255 * (self.b.len() as u64).saturating_sub(at) + 16 {
            return Err(self.bad(format!("{count} integers at offset {at}")));
        }
        let limit = (w + codes + w * count) as usize;
        if count == 0 {
            let size = self.u64_at(at)?;
            return Ok((Vec::new(), at + 8 + size));
        }
        let (buf, next) = self.compressed(at, limit)?;
        let out = decode_ints(&buf, count as usize, wide)
            .ok_or_else(|| self.bad(format!("bad integer coding at offset {at}")))?;
        Ok((out, next))
    }

    fn token(&self, index: u64) -> Result<&str, FormatError> {
        self.tokens
            .get(index as usize)
            .map(String::as_str)
            .ok_or_else(|| self.bad(format!("token {index} of {}", self.tokens.len())))
    }

    /// Token indices (u32 each) as a list of names.
    fn token_list(&self, raw: &[u8]) -> Result<Value, FormatError> {
        raw.chunks_exact(4)
            .map(|c| {
                let i = u32::from_le_bytes(c.try_into().expect("4")) as u64;
                self.token(i).map(|t| Value::Text(t.to_string()))
            })
            .collect::<Result<_, _>>()
            .map(Value::List)
    }

    /// An array's element count at `at` (and where its elements start).
    fn array_header(&self, at: u64) -> Result<(u64, u64), FormatError> {
        let mut at = at;
        if self.version < (0, 5) {
            at += 4;
        }
        if self.version < (0, 7) {
            Ok((self.u32_at(at)? as u64, at + 4))
        } else {
            Ok((self.u64_at(at)?, at + 8))
        }
    }

    /// `count` raw items of `unit` bytes at `at`, checked to be in the file.
    fn raw(&self, at: u64, count: u64, unit: u64) -> Result<&'a [u8], FormatError> {
        let n = count
            .checked_mul(unit)
            .ok_or_else(|| self.bad(format!("an array of {count} items")))?;
        self.bytes(at, n)
    }

    /// A value from its representation (arrays, scalars, inlined or not), as the text form
    /// would have it.
    /// The first target of a path list op (`targetPaths`): of its explicit, added, prepended
    /// or appended items, in the order the crate stores them (each list a `u64` count, then
    /// that many `u32` path indices); `None` for another value type or an empty list.
    fn first_target(
        &self,
        rep: u64,
        paths: &[Option<String>],
    ) -> Result<Option<String>, FormatError> {
        let ty = ((rep >> 48) & 0xff) as u8;
        if ty != ty::PATH_LIST_OP || rep & INLINED != 0 {
            return Ok(None);
        }
        let at = rep & PAYLOAD;
        let header = *self.bytes(at, 1)?.first().expect("1 byte");
        let mut pos = at + 1;
        // Explicit, added, prepended, appended, deleted, ordered.
        for (bit, targets) in [
            (2u8, true),
            (4, true),
            (32, true),
            (64, true),
            (8, false),
            (16, false),
        ] {
            if header & bit == 0 {
                continue;
            }
            let n = self.u64_at(pos)?;
            pos += 8;
            if targets && n > 0 {
                let index = self.u32_at(pos)? as usize;
                return Ok(paths.get(index).cloned().flatten());
            }
            pos = n
                .checked_mul(4)
                .and_then(|b| pos.checked_add(b))
                .ok_or_else(|| self.bad("a path list op runs past the file"))?;
        }
        Ok(None)
    }

    /// A field's value from its representation `rep`: type (bits 48..56), flags (array,
    /// inlined, compressed) and payload (an inlined value or an offset).
    fn value(&self, rep: u64) -> Result<Value, FormatError> {
        let ty = ((rep >> 48) & 0xff) as u8;
        let payload = rep & PAYLOAD;
        let (array, inlined, compressed) =
            (rep & ARRAY != 0, rep & INLINED != 0, rep & COMPRESSED != 0);
        let Some(shape) = numeric_shape(ty) else {
            return self.other_value(ty, payload, array, inlined, compressed);
        };
        let number = Number {
            size: shape.0,
            n: shape.1,
            kind: shape.2,
            quaternion: (16..=18).contains(&ty),
            matrix: (13..=15).contains(&ty),
        };
        match (array, inlined) {
            (false, true) => Ok(number.inlined(payload)),
            (false, false) => {
                Ok(number.element(self.bytes(payload, number.size * number.n as u64)?))
            }
            (true, _) => self.numeric_array(&number, payload, compressed),
        }
    }

    /// A numeric array at `payload` (0: empty): raw, or (compressed, at least 4 elements)
    /// integer-coded (0.5) or float-coded as integers or a lookup table (0.6).
    fn numeric_array(
        &self,
        number: &Number,
        payload: u64,
        compressed: bool,
    ) -> Result<Value, FormatError> {
        let Number {
            size,
            n,
            kind,
            quaternion,
            ..
        } = *number;
        let flat = |data: Vec<f64>| Value::Array { width: n, data };
        if payload == 0 {
            return Ok(flat(Vec::new()));
        }
        let (count, start) = self.array_header(payload)?;
        let integer = matches!(kind, Kind::I32 | Kind::U32 | Kind::I64 | Kind::U64) && n == 1;
        let float = matches!(kind, Kind::F16 | Kind::F32 | Kind::F64) && n == 1;
        if compressed && count >= MIN_COMPRESSED_ARRAY && integer && self.version >= (0, 5) {
            let (v, _) = self.ints(start, count, size == 8)?;
            return Ok(flat(v.into_iter().map(|x| x as f64).collect()));
        }
        if compressed && count >= MIN_COMPRESSED_ARRAY && float && self.version >= (0, 6) {
            let code = *self.bytes(start, 1)?.first().expect("1 byte");
            return match code {
                b'i' => {
                    let (v, _) = self.ints(start + 1, count, false)?;
                    Ok(flat(v.into_iter().map(|x| x as f64).collect()))
                }
                b't' => {
                    let lut_n = self.u32_at(start + 1)? as u64;
                    let lut = self.raw(start + 5, lut_n, size)?;
                    let lut: Vec<f64> = lut
                        .chunks_exact(size as usize)
                        .map(|c| kind.decode(c))
                        .collect();
                    let (ix, _) = self.ints(start + 5 + lut_n * size, count, false)?;
                    ix.into_iter()
                        .map(|i| {
                            lut.get(i as usize)
                                .copied()
                                .ok_or_else(|| self.bad("a compressed float outside its table"))
                        })
                        .collect::<Result<_, _>>()
                        .map(flat)
                }
                _ => Err(self.bad(format!("unknown float array coding {code}"))),
            };
        }
        let raw = self.raw(start, count, size * n as u64)?;
        let mut data = Vec::with_capacity(count as usize * n);
        for item in raw.chunks_exact((size * n as u64) as usize) {
            let at = data.len();
            data.extend(item.chunks_exact(size as usize).map(|c| kind.decode(c)));
            if quaternion {
                data[at..].rotate_right(1);
            }
        }
        Ok(flat(data))
    }

    /// Tokens, strings, token vectors and double vectors; anything else is
    /// [`Value::Other`].
    fn other_value(
        &self,
        ty: u8,
        payload: u64,
        array: bool,
        inlined: bool,
        compressed: bool,
    ) -> Result<Value, FormatError> {
        match ty {
            // Tokens and strings.
            10 | 11 if !array => {
                let index = if inlined {
                    payload & 0xffff_ffff
                } else {
                    self.u32_at(payload)? as u64
                };
                let index = if ty == 10 {
                    *self
                        .strings
                        .get(index as usize)
                        .ok_or_else(|| self.bad("a string index"))? as u64
                } else {
                    index
                };
                Ok(Value::Text(self.token(index)?.to_string()))
            }
            11 => {
                if payload == 0 {
                    return Ok(Value::List(Vec::new()));
                }
                let (count, start) = self.array_header(payload)?;
                self.token_list(self.raw(start, count, 4)?)
            }
            // A token vector (field values such as primChildren).
            41 => {
                let n = self.count_at(payload, 4)?;
                self.token_list(self.raw(payload + 8, n, 4)?)
            }
            // A double vector (time sample times).
            48 => {
                let (count, start) = self.array_header(payload)?;
                if compressed && count >= MIN_COMPRESSED_ARRAY && self.version >= (0, 6) {
                    let fake = (9u64 << 48) | ARRAY | COMPRESSED | payload;
                    return self.value(fake);
                }
                let raw = self.raw(start, count, 8)?;
                Ok(Value::Array {
                    width: 1,
                    data: raw.chunks_exact(8).map(|c| Kind::F64.decode(c)).collect(),
                })
            }
            _ => Ok(Value::Other),
        }
    }

    /// A TimeSamples value: (time, value) pairs.
    fn samples(&self, rep: u64) -> Result<Vec<(f64, Value)>, FormatError> {
        let at = rep & PAYLOAD;
        let jump = |pos: u64| -> Result<u64, FormatError> {
            let off = self.u64_at(pos)? as i64;
            pos.checked_add_signed(off)
                .filter(|&p| p < self.b.len() as u64)
                .ok_or_else(|| self.bad(format!("a time sample offset at {pos} leaves the file")))
        };
        let times_at = jump(at)?;
        let times = match self.value(self.u64_at(times_at)?)? {
            Value::Array { width: 1, data } => data,
            _ => return Err(self.bad("time sample times are not doubles")),
        };
        let values_at = jump(times_at + 8)?;
        let n = self.count_at(values_at, 8)?;
        if n as usize != times.len() {
            return Err(self.bad("time samples: as many times as values expected"));
        }
        let mut out = Vec::with_capacity(times.len());
        for (k, &t) in times.iter().enumerate() {
            if !t.is_finite() {
                return Err(self.bad("a time code"));
            }
            let rep = self.u64_at(values_at + 8 + 8 * k as u64)?;
            if (rep >> 48) & 0xff == 46 {
                return Err(self.bad("time samples inside time samples"));
            }
            out.push((t, self.value(rep)?));
        }
        out.sort_by(|a, b| a.0.total_cmp(&b.0));
        Ok(out)
    }
}

/// Component size in bytes, components, and kind of the numeric value types.
fn numeric_shape(ty: u8) -> Option<(u64, usize, Kind)> {
    match ty {
        1 => Some((1, 1, Kind::Bool)),
        2 => Some((1, 1, Kind::U8)),
        3 => Some((4, 1, Kind::I32)),
        4 => Some((4, 1, Kind::U32)),
        5 => Some((8, 1, Kind::I64)),
        6 => Some((8, 1, Kind::U64)),
        7 => Some((2, 1, Kind::F16)),
        8 => Some((4, 1, Kind::F32)),
        9 => Some((8, 1, Kind::F64)),
        13 => Some((8, 4, Kind::F64)),
        14 => Some((8, 9, Kind::F64)),
        15 => Some((8, 16, Kind::F64)),
        16 => Some((8, 4, Kind::F64)),
        17 => Some((4, 4, Kind::F32)),
        18 => Some((2, 4, Kind::F16)),
        19 => Some((8, 2, Kind::F64)),
        20 => Some((4, 2, Kind::F32)),
        21 => Some((2, 2, Kind::F16)),
        22 => Some((4, 2, Kind::I32)),
        23 => Some((8, 3, Kind::F64)),
        24 => Some((4, 3, Kind::F32)),
        25 => Some((2, 3, Kind::F16)),
        26 => Some((4, 3, Kind::I32)),
        27 => Some((8, 4, Kind::F64)),
        28 => Some((4, 4, Kind::F32)),
        29 => Some((2, 4, Kind::F16)),
        30 => Some((4, 4, Kind::I32)),
        _ => None,
    }
}

/// The shape of a numeric value type.
struct Number {
    size: u64,
    n: usize,
    kind: Kind,
    /// Stored (i, j, k, real); the text form writes (real, i, j, k).
    quaternion: bool,
    matrix: bool,
}

impl Number {
    /// One value from its bytes.
    fn element(&self, bytes: &[u8]) -> Value {
        let mut v: Vec<f64> = bytes
            .chunks_exact(self.size as usize)
            .map(|c| self.kind.decode(c))
            .collect();
        if self.quaternion {
            v.rotate_right(1);
        }
        if self.n == 1 {
            Value::Number(v[0])
        } else {
            Value::Tuple(v.into_iter().map(Value::Number).collect())
        }
    }

    /// A value inlined in the representation's low 32 bits.
    fn inlined(&self, payload: u64) -> Value {
        let Number {
            size,
            n,
            kind,
            matrix,
            ..
        } = *self;
        let low = (payload as u32).to_le_bytes();
        if n == 1 {
            // Doubles are inlined as floats.
            let kind = if kind == Kind::F64 { Kind::F32 } else { kind };
            let size = if matches!(kind, Kind::F32 | Kind::I32 | Kind::U32) {
                4
            } else {
                size.min(4)
            };
            return Value::Number(kind.decode(&low[..size as usize]));
        }
        // Vectors inlined as one signed byte a component; matrices as a diagonal.
        let bytes = low.map(|b| b as i8 as f64);
        if matrix {
            let d = (n as f64).sqrt() as usize;
            let mut m = vec![0.0; n];
            for k in 0..d.min(4) {
                m[k * d + k] = bytes[k];
            }
            return Value::Tuple(m.into_iter().map(Value::Number).collect());
        }
        Value::Tuple(
            bytes[..n.min(4)]
                .iter()
                .map(|&x| Value::Number(x))
                .collect(),
        )
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Kind {
    Bool,
    U8,
    I32,
    U32,
    I64,
    U64,
    F16,
    F32,
    F64,
}

impl Kind {
    fn decode(self, b: &[u8]) -> f64 {
        let le = |n: usize| {
            let mut a = [0u8; 8];
            a[..n.min(b.len())].copy_from_slice(&b[..n.min(b.len())]);
            a
        };
        match self {
            Kind::Bool | Kind::U8 => b.first().copied().unwrap_or(0) as f64,
            Kind::I32 => i32::from_le_bytes(le(4)[..4].try_into().expect("4")) as f64,
            Kind::U32 => u32::from_le_bytes(le(4)[..4].try_into().expect("4")) as f64,
            Kind::I64 => i64::from_le_bytes(le(8)) as f64,
            Kind::U64 => u64::from_le_bytes(le(8)) as f64,
            Kind::F16 => half(u16::from_le_bytes(le(2)[..2].try_into().expect("2"))),
            Kind::F32 => f32::from_le_bytes(le(4)[..4].try_into().expect("4")) as f64,
            Kind::F64 => f64::from_le_bytes(le(8)),
        }
    }
}

/// An IEEE half to f64.
fn half(h: u16) -> f64 {
    let sign = if h >> 15 == 1 { -1.0 } else { 1.0 };
    let exp = ((h >> 10) & 0x1f) as i32;
    let frac = (h & 0x3ff) as f64;
    sign * match exp {
        0 => frac * 2f64.powi(-24),
        31 if frac == 0.0 => f64::INFINITY,
        31 => f64::NAN,
        _ => (1.0 + frac / 1024.0) * 2f64.powi(exp - 15),
    }
}

/// Reads a crate file's specs into a [`Layer`].
pub(super) fn read_layer(path: &Path, b: &[u8]) -> Result<Layer, FormatError> {
    let mut c = Crate::bootstrap(path, b)?;
    let sections = c.sections()?;
    c.tokens = c.read_tokens(sections.at("TOKENS")?)?;
    c.strings = c.read_strings(sections.at("STRINGS")?)?;
    let fields = c.read_fields(sections.at("FIELDS")?)?;
    let fieldsets = c.read_fieldsets(sections.at("FIELDSETS")?)?;
    let paths = c.read_paths(sections.at("PATHS")?)?;
    c.read_specs(sections.at("SPECS")?, &fields, &fieldsets, &paths)
}

/// The table of contents: each section's name and offset.
struct Sections<'a> {
    path: &'a Path,
    list: Vec<(String, u64)>,
}

impl Sections<'_> {
    /// The offset of section `name`.
    fn at(&self, name: &str) -> Result<u64, FormatError> {
        self.list
            .iter()
            .find(|s| s.0 == name)
            .map(|s| s.1)
            .ok_or_else(|| malformed(self.path, format!("no {name} section")))
    }
}

/// What the specs add up to, for [`Layer::from_specs`].
#[derive(Default)]
struct Specs {
    metadata: Vec<(String, Value)>,
    prims: Vec<(String, String)>,
    attributes: Vec<(String, String, Attribute)>,
}

impl<'a> Crate<'a> {
    /// The bootstrap: a crate file's version, checked (0.4 to 0.10).
    fn bootstrap(path: &'a Path, b: &'a [u8]) -> Result<Crate<'a>, FormatError> {
        if b.len() < 88 {
            return Err(malformed(path, "shorter than a crate file's bootstrap"));
        }
        if b[8] != 0 || b[9] < 4 || b[9] > 10 {
            return Err(super::unsupported(
                path,
                format!(
                    "crate version {}.{}.{} (flatskin reads 0.4 to 0.10)",
                    b[8], b[9], b[10]
                ),
            ));
        }
        Ok(Crate {
            path,
            b,
            version: (b[8], b[9]),
            tokens: Vec::new(),
            strings: Vec::new(),
        })
    }

    /// `at` when it lies in the file: offsets from the file are checked before anything is
    /// added to them.
    fn inside(&self, at: u64) -> Result<u64, FormatError> {
        if at < self.b.len() as u64 {
            Ok(at)
        } else {
            Err(malformed(
                self.path,
                format!("offset {at} is past the end of the file"),
            ))
        }
    }

    /// The table of contents.
    fn sections(&self) -> Result<Sections<'a>, FormatError> {
        let toc = self.inside(self.u64_at(16)?)?;
        let sections_n = self.count_at(toc, 32)?;
        let mut list = Vec::new();
        for k in 0..sections_n {
            let at = toc + 8 + 32 * k;
            let name: String = self
                .bytes(at, 16)?
                .iter()
                .take_while(|&&x| x != 0)
                .map(|&x| x as char)
                .collect();
            list.push((name, self.inside(self.u64_at(at + 16)?)?));
        }
        Ok(Sections {
            path: self.path,
            list,
        })
    }

    /// TOKENS: count, decoded size, then the compressed NUL-separated names.
    fn read_tokens(&self, at: u64) -> Result<Vec<String>, FormatError> {
        let n_tokens = self.u64_at(at)?;
        let size = self.u64_at(at + 8)?;
        if size > 255 * self.b.len() as u64 {
            return Err(self.bad("a token table larger than the file can hold"));
        }
        let (names, _) = self.compressed(at + 16, size as usize)?;
        let mut tokens: Vec<String> = names
            .split(|&x| x == 0)
            .map(|s| String::from_utf8_lossy(s).into_owned())
            .collect();
        if names.last() == Some(&0) {
            tokens.pop();
        }
        if tokens.len() as u64 != n_tokens {
            return Err(self.bad(format!(
                "{n_tokens} tokens declared, {} found",
                tokens.len()
            )));
        }
        Ok(tokens)
    }

    /// STRINGS: token indices.
    fn read_strings(&self, at: u64) -> Result<Vec<u32>, FormatError> {
        let n = self.count_at(at, 4)?;
        Ok(self
            .raw(at + 8, n, 4)?
            .chunks_exact(4)
            .map(|x| u32::from_le_bytes(x.try_into().expect("4")))
            .collect())
    }

    /// FIELDS: token indices, then value representations.
    fn read_fields(&self, at: u64) -> Result<Vec<(i64, u64)>, FormatError> {
        let n_fields = self.u64_at(at)?;
        let (names, next) = self.ints(at + 8, n_fields, false)?;
        let limit = n_fields
            .checked_mul(8)
            .filter(|&l| l <= 255 * self.b.len() as u64)
            .ok_or_else(|| self.bad("too many fields"))?;
        let (reps, _) = self.compressed(next, limit as usize)?;
        if reps.len() as u64 != 8 * n_fields {
            return Err(self.bad("field values do not match the fields"));
        }
        Ok(names
            .iter()
            .zip(reps.chunks_exact(8))
            .map(|(&t, r)| (t, u64::from_le_bytes(r.try_into().expect("8"))))
            .collect())
    }

    /// FIELDSETS: runs of field indices, each ended by !0.
    fn read_fieldsets(&self, at: u64) -> Result<Vec<i64>, FormatError> {
        let n = self.u64_at(at)?;
        Ok(self.ints(at + 8, n, false)?.0)
    }

    /// PATHS: a tree, walked depth first with its sibling jumps, into each path's text.
    fn read_paths(&self, at: u64) -> Result<Vec<Option<String>>, FormatError> {
        let (c, path) = (self, self.path);
        let n_paths = c.count_at(at, 1)?;
        let n_encoded = c.u64_at(at + 8)?;
        let (path_index, next) = c.ints(at + 16, n_encoded, false)?;
        let (element, next) = c.ints(next, n_encoded, false)?;
        let (jumps, _) = c.ints(next, n_encoded, false)?;
        let mut paths: Vec<Option<String>> = vec![None; n_paths as usize];
        let bad_tree = || malformed(path, "a broken path tree");
        let mut pending: Vec<(usize, Option<String>)> = vec![(0, None)];
        let mut steps = 0usize;
        while let Some((mut k, mut parent)) = pending.pop() {
            loop {
                steps += 1;
                if k >= n_encoded as usize || steps > 4 * n_encoded as usize + 4 {
                    return Err(bad_tree());
                }
                let slot = usize::try_from(path_index[k])
                    .ok()
                    .filter(|&s| s < paths.len())
                    .ok_or_else(bad_tree)?;
                let this = match &parent {
                    None => "/".to_string(),
                    Some(p) => {
                        let e = element[k];
                        let name = c.token(e.unsigned_abs())?;
                        if e < 0 {
                            format!("{p}.{name}")
                        } else if name.starts_with('{') {
                            format!("{p}{name}")
                        } else if p == "/" {
                            format!("/{name}")
                        } else {
                            format!("{p}/{name}")
                        }
                    }
                };
                paths[slot] = Some(this.clone());
                let j = jumps[k];
                let (child, sibling) = (j > 0 || j == -1, j >= 0);
                if child {
                    if sibling {
                        let s = k.checked_add(j as usize).ok_or_else(bad_tree)?;
                        pending.push((s, parent.clone()));
                    }
                    parent = Some(this);
                    k += 1;
                } else if sibling {
                    k += 1;
                } else {
                    break;
                }
            }
        }

        Ok(paths)
    }

    /// The fields of the spec whose field sets start at `set`: a run up to the !0 marker.
    fn spec_fields(
        &self,
        set: i64,
        fields: &[(i64, u64)],
        fieldsets: &[i64],
    ) -> Result<Vec<(String, u64)>, FormatError> {
        let mut spec_fields = Vec::new();
        let mut k = usize::try_from(set).map_err(|_| self.bad("a field set index"))?;
        loop {
            let f = *fieldsets
                .get(k)
                .ok_or_else(|| self.bad("a field set runs past its section"))?;
            if f as u32 == u32::MAX {
                break;
            }
            let (t, rep) = *fields
                .get(f as usize)
                .ok_or_else(|| self.bad("a field index"))?;
            spec_fields.push((self.token(t as u64)?.to_string(), rep));
            k += 1;
        }
        Ok(spec_fields)
    }

    /// SPECS: each spec's path, field set and type, into the layer's metadata, prims and
    /// attributes.
    fn read_specs(
        &self,
        at: u64,
        fields: &[(i64, u64)],
        fieldsets: &[i64],
        paths: &[Option<String>],
    ) -> Result<Layer, FormatError> {
        let n_specs = self.u64_at(at)?;
        let (spec_path, next) = self.ints(at + 8, n_specs, false)?;
        let (spec_set, next) = self.ints(next, n_specs, false)?;
        let (spec_type, _) = self.ints(next, n_specs, false)?;
        let mut specs = Specs::default();
        for s in 0..n_specs as usize {
            let p = usize::try_from(spec_path[s])
                .ok()
                .and_then(|p| paths.get(p).cloned().flatten())
                .ok_or_else(|| self.bad("a spec names no path"))?;
            let spec_fields = self.spec_fields(spec_set[s], fields, fieldsets)?;
            self.add_spec(&mut specs, spec_type[s] as u32, p, &spec_fields, paths)?;
        }
        Layer::from_specs(self.path, specs.metadata, specs.prims, specs.attributes)
    }

    /// One spec of `kind` at path `p`, with its fields, into `specs`.
    fn add_spec(
        &self,
        specs: &mut Specs,
        kind: u32,
        p: String,
        spec_fields: &[(String, u64)],
        paths: &[Option<String>],
    ) -> Result<(), FormatError> {
        let c = self;
        let (metadata, prims, attributes) =
            (&mut specs.metadata, &mut specs.prims, &mut specs.attributes);
        let field = |name: &str| spec_fields.iter().find(|f| f.0 == name).map(|f| f.1);
        match kind {
            SPEC_PSEUDO_ROOT => {
                for (name, rep) in spec_fields {
                    if matches!(
                        name.as_str(),
                        "upAxis" | "timeCodesPerSecond" | "startTimeCode" | "endTimeCode"
                    ) {
                        metadata.push((name.clone(), c.value(*rep)?));
                    }
                }
            }
            SPEC_PRIM => {
                let kind = match field("typeName") {
                    Some(rep) => match c.value(rep)? {
                        Value::Text(t) => t,
                        _ => String::new(),
                    },
                    None => String::new(),
                };
                prims.push((p, kind));
            }
            SPEC_ATTRIBUTE => {
                let Some((prim, name)) = p.rsplit_once('.') else {
                    return Ok(());
                };
                let mut a = Attribute::default();
                if let Some(rep) = field("default") {
                    a.default = Some(c.value(rep)?);
                }
                if let Some(rep) = field("timeSamples") {
                    a.samples = c.samples(rep)?;
                }
                if let Some(rep) = field("interpolation")
                    && let Value::Text(t) = c.value(rep)?
                {
                    a.interpolation = Some(t);
                }
                attributes.push((prim.to_string(), name.to_string(), a));
            }
            SPEC_RELATIONSHIP => {
                // Kept as the text reader keeps it: `rel:NAME` holding its first target.
                let Some((prim, name)) = p.rsplit_once('.') else {
                    return Ok(());
                };
                if let Some(rep) = field("targetPaths")
                    && let Some(target) = c.first_target(rep, paths)?
                {
                    let a = Attribute {
                        default: Some(Value::Path(target)),
                        ..Attribute::default()
                    };
                    attributes.push((prim.to_string(), format!("rel:{name}"), a));
                }
            }
            _ => {}
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn halves() {
        assert_eq!(half(0x3c00), 1.0);
        assert_eq!(half(0xc000), -2.0);
        assert_eq!(half(0x3555), 0.333251953125);
    }
}
