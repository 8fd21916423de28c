//! The .fsk container and the streaming decoder: exact round trips, streaming, truncation,
//! corruption, limits, and thousands of mutated files without a panic.

use crate::common;

use std::cell::Cell;
use std::io::{Cursor, Read};
use std::rc::Rc;

use common::*;
use flatskin::DecodeError as ContainerError;
use flatskin::player::{chunk, header};
use flatskin::skinning::Affine;
use flatskin::{Decoder, EncodeOptions, Rig, Timing, encode};

fn small_rig() -> (Rig, Vec<[u32; 3]>) {
    let (a, rig) = synthetic_clip(bumpy_grid(10, 10), 4, 40, 21);
    (rig, a.triangles().to_vec())
}

fn encoded(rig: &Rig, triangles: &[[u32; 3]], group: usize) -> Vec<u8> {
    let mut out = Vec::new();
    let options = EncodeOptions {
        frames_per_group: group,
        ..Default::default()
    };
    let n = encode(&mut out, rig, &Timing::default(), triangles, &options).unwrap();
    assert_eq!(n as usize, out.len());
    out
}

/// Decodes every frame; returns the frames and the error that stopped decoding, if any.
fn decode_all(bytes: &[u8]) -> (Vec<Vec<[f32; 3]>>, Option<ContainerError>) {
    let mut d = match Decoder::new(Cursor::new(bytes)) {
        Ok(d) => d,
        Err(e) => return (Vec::new(), Some(e)),
    };
    let mut frames = Vec::new();
    let mut buf = vec![[0f32; 3]; d.header().vertices()];
    loop {
        match d.next_frame(&mut buf) {
            Ok(Some(_)) => frames.push(buf.clone()),
            Ok(None) => return (frames, None),
            Err(e) => return (frames, Some(e)),
        }
    }
}

/// Offsets of the chunks, from a plain chunk walk: (type, start, end).
fn chunk_table(bytes: &[u8]) -> Vec<(String, u64, u64)> {
    let mut r = Cursor::new(&bytes[12..]);
    let mut offset = 12;
    let mut out = Vec::new();
    loop {
        let c = chunk::read_chunk(&mut r, &mut offset, header::MAX_CHUNK).unwrap();
        out.push((c.name(), c.offset(), offset));
        if c.kind() == chunk::FEND {
            return out;
        }
    }
}

#[test]
fn round_trip_is_bit_exact_with_the_encoders_skinning() {
    let (rig, tris) = small_rig();
    let bytes = encoded(&rig, &tris, 8);
    let mut d = Decoder::new(Cursor::new(&bytes)).unwrap();
    assert_eq!(d.header().frames(), 40);
    assert!(matches!(d.weights(), flatskin::skinning::Weights::Dense(w) if w == rig.weights()));
    assert_eq!(d.rest(), rig.rest());
    assert_eq!(d.triangles().unwrap(), &tris[..]);
    let mut expect = vec![[0f32; 3]; rig.vertices()];
    let mut got = vec![[0f32; 3]; rig.vertices()];
    let mut matrices = vec![[0f32; 12]; rig.handles()];
    for p in 0..rig.frames() {
        rig.skin_frame(p, &mut expect);
        assert_eq!(d.next_frame(&mut got).unwrap(), Some(p));
        assert_eq!(got, expect, "frame {p} differs");
    }
    assert_eq!(d.next_frame(&mut got).unwrap(), None);
    // next_matrices gives the stored matrices exactly.
    let mut d = Decoder::new(Cursor::new(&bytes)).unwrap();
    for p in 0..rig.frames() {
        assert_eq!(d.next_matrices(&mut matrices).unwrap(), Some(p));
        assert_eq!(&matrices[..], rig.frame_transforms(p));
    }
}

#[test]
fn decodes_the_same_on_any_thread_count() {
    let (rig, tris) = small_rig();
    let bytes = encoded(&rig, &tris, 8);
    let run = |threads| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| decode_all(&bytes).0)
    };
    assert_eq!(run(1), run(2));
}

/// A reader that hands out at most `step` bytes per call and counts what it gave.
struct Trickle {
    data: Vec<u8>,
    pos: usize,
    step: usize,
    given: Rc<Cell<usize>>,
}

impl Read for Trickle {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let k = buf.len().min(self.step).min(self.data.len() - self.pos);
        buf[..k].copy_from_slice(&self.data[self.pos..self.pos + k]);
        self.pos += k;
        self.given.set(self.pos);
        Ok(k)
    }
}

#[test]
fn frames_come_out_before_the_next_group_is_read() {
    let (rig, tris) = small_rig();
    let bytes = encoded(&rig, &tris, 8);
    let groups: Vec<u64> = chunk_table(&bytes)
        .iter()
        .filter(|c| c.0 == "GRUP")
        .map(|c| c.2)
        .collect();
    assert_eq!(groups.len(), 5);
    let given = Rc::new(Cell::new(0));
    let reader = Trickle {
        data: bytes.clone(),
        pos: 0,
        step: 7,
        given: given.clone(),
    };
    let mut d = Decoder::new(reader).unwrap();
    // The static chunks are in hand before any group is read.
    assert!(
        (given.get() as u64)
            < chunk_table(&bytes)
                .iter()
                .find(|c| c.0 == "GRUP")
                .unwrap()
                .2
    );
    let mut buf = vec![[0f32; 3]; rig.vertices()];
    while let Some(p) = d.next_frame(&mut buf).unwrap() {
        let end_of_its_group = groups[p / 8];
        assert!(
            given.get() as u64 <= end_of_its_group,
            "frame {p} needed {} bytes, its group ends at {end_of_its_group}",
            given.get()
        );
    }
}

#[test]
fn truncated_files_give_every_complete_group_then_the_offset() {
    let (rig, tris) = small_rig();
    let bytes = encoded(&rig, &tris, 8);
    let groups: Vec<u64> = chunk_table(&bytes)
        .iter()
        .filter(|c| c.0 == "GRUP")
        .map(|c| c.2)
        .collect();
    for cut in [
        groups[0] as usize - 1,
        groups[0] as usize + 3,
        groups[2] as usize,
        bytes.len() - 1,
    ] {
        let (frames, err) = decode_all(&bytes[..cut]);
        let complete = groups.iter().filter(|&&end| end as usize <= cut).count() * 8;
        assert_eq!(frames.len(), complete.min(40), "cut at {cut}");
        match err {
            Some(ContainerError::Truncated { offset, .. }) => assert_eq!(offset as usize, cut),
            other => panic!("cut at {cut}: expected truncation, got {other:?}"),
        }
    }
}

#[test]
fn flipped_bits_are_crc_errors_naming_the_chunk() {
    let (rig, tris) = small_rig();
    let bytes = encoded(&rig, &tris, 8);
    let table = chunk_table(&bytes);
    let (_, start, _) = table.iter().find(|c| c.0 == "GRUP").unwrap();
    let mut bad = bytes.clone();
    bad[*start as usize + 20] ^= 0x10;
    let (frames, err) = decode_all(&bad);
    assert!(frames.is_empty());
    let e = err.expect("an error");
    assert!(
        matches!(&e, ContainerError::Crc { chunk, offset } if chunk == "GRUP" && offset == start),
        "{e:?}"
    );
    assert!(e.to_string().contains("GRUP"));
}

fn file_with_head(head: &[u8]) -> Vec<u8> {
    let mut b = header::SIGNATURE.to_vec();
    b.extend(1u16.to_le_bytes());
    b.extend(0u16.to_le_bytes());
    b.extend(b"HEAD");
    b.extend((head.len() as u32).to_le_bytes());
    b.extend(head);
    let mut crc = crc32fast::Hasher::new();
    crc.update(b"HEAD");
    crc.update(head);
    b.extend(crc.finalize().to_le_bytes());
    b
}

fn head(n: u32, p: u32, h: u32, g: u32, t: u32) -> Vec<u8> {
    let mut b = Vec::new();
    for v in [n, p, h, g, t] {
        b.extend(v.to_le_bytes());
    }
    for v in [0f32, 1.0, 24.0] {
        b.extend(v.to_le_bytes());
    }
    b.extend([0u8; 4]);
    b
}

#[test]
fn absurd_counts_and_lengths_are_refused_before_allocating() {
    // 2^26 vertices x 4096 handles would need a terabyte of weights.
    let e = Decoder::new(Cursor::new(file_with_head(&head(1 << 26, 10, 4096, 8, 0))))
        .err()
        .unwrap();
    assert!(
        matches!(
            e,
            ContainerError::Limit {
                field: "vertices x handles",
                ..
            }
        ),
        "{e:?}"
    );
    let e = Decoder::new(Cursor::new(file_with_head(&head(u32::MAX, 10, 4, 8, 0))))
        .err()
        .unwrap();
    assert!(
        matches!(
            e,
            ContainerError::Limit {
                field: "vertices",
                ..
            }
        ),
        "{e:?}"
    );
    // A chunk claiming 4 GiB in a 100-byte file.
    let mut b = file_with_head(&head(10, 10, 2, 8, 0));
    b.extend(b"REST");
    b.extend(u32::MAX.to_le_bytes());
    b.resize(100, 0);
    let e = Decoder::new(Cursor::new(b)).err().unwrap();
    assert!(
        matches!(
            e,
            ContainerError::Limit {
                field: "chunk length",
                ..
            }
        ),
        "{e:?}"
    );
    // A plausible length that the file does not hold: truncation, not an allocation.
    let mut b = file_with_head(&head(10, 10, 2, 8, 0));
    b.extend(b"REST");
    b.extend((1u32 << 30).to_le_bytes());
    b.resize(100, 0);
    assert!(matches!(
        Decoder::new(Cursor::new(b)).err().unwrap(),
        ContainerError::Truncated { offset: 100, .. }
    ));
}

#[test]
fn versions_and_unknown_chunks() {
    let (rig, tris) = small_rig();
    let bytes = encoded(&rig, &tris, 8);
    let mut newer_major = bytes.clone();
    newer_major[8] = 2;
    let e = Decoder::new(Cursor::new(newer_major)).err().unwrap();
    assert!(
        matches!(e, ContainerError::UnsupportedVersion { major: 2, .. }),
        "{e}"
    );
    let mut newer_minor = bytes.clone();
    newer_minor[10] = 7;
    assert_eq!(
        decode_all(&newer_minor).0.len(),
        40,
        "a newer minor version still decodes"
    );
    assert!(matches!(
        Decoder::new(Cursor::new(b"not a flatskin file".to_vec()))
            .err()
            .unwrap(),
        ContainerError::NotFlatskin
    ));
    // An unknown ancillary chunk is skipped (inserted after the index, so that the index and
    // FEND offsets stay right); an unknown critical one is refused.
    let table = chunk_table(&bytes);
    let grup = table.iter().find(|c| c.0 == "GRUP").unwrap().1 as usize;
    let fend = table.iter().find(|c| c.0 == "FEND").unwrap().1 as usize;
    for (kind, ok, at) in [(b"zzzz", true, fend), (b"ZZZZ", false, grup)] {
        let mut chunk = kind.to_vec();
        chunk.extend(3u32.to_le_bytes());
        chunk.extend([1u8, 2, 3]);
        let mut crc = crc32fast::Hasher::new();
        crc.update(kind);
        crc.update(&[1, 2, 3]);
        chunk.extend(crc.finalize().to_le_bytes());
        let mut b = bytes[..at].to_vec();
        b.extend(&chunk);
        b.extend(&bytes[at..]);
        let (frames, err) = decode_all(&b);
        if ok {
            assert!(err.is_none(), "{err:?}");
            assert_eq!(frames.len(), 40);
        } else {
            assert!(
                matches!(err, Some(ContainerError::UnknownCritical { ref chunk, .. }) if chunk == "ZZZZ"),
                "{err:?}"
            );
        }
    }
}

#[test]
fn seek_gives_the_same_frames_as_reading_in_order() {
    let (rig, tris) = small_rig();
    let bytes = encoded(&rig, &tris, 8);
    let (all, _) = decode_all(&bytes);
    let mut d = Decoder::new(Cursor::new(&bytes)).unwrap();
    let mut buf = vec![[0f32; 3]; rig.vertices()];
    for frame in [37, 0, 8, 15, 21, 39, 3] {
        d.seek(frame).unwrap();
        assert_eq!(d.next_frame(&mut buf).unwrap(), Some(frame));
        assert_eq!(buf, all[frame], "frame {frame} after a seek");
    }
    assert!(d.seek(40).is_err());
}

#[test]
fn thousands_of_mutations_never_panic() {
    let (rig, tris) = {
        let (a, rig) = synthetic_clip(bumpy_grid(5, 5), 3, 12, 2);
        (rig, a.triangles().to_vec())
    };
    let bytes = encoded(&rig, &tris, 4);
    let mut rng = Lcg(99);
    let mut pick = |n: usize| ((rng.next() as f64) * n as f64) as usize % n.max(1);
    let mut matrices: Vec<Affine> = vec![[0.0; 12]; rig.handles()];
    for round in 0..3000 {
        let mut b = bytes.clone();
        match round % 3 {
            0 => {
                for _ in 0..1 + pick(4) {
                    let k = pick(b.len());
                    b[k] ^= 1 << pick(8);
                }
            }
            1 => b.truncate(pick(b.len())),
            _ => {
                let (a, c) = (pick(b.len()), pick(b.len()));
                let len = pick(64);
                let piece: Vec<u8> = b[a..(a + len).min(b.len())].to_vec();
                let at = c.min(b.len());
                b.splice(at..at, piece);
            }
        }
        if let Ok(mut d) = Decoder::new(Cursor::new(&b)) {
            if d.header().handles() == rig.handles() {
                while let Ok(Some(_)) = d.next_matrices(&mut matrices) {}
            }
            let mut buf = vec![[0f32; 3]; d.header().vertices()];
            while let Ok(Some(_)) = d.next_frame(&mut buf) {}
        }
    }
}

#[test]
fn cli_encode_decode_and_info() {
    let dir = tempfile::tempdir().unwrap();
    let fsk = dir.path().join("fox.fsk");
    let json = flatskin_ok(&[
        "encode",
        s(&corpus("fox-skinned")),
        "-H",
        "6",
        "--iterations",
        "5",
        "-o",
        s(&fsk),
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    for key in [
        "vertices",
        "frames",
        "handles",
        "bytes",
        "bpfv",
        "bpfv_his",
        "erms",
        "erms_centered",
        "kg",
        "max_err_pct_diag",
        "seconds",
    ] {
        assert!(v.get(key).is_some(), "missing {key} in {v}");
    }
    let bytes = std::fs::metadata(&fsk).unwrap().len();
    assert_eq!(v["bytes"].as_u64().unwrap(), bytes);
    assert!((v["bpfv"].as_f64().unwrap() - 8.0 * bytes as f64 / (290.0 * 126.0)).abs() < 1e-9);
    // Decoding reproduces the errors the encoder measured.
    let out = dir.path().join("fox.pc2");
    flatskin_ok(&["decode", s(&fsk), "-o", s(&out)]);
    let e: serde_json::Value = serde_json::from_str(
        flatskin_ok(&["eval", s(&corpus("fox-skinned")), s(&out), "--json"]).trim(),
    )
    .unwrap();
    assert!((e["erms"].as_f64().unwrap() - v["erms"].as_f64().unwrap()).abs() < 1e-9);
    let info = flatskin_ok(&["info", s(&fsk)]);
    assert!(
        info.contains("flatskin container 1.3")
            && info.contains("GRUP")
            && info.contains("handles             6"),
        "{info}"
    );
    // A truncated file: the complete frames are written, then a non-zero exit naming the offset.
    let data = std::fs::read(&fsk).unwrap();
    let cut = dir.path().join("cut.fsk");
    std::fs::write(&cut, &data[..data.len() * 2 / 3]).unwrap();
    let partial = dir.path().join("partial.pc2");
    let err = flatskin_fails(&["decode", s(&cut), "-o", s(&partial)]);
    assert!(err.contains("truncated") && err.contains("offset"), "{err}");
    let written = flatskin::formats::read_pc2(&partial).unwrap();
    assert!(
        written.frames() > 0 && written.frames() < 126,
        "{} frames",
        written.frames()
    );
    // Standard input.
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_flatskin"))
        .args(["decode", "-", "-o", s(&dir.path().join("stdin.pc2"))])
        .stdin(std::fs::File::open(&fsk).unwrap())
        .output()
        .unwrap();
    assert!(
        child.status.success(),
        "{}",
        String::from_utf8_lossy(&child.stderr)
    );
    assert_eq!(
        std::fs::read(dir.path().join("stdin.pc2")).unwrap(),
        std::fs::read(&out).unwrap()
    );
}
