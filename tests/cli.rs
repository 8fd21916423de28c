//! The command line as a user meets it: inputs are never destroyed, outputs are checked
//! before any work, and files are replaced only once complete.

use crate::common;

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
    // MDD, whose header lists every frame's time before the positions, the same frames.
    let mdd = dir.path().join("out.mdd");
    let e = flatskin_fails(&["decode", s(&cut), "-o", s(&mdd)]);
    assert!(e.contains("truncated"), "{e}");
    let (short, _) =
        flatskin::formats::read_mdd(&mdd, flatskin::formats::MddRestFrame::Keep).unwrap();
    assert_eq!(short.positions, partial.positions);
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

#[test]
fn bad_options_fail_before_any_work_and_say_their_range() {
    let dir = tempfile::tempdir().unwrap();
    let clip = fox_copy(dir.path());
    let out = dir.path().join("x.fsk");
    for (args, expect) in [
        (vec!["--group", "0"], "--group"),
        (vec!["--tolerance", "nan"], "--tolerance"),
        (vec!["--target-erms", "nan"], "--target-erms"),
        (vec!["--target-bpfv", "0"], "--target-bpfv"),
        (vec!["--weight-bits", "1000"], "1..=24"),
        (vec!["--weight-bits", "0"], "1..=24"),
        (vec!["--rest-bits", "25"], "0..=24"),
        (vec!["--influences", "0"], "1..=255"),
        (vec!["--influences", "300"], "1..=255"),
        (vec!["--iterations", "0"], "--iterations"),
        (
            vec!["--target-erms", "1", "--candidates", "8,0"],
            "--candidates",
        ),
        (vec!["--target-erms", "1", "-H", "8"], "--candidates"),
    ] {
        let mut all = vec!["encode", s(&clip), "-o", s(&out)];
        all.extend(&args);
        let e = flatskin_fails(&all);
        assert!(e.contains(expect), "{args:?}: {e}");
    }
    assert!(!out.exists());
}

#[test]
fn the_effective_settings_are_reported_in_plain_terms() {
    let dir = tempfile::tempdir().unwrap();
    let clip = fox_copy(dir.path());
    let fsk = dir.path().join("fox.fsk");
    // Dense by default: K is the handle count, not a sentinel.
    let v: serde_json::Value = serde_json::from_str(
        flatskin_ok(&[
            "encode",
            s(&clip),
            "-H",
            "6",
            "--iterations",
            "3",
            "-o",
            s(&fsk),
            "--json",
        ])
        .trim(),
    )
    .unwrap();
    assert_eq!(v["settings"]["influences"].as_u64(), Some(6), "{v}");
    assert_eq!(v["settings"]["dense"].as_bool(), Some(true), "{v}");
    let v: serde_json::Value = serde_json::from_str(
        flatskin_ok(&[
            "encode",
            s(&clip),
            "-H",
            "6",
            "--iterations",
            "3",
            "--influences",
            "4",
            "-o",
            s(&fsk),
            "--json",
        ])
        .trim(),
    )
    .unwrap();
    assert_eq!(v["settings"]["influences"].as_u64(), Some(4), "{v}");
    // Codings by name.
    let info: serde_json::Value =
        serde_json::from_str(flatskin_ok(&["info", s(&fsk), "--json"]).trim()).unwrap();
    assert_eq!(
        info["codings"]["weights"].as_str(),
        Some("sparse-quantised"),
        "{info}"
    );
    assert_eq!(info["codings"]["rest"].as_str(), Some("grid"), "{info}");
    // Stage seconds by name.
    let fit: serde_json::Value = serde_json::from_str(
        flatskin_ok(&[
            "fit",
            s(&clip),
            "-H",
            "4",
            "--iterations",
            "2",
            "-o",
            s(&dir.path().join("f.pc2")),
            "--json",
        ])
        .trim(),
    )
    .unwrap();
    assert!(fit["stage_seconds"]["local_global"].is_f64(), "{fit}");
    // The text summary is text.
    let out = flatskin(&[
        "encode",
        s(&clip),
        "-H",
        "6",
        "--iterations",
        "3",
        "-o",
        s(&fsk),
    ]);
    let text = String::from_utf8_lossy(&out.stderr);
    let coding = text.lines().find(|l| l.starts_with("coding:")).unwrap();
    assert!(
        !coding.contains('{') && coding.contains("12-bit weights"),
        "{coding}"
    );
    // f32 values print as the shortest decimal that reads back to them.
    let pc2 = dir.path().join("t.pc2");
    let mut b = b"POINTCACHE2\0".to_vec();
    b.extend(1i32.to_le_bytes());
    b.extend(3i32.to_le_bytes());
    b.extend(0.05f32.to_le_bytes());
    b.extend(0.1f32.to_le_bytes());
    b.extend(1i32.to_le_bytes());
    for x in [0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.3, 0.0] {
        b.extend(x.to_le_bytes());
    }
    fs::write(&pc2, b).unwrap();
    let json = flatskin_ok(&["info", s(&pc2), "--json"]);
    assert!(
        json.contains("\"start_frame\":0.05,") && json.contains("\"sample_rate\":0.1,"),
        "{json}"
    );
    assert!(json.contains("1.3]") || json.contains("1.3,"), "{json}");
}

#[test]
fn error_messages_name_the_problem_once() {
    let dir = tempfile::tempdir().unwrap();
    let e = flatskin_fails(&["info", s(&dir.path().join("no-such-clip"))]);
    assert!(
        e.contains("not found") && !e.contains("unknown format"),
        "{e}"
    );
    let e = flatskin_fails(&["info", s(&dir.path().join("missing.pc2"))]);
    assert!(
        e.contains("missing.pc2: not found") && !e.contains("os error"),
        "{e}"
    );
    // A rest mesh that does not fit the frames: said once.
    let mesh = dir.path().join("mesh.obj");
    fs::write(&mesh, TRIANGLE_OBJ).unwrap();
    let pc2 = dir.path().join("f.pc2");
    fs::write(&pc2, pc2_bytes(4, 1, &[0.0; 12])).unwrap();
    let e = flatskin_fails(&["info", s(&pc2), "--rest", s(&mesh)]);
    let first = e.find("vertices").unwrap();
    assert!(!e[first + 8..].contains("vertices but"), "said twice: {e}");
    // A PC2 header claiming 2^31 - 1 points of 2^31 - 1 samples: the claimed size itself.
    let big = dir.path().join("big.pc2");
    fs::write(&big, pc2_bytes(i32::MAX, i32::MAX, &[])).unwrap();
    let e = flatskin_fails(&["info", s(&big)]);
    assert!(
        e.contains("55340232169589047340") && !e.contains("18446744073709551615"),
        "{e}"
    );
    // A damaged .fsk is talked about as a .fsk.
    let fsk = dir.path().join("bad.fsk");
    fs::write(&fsk, b"garbage, not a container").unwrap();
    let e = flatskin_fails(&["info", s(&fsk)]);
    assert!(
        e.contains(".fsk") && e.contains("not a flatskin file"),
        "{e}"
    );
}

#[test]
fn progress_without_a_terminal_is_plain_lines_unless_quiet() {
    let dir = tempfile::tempdir().unwrap();
    let clip = fox_copy(dir.path());
    let fsk = dir.path().join("fox.fsk");
    // The tests' stderr is a pipe, not a terminal.
    let out = flatskin(&[
        "encode",
        s(&clip),
        "-H",
        "6",
        "--iterations",
        "3",
        "-o",
        s(&fsk),
    ]);
    let text = String::from_utf8_lossy(&out.stderr);
    assert!(
        text.contains("fit: one-ring fits") && text.contains("fit: local/global"),
        "{text}"
    );
    assert!(
        text.contains("quantising:"),
        "the stage after the fit says what it does: {text}"
    );
    let out = flatskin(&[
        "encode",
        s(&clip),
        "-H",
        "6",
        "--iterations",
        "3",
        "-o",
        s(&fsk),
        "--quiet",
    ]);
    let text = String::from_utf8_lossy(&out.stderr);
    assert!(
        !text.contains("fit:") && !text.contains("quantising:"),
        "{text}"
    );
}

#[test]
fn a_static_clip_gets_one_identity_handle() {
    // Every frame the same pose, which is not the rest mesh's.
    let dir = tempfile::tempdir().unwrap();
    let fox = flatskin::formats::read_pc2(&corpus("fox-skinned").join("frames.pc2")).unwrap();
    let pose = fox.frame(60).to_vec();
    let cache = flatskin::Cache {
        vertices: pose.len(),
        positions: pose.repeat(10),
        timing: flatskin::Timing::default(),
    };
    let pc2 = dir.path().join("static.pc2");
    flatskin::formats::write_pc2(&pc2, &cache).unwrap();
    let mesh = corpus("fox-skinned").join("mesh.obj");
    let fsk = dir.path().join("static.fsk");
    let v: serde_json::Value = serde_json::from_str(
        flatskin_ok(&[
            "encode",
            s(&pc2),
            "--rest",
            s(&mesh),
            "-H",
            "8",
            "--lossless",
            "-o",
            s(&fsk),
            "--json",
        ])
        .trim(),
    )
    .unwrap();
    assert_eq!(v["handles"].as_u64(), Some(1), "{v}");
    assert_eq!(v["erms"].as_f64(), Some(0.0), "{v}");
}

/// Section 5's end-of-file rules as `decode` and `info` apply them, on the conformance
/// vectors built to break each: every frame is written, then the error, and the exit is a
/// failure; `info` shows the file, then says it is not valid. A frame range that stops
/// before the last frame does not read the tail (the spec allows it).
#[test]
fn decode_and_info_check_the_end_of_the_file() {
    let vectors = Path::new(common::ROOT).join("player/tests/vectors");
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        ("trailing-bytes", "after FEND"),
        ("stale-index", "index"),
        ("no-fend", "truncated"),
        ("wrong-fend-offset", "index offset"),
        ("second-index", "a second indx chunk"),
    ];
    for (name, error) in cases {
        let fsk = vectors.join(format!("{name}.fsk"));
        let out = dir.path().join(format!("{name}.pc2"));
        let e = flatskin_fails(&["decode", s(&fsk), "-o", s(&out)]);
        assert!(
            e.contains(error) && e.contains("every frame was written"),
            "{name}: {e}"
        );
        // All 20 frames of 100 vertices: the 32-byte PC2 header and the samples.
        assert_eq!(
            fs::metadata(&out).unwrap().len(),
            32 + 20 * 100 * 12,
            "{name}"
        );
        let e = flatskin_fails(&["info", s(&fsk)]);
        assert!(
            e.contains("not a valid .fsk file") && e.contains(error),
            "{name}: {e}"
        );
        let json = flatskin(&["info", "--json", s(&fsk)]);
        let v: serde_json::Value = serde_json::from_slice(&json.stdout).unwrap();
        assert_eq!(v["valid"], false, "{name}");
        assert!(v["error"].as_str().unwrap().contains(error), "{name}");
        // Frames 0..10 of 20: the tail is never read.
        let part = dir.path().join(format!("{name}-part.pc2"));
        flatskin_ok(&["decode", s(&fsk), "-o", s(&part), "--frames", "0..10"]);
    }
    // A 16 MiB zstd window (section 3.2) is valid.
    let wide = vectors.join("large-window.fsk");
    flatskin_ok(&["decode", s(&wide), "-o", s(&dir.path().join("wide.pc2"))]);
    assert!(flatskin_ok(&["info", s(&wide)]).contains("valid"));
}

/// The rough edges a new user met (issue 32), each as that user would meet it.
#[test]
fn the_command_line_has_one_wording_per_cause_and_no_rough_edges() {
    let dir = tempfile::tempdir().unwrap();
    let clip = corpus("cloth-drape");
    let fsk = dir.path().join("cloth.fsk");
    let out = flatskin(&["encode", s(&clip), "-H", "1", "-o", s(&fsk)]);
    let encoded = String::from_utf8_lossy(&out.stderr);
    assert!(encoded.contains("with 1 handle in"), "{encoded}");
    // A missing input is "not found", whatever the command.
    let missing = dir.path().join("missing.fsk");
    for args in [
        vec!["info", s(&missing)],
        vec!["decode", s(&missing), "-o", "x.pc2"],
        vec!["export", s(&missing), "-o", "x.glb"],
        vec!["eval", s(&clip), s(&missing)],
    ] {
        let e = flatskin_fails(&args);
        assert!(
            e.contains("missing.fsk: not found") && !e.contains("os error"),
            "{args:?}: {e}"
        );
    }
    // A closed pipe ends the program quietly (no panic, no backtrace).
    for _ in 0..3 {
        let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_flatskin"))
            .args(["info", s(&fsk)])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        drop(child.stdout.take());
        let out = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
    // `-o -` writes PC2 (or MDD) to standard output: the header and every frame.
    let (n, p) = (2500u64, 41u64);
    let out = flatskin(&["decode", s(&fsk), "-o", "-", "-q"]);
    assert!(out.status.success());
    assert_eq!(&out.stdout[..12], b"POINTCACHE2\0");
    assert_eq!(out.stdout.len() as u64, 32 + 12 * n * p);
    let out = flatskin(&["decode", s(&fsk), "-o", "-", "--format", "mdd", "-q"]);
    assert_eq!(out.stdout.len() as u64, 8 + 4 * p + 12 * n * p);
    assert!(!dir.path().join("-").exists() && !Path::new("-").exists());
    // Outputs that cannot be written are refused before any work.
    let file = dir.path().join("a-file");
    fs::write(&file, b"x").unwrap();
    let e = flatskin_fails(&["rd", s(&clip), "-o", s(&file), "-H", "2"]);
    assert!(
        e.contains("exists and is not a folder") && !e.contains("os error"),
        "{e}"
    );
    let e = flatskin_fails(&["encode", s(&clip), "-o", "/proc/nope.fsk"]);
    assert!(
        e.contains("cannot write in /proc") && !e.contains("fit"),
        "{e}"
    );
    // Settings that contradict each other are refused, not ignored.
    flatskin_fails(&[
        "encode",
        s(&clip),
        "--lossless",
        "--weight-bits",
        "12",
        "-o",
        s(&fsk),
    ]);
    // A backwards range says how to write it.
    let e = flatskin_fails(&["decode", s(&fsk), "--frames", "20..10", "-o", "x.pc2"]);
    assert!(e.contains("10..20"), "{e}");
    // eval reads a .fsk itself, and its size gives bpfv.
    let report = flatskin_ok(&["eval", s(&clip), s(&fsk)]);
    assert!(
        report.contains("E_RMS") && report.contains("bpfv"),
        "{report}"
    );
    // --json and --quiet where a script needs them.
    let out = flatskin(&[
        "decode",
        s(&fsk),
        "-o",
        s(&dir.path().join("d.pc2")),
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["frames"], 41);
    let out = flatskin(&[
        "convert",
        s(&clip),
        "-o",
        s(&dir.path().join("c.mdd")),
        "-q",
    ]);
    assert!(out.status.success() && out.stderr.is_empty(), "{out:?}");
    // info -q: no warning (an MDD alone has no faces, which info warns about otherwise).
    let faceless = dir.path().join("c.mdd");
    assert!(!flatskin(&["info", s(&faceless)]).stderr.is_empty());
    let out = flatskin(&["info", s(&faceless), "-q"]);
    assert!(out.status.success() && out.stderr.is_empty(), "{out:?}");
    // -q on fit, encode and eval: nothing on stderr (the summary included), the result on
    // stdout or in the file.
    let quiet_fsk = dir.path().join("q.fsk");
    for args in [
        vec![
            "fit",
            s(&clip),
            "-H",
            "4",
            "-o",
            s(&dir.path().join("q.pc2")),
            "-q",
        ],
        vec!["encode", s(&clip), "-H", "4", "-o", s(&quiet_fsk), "-q"],
        vec!["eval", s(&clip), s(&quiet_fsk), "-q"],
    ] {
        let out = flatskin(&args);
        assert!(
            out.status.success() && out.stderr.is_empty(),
            "{args:?}: {out:?}"
        );
    }
    assert!(quiet_fsk.is_file());
    let out = flatskin(&["eval", s(&clip), s(&quiet_fsk), "-q"]);
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("E_RMS"),
        "{out:?}"
    );
}

#[test]
fn rd_json_names_the_files_it_wrote_and_its_points() {
    // `rd --json`: one object on stdout naming the CSV and the plots, and how many points
    // the CSV holds (read back here: one row each under the header), nothing on stderr.
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("rd");
    let clip = corpus("fox-skinned");
    let out = flatskin(&["rd", s(&clip), "-o", s(&out_dir), "-H", "4", "--json"]);
    assert!(out.status.success() && out.stderr.is_empty(), "{out:?}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let csv = std::fs::read_to_string(v["csv"].as_str().unwrap()).unwrap();
    assert!(csv.starts_with("clip,method,"), "{csv}");
    let rows = csv
        .lines()
        .skip(1)
        .filter(|l| l.starts_with("fox-skinned,"))
        .count();
    assert_eq!(v["points"].as_u64(), Some(rows as u64), "{v}");
    assert!(rows > 3, "{csv}");
    let svgs = v["svgs"].as_array().unwrap();
    assert_eq!(svgs.len(), 1, "{v}");
    assert!(
        std::fs::read_to_string(svgs[0].as_str().unwrap())
            .unwrap()
            .contains("<svg")
    );
}

/// A program built beside this test (`cargo test` builds the root crate's examples into
/// `target/PROFILE/examples/`).
fn example_binary(name: &str) -> std::path::PathBuf {
    let exe = std::env::current_exe().expect("the test's path");
    let profile = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("target/PROFILE");
    let path = profile.join("examples").join(name);
    assert!(
        path.is_file(),
        "{} is not built: run the suite with `cargo test --workspace` (it builds the examples) \
         or `cargo build --release --example {name}` first",
        path.display()
    );
    path
}

/// The library's encode pipeline with its defaults (examples/encode_in_memory.rs, which
/// builds nothing by hand) writes the same bytes as `flatskin encode CLIP -o OUT.fsk`: on a
/// clip folder, and on an animated glTF asset (whose handle and influence defaults come
/// from its skin).
#[test]
fn the_encode_in_memory_example_writes_the_command_lines_bytes() {
    let example = example_binary("encode_in_memory");
    let dir = tempfile::tempdir().unwrap();
    for input in [corpus("cloth-drape"), corpus("fox-skinned/Fox.glb")] {
        let (cli, lib) = (dir.path().join("cli.fsk"), dir.path().join("lib.fsk"));
        flatskin_ok(&[
            "encode",
            input.to_str().unwrap(),
            "-o",
            cli.to_str().unwrap(),
            "-q",
        ]);
        let out = std::process::Command::new(&example)
            .args([input.as_os_str(), lib.as_os_str()])
            .output()
            .expect("run the example");
        assert!(
            out.status.success(),
            "encode_in_memory {}: {}",
            input.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        let (a, b) = (fs::read(&cli).unwrap(), fs::read(&lib).unwrap());
        assert!(a.len() > 1000, "{}: {} bytes", input.display(), a.len());
        assert!(
            a == b,
            "{}: the CLI wrote {} bytes, the library {}",
            input.display(),
            a.len(),
            b.len()
        );
    }
}
