//! The quantised codings (format 1.1, and weight coding 2 of 1.3): the fox's true 4-influence rig through quantisation,
//! closed against open loop, malformed quantised files, rate control and the `rd` sweep.

use crate::common;

use std::fs;
use std::io::Cursor;

use common::{Lcg, bumpy_grid, corpus, flatskin_ok, s, synthetic_clip};
use flatskin::container::EncodeOptions;
use flatskin::player::{RestCoding, WeightCoding};
use flatskin::skinning::transform_point;
use flatskin::{Decoder, Quantisation, Rig, rate};

fn encode_quantised(rig: &Rig, a: &flatskin::Animation, q: &Quantisation) -> Vec<u8> {
    let quantised = flatskin::quantise(rig, a, q).unwrap();
    let mut bytes = Vec::new();
    flatskin::encode(
        &mut bytes,
        &quantised,
        a.timing(),
        a.triangles(),
        &EncodeOptions {
            frames_per_group: 8,
            ..Default::default()
        },
    )
    .unwrap();
    bytes
}

#[test]
fn the_foxs_true_rig_survives_fine_quantisation() {
    let (a, rig) = common::fox_ground_truth();
    let (n, h) = (a.vertices(), rig.handles());
    let q = Quantisation {
        influences: flatskin::Influences::AtMost(4),
        weight_bits: 14,
        rest_bits: 18,
        matrix_bits: 18,
        closed_loop: false,
    };
    let bytes = encode_quantised(&rig, &a, &q);
    let mut d = Decoder::new(Cursor::new(&bytes)).unwrap();
    assert_eq!(d.header().codings().weights, WeightCoding::SparseQuantised);
    // Weights: at most 4 influences, each within one step 2^-14 of the true weight, sums
    // exactly one.
    let dense = d.weights().to_dense(n, h);
    for (i, (got, truth)) in dense
        .chunks_exact(h)
        .zip(rig.weights().chunks_exact(h))
        .enumerate()
    {
        assert!(got.iter().filter(|&&w| w > 0.0).count() <= 4, "vertex {i}");
        assert_eq!(got.iter().sum::<f32>(), 1.0, "vertex {i}");
        for j in 0..h {
            assert!(
                (got[j] - truth[j]).abs() <= 1.0 / 16384.0 + 1e-7,
                "vertex {i} handle {j}"
            );
        }
    }
    // Frames: the decoder's sparse skinning equals a plain dense loop over the decoded rig,
    // and the error against the clip is within the quantisation steps.
    let rest = d.rest().to_vec();
    let mut frame = vec![[0f32; 3]; n];
    let mut matrices = vec![[0f32; 12]; h];
    let mut acc = flatskin::metrics::ErrorAccumulator::for_animation(&a);
    let mut d2 = Decoder::new(Cursor::new(&bytes)).unwrap();
    while let Some(p) = d.next_frame(&mut frame).unwrap() {
        assert_eq!(d2.next_matrices(&mut matrices).unwrap(), Some(p));
        for i in 0..n {
            let mut blended = [0f32; 12];
            for j in 0..h {
                for e in 0..12 {
                    blended[e] += dense[i * h + j] * matrices[j][e];
                }
            }
            let v = transform_point(&blended, &rest[i]);
            for x in 0..3 {
                assert!((v[x] - frame[i][x]).abs() < 1e-4, "frame {p} vertex {i}");
            }
        }
        acc.add_frame(a.frame(p), &frame).unwrap();
    }
    let r = acc.report();
    assert!(r.erms < 0.05, "E_RMS {}", r.erms);
}

#[test]
fn weights_finer_than_16_bits_use_weight_coding_2_and_keep_their_precision() {
    let (a, rig) = common::fox_ground_truth();
    let (n, h) = (a.vertices(), rig.handles());
    for (bits, coding) in [
        (16, WeightCoding::SparseQuantised),
        (20, WeightCoding::SparseQuantisedFine),
    ] {
        let q = Quantisation {
            influences: flatskin::Influences::AtMost(4),
            weight_bits: bits,
            rest_bits: 22,
            matrix_bits: 21,
            closed_loop: false,
        };
        let bytes = encode_quantised(&rig, &a, &q);
        let d = Decoder::new(Cursor::new(&bytes)).unwrap();
        assert_eq!(d.header().codings().weights, coding, "{bits} bits");
        assert_eq!(d.header().version(), (1, 3));
        // Every weight within one step 2^-bits of the true one (plus the f32 of the truth).
        let step = 1.0 / (1u32 << bits) as f32;
        let dense = d.weights().to_dense(n, h);
        let worst = dense
            .iter()
            .zip(rig.weights())
            .map(|(got, truth)| (got - truth).abs())
            .fold(0f32, f32::max);
        assert!(worst <= step + 1e-7, "{bits} bits: off by {worst}");
    }
}

#[test]
fn closed_loop_beats_open_loop_when_sparsifying() {
    // The fox's true rig has up to 4 influences per vertex: keep 2.
    let (a, rig) = common::fox_ground_truth();
    let q = Quantisation {
        influences: flatskin::Influences::AtMost(2),
        weight_bits: 8,
        rest_bits: 12,
        matrix_bits: 12,
        closed_loop: true,
    };
    let (m, kept, cmp) = rate::encode_best_loop(&rig, &a, &q, &EncodeOptions::default()).unwrap();
    assert!(
        cmp.closed_loop_erms < 0.8 * cmp.open_loop_erms,
        "closed {} open {}",
        cmp.closed_loop_erms,
        cmp.open_loop_erms
    );
    assert!(kept.closed_loop);
    assert_eq!(m.errors.erms, cmp.closed_loop_erms);
}

#[test]
fn quantised_files_truncate_by_group_and_never_panic() {
    let (a, rig) = synthetic_clip(bumpy_grid(5, 5), 3, 12, 2);
    let bytes = encode_quantised(&rig, &a, &Quantisation::default());
    // Truncated inside the second group: the first group's 8 frames, then an error.
    // The last 60 bytes are the index and FEND chunks: cut 10 bytes into the last group.
    let mut d = Decoder::new(Cursor::new(&bytes[..bytes.len() - 70])).unwrap();
    let mut frame = vec![[0f32; 3]; a.vertices()];
    let mut frames = 0;
    let err = loop {
        match d.next_frame(&mut frame) {
            Ok(Some(_)) => frames += 1,
            Ok(None) => panic!("the cut file decoded completely"),
            Err(e) => break e,
        }
    };
    assert_eq!(frames, 8, "{err}");
    assert!(err.to_string().contains("truncated"), "{err}");
    let mut rng = Lcg(5);
    let mut pick = |n: usize| ((rng.next() as f64) * n as f64) as usize % n.max(1);
    for round in 0..2000 {
        let mut b = bytes.clone();
        if round % 2 == 0 {
            for _ in 0..1 + pick(4) {
                let k = pick(b.len());
                b[k] ^= 1 << pick(8);
            }
        } else {
            b.truncate(pick(b.len()));
        }
        if let Ok(mut d) = Decoder::new(Cursor::new(&b)) {
            let mut buf = vec![[0f32; 3]; d.header().vertices()];
            while let Ok(Some(_)) = d.next_frame(&mut buf) {}
        }
    }
}

#[test]
fn rate_control_meets_its_target_and_reports_its_choice() {
    let dir = tempfile::tempdir().unwrap();
    let fsk = dir.path().join("fox.fsk");
    let fox = corpus("fox-skinned");
    let json = flatskin_ok(&[
        "encode",
        s(&fox),
        "--target-erms",
        "3",
        "--candidates",
        "8,12",
        "-o",
        s(&fsk),
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    assert!(v["erms"].as_f64().unwrap() <= 3.0, "{v}");
    assert!(v["settings"]["weight_bits"].is_u64() && v["trials"].as_array().unwrap().len() > 1);
    assert_eq!(
        v["bytes"].as_u64().unwrap(),
        fs::metadata(&fsk).unwrap().len()
    );
    // The smallest file that meets the target: no trial meeting it is smaller.
    for t in v["trials"].as_array().unwrap() {
        if t["erms"].as_f64().unwrap() <= 3.0 {
            assert!(t["bytes"].as_u64() >= v["bytes"].as_u64(), "{t}");
        }
    }
    let json = flatskin_ok(&[
        "encode",
        s(&fox),
        "--target-bpfv",
        "5",
        "--candidates",
        "8",
        "-o",
        s(&fsk),
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    assert!(v["bpfv"].as_f64().unwrap() <= 5.0, "{v}");
    let size = fs::metadata(&fsk).unwrap().len() as f64;
    assert!((8.0 * size / (290.0 * 126.0) - v["bpfv"].as_f64().unwrap()).abs() < 1e-9);
}

#[test]
fn rd_writes_every_method_and_a_plot() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rd");
    flatskin_ok(&[
        "rd",
        s(&corpus("fox-skinned")),
        "-o",
        s(&out),
        "--handles",
        "6",
        "--influences",
        "4",
        "-q",
    ]);
    let csv = fs::read_to_string(out.join("rd.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next().unwrap(), flatskin_rd::CSV_HEADER);
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    for method in [
        "raw-f32-zstd",
        "quantised-positions",
        "pca",
        "flatskin-lossless",
        "flatskin-open",
        "flatskin",
        "flatskin-positions",
        "flatskin-rig+positions",
    ] {
        assert!(rows.iter().any(|r| r[1] == method), "no {method}");
    }
    // The position layer lands where its step was aimed: E_RMS 0.01 within 5%, from
    // step = sqrt(12) E d / 2000 (a uniform grid's error is step / sqrt(12) per coordinate).
    let aimed = rows
        .iter()
        .find(|r| r[1] == "flatskin-positions" && r[6].parse::<f64>().unwrap() < 0.0106)
        .map(|r| r[6].parse::<f64>().unwrap())
        .unwrap();
    assert!(aimed > 0.0095, "{aimed}");
    let erms = |method: &str, settings: &str| -> f64 {
        rows.iter()
            .find(|r| r[1] == method && r[2] == settings)
            .unwrap()[6]
            .parse()
            .unwrap()
    };
    assert_eq!(erms("raw-f32-zstd", "zstd=19"), 0.0);
    // 16-bit positions: at most half a step of extent / 65535 per coordinate.
    assert!(erms("quantised-positions", "bits=16") < 0.05);
    assert!(erms("quantised-positions", "bits=8") > erms("quantised-positions", "bits=12"));
    let svg = fs::read_to_string(out.join("fox-skinned.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("flatskin-lossless") && svg.contains("pca"));
    assert!(svg.contains("flatskin envelope (all codings)"));
}

/// Rewrites byte `at` of the payload of the first chunk of type `kind`, fixing its CRC.
fn patch(bytes: &[u8], kind: &[u8; 4], at: usize, value: u8) -> Vec<u8> {
    let mut b = bytes.to_vec();
    let mut offset = 12;
    while offset + 8 <= b.len() {
        let len = u32::from_le_bytes(b[offset + 4..offset + 8].try_into().unwrap()) as usize;
        if &b[offset..offset + 4] == kind {
            b[offset + 8 + at] = value;
            let crc = crc32fast::hash(
                &b[offset..offset + 8 + len]
                    .iter()
                    .enumerate()
                    .filter(|(k, _)| !(4..8).contains(k))
                    .map(|(_, v)| *v)
                    .collect::<Vec<u8>>(),
            );
            b[offset + 8 + len..offset + 12 + len].copy_from_slice(&crc.to_le_bytes());
            return b;
        }
        offset += 12 + len;
    }
    panic!("no chunk {kind:?}");
}

#[test]
fn malformed_quantised_fields_are_named() {
    let (a, rig) = synthetic_clip(bumpy_grid(5, 5), 3, 12, 2);
    let bytes = encode_quantised(&rig, &a, &Quantisation::default());
    let err = |b: Vec<u8>| -> String {
        match Decoder::new(Cursor::new(&b)) {
            Err(e) => e.to_string(),
            Ok(mut d) => {
                let mut frame = vec![[0f32; 3]; a.vertices()];
                loop {
                    match d.next_frame(&mut frame) {
                        Ok(Some(_)) => {}
                        Ok(None) => return String::new(),
                        Err(e) => return e.to_string(),
                    }
                }
            }
        }
    };
    let e = err(patch(&bytes, b"WGHT", 0, 17));
    assert!(
        e.contains("WGHT") && e.contains("weight precision 17"),
        "{e}"
    );
    let e = err(patch(&bytes, b"WGHT", 1, 9));
    assert!(e.contains("WGHT") && e.contains("influences"), "{e}");
    let e = err(patch(&bytes, b"GRUP", 16, 3));
    assert!(
        e.contains("GRUP") && e.contains("prediction order 3"),
        "{e}"
    );
    let e = err(patch(&bytes, b"HEAD", 33, 2));
    assert!(e.contains("unknown matrix coding 2"), "{e}");
}

#[test]
fn the_rest_pose_can_stay_float() {
    let (a, rig) = common::fox_ground_truth();
    let q = Quantisation {
        rest_bits: 0,
        closed_loop: false,
        ..Quantisation::default()
    };
    let bytes = encode_quantised(&rig, &a, &q);
    let d = Decoder::new(Cursor::new(&bytes)).unwrap();
    assert_eq!(
        (d.header().codings().rest, d.header().codings().weights),
        (RestCoding::F32, WeightCoding::SparseQuantised)
    );
    // Open loop, the stored rest pose is the rig's, centred on its bounding box.
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for r in rig.rest() {
        for k in 0..3 {
            lo[k] = lo[k].min(r[k] as f64);
            hi[k] = hi[k].max(r[k] as f64);
        }
    }
    for (got, r) in d.rest().iter().zip(rig.rest()) {
        for k in 0..3 {
            assert_eq!(got[k], (r[k] as f64 - 0.5 * (lo[k] + hi[k])) as f32);
        }
    }
}

#[test]
fn bad_coding_settings_are_refused_before_the_fit() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("never-written.fsk");
    let err = common::flatskin_fails(&[
        "encode",
        s(&corpus("fox-skinned")),
        "--weight-bits",
        "30",
        "-o",
        s(&out),
    ]);
    assert!(
        err.contains("--weight-bits") && err.contains("30 is not in 1..=24"),
        "{err}"
    );
    assert!(!out.exists());
}

#[test]
fn the_default_coding_stays_near_the_float_rig_on_a_big_mesh() {
    // 40,000 vertices, 24 handles with wide blends, slight noise. The default encode used to
    // decode at 1.73x the float rig's E_RMS here (and 20x on a 677k-vertex mesh): the
    // minimum-volume simplex started from the flat's own handles ended far too large, and
    // 12-bit weights were then far too coarse for handles that far apart.
    let dir = tempfile::tempdir().unwrap();
    let clip = dir.path().join("big");
    common::write_noisy_clip(&clip, 200, 24, 12, 0.02, 2e-4);
    let fsk = dir.path().join("big.fsk");
    let json = flatskin_ok(&["encode", s(&clip), "-H", "24", "-o", s(&fsk), "--json"]);
    let v: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    let (erms, rig) = (v["erms"].as_f64().unwrap(), v["rig_erms"].as_f64().unwrap());
    assert!(
        erms <= 1.3 * rig,
        "decoded E_RMS {erms} against the float rig's {rig}: {v}"
    );
    // The float rig's error, measured independently by decoding a lossless file.
    let lossless = dir.path().join("lossless.fsk");
    let json = flatskin_ok(&[
        "encode",
        s(&clip),
        "-H",
        "24",
        "--lossless",
        "-o",
        s(&lossless),
        "--json",
    ]);
    let w: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    assert!(
        (w["erms"].as_f64().unwrap() - rig).abs() < 1e-6 * rig.max(1.0),
        "{w}"
    );
    // Every single-rig encode reports its rig's error: a lossless file decodes to it exactly.
    let own = w["rig_erms"].as_f64().expect("rig_erms with --lossless");
    assert!(
        (w["erms"].as_f64().unwrap() - own).abs() < 1e-6 * own.max(1.0),
        "{w}"
    );
}

/// The default precision on a clip its own rig made (the fit is near exact): refining stops
/// at the first rung below the floor of E_RMS 0.02 (1e-5 of the diagonal), not at 1.2x the
/// float rig's error, which is far below anything visible and would cost 20-bit weights.
#[test]
fn automatic_precision_stops_at_the_visible_floor() {
    let (a, _) = synthetic_clip(bumpy_grid(24, 24), 5, 30, 7);
    let params = flatskin::FitParams {
        handles: 5,
        ..Default::default()
    };
    let rig = flatskin::fit(&a, &params).unwrap();
    let rig_erms = flatskin::compare(&a, &rig.skin_all()).unwrap().erms;
    assert!(rig_erms < 0.002, "the fit is near exact: {rig_erms}");
    let kept = rate::encode_near_rig(
        rig,
        &a,
        rig_erms,
        5,
        rate::RIG_ERROR_BOUND,
        &EncodeOptions::default(),
        &mut |_| {},
    )
    .unwrap();
    let erms: Vec<f64> = kept.trials.iter().map(|t| t.erms).collect();
    let last = *erms.last().unwrap();
    assert!(last <= 0.02, "stops below the floor: {erms:?}");
    assert!(
        erms[..erms.len() - 1].iter().all(|&e| e > 0.02),
        "the first below it: {erms:?}"
    );
    assert_eq!(kept.reason, rate::PrecisionReason::Floor, "{erms:?}");
    assert!(
        kept.settings.weight_bits <= 16,
        "{:?}, {erms:?}",
        kept.settings
    );
}

/// Found by the `roundtrip` fuzz target: a clip whose vertices are all one point (here the
/// origin, then moving together) gave the quantised matrices a step of 0 and failed to
/// encode. It encodes, and decodes to its frames.
#[test]
fn a_clip_that_is_one_point_encodes_quantised() {
    for motion in [0.0f32, 0.5] {
        let n = 11;
        let mesh = flatskin::Mesh {
            positions: vec![[0.0; 3]; n],
            triangles: (1..n as u32 - 1).map(|i| [0, i, i + 1]).collect(),
        };
        let positions: Vec<[f32; 3]> = (0..2)
            .flat_map(|p| std::iter::repeat_n([motion * p as f32, 0.0, 0.0], n))
            .collect();
        let cache = flatskin::Cache {
            vertices: n,
            positions: positions.clone(),
            timing: flatskin::Timing::default(),
        };
        let a = flatskin::Animation::new(mesh, cache).unwrap();
        let params = flatskin::FitParams {
            handles: 1,
            ..Default::default()
        };
        let rig = flatskin::fit(&a, &params).unwrap();
        for closed in [true, false] {
            let coding = rate::Coding::Quantised(rate::rung(1, 1, closed));
            let m = rate::encode_and_measure(&rig, &a, &coding, &EncodeOptions::default())
                .unwrap_or_else(|e| panic!("motion {motion}, closed loop {closed}: {e}"));
            let mut d = Decoder::new(Cursor::new(&m.bytes)).unwrap();
            let mut frame = vec![[0f32; 3]; n];
            for p in 0..2 {
                d.next_frame(&mut frame).unwrap();
                for v in &frame {
                    assert!((v[0] - motion * p as f32).abs() < 1e-3, "{v:?}");
                }
            }
        }
    }
}
