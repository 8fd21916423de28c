//! The research clips of docs/corpus.md, when they are there (`FLATSKIN_CORPUS`, else
//! ../shared/corpus); each test says plainly that it skips otherwise. They check the readers
//! on real data against the clips' documented sizes, and one encode and decode end to end.

use crate::common;

use common::*;

/// (clip, N, P) as docs/corpus.md gives them.
const CLIPS: [(&str, usize, usize); 6] = [
    ("horse-gallop", 8431, 48),
    ("elephant-gallop", 42321, 48),
    ("crane", 10002, 175),
    ("samba", 9971, 175),
    ("elastic-cow", 2904, 204),
    ("chicken-crossing", 3030, 400),
];

#[test]
fn the_research_clips_read_with_their_documented_sizes() {
    for (clip, n, p) in CLIPS {
        let Some(dir) = shared_clip(clip) else {
            continue;
        };
        let v: serde_json::Value =
            serde_json::from_str(flatskin_ok(&["info", s(&dir), "--json"]).trim()).unwrap();
        assert_eq!(v["vertices"].as_u64(), Some(n as u64), "{clip}");
        assert_eq!(v["frames"].as_u64(), Some(p as u64), "{clip}");
        assert!(v["triangles"].as_u64().unwrap() > 0, "{clip}");
    }
}

#[test]
fn horse_gallop_encodes_and_decodes_to_the_reported_error() {
    let Some(clip) = shared_clip("horse-gallop") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let fsk = dir.path().join("horse.fsk");
    let v: serde_json::Value = serde_json::from_str(
        flatskin_ok(&[
            "encode",
            s(&clip),
            "-H",
            "12",
            "--iterations",
            "5",
            "-o",
            s(&fsk),
            "--json",
        ])
        .trim(),
    )
    .unwrap();
    // A 12-handle rig after 5 iterations is coarse, but far better than a rigid one.
    assert!(v["erms"].as_f64().unwrap() < 2.0, "{v}");
    let out = dir.path().join("horse.pc2");
    flatskin_ok(&["decode", s(&fsk), "-o", s(&out)]);
    let e: serde_json::Value =
        serde_json::from_str(flatskin_ok(&["eval", s(&clip), s(&out), "--json"]).trim()).unwrap();
    assert!((e["erms"].as_f64().unwrap() - v["erms"].as_f64().unwrap()).abs() < 1e-9);
}
