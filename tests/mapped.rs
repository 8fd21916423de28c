//! Frames read through a map of the file (`FrameStorage::Mapped`, `--memory-limit`): the
//! same animation as when read into memory, from hand-written files.

use crate::common;

use std::fs;
use std::path::Path;

use common::*;
use flatskin::formats::{self, FrameStorage, Input, MddRestFrame, ReadOptions, UpAxis};

fn mapped(spool_dir: &Path) -> ReadOptions {
    ReadOptions {
        frames: FrameStorage::Mapped {
            spool_dir: spool_dir.to_path_buf(),
        },
        ..ReadOptions::default()
    }
}

fn load(path: &Path, rest: Option<&Path>, options: &ReadOptions) -> formats::LoadedAnimation {
    formats::load_animation(&Input::from_path(path, rest), options).unwrap()
}

/// Two frames of the unit triangle, moved by hand.
const COORDS: [f32; 18] = [
    0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, //
    0.5, 0.25, -1.0, 1.5, 0.25, -1.0, 0.5, 1.25, -1.0,
];

fn triangle_clip(dir: &Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let rest = dir.join("mesh.obj");
    fs::write(&rest, TRIANGLE_OBJ).unwrap();
    let pc2 = dir.join("frames.pc2");
    fs::write(&pc2, pc2_bytes(3, 2, &COORDS)).unwrap();
    (rest, pc2)
}

#[test]
fn a_mapped_pc2_is_the_files_own_positions_and_the_same_animation_as_in_memory() {
    let dir = tempfile::tempdir().unwrap();
    let spools = tempfile::tempdir().unwrap();
    let (rest, pc2) = triangle_clip(dir.path());
    let a = load(&pc2, Some(&rest), &mapped(spools.path())).into_animation();
    assert!(a.is_mapped());
    let want: Vec<[f32; 3]> = COORDS.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
    assert_eq!(a.positions(), &want[..]);
    assert_eq!(a.frame(1)[2], [0.5, 1.25, -1.0]);
    let b = load(&pc2, Some(&rest), &ReadOptions::default()).into_animation();
    assert!(!b.is_mapped());
    assert_eq!(a, b);
    assert_eq!(a.clone(), b, "a copy holds the same frames in memory");
    // The PC2 was mapped as it is: no spool.
    assert_eq!(fs::read_dir(spools.path()).unwrap().count(), 0);
}

#[test]
fn turned_axes_and_mdd_frames_go_through_a_spool_that_is_removed() {
    let dir = tempfile::tempdir().unwrap();
    let spools = tempfile::tempdir().unwrap();
    let (rest, pc2) = triangle_clip(dir.path());
    for up in [UpAxis::Y, UpAxis::Z] {
        let options = ReadOptions {
            up: Some(up),
            swap_yz: up == UpAxis::Y,
            ..mapped(spools.path())
        };
        let a = load(&pc2, Some(&rest), &options).into_animation();
        let memory = ReadOptions {
            frames: FrameStorage::Memory,
            ..options.clone()
        };
        assert_eq!(a, load(&pc2, Some(&rest), &memory).into_animation());
        assert!(a.is_mapped());
    }
    // Z up from (assumed) Y up: (x, y, z) -> (x, -z, y), by hand.
    let options = ReadOptions {
        up: Some(UpAxis::Z),
        ..mapped(spools.path())
    };
    let a = load(&pc2, None, &options).into_animation();
    assert_eq!(a.frame(1)[0], [0.5, 1.0, 0.25]);
    assert_eq!(a.rest()[0], [0.0, -0.0, 0.0]);

    // An MDD with an extra rest block (9s), kept or skipped as in memory.
    let mdd = dir.path().join("r.mdd");
    let mut coords = vec![9.0f32; 9];
    coords.extend_from_slice(&COORDS);
    fs::write(&mdd, mdd_bytes(2, 3, &coords)).unwrap();
    for rest_frame in [MddRestFrame::Keep, MddRestFrame::Skip] {
        let options = ReadOptions {
            mdd_rest_frame: rest_frame,
            ..mapped(spools.path())
        };
        let a = load(&mdd, Some(&rest), &options);
        let memory = ReadOptions {
            frames: FrameStorage::Memory,
            ..options.clone()
        };
        let b = load(&mdd, Some(&rest), &memory);
        assert_eq!(a.animation(), b.animation());
        assert_eq!(a.notes(), b.notes());
        assert_eq!(
            a.animation().frames(),
            if rest_frame == MddRestFrame::Keep {
                3
            } else {
                2
            }
        );
    }
    let a = load(
        &mdd,
        Some(&rest),
        &ReadOptions {
            mdd_rest_frame: MddRestFrame::Skip,
            ..mapped(spools.path())
        },
    )
    .into_animation();
    assert_eq!(a.frame(1)[1], [1.5, 0.25, -1.0]);
    assert_eq!(a.timing().fps, 24.0);
    drop(a);
    assert_eq!(
        fs::read_dir(spools.path()).unwrap().count(),
        0,
        "a spool was left behind"
    );
}

#[test]
fn bad_files_read_through_a_map_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let spools = tempfile::tempdir().unwrap();
    let options = mapped(spools.path());
    let err = |path: &Path| {
        formats::load_animation(&Input::from_path(path, None), &options)
            .unwrap_err()
            .to_string()
    };
    let short = dir.path().join("short.pc2");
    let mut bytes = pc2_bytes(3, 2, &COORDS);
    bytes.truncate(bytes.len() - 4);
    fs::write(&short, bytes).unwrap();
    let e = err(&short);
    assert!(
        e.contains("short.pc2") && e.contains("32 + 12 x 3 points x 2 samples"),
        "{e}"
    );
    let nan = dir.path().join("nan.mdd");
    let mut coords = COORDS;
    coords[13] = f32::NAN;
    fs::write(&nan, mdd_bytes(2, 3, &coords)).unwrap();
    let e = err(&nan);
    assert!(
        e.contains("nan.mdd") && e.contains("frame 1") && e.contains("vertex 1"),
        "{e}"
    );
    // A spool folder that does not exist.
    let mdd = dir.path().join("ok.mdd");
    fs::write(&mdd, mdd_bytes(2, 3, &COORDS)).unwrap();
    let missing = dir.path().join("no-such-folder");
    let e = formats::load_animation(&Input::from_path(&mdd, None), &mapped(&missing))
        .unwrap_err()
        .to_string();
    assert!(e.contains("no-such-folder") && e.contains("TMPDIR"), "{e}");
}

#[test]
fn other_formats_asked_to_map_are_read_into_memory_with_a_note() {
    let dir = tempfile::tempdir().unwrap();
    let spools = tempfile::tempdir().unwrap();
    let seq = dir.path().join("seq");
    fs::create_dir(&seq).unwrap();
    for f in 0..2 {
        fs::write(seq.join(format!("f_{f:04}.obj")), TRIANGLE_OBJ).unwrap();
    }
    let loaded = load(&seq, None, &mapped(spools.path()));
    assert!(!loaded.animation().is_mapped());
    assert!(
        loaded
            .notes()
            .iter()
            .any(|n| n.text().contains("only PC2 and MDD")),
        "{:?}",
        loaded.notes()
    );
}

#[test]
fn an_encode_over_the_memory_limit_maps_its_frames_and_writes_the_same_file() {
    let dir = tempfile::tempdir().unwrap();
    let clip = corpus("fox-skinned");
    let (a, b) = (dir.path().join("a.fsk"), dir.path().join("b.fsk"));
    let base = ["encode", s(&clip), "-H", "8", "--json"];
    let memory = flatskin(&[&base[..], &["-o", s(&a), "--memory-limit", "none"]].concat());
    let limited = flatskin(&[&base[..], &["-o", s(&b), "--memory-limit", "1K"]].concat());
    assert!(memory.status.success() && limited.status.success());
    let note = String::from_utf8_lossy(&limited.stderr);
    assert!(
        note.contains("read through a map") && note.contains("--memory-limit"),
        "{note}"
    );
    let json: serde_json::Value = serde_json::from_slice(&limited.stdout).unwrap();
    assert_eq!(json["frames_mapped"], true);
    let json: serde_json::Value = serde_json::from_slice(&memory.stdout).unwrap();
    assert_eq!(json["frames_mapped"], false);
    assert_eq!(fs::read(&a).unwrap(), fs::read(&b).unwrap());
    let e = flatskin_fails(&[&base[..], &["-o", s(&b), "--memory-limit", "12 parsecs"]].concat());
    assert!(e.contains("unit") && e.contains("512M"), "{e}");
}
