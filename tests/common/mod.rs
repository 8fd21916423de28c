//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The repository's own corpus folder.
pub fn corpus(clip: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("corpus").join(clip)
}

/// A clip of ../shared/corpus, or None (with a message) when that folder is absent.
pub fn shared_clip(clip: &str) -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/corpus").join(clip);
    if p.join("frames.pc2").is_file() {
        Some(p)
    } else {
        eprintln!("skipping: {} not found (../shared is absent)", p.display());
        None
    }
}

/// Runs the flatskin binary.
pub fn flatskin(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_flatskin"))
        .args(args)
        .output()
        .expect("run flatskin")
}

/// Runs flatskin, expecting failure; returns stderr.
pub fn flatskin_fails(args: &[&str]) -> String {
    let out = flatskin(args);
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "expected failure for {args:?}, stderr: {stderr}");
    assert!(!stderr.contains("panicked"), "panic for {args:?}: {stderr}");
    stderr
}

/// Runs flatskin, expecting success; returns stdout.
pub fn flatskin_ok(args: &[&str]) -> String {
    let out = flatskin(args);
    assert!(
        out.status.success(),
        "flatskin {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).to_string()
}

/// PC2 bytes written by hand from the layout in FORMATS.md (independent of the library).
pub fn pc2_bytes(points: i32, samples: i32, coords: &[f32]) -> Vec<u8> {
    let mut b = b"POINTCACHE2\0".to_vec();
    b.extend(1i32.to_le_bytes());
    b.extend(points.to_le_bytes());
    b.extend(0f32.to_le_bytes());
    b.extend(1f32.to_le_bytes());
    b.extend(samples.to_le_bytes());
    for c in coords {
        b.extend(c.to_le_bytes());
    }
    b
}

/// MDD bytes written by hand (big-endian); `blocks` position blocks for `frames` declared.
pub fn mdd_bytes(frames: i32, points: i32, coords: &[f32]) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend(frames.to_be_bytes());
    b.extend(points.to_be_bytes());
    for f in 0..frames.max(0) {
        b.extend((f as f32 / 24.0).to_be_bytes());
    }
    for c in coords {
        b.extend(c.to_be_bytes());
    }
    b
}

/// A unit triangle mesh with 3 vertices, as OBJ text.
pub const TRIANGLE_OBJ: &str = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n";

/// Path as &str.
pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}
