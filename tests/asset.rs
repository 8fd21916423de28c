//! The whole asset (format 1.4): a textured, multi-animation glTF file survives `encode` and
//! `export` with no options (UVs, materials, images, every track at its own times), several
//! meshes become one asset, and the glTF reader's defects stay fixed. Expectations come from
//! the source file itself (its JSON and accessors, read here), never from flatskin's output.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{corpus, flatskin_fails, flatskin_ok, s, skip};

/// A glTF file's JSON and binary chunk (or its one data-URI buffer).
struct Gltf {
    json: serde_json::Value,
    bin: Vec<u8>,
}

impl Gltf {
    fn read(path: &Path) -> Gltf {
        let bytes = std::fs::read(path).unwrap();
        assert!(bytes.starts_with(b"glTF"), "a .glb");
        let u = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().unwrap()) as usize;
        let json_len = u(12);
        let json = serde_json::from_slice(&bytes[20..20 + json_len]).unwrap();
        let b = 20 + json_len;
        Gltf {
            json,
            bin: bytes[b + 8..b + 8 + u(b)].to_vec(),
        }
    }

    /// The bytes of buffer view `v`.
    fn view(&self, v: usize) -> &[u8] {
        let view = &self.json["bufferViews"][v];
        let start = view["byteOffset"].as_u64().unwrap_or(0) as usize;
        &self.bin[start..start + view["byteLength"].as_u64().unwrap() as usize]
    }

    /// Float accessor `a` (no sparse, tightly packed or strided), `width` a value.
    fn floats(&self, a: usize, width: usize) -> Vec<f32> {
        let acc = &self.json["accessors"][a];
        let view = acc["bufferView"].as_u64().unwrap() as usize;
        let stride = self.json["bufferViews"][view]["byteStride"]
            .as_u64()
            .map_or(4 * width, |s| s as usize);
        let offset = acc["byteOffset"].as_u64().unwrap_or(0) as usize;
        let bytes = self.view(view);
        let count = acc["count"].as_u64().unwrap() as usize;
        (0..count)
            .flat_map(|i| (0..width).map(move |c| (i, c)))
            .map(|(i, c)| {
                let at = offset + i * stride + 4 * c;
                f32::from_le_bytes(bytes[at..at + 4].try_into().unwrap())
            })
            .collect()
    }

    /// Every animation's name and the sorted union of its samplers' key times.
    fn animation_keys(&self) -> Vec<(String, Vec<f32>)> {
        self.json["animations"]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| {
                let mut keys: Vec<f32> = a["samplers"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .flat_map(|s| self.floats(s["input"].as_u64().unwrap() as usize, 1))
                    .collect();
                keys.sort_by(f32::total_cmp);
                keys.dedup();
                (a["name"].as_str().unwrap_or("").to_string(), keys)
            })
            .collect()
    }

    /// The distinct UV values (bit patterns) of TEXCOORD_0 over every primitive.
    fn uv_set(&self) -> std::collections::BTreeSet<(u32, u32)> {
        let mut set = std::collections::BTreeSet::new();
        for m in self.json["meshes"].as_array().unwrap() {
            for p in m["primitives"].as_array().unwrap() {
                let a = p["attributes"]["TEXCOORD_0"].as_u64().unwrap() as usize;
                for uv in self.floats(a, 2).chunks_exact(2) {
                    set.insert((uv[0].to_bits(), uv[1].to_bits()));
                }
            }
        }
        set
    }
}

/// `flatskin info FILE --json`.
fn info_json(fsk: &Path) -> serde_json::Value {
    serde_json::from_str(&flatskin_ok(&["info", s(fsk), "--json"])).unwrap()
}

/// The `name` of every object of the array `list`.
fn names(list: &serde_json::Value) -> Vec<&str> {
    list.as_array()
        .unwrap()
        .iter()
        .map(|t| t["name"].as_str().unwrap())
        .collect()
}

fn fox_glb() -> PathBuf {
    corpus("fox-skinned").join("Fox.glb")
}

#[test]
fn the_fox_survives_encode_and_export_with_no_options() {
    let dir = tempfile::tempdir().unwrap();
    let (fsk, glb) = (dir.path().join("fox.fsk"), dir.path().join("fox.glb"));
    flatskin_ok(&["encode", s(&fox_glb()), "-o", s(&fsk), "-q"]);
    flatskin_ok(&["export", s(&fsk), "-o", s(&glb)]);

    // What info says of the file: three tracks, one UV set, one material, one image.
    let info = info_json(&fsk);
    assert_eq!(names(&info["tracks"]), ["Survey", "Walk", "Run"], "{info}");
    assert_eq!(info["attributes"].as_array().unwrap().len(), 1, "{info}");
    assert_eq!(info["attributes"][0]["kind"], "uv");
    assert_eq!(info["materials"], serde_json::json!(["fox_material"]));
    assert_eq!(info["images"].as_array().unwrap().len(), 1);
    assert_eq!(info["version"], "1.4");

    // The export against the original: the same animations at the same key times, the same
    // UV values, material and image bytes.
    let (original, exported) = (Gltf::read(&fox_glb()), Gltf::read(&glb));
    assert_eq!(exported.animation_keys(), original.animation_keys());
    assert_eq!(exported.uv_set(), original.uv_set());
    assert_eq!(exported.json["materials"], original.json["materials"]);
    assert_eq!(exported.json["textures"], original.json["textures"]);
    assert_eq!(exported.json["samplers"], original.json["samplers"]);
    let image = |g: &Gltf| {
        let v = g.json["images"][0]["bufferView"].as_u64().unwrap() as usize;
        g.view(v).to_vec()
    };
    assert_eq!(image(&exported), image(&original), "the PNG, byte for byte");
    assert_eq!(exported.json["images"][0]["mimeType"], "image/png");
    let p = &exported.json["meshes"][0]["primitives"][0];
    assert_eq!(p["material"], 0);
    assert!(
        p["attributes"].get("JOINTS_1").is_none(),
        "4 influences: one set"
    );
}

#[test]
fn the_khronos_validator_accepts_the_whole_fox() {
    let root = PathBuf::from(common::ROOT);
    if !root.join("web/node_modules/gltf-validator").is_dir() {
        return skip("gltf-validator not installed (run npm ci in web/)");
    }
    let dir = tempfile::tempdir().unwrap();
    let (fsk, glb) = (dir.path().join("fox.fsk"), dir.path().join("fox.glb"));
    flatskin_ok(&["encode", s(&fox_glb()), "-o", s(&fsk), "-q"]);
    flatskin_ok(&["export", s(&fsk), "-o", s(&glb)]);
    let out = Command::new("node")
        .arg(root.join("web/scripts/validate-gltf.mjs"))
        .arg(&glb)
        .output()
        .unwrap();
    let report: serde_json::Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|_| panic!("validator: {}", String::from_utf8_lossy(&out.stderr)));
    assert_eq!(report["numErrors"], 0, "{report}");
    assert_eq!(report["info"]["animationCount"], 3, "{report}");
    assert_eq!(report["info"]["materialCount"], 1, "{report}");
}

/// A small glTF file written by hand: one binary buffer as a data URI.
#[derive(Default)]
struct Builder {
    bin: Vec<u8>,
    views: Vec<serde_json::Value>,
    accessors: Vec<serde_json::Value>,
}

impl Builder {
    fn floats(&mut self, values: &[f32], kind: &str, minmax: bool) -> usize {
        let width = match kind {
            "SCALAR" => 1,
            "VEC2" => 2,
            "VEC3" => 3,
            "VEC4" => 4,
            _ => 16,
        };
        let offset = self.bin.len();
        self.bin.extend(values.iter().flat_map(|x| x.to_le_bytes()));
        self.views.push(
            serde_json::json!({"buffer": 0, "byteOffset": offset, "byteLength": 4 * values.len()}),
        );
        let mut a = serde_json::json!({"bufferView": self.views.len() - 1, "componentType": 5126,
            "count": values.len() / width, "type": kind});
        if minmax {
            let lo: Vec<f32> = (0..width)
                .map(|c| {
                    values
                        .iter()
                        .skip(c)
                        .step_by(width)
                        .copied()
                        .fold(f32::INFINITY, f32::min)
                })
                .collect();
            let hi: Vec<f32> = (0..width)
                .map(|c| {
                    values
                        .iter()
                        .skip(c)
                        .step_by(width)
                        .copied()
                        .fold(f32::NEG_INFINITY, f32::max)
                })
                .collect();
            a["min"] = serde_json::json!(lo);
            a["max"] = serde_json::json!(hi);
        }
        self.accessors.push(a);
        self.accessors.len() - 1
    }

    fn raw_view(&mut self, bytes: &[u8]) -> usize {
        let offset = self.bin.len();
        self.bin.extend_from_slice(bytes);
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        self.views.push(
            serde_json::json!({"buffer": 0, "byteOffset": offset, "byteLength": bytes.len()}),
        );
        self.views.len() - 1
    }

    fn write(self, mut json: serde_json::Value, path: &Path) {
        const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
        let mut b64 = String::new();
        for c in self.bin.chunks(3) {
            let n = (c[0] as u32) << 16
                | (*c.get(1).unwrap_or(&0) as u32) << 8
                | *c.get(2).unwrap_or(&0) as u32;
            for k in 0..4 {
                if k <= c.len() {
                    b64.push(T[(n >> (18 - 6 * k) & 63) as usize] as char);
                } else {
                    b64.push('=');
                }
            }
        }
        json["asset"] = serde_json::json!({"version": "2.0"});
        json["buffers"] = serde_json::json!([{"byteLength": self.bin.len(),
            "uri": format!("data:application/octet-stream;base64,{b64}")}]);
        json["bufferViews"] = serde_json::json!(self.views);
        json["accessors"] = serde_json::json!(self.accessors);
        std::fs::write(path, serde_json::to_vec(&json).unwrap()).unwrap();
    }
}

/// A quad (two triangles, four vertices) at height `z`.
fn quad(b: &mut Builder, z: f32) -> (usize, usize) {
    let p = b.floats(
        &[0.0, 0.0, z, 1.0, 0.0, z, 1.0, 1.0, z, 0.0, 1.0, z],
        "VEC3",
        true,
    );
    let uv = b.floats(&[0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0, 1.0], "VEC2", false);
    (p, uv)
}

fn indices(b: &mut Builder) -> usize {
    let bytes: Vec<u8> = [0u16, 1, 2, 0, 2, 3]
        .iter()
        .flat_map(|i| i.to_le_bytes())
        .collect();
    let v = b.raw_view(&bytes);
    b.accessors.push(
        serde_json::json!({"bufferView": v, "componentType": 5123, "count": 6, "type": "SCALAR"}),
    );
    b.accessors.len() - 1
}

#[test]
fn uneven_key_times_are_kept_through_encode_and_export() {
    let dir = tempfile::tempdir().unwrap();
    let mut b = Builder::default();
    let (p, uv) = quad(&mut b, 0.0);
    let ix = indices(&mut b);
    // 40 keys 1/37.5 s apart with 0.2% jitter: not a rate.
    let keys: Vec<f32> = (0..40)
        .map(|k| (k as f32 + if k % 2 == 1 { 0.002 } else { 0.0 }) / 37.5)
        .collect();
    let moves: Vec<f32> = (0..40).flat_map(|k| [k as f32 * 0.1, 0.0, 0.0]).collect();
    let (input, output) = (
        b.floats(&keys, "SCALAR", true),
        b.floats(&moves, "VEC3", false),
    );
    let path = dir.path().join("jitter.gltf");
    b.write(
        serde_json::json!({
            "scene": 0, "scenes": [{"nodes": [0]}],
            "nodes": [{"name": "Slide", "mesh": 0}],
            "meshes": [{"primitives": [{"attributes": {"POSITION": p, "TEXCOORD_0": uv}, "indices": ix}]}],
            "animations": [{"name": "Slide", "samplers": [{"input": input, "output": output}],
                "channels": [{"sampler": 0, "target": {"node": 0, "path": "translation"}}]}]
        }),
        &path,
    );
    let (fsk, glb) = (dir.path().join("j.fsk"), dir.path().join("j.glb"));
    flatskin_ok(&["encode", s(&path), "-o", s(&fsk), "-H", "2", "-q"]);
    flatskin_ok(&["export", s(&fsk), "-o", s(&glb)]);
    let exported = Gltf::read(&glb).animation_keys();
    assert_eq!(exported, vec![("Slide".to_string(), keys)]);
}

#[test]
fn a_morph_channel_is_counted_against_the_mesh_of_its_node() {
    // Node 0's mesh has one morph target, node 1's three; node 1's weights channel has three
    // values a key (today's reader measured it against node 0's mesh and refused the file).
    let dir = tempfile::tempdir().unwrap();
    let mut b = Builder::default();
    let (p0, _) = quad(&mut b, 0.0);
    let (p1, _) = quad(&mut b, 5.0);
    let ix = indices(&mut b);
    let up = b.floats(&[0.0, 0.0, 1.0].repeat(4), "VEC3", true);
    let side = b.floats(&[1.0, 0.0, 0.0].repeat(4), "VEC3", true);
    let keys: Vec<f32> = (0..81).map(|k| k as f32 / 24.0).collect();
    let weights: Vec<f32> = (0..81)
        .flat_map(|k| [k as f32 / 80.0, 0.0, 1.0 - k as f32 / 80.0])
        .collect();
    let input = b.floats(&keys, "SCALAR", true);
    let output = b.floats(&weights, "SCALAR", false);
    let path = dir.path().join("morph.gltf");
    b.write(
        serde_json::json!({
            "scene": 0, "scenes": [{"nodes": [0, 1]}],
            "nodes": [{"name": "A", "mesh": 0}, {"name": "B", "mesh": 1}],
            "meshes": [
                {"primitives": [{"attributes": {"POSITION": p0}, "indices": ix, "targets": [{"POSITION": up}]}]},
                {"primitives": [{"attributes": {"POSITION": p1}, "indices": ix,
                    "targets": [{"POSITION": up}, {"POSITION": side}, {"POSITION": side}]}]}
            ],
            "animations": [{"samplers": [{"input": input, "output": output}],
                "channels": [{"sampler": 0, "target": {"node": 1, "path": "weights"}}]}]
        }),
        &path,
    );
    let loaded = flatskin::formats::read_cache(&path, &Default::default()).unwrap();
    // Only B moves: it is the asset; at key k its vertices are base + (k/80) up + (1 - k/80)
    // side.
    assert_eq!(loaded.cache.vertices, 4);
    assert_eq!(loaded.cache.frames(), 81);
    for k in [0usize, 40, 80] {
        let w = k as f32 / 80.0;
        let f = loaded.cache.frame(k);
        assert_eq!(f[0], [1.0 - w, 0.0, 5.0 + w], "frame {k}");
    }
    assert!(
        loaded
            .notes
            .iter()
            .any(|n| n.text().contains("left out") && n.text().contains('A'))
    );
}

/// A two-mesh character on one skin: body and hat, two materials, an embedded PNG.
fn write_character(dir: &Path, image: &[u8]) -> PathBuf {
    let mut b = Builder::default();
    let (p0, uv0) = quad(&mut b, 0.0);
    let (p1, uv1) = quad(&mut b, 1.0);
    let ix = indices(&mut b);
    let joints = {
        let bytes: Vec<u8> = [0u8, 1, 0, 0].repeat(4);
        let v = b.raw_view(&bytes);
        b.accessors.push(
            serde_json::json!({"bufferView": v, "componentType": 5121, "count": 4, "type": "VEC4"}),
        );
        b.accessors.len() - 1
    };
    let w0 = b.floats(&[1.0, 0.0, 0.0, 0.0].repeat(4), "VEC4", false);
    let w1 = b.floats(&[0.5, 0.5, 0.0, 0.0].repeat(4), "VEC4", false);
    let ibm = b.floats(
        &[
            1.0f32, 0., 0., 0., 0., 1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1.,
        ]
        .repeat(2),
        "MAT4",
        false,
    );
    let keys: Vec<f32> = (0..12).map(|k| k as f32 / 24.0).collect();
    let rot: Vec<f32> = (0..12)
        .flat_map(|k| {
            let a = k as f32 * 0.05;
            [0.0, (a / 2.0).sin(), 0.0, (a / 2.0).cos()]
        })
        .collect();
    let lift: Vec<f32> = (0..12).flat_map(|k| [0.0, k as f32 * 0.02, 0.0]).collect();
    let input = b.floats(&keys, "SCALAR", true);
    let (r, t) = (
        b.floats(&rot, "VEC4", false),
        b.floats(&lift, "VEC3", false),
    );
    let img = b.raw_view(image);
    let path = dir.join("character.gltf");
    b.write(
        serde_json::json!({
            "scene": 0, "scenes": [{"nodes": [0, 1, 2]}],
            "nodes": [{"name": "Body", "mesh": 0, "skin": 0}, {"name": "Hat", "mesh": 1, "skin": 0},
                {"name": "root", "children": [3]}, {"name": "head"}],
            "skins": [{"joints": [2, 3], "inverseBindMatrices": ibm}],
            "meshes": [
                {"name": "body", "primitives": [{"attributes": {"POSITION": p0, "TEXCOORD_0": uv0, "JOINTS_0": joints, "WEIGHTS_0": w0}, "indices": ix, "material": 0}]},
                {"name": "hat", "primitives": [{"attributes": {"POSITION": p1, "TEXCOORD_0": uv1, "JOINTS_0": joints, "WEIGHTS_0": w1}, "indices": ix, "material": 1}]}
            ],
            "materials": [{"name": "skin", "pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}},
                {"name": "felt", "pbrMetallicRoughness": {"baseColorFactor": [0.2, 0.3, 0.9, 1.0]}, "doubleSided": true}],
            "textures": [{"source": 0}],
            "images": [{"bufferView": img, "mimeType": "image/png"}],
            "animations": [
                {"name": "Turn", "samplers": [{"input": input, "output": r}], "channels": [{"sampler": 0, "target": {"node": 3, "path": "rotation"}}]},
                {"name": "Lift", "samplers": [{"input": input, "output": t}], "channels": [{"sampler": 0, "target": {"node": 2, "path": "translation"}}]}
            ]
        }),
        &path,
    );
    path
}

/// The smallest PNG signature and header a sniffer recognises.
const PNG: &[u8] = b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR\0\0\0\x01\0\0\0\x01\x08\x02\0\0\0\x90wS\xde";

#[test]
fn a_character_of_several_meshes_is_one_asset() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_character(dir.path(), PNG);
    let (fsk, glb) = (dir.path().join("c.fsk"), dir.path().join("c.glb"));
    flatskin_ok(&["encode", s(&path), "-o", s(&fsk), "-q"]);
    let info = info_json(&fsk);
    assert_eq!(info["vertices"], 8, "both meshes' vertices: {info}");
    assert_eq!(names(&info["meshes"]), ["Body", "Hat"]);
    assert_eq!(info["materials"], serde_json::json!(["skin", "felt"]));
    assert_eq!(info["tracks"].as_array().unwrap().len(), 2);
    flatskin_ok(&["export", s(&fsk), "-o", s(&glb)]);
    let g = Gltf::read(&glb);
    assert_eq!(names(&g.json["meshes"]), ["Body", "Hat"]);
    assert_eq!(g.json["meshes"][1]["primitives"][0]["material"], 1);
    assert_eq!(g.json["materials"][1]["doubleSided"], true);
    let v = g.json["images"][0]["bufferView"].as_u64().unwrap() as usize;
    assert_eq!(g.view(v), PNG);
    let tracks: Vec<String> = g.animation_keys().into_iter().map(|a| a.0).collect();
    assert_eq!(tracks, ["Turn", "Lift"]);
}

#[test]
fn bad_attributes_and_images_are_refused_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    // An image that is no PNG, JPEG, WebP or KTX2.
    let path = write_character(dir.path(), b"GIF89a not supported");
    let out = dir.path().join("bad.fsk");
    let e = flatskin_fails(&["encode", s(&path), "-o", s(&out), "-q"]);
    assert!(e.contains("character.gltf") && e.contains("image 0"), "{e}");
    assert!(!out.exists(), "nothing written");
    // A UV set whose count does not match its mesh.
    let mut b = Builder::default();
    let (p, _) = quad(&mut b, 0.0);
    let short_uv = b.floats(&[0.0, 0.0, 1.0, 0.0], "VEC2", false);
    let ix = indices(&mut b);
    let keys = b.floats(&[0.0, 1.0], "SCALAR", true);
    let moves = b.floats(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0], "VEC3", false);
    let path = dir.path().join("short-uv.gltf");
    b.write(
        serde_json::json!({
            "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
            "meshes": [{"primitives": [{"attributes": {"POSITION": p, "TEXCOORD_0": short_uv}, "indices": ix}]}],
            "animations": [{"samplers": [{"input": keys, "output": moves}],
                "channels": [{"sampler": 0, "target": {"node": 0, "path": "translation"}}]}]
        }),
        &path,
    );
    let e = flatskin_fails(&["encode", s(&path), "-o", s(&out), "-q"]);
    assert!(
        e.contains("short-uv.gltf")
            && e.contains("TEXCOORD_0")
            && e.contains("2 values for its 4 vertices"),
        "{e}"
    );
    assert!(!out.exists(), "nothing written");
    // A track without keys: an animation with no channels.
    let mut b = Builder::default();
    let (p, _) = quad(&mut b, 0.0);
    let ix = indices(&mut b);
    let path = dir.path().join("keyless.gltf");
    b.write(
        serde_json::json!({
            "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
            "meshes": [{"primitives": [{"attributes": {"POSITION": p}, "indices": ix}]}],
            "animations": [{"name": "Idle", "samplers": [], "channels": []}]
        }),
        &path,
    );
    let e = flatskin_fails(&["encode", s(&path), "-o", s(&out), "-q"]);
    assert!(
        e.contains("keyless.gltf") && e.contains("\"Idle\" has no keys"),
        "{e}"
    );
    assert!(!out.exists(), "nothing written");
}

#[test]
fn a_group_across_a_track_start_and_asset_chunks_in_a_1_3_file_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let fsk = dir.path().join("fox.fsk");
    flatskin_ok(&[
        "encode",
        s(&fox_glb()),
        "-o",
        s(&fsk),
        "-q",
        "-H",
        "8",
        "--lossless",
    ]);
    let file = std::fs::read(&fsk).unwrap();
    let decode = |bytes: &[u8]| -> Result<usize, String> {
        let mut d = flatskin::Decoder::new(bytes).map_err(|e| e.to_string())?;
        let mut frame = vec![[0f32; 3]; d.header().vertices()];
        let mut count = 0;
        loop {
            match d.next_frame(&mut frame) {
                Ok(Some(_)) => count += 1,
                Ok(None) => return Ok(count),
                Err(e) => return Err(format!("after {count} frames: {e}")),
            }
        }
    };
    assert_eq!(decode(&file), Ok(126));
    // Marked 1.3, the asset chunks are an error.
    let mut old = file.clone();
    old[10..12].copy_from_slice(&3u16.to_le_bytes());
    let e = decode(&old).unwrap_err();
    assert!(e.contains("trak") && e.contains("1.3"), "{e}");
    // Tracks whose second starts at frame 70, inside the group of frames 64..80.
    let mut edit = |kind: &[u8; 4], payload: &[u8]| -> Option<([u8; 4], Vec<u8>)> {
        if kind != b"trak" {
            return Some((*kind, payload.to_vec()));
        }
        let tracks = vec![
            flatskin::player::Track::new(
                "a",
                0,
                70,
                flatskin::player::TrackTiming::Uniform {
                    fps: 24.0,
                    start: 0.0,
                },
            )
            .unwrap(),
            flatskin::player::Track::new(
                "b",
                70,
                56,
                flatskin::player::TrackTiming::Uniform {
                    fps: 24.0,
                    start: 0.0,
                },
            )
            .unwrap(),
        ];
        struct Z;
        impl flatskin::player::stream::Compress for Z {
            fn compress(&mut self, raw: &[u8]) -> std::io::Result<Vec<u8>> {
                zstd::bulk::compress(raw, 3)
            }
        }
        Some((
            *kind,
            flatskin::player::asset::encode_tracks(&tracks, &mut Z).unwrap(),
        ))
    };
    let crossed = common::fsk_rebuild(&file, &mut edit);
    let e = decode(&crossed).unwrap_err();
    assert!(e.contains("crosses the start of track \"b\""), "{e}");
    assert!(
        e.starts_with("after 64 frames"),
        "the frames before it first: {e}"
    );
}

#[test]
fn decode_track_writes_one_track_at_its_own_frames() {
    let dir = tempfile::tempdir().unwrap();
    let fsk = dir.path().join("fox.fsk");
    flatskin_ok(&["encode", s(&fox_glb()), "-o", s(&fsk), "-q"]);
    let (all, walk) = (dir.path().join("all.pc2"), dir.path().join("walk.pc2"));
    flatskin_ok(&["decode", s(&fsk), "-o", s(&all)]);
    flatskin_ok(&["decode", s(&fsk), "--track", "Walk", "-o", s(&walk)]);
    let (all, walk) = (
        flatskin::formats::read_pc2(&all).unwrap(),
        flatskin::formats::read_pc2(&walk).unwrap(),
    );
    // Walk is the original's second animation: after Survey's keys.
    let survey = Gltf::read(&fox_glb()).animation_keys()[0].1.len();
    let frames = Gltf::read(&fox_glb()).animation_keys()[1].1.len();
    assert_eq!(walk.frames(), frames);
    let n = all.vertices;
    assert_eq!(
        walk.positions,
        all.positions[survey * n..(survey + frames) * n]
    );
    let e = flatskin_fails(&[
        "decode",
        s(&fsk),
        "--track",
        "Trot",
        "-o",
        s(&dir.path().join("x.pc2")),
    ]);
    assert!(
        e.contains("no track \"Trot\"") && e.contains("Survey, Walk, Run"),
        "{e}"
    );
}

#[test]
fn blender_sees_the_foxs_uvs_material_image_and_three_actions() {
    let Some(python) = std::env::var_os("FLATSKIN_BLENDER_PYTHON") else {
        return skip("FLATSKIN_BLENDER_PYTHON (a Python with bpy 4.5) not set");
    };
    let dir = tempfile::tempdir().unwrap();
    let (fsk, glb) = (dir.path().join("fox.fsk"), dir.path().join("fox.glb"));
    flatskin_ok(&["encode", s(&fox_glb()), "-o", s(&fsk), "-q"]);
    flatskin_ok(&["export", s(&fsk), "-o", s(&glb)]);
    let script = PathBuf::from(common::ROOT).join("tests/blender/inspect_gltf.py");
    let seen = |file: &Path| -> serde_json::Value {
        let out = Command::new(&python)
            .arg(&script)
            .arg(file)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "blender: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = String::from_utf8_lossy(&out.stdout);
        serde_json::from_str(text.lines().last().unwrap()).unwrap()
    };
    let (original, exported) = (seen(&fox_glb()), seen(&glb));
    // The same UV layer values, material with its image texture, image and actions.
    assert_eq!(exported, original);
    assert_eq!(
        original["actions"].as_array().unwrap().len(),
        3,
        "{original}"
    );
    assert_eq!(original["materials"][0]["textured"], true);
}

#[test]
fn an_obj_rest_mesh_brings_its_uvs_and_material_names_to_the_file_and_the_export() {
    let dir = tempfile::tempdir().unwrap();
    let clip = dir.path().join("clip");
    std::fs::create_dir(&clip).unwrap();
    // A strip of two quads (6 vertices), textured, two materials.
    std::fs::write(
        clip.join("mesh.obj"),
        "mtllib strip.mtl\nv 0 0 0\nv 1 0 0\nv 2 0 0\nv 0 1 0\nv 1 1 0\nv 2 1 0\n\
         vt 0 0\nvt 0.5 0\nvt 1 0\nvt 0 1\nvt 0.5 1\nvt 1 1\n\
         usemtl red\nf 1/1 2/2 5/5 4/4\nusemtl blue\nf 2/2 3/3 6/6 5/5\n",
    )
    .unwrap();
    let mut coords = Vec::new();
    for p in 0..8 {
        for (x, y) in [
            (0.0, 0.0),
            (1.0, 0.0),
            (2.0, 0.0),
            (0.0, 1.0),
            (1.0, 1.0),
            (2.0, 1.0),
        ] {
            let bend = if x > 1.5 { 0.1 * p as f32 } else { 0.0 };
            coords.extend([x, y, bend]);
        }
    }
    std::fs::write(clip.join("frames.pc2"), common::pc2_bytes(6, 8, &coords)).unwrap();
    let (fsk, glb) = (dir.path().join("s.fsk"), dir.path().join("s.glb"));
    flatskin_ok(&[
        "encode",
        s(&clip),
        "-o",
        s(&fsk),
        "-H",
        "2",
        "--influences",
        "2",
        "-q",
    ]);
    let info = info_json(&fsk);
    assert_eq!(
        info["materials"],
        serde_json::json!(["red", "blue"]),
        "{info}"
    );
    assert_eq!(info["attributes"][0]["kind"], "uv");
    assert_eq!(info["attributes"][0]["values"], 6);
    flatskin_ok(&["export", s(&fsk), "-o", s(&glb)]);
    let g = Gltf::read(&glb);
    let prims = g.json["meshes"][0]["primitives"].as_array().unwrap();
    assert_eq!(prims.len(), 2, "one primitive per material");
    // OBJ's v is up, glTF's down: vt (0.5, 1) is (0.5, 0).
    assert!(g.uv_set().contains(&(0.5f32.to_bits(), 0f32.to_bits())));
    assert!(g.uv_set().contains(&(1f32.to_bits(), 1f32.to_bits())));
}

/// `x` in units of 1e-5, rounded: how UVs are compared with Blender's (which rounds to 5
/// places).
fn rounded(x: f64) -> i64 {
    (x * 1e5).round() as i64
}

/// Per mesh of `asset`, its distinct UV values rounded to 1e-5 (glTF's convention).
fn uvs_by_mesh(
    asset: &flatskin::player::Asset,
) -> std::collections::BTreeMap<String, std::collections::BTreeSet<(i64, i64)>> {
    let uv = asset
        .attributes()
        .iter()
        .find(|a| a.kind().is_texcoord())
        .expect("a UV set");
    // glTF's V down, whichever way the file keeps it.
    let values = uv.texcoords(true).unwrap();
    let parts = asset.parts().expect("meshes");
    let mut out =
        std::collections::BTreeMap::<String, std::collections::BTreeSet<(i64, i64)>>::new();
    for c in 0..uv.corners().len() {
        let mesh = parts.names()[parts.face_mesh()[c / 3] as usize].clone();
        let i = 2 * uv.corners()[c] as usize;
        let v = &values[i..i + 2];
        out.entry(mesh)
            .or_default()
            .insert((rounded(v[0] as f64), rounded(v[1] as f64)));
    }
    out
}

/// Triangles per material name of `asset`.
fn triangles_by_material(
    asset: &flatskin::player::Asset,
) -> std::collections::BTreeMap<String, usize> {
    let doc: serde_json::Value =
        serde_json::from_str(asset.materials().expect("materials")).unwrap();
    let mut out = std::collections::BTreeMap::new();
    for &m in asset.parts().unwrap().face_material() {
        let name = doc["materials"][m as usize]["name"]
            .as_str()
            .unwrap_or("none")
            .to_string();
        *out.entry(name).or_insert(0) += 1;
    }
    out
}

#[test]
fn a_blender_character_reads_from_gltf_alembic_and_usd_with_its_uvs_and_materials() {
    let dir = PathBuf::from(common::ROOT).join("tests/data/blender");
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("asset.json")).unwrap()).unwrap();
    // Blender's UVs (origin bottom-left) in glTF's convention: (u, 1 - v).
    let blender = |mesh: &str| -> std::collections::BTreeSet<(i64, i64)> {
        meta["meshes"][mesh]["uv"]
            .as_array()
            .unwrap()
            .iter()
            .map(|uv| {
                let (u, v) = (uv[0].as_f64().unwrap(), uv[1].as_f64().unwrap());
                (rounded(u), rounded(1.0 - v))
            })
            .collect()
    };
    let read = |file: &str, object: Option<&str>| {
        let options = flatskin::ReadOptions {
            object: object.map(str::to_string),
            ..Default::default()
        };
        flatskin::formats::read_cache(&dir.join(file), &options)
            .unwrap_or_else(|e| panic!("{e}"))
            .asset
    };
    // glTF: both meshes in one asset, every action a track, the image.
    let gltf = read("asset.glb", None);
    let uvs = uvs_by_mesh(&gltf);
    assert_eq!(uvs["Body"], blender("Body"), "glTF Body UVs");
    assert_eq!(uvs["Hat"], blender("Hat"), "glTF Hat UVs");
    let tracks: Vec<&str> = gltf.tracks().iter().map(|t| t.name()).collect();
    assert_eq!(tracks, ["BodyBob", "HatSpin"]);
    assert_eq!(gltf.images().len(), 1);
    let by_material = triangles_by_material(&gltf);
    // The cube's 6 faces: 3 of Skin, 3 of Cloth, 2 triangles each; the cone's are Felt.
    assert_eq!(
        (by_material["Skin"], by_material["Cloth"]),
        (6, 6),
        "{by_material:?}"
    );
    assert!(by_material["Felt"] > 0);
    // Alembic and USD (text and crate): the Body's UVs and its two materials, the Hat's UVs.
    for file in ["asset.abc", "asset.usda", "asset.usdc"] {
        let body = read(file, Some("Body"));
        assert_eq!(
            uvs_by_mesh(&body)["Body"],
            blender("Body"),
            "{file} Body UVs"
        );
        let by_material = triangles_by_material(&body);
        assert_eq!(
            (by_material["Skin"], by_material["Cloth"]),
            (6, 6),
            "{file}: {by_material:?}"
        );
        let hat = read(file, Some("Hat"));
        assert_eq!(uvs_by_mesh(&hat)["Hat"], blender("Hat"), "{file} Hat UVs");
        if file == "asset.abc" {
            // Blender's Alembic writer stores face-varying normals: unit vectors, a cube's six.
            let n = body
                .attributes()
                .iter()
                .find(|a| a.kind() == flatskin::player::AttributeKind::Normal)
                .expect("N");
            let distinct: std::collections::BTreeSet<[i64; 3]> = (0..n.corners().len())
                .map(|c| {
                    n.corner(c)
                        .iter()
                        .map(|x| x.round() as i64)
                        .collect::<Vec<_>>()
                        .try_into()
                        .unwrap()
                })
                .collect();
            assert_eq!(distinct.len(), 6, "{distinct:?}");
        }
        // Without --object, both moving meshes are one asset, each with its own UVs.
        let whole = read(file, None);
        let uvs = uvs_by_mesh(&whole);
        assert_eq!(
            (&uvs["Body"], &uvs["Hat"]),
            (&blender("Body"), &blender("Hat")),
            "{file}"
        );
        let by_material = triangles_by_material(&whole);
        assert_eq!(
            (by_material["Skin"], by_material["Cloth"]),
            (6, 6),
            "{file}: {by_material:?}"
        );
        assert!(
            by_material.get("Felt") > Some(&0),
            "{file}: {by_material:?}"
        );
    }
}

#[test]
fn usd_composition_arcs_parse_and_are_named_as_not_followed() {
    // Valid syntax that the text reader refused ("expected metadata", "expected ']'").
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("composed.usda");
    std::fs::write(
        &path,
        "#usda 1.0\n(\n    upAxis = \"Y\"\n)\n\ndef Xform \"World\" (\n    prepend references = @a.usd@</t>\n)\n{\n\
         def Mesh \"Tri\" (\n        payload = @a.usd@</M>\n    )\n    {\n        int[] faceVertexCounts = [3]\n\
         int[] faceVertexIndices = [0, 1, 2]\n\
         point3f[] points.timeSamples = { 1: [(0, 0, 0), (1, 0, 0), (0, 1, 0)], 2: [(0, 0, 1), (1, 0, 1), (0, 1, 1)] }\n    }\n\
         def Xform \"Props\" (\n        references = [@a.usd@</t> (offset = 2), @b.usd@, @@@c d.usd@@@]\n    )\n    {\n    }\n}\n",
    )
    .unwrap();
    let loaded =
        flatskin::formats::read_cache(&path, &Default::default()).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!((loaded.cache.vertices, loaded.cache.frames()), (3, 2));
    assert!(
        loaded
            .notes
            .iter()
            .any(|n| n.text().contains("composition is not followed")
                && n.text().contains("/World/Props (references)")
                && n.text().contains("/World/Tri (payload)")),
        "{:?}",
        loaded.notes
    );
}

#[test]
fn normals_turn_with_the_positions_under_up() {
    let glb = PathBuf::from(common::ROOT).join("tests/data/blender/asset.glb");
    let read = |up| {
        let options = flatskin::ReadOptions {
            up,
            ..Default::default()
        };
        flatskin::formats::load_animation(
            &flatskin::Input::Files {
                rest: None,
                frames: glb.clone(),
            },
            &options,
        )
        .unwrap()
        .into_animation()
    };
    let (y, z) = (read(None), read(Some(flatskin::formats::UpAxis::Z)));
    let normals = |a: &flatskin::Animation| {
        a.asset()
            .attributes()
            .iter()
            .find(|x| x.kind() == flatskin::player::AttributeKind::Normal)
            .expect("NORMAL")
            .values()
            .to_vec()
    };
    let turned: Vec<f32> = normals(&y)
        .chunks_exact(3)
        .flat_map(|v| {
            flatskin::formats::UpAxis::Y.rotate(flatskin::formats::UpAxis::Z, [v[0], v[1], v[2]])
        })
        .collect();
    assert_eq!(normals(&z), turned);
    assert_ne!(normals(&z), normals(&y));
}
