//! Wavefront OBJ meshes: `v` and `f` statements, in file order, with `vt`, `vn`, `usemtl` and
//! `mtllib` ([`ObjExtras`]).
//!
//! Vertex order is the contract: vertex `i` is the i-th `v` line, whatever the faces reference
//! (unreferenced vertices are kept). Faces (`f a b c ...`, with `a`, `a/t`, `a/t/n` or `a//n`
//! corners, 1-based or negative = relative) are fan-triangulated. Every other statement is
//! ignored.

use std::io::Write;
use std::path::Path;

use super::{FormatError, Problem, invalid, io_err};
use crate::animation::Mesh;

/// Reads an OBJ file into a mesh, keeping the raw `v` order.
pub fn read_obj(path: &Path) -> Result<Mesh, FormatError> {
    Ok(read_obj_with_extras(path)?.0)
}

/// Reads an OBJ file's mesh with its UVs, normals and materials ([`ObjExtras`]).
pub fn read_obj_with_extras(path: &Path) -> Result<(Mesh, ObjExtras), FormatError> {
    let text = std::fs::read(path).map_err(|e| io_err(path, e))?;
    let text = String::from_utf8_lossy(&text);
    parse_obj_with_extras(&text).map_err(|problem| invalid(path, problem))
}

/// What an OBJ file carries besides positions and faces, per triangle corner (corner `3 t +
/// c` of triangle `t`, in the fan order of the faces).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ObjExtras {
    /// `vt` values turned to glTF's convention (`v` down: `(u, 1 - v)`) and each corner's
    /// index into them, when a face gives texture corners (others index a `(0, 0)` added last).
    pub uv: Option<(Vec<[f32; 2]>, Vec<u32>)>,
    /// `vn` values and each corner's index, likewise (`(0, 0, 0)` for corners without one).
    pub normals: Option<(Vec<[f32; 3]>, Vec<u32>)>,
    /// `usemtl` names in order of first use.
    pub materials: Vec<String>,
    /// Each triangle's material (an index into `materials`), when the file names any.
    pub face_material: Vec<u16>,
    /// `mtllib` files, as written (kept as references).
    pub libraries: Vec<String>,
}

/// Parses OBJ text (see the module documentation).
pub fn parse_obj(text: &str) -> Result<Mesh, Problem> {
    Ok(parse_obj_with_extras(text)?.0)
}

/// A face corner: vertex, texture and normal indices (0-based, resolved), as written.
type Corner = (i64, Option<i64>, Option<i64>);

/// Resolves a 1-based or negative (relative) OBJ index against the `count` read so far.
fn resolve(tok: &str, count: usize, line: usize) -> Result<i64, Problem> {
    let idx: i64 = tok.parse().map_err(|_| Problem::Parse {
        line,
        message: format!("`{tok}` is not a face corner"),
    })?;
    let abs = if idx < 0 { count as i64 + idx } else { idx - 1 };
    if idx == 0 || abs < 0 {
        return Err(Problem::FaceIndex {
            line,
            index: idx,
            vertices: count,
        });
    }
    Ok(abs)
}

/// Numbers of a `v`, `vt` or `vn` line: `need` of them (`vt`'s third is optional).
fn numbers<const K: usize>(
    tokens: &mut std::str::SplitAsciiWhitespace,
    what: &str,
    line: usize,
) -> Result<[f32; K], Problem> {
    let mut out = [0f32; K];
    for c in &mut out {
        let tok = tokens.next().ok_or(Problem::Parse {
            line,
            message: format!("a `{what}` line needs {K} numbers"),
        })?;
        *c = tok.parse::<f32>().map_err(|_| Problem::Parse {
            line,
            message: format!("`{tok}` is not a number"),
        })?;
        if !c.is_finite() {
            return Err(Problem::NonFiniteAt { line });
        }
    }
    Ok(out)
}

/// Parses OBJ text with its UVs, normals and materials (see [`ObjExtras`]).
pub fn parse_obj_with_extras(text: &str) -> Result<(Mesh, ObjExtras), Problem> {
    let mut mesh = Mesh::default();
    let mut extras = ObjExtras::default();
    let (mut uvs, mut normals): (Vec<[f32; 2]>, Vec<[f32; 3]>) = (Vec::new(), Vec::new());
    let mut faces: Vec<(usize, Vec<Corner>, u16)> = Vec::new();
    let mut material = u16::MAX;
    let mut pending = String::new();
    for (k, raw) in text.lines().enumerate() {
        let line_no = k + 1;
        // Line continuation: a trailing backslash joins the next line.
        if let Some(stripped) = raw.strip_suffix('\\') {
            pending.push_str(stripped);
            pending.push(' ');
            continue;
        }
        let joined;
        let line = if pending.is_empty() {
            raw
        } else {
            pending.push_str(raw);
            joined = std::mem::take(&mut pending);
            joined.as_str()
        };
        let line = line.split('#').next().unwrap_or("");
        let mut tokens = line.split_ascii_whitespace();
        match tokens.next() {
            Some("v") => mesh
                .positions
                .push(numbers::<3>(&mut tokens, "v", line_no)?),
            Some("vt") => {
                let [u, v] = numbers::<2>(&mut tokens, "vt", line_no)?;
                uvs.push([u, 1.0 - v]);
            }
            Some("vn") => normals.push(numbers::<3>(&mut tokens, "vn", line_no)?),
            Some("usemtl") => {
                let name = tokens.collect::<Vec<_>>().join(" ");
                let id = match extras.materials.iter().position(|m| *m == name) {
                    Some(i) => i,
                    None => {
                        extras.materials.push(name);
                        extras.materials.len() - 1
                    }
                };
                material =
                    u16::try_from(id)
                        .ok()
                        .filter(|&m| m < u16::MAX)
                        .ok_or(Problem::Parse {
                            line: line_no,
                            message: "more than 65,534 materials".into(),
                        })?;
            }
            Some("mtllib") => extras.libraries.extend(tokens.map(str::to_string)),
            Some("f") => {
                let mut corners = Vec::with_capacity(4);
                for tok in tokens {
                    let mut parts = tok.split('/');
                    let v = resolve(parts.next().unwrap_or(""), mesh.positions.len(), line_no)?;
                    let mut other = |count: usize| -> Result<Option<i64>, Problem> {
                        match parts.next() {
                            None | Some("") => Ok(None),
                            Some(t) => resolve(t, count, line_no).map(Some),
                        }
                    };
                    let t = other(uvs.len())?;
                    let n = other(normals.len())?;
                    corners.push((v, t, n));
                }
                if corners.len() < 3 {
                    return Err(Problem::Parse {
                        line: line_no,
                        message: format!(
                            "a face needs at least 3 corners, found {}",
                            corners.len()
                        ),
                    });
                }
                faces.push((line_no, corners, material));
            }
            _ => {}
        }
    }
    let n = mesh.positions.len();
    // Faces may reference values declared later in the file: check ranges at the end.
    let any_uv = faces.iter().flat_map(|f| &f.1).any(|c| c.1.is_some());
    let any_normal = faces.iter().flat_map(|f| &f.1).any(|c| c.2.is_some());
    let (mut uv_corners, mut normal_corners) = (Vec::new(), Vec::new());
    let mut face_material = Vec::new();
    for (line, corners, material) in faces {
        for &(v, t, nn) in &corners {
            let out = |index: i64, count: usize| Problem::FaceIndex {
                line,
                index: index + 1,
                vertices: count,
            };
            if v as usize >= n {
                return Err(out(v, n));
            }
            if let Some(t) = t.filter(|&t| t as usize >= uvs.len()) {
                return Err(out(t, uvs.len()));
            }
            if let Some(x) = nn.filter(|&x| x as usize >= normals.len()) {
                return Err(out(x, normals.len()));
            }
        }
        for k in 1..corners.len() - 1 {
            let fan = [corners[0], corners[k], corners[k + 1]];
            mesh.triangles.push(fan.map(|c| c.0 as u32));
            uv_corners.extend(fan.map(|c| c.1.map_or(uvs.len() as u32, |t| t as u32)));
            normal_corners.extend(fan.map(|c| c.2.map_or(normals.len() as u32, |x| x as u32)));
            face_material.push(material);
        }
    }
    if n == 0 {
        return Err(Problem::Empty { what: "vertices" });
    }
    if any_uv {
        if uv_corners.iter().any(|&c| c as usize == uvs.len()) {
            uvs.push([0.0, 0.0]);
        }
        extras.uv = Some((uvs, uv_corners));
    }
    if any_normal {
        if normal_corners.iter().any(|&c| c as usize == normals.len()) {
            normals.push([0.0, 0.0, 0.0]);
        }
        extras.normals = Some((normals, normal_corners));
    }
    if !extras.materials.is_empty() {
        extras.face_material = face_material;
    }
    Ok((mesh, extras))
}

/// Writes positions and triangles as OBJ (`v` then `f` lines, 1-based). Coordinates use the
/// shortest decimal that reads back to the same f32, so a round trip is bit-exact.
pub fn write_obj(
    path: &Path,
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
) -> Result<(), FormatError> {
    super::write_file(path, |w| {
        for v in positions {
            writeln!(w, "v {} {} {}", v[0], v[1], v[2])?;
        }
        for t in triangles {
            writeln!(w, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1)?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_raw_vertex_order_and_fans_polygons() {
        let text = "# c\nv 0 0 0\nv 9 9 9\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nf 1/1 3/1 4/1 5/1\no x\ns off\n";
        let m = parse_obj(text).unwrap();
        assert_eq!(m.positions.len(), 5);
        assert_eq!(m.positions[1], [9.0, 9.0, 9.0]); // unreferenced, kept in place
        assert_eq!(m.triangles, vec![[0, 2, 3], [0, 3, 4]]);
    }

    #[test]
    fn uvs_normals_and_materials_come_per_corner() {
        let text = "mtllib a.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0.25\nvn 0 0 1\n\
                    usemtl red\nf 1/1/1 2/2/1 3/2/1 4/1/1\nusemtl blue\nf 1 2 3\n";
        let (m, x) = parse_obj_with_extras(text).unwrap();
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3], [0, 1, 2]]);
        let (uv, corners) = x.uv.unwrap();
        // v turned to glTF's (1 - v); the untextured face's corners take an added (0, 0).
        assert_eq!(uv, vec![[0.0, 1.0], [1.0, 0.75], [0.0, 0.0]]);
        assert_eq!(corners, vec![0, 1, 1, 0, 1, 0, 2, 2, 2]);
        assert_eq!(x.normals.unwrap().1, vec![0, 0, 0, 0, 0, 0, 1, 1, 1]);
        assert_eq!(x.materials, ["red", "blue"]);
        assert_eq!(x.face_material, vec![0, 0, 1]);
        assert_eq!(x.libraries, ["a.mtl"]);
        assert!(matches!(
            parse_obj_with_extras("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/2 3/1\n"),
            Err(Problem::FaceIndex { index: 2, .. })
        ));
    }

    #[test]
    fn negative_indices_are_relative() {
        let m = parse_obj("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\n").unwrap();
        assert_eq!(m.triangles, vec![[0, 1, 2]]);
    }

    #[test]
    fn rejects_out_of_range_and_bad_numbers() {
        assert!(matches!(
            parse_obj("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n"),
            Err(Problem::FaceIndex {
                line: 4,
                index: 4,
                ..
            })
        ));
        assert!(matches!(
            parse_obj("v 0 x 0\n"),
            Err(Problem::Parse { line: 1, .. })
        ));
        assert!(matches!(
            parse_obj("v 0 nan 0\n"),
            Err(Problem::NonFiniteAt { line: 1 })
        ));
        assert!(matches!(parse_obj("v 0 0\n"), Err(Problem::Parse { .. })));
        assert!(matches!(
            parse_obj("f 1 2 3\n"),
            Err(Problem::FaceIndex { .. })
        ));
        assert!(matches!(
            parse_obj("# nothing\n"),
            Err(Problem::Empty { .. })
        ));
    }
}
