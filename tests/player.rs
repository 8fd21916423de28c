//! The player as an engine or a browser uses it: the push API under the caller's limits,
//! wrong buffers as errors, seeking with and without an index, decoders that stay usable,
//! `decode --frames`, the encoder's checking constructors, and mutations that reach every
//! parser (CRCs fixed up, streams re-compressed) with the push and pull decoders agreeing.

use crate::common;

use std::collections::BTreeMap;
use std::io::Cursor;

use common::*;
use flatskin::coded::{QuantisedRig, RestData};
use flatskin::player::coding::matrices::QuantisedMatrices;
use flatskin::player::coding::weights::QuantisedWeights;
use flatskin::player::{DecodeError, Limits, Next, StreamDecoder};
use flatskin::{Decoder, EncodeError, EncodeOptions, Quantisation, Timing, encode, quantise};

/// A quantised file: 12 x 12 grid, 8 handles, K = 4, 30 frames in groups of 8.
fn quantised_file() -> (flatskin::Animation, Vec<u8>) {
    let (a, rig) = synthetic_clip(bumpy_grid(12, 12), 8, 30, 5);
    let q = quantise(
        &rig,
        &a,
        &Quantisation {
            influences: flatskin::Influences::AtMost(4),
            ..Quantisation::default()
        },
    )
    .unwrap();
    let mut bytes = Vec::new();
    let options = EncodeOptions {
        frames_per_group: 8,
        ..Default::default()
    };
    encode(&mut bytes, &q, a.timing(), a.triangles(), &options).unwrap();
    (a, bytes)
}

/// Every frame, and the error that ended decoding.
fn pull(bytes: &[u8]) -> (Vec<[f32; 3]>, Option<String>) {
    let mut d = match Decoder::new(Cursor::new(bytes)) {
        Ok(d) => d,
        Err(e) => return (Vec::new(), Some(e.to_string())),
    };
    let mut frame = vec![[0f32; 3]; d.header().vertices()];
    let mut out = Vec::new();
    loop {
        match d.next_frame(&mut frame) {
            Ok(Some(_)) => out.extend_from_slice(&frame),
            Ok(None) => return (out, None),
            Err(e) => return (out, Some(e.to_string())),
        }
    }
}

/// The same through the push decoder, fed in pieces of the given sizes.
fn push(bytes: &[u8], sizes: &mut dyn FnMut() -> usize) -> (Vec<[f32; 3]>, Option<String>) {
    let mut d = StreamDecoder::default();
    let mut out = Vec::new();
    let mut frame = Vec::new();
    let mut at = 0;
    let drain = |d: &mut StreamDecoder, out: &mut Vec<[f32; 3]>, frame: &mut Vec<[f32; 3]>| {
        let h = d.header()?;
        frame.resize(h.vertices(), [0.0; 3]);
        loop {
            match d.next_frame(frame) {
                Ok(Next::Frame(_)) => out.extend_from_slice(frame),
                Ok(_) => return None,
                Err(e) => return Some(e.to_string()),
            }
        }
    };
    while at < bytes.len() {
        let len = sizes().max(1);
        let piece = &bytes[at..(at + len).min(bytes.len())];
        at += piece.len();
        let pushed = d.push(piece);
        if let Some(e) = drain(&mut d, &mut out, &mut frame) {
            return (out, Some(e));
        }
        if let Err(e) = pushed {
            return (out, Some(e.to_string()));
        }
    }
    let finished = d.finish();
    if let Some(e) = drain(&mut d, &mut out, &mut frame) {
        return (out, Some(e));
    }
    (out, finished.err().map(|e| e.to_string()))
}

#[test]
fn the_push_api_gives_the_pull_apis_frames_from_any_split() {
    let (_, bytes) = quantised_file();
    let (all, err) = pull(&bytes);
    assert!(err.is_none(), "{err:?}");
    let mut rng = Lcg(3);
    for max in [1, 7, 64, 4096, 1 << 20] {
        let mut sizes = || 1 + (rng.next() * max as f32) as usize;
        let (got, err) = push(&bytes, &mut sizes);
        assert!(err.is_none(), "{err:?}");
        assert_eq!(got, all, "pieces up to {max} bytes");
    }
}

#[test]
fn frames_come_out_of_the_push_decoder_as_soon_as_their_group_is_in() {
    let (_, bytes) = quantised_file();
    let groups: Vec<usize> = fsk_chunks(&bytes)
        .iter()
        .filter(|c| &c.0 == b"GRUP")
        .map(|c| c.2.end + 4)
        .collect();
    let mut d = StreamDecoder::default();
    let n = 144;
    let mut frame = vec![[0f32; 3]; n];
    let mut handed = 0;
    for (k, byte) in bytes.iter().enumerate() {
        d.push(std::slice::from_ref(byte)).unwrap();
        while let Next::Frame(p) = d.next_frame(&mut frame).unwrap() {
            // The frame's group ended at or before this byte.
            assert!(
                groups[p / 8] <= k + 1,
                "frame {p} came before its group ended"
            );
            handed += 1;
        }
        // Every group that has ended has been handed out.
        let complete = groups.iter().filter(|&&end| end <= k + 1).count();
        assert_eq!(handed, (complete * 8).min(30), "after byte {k}");
    }
    d.finish().unwrap();
    assert_eq!(d.next_frame(&mut frame).unwrap(), Next::End);
}

#[test]
fn the_callers_limits_refuse_a_file_before_allocating() {
    let (_, bytes) = quantised_file();
    for limits in [
        Limits {
            max_bytes: 10_000,
            ..Limits::default()
        },
        Limits {
            max_vertices: 100,
            ..Limits::default()
        },
        Limits {
            max_handles: 4,
            ..Limits::default()
        },
        Limits {
            max_frames: 29,
            ..Limits::default()
        },
    ] {
        let e = Decoder::with_options(Cursor::new(&bytes), limits.into())
            .err()
            .unwrap();
        assert!(matches!(e, DecodeError::Limit { .. }), "{e:?}");
        let mut s = StreamDecoder::new(limits.into());
        assert!(matches!(s.push(&bytes), Err(DecodeError::Limit { .. })));
        // The error stays.
        assert!(s.push(&[]).is_err() && s.finish().is_err());
    }
    assert!(Decoder::with_options(Cursor::new(&bytes), Limits::default().into()).is_ok());
}

#[test]
fn a_wrong_buffer_is_an_error_and_the_decoder_goes_on() {
    let (a, bytes) = quantised_file();
    let n = a.vertices();
    let mut d = Decoder::new(Cursor::new(&bytes)).unwrap();
    let mut short = vec![[0f32; 3]; n - 1];
    let e = d.next_frame(&mut short).unwrap_err();
    assert!(
        matches!(e, DecodeError::Usage(flatskin::player::UsageError::BufferLength { expected, found, .. }) if expected == n && found == n - 1),
        "{e:?}"
    );
    let mut matrices = vec![[0f32; 12]; 3];
    assert!(matches!(
        d.next_matrices(&mut matrices),
        Err(DecodeError::Usage(
            flatskin::player::UsageError::BufferLength { .. }
        ))
    ));
    let mut frame = vec![[0f32; 3]; n];
    assert_eq!(d.next_frame(&mut frame).unwrap(), Some(0));
    let mut s = StreamDecoder::default();
    s.push(&bytes).unwrap();
    assert!(s.next_frame(&mut short).is_err());
    assert_eq!(s.next_frame(&mut frame).unwrap(), Next::Frame(0));
}

#[test]
fn seek_works_without_an_index_and_a_failed_seek_changes_nothing() {
    let (_, bytes) = quantised_file();
    let (all, _) = pull(&bytes);
    let n = 144;
    // Without indx (FEND then points at nothing: offset 0).
    let no_index = fsk_rebuild(&bytes, &mut |kind, payload| match kind {
        b"indx" => None,
        b"FEND" => Some((*kind, 0u64.to_le_bytes().to_vec())),
        _ => Some((*kind, payload.to_vec())),
    });
    assert_eq!(pull(&no_index), (all.clone(), None));
    // With an index whose offsets are wrong: seeking checks them and scans instead.
    let stale = fsk_rebuild(&bytes, &mut |kind, payload| {
        let mut p = payload.to_vec();
        if kind == b"indx" {
            for e in 0..(p.len() - 4) / 12 {
                p[4 + 12 * e + 4] ^= 0x10;
            }
        }
        Some((*kind, p))
    });
    for file in [&bytes, &no_index, &stale] {
        let mut d = Decoder::new(Cursor::new(file)).unwrap();
        let mut frame = vec![[0f32; 3]; n];
        for p in [29, 3, 16, 15, 0, 8, 24] {
            d.seek(p).unwrap();
            assert_eq!(d.next_frame(&mut frame).unwrap(), Some(p));
            assert_eq!(frame, all[p * n..(p + 1) * n]);
        }
        // A seek past the end fails and leaves the decoder where it was.
        assert!(matches!(
            d.seek(30),
            Err(DecodeError::Usage(flatskin::player::UsageError::Seek {
                frame: 30,
                ..
            }))
        ));
        assert_eq!(d.next_frame(&mut frame).unwrap(), Some(25));
        assert_eq!(frame, all[25 * n..26 * n]);
    }
    // A truncated file without its end still seeks among its complete groups.
    let groups: Vec<usize> = fsk_chunks(&bytes)
        .iter()
        .filter(|c| &c.0 == b"GRUP")
        .map(|c| c.1)
        .collect();
    let cut = &bytes[..groups[3] + 10];
    let mut d = Decoder::new(Cursor::new(cut)).unwrap();
    let mut frame = vec![[0f32; 3]; n];
    d.seek(17).unwrap();
    assert_eq!(d.next_frame(&mut frame).unwrap(), Some(17));
    assert_eq!(frame, all[17 * n..18 * n]);
    assert!(d.seek(25).is_err(), "frame 25 is in the cut group");
    assert_eq!(d.next_frame(&mut frame).unwrap(), Some(18));
}

#[test]
fn a_misordered_group_gives_the_frames_before_it_then_the_error() {
    let (_, bytes) = quantised_file();
    let (all, _) = pull(&bytes);
    let table = fsk_chunks(&bytes);
    let groups: Vec<&([u8; 4], usize, std::ops::Range<usize>)> =
        table.iter().filter(|c| &c.0 == b"GRUP").collect();
    // Swap the second and third groups.
    let (g1, g2) = (groups[1], groups[2]);
    let mut swapped = bytes[..g1.1].to_vec();
    swapped.extend(&bytes[g2.1..g2.2.end + 4]);
    swapped.extend(&bytes[g1.1..g1.2.end + 4]);
    swapped.extend(&bytes[g2.2.end + 4..]);
    for (frames, err) in [pull(&swapped), push(&swapped, &mut || 100)] {
        assert_eq!(frames, all[..8 * 144], "the first group's frames come out");
        let e = err.unwrap();
        assert!(e.contains("group starts at frame 16, expected 8"), "{e}");
    }
}

#[test]
fn decode_frames_seeks_a_half_open_range() {
    let dir = tempfile::tempdir().unwrap();
    let fsk = dir.path().join("fox.fsk");
    flatskin_ok(&[
        "encode",
        s(&corpus("fox-skinned")),
        "-H",
        "6",
        "--iterations",
        "3",
        "--group",
        "16",
        "-o",
        s(&fsk),
    ]);
    let all = dir.path().join("all.pc2");
    flatskin_ok(&["decode", s(&fsk), "-o", s(&all)]);
    let all = flatskin::formats::read_pc2(&all).unwrap();
    let n = 290;
    for (range, from, to) in [
        ("10..20", 10, 20),
        ("..5", 0, 5),
        ("120..", 120, 126),
        ("33..34", 33, 34),
    ] {
        let out = dir.path().join(format!("r{from}.pc2"));
        flatskin_ok(&["decode", s(&fsk), "--frames", range, "-o", s(&out)]);
        let part = flatskin::formats::read_pc2(&out).unwrap();
        assert_eq!(part.frames(), to - from, "{range}");
        assert_eq!(part.positions, all.positions[from * n..to * n], "{range}");
        assert_eq!(
            part.timing.start_frame, from as f32,
            "{range}: the PC2 start frame"
        );
    }
    // Standard input skips to the range without seeking.
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_flatskin"))
        .args([
            "decode",
            "-",
            "--frames",
            "100..103",
            "-o",
            s(&dir.path().join("stdin.pc2")),
        ])
        .stdin(std::fs::File::open(&fsk).unwrap())
        .output()
        .unwrap();
    assert!(
        child.status.success(),
        "{}",
        String::from_utf8_lossy(&child.stderr)
    );
    let part = flatskin::formats::read_pc2(&dir.path().join("stdin.pc2")).unwrap();
    assert_eq!(part.positions, all.positions[100 * n..103 * n]);
    for bad in ["5..5", "7..3", "0..200", "x..4", "4"] {
        let e = flatskin_fails(&[
            "decode",
            s(&fsk),
            "--frames",
            bad,
            "-o",
            s(&dir.path().join("bad.pc2")),
        ]);
        assert!(e.contains("frame") || e.contains("range"), "{bad}: {e}");
    }
}

#[test]
fn quantised_types_refuse_what_a_decoder_would_refuse() {
    // Empty parents (used to panic in the writer).
    let e =
        QuantisedWeights::new(12, 2, vec![1, 1], vec![0, 1], vec![4096, 4096], vec![]).unwrap_err();
    assert!(e.to_string().contains("parents"), "{e}");
    // 25-bit weights, past what f32 holds exactly (20 bits used to write a file the decoder
    // refused; since 1.3, weight coding 2 carries up to 24).
    let e = QuantisedWeights::new(25, 2, vec![1], vec![0], vec![1 << 25], vec![0]).unwrap_err();
    assert!(e.to_string().contains("precision 25"), "{e}");
    assert!(QuantisedWeights::new(24, 2, vec![1], vec![0], vec![1 << 24], vec![0]).is_ok());
    // Weights that do not sum to 2^bits, handles out of order or past h, a later parent.
    assert!(QuantisedWeights::new(4, 2, vec![2], vec![0, 1], vec![8, 7], vec![0]).is_err());
    assert!(QuantisedWeights::new(4, 2, vec![2], vec![1, 0], vec![8, 8], vec![0]).is_err());
    assert!(QuantisedWeights::new(4, 2, vec![1], vec![2], vec![16], vec![0]).is_err());
    assert!(QuantisedWeights::new(4, 2, vec![1, 1], vec![0, 0], vec![16, 16], vec![0, 1]).is_err());
    assert!(QuantisedMatrices::new([0.0, 1.0], vec![[0; 12]]).is_err());
    assert!(QuantisedMatrices::new([1.0, 1.0], vec![[1 << 25; 12]]).is_err());
    // A triangle index past N is refused by the writer (it used to be written).
    let (a, rig) = synthetic_clip(bumpy_grid(4, 4), 2, 3, 1);
    let mut tris = a.triangles().to_vec();
    tris.push([0, 1, 16]);
    let e = encode(
        Vec::new(),
        &rig,
        &Timing::default(),
        &tris,
        &EncodeOptions::default(),
    )
    .unwrap_err();
    assert!(
        matches!(e, EncodeError::Invalid(_)) && e.to_string().contains("16 vertices"),
        "{e}"
    );
    // The parts of a quantised rig must agree.
    let w = QuantisedWeights::new(4, 2, vec![1], vec![0], vec![16], vec![0]).unwrap();
    let m = QuantisedMatrices::new([1.0, 1.0], vec![[0; 12]; 3]).unwrap();
    assert!(
        QuantisedRig::new(RestData::Float(vec![[0.0; 3]]), w, m).is_err(),
        "3 matrices for 2 handles"
    );
}

/// Which part of the decoder refused a file, from its message.
fn parser(e: &str) -> &'static str {
    let has = |words: &[&str]| words.iter().any(|w| e.contains(w));
    if has(&["CRC"]) {
        "crc"
    } else if has(&["prediction order"]) {
        "matrix prediction order"
    } else if has(&["integer stream of"]) {
        "integer stream bounds"
    } else if has(&["zstd", "holds", "bytes expected"]) {
        "zstd frames"
    } else if has(&[
        "weight precision",
        "influences per vertex",
        "influence on a handle",
        "predicted from a later",
        "a weight outside",
        "weights exceed",
        "last weight",
        "no vertex has",
        "a vertex has 0",
    ]) {
        "weights"
    } else if has(&["matrix"]) {
        "matrices"
    } else if has(&["grid", "last vertex"]) {
        "rest grid"
    } else if has(&["triangle"]) {
        "triangles"
    } else if has(&[
        "ends early",
        "shortest form",
        "exceeds 32 bits",
        "longer than 5 bytes",
    ]) {
        "varints"
    } else if has(&["non-finite"]) {
        "f32 values"
    } else if has(&["HEAD", "coding", "exceeds the limit", "timing"]) {
        "header and limits"
    } else if has(&["truncated"]) {
        "truncation"
    } else {
        "chunk order, index, FEND"
    }
}

/// The integer stream of a chunk's payload, if it has one: (offset of its u32 length, raw).
fn stream_of(kind: &[u8; 4], payload: &[u8]) -> Option<(usize, Vec<u8>)> {
    let at = match kind {
        b"tric" => 0,
        b"REST" => 16,
        b"WGHT" => 2,
        b"GRUP" => 17,
        _ => return None,
    };
    let len = u32::from_le_bytes(payload.get(at..at + 4)?.try_into().ok()?) as usize;
    let raw = zstd::bulk::decompress(payload.get(at + 4..)?, len).ok()?;
    Some((at, raw))
}

#[test]
fn mutations_reach_every_parser_and_both_decoders_agree() {
    let (_, quantised) = quantised_file();
    let (lossless, _) = {
        let (a, rig) = synthetic_clip(bumpy_grid(8, 8), 4, 20, 3);
        let mut bytes = Vec::new();
        encode(
            &mut bytes,
            &rig,
            a.timing(),
            a.triangles(),
            &EncodeOptions {
                frames_per_group: 4,
                ..Default::default()
            },
        )
        .unwrap();
        (bytes, a)
    };
    let mut rng = Lcg(17);
    let mut pick = |n: usize| ((rng.next() as f64) * n as f64) as usize % n.max(1);
    let mut reached: BTreeMap<(&str, &str), usize> = BTreeMap::new();
    let rounds = 3000;
    for round in 0..rounds {
        let file = if round % 4 == 3 {
            &lossless
        } else {
            &quantised
        };
        let table = fsk_chunks(file);
        let (kind, _, _) = table[pick(table.len())];
        let how = match round % 3 {
            0 => "payload bytes",
            1 => "stream values",
            _ => "fixed fields",
        };
        let mutated = fsk_rebuild(file, &mut |k, payload| {
            let mut p = payload.to_vec();
            if *k != kind || p.is_empty() {
                return Some((*k, p));
            }
            match how {
                "payload bytes" => {
                    for _ in 0..1 + pick(3) {
                        let at = pick(p.len());
                        p[at] ^= 1 << pick(8);
                    }
                }
                "stream values" => {
                    if let Some((at, mut raw)) = stream_of(k, &p) {
                        if !raw.is_empty() {
                            match pick(3) {
                                0 => {
                                    let i = pick(raw.len());
                                    raw[i] ^= 1 << pick(8);
                                }
                                1 => {
                                    let i = pick(raw.len());
                                    raw.remove(i);
                                }
                                _ => {
                                    let i = pick(raw.len());
                                    raw.insert(i, pick(256) as u8);
                                }
                            }
                        }
                        p.truncate(at);
                        p.extend((raw.len() as u32).to_le_bytes());
                        p.extend(zstd::bulk::compress(&raw, 3).unwrap());
                    }
                }
                _ => {
                    // The fields before any compressed part.
                    let fixed = match k {
                        b"HEAD" => p.len(),
                        b"REST" | b"GRUP" if p.len() > 17 => {
                            if k == b"REST" {
                                16
                            } else {
                                17
                            }
                        }
                        b"WGHT" => 2,
                        b"indx" | b"FEND" => p.len(),
                        _ => 0,
                    };
                    if fixed > 0 {
                        let at = pick(fixed);
                        p[at] = match pick(3) {
                            0 => p[at] ^ (1 << pick(8)),
                            1 => p[at].wrapping_add(1),
                            _ => pick(256) as u8,
                        };
                    }
                }
            }
            Some((*k, p))
        });
        let a = pull(&mutated);
        let mut sizes = || 1 + pick(300);
        let b = push(&mutated, &mut sizes);
        let bits = |v: &[[f32; 3]]| {
            v.iter()
                .flatten()
                .map(|x| x.to_bits())
                .collect::<Vec<u32>>()
        };
        if bits(&a.0) != bits(&b.0) {
            std::fs::write("/tmp/mismatch.fsk", &mutated).unwrap();
            panic!(
                "round {round} ({how} in {}): pull {} values, {:?}; push {} values, {:?}",
                String::from_utf8_lossy(&kind),
                a.0.len(),
                a.1,
                b.0.len(),
                b.1
            );
        }
        match (&a.1, &b.1) {
            (None, None) => *reached.entry((how, "decodes")).or_default() += 1,
            (Some(x), Some(y)) => {
                assert_eq!(parser(x), parser(y), "round {round}: {x} / {y}");
                *reached.entry((how, parser(x))).or_default() += 1;
            }
            _ => panic!("round {round}: pull {:?}, push {:?}", a.1, b.1),
        }
    }
    eprintln!("{rounds} mutations (CRCs fixed up; streams re-compressed), outcome by mutation:");
    for ((how, what), count) in &reached {
        eprintln!("  {how:14} {what:26} {count}");
    }
    let total = |what: &str| {
        reached
            .iter()
            .filter(|(k, _)| k.1 == what)
            .map(|(_, c)| c)
            .sum::<usize>()
    };
    for what in [
        "zstd frames",
        "varints",
        "weights",
        "matrix prediction order",
        "matrices",
        "rest grid",
        "triangles",
        "header and limits",
        "chunk order, index, FEND",
        "integer stream bounds",
    ] {
        assert!(
            total(what) > 0,
            "no mutation reached the {what} checks: {reached:?}"
        );
    }
    assert_eq!(total("crc"), 0, "every CRC was fixed up");
}
