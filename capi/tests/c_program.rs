//! The C ABI from C: `tests/c/stream_decode.c`, compiled with the system's C compiler against
//! the committed header (`include/flatskin.h`) and this crate's static library, streams every
//! conformance vector (`player/tests/vectors`) through the decoder in pushes of 1, 7 and
//! 65,536 bytes and must write the vector's expected positions bit for bit; a broken file
//! must give exactly the frames before its error, then fail.
//!
//! Needs a C compiler (`CC`, else `cc`); without one the test says so and passes, unless
//! `FLATSKIN_REQUIRE_INDEPENDENT=1` (CI).

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn skip(what: &str) {
    if std::env::var("FLATSKIN_REQUIRE_INDEPENDENT").is_ok_and(|v| v == "1") {
        panic!("{what}, and FLATSKIN_REQUIRE_INDEPENDENT=1");
    }
    eprintln!("SKIPPED (the test reports ok, but did not run this check): {what}");
}

/// Builds this crate's static library (release) into a target folder of its own: `cargo
/// test` builds the library as an rlib for this test, not necessarily its `staticlib`, and a
/// build into the running test's own folder would wait on its lock.
fn static_library() -> PathBuf {
    let target_dir = root().join("../target/capi-tests");
    let out = Command::new(env!("CARGO"))
        .current_dir(root())
        .args([
            "build",
            "--release",
            "--lib",
            "-p",
            "flatskin-capi",
            "--target-dir",
        ])
        .arg(&target_dir)
        .output()
        .expect("run cargo");
    assert!(
        out.status.success(),
        "building the static library: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    target_dir.join("release/libflatskin_capi.a")
}

/// Compiles the C program; None when there is no C compiler.
fn c_program(dir: &Path) -> Option<PathBuf> {
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    if Command::new(&cc).arg("--version").output().is_err() {
        return None;
    }
    let library = static_library();
    let exe = dir.join("stream_decode");
    let out = Command::new(&cc)
        .args([
            "-std=c99",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-pedantic",
            "-O2",
            "-I",
        ])
        .arg(root().join("include"))
        .arg(root().join("tests/c/stream_decode.c"))
        .arg(&library)
        .args(["-lpthread", "-ldl", "-lm", "-o"])
        .arg(&exe)
        .output()
        .expect("run the C compiler");
    assert!(
        out.status.success(),
        "{cc} failed on stream_decode.c: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(exe)
}

#[test]
fn a_c_program_streams_every_conformance_vector_bit_for_bit() {
    let dir = std::env::temp_dir().join(format!("flatskin-capi-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let Some(exe) = c_program(&dir) else {
        return skip("no C compiler (set CC, or install cc)");
    };
    let vectors = root().join("../player/tests/vectors");
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(vectors.join("vectors.json")).unwrap())
            .unwrap();
    let mut checked = 0;
    for v in manifest["vectors"].as_array().unwrap() {
        let name = v["name"].as_str().unwrap();
        let expected = std::fs::read(vectors.join(format!("{name}.f32"))).unwrap();
        let frame_bytes = 12 * v["vertices"].as_u64().unwrap() as usize;
        let decoded = v["decoded_frames"].as_u64().unwrap() as usize;
        assert_eq!(expected.len(), decoded * frame_bytes, "{name}: its .f32");
        for piece in ["1", "7", "65536"] {
            let out = dir.join(format!("{name}-{piece}.f32"));
            let run = Command::new(&exe)
                .arg(vectors.join(format!("{name}.fsk")))
                .arg(&out)
                .arg(piece)
                .output()
                .unwrap();
            let stderr = String::from_utf8_lossy(&run.stderr);
            match v["error"].as_str() {
                None => assert!(run.status.success(), "{name}, pieces of {piece}: {stderr}"),
                Some(_) => assert_eq!(
                    run.status.code(),
                    Some(2),
                    "{name}, pieces of {piece}: a broken file must fail ({stderr})"
                ),
            }
            let got = std::fs::read(&out).unwrap();
            assert!(
                got == expected,
                "{name}, pieces of {piece}: {} bytes of frames, expected {} ({stderr})",
                got.len(),
                expected.len()
            );
            checked += 1;
        }
    }
    assert!(checked >= 3 * 20, "only {checked} runs");
    let _ = std::fs::remove_dir_all(&dir);
}
