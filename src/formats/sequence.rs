//! OBJ sequences: one OBJ file per frame, same vertex order in each.
//!
//! A sequence is named by a folder (every `.obj` in it), a glob (`frames/*.obj`) or a printf
//! pattern (`frame_%04d.obj`). A file's frame number is the last run of digits in its name
//! before the extension; frames are sorted numerically. A `-` right before the digits is a
//! minus sign only when the sequence also holds names without it (Blender writes `name-0012.obj`
//! for frame -12 beside `name0012.obj`).

use std::path::{Path, PathBuf};

use super::{FormatError, Problem, invalid, io_err};
use crate::animation::{Cache, Mesh, Timing};

/// One file of a sequence with its frame number.
#[derive(Clone, Debug, PartialEq)]
pub struct SequenceFile {
    /// Frame number taken from the file name.
    pub number: i64,
    /// The file.
    pub path: PathBuf,
}

/// True when `s` names a printf pattern (`%d`, `%4d`, `%04d`).
pub fn is_printf_pattern(s: &str) -> bool {
    parse_printf(s).is_some()
}

/// True when `s` holds glob wildcards.
pub fn is_glob(s: &str) -> bool {
    s.contains(['*', '?', '['])
}

/// Splits `pre%0Wdpost` into (pre, width, post).
fn parse_printf(s: &str) -> Option<(&str, usize, &str)> {
    let at = s.find('%')?;
    let rest = &s[at + 1..];
    let digits = rest.bytes().take_while(|b| b.is_ascii_digit()).count();
    if rest.as_bytes().get(digits) != Some(&b'd') {
        return None;
    }
    let width = rest[..digits].parse().unwrap_or(0);
    Some((&s[..at], width, &rest[digits + 1..]))
}

/// Formats frame `number` into a printf pattern (`%04d` zero-pads to width 4, sign first).
pub fn format_printf(pattern: &str, number: i64) -> Option<String> {
    let (pre, width, post) = parse_printf(pattern)?;
    Some(format!("{pre}{number:0width$}{post}"))
}

/// The last run of ASCII digits in a file stem: (start, end) byte offsets.
fn last_digit_run(stem: &str) -> Option<(usize, usize)> {
    let b = stem.as_bytes();
    let end = b.iter().rposition(|c| c.is_ascii_digit())? + 1;
    let start = b[..end]
        .iter()
        .rposition(|c| !c.is_ascii_digit())
        .map_or(0, |k| k + 1);
    Some((start, end))
}

/// Lists the files of a sequence named by a folder, glob or printf pattern, sorted by frame
/// number. Errors when nothing matches, a name has no digits, or two files share a number.
pub fn list_sequence(spec: &Path) -> Result<Vec<SequenceFile>, FormatError> {
    let s = spec.to_string_lossy().to_string();
    let candidates: Vec<PathBuf> = if spec.is_dir() {
        let mut v = Vec::new();
        for entry in std::fs::read_dir(spec).map_err(|e| io_err(spec, e))? {
            let p = entry.map_err(|e| io_err(spec, e))?.path();
            if p.is_file() && p.extension().is_some_and(|e| e.eq_ignore_ascii_case("obj")) {
                v.push(p);
            }
        }
        v
    } else if let Some((pre, _, post)) = parse_printf(&s) {
        let pattern = Path::new(pre);
        let (dir, prefix) = if pre.ends_with('/') || pre.is_empty() {
            (
                PathBuf::from(if pre.is_empty() { "." } else { pre }),
                String::new(),
            )
        } else {
            let dir = pattern.parent().filter(|d| !d.as_os_str().is_empty());
            let prefix = pattern
                .file_name()
                .map(|f| f.to_string_lossy().to_string())
                .unwrap_or_default();
            (
                dir.map_or_else(|| PathBuf::from("."), Path::to_path_buf),
                prefix,
            )
        };
        let mut v = Vec::new();
        let entries = std::fs::read_dir(&dir).map_err(|e| io_err(&dir, e))?;
        for entry in entries {
            let p = entry.map_err(|e| io_err(&dir, e))?.path();
            let name = p
                .file_name()
                .map(|f| f.to_string_lossy().to_string())
                .unwrap_or_default();
            if let Some(mid) = name
                .strip_prefix(prefix.as_str())
                .and_then(|r| r.strip_suffix(post))
            {
                let digits = mid.strip_prefix('-').unwrap_or(mid);
                if !digits.is_empty() && digits.bytes().all(|b| b.is_ascii_digit()) {
                    v.push(if pre.is_empty() {
                        PathBuf::from(&name)
                    } else {
                        dir.join(&name)
                    });
                }
            }
        }
        v
    } else if is_glob(&s) {
        let paths = glob::glob(&s).map_err(|e| {
            invalid(
                spec,
                Problem::Pattern {
                    message: e.to_string(),
                },
            )
        })?;
        paths
            .filter_map(Result::ok)
            .filter(|p| p.is_file())
            .collect()
    } else {
        return Err(io_err(
            spec,
            std::io::Error::new(
                std::io::ErrorKind::NotFound,
                "no such file, folder or sequence pattern",
            ),
        ));
    };
    number_files(spec, candidates)
}

/// Assigns frame numbers to files and sorts them (see the module documentation).
fn number_files(spec: &Path, files: Vec<PathBuf>) -> Result<Vec<SequenceFile>, FormatError> {
    if files.is_empty() {
        return Err(invalid(spec, Problem::Empty { what: "OBJ files" }));
    }
    struct Parsed {
        path: PathBuf,
        value: i64,
        dashed: bool,
        prefix: String,
    }
    let mut parsed = Vec::with_capacity(files.len());
    for path in files {
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy().to_string())
            .unwrap_or_default();
        let Some((a, b)) = last_digit_run(&stem) else {
            return Err(invalid(&path, Problem::NoFrameNumber));
        };
        let value: i64 = stem[a..b]
            .parse()
            .map_err(|_| invalid(&path, Problem::NoFrameNumber))?;
        let dashed = a > 0 && stem.as_bytes()[a - 1] == b'-';
        let prefix = stem[..if dashed { a - 1 } else { a }].to_string();
        parsed.push(Parsed {
            path,
            value,
            dashed,
            prefix,
        });
    }
    let mut out: Vec<SequenceFile> = parsed
        .iter()
        .map(|p| {
            let signed = p.dashed && parsed.iter().any(|q| !q.dashed && q.prefix == p.prefix);
            SequenceFile {
                number: if signed { -p.value } else { p.value },
                path: p.path.clone(),
            }
        })
        .collect();
    out.sort_by(|x, y| x.number.cmp(&y.number).then_with(|| x.path.cmp(&y.path)));
    for w in out.windows(2) {
        if w[0].number == w[1].number {
            return Err(invalid(
                &w[1].path,
                Problem::DuplicateFrame {
                    number: w[0].number,
                    other: w[0].path.clone(),
                },
            ));
        }
    }
    Ok(out)
}

/// Reads an OBJ sequence. Returns the cache, the first file's mesh (its faces give the topology
/// when no rest mesh is given) and notes on gaps in the numbering.
pub fn read_sequence(spec: &Path) -> Result<(Cache, Mesh, Vec<super::ReadNote>), FormatError> {
    let files = list_sequence(spec)?;
    let first = super::obj::read_obj(&files[0].path)?;
    let n = first.positions.len();
    let mut positions = Vec::with_capacity(n.saturating_mul(files.len()));
    positions.extend_from_slice(&first.positions);
    for f in &files[1..] {
        let m = super::obj::read_obj(&f.path)?;
        if m.positions.len() != n {
            return Err(invalid(
                &f.path,
                Problem::VertexCount {
                    expected: n,
                    found: m.positions.len(),
                    reference: files[0].path.clone(),
                },
            ));
        }
        positions.extend_from_slice(&m.positions);
    }
    // Sample rate: the smallest step between numbers; larger steps are gaps.
    let step = files
        .windows(2)
        .map(|w| w[1].number - w[0].number)
        .min()
        .unwrap_or(1);
    let mut notes = Vec::new();
    for w in files.windows(2) {
        let d = w[1].number - w[0].number;
        if d != step {
            notes.push(super::ReadNote::new(format!(
                "{}: gap in the sequence: frames {} to {} are missing (after {})",
                spec.display(),
                w[0].number + step,
                w[1].number - step,
                w[0].path.display()
            )));
        }
    }
    let cache = Cache {
        vertices: n,
        positions,
        timing: Timing {
            start_frame: files[0].number as f32,
            sample_rate: step as f32,
            ..Timing::default()
        },
    };
    Ok((cache, first, notes))
}

/// The files [`write_sequence`] writes for `frames` frames with `timing`: `target` is a printf
/// pattern (`out/frame_%04d.obj`) or a folder (files `frame_%04d.obj` in it). Files are
/// numbered by the timing's frame numbers when they are whole numbers, else `0..P`.
pub fn sequence_names(
    target: &Path,
    frames: usize,
    timing: &crate::animation::Timing,
) -> Vec<PathBuf> {
    let s = target.to_string_lossy().to_string();
    let pattern = if is_printf_pattern(&s) {
        s
    } else {
        target.join("frame_%04d.obj").to_string_lossy().to_string()
    };
    let whole = (0..frames).all(|p| {
        let x = timing.frame_number(p);
        x.fract() == 0.0 && x.abs() < 1e15
    }) && timing.sample_rate != 0.0;
    (0..frames)
        .map(|p| {
            let number = if whole {
                timing.frame_number(p) as i64
            } else {
                p as i64
            };
            PathBuf::from(format_printf(&pattern, number).unwrap_or_else(|| pattern.clone()))
        })
        .collect()
}

/// Writes a cache as an OBJ sequence with the given triangles, to the files
/// [`sequence_names`] gives (folders are created when missing; each file is written whole or
/// not at all).
pub fn write_sequence(
    target: &Path,
    cache: &Cache,
    triangles: &[[u32; 3]],
) -> Result<Vec<PathBuf>, FormatError> {
    super::write_frames(
        super::CacheKind::ObjSequence,
        target,
        cache,
        triangles,
        super::writer::Scene::bare(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn printf_patterns() {
        assert_eq!(format_printf("a/f_%04d.obj", 12).unwrap(), "a/f_0012.obj");
        assert_eq!(format_printf("f%d.obj", 7).unwrap(), "f7.obj");
        assert_eq!(format_printf("f%04d.obj", -12).unwrap(), "f-012.obj");
        assert!(format_printf("f.obj", 1).is_none());
        assert!(!is_printf_pattern("100%.obj"));
    }

    #[test]
    fn numeric_sort_and_blender_negative_frames() {
        let files = [
            "x/name0010.obj",
            "x/name0002.obj",
            "x/name-0003.obj",
            "x/name0000.obj",
        ];
        let out = number_files(Path::new("x"), files.iter().map(PathBuf::from).collect()).unwrap();
        let numbers: Vec<i64> = out.iter().map(|f| f.number).collect();
        assert_eq!(numbers, vec![-3, 0, 2, 10]);
        // Dash as separator everywhere: not a sign.
        let files = ["c-0002.obj", "c-0010.obj", "c-0001.obj"];
        let out = number_files(Path::new("."), files.iter().map(PathBuf::from).collect()).unwrap();
        let numbers: Vec<i64> = out.iter().map(|f| f.number).collect();
        assert_eq!(numbers, vec![1, 2, 10]);
    }

    #[test]
    fn duplicate_and_unnumbered_names_are_errors() {
        let files = ["a_01.obj", "b_1.obj"];
        let e =
            number_files(Path::new("."), files.iter().map(PathBuf::from).collect()).unwrap_err();
        assert!(e.to_string().contains("frame number 1"), "{e}");
        let e = number_files(Path::new("."), vec![PathBuf::from("mesh.obj")]).unwrap_err();
        assert!(e.to_string().contains("mesh.obj"), "{e}");
    }
}
