//! Rate control finds what is there: at 2, 4, 8 and 15 bpfv, the lowest error rate control
//! returns is never above that of a plain encode (`encode -H h`, the default precision and
//! dense weights) within the same rate, at any of its candidate handle counts up to N / 20,
//! each measured by decoding its bytes. The clips in `corpus/` by default;
//! `FLATSKIN_RATE_CLIPS=a,b` names research clips (../shared/corpus) instead, for the long
//! run (`cargo test --release -p flatskin-cli --test suite -- rate::`).

use flatskin::pipeline::{self, default_candidates};
use flatskin::{EncodeSettings, Input, ReadOptions, Strategy, compare, load_animation};

use crate::common;

/// The clips: corpus/ by default, else the research clips named.
fn clips() -> Vec<std::path::PathBuf> {
    match std::env::var("FLATSKIN_RATE_CLIPS") {
        Ok(names) => names
            .split(',')
            .filter_map(|c| common::shared_clip(c.trim()))
            .collect(),
        Err(_) => vec![common::corpus("cloth-drape"), common::corpus("fox-skinned")],
    }
}

#[test]
fn rate_control_is_never_beaten_by_a_plain_encode() {
    for clip in clips() {
        let loaded = load_animation(&Input::Clip(clip.clone()), &ReadOptions::default()).unwrap();
        let a = loaded.animation();
        let candidates: Vec<usize> = default_candidates(a)
            .into_iter()
            .filter(|&h| h <= (a.vertices() / 20).max(6))
            .collect();
        // (handles, bpfv, E_RMS) of each plain encode.
        let mut plain: Vec<(usize, f64, f64)> = Vec::new();
        for &h in &candidates {
            let settings = EncodeSettings {
                handles: Some(h),
                ..EncodeSettings::default()
            };
            let e = pipeline::encode(&loaded, &settings, &mut |_| {}).unwrap();
            plain.push((h, e.measured.bpfv, e.measured.errors.erms));
            // Past the largest rate asked: more handles only cost more.
            if e.measured.bpfv > 15.0 {
                break;
            }
        }
        for rate in [2.0, 4.0, 8.0, 15.0] {
            let settings = EncodeSettings {
                strategy: Strategy::TargetBpfv(rate),
                ..EncodeSettings::default()
            };
            let chosen = pipeline::encode(&loaded, &settings, &mut |_| {}).unwrap();
            let bpfv = chosen.measured.bpfv;
            // The error from the frames the player decodes, not the search's own figure.
            let (frames, end) = common::decode_all(&chosen.measured.bytes);
            end.unwrap();
            let erms = compare(a, &frames).unwrap().erms;
            assert!(bpfv <= rate, "{}: {bpfv} bpfv over {rate}", clip.display());
            for &(h, b, e) in plain.iter().filter(|p| p.1 <= rate) {
                assert!(
                    erms <= e,
                    "{} at {rate} bpfv: rate control's {} ({} handles) gives E_RMS {erms:.5} at \
                     {bpfv:.3} bpfv; a plain encode with {h} handles {e:.5} at {b:.3}",
                    clip.display(),
                    chosen.coding_name(),
                    chosen.handles,
                );
            }
        }
    }
}
