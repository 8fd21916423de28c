//! The conformance vectors (`tests/vectors/`, made by the root crate's `make_vectors` example
//! from a plain transcription of format-spec.md section 6): the player reproduces every
//! expected position bit for bit, through the pull decoder, through the push decoder with
//! bytes split anywhere, and by skinning the rig in the file's own layout; broken files give
//! exactly the frames before their error, then the error.

use std::io::Cursor;
use std::path::PathBuf;

use flatskin_player::{Decoder, Limits, Next, StreamDecoder, skin};

struct Vector {
    name: String,
    file: Vec<u8>,
    expected: Vec<[f32; 3]>,
    vertices: usize,
    decoded_frames: usize,
    error: Option<String>,
}

fn vectors() -> Vec<Vector> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/vectors");
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("vectors.json")).unwrap()).unwrap();
    manifest["vectors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| {
            let name = v["name"].as_str().unwrap().to_string();
            let raw = std::fs::read(dir.join(format!("{name}.f32"))).unwrap();
            let expected = raw
                .chunks_exact(12)
                .map(|c| {
                    std::array::from_fn(|k| {
                        f32::from_le_bytes(c[4 * k..4 * k + 4].try_into().unwrap())
                    })
                })
                .collect();
            Vector {
                file: std::fs::read(dir.join(format!("{name}.fsk"))).unwrap(),
                expected,
                vertices: v["vertices"].as_u64().unwrap() as usize,
                decoded_frames: v["decoded_frames"].as_u64().unwrap() as usize,
                error: v["error"].as_str().map(str::to_string),
                name,
            }
        })
        .collect()
}

/// Bit-for-bit comparison (f32 == would also accept -0 for +0).
fn same_bits(a: &[[f32; 3]], b: &[[f32; 3]]) -> bool {
    a.len() == b.len()
        && a.iter()
            .flatten()
            .zip(b.iter().flatten())
            .all(|(x, y)| x.to_bits() == y.to_bits())
}

fn check_end(v: &Vector, frames: usize, end: Result<(), String>) {
    assert_eq!(frames, v.decoded_frames, "{}: frames decoded", v.name);
    match (&v.error, end) {
        (None, Ok(())) => {}
        (Some(want), Err(got)) => assert!(
            got.contains(want.as_str()),
            "{}: error {got:?}, expected {want:?}",
            v.name
        ),
        (want, got) => panic!("{}: expected {want:?}, got {got:?}", v.name),
    }
}

#[test]
fn the_pull_decoder_reproduces_every_vector() {
    let vs = vectors();
    assert!(vs.len() >= 10, "the vectors are missing");
    // With the weights laid out for this CPU, and skinned from the file's own layout.
    for (v, file_layout) in vs.iter().flat_map(|v| [(v, false), (v, true)]) {
        let n = v.vertices;
        let open = if file_layout {
            Decoder::with_options(
                Cursor::new(&v.file),
                flatskin_player::DecoderOptions {
                    limits: Limits::default(),
                    weight_layout: flatskin_player::WeightLayout::File,
                },
            )
        } else {
            Decoder::new(Cursor::new(&v.file))
        };
        let mut d = match open {
            Ok(d) => d,
            Err(e) => {
                check_end(v, 0, Err(e.to_string()));
                continue;
            }
        };
        let mut out = Vec::new();
        let mut frame = vec![[0f32; 3]; n];
        let end = loop {
            match d.next_frame(&mut frame) {
                Ok(Some(p)) => {
                    assert_eq!(p, out.len() / n);
                    out.extend_from_slice(&frame);
                }
                Ok(None) => break Ok(()),
                Err(e) => break Err(e.to_string()),
            }
        };
        assert!(
            same_bits(&out, &v.expected),
            "{} (file layout {file_layout}): positions differ",
            v.name
        );
        check_end(v, out.len() / n, end);
    }
}

#[test]
fn the_push_decoder_reproduces_every_vector_from_any_split() {
    let mut state = 99u32;
    let mut next = move |m: usize| {
        state = state.wrapping_mul(1664525).wrapping_add(1013904223);
        (state >> 8) as usize % m
    };
    for v in &vectors() {
        for round in 0..8 {
            let n = v.vertices;
            let mut d = StreamDecoder::default();
            let mut out = Vec::new();
            let mut frame = vec![[0f32; 3]; n];
            let mut at = 0;
            let mut failed = None;
            let drain = |d: &mut StreamDecoder,
                         out: &mut Vec<[f32; 3]>,
                         frame: &mut Vec<[f32; 3]>|
             -> Option<String> {
                frame.resize(d.header()?.vertices(), [0.0; 3]);
                loop {
                    match d.next_frame(frame) {
                        Ok(Next::Frame(_)) => out.extend_from_slice(frame),
                        Ok(_) => return None,
                        Err(e) => return Some(e.to_string()),
                    }
                }
            };
            while at < v.file.len() && failed.is_none() {
                // Pieces of 1 byte to the whole file.
                let len = match round {
                    0 => 1,
                    1 => v.file.len(),
                    _ => 1 + next(997),
                };
                let piece = &v.file[at..(at + len).min(v.file.len())];
                at += piece.len();
                if let Err(e) = d.push(piece) {
                    failed = Some(e.to_string());
                }
                if let Some(e) = drain(&mut d, &mut out, &mut frame) {
                    failed = Some(e);
                }
            }
            let end = match failed {
                Some(_) => {
                    // Frames before the error still come out, then the error every time.
                    match drain(&mut d, &mut out, &mut frame) {
                        Some(e) => Err(e),
                        None => Err(d.finish().unwrap_err().to_string()),
                    }
                }
                None => match d.finish() {
                    Ok(()) => match drain(&mut d, &mut out, &mut frame) {
                        Some(e) => Err(e),
                        None => Ok(()),
                    },
                    Err(e) => match drain(&mut d, &mut out, &mut frame) {
                        Some(e2) => Err(e2),
                        None => Err(e.to_string()),
                    },
                },
            };
            assert!(
                same_bits(&out, &v.expected),
                "{} round {round}: positions differ",
                v.name
            );
            check_end(v, out.len() / n, end);
        }
    }
}

#[test]
fn skinning_the_rig_as_stored_gives_the_same_bits() {
    // The GPU path's inputs: rest, weights in the file's own layout (sparse slots for
    // quantised files, never expanded), each frame's matrices. Files with a position layer
    // hand out the layer's positions instead (the rig only predicts them).
    for v in vectors().iter().filter(|v| v.error.is_none()) {
        let mut d = Decoder::new(Cursor::new(&v.file)).unwrap();
        if d.has_position_layer() {
            continue;
        }
        let h = d.header().handles();
        let mut matrices = vec![[0f32; 12]; h];
        let mut frame = vec![[0f32; 3]; v.vertices];
        let mut out = Vec::new();
        while d.next_matrices(&mut matrices).unwrap().is_some() {
            skin(d.rest(), d.weights(), &matrices, &mut frame).unwrap();
            out.extend_from_slice(&frame);
        }
        assert!(
            same_bits(&out, &v.expected),
            "{}: file-layout skinning differs",
            v.name
        );
    }
}

#[test]
fn seeking_gives_the_frames_of_a_sequential_decode() {
    for v in vectors().iter().filter(|v| v.error.is_none()) {
        let n = v.vertices;
        let mut d = Decoder::new(Cursor::new(&v.file)).unwrap();
        let mut frame = vec![[0f32; 3]; n];
        for p in [19, 0, 7, 16, 15, 3] {
            d.seek(p).unwrap();
            assert_eq!(d.next_frame(&mut frame).unwrap(), Some(p));
            assert!(
                same_bits(&frame, &v.expected[p * n..(p + 1) * n]),
                "{} frame {p}",
                v.name
            );
        }
    }
}

/// What a decoder reads of a file's asset, in the manifest's form.
fn asset_summary(a: &flatskin_player::Asset) -> serde_json::Value {
    use flatskin_player::AttributeKind;
    let kind = |k: AttributeKind| match k {
        AttributeKind::TexCoord => 0,
        AttributeKind::Color => 1,
        AttributeKind::Normal => 2,
        AttributeKind::TexCoordUp => 3,
    };
    serde_json::json!({
        "tracks": a.tracks().iter().map(|t| serde_json::json!([t.name(), t.first(), t.frames()])).collect::<Vec<_>>(),
        "meshes": a.parts().map_or(Vec::new(), |p| p.names().to_vec()),
        "attributes": a.attributes().iter().map(|x| serde_json::json!([kind(x.kind()), x.name(), x.values().len() / x.components()])).collect::<Vec<_>>(),
        "materials": a.materials().and_then(|m| serde_json::from_str::<serde_json::Value>(m).ok()).and_then(|m| m["materials"].as_array().map(Vec::len)).unwrap_or(0),
        "images": a.images().iter().map(|i| i.mime()).collect::<Vec<_>>(),
    })
}

#[test]
fn the_asset_chunks_read_as_the_manifest_says() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/vectors");
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("vectors.json")).unwrap()).unwrap();
    let mut checked = 0;
    for v in manifest["vectors"].as_array().unwrap() {
        let Some(want) = v.get("asset") else { continue };
        let name = v["name"].as_str().unwrap();
        let file = std::fs::read(dir.join(format!("{name}.fsk"))).unwrap();
        // Pull, and push a byte at a time: the asset is whole once the rig is in.
        let pulled = Decoder::new(Cursor::new(&file)).unwrap();
        assert_eq!(&asset_summary(pulled.asset()), want, "{name}");
        let mut pushed = StreamDecoder::default();
        let mut at = 0;
        while !pushed.has_rig() {
            pushed.push(&file[at..at + 1]).unwrap();
            at += 1;
        }
        assert_eq!(pushed.asset(), pulled.asset(), "{name}: push and pull");
        let times: Vec<f32> = (0..13)
            .map(|k| 0.5 + k as f32 * 0.04 + (k % 3) as f32 * 1e-3)
            .collect();
        let second = pulled.asset().track("second").unwrap();
        assert_eq!(second.timing(), &flatskin_player::TrackTiming::Times(times));
        assert_eq!(second.seconds(12), 0.5 + 12.0 * 0.04);
        checked += 1;
    }
    assert!(checked > 0, "no vector carries an asset");
}

#[test]
fn the_up_axis_reads_as_the_manifest_says() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/vectors");
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("vectors.json")).unwrap()).unwrap();
    let mut checked = 0;
    for v in manifest["vectors"].as_array().unwrap() {
        let Some(want) = v.get("z_up").and_then(|z| z.as_bool()) else {
            continue;
        };
        let name = v["name"].as_str().unwrap();
        let file = std::fs::read(dir.join(format!("{name}.fsk"))).unwrap();
        let d = Decoder::new(Cursor::new(&file)).unwrap();
        assert_eq!(d.header().z_up(), want, "{name}");
        checked += 1;
    }
    assert!(
        checked >= 2,
        "the manifest states the up axis of {checked} vectors"
    );
}
