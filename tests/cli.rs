//! The command line as a user meets it: inputs are never destroyed, outputs are checked
//! before any work, and files are replaced only once complete.

mod common;

use std::fs;
use std::path::{Path, PathBuf};

use common::*;

/// A copy of the fox clip in a fresh folder (so the tests may try to damage it).
fn fox_copy(dir: &Path) -> PathBuf {
    let clip = dir.join("fox");
    fs::create_dir_all(&clip).unwrap();
    for f in ["mesh.obj", "frames.pc2"] {
        fs::copy(corpus("fox-skinned").join(f), clip.join(f)).unwrap();
    }
    clip
}

fn fingerprint(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut files: Vec<_> = walk(dir)
        .into_iter()
        .map(|p| {
            let bytes = fs::read(&p).unwrap();
            (p, bytes)
        })
        .collect();
    files.sort();
    files
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

#[test]
fn an_output_that_is_an_input_is_refused_and_the_input_survives() {
    let dir = tempfile::tempdir().unwrap();
    let clip = fox_copy(dir.path());
    let before = fingerprint(dir.path());
    let frames = clip.join("frames.pc2");
    let mesh = clip.join("mesh.obj");
    // The same file by another name: `..`, and a symbolic link to it.
    let dotted = clip.join("..").join("fox").join("frames.pc2");
    let link = dir.path().join("link.pc2");
    #[cfg(unix)]
    std::os::unix::fs::symlink(&frames, &link).unwrap();
    let before_link = fingerprint(dir.path());
    for args in [
        vec![
            "fit",
            s(&clip),
            "-H",
            "4",
            "--iterations",
            "2",
            "-o",
            s(&frames),
        ],
        vec![
            "fit",
            s(&clip),
            "-H",
            "4",
            "--iterations",
            "2",
            "-o",
            s(&dotted),
        ],
        vec!["convert", s(&clip), "-o", s(&frames)],
        vec!["convert", s(&frames), "--rest", s(&mesh), "-o", s(&frames)],
        #[cfg(unix)]
        vec!["convert", s(&clip), "-o", s(&link)],
    ] {
        let e = flatskin_fails(&args);
        assert!(e.contains("overwrite the input"), "{args:?}: {e}");
    }
    assert_eq!(fingerprint(dir.path()), before_link);
    let _ = before;
}

#[test]
fn an_output_named_for_another_format_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let clip = fox_copy(dir.path());
    let before = fingerprint(dir.path());
    // encode CLIP -o CLIP/frames.pc2 used to write a .fsk over the clip's frames.
    let e = flatskin_fails(&[
        "encode",
        s(&clip),
        "-H",
        "4",
        "-o",
        s(&clip.join("frames.pc2")),
    ]);
    assert!(e.contains("encode writes a .fsk container"), "{e}");
    let e = flatskin_fails(&[
        "encode",
        s(&clip),
        "-H",
        "4",
        "-o",
        s(&dir.path().join("x")),
    ]);
    assert!(e.contains(".fsk"), "{e}");
    // Frames commands refuse a .fsk name.
    let e = flatskin_fails(&["convert", s(&clip), "-o", s(&dir.path().join("x.fsk"))]);
    assert!(e.contains("not a .fsk container"), "{e}");
    assert_eq!(fingerprint(dir.path()), before);
}

#[test]
fn an_obj_sequence_that_would_overwrite_its_own_frames_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let clip = fox_copy(dir.path());
    let seq = dir.path().join("seq");
    flatskin_ok(&["convert", s(&clip), "-o", s(&seq)]);
    let before = fingerprint(dir.path());
    // Converting the sequence into its own folder would rewrite frame_0000.obj ... in place.
    let e = flatskin_fails(&["convert", s(&seq), "-o", s(&seq)]);
    assert!(e.contains("overwrite the input"), "{e}");
    let e = flatskin_fails(&[
        "convert",
        s(&seq),
        "-o",
        &format!("{}/frame_%04d.obj", seq.display()),
    ]);
    assert!(e.contains("overwrite the input"), "{e}");
    assert_eq!(fingerprint(dir.path()), before);
    // Another pattern in the same folder is fine.
    flatskin_ok(&[
        "convert",
        s(&seq),
        "-o",
        &format!("{}/copy_%04d.obj", seq.display()),
    ]);
}

#[test]
fn a_missing_output_folder_fails_before_reading_the_input() {
    let dir = tempfile::tempdir().unwrap();
    let nowhere = dir.path().join("no/such/folder/out.fsk");
    // The input does not exist either: the error is about the output, so the output was
    // checked first, before any reading (and so before any fit).
    let missing_input = dir.path().join("missing-clip");
    fs::create_dir_all(&missing_input).unwrap();
    fs::write(missing_input.join("mesh.obj"), TRIANGLE_OBJ).unwrap();
    fs::write(missing_input.join("frames.pc2"), b"garbage").unwrap();
    let e = flatskin_fails(&["encode", s(&missing_input), "-o", s(&nowhere)]);
    assert!(
        e.contains("does not exist") && e.contains("no/such/folder"),
        "{e}"
    );
    let e = flatskin_fails(&[
        "encode",
        s(&missing_input),
        "--target-erms",
        "1",
        "-o",
        s(&nowhere),
    ]);
    assert!(e.contains("does not exist"), "{e}");
    let e = flatskin_fails(&[
        "fit",
        s(&missing_input),
        "-o",
        s(&dir.path().join("no/out.pc2")),
    ]);
    assert!(e.contains("does not exist"), "{e}");
}

#[test]
fn outputs_replace_files_only_when_complete() {
    let dir = tempfile::tempdir().unwrap();
    let clip = fox_copy(dir.path());
    let fsk = dir.path().join("fox.fsk");
    flatskin_ok(&[
        "encode",
        s(&clip),
        "-H",
        "4",
        "--iterations",
        "2",
        "-o",
        s(&fsk),
    ]);
    let good = fs::read(&fsk).unwrap();
    // Decoding a truncated copy writes the complete frames; the file it replaces is whole.
    let cut = dir.path().join("cut.fsk");
    fs::write(&cut, &good[..good.len() / 2]).unwrap();
    let out = dir.path().join("out.pc2");
    flatskin_ok(&["decode", s(&fsk), "-o", s(&out)]);
    let e = flatskin_fails(&["decode", s(&cut), "-o", s(&out)]);
    assert!(e.contains("truncated"), "{e}");
    let partial = flatskin::formats::read_pc2(&out).unwrap();
    assert!(partial.frames() > 0 && partial.frames() < 126);
    // No temporary files are left behind.
    let names: Vec<String> = fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        names.iter().all(|n| !n.contains("partial")),
        "left over: {names:?}"
    );
}
