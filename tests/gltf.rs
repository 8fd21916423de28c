//! glTF 2.0 export (`flatskin export`), checked three ways:
//!
//! - against a ground-truth rig: the exported file is read back here (a small reader written
//!   from the glTF 2.0 specification: accessors, node TRS `T * R * S`, parent chains,
//!   `sum_k w_k * world(joint_k) * IBM_k * p`) and must play the rig's own frames;
//! - by the Khronos glTF validator (npm `gltf-validator`, installed in `web/` by `npm ci`):
//!   no errors;
//! - by Blender's own glTF importer (Blender 4.5 as the `bpy` Python module, a Python named by
//!   `FLATSKIN_BLENDER_PYTHON`): its evaluated mesh at every key equals flatskin's decode
//!   within 1e-4 of the bounding-box diagonal.
//!
//! The validator and Blender skip with a message when absent, unless
//! `FLATSKIN_REQUIRE_INDEPENDENT=1` (CI).

use crate::common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{corpus, flatskin_fails, flatskin_ok, rotation, s, skip};
use flatskin::coded::RigData;
use flatskin::skinning::Affine;

fn root() -> PathBuf {
    PathBuf::from(common::ROOT)
}

/// A parsed glTF file: its JSON and its binary buffer.
struct Gltf {
    json: serde_json::Value,
    bin: Vec<u8>,
}

impl Gltf {
    /// Reads a .glb (header, JSON chunk, BIN chunk) or a .gltf with an embedded data URI.
    fn read(bytes: &[u8]) -> Gltf {
        if bytes.starts_with(b"glTF") {
            let u = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().unwrap()) as usize;
            assert_eq!(u(4), 2, "glb version");
            assert_eq!(u(8), bytes.len(), "glb length");
            let json_len = u(12);
            assert_eq!(&bytes[16..20], b"JSON");
            assert_eq!(json_len % 4, 0, "JSON chunk padded to 4 bytes");
            let json = serde_json::from_slice(&bytes[20..20 + json_len]).unwrap();
            let b = 20 + json_len;
            let bin_len = u(b);
            assert_eq!(&bytes[b + 4..b + 8], b"BIN\0");
            let bin = bytes[b + 8..b + 8 + bin_len].to_vec();
            Gltf { json, bin }
        } else {
            let json: serde_json::Value = serde_json::from_slice(bytes).unwrap();
            let uri = json["buffers"][0]["uri"].as_str().unwrap();
            let data = uri
                .strip_prefix("data:application/octet-stream;base64,")
                .unwrap();
            let bin = unbase64(data);
            assert_eq!(
                bin.len() as u64,
                json["buffers"][0]["byteLength"].as_u64().unwrap()
            );
            Gltf { json, bin }
        }
    }

    /// An accessor's values as f64 (float, unsigned short or unsigned int components).
    fn accessor(&self, index: u64) -> (Vec<f64>, usize) {
        let a = &self.json["accessors"][index as usize];
        let view = &self.json["bufferViews"][a["bufferView"].as_u64().unwrap() as usize];
        let offset = view["byteOffset"].as_u64().unwrap_or(0) as usize
            + a["byteOffset"].as_u64().unwrap_or(0) as usize;
        let width = match a["type"].as_str().unwrap() {
            "SCALAR" => 1,
            "VEC3" => 3,
            "VEC4" => 4,
            t => panic!("accessor type {t}"),
        };
        let count = a["count"].as_u64().unwrap() as usize;
        let size = match a["componentType"].as_u64().unwrap() {
            5126 | 5125 => 4,
            5123 => 2,
            c => panic!("component type {c}"),
        };
        let component = a["componentType"].as_u64().unwrap();
        let bytes = &self.bin[offset..offset + count * width * size];
        let values = bytes
            .chunks_exact(size)
            .map(|c| match component {
                5126 => f32::from_le_bytes(c.try_into().unwrap()) as f64,
                5125 => u32::from_le_bytes(c.try_into().unwrap()) as f64,
                _ => u16::from_le_bytes(c.try_into().unwrap()) as f64,
            })
            .collect();
        (values, width)
    }

    /// The skinned mesh at key `key` of animation 0, by the glTF 2.0 specification.
    fn play(&self, key: usize) -> Vec<[f64; 3]> {
        let nodes = self.json["nodes"].as_array().unwrap();
        let mut trs: Vec<([f64; 3], [f64; 4], [f64; 3])> = nodes
            .iter()
            .map(|n| {
                let v = |k: &str, d: &[f64]| -> Vec<f64> {
                    n[k].as_array()
                        .map(|a| a.iter().map(|x| x.as_f64().unwrap()).collect())
                        .unwrap_or(d.to_vec())
                };
                let (t, r, s) = (
                    v("translation", &[0.0; 3]),
                    v("rotation", &[0.0, 0.0, 0.0, 1.0]),
                    v("scale", &[1.0; 3]),
                );
                (
                    [t[0], t[1], t[2]],
                    [r[0], r[1], r[2], r[3]],
                    [s[0], s[1], s[2]],
                )
            })
            .collect();
        let anim = &self.json["animations"][0];
        for c in anim["channels"].as_array().unwrap() {
            let sampler = &anim["samplers"][c["sampler"].as_u64().unwrap() as usize];
            assert_eq!(sampler["interpolation"], "LINEAR");
            let (out, w) = self.accessor(sampler["output"].as_u64().unwrap());
            let v = &out[key * w..(key + 1) * w];
            let node = c["target"]["node"].as_u64().unwrap() as usize;
            match c["target"]["path"].as_str().unwrap() {
                "translation" => trs[node].0 = [v[0], v[1], v[2]],
                "rotation" => trs[node].1 = [v[0], v[1], v[2], v[3]],
                "scale" => trs[node].2 = [v[0], v[1], v[2]],
                p => panic!("path {p}"),
            }
        }
        let local = |i: usize| -> [[f64; 4]; 4] {
            let (t, q, s) = trs[i];
            let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
            assert!((norm - 1.0).abs() < 1e-5, "unit quaternion, |q| = {norm}");
            let [x, y, z, w] = q;
            let r = [
                [
                    1.0 - 2.0 * (y * y + z * z),
                    2.0 * (x * y - z * w),
                    2.0 * (x * z + y * w),
                ],
                [
                    2.0 * (x * y + z * w),
                    1.0 - 2.0 * (x * x + z * z),
                    2.0 * (y * z - x * w),
                ],
                [
                    2.0 * (x * z - y * w),
                    2.0 * (y * z + x * w),
                    1.0 - 2.0 * (x * x + y * y),
                ],
            ];
            let mut m = [[0.0; 4]; 4];
            for a in 0..3 {
                for b in 0..3 {
                    m[a][b] = r[a][b] * s[b];
                }
                m[a][3] = t[a];
            }
            m[3][3] = 1.0;
            m
        };
        let mul = |a: &[[f64; 4]; 4], b: &[[f64; 4]; 4]| -> [[f64; 4]; 4] {
            std::array::from_fn(|r| {
                std::array::from_fn(|c| (0..4).map(|k| a[r][k] * b[k][c]).sum())
            })
        };
        let mut parent = vec![None; nodes.len()];
        for (i, n) in nodes.iter().enumerate() {
            for c in n["children"].as_array().into_iter().flatten() {
                parent[c.as_u64().unwrap() as usize] = Some(i);
            }
        }
        let world = |mut i: usize| {
            let mut m = local(i);
            while let Some(p) = parent[i] {
                m = mul(&local(p), &m);
                i = p;
            }
            m
        };
        let skin = &self.json["skins"][0];
        assert!(
            skin["inverseBindMatrices"].is_null(),
            "identity bind matrices"
        );
        let joints: Vec<[[f64; 4]; 4]> = skin["joints"]
            .as_array()
            .unwrap()
            .iter()
            .map(|j| world(j.as_u64().unwrap() as usize))
            .collect();
        let prim = &self.json["meshes"][0]["primitives"][0];
        let (pos, _) = self.accessor(prim["attributes"]["POSITION"].as_u64().unwrap());
        let mut out: Vec<[f64; 3]> = vec![[0.0; 3]; pos.len() / 3];
        for set in 0..2 {
            let (Some(j), Some(w)) = (
                prim["attributes"][format!("JOINTS_{set}")].as_u64(),
                prim["attributes"][format!("WEIGHTS_{set}")].as_u64(),
            ) else {
                continue;
            };
            let ((j, _), (w, _)) = (self.accessor(j), self.accessor(w));
            for (i, o) in out.iter_mut().enumerate() {
                let p = [pos[3 * i], pos[3 * i + 1], pos[3 * i + 2], 1.0];
                for k in 0..4 {
                    let m = &joints[j[4 * i + k] as usize];
                    for a in 0..3 {
                        o[a] += w[4 * i + k] * (0..4).map(|c| m[a][c] * p[c]).sum::<f64>();
                    }
                }
            }
        }
        out
    }
}

fn unbase64(text: &str) -> Vec<u8> {
    let value = |c: u8| -> u32 {
        match c {
            b'A'..=b'Z' => (c - b'A') as u32,
            b'a'..=b'z' => (c - b'a' + 26) as u32,
            b'0'..=b'9' => (c - b'0' + 52) as u32,
            b'+' => 62,
            b'/' => 63,
            _ => panic!("not base64: {c}"),
        }
    };
    let mut out = Vec::new();
    for chunk in text.as_bytes().chunks(4) {
        let pad = chunk.iter().filter(|&&c| c == b'=').count();
        let n = chunk
            .iter()
            .map(|&c| if c == b'=' { 0 } else { value(c) })
            .fold(0u32, |acc, v| acc << 6 | v);
        let bytes = [(n >> 16) as u8, (n >> 8) as u8, n as u8];
        out.extend_from_slice(&bytes[..3 - pad]);
    }
    out
}

fn affine(a: [[f64; 3]; 3], t: [f64; 3]) -> Affine {
    std::array::from_fn(|e| {
        let (r, c) = (e / 4, e % 4);
        (if c == 3 { t[r] } else { a[r][c] }) as f32
    })
}

/// A ground-truth rig over a bumpy grid: a rigid handle, a similarity (scaling) handle, an
/// affine handle with a reflection and non-uniform scale, and a shearing one; vertices with
/// one to `most` influences.
fn ground_truth(most: usize) -> (flatskin::Animation, flatskin::Rig) {
    let mesh = common::bumpy_grid(12, 8);
    let n = mesh.positions.len();
    let h = 4usize.max(most);
    let p = 9;
    let mut weights = vec![0f32; n * h];
    for i in 0..n {
        let k = 1 + i % most;
        for s in 0..k {
            weights[i * h + (i + s) % h] = 1.0 / k as f32;
        }
    }
    let mut transforms = Vec::new();
    for f in 0..p {
        let u = f as f64 / (p - 1) as f64;
        for j in 0..h {
            let r = rotation([0.6, 0.0, 0.8], 2.5 * u + j as f64);
            let t = [0.3 * u, -0.2 * u * j as f64, 0.1];
            let a = match j % 4 {
                0 => r,
                1 => r.map(|row| row.map(|x| x * (1.0 + 0.5 * u))),
                // det < 0: a mirror and non-uniform scale, rotated.
                2 => std::array::from_fn(|a| {
                    std::array::from_fn(|b| r[a][b] * [1.0 + u, -0.7, 1.3 - 0.5 * u][b])
                }),
                _ => std::array::from_fn(|a| {
                    std::array::from_fn(|b| r[a][b] + if a == 0 && b == 1 { 0.4 * u } else { 0.0 })
                }),
            };
            transforms.push(affine(a, t));
        }
    }
    let rig = flatskin::Rig::new(mesh.positions.clone(), h, weights, transforms).unwrap();
    let cache = flatskin::Cache {
        vertices: n,
        positions: rig.skin_all(),
        timing: flatskin::Timing {
            start_frame: 0.0,
            sample_rate: 1.0,
            fps: 30.0,
            frame_times: None,
        },
    };
    (flatskin::Animation::new(mesh, cache).unwrap(), rig)
}

/// The rig as a `.fsk` in float32 (the rig's own numbers).
fn fsk_of(animation: &flatskin::Animation, rig: &flatskin::Rig) -> Vec<u8> {
    let mut out = Vec::new();
    flatskin::encode(
        &mut out,
        RigData::Lossless(rig),
        animation.timing(),
        animation.triangles(),
        &flatskin::EncodeOptions::default(),
    )
    .unwrap();
    out
}

#[test]
fn export_plays_a_ground_truth_rig_by_the_specification() {
    for (most, packing) in [
        (4, flatskin::export::gltf::Packing::Glb),
        (6, flatskin::export::gltf::Packing::Gltf),
    ] {
        let (animation, rig) = ground_truth(most);
        let fsk = fsk_of(&animation, &rig);
        let (bytes, report) = flatskin::export::gltf::export(&fsk[..], packing).unwrap();
        let g = Gltf::read(&bytes);
        let h = rig.handles();
        // Rigid and similarity handles are one joint, the others two-node chains.
        let singles = (0..h).filter(|j| j % 4 < 2).count();
        assert_eq!(report.single_joints, singles, "K = {most}");
        assert_eq!(report.chains, h - singles);
        assert_eq!(report.joints, 1 + singles + 2 * (h - singles));
        assert_eq!(report.influence_slots, if most <= 4 { 4 } else { 8 });
        let prim = &g.json["meshes"][0]["primitives"][0]["attributes"];
        assert_eq!(prim["JOINTS_1"].is_null(), most <= 4);
        // Keys at the clip's times: 30 frames per second.
        let sampler = &g.json["animations"][0]["samplers"][0];
        let (times, _) = g.accessor(sampler["input"].as_u64().unwrap());
        let expected: Vec<f64> = (0..rig.frames()).map(|f| f as f64 / 30.0).collect();
        for (a, b) in times.iter().zip(&expected) {
            assert!((a - b).abs() < 1e-6, "key time {a} for {b}");
        }
        // The mirrored handle's chain carries a negative scale.
        let nodes = g.json["nodes"].as_array().unwrap();
        let mirrored = nodes.iter().position(|n| n["name"] == "handle 2").unwrap();
        let channel = g.json["animations"][0]["channels"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["target"]["node"] == mirrored && c["target"]["path"] == "scale")
            .unwrap();
        let out = g.json["animations"][0]["samplers"]
            [channel["sampler"].as_u64().unwrap() as usize]["output"]
            .as_u64()
            .unwrap();
        let (scales, _) = g.accessor(out);
        assert!(scales.chunks_exact(3).all(|s| s[0] * s[1] * s[2] < 0.0));
        // Every key plays the rig's frame.
        let d = animation.rest_bounds().diagonal();
        let mut frame = vec![[0f32; 3]; rig.vertices()];
        for f in 0..rig.frames() {
            rig.skin_frame(f, &mut frame);
            let played = g.play(f);
            let worst = played
                .iter()
                .zip(&frame)
                .map(|(a, b)| {
                    (0..3)
                        .map(|k| (a[k] - b[k] as f64).abs())
                        .fold(0.0, f64::max)
                })
                .fold(0.0, f64::max);
            assert!(
                worst <= 1e-5 * d,
                "K = {most}, key {f}: {worst} off ({} of the diagonal)",
                worst / d
            );
        }
    }
}

#[test]
fn export_refuses_what_gltf_cannot_carry_with_a_message() {
    let dir = tempfile::tempdir().unwrap();
    // Dense weights over 12 handles.
    let (animation, rig) = ground_truth(4);
    let mut w = vec![1.0 / 12.0; rig.vertices() * 12];
    w[0] = 1.0 / 12.0;
    let transforms: Vec<Affine> = (0..rig.frames())
        .flat_map(|f| std::iter::repeat_n(rig.frame_transforms(f)[0], 12))
        .collect();
    let dense = flatskin::Rig::new(rig.rest().to_vec(), 12, w, transforms).unwrap();
    let file = dir.path().join("dense.fsk");
    std::fs::write(&file, fsk_of(&animation, &dense)).unwrap();
    let err = flatskin_fails(&["export", s(&file), "-o", s(&dir.path().join("x.glb"))]);
    assert!(
        err.contains("dense.fsk")
            && err.contains("12 influences")
            && err.contains("--influences 4"),
        "{err}"
    );
    // Position layers.
    let clip = corpus("fox-skinned");
    let layered = dir.path().join("layer.fsk");
    flatskin_ok(&[
        "encode",
        s(&clip),
        "-o",
        s(&layered),
        "--target-erms",
        "0.1",
        "-q",
    ]);
    let err = flatskin_fails(&["export", s(&layered), "-o", s(&dir.path().join("x.glb"))]);
    assert!(
        err.contains("position layer") && err.contains("--handles"),
        "{err}"
    );
    // Not a .fsk; a bad output name; the output over the input.
    let junk = dir.path().join("junk.fsk");
    std::fs::write(&junk, b"not a container at all").unwrap();
    let err = flatskin_fails(&["export", s(&junk), "-o", s(&dir.path().join("x.glb"))]);
    assert!(err.contains("junk.fsk"), "{err}");
    let err = flatskin_fails(&["export", s(&file), "-o", s(&dir.path().join("x.obj"))]);
    assert!(err.contains(".glb"), "{err}");
    let named = dir.path().join("container-named.glb");
    std::fs::copy(&file, &named).unwrap();
    let err = flatskin_fails(&["export", s(&named), "-o", s(&named)]);
    assert!(err.contains("overwrite"), "{err}");
    assert_eq!(
        std::fs::read(&named).unwrap(),
        std::fs::read(&file).unwrap()
    );
    // Truncated files are errors, never panics.
    let bytes = fsk_of(&animation, &rig);
    for cut in [0, 12, bytes.len() / 3, bytes.len() / 2] {
        assert!(
            flatskin::export::gltf::export(&bytes[..cut], flatskin::export::gltf::Packing::Glb)
                .is_err()
        );
    }
}

/// Encodes the fox (a real 4-influence rig) with flatskin at K influences of `kind`, exports
/// it, and returns (the .fsk, the glTF file).
fn fox_export(dir: &Path, k: &str, kind: &str, ext: &str) -> (PathBuf, PathBuf) {
    let fsk = dir.join(format!("fox-{k}-{kind}.fsk"));
    let out = dir.join(format!("fox-{k}-{kind}.{ext}"));
    flatskin_ok(&[
        "encode",
        s(&corpus("fox-skinned")),
        "-o",
        s(&fsk),
        "--handles",
        "24",
        "--influences",
        k,
        "--transform",
        kind,
        "-q",
    ]);
    flatskin_ok(&["export", s(&fsk), "-o", s(&out)]);
    (fsk, out)
}

#[test]
fn khronos_validator_finds_no_errors() {
    let script = root().join("web/scripts/validate-gltf.mjs");
    if !root().join("web/node_modules/gltf-validator").is_dir() {
        return skip("gltf-validator not installed (run npm ci in web/)");
    }
    if Command::new("node").arg("--version").output().is_err() {
        return skip("node not found");
    }
    let dir = tempfile::tempdir().unwrap();
    for (k, kind, ext) in [
        ("4", "affine", "glb"),
        ("4", "rigid", "glb"),
        ("8", "affine", "gltf"),
    ] {
        let (_, file) = fox_export(dir.path(), k, kind, ext);
        let out = Command::new("node")
            .arg(&script)
            .arg(&file)
            .output()
            .unwrap();
        let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|_| {
            panic!("validator output: {}", String::from_utf8_lossy(&out.stderr))
        });
        assert_eq!(report["numErrors"], 0, "{}: {report}", file.display());
        assert_eq!(report["numWarnings"], 0, "{}: {report}", file.display());
        assert_eq!(report["info"]["hasSkins"], true);
        assert_eq!(report["info"]["animationCount"], 1);
    }
}

#[test]
fn blender_plays_the_export_as_flatskin_decodes_it() {
    let Some(python) = std::env::var_os("FLATSKIN_BLENDER_PYTHON") else {
        return skip("FLATSKIN_BLENDER_PYTHON (a Python with bpy 4.5) not set");
    };
    let dir = tempfile::tempdir().unwrap();
    for (k, kind, ext) in [
        ("4", "rigid", "glb"),
        ("4", "affine", "glb"),
        ("8", "similarity", "gltf"),
    ] {
        let (fsk, file) = fox_export(dir.path(), k, kind, ext);
        let played = dir.path().join("played.f32");
        let out = Command::new(&python)
            .arg(root().join("tests/blender/play_gltf.py"))
            .arg(&file)
            .arg(&played)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "blender: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let mut decoder = flatskin::Decoder::new(std::fs::File::open(&fsk).unwrap()).unwrap();
        let (n, p) = (decoder.header().vertices(), decoder.header().frames());
        let bytes = std::fs::read(&played).unwrap();
        assert_eq!(
            bytes.len(),
            p * n * 12,
            "Blender played {} floats",
            bytes.len() / 4
        );
        let blender: Vec<f32> = bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        let mut frame = vec![[0f32; 3]; n];
        let mut decoded = Vec::new();
        while decoder.next_frame(&mut frame).unwrap().is_some() {
            decoded.extend(frame.iter().flatten().copied());
        }
        let (lo, hi) =
            decoded
                .chunks_exact(3)
                .fold(([f32::MAX; 3], [f32::MIN; 3]), |(lo, hi), v| {
                    (
                        std::array::from_fn(|a| lo[a].min(v[a])),
                        std::array::from_fn(|a| hi[a].max(v[a])),
                    )
                });
        let d = (0..3)
            .map(|a| ((hi[a] - lo[a]) as f64).powi(2))
            .sum::<f64>()
            .sqrt();
        let worst = blender
            .iter()
            .zip(&decoded)
            .map(|(a, b)| (a - b).abs() as f64)
            .fold(0.0, f64::max);
        assert!(
            worst <= 1e-4 * d,
            "{}: Blender is {} of the diagonal off",
            file.display(),
            worst / d
        );
        eprintln!(
            "{}: Blender within {:.2e} of the diagonal",
            file.display(),
            worst / d
        );
    }
}

/// The README's quick-start clip, a cloth whose rest pose is exactly flat, encoded with the
/// defaults: every handle matrix in the file is invertible (the fit completes the direction
/// the sheet does not span), and the exported glTF has no joint scaled to zero on any axis
/// (a zero scale makes every engine's normals NaN, as the web demo's black cloth showed).
#[test]
fn a_flat_clip_exports_without_singular_joints() {
    let dir = tempfile::tempdir().unwrap();
    let fsk = dir.path().join("cloth.fsk");
    let glb = dir.path().join("cloth.glb");
    let clip = root().join("corpus/cloth-drape");
    flatskin_ok(&[
        "encode",
        clip.to_str().unwrap(),
        "-H",
        "8",
        "-o",
        fsk.to_str().unwrap(),
    ]);
    let file = std::fs::File::open(&fsk).unwrap();
    let mut d = flatskin::Decoder::new(std::io::BufReader::new(file)).unwrap();
    let mut matrices = vec![[0f32; 12]; d.header().handles()];
    while d.next_matrices(&mut matrices).unwrap().is_some() {
        for t in &matrices {
            let a = nalgebra::Matrix3::from_fn(|r, c| t[4 * r + c] as f64);
            let s = a.singular_values();
            assert!(s.min() > 1e-3 * s.max(), "a singular handle: {s:?}");
        }
    }
    flatskin_ok(&["export", fsk.to_str().unwrap(), "-o", glb.to_str().unwrap()]);
    let g = Gltf::read(&std::fs::read(&glb).unwrap());
    let mut scales = 0;
    for animation in g.json["animations"].as_array().unwrap() {
        for channel in animation["channels"].as_array().unwrap() {
            if channel["target"]["path"] != "scale" {
                continue;
            }
            let sampler = &animation["samplers"][channel["sampler"].as_u64().unwrap() as usize];
            let (values, _) = g.accessor(sampler["output"].as_u64().unwrap());
            scales += values.len();
            assert!(values.iter().all(|s| s.abs() > 1e-6), "a zero scale key");
        }
    }
    for node in g.json["nodes"].as_array().unwrap() {
        if let Some(s) = node["scale"].as_array() {
            assert!(s.iter().all(|x| x.as_f64().unwrap().abs() > 1e-6), "{node}");
        }
    }
    assert!(scales > 0, "the affine joints are animated by scale keys");
}
