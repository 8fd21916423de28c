//! The position layer (format-spec.md section 4.2) end to end: files written by the encoder,
//! decoded by the player, against positions computed here from the input and the grid; the
//! chunk-order rules; truncation and seeking; `--max-error` and rate control over the whole
//! curve.

use crate::common;

use std::io::Cursor;

use common::{
    Lcg, bumpy_grid, corpus, decode_all, flatskin_ok, fsk_chunks, fsk_rebuild, s, synthetic_clip,
};
use flatskin::coded::QuantisedRig;
use flatskin::container;
use flatskin::player::coding::positions::{Anchor, Grid, Traversal};
use flatskin::positions::{self as layer, PositionLayer};
use flatskin::rate::{self, Layout, Target};
use flatskin::{Animation, EncodeOptions, Quantisation, StreamDecoder, quantise};

/// A 12 x 10 bumpy grid moved by a 5-handle rig over 20 frames, with its last 8 frames a
/// repeat of frames 2..10 (a cyclic motion).
fn clip() -> Animation {
    let (a, _) = synthetic_clip(bumpy_grid(12, 10), 5, 20, 11);
    let n = a.vertices();
    let mut cache = a.to_cache();
    cache.positions.copy_within(2 * n..10 * n, 12 * n);
    Animation::new(a.mesh(), cache).unwrap()
}

/// The grid a test expects: origin at every frame's per-axis minimum, as f32, and the step.
fn expected_grid(a: &Animation, step: f64) -> ([f32; 3], f32) {
    let mut o = [f32::INFINITY; 3];
    for x in a.positions() {
        for k in 0..3 {
            o[k] = o[k].min(x[k]);
        }
    }
    (o, step as f32)
}

/// Every frame as a decoder must give it: `o + s * round((x - o) / s)`, computed in f64 for
/// the rounding and f32 (product, then sum) for the reconstruction.
fn expected_positions(a: &Animation, step: f64) -> Vec<[f32; 3]> {
    let (o, s) = expected_grid(a, step);
    a.positions()
        .iter()
        .map(|x| {
            std::array::from_fn(|k| {
                let q = ((x[k] as f64 - o[k] as f64) / s as f64).round() as f32;
                let product = s * q;
                o[k] + product
            })
        })
        .collect()
}

fn options(group: usize) -> EncodeOptions {
    EncodeOptions {
        position_frames_per_group: group,
        ..EncodeOptions::default()
    }
}

#[test]
fn positions_alone_decode_to_their_grid_points() {
    let a = clip();
    let step = 2e-4;
    for group in [1, 7, 64] {
        let m = rate::encode_positions(&a, step, None, &options(group)).unwrap();
        let (frames, end) = decode_all(&m.bytes);
        end.unwrap();
        let expected = expected_positions(&a, step);
        assert_eq!(frames.len(), expected.len());
        assert!(
            frames
                .iter()
                .zip(&expected)
                .all(|(x, y)| x.map(f32::to_bits) == y.map(f32::to_bits)),
            "groups of {group}: the decoded frames are not the grid points"
        );
        // Half a step per axis at most.
        let worst = frames
            .iter()
            .zip(a.positions())
            .flat_map(|(x, y)| (0..3).map(move |k| (x[k] - y[k]).abs()))
            .fold(0f32, f32::max);
        assert!(worst <= 0.5 * step as f32 * 1.001, "{worst}");
    }
}

#[test]
fn a_repeated_motion_costs_little_within_a_group() {
    let a = clip();
    let n = a.vertices();
    let step = 1e-4;
    let grid = layer::grid_for(&a, step).unwrap();
    let points = layer::quantise_frames(&a, &grid);
    let t = Traversal::new(n, a.triangles());
    let anchors = layer::choose_anchors(&points, n, 64, &t, None);
    // Frames 12..20 repeat frames 2..10: each is predicted from its twin, 10 frames back.
    assert!(
        anchors[12..20].iter().all(|&x| x == Anchor::Frame(10)),
        "{anchors:?}"
    );
    let whole = rate::encode_positions(&a, step, None, &options(64)).unwrap();
    let mut cache = a.to_cache();
    cache.positions.truncate(12 * n);
    let head = Animation::new(a.mesh(), cache).unwrap();
    let first = rate::encode_positions(&head, step, None, &options(64)).unwrap();
    // The 8 repeated frames add under a fifth of a bit per coordinate.
    let extra = whole.bytes.len() as f64 - first.bytes.len() as f64;
    assert!(extra * 8.0 < 0.2 * (8 * n * 3) as f64, "{extra} bytes");
}

/// A rig with a position layer whose anchors are set by hand: every mode, rig ones included.
#[test]
fn every_anchor_decodes_on_a_rig() {
    let (a, rig) = synthetic_clip(bumpy_grid(9, 8), 4, 10, 3);
    let n = a.vertices();
    let q = quantise(
        &rig,
        &a,
        &Quantisation {
            weight_bits: 8,
            matrix_bits: 9,
            rest_bits: 10,
            ..Quantisation::default()
        },
    )
    .unwrap();
    let step = 3e-4;
    let grid = layer::grid_for(&a, step).unwrap();
    let points = layer::quantise_frames(&a, &grid);
    let anchors = vec![
        Anchor::Rig,
        Anchor::RigMotion,
        Anchor::Linear,
        Anchor::Frame(2),
        Anchor::None,
        // A second group of 5.
        Anchor::None,
        Anchor::Frame(1),
        Anchor::Rig,
        Anchor::RigMotion,
        Anchor::Linear,
    ];
    let l = PositionLayer::new(grid, n, points, anchors, 5).unwrap();
    let mut bytes = Vec::new();
    container::encode_layered(
        &mut bytes,
        &q,
        Some(&l),
        a.timing(),
        a.triangles(),
        &EncodeOptions::default(),
    )
    .unwrap();
    let (frames, end) = decode_all(&bytes);
    end.unwrap();
    assert_eq!(frames, expected_positions(&a, step));
    // The rig is still there for a GPU player, as the rig-only file has it.
    let mut d = StreamDecoder::default();
    d.push(&bytes).unwrap();
    assert!(d.has_position_layer());
    assert_eq!(d.rest().map(|r| r.len()), Some(n));
    // A layer that does not fit the rig is refused.
    let short = PositionLayer::new(
        grid,
        n,
        l.points()[..5 * n].to_vec(),
        l.anchors()[..5].to_vec(),
        5,
    )
    .unwrap();
    let e = container::encode_layered(
        Vec::new(),
        &q,
        Some(&short),
        a.timing(),
        a.triangles(),
        &EncodeOptions::default(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("5 frames"), "{e}");
    // Anchors that read frames the group does not have are refused on construction.
    assert!(PositionLayer::new(grid, n, l.points().to_vec(), vec![Anchor::Linear; 10], 5).is_err());
}

fn layered_file() -> (Animation, Vec<u8>, f64) {
    let a = clip();
    let step = 2e-4;
    let m = rate::encode_positions(&a, step, None, &options(8)).unwrap();
    (a, m.bytes, step)
}

#[test]
fn chunk_order_rules_of_the_layer() {
    let (_, file, _) = layered_file();
    let fails = |bytes: &[u8], what: &str| {
        let (_, end) = decode_all(bytes);
        let e = end.unwrap_err();
        assert!(e.contains(what), "expected {what:?} in {e:?}");
    };
    // A GRUP without its PGRP.
    let mut dropped = false;
    let no_pgrp = fsk_rebuild(&file, &mut |k, p| {
        if k == b"PGRP" && !dropped {
            dropped = true;
            None
        } else {
            Some((*k, p.to_vec()))
        }
    });
    fails(&no_pgrp, "must be followed by its PGRP");
    // PGRP without PGRD.
    let no_pgrd = fsk_rebuild(&file, &mut |k, p| (k != b"PGRD").then(|| (*k, p.to_vec())));
    fails(&no_pgrd, "PGRP in a file without PGRD");
    // An ancillary chunk between a GRUP and its PGRP.
    let mut with_note = file[..12].to_vec();
    for (k, _, r) in fsk_chunks(&file) {
        with_note.extend(common::fsk_chunk(&k, &file[r]));
        if &k == b"GRUP" {
            with_note.extend(common::fsk_chunk(b"note", b"hello"));
        }
    }
    fails(&with_note, "must be followed by its PGRP");
    // PGRD after REST.
    let chunks = fsk_chunks(&file);
    let pgrd = chunks.iter().find(|c| &c.0 == b"PGRD").unwrap().2.clone();
    let mut late_pgrd = Vec::new();
    for (k, _, r) in &chunks {
        if k == b"PGRD" {
            continue;
        }
        late_pgrd.extend(common::fsk_chunk(k, &file[r.clone()]));
        if k == b"REST" {
            late_pgrd.extend(common::fsk_chunk(b"PGRD", &file[pgrd.clone()]));
        }
    }
    let mut late_file = file[..12].to_vec();
    late_file.extend(late_pgrd);
    fails(&late_file, "PGRD must come before REST and WGHT");
    // A layer in a file marked 1.1.
    let mut old = file.clone();
    old[10..12].copy_from_slice(&1u16.to_le_bytes());
    fails(&old, "marked 1.1");
    // An unknown position coding; coding 3 (1.6) in this 1.3 file; coding 3's segments.
    let coding = |payload: Vec<u8>, minor: u16| {
        let mut f = fsk_rebuild(&file, &mut |k, p| {
            Some((
                *k,
                if k == b"PGRD" {
                    payload.clone()
                } else {
                    p.to_vec()
                },
            ))
        });
        f[10..12].copy_from_slice(&minor.to_le_bytes());
        f
    };
    fails(&coding(vec![7], 3), "unknown position coding 7");
    fails(
        &coding(vec![3, 2], 3),
        "position coding 3 in a version 1.3 file",
    );
    fails(
        &coding(vec![5, 2], 6),
        "position coding 5 in a version 1.6 file",
    );
    fails(&coding(vec![6], 7), "position coding 6 has 2");
    fails(&coding(vec![5, 65], 7), "65 segments");
    fails(&coding(vec![3], 6), "position coding 3 has 2");
    fails(&coding(vec![1, 1], 6), "position codings 1 and 2 have 1");
    fails(&coding(vec![4, 0], 6), "0 segments");
    fails(&coding(vec![3, 65], 6), "65 segments");
    // A range-coded stream read as coding 3 is refused, never a panic.
    let (_, end) = decode_all(&coding(vec![3, 1], 6));
    assert!(end.unwrap_err().contains("PGRP"));
    // A grid file relabelled as position coding 2 (float32): its grids are refused.
    let relabelled = fsk_rebuild(&file, &mut |k, p| {
        Some((*k, if k == b"PGRD" { vec![2] } else { p.to_vec() }))
    });
    fails(&relabelled, "needs grid origin 0, 0, 0 and step 1");
    // A PGRP of other frames than its GRUP's.
    let shifted = fsk_rebuild(&file, &mut |k, p| {
        let mut p = p.to_vec();
        if k == b"PGRP" {
            p[4] = p[4].wrapping_sub(1);
        }
        Some((*k, p))
    });
    fails(&shifted, "but its GRUP holds");
}

#[test]
fn a_cut_inside_a_pgrp_gives_the_groups_before_it() {
    let (a, file, step) = layered_file();
    let n = a.vertices();
    let second = fsk_chunks(&file)
        .into_iter()
        .filter(|c| &c.0 == b"PGRP")
        .nth(1)
        .unwrap();
    let (frames, end) = decode_all(&file[..second.1 + 30]);
    assert!(end.unwrap_err().contains("truncated"));
    assert_eq!(frames.len() / n, 8, "frames decoded before the cut");
    assert_eq!(frames, expected_positions(&a, step)[..8 * n]);
    // A corrupt residual stream (its last byte changed, CRC recomputed) is an error naming
    // the chunk, after the groups before it.
    let mut k = 0;
    let corrupt = fsk_rebuild(&file, &mut |kind, p| {
        let mut p = p.to_vec();
        if kind == b"PGRP" {
            k += 1;
            if k == 2 {
                p.push(0x55);
            }
        }
        Some((*kind, p))
    });
    let (frames, end) = decode_all(&corrupt);
    let e = end.unwrap_err();
    assert!(
        e.contains("PGRP") && e.contains("after the last residual"),
        "{e}"
    );
    assert_eq!(frames.len(), 8 * n);
}

#[test]
fn seeking_in_a_layered_file_gives_the_sequential_frames() {
    let (a, file, step) = layered_file();
    let n = a.vertices();
    let expected = expected_positions(&a, step);
    let mut d = flatskin::Decoder::new(Cursor::new(&file[..])).unwrap();
    let mut frame = vec![[0f32; 3]; n];
    for target in [13usize, 3, 19, 8] {
        d.seek(target).unwrap();
        assert_eq!(d.next_frame(&mut frame).unwrap(), Some(target));
        assert_eq!(frame, expected[target * n..(target + 1) * n]);
    }
}

/// Position coding 2: the input's float32 bits come back exactly, odd values included, alone
/// and on a rig, and rate control at E_RMS 0 chooses it.
#[test]
fn lossless_positions_give_back_every_bit() {
    let a = clip();
    let n = a.vertices();
    let mut cache = a.to_cache();
    cache.positions[2 * n + 3][0] = -0.0;
    cache.positions[3 * n + 4][1] = 1e-41;
    cache.positions[5 * n + 6][2] = -2.5e6;
    cache.positions[7 * n + 8][0] = f32::MAX;
    let a = Animation::new(a.mesh(), cache).unwrap();
    let same = |frames: &[[f32; 3]]| {
        frames.len() == a.positions().len()
            && frames
                .iter()
                .zip(a.positions())
                .all(|(x, y)| x.map(f32::to_bits) == y.map(f32::to_bits))
    };
    for group in [1, 5, 64] {
        let m = rate::encode_positions(&a, 0.0, None, &options(group)).unwrap();
        let (frames, end) = decode_all(&m.bytes);
        end.unwrap();
        assert!(same(&frames), "groups of {group}");
    }
    let (b, rig) = synthetic_clip(bumpy_grid(9, 8), 4, 10, 3);
    let q = flatskin::quantise(&rig, &b, &flatskin::Quantisation::default()).unwrap();
    let m = rate::encode_positions(&b, 0.0, Some((&q).into()), &options(4)).unwrap();
    let (frames, end) = decode_all(&m.bytes);
    end.unwrap();
    assert!(
        frames
            .iter()
            .zip(b.positions())
            .all(|(x, y)| x.map(f32::to_bits) == y.map(f32::to_bits))
    );
    let c = rate::control(
        &a,
        Target::Erms(0.0),
        &[4],
        &flatskin::FitParams::default(),
        &EncodeOptions::default(),
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(c.layout, Layout::Positions { step: 0.0 });
    assert!(same(&decode_all(&c.measured.bytes).0));
    // Smaller than the raw float32 frames, header and triangles included.
    assert!(
        c.measured.bytes.len() < 12 * a.positions().len(),
        "{} bytes",
        c.measured.bytes.len()
    );
}

#[test]
fn max_error_holds_by_construction() {
    let a = clip();
    let d = a.rest_bounds().diagonal();
    for percent in [0.5, 0.01, 0.0007] {
        let c = rate::max_error(&a, percent, None, &EncodeOptions::default(), &mut |_| {}).unwrap();
        let (frames, end) = decode_all(&c.measured.bytes);
        end.unwrap();
        let worst = frames
            .iter()
            .zip(a.positions())
            .map(|(x, y)| {
                (0..3)
                    .map(|k| (x[k] as f64 - y[k] as f64).powi(2))
                    .sum::<f64>()
                    .sqrt()
            })
            .fold(0.0, f64::max);
        assert!(worst <= percent / 100.0 * d, "{percent} %: {worst} of {d}");
        // Not needlessly fine: the worst error is more than half the bound.
        assert!(worst > 0.5 * percent / 100.0 * d, "{percent} %: {worst}");
    }
}

#[test]
fn rate_control_reaches_low_errors_with_positions() {
    let a = clip();
    let params = flatskin::FitParams::default();
    for e in [0.05, 0.002] {
        let c = rate::control(
            &a,
            Target::Erms(e),
            &[4],
            &params,
            &EncodeOptions::default(),
            &mut |_| {},
        )
        .unwrap();
        assert!(
            c.measured.errors.erms <= e,
            "{e}: {}",
            c.measured.errors.erms
        );
        assert!(
            matches!(c.layout, Layout::Positions { .. }),
            "{:?}",
            c.layout
        );
        // The error is independent: recompute it from the decoded frames.
        let (frames, _) = decode_all(&c.measured.bytes);
        let r = flatskin::compare(&a, &frames).unwrap();
        assert!(r.erms <= e);
    }
    // A rate target: the lowest error within it, found with positions here too.
    let c = rate::control(
        &a,
        Target::Bpfv(12.0),
        &[4],
        &params,
        &EncodeOptions::default(),
        &mut |_| {},
    )
    .unwrap();
    assert!(
        c.measured.bpfv <= 12.0 && c.measured.bpfv > 10.0,
        "{}",
        c.measured.bpfv
    );
}

#[test]
fn a_one_handle_rig_for_positions_is_valid() {
    let g = Grid::new([1.0, 2.0, 3.0], 0.5).unwrap();
    let r = QuantisedRig::for_positions(10, 3, &g).unwrap();
    assert_eq!((r.vertices(), r.frames(), r.handles()), (10, 3, 1));
    let _ = Lcg(1);
}

#[test]
fn cli_max_error_and_info() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("cloth.fsk");
    let report: serde_json::Value = serde_json::from_str(
        flatskin_ok(&[
            "encode",
            s(&corpus("cloth-drape")),
            "-o",
            s(&out),
            "--max-error",
            "0.05",
            "--json",
        ])
        .trim(),
    )
    .unwrap();
    assert!(report["max_err_pct_diag"].as_f64().unwrap() <= 0.05);
    assert_eq!(report["coding"], "positions");
    let info = flatskin_ok(&["info", s(&out)]);
    assert!(
        info.contains("a position layer") && info.contains("PGRP"),
        "{info}"
    );
    // Decoding to PC2 gives the frames within the bound (eval measures independently).
    let pc2 = dir.path().join("cloth.pc2");
    flatskin_ok(&["decode", s(&out), "-o", s(&pc2)]);
    let e: serde_json::Value = serde_json::from_str(
        flatskin_ok(&["eval", s(&corpus("cloth-drape")), s(&pc2), "--json"]).trim(),
    )
    .unwrap();
    assert!(e["max_err_pct_diag"].as_f64().unwrap() <= 0.05, "{e}");
}

fn segmented(group: usize, segments: Option<usize>) -> EncodeOptions {
    segmented_as(container::PositionCoding::Segmented, group, segments)
}

fn segmented_as(
    coding: container::PositionCoding,
    group: usize,
    segments: Option<usize>,
) -> EncodeOptions {
    EncodeOptions {
        position_frames_per_group: group,
        position_coding: coding,
        position_segments: segments,
        ..EncodeOptions::default()
    }
}

/// Position codings 3 and 4 (section 4.2.1, a 1.6 file) and 5 and 6 (section 4.2.2, 1.7):
/// the same grid points as codings 1 and 2 in any number of segments and groups, in a file
/// whose `PGRD` names the coding and the segments; alone, on a rig with every anchor, and
/// lossless.
#[test]
fn segmented_layers_decode_to_their_grid_points() {
    let a = clip();
    let step = 2e-4;
    let expected = expected_positions(&a, step);
    let cases = [(1, Some(1)), (7, Some(3)), (64, Some(17)), (8, None)];
    for (coding, minor, code) in [
        (container::PositionCoding::Segmented16, 6, 3),
        (container::PositionCoding::Segmented, 7, 5),
    ]
    .into_iter()
    .flat_map(|c| cases.into_iter().map(move |g| (c, g)))
    .map(|((c, minor, code), g)| ((c, g), minor, code))
    {
        let (coding, (group, segments)) = coding;
        let segmented = segmented_as(coding, group, segments);
        let m = rate::encode_positions(&a, step, None, &segmented).unwrap();
        assert_eq!(m.bytes[10..12], [minor, 0], "the file is 1.{minor}");
        let pgrd = fsk_chunks(&m.bytes)
            .into_iter()
            .find(|c| &c.0 == b"PGRD")
            .unwrap();
        let payload = &m.bytes[pgrd.2.clone()];
        assert_eq!(payload, [code, segments.unwrap_or(1) as u8]);
        let (frames, end) = decode_all(&m.bytes);
        end.unwrap();
        assert!(
            frames
                .iter()
                .zip(&expected)
                .all(|(x, y)| x.map(f32::to_bits) == y.map(f32::to_bits))
                && frames.len() == expected.len(),
            "coding {code}, groups of {group}, {segments:?} segments"
        );
        // The range-coded file of the same grid decodes to the same frames.
        let r = rate::encode_positions(&a, step, None, &options(group)).unwrap();
        assert_eq!(r.bytes[10..12], [3, 0], "without it, the file stays 1.3");
        assert_eq!(decode_all(&r.bytes).0, frames);
    }
    // Lossless (codings 4 and 6): the input's bits.
    for coding in [
        container::PositionCoding::Segmented16,
        container::PositionCoding::Segmented,
    ] {
        let lossless = segmented_as(coding, 5, Some(4));
        let m = rate::encode_positions(&a, 0.0, None, &lossless).unwrap();
        let (frames, end) = decode_all(&m.bytes);
        end.unwrap();
        assert!(
            frames
                .iter()
                .zip(a.positions())
                .all(|(x, y)| x.map(f32::to_bits) == y.map(f32::to_bits)),
            "{coding:?}"
        );
    }
    // More segments than vertices, or than the format's 64, are refused.
    for s in [0, 65, a.vertices() + 1] {
        let e = rate::encode_positions(&a, step, None, &segmented(8, Some(s))).unwrap_err();
        assert!(e.to_string().contains("segments"), "{e}");
    }
}

#[test]
fn segmented_anchors_read_the_rig() {
    let (a, rig) = synthetic_clip(bumpy_grid(9, 8), 4, 10, 3);
    let q = quantise(&rig, &a, &Quantisation::default()).unwrap();
    let step = 3e-4;
    let m = rate::encode_positions(&a, step, Some((&q).into()), &segmented(5, Some(4))).unwrap();
    let (frames, end) = decode_all(&m.bytes);
    end.unwrap();
    assert_eq!(frames, expected_positions(&a, step));
    // With the rig in the file, anchors follow it: some frames use them.
    let pgrp = fsk_chunks(&m.bytes)
        .into_iter()
        .filter(|c| &c.0 == b"PGRP")
        .collect::<Vec<_>>();
    let modes: Vec<u8> = pgrp
        .iter()
        .flat_map(|c| {
            let p = &m.bytes[c.2.clone()];
            let count = u32::from_le_bytes(p[4..8].try_into().unwrap()) as usize;
            (0..count).map(move |k| p[24 + 2 * k]).collect::<Vec<_>>()
        })
        .collect();
    assert!(modes.iter().any(|&m| m == 3 || m == 4), "{modes:?}");
}

#[test]
fn a_cut_inside_a_segmented_pgrp_gives_the_groups_before_it() {
    let a = clip();
    let n = a.vertices();
    let step = 2e-4;
    let file = rate::encode_positions(&a, step, None, &segmented(8, Some(3)))
        .unwrap()
        .bytes;
    let second = fsk_chunks(&file)
        .into_iter()
        .filter(|c| &c.0 == b"PGRP")
        .nth(1)
        .unwrap();
    for cut in [20, 300, second.2.len() / 2] {
        let (frames, end) = decode_all(&file[..second.1 + cut]);
        assert!(end.unwrap_err().contains("truncated"));
        assert_eq!(
            frames,
            expected_positions(&a, step)[..8 * n],
            "cut at {cut}"
        );
    }
    // Any single changed byte of a segment's streams (CRC recomputed) is an error or the same
    // count of frames, never a panic; a byte appended is an error naming what is left over.
    let mut k = 0;
    let padded = fsk_rebuild(&file, &mut |kind, p| {
        let mut p = p.to_vec();
        if kind == b"PGRP" {
            k += 1;
            if k == 2 {
                p.push(0x55);
            }
        }
        Some((*kind, p))
    });
    let (frames, end) = decode_all(&padded);
    let e = end.unwrap_err();
    assert!(
        e.contains("PGRP") && e.contains("after the last segment"),
        "{e}"
    );
    assert_eq!(frames.len(), 8 * n);
    let mut rng = Lcg(7);
    for _ in 0..200 {
        let at = (rng.next() * second.2.len() as f32) as usize;
        let bit = (rng.next() * 8.0) as u32;
        let mut k = 0;
        let flipped = fsk_rebuild(&file, &mut |kind, p| {
            let mut p = p.to_vec();
            if kind == b"PGRP" {
                k += 1;
                if k == 2 {
                    p[at] ^= 1 << bit;
                }
            }
            Some((*kind, p))
        });
        let (frames, _) = decode_all(&flipped);
        assert!(frames.len() >= 8 * n && frames.len() <= a.positions().len());
    }
}
