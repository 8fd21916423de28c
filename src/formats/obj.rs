//! Wavefront OBJ meshes: `v` and `f` statements, in file order.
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
    let text = std::fs::read(path).map_err(|e| io_err(path, e))?;
    let text = String::from_utf8_lossy(&text);
    parse_obj(&text).map_err(|problem| invalid(path, problem))
}

/// Parses OBJ text (see the module documentation).
pub fn parse_obj(text: &str) -> Result<Mesh, Problem> {
    let mut mesh = Mesh::default();
    let mut faces: Vec<(usize, Vec<i64>)> = Vec::new();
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
            Some("v") => {
                let mut xyz = [0f32; 3];
                for c in &mut xyz {
                    let tok = tokens.next().ok_or(Problem::Parse {
                        line: line_no,
                        message: "a `v` line needs three coordinates".into(),
                    })?;
                    *c = tok.parse::<f32>().map_err(|_| Problem::Parse {
                        line: line_no,
                        message: format!("`{tok}` is not a number"),
                    })?;
                    if !c.is_finite() {
                        return Err(Problem::NonFiniteAt { line: line_no });
                    }
                }
                mesh.positions.push(xyz);
            }
            Some("f") => {
                let mut corners = Vec::with_capacity(4);
                for tok in tokens {
                    let idx = tok.split('/').next().unwrap_or("");
                    let idx: i64 = idx.parse().map_err(|_| Problem::Parse {
                        line: line_no,
                        message: format!("`{tok}` is not a face corner"),
                    })?;
                    // Resolve relative (negative) indices against the vertices read so far.
                    let abs = if idx < 0 {
                        mesh.positions.len() as i64 + idx
                    } else {
                        idx - 1
                    };
                    if idx == 0 || abs < 0 {
                        return Err(Problem::FaceIndex {
                            line: line_no,
                            index: idx,
                            vertices: mesh.positions.len(),
                        });
                    }
                    corners.push(abs);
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
                faces.push((line_no, corners));
            }
            _ => {}
        }
    }
    // Faces may reference vertices declared later in the file: check ranges at the end.
    let n = mesh.positions.len();
    for (line, corners) in faces {
        if let Some(&bad) = corners.iter().find(|&&c| c as usize >= n) {
            return Err(Problem::FaceIndex {
                line,
                index: bad + 1,
                vertices: n,
            });
        }
        for k in 1..corners.len() - 1 {
            mesh.triangles
                .push([corners[0] as u32, corners[k] as u32, corners[k + 1] as u32]);
        }
    }
    if n == 0 {
        return Err(Problem::Empty { what: "vertices" });
    }
    Ok(mesh)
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
