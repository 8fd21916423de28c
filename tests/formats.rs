//! Readers and writers end to end: exact round trips, and clear errors on bad input.

use crate::common;

use std::fs;

use common::*;
use flatskin::formats::{self, Input, MddRestFrame, ReadOptions};

#[test]
fn pc2_mdd_objseq_pc2_round_trip_is_bit_exact() {
    let clip = corpus("cloth-drape");
    let dir = tempfile::tempdir().unwrap();
    let mdd = dir.path().join("a.mdd");
    let seq = dir.path().join("seq/f_%05d.obj");
    let back = dir.path().join("b.pc2");
    flatskin_ok(&["convert", s(&clip), "-o", s(&mdd)]);
    flatskin_ok(&[
        "convert",
        "--rest",
        s(&clip.join("mesh.obj")),
        "--frames-file",
        s(&mdd),
        "-o",
        s(&seq),
    ]);
    assert!(dir.path().join("seq/f_00040.obj").is_file());
    flatskin_ok(&[
        "convert",
        "--rest",
        s(&clip.join("mesh.obj")),
        s(&dir.path().join("seq")),
        "-o",
        s(&back),
    ]);
    let original = fs::read(clip.join("frames.pc2")).unwrap();
    assert_eq!(
        fs::read(&back).unwrap(),
        original,
        "PC2 bytes differ after the round trip"
    );
    // The sequence files carry the mesh's faces.
    let f0 = fs::read_to_string(dir.path().join("seq/f_00000.obj")).unwrap();
    assert_eq!(f0.lines().filter(|l| l.starts_with("f ")).count(), 4802);
}

#[test]
fn obj_reader_matches_tobj_faces_and_keeps_v_order() {
    let path = corpus("fox-skinned").join("mesh.obj");
    let mesh = formats::read_obj(&path).unwrap();
    // Raw `v` order: compare with the file's own v lines.
    let text = fs::read_to_string(&path).unwrap();
    let raw: Vec<[f32; 3]> = text
        .lines()
        .filter(|l| l.starts_with("v "))
        .map(|l| {
            let v: Vec<f32> = l[2..]
                .split_whitespace()
                .map(|t| t.parse().unwrap())
                .collect();
            [v[0], v[1], v[2]]
        })
        .collect();
    assert_eq!(mesh.positions, raw);
    // Faces, as position triples, agree with tobj's reading of the same file.
    let (models, _) = tobj::load_obj(&path, &tobj::LoadOptions::default()).unwrap();
    let m = &models[0].mesh;
    let theirs: Vec<[f32; 3]> = m
        .indices
        .iter()
        .map(|&k| {
            let k = k as usize;
            [
                m.positions[3 * k],
                m.positions[3 * k + 1],
                m.positions[3 * k + 2],
            ]
        })
        .collect();
    let ours: Vec<[f32; 3]> = mesh
        .triangles
        .iter()
        .flat_map(|t| t.iter().map(|&k| mesh.positions[k as usize]))
        .collect();
    assert_eq!(ours, theirs);
}

#[test]
fn mdd_extra_rest_block_is_detected_kept_or_skipped() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("r.mdd");
    // 2 declared frames of 1 point, 3 blocks: rest, frame 0, frame 1.
    fs::write(
        &path,
        mdd_bytes(2, 1, &[9.0, 9.0, 9.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0]),
    )
    .unwrap();
    let (kept, note) = formats::read_mdd(&path, MddRestFrame::Keep).unwrap();
    assert_eq!(kept.frames(), 3);
    assert_eq!(kept.frame(0), &[[9.0, 9.0, 9.0]]);
    assert!(note.unwrap().text().contains("extra rest block"));
    let (skipped, _) = formats::read_mdd(&path, MddRestFrame::Skip).unwrap();
    assert_eq!(skipped.positions, vec![[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]);
    assert_eq!(skipped.timing.fps, 24.0);
    // The CLI reports it.
    let out = flatskin(&["info", s(&path)]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("--mdd-skip-rest"));
    assert!(flatskin_ok(&["info", s(&path), "--mdd-skip-rest"]).contains("frames         2"));
}

#[test]
fn obj_sequence_numbering_gaps_and_first_frame_rest() {
    let dir = tempfile::tempdir().unwrap();
    for (n, x) in [(10, 0.5), (2, 0.0), (4, 0.25), (1, -1.0)] {
        let text = format!("v {x} 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n");
        fs::write(dir.path().join(format!("pose_{n}.obj")), text).unwrap();
    }
    let loaded = formats::load_animation(
        &Input::Files {
            rest: None,
            frames: dir.path().to_path_buf(),
        },
        &ReadOptions::default(),
    )
    .unwrap();
    let a = loaded.animation();
    // Numeric order 1, 2, 4, 10 (lexical order would put 10 before 2).
    let xs: Vec<f32> = (0..4).map(|p| a.frame(p)[0][0]).collect();
    assert_eq!(xs, vec![-1.0, 0.0, 0.25, 0.5]);
    assert_eq!(a.rest()[0][0], -1.0, "first frame is the rest pose");
    assert_eq!(a.triangles(), vec![[0, 1, 2]]);
    assert!(
        loaded.notes().iter().any(|n| n.text().contains("gap")),
        "{:?}",
        loaded.notes()
    );
    // Glob and printf patterns name the same sequence.
    for spec in ["pose_*.obj", "pose_%d.obj"] {
        let c = formats::read_cache(&dir.path().join(spec), &ReadOptions::default()).unwrap();
        assert_eq!(c.cache.frames(), 4, "{spec}");
    }
}

#[test]
fn swap_yz_option() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.pc2");
    fs::write(&path, pc2_bytes(1, 1, &[1.0, 2.0, 3.0])).unwrap();
    let options = ReadOptions {
        swap_yz: true,
        ..ReadOptions::default()
    };
    let c = formats::read_cache(&path, &options).unwrap();
    assert_eq!(c.cache.positions, vec![[1.0, 3.0, 2.0]]);
}

mod bad_input {
    use super::*;

    fn write(dir: &tempfile::TempDir, name: &str, bytes: &[u8]) -> String {
        let p = dir.path().join(name);
        fs::write(&p, bytes).unwrap();
        p.to_str().unwrap().to_string()
    }

    #[test]
    fn truncated_and_oversized_pc2() {
        let dir = tempfile::tempdir().unwrap();
        let mut b = pc2_bytes(2, 2, &[0.0; 12]);
        b.truncate(b.len() - 5);
        let p = write(&dir, "t.pc2", &b);
        let e = flatskin_fails(&["info", &p]);
        assert!(e.contains("t.pc2") && e.contains("truncated"), "{e}");
        let mut b = pc2_bytes(2, 2, &[0.0; 12]);
        b.extend([0u8; 4]);
        let p = write(&dir, "o.pc2", &b);
        let e = flatskin_fails(&["info", &p]);
        assert!(e.contains("o.pc2") && e.contains("oversized"), "{e}");
        let p = write(&dir, "h.pc2", b"POINTCACHE2\0\x01\0\0\0");
        let e = flatskin_fails(&["info", &p]);
        assert!(
            e.contains("h.pc2") && e.contains("truncated PC2 header"),
            "{e}"
        );
        let mut b = pc2_bytes(1, 1, &[0.0; 3]);
        b[0] = b'X';
        let p = write(&dir, "sig.pc2", &b);
        assert!(flatskin_fails(&["info", &p]).contains("bad signature"));
    }

    #[test]
    fn negative_and_absurd_counts_are_refused_before_allocating() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(&dir, "neg.pc2", &pc2_bytes(-5, 1, &[0.0; 3]));
        let e = flatskin_fails(&["info", &p]);
        assert!(e.contains("neg.pc2") && e.contains("numPoints -5"), "{e}");
        // 2^31-1 points x 2^31-1 samples declared in a 100-byte file: a size mismatch, no
        // 55-exabyte allocation.
        let mut b = pc2_bytes(i32::MAX, i32::MAX, &[0.0; 17]);
        b.truncate(100);
        let p = write(&dir, "huge.pc2", &b);
        let e = flatskin_fails(&["info", &p]);
        assert!(e.contains("huge.pc2") && e.contains("truncated"), "{e}");
        let p = write(&dir, "huge.mdd", &mdd_bytes(3, i32::MAX, &[0.0; 3]));
        let e = flatskin_fails(&["info", &p]);
        assert!(e.contains("huge.mdd") && e.contains("truncated"), "{e}");
        let p = write(&dir, "neg.mdd", &mdd_bytes(-1, 3, &[]));
        assert!(flatskin_fails(&["info", &p]).contains("numFrames -1"));
        let p = write(&dir, "zero.pc2", &pc2_bytes(3, 0, &[]));
        assert!(flatskin_fails(&["info", &p]).contains("no samples"));
    }

    #[test]
    fn non_finite_coordinates() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(
            &dir,
            "nan.pc2",
            &pc2_bytes(
                2,
                2,
                &[
                    0.0,
                    0.0,
                    0.0,
                    1.0,
                    1.0,
                    1.0,
                    0.0,
                    f32::NAN,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                ],
            ),
        );
        let e = flatskin_fails(&["info", &p]);
        assert!(
            e.contains("nan.pc2") && e.contains("frame 1, vertex 0"),
            "{e}"
        );
        let p = write(
            &dir,
            "inf.mdd",
            &mdd_bytes(1, 1, &[f32::INFINITY, 0.0, 0.0]),
        );
        assert!(flatskin_fails(&["info", &p]).contains("non-finite"));
        let p = write(&dir, "nan.obj", b"v 0 0 nan\n");
        let frames = write(&dir, "ok.pc2", &pc2_bytes(1, 1, &[0.0; 3]));
        let e = flatskin_fails(&["info", "--rest", &p, &frames]);
        assert!(e.contains("nan.obj") && e.contains("line 1"), "{e}");
    }

    #[test]
    fn frames_and_mesh_disagree_on_vertex_count() {
        let dir = tempfile::tempdir().unwrap();
        let mesh = write(&dir, "mesh.obj", common::TRIANGLE_OBJ.as_bytes());
        let frames = write(&dir, "frames.pc2", &pc2_bytes(4, 1, &[0.0; 12]));
        let e = flatskin_fails(&["info", dir.path().to_str().unwrap()]);
        assert!(
            e.contains("frames.pc2")
                && e.contains("mesh.obj")
                && e.contains("4 vertices")
                && e.contains("has 3"),
            "{e}"
        );
        let e = flatskin_fails(&["info", "--rest", &mesh, &frames]);
        assert!(e.contains("4 vertices"), "{e}");
        // Inside an OBJ sequence.
        let seq = dir.path().join("seq");
        fs::create_dir(&seq).unwrap();
        fs::write(seq.join("f1.obj"), common::TRIANGLE_OBJ).unwrap();
        fs::write(seq.join("f2.obj"), "v 0 0 0\nv 1 0 0\n").unwrap();
        let e = flatskin_fails(&["info", seq.to_str().unwrap()]);
        assert!(
            e.contains("f2.obj") && e.contains("has 2 vertices") && e.contains("f1.obj"),
            "{e}"
        );
    }

    #[test]
    fn face_index_out_of_range() {
        let dir = tempfile::tempdir().unwrap();
        let mesh = write(&dir, "bad.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n");
        let frames = write(&dir, "f.pc2", &pc2_bytes(3, 1, &[0.0; 9]));
        let e = flatskin_fails(&["info", "--rest", &mesh, &frames]);
        assert!(
            e.contains("bad.obj") && e.contains("line 4") && e.contains("face index 7"),
            "{e}"
        );
    }

    #[test]
    fn empty_sequence_missing_files_and_unknown_formats() {
        let dir = tempfile::tempdir().unwrap();
        let empty = dir.path().join("empty");
        fs::create_dir(&empty).unwrap();
        let e = flatskin_fails(&["info", empty.to_str().unwrap()]);
        assert!(e.contains("empty") && e.contains("no OBJ files"), "{e}");
        let missing = dir.path().join("missing.pc2");
        let e = flatskin_fails(&["info", missing.to_str().unwrap()]);
        assert!(e.contains("missing.pc2") && e.contains("not found"), "{e}");
        let e = flatskin_fails(&["info", dir.path().join("none_%04d.obj").to_str().unwrap()]);
        assert!(e.contains("no OBJ files"), "{e}");
        let txt = write(&dir, "x.txt", b"hello");
        assert!(flatskin_fails(&["info", &txt]).contains("unknown format"));
        let clip = dir.path().join("clip");
        fs::create_dir(&clip).unwrap();
        fs::write(clip.join("mesh.obj"), common::TRIANGLE_OBJ).unwrap();
        assert!(
            flatskin_fails(&["info", clip.to_str().unwrap()])
                .contains("clip folder without frames")
        );
        let ok = write(&dir, "ok.pc2", &pc2_bytes(1, 1, &[0.0; 3]));
        assert!(
            flatskin_fails(&[
                "convert",
                &ok,
                "-o",
                dir.path().join("o.xyz").to_str().unwrap()
            ])
            .contains("unknown format")
        );
        assert!(flatskin_fails(&["info"]).contains("no input"));
    }

    #[test]
    fn eval_refuses_mismatched_shapes() {
        let dir = tempfile::tempdir().unwrap();
        let a = write(&dir, "a.pc2", &pc2_bytes(1, 2, &[0.0; 6]));
        let b = write(&dir, "b.pc2", &pc2_bytes(1, 1, &[0.0; 3]));
        let e = flatskin_fails(&["eval", &a, &b]);
        assert!(e.contains("b.pc2") && e.contains("1 frames"), "{e}");
    }
}

#[test]
fn blenders_counted_rest_frame_is_detected_and_skipped() {
    // Blender 2.8+ with "rest frame": the header counts it, its time is 0, and it is the first
    // frame evaluated again (bit for bit).
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("b.mdd");
    let frames = [[0.5f32, 1.0, 2.0], [0.5, 1.5, 2.0], [0.5, 2.0, 2.5]];
    let mut b = Vec::new();
    b.extend_from_slice(&4i32.to_be_bytes());
    b.extend_from_slice(&1i32.to_be_bytes());
    for k in 0..4 {
        b.extend_from_slice(&(k as f32 / 24.0).to_be_bytes());
    }
    for f in [frames[0], frames[0], frames[1], frames[2]] {
        for c in f {
            b.extend_from_slice(&c.to_be_bytes());
        }
    }
    fs::write(&path, &b).unwrap();
    let (kept, note) = formats::read_mdd(&path, MddRestFrame::Keep).unwrap();
    assert_eq!(kept.frames(), 4);
    let note = note.unwrap();
    assert!(note.text().contains("identical"));
    assert_eq!(
        note.hint(),
        Some(formats::Hint::SkipsRestFrame(
            formats::ReadOption::MddRestFrame
        ))
    );
    let (skipped, note) = formats::read_mdd(&path, MddRestFrame::Skip).unwrap();
    assert_eq!(skipped.positions, frames.to_vec());
    assert!(note.unwrap().text().contains("skipped frame 0"));
    // Blender's frame 1 at 24 fps.
    assert_eq!(
        (skipped.timing.start_frame, skipped.timing.fps),
        (1.0, 24.0)
    );
    // On a file without one, the option says it did nothing.
    let plain = dir.path().join("p.mdd");
    fs::write(&plain, mdd_bytes(2, 1, &[0.0, 0.0, 0.0, 1.0, 1.0, 1.0])).unwrap();
    let (c, note) = formats::read_mdd(&plain, MddRestFrame::Skip).unwrap();
    assert_eq!(c.frames(), 2);
    let note = note.unwrap();
    assert!(note.text().contains("no rest block to skip"));
    assert_eq!(
        note.hint(),
        Some(formats::Hint::ChangesNothing(
            formats::ReadOption::MddRestFrame
        ))
    );
}

#[test]
fn info_warns_when_a_frames_file_has_no_faces() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.pc2");
    fs::write(&path, pc2_bytes(3, 2, &[0.0; 18])).unwrap();
    let out = flatskin(&["info", s(&path)]);
    assert!(out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no faces") && err.contains("--rest"), "{err}");
    // A clip with faces gets no warning.
    let out = flatskin(&["info", s(&corpus("cloth-drape"))]);
    assert!(!String::from_utf8_lossy(&out.stderr).contains("no faces"));
}

#[test]
fn up_axis_is_a_rotation_not_a_mirror() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.pc2");
    fs::write(&path, pc2_bytes(1, 1, &[1.0, 2.0, 3.0])).unwrap();
    let read = |up| {
        let options = ReadOptions {
            up: Some(up),
            ..ReadOptions::default()
        };
        formats::read_cache(&path, &options)
            .unwrap()
            .cache
            .positions[0]
    };
    // A PC2 declares no axis: --up z takes it for Y up (Y -> Z: (x, y, z) -> (x, -z, y)),
    // --up y for Z up ((x, y, z) -> (x, z, -y)); both keep handedness (det +1).
    assert_eq!(read(formats::UpAxis::Z), [1.0, -3.0, 2.0]);
    assert_eq!(read(formats::UpAxis::Y), [1.0, 3.0, -2.0]);
    // The rest pose taken from the first frame turns once with the frames.
    let options = ReadOptions {
        up: Some(formats::UpAxis::Z),
        ..ReadOptions::default()
    };
    let a = formats::load_animation(&Input::from_path(&path, None), &options)
        .unwrap()
        .into_animation();
    assert_eq!(a.rest(), vec![[1.0, -3.0, 2.0]]);
    assert_eq!(a.frame(0), &[[1.0, -3.0, 2.0]]);
}

#[test]
fn a_cache_written_frame_by_frame_that_stops_short_holds_the_frames_that_came() {
    // Five frames declared, three written: the PC2 and MDD read back as three frames with
    // their values and timing; an OBJ sequence has three files.
    let dir = tempfile::tempdir().unwrap();
    let n = 4;
    let frame = |p: usize| -> Vec<[f32; 3]> {
        (0..n)
            .map(|i| [i as f32, p as f32 * 0.5, -(i as f32) - p as f32])
            .collect()
    };
    let timing = flatskin::Timing {
        start_frame: 10.0,
        sample_rate: 1.0,
        fps: 30.0,
        ..flatskin::Timing::default()
    };
    for name in [
        "short.pc2",
        "short.mdd",
        "seq/f_%03d.obj",
        "short.abc",
        "short.usda",
        "short.usdc",
        "short.usd",
    ] {
        let path = dir.path().join(name);
        let mut w =
            formats::CacheWriter::create(&path, n, 5, &timing, &[[0, 1, 2], [0, 2, 3]]).unwrap();
        for p in 0..3 {
            w.write_frame(&frame(p)).unwrap();
        }
        // A frame of the wrong size is refused, naming the file.
        let e = w.write_frame(&frame(0)[..3]).unwrap_err().to_string();
        assert!(e.contains(name.split('/').next().unwrap()), "{e}");
        let files = w.finish().unwrap();
        assert_eq!(files.len(), if name.starts_with("seq") { 3 } else { 1 });
        let read = formats::read_cache(&path, &ReadOptions::default())
            .unwrap()
            .cache;
        assert_eq!(read.frames(), 3, "{name}");
        for p in 0..3 {
            assert_eq!(read.frame(p), &frame(p)[..], "{name} frame {p}");
        }
        let scene = name.ends_with("abc") || name.contains(".usd");
        if name.ends_with("pc2") || scene {
            assert_eq!(read.timing.start_frame, 10.0, "{name}");
        }
        if name.contains(".usd") {
            // `.usda` is text; `.usdc` and `.usd` are crate files, as USD writes `.usd`.
            let text = fs::read(&path).unwrap().starts_with(b"#usda 1.0");
            assert_eq!(text, name.ends_with("usda"), "{name}");
        }
        if scene {
            assert_eq!(read.timing.fps, 30.0, "{name}");
        }
        if name.ends_with("mdd") {
            assert!((read.timing.seconds(2) - timing.seconds(2)).abs() < 1e-6);
        }
    }
    // No temporaries are left beside the files.
    let left: Vec<_> = fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|f| f.ends_with(".partial"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
    // A writer dropped before finishing leaves neither the file nor a temporary.
    let path = dir.path().join("dropped.pc2");
    let mut w = formats::CacheWriter::create(&path, n, 5, &timing, &[]).unwrap();
    w.write_frame(&frame(0)).unwrap();
    drop(w);
    assert!(!path.exists());
    assert_eq!(
        fs::read_dir(dir.path())
            .unwrap()
            .filter(|e| e
                .as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .ends_with(".partial"))
            .count(),
        0
    );
}

/// Two meshes with UVs, materials and key times out to Alembic and USD, and read back by
/// flatskin's own readers: the same frames, faces, UVs, materials and times.
#[test]
fn alembic_and_usd_out_carry_the_meshes_uvs_materials_and_times() {
    use flatskin::player::{Asset, Attribute, AttributeKind, Parts};
    let dir = tempfile::tempdir().unwrap();
    // Two quads (as two triangles each) side by side, vertices 0..4 and 4..8.
    let triangles = vec![[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]];
    let frame = |p: usize| -> Vec<[f32; 3]> {
        (0..8)
            .map(|i| {
                let (x, y) = (
                    (i % 4 == 1 || i % 4 == 2) as u8 as f32,
                    (i % 4 >= 2) as u8 as f32,
                );
                [x + 2.0 * (i / 4) as f32, y, 0.1 * p as f32 * x]
            })
            .collect()
    };
    let parts = Parts::new(
        vec!["left".into(), "right".into()],
        2,
        vec![0, 0, 1, 1],
        vec![0, 0, 1, 0],
    )
    .unwrap();
    let uv_values: Vec<f32> = vec![0.0, 1.0, 0.75, 1.0, 0.75, 0.25, 0.0, 0.25];
    let corners: Vec<u32> = vec![0, 1, 2, 0, 2, 3, 0, 1, 2, 0, 2, 3];
    let uv = Attribute::new(AttributeKind::TexCoord, "uv", 2, uv_values.clone(), corners).unwrap();
    let materials = r#"{"materials":[{"name":"cloth"},{"name":"skin"}],"textures":[],"samplers":[],"images":[]}"#;
    let asset = Asset::new(
        Vec::new(),
        Some(parts),
        vec![uv],
        Some(materials.into()),
        Vec::new(),
        3,
        4,
    )
    .unwrap();
    let timing = flatskin::Timing {
        frame_times: Some(vec![0.0, 0.25, 1.0]),
        ..flatskin::Timing::default()
    };
    for name in ["two.abc", "two.usda", "two.usdc"] {
        let path = dir.path().join(name);
        let mut w = formats::CacheWriter::create_scene(
            &path,
            8,
            3,
            &timing,
            &triangles,
            &asset,
            flatskin::UpAxis::Y,
        )
        .unwrap();
        for p in 0..3 {
            w.write_frame(&frame(p)).unwrap();
        }
        w.finish().unwrap();
        let read = formats::load_animation(&Input::from_path(&path, None), &ReadOptions::default())
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let a = read.animation();
        assert_eq!(a.frames(), 3, "{name}");
        for p in 0..3 {
            assert_eq!(a.frame(p), &frame(p)[..], "{name} frame {p}");
        }
        assert_eq!(a.triangles(), &triangles[..], "{name}");
        let times = a.timing().frame_times.clone().expect("key times");
        assert_eq!(times, [0.0, 0.25, 1.0], "{name}");
        let parts = a.asset().parts().expect("meshes");
        assert_eq!(parts.names(), ["left", "right"], "{name}");
        assert_eq!(parts.face_mesh(), [0, 0, 1, 1], "{name}");
        let got = &a.asset().attributes()[0];
        // Read back V up, as both formats keep UVs (format 1.5's kind), and V down again
        // exactly: every V here is exact after 1 - v.
        assert_eq!(got.kind(), AttributeKind::TexCoordUp);
        let down = got.texcoords(true).unwrap();
        for k in 0..12 {
            let want = &uv_values[2 * corners_of(k)..2 * corners_of(k) + 2];
            let i = 2 * got.corners()[k] as usize;
            assert_eq!(&down[i..i + 2], want, "{name} corner {k}");
        }
        let doc: serde_json::Value =
            serde_json::from_str(a.asset().materials().expect("materials")).unwrap();
        let names: Vec<&str> = doc["materials"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| m["name"].as_str().unwrap())
            .collect();
        let by_face: Vec<&str> = parts
            .face_material()
            .iter()
            .map(|&m| names[m as usize])
            .collect();
        assert_eq!(by_face, ["cloth", "cloth", "skin", "cloth"], "{name}");
    }
}

fn corners_of(k: usize) -> usize {
    [0, 1, 2, 0, 2, 3][k % 6]
}

/// UVs kept V up (as USD and Alembic keep them) go out to both and through a `.fsk` bit for
/// bit, V below 0.5 among them, where `1 - (1 - v)` in f32 would not give `v` back.
#[test]
fn v_up_uvs_round_trip_through_the_scene_formats_and_a_fsk_bit_for_bit() {
    use flatskin::player::{Asset, Attribute, AttributeKind};
    let dir = tempfile::tempdir().unwrap();
    let triangles = vec![[0, 1, 2], [0, 2, 3]];
    let rest: Vec<[f32; 3]> = vec![
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [1.0, 1.0, 0.0],
        [0.0, 1.0, 0.0],
    ];
    let uv: Vec<f32> = vec![0.1, 0.1, 0.7, 0.3, 0.333_333_34, 0.012_345_678, 0.9, 0.2];
    // The test means something: these V do not survive two flips.
    assert!(uv.chunks(2).any(|c| 1.0 - (1.0 - c[1]) != c[1]));
    let corners = vec![0, 1, 2, 0, 2, 3];
    let asset = |kind| {
        let a = Attribute::new(kind, "st", 2, uv.clone(), corners.clone()).unwrap();
        Asset::new(Vec::new(), None, vec![a], None, Vec::new(), 2, 2).unwrap()
    };
    // Every corner's (u, v) bits.
    let bits = |a: &Attribute| -> Vec<u32> {
        (0..6)
            .flat_map(|k| a.corner(k).iter().map(|x| x.to_bits()).collect::<Vec<_>>())
            .collect()
    };
    let want = bits(&asset(AttributeKind::TexCoordUp).attributes()[0]);
    let timing = flatskin::Timing::default();
    for name in ["up.abc", "up.usda", "up.usdc"] {
        let path = dir.path().join(name);
        let mut w = formats::CacheWriter::create_scene(
            &path,
            4,
            2,
            &timing,
            &triangles,
            &asset(AttributeKind::TexCoordUp),
            flatskin::UpAxis::Y,
        )
        .unwrap();
        w.write_frame(&rest).unwrap();
        w.write_frame(&rest).unwrap();
        w.finish().unwrap();
        let read = formats::load_animation(&Input::from_path(&path, None), &ReadOptions::default())
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let a = &read.animation().asset().attributes()[0];
        assert_eq!(a.kind(), AttributeKind::TexCoordUp, "{name}");
        assert_eq!(bits(a), want, "{name}");
        // And through a .fsk and back out.
        let fsk = dir.path().join(format!("{name}.fsk"));
        flatskin_ok(&[
            "encode",
            s(&path),
            "--target-erms",
            "0",
            "-q",
            "-o",
            s(&fsk),
        ]);
        let back = dir.path().join(format!("back.{name}"));
        flatskin_ok(&["decode", s(&fsk), "-q", "-o", s(&back)]);
        let again =
            formats::load_animation(&Input::from_path(&back, None), &ReadOptions::default())
                .unwrap();
        let b = &again.animation().asset().attributes()[0];
        assert_eq!(b.kind(), AttributeKind::TexCoordUp, "{name}");
        assert_eq!(bits(b), want, "{name} through a .fsk");
    }
    // glTF out flips V once, to glTF's convention.
    let down = asset(AttributeKind::TexCoordUp).attributes()[0]
        .texcoords(true)
        .unwrap()
        .into_owned();
    assert_eq!(down[1], 1.0 - 0.1f32);
}

/// `convert` of a glTF file with several animations to Alembic or USD (one animation each)
/// writes the first at its own rate and says so; `--animation` picks another. The frames are
/// the ones `--animation` reads on its own, bit for bit.
#[test]
fn convert_of_several_animations_to_a_scene_format_writes_the_first() {
    let dir = tempfile::tempdir().unwrap();
    let glb = corpus("fox-skinned").join("Fox.glb");
    let alone = dir.path().join("survey.pc2");
    flatskin_ok(&[
        "convert",
        s(&glb),
        "--animation",
        "Survey",
        "-q",
        "-o",
        s(&alone),
    ]);
    let survey = formats::read_cache(&alone, &ReadOptions::default())
        .unwrap()
        .cache;
    for name in ["fox.abc", "fox.usdc"] {
        let out = dir.path().join(name);
        let done = flatskin(&["convert", s(&glb), "-o", s(&out)]);
        assert!(done.status.success());
        let stderr = String::from_utf8_lossy(&done.stderr);
        assert!(
            stderr.contains("writing animation \"Survey\", the first of 3 (the others: Walk, Run"),
            "{stderr}"
        );
        let read = formats::read_cache(&out, &ReadOptions::default())
            .unwrap()
            .cache;
        assert_eq!(read.frames(), survey.frames(), "{name}");
        assert_eq!(read.positions, survey.positions, "{name}");
        assert_eq!(read.timing.fps, survey.timing.fps, "{name}");
    }
    let run = dir.path().join("run.usda");
    flatskin_ok(&[
        "convert",
        s(&glb),
        "--animation",
        "Run",
        "-q",
        "-o",
        s(&run),
    ]);
    let read = formats::read_cache(&run, &ReadOptions::default())
        .unwrap()
        .cache;
    assert_eq!(read.frames(), 25);
}

/// A Z-up source (Blender's USD) keeps its axis through a `.fsk` (format 1.5): USD out says Z
/// with the points as they were, and Alembic, which is Y up, gets them turned exactly,
/// `(x, y, z) -> (x, z, -y)`.
#[test]
fn a_z_up_source_goes_back_out_saying_z_up() {
    let dir = tempfile::tempdir().unwrap();
    let source = std::path::Path::new(ROOT).join("tests/data/blender/blender.usdc");
    let fsk = dir.path().join("z.fsk");
    flatskin_ok(&[
        "encode",
        s(&source),
        "--target-erms",
        "0",
        "-q",
        "-o",
        s(&fsk),
    ]);
    let info: serde_json::Value =
        serde_json::from_str(&flatskin_ok(&["info", s(&fsk), "--json"])).unwrap();
    assert_eq!(
        (info["up"].as_str(), info["version"].as_str()),
        (Some("Z"), Some("1.5"))
    );
    let (usda, abc) = (dir.path().join("z.usda"), dir.path().join("z.abc"));
    for out in [&usda, &abc] {
        flatskin_ok(&["decode", s(&fsk), "-q", "-o", s(out)]);
    }
    assert!(
        fs::read_to_string(&usda)
            .unwrap()
            .contains("upAxis = \"Z\"")
    );
    let usd = formats::read_cache(&usda, &ReadOptions::default()).unwrap();
    assert_eq!(usd.up, Some(formats::UpAxis::Z));
    let alembic = formats::read_cache(&abc, &ReadOptions::default())
        .unwrap()
        .cache;
    // The readers merge the two meshes in different orders: compare each frame's points as
    // a set.
    let n = usd.cache.vertices;
    let sorted = |points: Vec<[f32; 3]>| -> Vec<Vec<[u32; 3]>> {
        points
            .chunks(n)
            .map(|frame| {
                let mut bits: Vec<[u32; 3]> = frame.iter().map(|v| v.map(f32::to_bits)).collect();
                bits.sort_unstable();
                bits
            })
            .collect()
    };
    let turned = usd
        .cache
        .positions
        .iter()
        .map(|v| [v[0], v[2], -v[1]])
        .collect();
    assert_eq!(sorted(alembic.positions), sorted(turned));
    // Encoded again with --up y, it is Y up, and a Y-up file stays 1.3 / 1.4.
    let y = dir.path().join("y.fsk");
    flatskin_ok(&[
        "encode",
        s(&source),
        "--up",
        "y",
        "--target-erms",
        "0",
        "-q",
        "-o",
        s(&y),
    ]);
    let info: serde_json::Value =
        serde_json::from_str(&flatskin_ok(&["info", s(&y), "--json"])).unwrap();
    assert_eq!(
        (info["up"].as_str(), info["version"].as_str()),
        (Some("Y"), Some("1.4"))
    );
}
