//! Which format a path holds: [`CacheKind`], from its extension or its first bytes.

use std::path::Path;

use super::*;

/// The kind of a frames file or sequence, from its name.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CacheKind {
    /// Point Cache 2.
    Pc2,
    /// MDD.
    Mdd,
    /// OBJ sequence (folder, glob or printf pattern).
    ObjSequence,
    /// Alembic (`.abc`, Ogawa): a mesh with its faces and every sample.
    Alembic,
    /// glTF 2.0 (`.gltf`, `.glb`): a mesh evaluated at its first animation's keys.
    Gltf,
    /// USD (`.usd`, `.usda`, `.usdc`): a mesh's points samples, text or binary layers.
    Usd,
}

pub(crate) fn lowercase_extension(path: &Path) -> Option<String> {
    path.extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
}

impl CacheKind {
    /// Classifies a path: `.pc2`, `.mdd`, else a folder or a glob / printf pattern is an OBJ
    /// sequence. An existing single `.obj` file is not a cache.
    pub fn of(path: &Path) -> Result<CacheKind, FormatError> {
        let s = path.to_string_lossy();
        match CacheKind::of_file_name(path) {
            Some(kind) => Ok(kind),
            _ if path.is_dir() || sequence::is_printf_pattern(&s) || sequence::is_glob(&s) => {
                Ok(CacheKind::ObjSequence)
            }
            _ if !path.exists() => Err(io_err(
                path,
                std::io::Error::new(std::io::ErrorKind::NotFound, "not found"),
            )),
            _ => Err(invalid(
                path,
                Problem::UnknownFormat {
                    hint: "expected a .pc2, .mdd, .abc, .gltf, .glb, .usd, .usda or .usdc file, or an OBJ sequence (a folder, a glob or a %d pattern)",
                },
            )),
        }
    }

    /// The kind a single file's name says (its extension), without looking at the disk.
    pub(crate) fn of_file_name(path: &Path) -> Option<CacheKind> {
        match lowercase_extension(path).as_deref()? {
            "pc2" => Some(CacheKind::Pc2),
            "mdd" => Some(CacheKind::Mdd),
            "abc" => Some(CacheKind::Alembic),
            "gltf" | "glb" => Some(CacheKind::Gltf),
            "usd" | "usda" | "usdc" | "usdz" => Some(CacheKind::Usd),
            _ => None,
        }
    }

    /// Classifies an output path: `.pc2`, `.mdd`, `.abc` (Alembic), `.usda` (USD text),
    /// `.usdc` or `.usd` (USD's binary crate form, as USD writes `.usd`), a `%d` pattern, or a folder (existing, ending in `/`, or without an extension)
    /// for an OBJ sequence.
    pub fn of_output(path: &Path) -> Result<CacheKind, FormatError> {
        let s = path.to_string_lossy();
        let ext = lowercase_extension(path);
        match ext.as_deref() {
            Some("pc2") => Ok(CacheKind::Pc2),
            Some("mdd") => Ok(CacheKind::Mdd),
            Some("abc") => Ok(CacheKind::Alembic),
            Some("usda" | "usdc" | "usd") => Ok(CacheKind::Usd),
            _ if sequence::is_printf_pattern(&s)
                || path.is_dir()
                || s.ends_with('/')
                || ext.is_none() =>
            {
                Ok(CacheKind::ObjSequence)
            }
            _ => Err(invalid(
                path,
                Problem::UnknownFormat {
                    hint: "write .abc (Alembic), .usdc, .usd or .usda (USD), .pc2, .mdd, an OBJ sequence pattern with %d (frame_%04d.obj) or a folder",
                },
            )),
        }
    }
}
