//! USD point caches (`.usd`, `.usda`, `.usdc`: text or binary crate layers): a UsdGeomMesh's
//! `points` time samples with its ancestors' `xformOp`s applied, as the stage means them.
//!
//! Read: the layer's `upAxis` (USD's default is Y; Blender writes Z), `timeCodesPerSecond`
//! (default 24), every `def`/`over` prim, and on them `points` (default and `.timeSamples`),
//! `faceVertexCounts`, `faceVertexIndices`, `orientation` and the transform ops listed in
//! `xformOpOrder`: `translate`, `scale`, `rotateX|Y|Z`, the six `rotateXYZ`-style Euler
//! orders, `orient` (a quaternion), `transform` (a matrix), each with an optional suffix and
//! `!invert!`, and `!resetXformStack!`. The frames are the union of the time codes at which the
//! mesh's points or its ancestors' ops are sampled; between samples values are interpolated
//! linearly, outside them held (USD's rules). `leftHanded` faces are turned
//! counter-clockwise; polygons are fan-triangulated from their first corner.
//!
//! The binary form is read by `usd/crate_file.rs` into the same layer. Not read, with a message:
//! USDZ archives; composition arcs (references, payloads, sublayers, variants) are not
//! followed, so a mesh they bring in is not seen; UsdSkel skinning and blend shapes (export
//! the evaluated points instead).

use std::path::Path;

use nalgebra::{Matrix4, Quaternion, Rotation3, UnitQuaternion, Vector3};

use super::{
    FormatError, LoadedCache, Problem, SceneMesh, Source, UpAxis, choose_mesh, fan_polygons,
    invalid,
};
use crate::animation::Timing;

mod crate_coding;
mod crate_file;
pub(crate) mod crate_writer;

/// Layers larger than this are refused before they are read (4 GiB: a layer is read whole).
const MAX_LAYER: u64 = 1 << 32;

/// Deeper nesting than this is refused (values and prims alike).
const MAX_DEPTH: usize = 256;

fn malformed(path: &Path, detail: impl Into<String>) -> FormatError {
    invalid(
        path,
        Problem::Malformed {
            format: "USD",
            detail: detail.into(),
        },
    )
}

fn unsupported(path: &Path, detail: impl Into<String>) -> FormatError {
    invalid(
        path,
        Problem::Unsupported {
            format: "USD",
            detail: detail.into(),
        },
    )
}

/// A parsed value: what a text layer can write on the right of `=`.
#[derive(Clone, Debug, PartialEq)]
enum Value {
    Number(f64),
    Text(String),
    Tuple(Vec<Value>),
    List(Vec<Value>),
    /// A list of numbers (`width` 1) or of numeric tuples of `width` each, flat: how point,
    /// index and time arrays are held (a fraction of the memory of a list of values).
    Array {
        width: usize,
        data: Vec<f64>,
    },
    /// A prim or property path (`</root/_materials/Skin>`), as written.
    Path(String),
    /// Something read past (a dictionary, `None`, an asset path).
    Other,
}

impl Value {
    /// `items` as an [`Value::Array`] when they are all numbers or all numeric tuples of one
    /// width, else as a list.
    fn compact(items: Vec<Value>) -> Value {
        let width = match items.first() {
            Some(Value::Number(_)) => 1,
            Some(Value::Tuple(t)) if !t.is_empty() => t.len(),
            _ => return Value::List(items),
        };
        let mut data = Vec::with_capacity(items.len() * width);
        for item in &items {
            match item {
                Value::Number(x) if width == 1 => data.push(*x),
                Value::Tuple(t) if t.len() == width && width > 1 => {
                    for x in t {
                        match x {
                            Value::Number(x) => data.push(*x),
                            _ => return Value::List(items),
                        }
                    }
                }
                _ => return Value::List(items),
            }
        }
        Value::Array { width, data }
    }

    fn number(&self) -> Option<f64> {
        match self {
            Value::Number(x) => Some(*x),
            _ => None,
        }
    }

    /// A tuple of numbers, or a tuple of tuples (a matrix) flattened.
    fn numbers(&self) -> Option<Vec<f64>> {
        match self {
            Value::Number(x) => Some(vec![*x]),
            Value::Tuple(v) => {
                let mut out = Vec::new();
                for x in v {
                    out.extend(x.numbers()?);
                }
                Some(out)
            }
            _ => None,
        }
    }
}

#[derive(Clone, Debug, Default)]
struct Attribute {
    default: Option<Value>,
    samples: Vec<(f64, Value)>,
    /// A primvar's `interpolation` metadata (`faceVarying`, `vertex`, `uniform`, ...).
    interpolation: Option<String>,
}

impl Attribute {
    /// The value at time code `t`: samples interpolated linearly between, held outside; the
    /// default when there are none.
    fn at(&self, t: f64) -> Option<Value> {
        let s = &self.samples;
        if s.is_empty() {
            return self.default.clone();
        }
        let k = s.partition_point(|(x, _)| *x <= t);
        if k == 0 {
            return Some(s[0].1.clone());
        }
        if k == s.len() || s[k - 1].0 == t {
            return Some(s[k - 1].1.clone());
        }
        let ((t0, a), (t1, b)) = (&s[k - 1], &s[k]);
        let u = (t - t0) / (t1 - t0);
        Some(lerp(a, b, u).unwrap_or_else(|| a.clone()))
    }
}

fn lerp(a: &Value, b: &Value, u: f64) -> Option<Value> {
    Some(match (a, b) {
        (Value::Number(x), Value::Number(y)) => Value::Number(x + u * (y - x)),
        (Value::Tuple(x), Value::Tuple(y)) if x.len() == y.len() => Value::Tuple(
            x.iter()
                .zip(y)
                .map(|(p, q)| lerp(p, q, u))
                .collect::<Option<_>>()?,
        ),
        (Value::Array { width: w, data: x }, Value::Array { width: v, data: y })
            if w == v && x.len() == y.len() =>
        {
            Value::Array {
                width: *w,
                data: x.iter().zip(y).map(|(p, q)| p + u * (q - p)).collect(),
            }
        }
        (Value::List(x), Value::List(y)) if x.len() == y.len() => Value::List(
            x.iter()
                .zip(y)
                .map(|(p, q)| lerp(p, q, u))
                .collect::<Option<_>>()?,
        ),
        _ => return None,
    })
}

#[derive(Clone, Debug, Default)]
struct Prim {
    kind: String,
    path: String,
    name: String,
    attributes: Vec<(String, Attribute)>,
    children: Vec<usize>,
    parent: Option<usize>,
    /// The composition arcs its metadata names (references, payload, inherits, ...), which
    /// are not followed.
    arcs: Vec<String>,
}

impl Prim {
    fn attribute(&self, name: &str) -> Option<&Attribute> {
        self.attributes
            .iter()
            .find(|(n, _)| n == name)
            .map(|a| &a.1)
    }
}

/// A layer, from either form: its metadata and its prims (index 0 is the pseudo-root).
struct Layer {
    metadata: Vec<(String, Value)>,
    prims: Vec<Prim>,
}

impl Layer {
    /// A layer from flat specs: prims by path (with their type) and attributes by prim path.
    fn from_specs(
        path: &Path,
        metadata: Vec<(String, Value)>,
        mut specs: Vec<(String, String)>,
        attributes: Vec<(String, String, Attribute)>,
    ) -> Result<Layer, FormatError> {
        // Parents before children.
        specs.sort_by(|a, b| a.0.cmp(&b.0));
        let mut layer = Layer {
            metadata,
            prims: vec![Prim::default()],
        };
        let mut index = std::collections::HashMap::new();
        index.insert(String::from("/"), 0usize);
        for (p, kind) in specs {
            let Some((parent, name)) = p.rsplit_once('/') else {
                continue;
            };
            let parent = if parent.is_empty() { "/" } else { parent };
            let Some(&parent) = index.get(parent) else {
                // A variant's prims and other paths outside the plain namespace.
                continue;
            };
            let i = layer.prims.len();
            layer.prims.push(Prim {
                kind,
                path: p.clone(),
                name: name.to_string(),
                attributes: Vec::new(),
                children: Vec::new(),
                parent: Some(parent),
                arcs: Vec::new(),
            });
            layer.prims[parent].children.push(i);
            if index.insert(p, i).is_some() {
                return Err(malformed(path, "a prim is specified twice"));
            }
        }
        for (prim, name, a) in attributes {
            if let Some(&i) = index.get(prim.as_str()) {
                layer.prims[i].attributes.push((name, a));
            }
        }
        Ok(layer)
    }
}

/// The tokenizer and recursive-descent parser of the text form.
struct Parser<'a> {
    s: &'a [u8],
    at: usize,
    depth: usize,
}

impl<'a> Parser<'a> {
    fn line(&self) -> usize {
        1 + self.s[..self.at.min(self.s.len())]
            .iter()
            .filter(|&&c| c == b'\n')
            .count()
    }

    fn error(&self, message: impl Into<String>) -> Problem {
        Problem::Parse {
            line: self.line(),
            message: message.into(),
        }
    }

    fn skip_space(&mut self) {
        while self.at < self.s.len() {
            match self.s[self.at] {
                b' ' | b'\t' | b'\r' | b'\n' => self.at += 1,
                b'#' => {
                    while self.at < self.s.len() && self.s[self.at] != b'\n' {
                        self.at += 1;
                    }
                }
                _ => break,
            }
        }
    }

    fn peek(&mut self) -> Option<u8> {
        self.skip_space();
        self.s.get(self.at).copied()
    }

    fn eat(&mut self, c: u8) -> bool {
        if self.peek() == Some(c) {
            self.at += 1;
            true
        } else {
            false
        }
    }

    fn expect(&mut self, c: u8) -> Result<(), Problem> {
        if self.eat(c) {
            Ok(())
        } else {
            Err(self.error(format!("expected '{}'", c as char)))
        }
    }

    /// An identifier (namespaced with ':', as `xformOp:translate`, or `!invert!`-prefixed).
    fn ident(&mut self) -> Option<String> {
        self.skip_space();
        let start = self.at;
        while self.at < self.s.len()
            && (self.s[self.at].is_ascii_alphanumeric() || b"_:!".contains(&self.s[self.at]))
        {
            self.at += 1;
        }
        (self.at > start && !self.s[start].is_ascii_digit())
            .then(|| String::from_utf8_lossy(&self.s[start..self.at]).into_owned())
            .or_else(|| {
                self.at = start;
                None
            })
    }

    fn string(&mut self) -> Result<String, Problem> {
        self.skip_space();
        let quote = self
            .s
            .get(self.at)
            .copied()
            .ok_or_else(|| self.error("expected a string"))?;
        if quote != b'"' && quote != b'\'' {
            return Err(self.error("expected a string"));
        }
        let triple = self.s[self.at..].starts_with(&[quote; 3]);
        let close: &[u8] = if triple {
            &self.s[self.at..self.at + 3]
        } else {
            &self.s[self.at..self.at + 1]
        };
        let close = close.to_vec();
        self.at += close.len();
        let mut out = Vec::new();
        while self.at < self.s.len() {
            if self.s[self.at..].starts_with(&close) {
                self.at += close.len();
                return Ok(String::from_utf8_lossy(&out).into_owned());
            }
            if self.s[self.at] == b'\\' && self.at + 1 < self.s.len() {
                self.at += 1;
            }
            out.push(self.s[self.at]);
            self.at += 1;
        }
        Err(self.error("unterminated string"))
    }

    fn number(&mut self) -> Option<f64> {
        self.skip_space();
        let start = self.at;
        while self.at < self.s.len()
            && (self.s[self.at].is_ascii_alphanumeric() || b"+-.".contains(&self.s[self.at]))
        {
            self.at += 1;
        }
        let text = std::str::from_utf8(&self.s[start..self.at]).ok()?;
        match text {
            "inf" => Some(f64::INFINITY),
            "-inf" => Some(f64::NEG_INFINITY),
            "nan" => Some(f64::NAN),
            _ => text.parse().ok(),
        }
        .or_else(|| {
            self.at = start;
            None
        })
    }

    /// Skips one balanced (), [] or {} group, strings respected.
    fn skip_group(&mut self) -> Result<(), Problem> {
        let mut stack = Vec::new();
        loop {
            match self.peek() {
                None => return Err(self.error("unbalanced brackets")),
                Some(b'"' | b'\'') => {
                    self.string()?;
                }
                Some(c @ (b'(' | b'[' | b'{')) => {
                    stack.push(c);
                    self.at += 1;
                }
                Some(c @ (b')' | b']' | b'}')) => {
                    let open = stack
                        .pop()
                        .ok_or_else(|| self.error("unbalanced brackets"))?;
                    if (open, c) != (b'(', b')')
                        && (open, c) != (b'[', b']')
                        && (open, c) != (b'{', b'}')
                    {
                        return Err(self.error("mismatched brackets"));
                    }
                    self.at += 1;
                    if stack.is_empty() {
                        return Ok(());
                    }
                }
                Some(_) => self.at += 1,
            }
        }
    }

    fn value(&mut self) -> Result<Value, Problem> {
        self.depth += 1;
        if self.depth > MAX_DEPTH {
            return Err(self.error("values nested too deep"));
        }
        let v = match self.peek() {
            Some(b'(') | Some(b'[') => {
                let close = if self.s[self.at] == b'(' { b')' } else { b']' };
                let tuple = close == b')';
                self.at += 1;
                let mut items = Vec::new();
                while !self.eat(close) {
                    items.push(self.value()?);
                    // A reference or payload's layer offset: `@a.usd@ (offset = 2)`.
                    if !tuple && self.peek() == Some(b'(') {
                        self.skip_group()?;
                    }
                    if !self.eat(b',') {
                        self.expect(close)?;
                        break;
                    }
                }
                if tuple {
                    Value::Tuple(items)
                } else {
                    Value::compact(items)
                }
            }
            Some(b'{') => {
                self.skip_group()?;
                Value::Other
            }
            Some(b'"' | b'\'') => Value::Text(self.string()?),
            Some(b'@') => {
                // `@path@` or `@@@path@@@`, then maybe a prim path: `@a.usd@</Model>`.
                let delimiter: &[u8] = if self.s[self.at..].starts_with(b"@@@") {
                    b"@@@"
                } else {
                    b"@"
                };
                self.at += delimiter.len();
                let rest = &self.s[self.at..];
                let end = rest
                    .windows(delimiter.len())
                    .position(|w| w == delimiter)
                    .ok_or_else(|| self.error("an asset path without its closing @"))?;
                self.at += end + delimiter.len();
                if self.s.get(self.at) == Some(&b'<') {
                    self.path_text()?;
                }
                Value::Other
            }
            Some(b'<') => Value::Path(self.path_text()?),
            _ => match self.number() {
                Some(x) => Value::Number(x),
                None => match self.ident() {
                    Some(word) if word == "None" => Value::Other,
                    Some(word) => Value::Text(word),
                    None => return Err(self.error("expected a value")),
                },
            },
        };
        self.depth -= 1;
        Ok(v)
    }

    /// `<path>`: a prim or property path, as written between the brackets.
    fn path_text(&mut self) -> Result<String, Problem> {
        let start = self.at + 1;
        let end = self.s[start..]
            .iter()
            .position(|&c| c == b'>')
            .ok_or_else(|| self.error("a path without its closing >"))?;
        self.at = start + end + 1;
        Ok(String::from_utf8_lossy(&self.s[start..start + end]).into_owned())
    }

    /// `{ time: value, ... }`.
    fn samples(&mut self) -> Result<Vec<(f64, Value)>, Problem> {
        self.expect(b'{')?;
        let mut out: Vec<(f64, Value)> = Vec::new();
        while !self.eat(b'}') {
            let t = self
                .number()
                .ok_or_else(|| self.error("expected a time code"))?;
            self.expect(b':')?;
            let v = self.value()?;
            out.push((t, v));
            if !self.eat(b',') {
                self.expect(b'}')?;
                break;
            }
        }
        if out.iter().any(|(t, _)| !t.is_finite()) {
            return Err(self.error("a non-finite time code"));
        }
        out.sort_by(|a, b| a.0.total_cmp(&b.0));
        Ok(out)
    }

    /// `( key = value ... )` metadata: returns the simple `key = value` pairs.
    fn metadata(&mut self) -> Result<Vec<(String, Value)>, Problem> {
        self.expect(b'(')?;
        let mut out = Vec::new();
        loop {
            match self.peek() {
                Some(b')') => {
                    self.at += 1;
                    return Ok(out);
                }
                None => return Err(self.error("unterminated metadata")),
                Some(b'"' | b'\'') => {
                    self.string()?;
                }
                Some(b';' | b',') => self.at += 1,
                _ => {
                    let Some(mut key) = self.ident() else {
                        return Err(self.error("expected metadata"));
                    };
                    if matches!(
                        key.as_str(),
                        "prepend" | "append" | "add" | "delete" | "reorder"
                    ) {
                        key = self
                            .ident()
                            .ok_or_else(|| self.error("expected metadata"))?;
                    }
                    if self.eat(b'=') {
                        let v = self.value()?;
                        out.push((key, v));
                    } else if self.peek() == Some(b'{') {
                        self.skip_group()?;
                    } else {
                        // `dictionary name = {...}`, `string name = ...` inside customData.
                        let _ = self.ident();
                        if self.eat(b'=') {
                            self.value()?;
                        }
                    }
                }
            }
        }
    }

    /// The items of a prim's `{ ... }` into `layer`, under prim `parent`.
    fn prim_body(&mut self, layer: &mut Layer, parent: usize) -> Result<(), Problem> {
        self.depth += 1;
        if self.depth > MAX_DEPTH {
            return Err(self.error("prims nested too deep"));
        }
        loop {
            match self.peek() {
                Some(b'}') => {
                    self.at += 1;
                    break;
                }
                None => return Err(self.error("unterminated prim")),
                _ => {}
            }
            let start = self.at;
            let word = self
                .ident()
                .ok_or_else(|| self.error("expected a prim or a property"))?;
            match word.as_str() {
                "def" | "over" | "class" => self.prim(layer, parent, &word)?,
                "variantSet" | "variantSets" => {
                    while !matches!(self.peek(), Some(b'{') | None) {
                        self.at += 1;
                    }
                    self.skip_group()?;
                }
                "reorder" => {
                    let _ = self.ident();
                    self.expect(b'=')?;
                    self.value()?;
                }
                _ => {
                    self.at = start;
                    self.property(layer, parent)?;
                }
            }
        }
        self.depth -= 1;
        Ok(())
    }

    fn prim(&mut self, layer: &mut Layer, parent: usize, specifier: &str) -> Result<(), Problem> {
        let kind = if matches!(self.peek(), Some(b'"' | b'\'')) {
            String::new()
        } else {
            self.ident()
                .ok_or_else(|| self.error("expected a prim type or name"))?
        };
        let name = self.string()?;
        let mut arcs = Vec::new();
        if self.peek() == Some(b'(') {
            arcs = self
                .metadata()?
                .into_iter()
                .map(|(k, _)| k)
                .filter(|k| {
                    matches!(
                        k.as_str(),
                        "references" | "payload" | "inherits" | "specializes"
                    )
                })
                .collect();
        }
        self.expect(b'{')?;
        let index = layer.prims.len();
        let path = format!(
            "{}/{name}",
            if parent == 0 {
                ""
            } else {
                layer.prims[parent].path.as_str()
            }
        );
        layer.prims.push(Prim {
            kind: if specifier == "class" {
                String::new()
            } else {
                kind
            },
            path,
            name,
            attributes: Vec::new(),
            children: Vec::new(),
            parent: Some(parent),
            arcs,
        });
        layer.prims[parent].children.push(index);
        self.prim_body(layer, index)
    }

    fn property(&mut self, layer: &mut Layer, prim: usize) -> Result<(), Problem> {
        let mut word = self
            .ident()
            .ok_or_else(|| self.error("expected a property"))?;
        while matches!(
            word.as_str(),
            "custom" | "uniform" | "varying" | "config" | "prepend" | "append" | "add" | "delete"
        ) {
            word = self
                .ident()
                .ok_or_else(|| self.error("expected a property"))?;
        }
        if word == "rel" {
            // Kept as an attribute `rel:NAME` whose value is the target's path (the material
            // bindings of meshes and subsets).
            let name = self.ident();
            let mut target = None;
            if self.eat(b'=') {
                target = Some(self.value()?);
            }
            if self.peek() == Some(b'(') {
                self.metadata()?;
            }
            if let (Some(name), Some(target @ Value::Path(_))) = (name, target) {
                layer.prims[prim].attributes.push((
                    format!("rel:{name}"),
                    Attribute {
                        default: Some(target),
                        ..Attribute::default()
                    },
                ));
            }
            return Ok(());
        }
        // `type[]`, then the name.
        if self.eat(b'[') {
            self.expect(b']')?;
        }
        let name = self
            .ident()
            .ok_or_else(|| self.error(format!("expected a name after {word}")))?;
        let mut field = None;
        if self.eat(b'.') {
            field = self.ident();
        }
        let mut attribute = Attribute::default();
        if self.eat(b'=') {
            match field.as_deref() {
                Some("timeSamples") => attribute.samples = self.samples()?,
                Some(_) => {
                    self.value()?;
                }
                None => attribute.default = Some(self.value()?),
            }
        }
        if self.peek() == Some(b'(') {
            let metadata = self.metadata()?;
            attribute.interpolation = metadata.into_iter().find_map(|(k, v)| match v {
                Value::Text(t) if k == "interpolation" => Some(t),
                _ => None,
            });
        }
        let attributes = &mut layer.prims[prim].attributes;
        match attributes.iter_mut().find(|(n, _)| *n == name) {
            Some((_, a)) => {
                if attribute.default.is_some() {
                    a.default = attribute.default;
                }
                if !attribute.samples.is_empty() {
                    a.samples = attribute.samples;
                }
                if attribute.interpolation.is_some() {
                    a.interpolation = attribute.interpolation;
                }
            }
            None => attributes.push((name, attribute)),
        }
        Ok(())
    }

    fn layer(&mut self) -> Result<Layer, Problem> {
        if !self.s.starts_with(b"#usda") {
            return Err(self.error("not a text USD layer (no #usda line)"));
        }
        while self.at < self.s.len() && self.s[self.at] != b'\n' {
            self.at += 1;
        }
        let mut layer = Layer {
            metadata: Vec::new(),
            prims: vec![Prim::default()],
        };
        if self.peek() == Some(b'(') {
            layer.metadata = self.metadata()?;
        }
        while let Some(c) = self.peek() {
            let _ = c;
            let word = self
                .ident()
                .ok_or_else(|| self.error("expected def, over or class"))?;
            match word.as_str() {
                "def" | "over" | "class" => self.prim(&mut layer, 0, &word)?,
                other => return Err(self.error(format!("unexpected {other:?} at the top level"))),
            }
        }
        Ok(layer)
    }
}

/// The column-vector matrix of one xformOp at time `t`.
fn op_matrix(name: &str, value: &Value) -> Option<Matrix4<f64>> {
    let kind = name.strip_prefix("xformOp:")?;
    let kind = kind.split(':').next()?;
    let v = value.numbers()?;
    let rot = |axis: usize, deg: f64| -> Matrix4<f64> {
        let a = [Vector3::x_axis(), Vector3::y_axis(), Vector3::z_axis()][axis];
        Rotation3::from_axis_angle(&a, deg.to_radians()).to_homogeneous()
    };
    Some(match (kind, v.len()) {
        ("translate", 3) => Matrix4::new_translation(&Vector3::new(v[0], v[1], v[2])),
        ("scale", 3) => Matrix4::new_nonuniform_scaling(&Vector3::new(v[0], v[1], v[2])),
        ("rotateX", 1) => rot(0, v[0]),
        ("rotateY", 1) => rot(1, v[0]),
        ("rotateZ", 1) => rot(2, v[0]),
        ("orient", 4) => UnitQuaternion::from_quaternion(Quaternion::new(v[0], v[1], v[2], v[3]))
            .to_homogeneous(),
        // Row-vector matrix, rows as written: its transpose acts on columns.
        ("transform", 16) => Matrix4::from_row_slice(&v).transpose(),
        (euler, 3) if euler.starts_with("rotate") && euler.len() == 9 => {
            // rotateABC: A first, then B, then C, each by its own angle.
            let mut m = Matrix4::identity();
            for c in euler[6..].bytes() {
                let axis = (c - b'X') as usize;
                if axis > 2 {
                    return None;
                }
                m = rot(axis, v[axis]) * m;
            }
            m
        }
        _ => return None,
    })
}

/// The local transform of a prim at time code `t`, and whether it resets its parents'.
fn local_transform(path: &Path, prim: &Prim, t: f64) -> Result<(Matrix4<f64>, bool), FormatError> {
    let Some(order) = prim.attribute("xformOpOrder").and_then(|a| a.at(t)) else {
        return Ok((Matrix4::identity(), false));
    };
    let Value::List(order) = order else {
        return Err(malformed(
            path,
            format!("{}: xformOpOrder is not a list", prim.path),
        ));
    };
    let mut m = Matrix4::identity();
    let mut reset = false;
    for (i, op) in order.iter().enumerate() {
        let Value::Text(op) = op else {
            return Err(malformed(
                path,
                format!("{}: xformOpOrder holds a non-name", prim.path),
            ));
        };
        if op == "!resetXformStack!" {
            reset |= i == 0;
            continue;
        }
        let (inverse, name) = match op.strip_prefix("!invert!") {
            Some(n) => (true, n),
            None => (false, op.as_str()),
        };
        let value = prim.attribute(name).and_then(|a| a.at(t)).ok_or_else(|| {
            malformed(
                path,
                format!("{}: {name} is listed but has no value", prim.path),
            )
        })?;
        let mut op_m = op_matrix(name, &value).ok_or_else(|| {
            unsupported(
                path,
                format!("{}: the transform op {name} = {value:?}", prim.path),
            )
        })?;
        if inverse {
            op_m = op_m.try_inverse().ok_or_else(|| {
                malformed(path, format!("{}: {name} cannot be inverted", prim.path))
            })?;
        }
        m *= op_m;
    }
    Ok((m, reset))
}

/// The number of points of a Mesh prim (its default, else its first sample).
fn point_count(prim: &Prim) -> usize {
    let points = prim.attribute("points");
    let v = points.and_then(|a| {
        a.default
            .clone()
            .or_else(|| a.samples.first().map(|s| s.1.clone()))
    });
    match v {
        Some(Value::List(l)) => l.len(),
        Some(Value::Array { width, data }) => data.len() / width,
        _ => 0,
    }
}

fn vec3s(path: &Path, prim: &Prim, v: &Value) -> Result<Vec<[f64; 3]>, FormatError> {
    let bad = || {
        malformed(
            path,
            format!("{}: points are not a list of triples", prim.path),
        )
    };
    match v {
        Value::Array { width: 3, data } => {
            Ok(data.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
        }
        Value::List(l) if l.is_empty() => Ok(Vec::new()),
        _ => Err(bad()),
    }
}

fn integers(path: &Path, prim: &Prim, name: &str) -> Result<Vec<i64>, FormatError> {
    let bad = || {
        malformed(
            path,
            format!("{}: {name} is not a list of integers", prim.path),
        )
    };
    match prim.attribute(name).and_then(|a| a.at(f64::NEG_INFINITY)) {
        Some(Value::Array { width: 1, data }) => data
            .iter()
            .map(|&x| {
                (x.fract() == 0.0 && x.abs() < 9e15)
                    .then_some(x as i64)
                    .ok_or_else(bad)
            })
            .collect(),
        Some(Value::List(l)) if l.is_empty() => Ok(Vec::new()),
        Some(_) => Err(bad()),
        _ => Err(unsupported(path, format!("{} has no {name}", prim.path))),
    }
}

/// Reads a text USD layer's mesh animation (see the module documentation): `object` names the
/// mesh prim (its name or path), else the mesh with the most points.
pub fn read_usd(path: &Path, object: Option<&str>) -> Result<LoadedCache, FormatError> {
    read_usd_from(path, Source::open(path)?, object)
}

/// [`read_usd`] of bytes from `source`, named `path` in messages.
pub(crate) fn read_usd_from(
    path: &Path,
    source: Source,
    object: Option<&str>,
) -> Result<LoadedCache, FormatError> {
    let bytes = source.into_bytes(path, "USD", MAX_LAYER)?;
    if bytes.starts_with(b"PK\x03\x04") {
        return Err(unsupported(
            path,
            "a USDZ archive: unzip it and read its layer",
        ));
    }
    let layer = if bytes.starts_with(b"PXR-USDC") {
        crate_file::read_layer(path, &bytes)?
    } else {
        let mut parser = Parser {
            s: &bytes,
            at: 0,
            depth: 0,
        };
        parser.layer().map_err(|p| invalid(path, p))?
    };
    let meta = |key: &str| {
        layer
            .metadata
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v)
    };
    let up = match meta("upAxis") {
        Some(Value::Text(a)) if a == "Z" => UpAxis::Z,
        Some(Value::Text(a)) if a == "Y" => UpAxis::Y,
        None => UpAxis::Y,
        Some(other) => return Err(unsupported(path, format!("upAxis {other:?}"))),
    };
    let tcps = meta("timeCodesPerSecond")
        .and_then(Value::number)
        .filter(|x| x.is_finite() && *x > 0.0)
        .unwrap_or(24.0);

    let meshes: Vec<usize> = (1..layer.prims.len())
        .filter(|&i| layer.prims[i].kind == "Mesh")
        .collect();
    if meshes.is_empty() {
        let skel = layer
            .prims
            .iter()
            .any(|p| p.kind == "SkelRoot" || p.kind == "BlendShape");
        return Err(unsupported(
            path,
            if skel {
                "no Mesh prim outside UsdSkel: export the evaluated points (Blender: untick \
                 Armatures and Shape Keys)"
            } else {
                "no Mesh prim"
            },
        ));
    }
    let offered: Vec<SceneMesh> = meshes
        .iter()
        .map(|&i| SceneMesh {
            label: layer.prims[i].path.clone(),
            aliases: vec![layer.prims[i].name.clone()],
            vertices: point_count(&layer.prims[i]) as u64,
        })
        .collect();
    let (chosen, mut notes) = chosen_meshes(path, &layer, &meshes, &offered, object)?;
    let composed: Vec<String> = layer
        .prims
        .iter()
        .filter(|p| !p.arcs.is_empty())
        .map(|p| format!("{} ({})", p.path, p.arcs.join(", ")))
        .collect();
    if !composed.is_empty() {
        notes.push(super::ReadNote::new(format!(
            "{}: composition is not followed: {} bring in other layers or prims, and a mesh they hold is not read",
            path.display(),
            composed.join(", ")
        )));
    }
    // The frames: every time code a chosen mesh's points or transforms are sampled at.
    let mut times: Vec<f64> = chosen
        .iter()
        .flat_map(|&m| sample_times(&layer, m))
        .collect();
    times.sort_by(f64::total_cmp);
    times.dedup();
    if times.is_empty() {
        times.push(meta("startTimeCode").and_then(Value::number).unwrap_or(0.0));
    }
    let parts = chosen
        .iter()
        .map(|&m| read_mesh(path, &layer, m, &times))
        .collect::<Result<Vec<_>, _>>()?;
    let even = times.len() >= 2 && {
        let d = times[1] - times[0];
        times
            .windows(2)
            .all(|w| (w[1] - w[0] - d).abs() <= 1e-6 * d.abs().max(1.0))
    };
    let timing = if times.len() == 1 || even {
        Timing {
            start_frame: times[0] as f32,
            sample_rate: if even {
                (times[1] - times[0]) as f32
            } else {
                1.0
            },
            fps: tcps as f32,
            frame_times: None,
        }
    } else {
        Timing {
            fps: tcps as f32,
            frame_times: Some(times.iter().map(|t| (t / tcps) as f32).collect()),
            ..Timing::default()
        }
    };
    LoadedCache::of_parts(path, parts, timing, notes, up)
}

/// Prim `mesh` and its ancestors, nearest first (not the pseudo-root).
fn ancestry(layer: &Layer, mesh: usize) -> Vec<usize> {
    let mut chain = Vec::new();
    let mut at = Some(mesh);
    while let Some(i) = at {
        if i == 0 {
            break;
        }
        chain.push(i);
        at = layer.prims[i].parent;
    }
    chain
}

/// The time codes a mesh's points or its ancestors' transforms are sampled at.
fn sample_times(layer: &Layer, mesh: usize) -> Vec<f64> {
    let mut times: Vec<f64> = layer.prims[mesh]
        .attribute("points")
        .map(|a| a.samples.iter().map(|s| s.0).collect())
        .unwrap_or_default();
    for i in ancestry(layer, mesh) {
        for (name, a) in &layer.prims[i].attributes {
            if name.starts_with("xformOp") {
                times.extend(a.samples.iter().map(|s| s.0));
            }
        }
    }
    times
}

/// The Mesh prims to read: the one `object` names; else every one whose points or
/// transforms are sampled at more than one time code, with a note naming the still ones
/// left out; when none moves, the largest.
fn chosen_meshes(
    path: &Path,
    layer: &Layer,
    meshes: &[usize],
    offered: &[SceneMesh],
    object: Option<&str>,
) -> Result<(Vec<usize>, Vec<super::ReadNote>), FormatError> {
    if object.is_none() && meshes.len() > 1 {
        let moves = |m: usize| {
            let mut t = sample_times(layer, m);
            t.sort_by(f64::total_cmp);
            t.dedup();
            t.len() > 1
        };
        let (moving, still): (Vec<usize>, Vec<usize>) = meshes.iter().partition(|&&m| moves(m));
        if moving.len() > 1 {
            let label = |m: &usize| layer.prims[*m].path.clone();
            let notes = super::moving_meshes_notes(
                path,
                &moving.iter().map(label).collect::<Vec<_>>(),
                &still.iter().map(label).collect::<Vec<_>>(),
            );
            return Ok((moving, notes));
        }
    }
    let (chosen, notes) = choose_mesh(path, "USD", offered, object)?;
    Ok((vec![meshes[chosen]], notes))
}

/// Mesh prim `chosen` at `times`: its points with its ancestors' transforms applied, its
/// faces and its asset.
fn read_mesh(
    path: &Path,
    layer: &Layer,
    chosen: usize,
    times: &[f64],
) -> Result<super::ScenePart, FormatError> {
    let mesh = &layer.prims[chosen];
    if mesh
        .attributes
        .iter()
        .any(|(n, _)| n == "primvars:skel:jointIndices" || n == "skel:blendShapes")
    {
        return Err(unsupported(
            path,
            format!(
                "{} is deformed by UsdSkel (a skeleton or blend shapes), which flatskin does not \
                 evaluate: export the evaluated points instead (Blender: untick Armatures and \
                 Shape Keys in the USD export)",
                mesh.path
            ),
        ));
    }
    let chain = ancestry(layer, chosen);
    let n = point_count(mesh);
    if n == 0 {
        return Err(unsupported(path, format!("{} has no points", mesh.path)));
    }
    let counts = integers(path, mesh, "faceVertexCounts")?;
    let indices = integers(path, mesh, "faceVertexIndices")?;
    let left = matches!(mesh.attribute("orientation").and_then(|a| a.at(0.0)), Some(Value::Text(o)) if o == "leftHanded");
    let triangles = fan_polygons(counts.iter().copied(), &indices, n as u64, left)
        .map_err(|e| malformed(path, format!("{}: {e}", mesh.path)))?;
    let corners = super::fan_corners(&counts, left);
    let mut positions = Vec::with_capacity(n * times.len());
    let points = mesh
        .attribute("points")
        .ok_or_else(|| unsupported(path, format!("{} has no points", mesh.path)))?;
    for &t in times {
        let v = points
            .at(t)
            .ok_or_else(|| unsupported(path, "points without a value"))?;
        let local = vec3s(path, mesh, &v)?;
        if local.len() != n {
            return Err(unsupported(
                path,
                format!(
                    "{} has {} points at time {t} but {n} at the first: the topology changes",
                    mesh.path,
                    local.len()
                ),
            ));
        }
        let mut world = Matrix4::identity();
        for &i in &chain {
            let (m, reset) = local_transform(path, &layer.prims[i], t)?;
            world = m * world;
            if reset {
                break;
            }
        }
        positions.extend(local.iter().map(|p| {
            let q = world.transform_point(&nalgebra::Point3::new(p[0], p[1], p[2]));
            [q.x as f32, q.y as f32, q.z as f32]
        }));
    }
    let asset = mesh_asset(
        path,
        layer,
        chosen,
        &counts,
        &indices,
        &corners,
        times.len(),
    )?;
    Ok(super::ScenePart {
        name: mesh.name.clone(),
        vertices: n,
        positions,
        triangles,
        asset,
    })
}

/// The asset of Mesh prim `mesh`: its texture-coordinate primvars (`primvars:st` and any
/// other of two components; kept V up, as
/// [`AttributeKind::TexCoordUp`](crate::player::AttributeKind::TexCoordUp)) and
/// `primvars:displayColor`, each at its interpolation (faceVarying, vertex or varying,
/// uniform, constant) and through its `:indices` when it has them; and its materials: the
/// `GeomSubset` children of family `materialBind` (each a material, named by its binding's
/// target, else by the subset), and the mesh's own binding for the other faces.
fn mesh_asset(
    path: &Path,
    layer: &Layer,
    mesh: usize,
    counts: &[i64],
    indices: &[i64],
    corners: &[(usize, [usize; 3])],
    frames: usize,
) -> Result<crate::player::Asset, FormatError> {
    use crate::player::AttributeKind;
    use crate::player::asset::NO_MATERIAL;
    let prim = &layer.prims[mesh];
    // Every corner's point and face, in face-index order.
    let mut face_of = Vec::with_capacity(indices.len());
    for (f, &c) in counts.iter().enumerate() {
        face_of.extend(std::iter::repeat_n(f, c.max(0) as usize));
    }
    let mut attributes = Vec::new();
    for (name, a) in &prim.attributes {
        let Some(short) = name.strip_prefix("primvars:") else {
            continue;
        };
        if short.ends_with(":indices") || short.contains(':') {
            continue;
        }
        let Some(Value::Array { width, data }) = a
            .default
            .clone()
            .or_else(|| a.samples.first().map(|s| s.1.clone()))
        else {
            continue;
        };
        let kind = match (short, width) {
            ("displayColor", 3) => AttributeKind::Color,
            // USD's V runs up: kept so (format 1.5), the UVs go back out bit for bit.
            (_, 2) => AttributeKind::TexCoordUp,
            _ => continue,
        };
        let count = data.len() / width;
        let values: Vec<f32> = data.iter().map(|&x| x as f32).collect();
        let own: Option<Vec<i64>> = prim
            .attribute(&format!("{name}:indices"))
            .map(|_| integers(path, prim, &format!("{name}:indices")))
            .transpose()?;
        let interpolation = a.interpolation.as_deref().unwrap_or("constant");
        let mut per_corner = Vec::with_capacity(indices.len());
        for (k, &point) in indices.iter().enumerate() {
            let element = match interpolation {
                "faceVarying" => k as i64,
                "vertex" | "varying" => point,
                "uniform" => face_of.get(k).copied().unwrap_or(0) as i64,
                _ => 0,
            };
            let value = match &own {
                Some(ix) => ix.get(element as usize).copied().unwrap_or(-1),
                None => element,
            };
            let value = u32::try_from(value)
                .ok()
                .filter(|&v| (v as usize) < count)
                .ok_or_else(|| {
                    malformed(
                        path,
                        format!(
                            "{}: {name} has no value {value} (it has {count}; {interpolation})",
                            prim.path
                        ),
                    )
                })?;
            per_corner.push(value);
        }
        let components = width;
        attributes.push((kind, short.to_string(), components, values, per_corner));
    }
    // Materials: the subsets', then the mesh's own binding for the faces they leave.
    let target = |p: &Prim| match p
        .attribute("rel:material:binding")
        .and_then(|a| a.default.clone())
    {
        Some(Value::Path(t)) => t.rsplit('/').next().map(str::to_string),
        _ => None,
    };
    let mut names: Vec<String> = Vec::new();
    let id = |name: String, names: &mut Vec<String>| -> u16 {
        match names.iter().position(|n| *n == name) {
            Some(i) => i as u16,
            None => {
                names.push(name);
                (names.len() - 1) as u16
            }
        }
    };
    let mut of_face = vec![NO_MATERIAL; counts.len()];
    for &c in &prim.children {
        let subset = &layer.prims[c];
        let family = match subset
            .attribute("familyName")
            .and_then(|a| a.default.clone())
        {
            Some(Value::Text(f)) => f,
            _ => "materialBind".into(),
        };
        if subset.kind != "GeomSubset" || family != "materialBind" {
            continue;
        }
        let m = id(
            target(subset).unwrap_or_else(|| subset.name.clone()),
            &mut names,
        );
        for f in integers(path, subset, "indices")? {
            let slot = usize::try_from(f)
                .ok()
                .and_then(|f| of_face.get_mut(f))
                .ok_or_else(|| {
                    malformed(path, format!("{}: face {f} is not a face", subset.path))
                })?;
            *slot = m;
        }
    }
    if let Some(own) = target(prim) {
        let m = id(own, &mut names);
        for slot in of_face.iter_mut().filter(|s| **s == NO_MATERIAL) {
            *slot = m;
        }
    }
    super::scene_asset(
        path, &prim.name, attributes, &names, &of_face, corners, frames,
    )
}
