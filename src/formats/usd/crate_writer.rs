//! The binary form of a USD layer written (`.usdc`, crate version 0.8.0), beside its reader
//! [`super::crate_file`], from the stage `usd_out.rs` describes.
//!
//! Values go out as they come: each frame's sampled arrays (`points`, `extent`) while the
//! frames decode, the other values when [`CrateWriter::finish`] walks the stage. Then come the
//! structural sections, as USD's own writer orders them: TOKENS, STRINGS, FIELDS, FIELDSETS,
//! PATHS, SPECS; then the table of contents; and last the 88-byte bootstrap at the start,
//! which points to it. Arrays are 8-byte aligned, `u64` counts then items; `int` arrays of 16
//! items or more are integer-coded; scalars of 4 bytes or less, tokens, strings and asset
//! paths are inlined in their value representations; a double is inlined when it is exactly
//! a float. The specs carry the fields USD's writer gives them (`custom`, `typeName`,
//! `variability` on every attribute, `specifier` and `typeName` on every prim, ...).

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use super::crate_coding::{
    ARRAY, COMPRESSED, INLINED, LIST_OP_EXPLICIT, LIST_OP_EXPLICIT_ITEMS, LIST_OP_PREPENDED_ITEMS,
    MIN_COMPRESSED_ARRAY, SPEC_ATTRIBUTE, SPEC_PRIM, SPEC_PSEUDO_ROOT, SPEC_RELATIONSHIP,
    encode_ints, fast_compress, rep, ty,
};
use crate::formats::usd_out::{Content, LayerInfo, Prim, Sampled, UsdValue};
use crate::formats::writer::Partial;
use crate::formats::{FormatError, io_err};

/// The crate version written: read by USD 20.11 and later.
const VERSION: [u8; 3] = [0, 8, 0];
/// The bootstrap: `PXR-USDC`, the version, the table of contents' offset, 64 reserved bytes.
const BOOTSTRAP: u64 = 88;

/// A crate layer written frame by frame (see the module documentation).
pub(crate) struct CrateWriter {
    path: PathBuf,
    out: Partial,
    /// Where the next byte goes.
    at: u64,
    /// Each frame's time code.
    times: Vec<f64>,
    /// Each sampled array's value representations so far, one a frame.
    samples: Vec<(Sampled, Vec<u64>)>,
}

/// A node of the path tree: its name token (a property's marked), its children.
struct PathNode {
    element: u32,
    property: bool,
    children: Vec<usize>,
}

/// The tables the structural sections are made of, filled as the stage is walked.
#[derive(Default)]
struct Tables {
    tokens: Vec<String>,
    token_index: HashMap<String, u32>,
    /// Each string's token.
    strings: Vec<u32>,
    string_index: HashMap<u32, u32>,
    /// (name token, value representation), each once.
    fields: Vec<(u32, u64)>,
    field_index: HashMap<(u32, u64), u32>,
    /// Runs of field indices, each ended by `!0`.
    fieldsets: Vec<i32>,
    fieldset_index: HashMap<Vec<u32>, u32>,
    /// The path tree; a path's index is its node's.
    nodes: Vec<PathNode>,
    path_index: HashMap<String, u32>,
    /// (path, field set, spec type).
    specs: Vec<[i32; 3]>,
}

impl Tables {
    fn token(&mut self, t: &str) -> u32 {
        if let Some(&i) = self.token_index.get(t) {
            return i;
        }
        let i = self.tokens.len() as u32;
        self.tokens.push(t.to_string());
        self.token_index.insert(t.to_string(), i);
        i
    }

    fn string(&mut self, s: &str) -> u32 {
        let t = self.token(s);
        let next = self.strings.len() as u32;
        let i = *self.string_index.entry(t).or_insert(next);
        if i == next {
            self.strings.push(t);
        }
        i
    }

    /// The index of `path` (`/`, `/a/b` or `/a/b.prop`), adding it and its ancestors.
    fn path(&mut self, path: &str) -> u32 {
        if let Some(&i) = self.path_index.get(path) {
            return i;
        }
        let (parent, name, property) = if path == "/" {
            (None, "", false)
        } else {
            let slash = path.rfind('/').unwrap_or(0);
            match path[slash..].find('.') {
                Some(dot) => (Some(&path[..slash + dot]), &path[slash + dot + 1..], true),
                None => (
                    Some(if slash == 0 { "/" } else { &path[..slash] }),
                    &path[slash + 1..],
                    false,
                ),
            }
        };
        let parent = parent.map(|p| self.path(p));
        let element = self.token(name);
        let i = self.nodes.len() as u32;
        self.nodes.push(PathNode {
            element,
            property,
            children: Vec::new(),
        });
        if let Some(p) = parent {
            self.nodes[p as usize].children.push(i as usize);
        }
        self.path_index.insert(path.to_string(), i);
        i
    }

    /// Adds a spec at `path` of `kind` with `fields`.
    fn spec(&mut self, path: &str, kind: u32, fields: &[(&str, u64)]) {
        let path = self.path(path);
        let mut set = Vec::with_capacity(fields.len());
        for &(name, value) in fields {
            let key = (self.token(name), value);
            let next = self.fields.len() as u32;
            let f = *self.field_index.entry(key).or_insert(next);
            if f == next {
                self.fields.push(key);
            }
            set.push(f);
        }
        let start = match self.fieldset_index.get(&set) {
            Some(&s) => s,
            None => {
                let s = self.fieldsets.len() as u32;
                self.fieldsets.extend(set.iter().map(|&f| f as i32));
                self.fieldsets.push(-1);
                self.fieldset_index.insert(set, s);
                s
            }
        };
        self.specs.push([path as i32, start as i32, kind as i32]);
    }

    /// The path tree, depth first: each path's index, its name token (negative for a
    /// property), and its jump (0: a sibling follows; -1: a child follows; -2: neither; else
    /// both, the sibling that many entries on).
    fn path_tree(&self) -> [Vec<i32>; 3] {
        fn walk(nodes: &[PathNode], siblings: &[usize], out: &mut [Vec<i32>; 3]) {
            for (k, &n) in siblings.iter().enumerate() {
                let this = out[0].len();
                let node = &nodes[n];
                out[0].push(n as i32);
                let e = node.element as i32;
                out[1].push(if node.property { -e } else { e });
                out[2].push(0);
                let child = !node.children.is_empty();
                if child {
                    walk(nodes, &node.children, out);
                }
                out[2][this] = match (k + 1 < siblings.len(), child) {
                    (true, true) => (out[0].len() - this) as i32,
                    (true, false) => 0,
                    (false, true) => -1,
                    (false, false) => -2,
                };
            }
        }
        let mut out = [Vec::new(), Vec::new(), Vec::new()];
        if !self.nodes.is_empty() {
            walk(&self.nodes, &[0], &mut out);
        }
        out
    }
}

impl CrateWriter {
    /// Starts a crate layer at `path` (written beside it, moved into place by `finish`).
    pub(crate) fn create(path: &Path) -> Result<CrateWriter, FormatError> {
        let mut w = CrateWriter {
            path: path.to_path_buf(),
            out: Partial::create(path)?,
            at: 0,
            times: Vec::new(),
            samples: Vec::new(),
        };
        w.put(&[0; BOOTSTRAP as usize])?;
        Ok(w)
    }

    fn put(&mut self, bytes: &[u8]) -> Result<(), FormatError> {
        self.out
            .file()
            .write_all(bytes)
            .map_err(|e| io_err(&self.path, e))?;
        self.at += bytes.len() as u64;
        Ok(())
    }

    fn align(&mut self) -> Result<(), FormatError> {
        let pad = self.at.next_multiple_of(8) - self.at;
        self.put(&[0; 8][..pad as usize])
    }

    /// Writes this frame's value of the sampled `float3` array `which`.
    pub(crate) fn write_sample(
        &mut self,
        which: Sampled,
        items: impl ExactSizeIterator<Item = [f32; 3]>,
    ) -> Result<(), FormatError> {
        let count = items.len();
        let value = self.float_array(3, count, items.flatten())?;
        match self.samples.iter_mut().find(|s| s.0 == which) {
            Some(s) => s.1.push(value),
            None => self.samples.push((which, vec![value])),
        }
        Ok(())
    }

    /// Records the time code of the frame whose samples were just written.
    pub(crate) fn push_time(&mut self, t: f64) {
        self.times.push(t);
    }

    /// An array of `count` `width`-float items (a `float`, `float2`, `float3` or `float4`
    /// array), from their floats.
    fn float_array(
        &mut self,
        width: usize,
        count: usize,
        floats: impl Iterator<Item = f32>,
    ) -> Result<u64, FormatError> {
        let kind = match width {
            1 => ty::FLOAT,
            2 => ty::VEC2F,
            3 => ty::VEC3F,
            _ => ty::VEC4F,
        };
        if count == 0 {
            return Ok(rep(kind, ARRAY, 0));
        }
        self.align()?;
        let at = self.at;
        let mut bytes = Vec::with_capacity(8 + 4 * width * count);
        bytes.extend_from_slice(&(count as u64).to_le_bytes());
        for x in floats {
            bytes.extend_from_slice(&x.to_le_bytes());
        }
        self.put(&bytes)?;
        Ok(rep(kind, ARRAY, at))
    }

    /// An `int` array: raw below 16 items, integer-coded from 16.
    fn int_array(&mut self, xs: &[i32]) -> Result<u64, FormatError> {
        if xs.is_empty() {
            return Ok(rep(ty::INT, ARRAY, 0));
        }
        self.align()?;
        let at = self.at;
        let mut bytes = (xs.len() as u64).to_le_bytes().to_vec();
        let flags = if xs.len() as u64 >= MIN_COMPRESSED_ARRAY {
            compressed_ints(&mut bytes, xs);
            ARRAY | COMPRESSED
        } else {
            xs.iter()
                .for_each(|x| bytes.extend_from_slice(&x.to_le_bytes()));
            ARRAY
        };
        self.put(&bytes)?;
        Ok(rep(ty::INT, flags, at))
    }

    /// Bytes at an offset, as a value of type `kind`.
    fn at_offset(&mut self, kind: u8, bytes: &[u8]) -> Result<u64, FormatError> {
        let at = self.at;
        self.put(bytes)?;
        Ok(rep(kind, 0, at))
    }

    /// A list of tokens: a `u64` count, then each token's index.
    fn token_items(t: &mut Tables, names: &[&str]) -> Vec<u8> {
        let mut b = (names.len() as u64).to_le_bytes().to_vec();
        for n in names {
            b.extend_from_slice(&t.token(n).to_le_bytes());
        }
        b
    }

    /// A value's representation, its bytes written when it is not inlined.
    fn value(&mut self, t: &mut Tables, v: &UsdValue) -> Result<u64, FormatError> {
        Ok(match v {
            UsdValue::Token(s) => rep(ty::TOKEN, INLINED, t.token(s) as u64),
            UsdValue::Text(s) => rep(ty::STRING, INLINED, t.string(s) as u64),
            UsdValue::Asset(s) => rep(ty::ASSET_PATH, INLINED, t.token(s) as u64),
            UsdValue::Float(x) => rep(ty::FLOAT, INLINED, x.to_bits() as u64),
            UsdValue::Vector(xs) => {
                let kind = match xs.len() {
                    2 => ty::VEC2F,
                    3 => ty::VEC3F,
                    _ => ty::VEC4F,
                };
                let bytes: Vec<u8> = xs.iter().flat_map(|x| x.to_le_bytes()).collect();
                self.at_offset(kind, &bytes)?
            }
            UsdValue::Array { width, data } => {
                self.float_array(*width, data.len() / width, data.iter().copied())?
            }
            UsdValue::Ints(xs) => self.int_array(xs)?,
        })
    }

    /// A double: inlined as a float when it is one exactly.
    fn double(&mut self, x: f64) -> Result<u64, FormatError> {
        if (x as f32) as f64 == x {
            Ok(rep(ty::DOUBLE, INLINED, (x as f32).to_bits() as u64))
        } else {
            self.at_offset(ty::DOUBLE, &x.to_le_bytes())
        }
    }

    /// Writes the stage (`info` and `root`), the structural sections and the bootstrap, and
    /// moves the layer into place.
    pub(crate) fn finish(mut self, info: &LayerInfo, root: &Prim) -> Result<(), FormatError> {
        let mut t = Tables::default();
        t.path("/");
        let fields = [
            (
                "defaultPrim",
                rep(ty::TOKEN, INLINED, t.token(&root.name) as u64),
            ),
            (
                "documentation",
                rep(ty::STRING, INLINED, t.string(&info.doc) as u64),
            ),
            ("endTimeCode", self.double(info.end)?),
            ("framesPerSecond", self.double(info.fps)?),
            ("metersPerUnit", self.double(1.0)?),
            ("startTimeCode", self.double(info.start)?),
            ("timeCodesPerSecond", self.double(info.fps)?),
            (
                "upAxis",
                rep(ty::TOKEN, INLINED, t.token(&info.up.to_string()) as u64),
            ),
            ("primChildren", {
                let b = Self::token_items(&mut t, &[&root.name]);
                self.at_offset(ty::TOKEN_VECTOR, &b)?
            }),
        ];
        t.spec("/", SPEC_PSEUDO_ROOT, &fields);
        let times = self.times_value()?;
        self.prim(&mut t, &format!("/{}", root.name), root, times)?;
        self.sections(&t)
    }

    /// The frames' time codes, once, for every sampled array.
    fn times_value(&mut self) -> Result<u64, FormatError> {
        self.align()?;
        let mut b = (self.times.len() as u64).to_le_bytes().to_vec();
        for x in &self.times {
            b.extend_from_slice(&x.to_le_bytes());
        }
        self.at_offset(ty::DOUBLE_VECTOR, &b)
    }

    /// The time samples of `which`: a jump to the times' representation, a jump to the
    /// count and the values' representations.
    fn time_samples(&mut self, which: Sampled, times: u64) -> Result<u64, FormatError> {
        // Each sampled array is one property's: its representations are taken, not copied.
        let values = self
            .samples
            .iter_mut()
            .find(|s| s.0 == which)
            .map(|s| std::mem::take(&mut s.1))
            .unwrap_or_default();
        let mut b = Vec::with_capacity(32 + 8 * values.len());
        b.extend_from_slice(&8i64.to_le_bytes());
        b.extend_from_slice(&times.to_le_bytes());
        b.extend_from_slice(&8i64.to_le_bytes());
        b.extend_from_slice(&(values.len() as u64).to_le_bytes());
        for v in values {
            b.extend_from_slice(&v.to_le_bytes());
        }
        self.at_offset(ty::TIME_SAMPLES, &b)
    }

    /// A prim's spec at `path`, its properties' and its children's.
    fn prim(
        &mut self,
        t: &mut Tables,
        path: &str,
        prim: &Prim,
        times: u64,
    ) -> Result<(), FormatError> {
        let mut fields = vec![
            ("specifier", rep(ty::SPECIFIER, INLINED, 0)),
            (
                "typeName",
                rep(ty::TOKEN, INLINED, t.token(prim.type_name) as u64),
            ),
        ];
        if prim.binding_api {
            let mut b = vec![LIST_OP_PREPENDED_ITEMS];
            b.extend(Self::token_items(t, &["MaterialBindingAPI"]));
            fields.push(("apiSchemas", self.at_offset(ty::TOKEN_LIST_OP, &b)?));
        }
        if !prim.children.is_empty() {
            let names: Vec<&str> = prim.children.iter().map(|c| c.name.as_str()).collect();
            let b = Self::token_items(t, &names);
            fields.push(("primChildren", self.at_offset(ty::TOKEN_VECTOR, &b)?));
        }
        if !prim.properties.is_empty() {
            let names: Vec<&str> = prim.properties.iter().map(|p| p.name.as_str()).collect();
            let b = Self::token_items(t, &names);
            fields.push(("properties", self.at_offset(ty::TOKEN_VECTOR, &b)?));
        }
        t.spec(path, SPEC_PRIM, &fields);
        for p in &prim.properties {
            let at = format!("{path}.{}", p.name);
            let variability = |uniform: bool| rep(ty::VARIABILITY, INLINED, uniform as u64);
            if let Content::Target(target) = &p.content {
                let b = self.path_list(t, target);
                let targets = self.at_offset(ty::PATH_LIST_OP, &b)?;
                t.spec(
                    &at,
                    SPEC_RELATIONSHIP,
                    &[("variability", variability(true)), ("targetPaths", targets)],
                );
                continue;
            }
            let mut fields = vec![
                ("custom", rep(ty::BOOL, INLINED, 0)),
                (
                    "typeName",
                    rep(ty::TOKEN, INLINED, t.token(p.type_name) as u64),
                ),
                ("variability", variability(p.uniform)),
            ];
            match &p.content {
                Content::Value(v) => fields.push(("default", self.value(t, v)?)),
                Content::Connection(to) => {
                    let b = self.path_list(t, to);
                    fields.push(("connectionPaths", self.at_offset(ty::PATH_LIST_OP, &b)?));
                }
                Content::Sampled(which) => {
                    fields.push(("timeSamples", self.time_samples(*which, times)?));
                }
                Content::Empty | Content::Target(_) => {}
            }
            if let Some(i) = p.interpolation {
                fields.push(("interpolation", rep(ty::TOKEN, INLINED, t.token(i) as u64)));
            }
            t.spec(&at, SPEC_ATTRIBUTE, &fields);
        }
        for child in &prim.children {
            self.prim(t, &format!("{path}/{}", child.name), child, times)?;
        }
        Ok(())
    }

    /// An explicit path list op of one path.
    fn path_list(&self, t: &mut Tables, target: &str) -> Vec<u8> {
        let mut b = vec![LIST_OP_EXPLICIT | LIST_OP_EXPLICIT_ITEMS];
        b.extend_from_slice(&1u64.to_le_bytes());
        b.extend_from_slice(&t.path(target).to_le_bytes());
        b
    }

    /// The six structural sections, the table of contents, then the bootstrap.
    fn sections(mut self, t: &Tables) -> Result<(), FormatError> {
        let mut toc: Vec<(&str, u64, u64)> = Vec::new();
        let mut section = |w: &mut CrateWriter, name: &'static str, bytes: Vec<u8>| {
            toc.push((name, w.at, bytes.len() as u64));
            w.put(&bytes)
        };
        let u64le = |x: usize| (x as u64).to_le_bytes();

        let mut names = Vec::new();
        for token in &t.tokens {
            names.extend_from_slice(token.as_bytes());
            names.push(0);
        }
        let packed = fast_compress(&names);
        let mut b = u64le(t.tokens.len()).to_vec();
        b.extend_from_slice(&u64le(names.len()));
        b.extend_from_slice(&u64le(packed.len()));
        b.extend(packed);
        section(&mut self, "TOKENS", b)?;

        let mut b = u64le(t.strings.len()).to_vec();
        t.strings
            .iter()
            .for_each(|s| b.extend_from_slice(&s.to_le_bytes()));
        section(&mut self, "STRINGS", b)?;

        let mut b = u64le(t.fields.len()).to_vec();
        let names: Vec<i32> = t.fields.iter().map(|f| f.0 as i32).collect();
        compressed_ints(&mut b, &names);
        let reps: Vec<u8> = t.fields.iter().flat_map(|f| f.1.to_le_bytes()).collect();
        let packed = fast_compress(&reps);
        b.extend_from_slice(&u64le(packed.len()));
        b.extend(packed);
        section(&mut self, "FIELDS", b)?;

        let mut b = u64le(t.fieldsets.len()).to_vec();
        compressed_ints(&mut b, &t.fieldsets);
        section(&mut self, "FIELDSETS", b)?;

        let tree = t.path_tree();
        let mut b = u64le(t.nodes.len()).to_vec();
        b.extend_from_slice(&u64le(tree[0].len()));
        tree.iter()
            .for_each(|column| compressed_ints(&mut b, column));
        section(&mut self, "PATHS", b)?;

        let mut b = u64le(t.specs.len()).to_vec();
        for k in 0..3 {
            let column: Vec<i32> = t.specs.iter().map(|s| s[k]).collect();
            compressed_ints(&mut b, &column);
        }
        section(&mut self, "SPECS", b)?;

        let toc_at = self.at;
        let mut b = u64le(toc.len()).to_vec();
        for (name, start, size) in &toc {
            let mut n = [0u8; 16];
            n[..name.len()].copy_from_slice(name.as_bytes());
            b.extend_from_slice(&n);
            b.extend_from_slice(&start.to_le_bytes());
            b.extend_from_slice(&size.to_le_bytes());
        }
        self.put(&b)?;

        let mut boot = b"PXR-USDC".to_vec();
        boot.extend_from_slice(&VERSION);
        boot.resize(16, 0);
        boot.extend_from_slice(&toc_at.to_le_bytes());
        boot.resize(BOOTSTRAP as usize, 0);
        let path = self.path.clone();
        let err = |e| io_err(&path, e);
        self.out.patch(0, &boot).map_err(err)?;
        self.out.commit().map_err(err)
    }
}

/// Appends integers as USD stores them compressed: the coded size, then the integer coding
/// under TfFastCompression.
fn compressed_ints(out: &mut Vec<u8>, xs: &[i32]) {
    let packed = fast_compress(&encode_ints(xs));
    out.extend_from_slice(&(packed.len() as u64).to_le_bytes());
    out.extend(packed);
}
