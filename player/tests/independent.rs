//! The conformance vectors through two decoders that are not this crate's native build: the
//! Python decoder written from format-spec.md alone (`tests/reference/fsk_reference.py`,
//! numpy float32 arithmetic), and this crate compiled to wasm32 and run in Node through its C
//! ABI (the `flatskin-capi` crate). Both must reproduce every vector bit for bit, and fail the broken ones after the same
//! frames.
//!
//! They need tools beyond Rust: `python3` with numpy and zstandard (or `FLATSKIN_PYTHON`
//! naming a Python that has them), `node`, and the wasm32-unknown-unknown target. Missing
//! ones skip with a message, unless `FLATSKIN_REQUIRE_INDEPENDENT=1` (CI) makes that a
//! failure.

use std::path::PathBuf;
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn skip(what: &str) {
    if std::env::var("FLATSKIN_REQUIRE_INDEPENDENT").is_ok_and(|v| v == "1") {
        panic!("{what}, and FLATSKIN_REQUIRE_INDEPENDENT=1");
    }
    // Past the test harness's capture (which shows a passing test as `ok`): a person reading
    // the output sees that this check did not run.
    let _ = std::io::Write::write_all(
        &mut std::io::stderr(),
        format!("SKIPPED (the test reports ok, but did not run this check): {what}\n").as_bytes(),
    );
}

struct Expected {
    name: String,
    decoded_frames: usize,
    error: Option<String>,
    /// What the file's asset chunks hold (1.4 vectors).
    asset: Option<serde_json::Value>,
    /// Whether it says its coordinates are Z up (1.5 vectors).
    z_up: Option<bool>,
}

fn manifest() -> Vec<Expected> {
    let text = std::fs::read_to_string(root().join("tests/vectors/vectors.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["vectors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| Expected {
            name: v["name"].as_str().unwrap().into(),
            decoded_frames: v["decoded_frames"].as_u64().unwrap() as usize,
            error: v["error"].as_str().map(str::to_string),
            asset: v.get("asset").cloned(),
            z_up: v.get("z_up").and_then(|z| z.as_bool()),
        })
        .collect()
}

fn check(e: &Expected, decoder: &str, frames: usize, error: Option<&str>) {
    assert_eq!(frames, e.decoded_frames, "{decoder}, {}: frames", e.name);
    match (&e.error, error) {
        (None, None) => {}
        (Some(want), Some(got)) => assert!(
            got.contains(want.as_str()),
            "{decoder}, {}: {got:?}, expected {want:?}",
            e.name
        ),
        (want, got) => panic!("{decoder}, {}: expected {want:?}, got {got:?}", e.name),
    }
}

#[test]
fn the_python_decoder_written_from_the_spec_agrees_bit_for_bit() {
    let python = std::env::var("FLATSKIN_PYTHON").unwrap_or_else(|_| "python3".into());
    let ok = Command::new(&python)
        .args(["-c", "import numpy, zstandard"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        return skip(&format!("{python} with numpy and zstandard not found"));
    }
    let dir = tempfile_dir("reference");
    for e in manifest() {
        let vectors = root().join("tests/vectors");
        let out = dir.join(format!("{}.f32", e.name));
        let run = Command::new(&python)
            .arg(root().join("tests/reference/fsk_reference.py"))
            .arg(vectors.join(format!("{}.fsk", e.name)))
            .arg(&out)
            .output()
            .unwrap();
        assert!(
            run.status.success(),
            "{}: {}",
            e.name,
            String::from_utf8_lossy(&run.stderr)
        );
        let line: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
        check(
            &e,
            "python",
            line["frames"].as_u64().unwrap() as usize,
            line["error"].as_str(),
        );
        let expected = std::fs::read(vectors.join(format!("{}.f32", e.name))).unwrap();
        assert!(
            std::fs::read(&out).unwrap() == expected,
            "python, {}: positions differ",
            e.name
        );
        if let Some(asset) = &e.asset {
            assert_eq!(&line["asset"], asset, "python, {}: the asset", e.name);
        }
        if let Some(z_up) = e.z_up {
            assert_eq!(line["z_up"], z_up, "python, {}: the up axis", e.name);
        }
    }
}

fn tempfile_dir(what: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("flatskin-{what}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Builds the player's C ABI (`flatskin-capi`, which the .wasm exports) for wasm32 (release,
/// no default features) into a target folder of its own; `None` when the target is not
/// installed.
fn build_wasm() -> Option<PathBuf> {
    let target_dir = root().join("../target/wasm-tests");
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .current_dir(root())
        .args([
            "build",
            "--release",
            "--target",
            "wasm32-unknown-unknown",
            "--no-default-features",
            "-p",
            "flatskin-capi",
            "--target-dir",
        ])
        .arg(&target_dir)
        .output()
        .unwrap();
    if !out.status.success() {
        let stderr = String::from_utf8_lossy(&out.stderr);
        if stderr.contains("target may not be installed")
            || stderr.contains("can't find crate for `std`")
        {
            return None;
        }
        panic!("the wasm build failed: {stderr}");
    }
    Some(target_dir.join("wasm32-unknown-unknown/release/flatskin_capi.wasm"))
}

#[test]
fn the_wasm_build_in_node_agrees_bit_for_bit() {
    if Command::new("node").arg("--version").output().is_err() {
        return skip("node not found");
    }
    let Some(wasm) = build_wasm() else {
        return skip(
            "the wasm32-unknown-unknown target is not installed (rustup target add wasm32-unknown-unknown)",
        );
    };
    for piece in ["1", "997", "1000000"] {
        let run = Command::new("node")
            .arg(root().join("tests/wasm/conformance.mjs"))
            .arg(&wasm)
            .arg(root().join("tests/vectors"))
            .arg(piece)
            .output()
            .unwrap();
        assert!(
            run.status.success(),
            "{}",
            String::from_utf8_lossy(&run.stderr)
        );
        let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&run.stdout)
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        let expected = manifest();
        assert_eq!(lines.len(), expected.len());
        for (e, line) in expected.iter().zip(&lines) {
            assert_eq!(line["name"].as_str(), Some(e.name.as_str()));
            check(
                e,
                "wasm",
                line["frames"].as_u64().unwrap() as usize,
                line["error"].as_str(),
            );
            assert_eq!(
                line["mismatched_frames"].as_u64(),
                Some(0),
                "wasm, {}: positions differ (pieces of {piece})",
                e.name
            );
        }
    }
}

#[test]
fn the_player_depends_on_nothing_of_the_encoder() {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .current_dir(root())
        .args([
            "tree",
            "-p",
            "flatskin-player",
            "-e",
            "normal",
            "--no-default-features",
            "--prefix",
            "none",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let tree = String::from_utf8_lossy(&out.stdout);
    for name in [
        "nalgebra",
        "clap",
        "indicatif",
        "serde_json",
        "anyhow",
        "zstd",
        "zstd-sys",
        "tobj",
        "glob",
        "rayon",
        "matrixmultiply",
        "flatskin ",
    ] {
        assert!(
            !tree.lines().any(|l| l.starts_with(name)),
            "the player depends on {name}:\n{tree}"
        );
    }
}
