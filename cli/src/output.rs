//! Where the command line writes, checked before any work: an output is never one of the
//! inputs, its folder exists, and its name says what it will hold. The writers themselves
//! (`flatskin::formats::write_file`) replace a file only once it is complete.

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use flatskin::formats::{self, CacheKind, Input};

/// What a command writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Writes {
    /// A `.fsk` container (`encode`).
    Container,
    /// Frames: `.pc2`, `.mdd` or an OBJ sequence (`fit`, `decode`, `convert`).
    Frames,
    /// glTF 2.0: `.glb` or `.gltf` (`export`).
    Gltf,
}

/// Every file an input names: the rest mesh, the frames file, or each file of an OBJ
/// sequence.
pub fn input_files(input: &Input) -> Result<Vec<PathBuf>> {
    let (rest, frames) = input.resolve()?;
    let mut files: Vec<PathBuf> = rest.into_iter().collect();
    if frames.is_file() {
        files.push(frames);
    } else if let Ok(sequence) = formats::sequence::list_sequence(&frames) {
        files.extend(sequence.into_iter().map(|f| f.path));
    }
    Ok(files)
}

fn extension(path: &Path) -> Option<String> {
    path.extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
}

/// True when `a` and `b` name one existing file (through links, `..`, or hard links).
fn same_file(a: &Path, b: &Path) -> bool {
    let (Ok(x), Ok(y)) = (std::fs::canonicalize(a), std::fs::canonicalize(b)) else {
        return false;
    };
    if x == y {
        return true;
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        if let (Ok(m), Ok(n)) = (std::fs::metadata(&x), std::fs::metadata(&y)) {
            return m.dev() == n.dev() && m.ino() == n.ino();
        }
    }
    false
}

/// Refuses to write any of `outputs` when it is one of `inputs`.
pub fn refuse_inputs(outputs: &[PathBuf], inputs: &[PathBuf]) -> Result<()> {
    for out in outputs {
        if let Some(input) = inputs.iter().find(|i| same_file(out, i)) {
            bail!(
                "{}: the output would overwrite the input {}; choose another output name",
                out.display(),
                input.display()
            );
        }
    }
    Ok(())
}

/// Checks `output` before any work: its name matches what is written, the folder it goes into
/// exists, and it is not one of `inputs` (for an OBJ sequence the file names depend on the
/// frames: check them with [`refuse_inputs`] once they are known).
pub fn check(output: &Path, writes: Writes, inputs: &[PathBuf]) -> Result<()> {
    let ext = extension(output);
    let shown = output.display();
    match writes {
        Writes::Container => {
            if ext.as_deref() != Some("fsk") {
                let hint = match ext.as_deref() {
                    Some("pc2" | "mdd" | "obj") => {
                        " (to write frames, encode to a .fsk and then run `flatskin decode`)"
                    }
                    _ => "",
                };
                bail!("{shown}: encode writes a .fsk container; name the output *.fsk{hint}");
            }
            if output.is_dir() {
                bail!("{shown}: is a folder; name a .fsk file");
            }
        }
        Writes::Frames => {
            if ext.as_deref() == Some("fsk") {
                bail!(
                    "{shown}: this command writes frames (.abc, .usda, .usd, .pc2, .mdd or an OBJ sequence), not a .fsk container"
                );
            }
            CacheKind::of_output(output)?;
        }
        Writes::Gltf => {
            if !matches!(ext.as_deref(), Some("glb" | "gltf")) {
                bail!(
                    "{shown}: export writes glTF 2.0; name the output *.glb (binary) or *.gltf (JSON)"
                );
            }
            if output.is_dir() {
                bail!("{shown}: is a folder; name a .glb or .gltf file");
            }
        }
    }
    let sequence = writes == Writes::Frames
        && matches!(CacheKind::of_output(output), Ok(CacheKind::ObjSequence));
    // The folder that must already exist: a file's folder, or the folder a sequence's folder
    // (or pattern) is created in.
    let s = output.to_string_lossy();
    let target = if sequence && !formats::sequence::is_printf_pattern(&s) {
        output.parent()
    } else if sequence {
        output.parent().and_then(Path::parent)
    } else {
        output.parent()
    };
    let folder = target
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    if !folder.is_dir() {
        bail!("{shown}: the folder {} does not exist", folder.display());
    }
    writable(folder).map_err(|e| {
        let why = match e.kind() {
            std::io::ErrorKind::PermissionDenied => "permission denied".to_string(),
            // /proc and the like: the folder exists, but no file can be made in it.
            std::io::ErrorKind::NotFound => "no files can be created there".to_string(),
            _ => e.to_string(),
        };
        anyhow::anyhow!("{shown}: cannot write in {}: {why}", folder.display())
    })?;
    if sequence && formats::sequence::is_printf_pattern(&s) {
        // A pattern's own folder may be created, but not over a file.
        if let Some(parent) = output.parent().filter(|p| p.exists() && !p.is_dir()) {
            bail!("{shown}: {} is a file, not a folder", parent.display());
        }
    }
    if !sequence {
        refuse_inputs(&[output.to_path_buf()], inputs)?;
    }
    Ok(())
}

/// Whether a file can be created in `folder`, by creating (and removing) an empty one: the
/// writers write a temporary file beside the output and rename it, so this is what they need.
fn writable(folder: &Path) -> std::io::Result<()> {
    let probe = folder.join(format!(".flatskin-probe-{}", std::process::id()));
    std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&probe)?;
    std::fs::remove_file(&probe)
}

/// Checks a folder a command creates (or fills): it is not a file, and its parent exists.
pub fn check_folder(output: &Path) -> Result<()> {
    let shown = output.display();
    if output.exists() && !output.is_dir() {
        bail!("{shown}: exists and is not a folder; name a folder to write into");
    }
    let parent = output
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    if !parent.is_dir() {
        bail!("{shown}: the folder {} does not exist", parent.display());
    }
    Ok(())
}

/// The files writing `frames` frames with `timing` to `output` creates (one, or one per frame
/// for an OBJ sequence).
pub fn files_written(
    output: &Path,
    frames: usize,
    timing: &flatskin::Timing,
) -> Result<Vec<PathBuf>> {
    Ok(match CacheKind::of_output(output)? {
        CacheKind::ObjSequence => formats::sequence::sequence_names(output, frames, timing),
        _ => vec![output.to_path_buf()],
    })
}
