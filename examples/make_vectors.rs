//! Writes the conformance vectors of `format-spec.md` (section 6) into
//! `player/tests/vectors/`: small `.fsk` files covering every coding, each with the positions a
//! conforming decoder must produce, and a few broken files with the frames that come out
//! before their error.
//!
//! The expected positions are computed here from the integers and floats that were encoded,
//! with a plain transcription of section 6 (no decoder, no fast path), so that the player's
//! tests compare it against an independent expectation.
//!
//! Run: `cargo run --release --example make_vectors` (rewrites the vectors; commit them only
//! when the bitstream changes on purpose).

use std::path::Path;

use flatskin::coded::{QuantisedRig, RestData};
use flatskin::container::{PositionCoding, encode_layered};
use flatskin::player::asset::encode_tracks;
use flatskin::player::chunk;
use flatskin::player::coding::positions::{Anchor, Grid};
use flatskin::player::{Asset, Attribute, AttributeKind, Image, Parts, Track, TrackTiming};
use flatskin::positions::{PositionLayer, grid_for, quantise_frames};
use flatskin::skinning::Affine;
use flatskin::{
    Animation, Cache, EncodeOptions, Mesh, Quantisation, Rig, Timing, encode, quantise,
};
use serde_json::json;

/// A bumpy 10 x 10 grid animated by a known 10-handle rig over 20 frames, with smooth weights
/// so that vertices blend several handles.
fn clip() -> (Animation, Rig) {
    let (nx, h, frames) = (10usize, 10usize, 20usize);
    let mut positions = Vec::new();
    for y in 0..nx {
        for x in 0..nx {
            let (u, v) = (x as f32 / (nx - 1) as f32, y as f32 / (nx - 1) as f32);
            positions.push([u, v, 0.2 * (6.0 * u).sin() * (5.0 * v).cos()]);
        }
    }
    let mut triangles = Vec::new();
    for y in 0..nx - 1 {
        for x in 0..nx - 1 {
            let a = (y * nx + x) as u32;
            triangles.push([a, a + 1, a + nx as u32]);
            triangles.push([a + 1, a + nx as u32 + 1, a + nx as u32]);
        }
    }
    let mut state = 7u64;
    let mut next = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 40) as f32) / (1u64 << 24) as f32
    };
    let n = positions.len();
    let centres: Vec<[f32; 3]> = (0..h)
        .map(|_| positions[(next() * n as f32) as usize % n])
        .collect();
    let mut weights = Vec::new();
    for p in &positions {
        let raw: Vec<f64> = centres
            .iter()
            .map(|c| {
                (-(0..3)
                    .map(|a| (p[a] - c[a]) as f64 * (p[a] - c[a]) as f64)
                    .sum::<f64>()
                    / 0.03)
                    .exp()
            })
            .collect();
        let s: f64 = raw.iter().sum();
        weights.extend(raw.iter().map(|w| (w / s) as f32));
    }
    let mut transforms: Vec<Affine> = Vec::new();
    for f in 0..frames {
        for j in 0..h {
            let mut m = flatskin::skinning::IDENTITY;
            let phase = 0.3 * f as f32 + j as f32;
            for (e, x) in m.iter_mut().enumerate() {
                *x += 0.2 * (phase + e as f32).sin() * if e % 4 == 3 { 1.5 } else { 1.0 };
            }
            transforms.push(m);
        }
    }
    let rig = Rig::new(positions.clone(), h, weights, transforms).unwrap();
    let cache = Cache {
        vertices: n,
        positions: rig.skin_all(),
        timing: Timing {
            start_frame: 1.0,
            sample_rate: 1.0,
            fps: 30.0,
            frame_times: None,
        },
    };
    let a = Animation::new(
        Mesh {
            positions,
            triangles,
        },
        cache,
    )
    .unwrap();
    (a, rig)
}

/// Section 6, transcribed: the blend in increasing handle order (multiply, then add, in f32),
/// then each row as ((b0 x + b1 y) + b2 z) + b3.
fn skin(rest: &[[f32; 3]], influences: &[Vec<(usize, f32)>], matrices: &[Affine]) -> Vec<[f32; 3]> {
    rest.iter()
        .zip(influences)
        .map(|(r, inf)| {
            let mut b = [0f32; 12];
            for &(j, w) in inf {
                for e in 0..12 {
                    let product = w * matrices[j][e];
                    b[e] += product;
                }
            }
            std::array::from_fn(|row| {
                let (x, y, z) = (
                    b[4 * row] * r[0],
                    b[4 * row + 1] * r[1],
                    b[4 * row + 2] * r[2],
                );
                ((x + y) + z) + b[4 * row + 3]
            })
        })
        .collect()
}

/// Expected positions of every frame of a lossless rig.
fn expected_lossless(rig: &Rig) -> Vec<[f32; 3]> {
    let h = rig.handles();
    let influences: Vec<Vec<(usize, f32)>> = rig
        .weights()
        .chunks_exact(h)
        .map(|row| row.iter().copied().enumerate().collect())
        .collect();
    (0..rig.frames())
        .flat_map(|p| skin(rig.rest(), &influences, rig.frame_transforms(p)))
        .collect()
}

/// Expected positions of every frame of a quantised rig, from its integers.
fn expected_quantised(q: &QuantisedRig) -> Vec<[f32; 3]> {
    let rest: Vec<[f32; 3]> = match q.rest() {
        RestData::Float(f) => f.clone(),
        RestData::Grid(g) => g
            .q()
            .iter()
            .map(|v| {
                std::array::from_fn(|a| {
                    let product = g.step() * v[a] as f32;
                    g.origin()[a] + product
                })
            })
            .collect(),
    };
    let w = q.weights();
    let unit = 1.0 / (1u32 << w.bits()) as f32;
    let mut influences = Vec::new();
    let mut s = 0;
    for &c in w.counts() {
        let inf: Vec<(usize, f32)> = (s..s + c as usize)
            .map(|t| (w.handles()[t] as usize, w.q()[t] as f32 * unit))
            .collect();
        s += c as usize;
        influences.push(inf);
    }
    let steps = q.matrices().steps();
    let matrices: Vec<Affine> = q
        .matrices()
        .q()
        .iter()
        .map(|m| {
            std::array::from_fn(|e| m[e] as f32 * if e % 4 == 3 { steps[1] } else { steps[0] })
        })
        .collect();
    let h = q.handles();
    (0..q.frames())
        .flat_map(|p| skin(&rest, &influences, &matrices[p * h..(p + 1) * h]))
        .collect()
}

/// Expected positions of a position layer: section 6, `x[a] = o[a] + (s * q[a])`.
fn expected_layer(grid: &Grid, points: &[[i32; 3]]) -> Vec<[f32; 3]> {
    points
        .iter()
        .map(|q| {
            std::array::from_fn(|a| {
                let product = grid.step() * q[a] as f32;
                grid.origin()[a] + product
            })
        })
        .collect()
}

fn bytes_of(positions: &[[f32; 3]]) -> Vec<u8> {
    positions
        .iter()
        .flatten()
        .flat_map(|x| x.to_le_bytes())
        .collect()
}

/// The chunks of a file: (type, offset, payload range).
fn chunks(file: &[u8]) -> Vec<([u8; 4], usize, std::ops::Range<usize>)> {
    let mut out = Vec::new();
    let mut at = 12;
    while at + 8 <= file.len() {
        let kind: [u8; 4] = file[at..at + 4].try_into().unwrap();
        let len = u32::from_le_bytes(file[at + 4..at + 8].try_into().unwrap()) as usize;
        out.push((kind, at, at + 8..at + 8 + len));
        at += 12 + len;
    }
    out
}

/// What [`rebuild`] does to a chunk: keep, replace or drop it.
type Edit<'a> = &'a mut dyn FnMut(&[u8; 4], &[u8]) -> Option<([u8; 4], Vec<u8>)>;

/// Rebuilds a file from its chunks, with `edit` replacing or dropping payloads (CRCs
/// recomputed): the index and FEND are first made to match the new offsets, then edited.
fn rebuild(file: &[u8], minor: u16, edit: Edit) -> Vec<u8> {
    let mut out = file[..12].to_vec();
    out[10..12].copy_from_slice(&minor.to_le_bytes());
    let mut groups: Vec<(u32, u64)> = Vec::new();
    let mut index_at = 0u64;
    for (kind, _, range) in chunks(file) {
        let mut payload = file[range].to_vec();
        match &kind {
            b"indx" => {
                payload = (groups.len() as u32).to_le_bytes().to_vec();
                for (first, offset) in &groups {
                    payload.extend(first.to_le_bytes());
                    payload.extend(offset.to_le_bytes());
                }
            }
            b"FEND" => payload = index_at.to_le_bytes().to_vec(),
            _ => {}
        }
        if let Some((kind, payload)) = edit(&kind, &payload) {
            match &kind {
                b"GRUP" => groups.push((
                    u32::from_le_bytes(payload[..4].try_into().unwrap()),
                    out.len() as u64,
                )),
                b"indx" => index_at = out.len() as u64,
                _ => {}
            }
            chunk::write_chunk(&mut out, &kind, &payload).unwrap();
        }
    }
    out
}

/// Writes one vector: its name, file, expected frames, expected error and description.
type WriteVector<'a> = dyn FnMut(&str, &[u8], &[[f32; 3]], Option<&str>, &str) + 'a;

/// The end-of-file and zstd-frame cases of sections 3.1, 3.2 and 5, made from the plain
/// lossless file `file` (whose frames are `frames`): each hands out every frame it can, then
/// its error, or decodes in full where the rule says the file is valid.
fn end_of_file_vectors(file: &[u8], frames: &[[f32; 3]], write: &mut WriteVector) {
    let minor = u16::from_le_bytes(file[10..12].try_into().unwrap());
    let table = chunks(file);
    let find = |kind: &[u8; 4]| table.iter().find(|c| &c.0 == kind).unwrap().clone();
    write(
        "no-fend",
        &file[..file.len() - 20],
        frames,
        Some("truncated"),
        "the file stops after indx, without FEND: every frame, then the truncation",
    );
    let wrong_fend = rebuild(file, minor, &mut |kind, payload| {
        let mut payload = payload.to_vec();
        if kind == b"FEND" {
            payload[0] ^= 4;
        }
        Some((*kind, payload))
    });
    write(
        "wrong-fend-offset",
        &wrong_fend,
        frames,
        Some("index offset"),
        "FEND names an offset 4 bytes off the indx chunk's: every frame, then the error",
    );
    let (_, index_at, index_payload) = find(b"indx");
    let index_end = index_payload.end + 4;
    let mut second = file[..index_end].to_vec();
    second.extend_from_slice(&file[index_at..index_end]);
    chunk::write_chunk(&mut second, b"FEND", &(index_at as u64).to_le_bytes()).unwrap();
    write(
        "second-index",
        &second,
        frames,
        Some("a second indx chunk"),
        "the indx chunk twice: every frame, then the error",
    );
    // REST again, compressed in streaming mode with a 16 MiB window: valid (section 3.2).
    let (_, _, rest_payload) = find(b"REST");
    let rest = zstd::stream::decode_all(&file[rest_payload]).unwrap();
    let mut encoder = zstd::stream::Encoder::new(Vec::new(), 3).unwrap();
    encoder.window_log(24).unwrap();
    encoder.include_contentsize(false).unwrap();
    std::io::Write::write_all(&mut encoder, &rest).unwrap();
    let wide = encoder.finish().unwrap();
    assert_eq!((wide[4] & 0x20, wide[5]), (0, 14 << 3), "a 16 MiB window");
    let replace_rest = |frame: Vec<u8>| {
        rebuild(file, minor, &mut |kind, payload| {
            Some((
                *kind,
                if kind == b"REST" {
                    frame.clone()
                } else {
                    payload.to_vec()
                },
            ))
        })
    };
    write(
        "large-window",
        &replace_rest(wide.clone()),
        frames,
        None,
        "REST as a zstd frame with a 16 MiB window (larger than its content): decodes",
    );
    // The same frame naming dictionary 7 (a one-byte Dictionary_ID after the window).
    let mut named = wide[..6].to_vec();
    named[4] |= 1;
    named.push(7);
    named.extend_from_slice(&wide[6..]);
    write(
        "dictionary-id",
        &replace_rest(named),
        &[],
        Some("dictionary"),
        "REST as a zstd frame that names dictionary 7: refused",
    );
}

/// zstd at level 3, for chunks rebuilt here.
struct Zstd;

impl flatskin::player::stream::Compress for Zstd {
    fn compress(&mut self, raw: &[u8]) -> std::io::Result<Vec<u8>> {
        zstd::bulk::compress(raw, 3)
    }
}

/// The asset of the `asset-tracks` vector, on `a`'s 20 frames and triangles, its UV set of
/// `uv_kind` named `uv_name`.
fn fixture_asset(a: &flatskin::Animation, uv_kind: AttributeKind, uv_name: &str) -> Asset {
    let t = a.triangles().len();
    let times: Vec<f32> = (0..13)
        .map(|k| 0.5 + k as f32 * 0.04 + (k % 3) as f32 * 1e-3)
        .collect();
    let tracks = vec![
        Track::new(
            "first",
            0,
            7,
            TrackTiming::Uniform {
                fps: 30.0,
                start: 0.0,
            },
        )
        .unwrap(),
        Track::new("second", 7, 13, TrackTiming::Times(times)).unwrap(),
    ];
    let ids = |k: usize| (0..t).map(|f| ((f + k) % 2) as u16).collect();
    let parts = Parts::new(vec!["left".into(), "right".into()], 2, ids(0), ids(1)).unwrap();
    let uv: Vec<f32> = a.rest().iter().flat_map(|r| [r[0], r[1]]).collect();
    let corners = a.triangles().iter().flatten().copied().collect();
    let attribute = Attribute::new(uv_kind, uv_name, 2, uv, corners).unwrap();
    let materials = r#"{"materials":[{"name":"left","pbrMetallicRoughness":{"baseColorTexture":{"index":0}}},{"name":"right","doubleSided":true}],"textures":[{"source":0}],"samplers":[],"images":[{"name":"dot","mimeType":"image/png"}]}"#;
    let png = b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR\0\0\0\x01\0\0\0\x01\x08\x02\0\0\0\x90wS\xde".to_vec();
    let image = Image::embedded("dot", png).unwrap();
    Asset::new(
        tracks,
        Some(parts),
        vec![attribute],
        Some(materials.into()),
        vec![image],
        a.frames(),
        t,
    )
    .unwrap()
}

fn main() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("player/tests/vectors");
    std::fs::create_dir_all(&dir).unwrap();
    let (a, rig) = clip();
    let (n, p, h) = (rig.vertices(), rig.frames(), rig.handles());
    let mut manifest = Vec::new();
    let mut write =
        |name: &str, file: &[u8], frames: &[[f32; 3]], error: Option<&str>, what: &str| {
            std::fs::write(dir.join(format!("{name}.fsk")), file).unwrap();
            std::fs::write(dir.join(format!("{name}.f32")), bytes_of(frames)).unwrap();
            manifest.push(json!({
                "name": name, "what": what, "vertices": n, "frames": p, "handles": h,
                "decoded_frames": frames.len() / n, "error": error,
            }));
            eprintln!("{name}: {} bytes, {} frames", file.len(), frames.len() / n);
        };
    let encode_with = |data: flatskin::coded::RigData, group: usize, prediction: Option<u8>| {
        let mut out = Vec::new();
        let options = EncodeOptions {
            frames_per_group: group,
            prediction,
            ..EncodeOptions::default()
        };
        encode(&mut out, data, a.timing(), a.triangles(), &options).unwrap();
        out
    };
    let lossless = expected_lossless(&rig);
    let file = encode_with((&rig).into(), 16, None);
    write(
        "lossless-g16",
        &file,
        &lossless,
        None,
        "float32 everything, groups of 16, tric",
    );
    let lossless_g16 = file.clone();
    write(
        "lossless-g1",
        &encode_with((&rig).into(), 1, None),
        &lossless,
        None,
        "float32 everything, groups of 1",
    );
    // Version 1.0 as the 1.0 encoder wrote it: topo (raw u32 triangles) instead of tric.
    let topo: Vec<u8> = a
        .triangles()
        .iter()
        .flatten()
        .flat_map(|i| i.to_le_bytes())
        .collect();
    let v10 = rebuild(&lossless_g16, 0, &mut |kind, payload| {
        if kind == b"tric" {
            Some((*b"topo", zstd::bulk::compress(&topo, 3).unwrap()))
        } else {
            Some((*kind, payload.to_vec()))
        }
    });
    write(
        "v1.0-topo",
        &v10,
        &lossless,
        None,
        "a 1.0 file: codings 0, topo",
    );
    let quantised = |influences: usize, rest_bits: u8| {
        quantise(
            &rig,
            &a,
            &Quantisation {
                influences: if influences >= 255 {
                    flatskin::Influences::All
                } else {
                    flatskin::Influences::AtMost(influences)
                },
                weight_bits: 12,
                rest_bits,
                matrix_bits: 13,
                closed_loop: true,
            },
        )
        .unwrap()
    };
    let dense = quantised(255, 14);
    let dense_file = encode_with((&dense).into(), 16, Some(2));
    write(
        "dense-o2",
        &dense_file,
        &expected_quantised(&dense),
        None,
        "quantised, K = h, grid rest, prediction order 2",
    );
    let k4 = quantised(4, 14);
    write(
        "sparse4-o0",
        &encode_with((&k4).into(), 16, Some(0)),
        &expected_quantised(&k4),
        None,
        "quantised, K = 4, prediction order 0",
    );
    let k8 = quantised(8, 14);
    write(
        "sparse8-o1-g1",
        &encode_with((&k8).into(), 1, Some(1)),
        &expected_quantised(&k8),
        None,
        "quantised, K = 8, prediction order 1, groups of 1",
    );
    let float_rest = quantised(4, 0);
    write(
        "float-rest",
        &encode_with((&float_rest).into(), 16, None),
        &expected_quantised(&float_rest),
        None,
        "quantised weights and matrices, rest coding 0",
    );

    // Weight coding 2 (1.3): weights finer than 16 bits.
    let fine = quantise(
        &rig,
        &a,
        &Quantisation {
            influences: flatskin::Influences::AtMost(8),
            weight_bits: 20,
            rest_bits: 22,
            matrix_bits: 21,
            closed_loop: true,
        },
    )
    .unwrap();
    let fine_file = encode_with((&fine).into(), 16, Some(2));
    write(
        "fine-weights-20",
        &fine_file,
        &expected_quantised(&fine),
        None,
        "quantised, K = 8, 20-bit weights (weight coding 2, 1.3)",
    );
    write(
        "fine-weights-in-1.2",
        &rebuild(&fine_file, 2, &mut |kind, payload| {
            Some((*kind, payload.to_vec()))
        }),
        &[],
        Some("weight coding 2 in a version 1.2 file"),
        "weight coding 2 in a file marked 1.2 (coding 2 is 1.3): refused at HEAD",
    );

    // Position layers. Anchors are set by hand so that every mode occurs, in groups of 8
    // (the last group holds 4 frames).
    let step = 2e-3;
    let grid = grid_for(&a, step).unwrap();
    let points = quantise_frames(&a, &grid);
    let expected_points = expected_layer(&grid, &points);
    let layered_in = |rig: flatskin::coded::RigData,
                      pattern: &[Anchor],
                      segments: Option<(PositionCoding, usize)>| {
        let anchors: Vec<Anchor> = (0..p).map(|f| pattern[f % pattern.len()]).collect();
        let layer = PositionLayer::new(grid, n, points.clone(), anchors, pattern.len()).unwrap();
        let mut out = Vec::new();
        let options = EncodeOptions {
            prediction: Some(2),
            position_coding: segments.map_or(PositionCoding::Range, |(c, _)| c),
            position_segments: segments.map(|(_, s)| s),
            ..EncodeOptions::default()
        };
        encode_layered(
            &mut out,
            rig,
            Some(&layer),
            a.timing(),
            a.triangles(),
            &options,
        )
        .unwrap();
        out
    };
    // Codings 1 and 2 (one range-coded stream), as 1.2 wrote them.
    let layered =
        |rig: flatskin::coded::RigData, pattern: &[Anchor]| layered_in(rig, pattern, None);
    let alone = QuantisedRig::for_positions(n, p, &grid).unwrap();
    let plain = [
        Anchor::None,
        Anchor::Frame(1),
        Anchor::Linear,
        Anchor::Frame(3),
        Anchor::Frame(1),
        Anchor::Linear,
        Anchor::Frame(2),
        Anchor::Frame(7),
    ];
    let positions_file = layered((&alone).into(), &plain);
    write(
        "positions-g8",
        &positions_file,
        &expected_points,
        None,
        "a position layer alone (a one-handle placeholder rig), anchors 0, 1, 2, groups of 8",
    );
    let on_rig = [
        Anchor::Rig,
        Anchor::RigMotion,
        Anchor::Linear,
        Anchor::Frame(2),
        Anchor::None,
        Anchor::Rig,
        Anchor::RigMotion,
        Anchor::Frame(5),
    ];
    write(
        "rig-layer-g8",
        &layered((&dense).into(), &on_rig),
        &expected_points,
        None,
        "a position layer on a dense quantised rig: every anchor mode, rig anchors included",
    );

    // Position coding 2 (float32, lossless) on the dense rig, the rig anchors reading the
    // keys of the rig's floats; a -0, a subnormal and a large coordinate among the inputs.
    let mut cache = a.to_cache();
    cache.positions[3 * n + 5][0] = -0.0;
    cache.positions[4 * n + 6][1] = 1e-40;
    cache.positions[9 * n + 7][2] = -3.0e7;
    let exact = flatskin::Animation::new(a.mesh(), cache).unwrap();
    let float_grid = Grid::float32();
    let keys = quantise_frames(&exact, &float_grid);
    let anchors: Vec<Anchor> = (0..p).map(|f| on_rig[f % on_rig.len()]).collect();
    let layer = PositionLayer::new(float_grid, n, keys, anchors, on_rig.len()).unwrap();
    let float_in = |coding: PositionCoding, segments: Option<usize>| {
        let mut out = Vec::new();
        let options = EncodeOptions {
            position_coding: coding,
            position_segments: segments,
            ..EncodeOptions::default()
        };
        encode_layered(
            &mut out,
            &dense,
            Some(&layer),
            exact.timing(),
            exact.triangles(),
            &options,
        )
        .unwrap();
        out
    };
    let float_file = float_in(PositionCoding::Range, None);
    write(
        "float32-rig-layer-g8",
        &float_file,
        exact.positions(),
        None,
        "position coding 2 (float32, bit for bit, -0 and a subnormal included) on a dense rig",
    );

    // Position codings 3 and 4 (1.6): the same grid points in segments, rANS-coded.
    let segmented_file = layered_in(
        (&alone).into(),
        &plain,
        Some((PositionCoding::Segmented16, 3)),
    );
    write(
        "segmented-positions-g8",
        &segmented_file,
        &expected_points,
        None,
        "position coding 3: the layer alone in 3 segments, anchors 0, 1, 2, groups of 8",
    );
    write(
        "segmented-rig-layer-g8",
        &layered_in(
            (&dense).into(),
            &on_rig,
            Some((PositionCoding::Segmented16, 5)),
        ),
        &expected_points,
        None,
        "position coding 3 on a dense quantised rig, 5 segments: every anchor mode",
    );
    write(
        "segmented-float32-g8",
        &float_in(PositionCoding::Segmented16, Some(2)),
        exact.positions(),
        None,
        "position coding 4 (float32, bit for bit, -0 and a subnormal included), 2 segments",
    );
    write(
        "segmented-in-1.5",
        &rebuild(&segmented_file, 5, &mut |kind, payload| {
            Some((*kind, payload.to_vec()))
        }),
        &[],
        Some("position coding 3 in a version 1.5 file"),
        "position coding 3 in a file marked 1.5 (coding 3 is 1.6): refused at PGRD",
    );
    let fixed_file = layered_in(
        (&alone).into(),
        &plain,
        Some((PositionCoding::Segmented, 3)),
    );
    write(
        "fixed-positions-g8",
        &fixed_file,
        &expected_points,
        None,
        "position coding 5: the layer alone in 3 segments, anchors 0, 1, 2, groups of 8 (four table sets)",
    );
    write(
        "fixed-rig-layer-g8",
        &layered_in(
            (&dense).into(),
            &on_rig,
            Some((PositionCoding::Segmented, 5)),
        ),
        &expected_points,
        None,
        "position coding 5 on a dense quantised rig, 5 segments: every anchor mode",
    );
    write(
        "fixed-float32-g8",
        &float_in(PositionCoding::Segmented, Some(2)),
        exact.positions(),
        None,
        "position coding 6 (float32, bit for bit, -0 and a subnormal included), 2 segments",
    );
    write(
        "fixed-in-1.6",
        &rebuild(&fixed_file, 6, &mut |kind, payload| {
            Some((*kind, payload.to_vec()))
        }),
        &[],
        Some("position coding 5 in a version 1.6 file"),
        "position coding 5 in a file marked 1.6 (coding 5 is 1.7): refused at PGRD",
    );
    let second_segmented = chunks(&segmented_file)
        .iter()
        .filter(|c| &c.0 == b"PGRP")
        .nth(1)
        .unwrap()
        .1;
    write(
        "cut-in-segmented-pgrp-2",
        &segmented_file[..second_segmented + 300],
        &expected_points[..8 * n],
        Some("truncated"),
        "position coding 3 cut 300 bytes into the second PGRP: the first group's 8 frames, then the truncation",
    );

    // Broken files: the frames before the error, then the error.
    let second_layer = chunks(&positions_file)
        .iter()
        .filter(|c| &c.0 == b"PGRP")
        .nth(1)
        .unwrap()
        .1;
    write(
        "cut-in-pgrp-2",
        &positions_file[..second_layer + 40],
        &expected_points[..8 * n],
        Some("truncated"),
        "cut 40 bytes into the second PGRP: the first group's 8 frames, then the truncation",
    );
    let expected_dense = expected_quantised(&dense);
    let table = chunks(&dense_file);
    let second_group = table.iter().filter(|c| &c.0 == b"GRUP").nth(1).unwrap().1;
    write(
        "cut-in-group-2",
        &dense_file[..second_group + 20],
        &expected_dense[..16 * n],
        Some("truncated"),
        "cut 20 bytes into the second group: its 16 first frames, then the truncation",
    );
    let stale = rebuild(&dense_file, 1, &mut |kind, payload| {
        let mut payload = payload.to_vec();
        if kind == b"indx" {
            // The second entry's offset, off by one.
            payload[4 + 12 + 4] ^= 1;
        }
        Some((*kind, payload))
    });
    write(
        "stale-index",
        &stale,
        &expected_dense,
        Some("index"),
        "an indx entry with a wrong offset: every frame, then the error",
    );
    let mut trailing = lossless_g16.clone();
    trailing.extend([0u8, 1, 2]);
    write(
        "trailing-bytes",
        &trailing,
        &lossless,
        Some("after FEND"),
        "3 bytes after FEND: every frame, then the error",
    );
    end_of_file_vectors(&lossless_g16, &lossless, &mut write);
    let no_head_topology = rebuild(&lossless_g16, 1, &mut |kind, payload| {
        (kind != b"tric").then(|| (*kind, payload.to_vec()))
    });
    write(
        "missing-topology",
        &no_head_topology,
        &[],
        Some("no topology chunk precedes"),
        "HEAD declares triangles but the file has no topology chunk",
    );
    // The asset chunks (1.4) on the dense rig: two tracks (the second with explicit key
    // times), two meshes and materials, a UV set, the materials document and an image.
    let options = EncodeOptions {
        frames_per_group: 16,
        prediction: Some(2),
        ..EncodeOptions::default()
    };
    let asset_encoded = |kind: AttributeKind, name: &str| {
        let with_asset = a.clone().with_asset(fixture_asset(&a, kind, name)).unwrap();
        let mut file = Vec::new();
        flatskin::container::encode_animation(&mut file, &dense, None, &with_asset, &options)
            .unwrap();
        file
    };
    let asset_file = asset_encoded(AttributeKind::TexCoord, "TEXCOORD_0");
    write(
        "asset-tracks",
        &asset_file,
        &expected_dense,
        None,
        "1.4: tracks (groups start at each), meshes, a UV set, materials and an image",
    );
    let marked_1_3 = rebuild(&asset_file, 3, &mut |kind, payload| {
        Some((*kind, payload.to_vec()))
    });
    write(
        "asset-in-1.3",
        &marked_1_3,
        &[],
        Some("1.4 chunk"),
        "the asset file marked 1.3: its trak chunk is an error",
    );
    let crossing = rebuild(&asset_file, 4, &mut |kind, payload| {
        if kind != b"trak" {
            return Some((*kind, payload.to_vec()));
        }
        // The second track from frame 10, inside the group of frames 7..20.
        let tracks = [
            Track::new(
                "first",
                0,
                10,
                TrackTiming::Uniform {
                    fps: 30.0,
                    start: 0.0,
                },
            )
            .unwrap(),
            Track::new(
                "second",
                10,
                10,
                TrackTiming::Uniform {
                    fps: 30.0,
                    start: 0.0,
                },
            )
            .unwrap(),
        ];
        Some((*kind, encode_tracks(&tracks, &mut Zstd).unwrap()))
    });
    write(
        "group-across-track",
        &crossing,
        &expected_dense[..7 * n],
        Some("crosses the start of track"),
        "a track starting inside a group: the frames before that group, then the error",
    );
    // 1.5: the same asset with its UV set kept V up (attribute kind 3), and that file marked
    // 1.4, where kind 3 is an error.
    let uv_up_file = asset_encoded(AttributeKind::TexCoordUp, "st");
    assert_eq!(u16::from_le_bytes([uv_up_file[10], uv_up_file[11]]), 5);
    write(
        "asset-uv-up",
        &uv_up_file,
        &expected_dense,
        None,
        "1.5: the asset-tracks asset with its UV set kept V up (attribute kind 3)",
    );
    let marked_1_4 = rebuild(&uv_up_file, 4, &mut |kind, payload| {
        Some((*kind, payload.to_vec()))
    });
    write(
        "uv-up-in-1.4",
        &marked_1_4,
        &[],
        Some("is 1.5"),
        "the asset-uv-up file marked 1.4: its kind 3 attribute is an error",
    );
    // 1.5: the up axis, HEAD byte 35: the dense-o2 file saying Z up; the same with 2 (an
    // error); and with 1 in a file marked 1.4, where the byte is reserved and ignored.
    let with_up_byte = |minor: u16, value: u8| {
        rebuild(&dense_file, minor, &mut |kind, payload| {
            let mut p = payload.to_vec();
            if kind == b"HEAD" {
                p[35] = value;
            }
            Some((*kind, p))
        })
    };
    write(
        "z-up",
        &with_up_byte(5, 1),
        &expected_dense,
        None,
        "1.5: the dense-o2 file saying its coordinates are Z up (HEAD byte 35 = 1)",
    );
    write(
        "bad-up-axis",
        &with_up_byte(5, 2),
        &[],
        Some("up axis 2"),
        "1.5: HEAD byte 35 = 2, an up axis that is not one",
    );
    write(
        "up-axis-in-1.4",
        &with_up_byte(4, 1),
        &expected_dense,
        None,
        "a 1.4 file with HEAD byte 35 = 1: reserved there, ignored (Y up)",
    );
    let summary = |kind: u8, name: &str| {
        json!({
            "tracks": [["first", 0, 7], ["second", 7, 13]],
            "meshes": ["left", "right"],
            "attributes": [[kind, name, n]],
            "materials": 2,
            "images": ["image/png"],
        })
    };
    for m in &mut manifest {
        if m["name"] == "asset-tracks" {
            m["asset"] = summary(0, "TEXCOORD_0");
        }
        if m["name"] == "asset-uv-up" {
            m["asset"] = summary(3, "st");
        }
        match m["name"].as_str() {
            Some("z-up") => m["z_up"] = json!(true),
            Some("up-axis-in-1.4" | "dense-o2") => m["z_up"] = json!(false),
            _ => {}
        }
    }
    std::fs::write(
        dir.join("vectors.json"),
        serde_json::to_string_pretty(&json!({"vectors": manifest})).unwrap() + "\n",
    )
    .unwrap();
}
