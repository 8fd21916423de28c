//! Scene-file readers (Alembic, glTF, USD) against what their writers stored: a Maya-written
//! Alembic file read by Blender's own importer (shared corpus), and files Blender 4.5 wrote
//! from scenes whose evaluated positions it recorded (tests/data/blender, made by
//! tests/blender/make_fixtures.py). Plus mutated files: errors, never panics.

use crate::common;

use std::path::{Path, PathBuf};

use common::*;
use flatskin::Aabb;
use flatskin::formats::{self, FormatError, ReadOptions, UpAxis};

fn fixture(name: &str) -> PathBuf {
    Path::new(common::ROOT)
        .join("tests/data/blender")
        .join(name)
}

/// Little-endian float32 triples.
fn f32_triples(path: &Path) -> Vec<[f32; 3]> {
    let b = std::fs::read(path).unwrap();
    b.chunks_exact(12)
        .map(|c| {
            let f = |j: usize| f32::from_le_bytes(c[j..j + 4].try_into().unwrap());
            [f(0), f(4), f(8)]
        })
        .collect()
}

/// Largest distance between corresponding positions, over the reference's bounding-box
/// diagonal.
fn relative_error(got: &[[f32; 3]], want: &[[f32; 3]]) -> f64 {
    assert_eq!(got.len(), want.len(), "position count");
    let diagonal = Aabb::of(want).unwrap().diagonal();
    let worst = got
        .iter()
        .zip(want)
        .map(|(a, b)| {
            ((a[0] - b[0]) as f64)
                .hypot((a[1] - b[1]) as f64)
                .hypot((a[2] - b[2]) as f64)
        })
        .fold(0.0, f64::max);
    worst / diagonal
}

fn read(path: &Path, object: Option<&str>, up: Option<UpAxis>) -> formats::LoadedCache {
    let options = ReadOptions {
        object: object.map(str::to_string),
        up,
        ..ReadOptions::default()
    };
    formats::read_cache(path, &options).unwrap_or_else(|e| panic!("{e}"))
}

/// Triangles as sets of rotations (a triangle's first corner is arbitrary, its orientation is
/// not), sorted.
fn canonical(triangles: &[[u32; 3]]) -> Vec<[u32; 3]> {
    let mut t: Vec<[u32; 3]> = triangles
        .iter()
        .map(|&[a, b, c]| {
            let r = [[a, b, c], [b, c, a], [c, a, b]];
            *r.iter().min().unwrap()
        })
        .collect();
    t.sort();
    t
}

/// The mutation tests' xorshift generator.
struct Xorshift(u64);

impl Xorshift {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
}

/// Reads `rounds` mutations of the fixture `name` (each made by `mutate` from the round and the
/// generator) through the reader its extension picks: each reads or is refused with an error
/// naming the file, none panics. Returns how many were refused.
fn refused_mutations(
    name: &str,
    rounds: usize,
    seed: u64,
    mutate: impl Fn(usize, &mut Vec<u8>, &mut Xorshift),
) -> usize {
    let dir = tempfile::tempdir().unwrap();
    let good = std::fs::read(fixture(name)).unwrap();
    let extension = Path::new(name).extension().unwrap().to_str().unwrap();
    let p = dir.path().join(format!("m.{extension}"));
    let mut r = Xorshift(seed);
    let mut refused = 0;
    for round in 0..rounds {
        let mut b = good.clone();
        mutate(round, &mut b, &mut r);
        std::fs::write(&p, &b).unwrap();
        if let Err(e) = formats::read_cache(&p, &ReadOptions::default()) {
            refused += 1;
            assert!(
                matches!(e, FormatError::Invalid { .. } | FormatError::Io { .. }),
                "{e}"
            );
            assert!(e.to_string().contains(&format!("m.{extension}")), "{e}");
        }
    }
    refused
}

/// A mutation of a binary file: flipped bits, a wild u64 (a count, an offset, a size, a value
/// representation: aligned or not), a truncation, or a wild u32 (a header's info, a name size).
fn binary_mutation(round: usize, b: &mut Vec<u8>, r: &mut Xorshift) {
    let len = b.len() as u64;
    match round % 5 {
        0 => {
            for _ in 0..1 + r.next() % 4 {
                let i = (r.next() % len) as usize;
                b[i] ^= 1 << (r.next() % 8);
            }
        }
        1 | 2 => {
            let i = if round % 5 == 1 {
                8 * (r.next() % (len / 8)) as usize
            } else {
                (r.next() % (len - 8)) as usize
            };
            let v = match r.next() % 5 {
                0 => u64::MAX >> (r.next() % 64),
                1 => r.next() % len,
                2 => (1 << 63) | (r.next() % len),
                _ => r.next(),
            };
            b[i..i + 8].copy_from_slice(&v.to_le_bytes());
        }
        3 => b.truncate((r.next() % len) as usize),
        _ => {
            let i = (r.next() % (len - 4)) as usize;
            let v = r.next() as u32 >> (r.next() % 32);
            b[i..i + 4].copy_from_slice(&v.to_le_bytes());
        }
    }
}

mod alembic {
    use super::*;

    #[test]
    fn maya_file_reads_as_blenders_importer_reads_it() {
        let Some(clip) = shared_clip("maya-bone-anim") else {
            return;
        };
        let loaded = read(&clip.join("anim.abc"), None, None);
        let reference = formats::read_pc2(&clip.join("frames.pc2")).unwrap();
        assert_eq!(loaded.cache.vertices, 754);
        assert_eq!(loaded.cache.frames(), 400);
        let e = relative_error(&loaded.cache.positions, &reference.positions);
        assert!(e < 1e-5, "positions off by {e:e} of the diagonal");
        // Faces as Blender's importer turned them (counter-clockwise), fanned like an OBJ.
        let obj = formats::read_obj(&clip.join("mesh.obj")).unwrap();
        let mesh = loaded.first_mesh.unwrap();
        assert_eq!(canonical(&mesh.triangles), canonical(&obj.triangles));
        assert_eq!(loaded.up, Some(UpAxis::Y));
        // Maya's 24 fps from frame 1.
        let t = &loaded.cache.timing;
        assert_eq!((t.start_frame, t.sample_rate, t.fps), (1.0, 1.0, 24.0));
    }

    #[test]
    fn blender_file_with_animated_parents_and_two_meshes() {
        let abc = fixture("blender.abc");
        // Both meshes move: by default they are one asset, the cube's vertices first (paths
        // in order), and a note names them.
        let both = read(&abc, None, None);
        assert_eq!(both.cache.vertices, 8 + 74);
        let names = both.asset.parts().unwrap().names().to_vec();
        assert_eq!(names, ["Box", "Blob"]);
        assert!(
            both.notes
                .iter()
                .any(|n| n.text().contains("/Box/Box") && n.text().contains("one asset")),
            "{:?}",
            both.notes
        );
        // The sphere under an animated, non-uniformly scaled Empty, with an animated shape
        // key: P animated and two transforms.
        let loaded = read(&abc, Some("Blob"), None);
        let want = f32_triples(&fixture("blender.Blob.yup.f32"));
        let e = relative_error(&loaded.cache.positions, &want);
        assert!(e < 1e-5, "Blob off by {e:e}");
        let blob_in_both: Vec<[f32; 3]> = (0..12)
            .flat_map(|f| both.cache.frame(f)[8..].to_vec())
            .collect();
        assert_eq!(
            blob_in_both, loaded.cache.positions,
            "the asset holds the Blob as read alone"
        );
        // The cube: one P sample, moved by its Xform over 12 frames.
        let loaded = read(&abc, Some("Box"), None);
        assert_eq!(loaded.cache.frames(), 12);
        let want = f32_triples(&fixture("blender.Box.yup.f32"));
        let e = relative_error(&loaded.cache.positions, &want);
        assert!(e < 1e-5, "Box off by {e:e}");
        // Blender's own Z-up coordinates, by turning the file's Y up to Z.
        let loaded = read(&abc, Some("/Rig/Blob/Blob"), Some(UpAxis::Z));
        let want = f32_triples(&fixture("blender.Blob.zup.f32"));
        let e = relative_error(&loaded.cache.positions, &want);
        assert!(e < 1e-5, "Blob (Z up) off by {e:e}");
        assert_eq!(loaded.first_mesh.unwrap().positions, loaded.cache.frame(0));
        let t = &loaded.cache.timing;
        assert_eq!((t.start_frame, t.fps), (1.0, 24.0));
    }

    #[test]
    fn a_missing_object_is_named_with_the_ones_there_are() {
        let options = ReadOptions {
            object: Some("Nope".into()),
            ..ReadOptions::default()
        };
        let e = formats::read_cache(&fixture("blender.abc"), &options)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("blender.abc")
                && e.contains("\"Nope\"")
                && e.contains("/Box/Box (8 vertices)"),
            "{e}"
        );
    }

    #[test]
    fn encodes_straight_from_the_file() {
        // Each writer's file encodes as it is, and decodes near what Blender evaluated.
        let dir = tempfile::tempdir().unwrap();
        for (file, extra, reference) in [
            ("blender.abc", None, "blender.Blob.yup.f32"),
            ("blender.usda", None, "blender.Blob.zup.f32"),
            ("blender.usdc", None, "blender.Blob.zup.f32"),
            (
                "blender_morph.glb",
                Some("--animation=all"),
                "blender.Blob.yup.f32",
            ),
        ] {
            let out = dir.path().join(format!("{file}.fsk"));
            let back = dir.path().join(format!("{file}.pc2"));
            let input = fixture(file);
            let mut args = vec!["encode", s(&input), "-o", s(&out), "-q"];
            args.extend(extra);
            // Each file holds Box and Blob, both moving: the Blob alone.
            args.push("--object=Blob");
            flatskin_ok(&args);
            flatskin_ok(&["decode", s(&out), "-o", s(&back)]);
            let decoded = formats::read_pc2(&back).unwrap();
            let want = f32_triples(&fixture(reference));
            let e = if file.ends_with(".glb") {
                let options = ReadOptions {
                    animation: Some("all".into()),
                    object: Some("Blob".into()),
                    ..ReadOptions::default()
                };
                let exact = formats::read_cache(&input, &options).unwrap();
                matched_error_of(&decoded, exact.cache.frame(0), &want, 74)
            } else {
                relative_error(&decoded.positions, &want)
            };
            assert!(
                e < 0.02,
                "{file}: decoded {e:e} of the diagonal from Blender's positions"
            );
        }
        // And the writer's refusal to overwrite its input holds for .abc too.
        let e = flatskin_fails(&[
            "convert",
            s(&fixture("blender.abc")),
            "-o",
            s(&fixture("blender.abc")),
        ]);
        assert!(!e.is_empty());
    }

    #[test]
    fn broken_files_get_errors_naming_them() {
        let dir = tempfile::tempdir().unwrap();
        let good = std::fs::read(fixture("blender.abc")).unwrap();
        let cases: Vec<(&str, Vec<u8>, &str)> = vec![
            ("empty.abc", Vec::new(), "truncated"),
            (
                "hdf5.abc",
                b"\x89HDF\r\n\x1a\n and then some".to_vec(),
                "HDF5",
            ),
            (
                "text.abc",
                b"not an alembic file at all".to_vec(),
                "signature",
            ),
            (
                "unfinished.abc",
                {
                    let mut b = good.clone();
                    b[5] = 0;
                    b
                },
                "did not close",
            ),
            ("half.abc", good[..good.len() / 2].to_vec(), "malformed"),
        ];
        for (name, bytes, says) in cases {
            let p = dir.path().join(name);
            std::fs::write(&p, bytes).unwrap();
            let e = formats::read_cache(&p, &ReadOptions::default())
                .unwrap_err()
                .to_string();
            assert!(e.contains(name) && e.contains(says), "{name}: {e}");
        }
    }

    #[test]
    fn thousands_of_mutations_never_panic() {
        let refused = refused_mutations("blender.abc", 3000, 0x2545f4914f6cdd1d, binary_mutation);
        assert!(
            refused > 1000,
            "only {refused} of 3000 mutations were refused"
        );
    }
}

/// The reference's frames for each read vertex: glTF writers split vertices by corner
/// attributes and reorder them, so each read vertex is matched to the reference vertex nearest
/// to it in the first frame (within 1e-6 of the diagonal: copies share one trajectory), then
/// every frame is compared.
fn matched_error(got: &formats::LoadedCache, want: &[[f32; 3]], vertices: usize) -> f64 {
    matched_error_of(&got.cache, got.cache.frame(0), want, vertices)
}

/// [`matched_error`] of `cache`'s frames, the vertices matched by `first` (the exact first
/// frame, when `cache` is a lossy copy).
fn matched_error_of(
    cache: &flatskin::Cache,
    first: &[[f32; 3]],
    want: &[[f32; 3]],
    vertices: usize,
) -> f64 {
    let frames = want.len() / vertices;
    assert_eq!(cache.frames(), frames, "frames");
    let diagonal = Aabb::of(want).unwrap().diagonal();
    let d = |a: [f32; 3], b: [f32; 3]| {
        ((a[0] - b[0]) as f64)
            .hypot((a[1] - b[1]) as f64)
            .hypot((a[2] - b[2]) as f64)
    };
    let mut worst = 0.0f64;
    for (j, &p) in first.iter().enumerate() {
        let (i, gap) = (0..vertices)
            .map(|i| (i, d(p, want[i])))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        assert!(
            gap < 1e-6 * diagonal,
            "vertex {j} is no reference vertex ({gap:e} away)"
        );
        for f in 0..frames {
            worst = worst.max(d(cache.frame(f)[j], want[f * vertices + i]));
        }
    }
    worst / diagonal
}

mod gltf {
    use super::*;

    fn read_all(path: &Path, object: Option<&str>) -> formats::LoadedCache {
        let options = ReadOptions {
            object: object.map(str::to_string),
            animation: Some("all".into()),
            ..ReadOptions::default()
        };
        formats::read_cache(path, &options).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn blender_morph_targets_under_animated_parents() {
        let glb = fixture("blender_morph.glb");
        // Blender writes one animation per action; all of them play the scene.
        let blob = read_all(&glb, Some("Blob"));
        let e = matched_error(&blob, &f32_triples(&fixture("blender.Blob.yup.f32")), 74);
        assert!(e < 1e-5, "Blob off by {e:e}");
        let box_ = read_all(&glb, Some("Box"));
        let e = matched_error(&box_, &f32_triples(&fixture("blender.Box.yup.f32")), 8);
        assert!(e < 1e-5, "Box off by {e:e}");
        let t = &blob.cache.timing;
        assert_eq!((t.fps, t.sample_rate), (24.0, 1.0));
        // Without options both deforming meshes are one asset, and every action a track.
        let whole = read(&glb, None, None);
        assert_eq!(whole.cache.vertices, 74 + 8);
        let names: Vec<&str> = whole
            .asset
            .parts()
            .unwrap()
            .names()
            .iter()
            .map(String::as_str)
            .collect();
        assert_eq!(names.len(), 2, "{names:?}");
        let tracks: Vec<&str> = whole.asset.tracks().iter().map(|t| t.name()).collect();
        assert!(tracks.contains(&"BlobAction"), "{tracks:?}");
        assert!(
            whole
                .notes
                .iter()
                .any(|n| n.text().contains("tracks") && n.text().contains("BlobAction")),
            "{:?}",
            whole.notes
        );
        let e = formats::read_cache(
            &glb,
            &ReadOptions {
                animation: Some("Walk".into()),
                ..ReadOptions::default()
            },
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("blender_morph.glb") && e.contains("RigAction"),
            "{e}"
        );
    }

    #[test]
    fn compressed_geometry_is_refused_not_read_as_zeros() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("draco.gltf");
        std::fs::write(
            &p,
            r#"{"asset": {"version": "2.0"}, "extensionsUsed": ["KHR_draco_mesh_compression"],
                "extensionsRequired": ["KHR_draco_mesh_compression"]}"#,
        )
        .unwrap();
        let e = formats::read_cache(&p, &ReadOptions::default())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("draco.gltf") && e.contains("KHR_draco_mesh_compression"),
            "{e}"
        );
    }

    #[test]
    fn blender_skin() {
        let limb = read(&fixture("blender_skin.glb"), None, None);
        let e = matched_error(
            &limb,
            &f32_triples(&fixture("blender_skin.Limb.yup.f32")),
            70,
        );
        assert!(e < 1e-5, "Limb off by {e:e}");
        // Turned to Blender's Z up, it is what Blender held.
        let limb = read(&fixture("blender_skin.glb"), None, Some(UpAxis::Z));
        let e = matched_error(
            &limb,
            &f32_triples(&fixture("blender_skin.Limb.zup.f32")),
            70,
        );
        assert!(e < 1e-5, "Limb (Z up) off by {e:e}");
    }

    #[test]
    fn flatskins_own_export_reads_back_as_it_decodes() {
        let dir = tempfile::tempdir().unwrap();
        let fsk = dir.path().join("fox.fsk");
        flatskin_ok(&[
            "encode",
            s(&corpus("fox-skinned")),
            "-o",
            s(&fsk),
            "--influences",
            "4",
            "-q",
        ]);
        for ext in ["glb", "gltf"] {
            let out = dir.path().join(format!("fox.{ext}"));
            flatskin_ok(&["export", s(&fsk), "-o", s(&out)]);
            let read = read(&out, None, None);
            let mut decoder = flatskin::Decoder::new(std::fs::File::open(&fsk).unwrap()).unwrap();
            let mut frame = vec![[0f32; 3]; decoder.header().vertices()];
            let mut decoded = Vec::new();
            while decoder.next_frame(&mut frame).unwrap().is_some() {
                decoded.extend_from_slice(&frame);
            }
            // Same vertex order: the export writes the rest vertices as they are.
            let e = relative_error(&read.cache.positions, &decoded);
            assert!(e < 1e-5, "{ext}: off by {e:e}");
        }
    }

    #[test]
    fn thousands_of_mutations_never_panic() {
        let refused = refused_mutations(
            "blender_skin.glb",
            2000,
            0x9e3779b97f4a7c15u64,
            |round, b, r| {
                match round % 3 {
                    0 => {
                        for _ in 0..1 + r.next() % 4 {
                            let i = (r.next() % b.len() as u64) as usize;
                            b[i] ^= 1 << (r.next() % 8);
                        }
                    }
                    1 => b.truncate((r.next() % b.len() as u64) as usize),
                    _ => {
                        // A digit of the JSON changed: counts, offsets, indices.
                        let digits: Vec<usize> = (20..b.len().min(3000))
                            .filter(|&i| b[i].is_ascii_digit())
                            .collect();
                        let i = digits[(r.next() % digits.len() as u64) as usize];
                        b[i] = b'0' + (r.next() % 10) as u8;
                    }
                }
            },
        );
        assert!(
            refused > 500,
            "only {refused} of 2000 mutations were refused"
        );
    }
}

mod usd {
    use super::*;

    #[test]
    fn blender_text_stage_in_its_own_z_up() {
        let usda = fixture("blender.usda");
        let blob = read(&usda, Some("Blob"), None);
        assert_eq!(
            blob.up,
            Some(UpAxis::Z),
            "Blender's stage says upAxis = \"Z\""
        );
        let e = relative_error(
            &blob.cache.positions,
            &f32_triples(&fixture("blender.Blob.zup.f32")),
        );
        assert!(e < 1e-5, "Blob off by {e:e}");
        let t = &blob.cache.timing;
        assert_eq!((t.start_frame, t.sample_rate, t.fps), (1.0, 1.0, 24.0));
        // Rigid motion from the parent's ops alone (points not sampled).
        let box_ = read(&usda, Some("Box"), None);
        let e = relative_error(
            &box_.cache.positions,
            &f32_triples(&fixture("blender.Box.zup.f32")),
        );
        assert!(e < 1e-5, "Box off by {e:e}");
        // Turned to Y up, it is what Blender's Alembic writer stored; and the faces are the
        // same polygons as the Alembic file's (which stores them the other way round).
        let y = read(&usda, Some("Blob"), Some(UpAxis::Y));
        let e = relative_error(
            &y.cache.positions,
            &f32_triples(&fixture("blender.Blob.yup.f32")),
        );
        assert!(e < 1e-5, "Blob (Y up) off by {e:e}");
        let abc = read(&fixture("blender.abc"), Some("Blob"), None);
        assert_eq!(
            canonical(&y.first_mesh.unwrap().triangles),
            canonical(&abc.first_mesh.unwrap().triangles)
        );
    }

    #[test]
    fn blender_binary_crate_file_reads_as_its_text_twin() {
        let usdc = fixture("blender.usdc");
        let text = read(&fixture("blender.usda"), None, None);
        for object in ["Blob", "Box"] {
            let binary = read(&usdc, Some(object), None);
            let want = f32_triples(&fixture(&format!("blender.{object}.zup.f32")));
            let e = relative_error(&binary.cache.positions, &want);
            assert!(e < 1e-5, "{object} off by {e:e}");
            assert_eq!(binary.up, Some(UpAxis::Z));
            assert_eq!(
                binary.cache.timing,
                read(&fixture("blender.usda"), Some(object), None)
                    .cache
                    .timing
            );
        }
        let binary = read(&usdc, None, None);
        assert_eq!(
            canonical(&binary.first_mesh.unwrap().triangles),
            canonical(&text.first_mesh.unwrap().triangles)
        );
    }

    #[test]
    fn usdskel_meshes_are_refused_not_played_still() {
        let e = formats::read_cache(&fixture("blender_skel.usda"), &ReadOptions::default())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("blender_skel.usda") && e.contains("UsdSkel"),
            "{e}"
        );
    }

    #[test]
    fn thousands_of_crate_mutations_never_panic() {
        let refused = refused_mutations("blender.usdc", 3000, 0x6a09e667f3bcc909, binary_mutation);
        assert!(
            refused > 1000,
            "only {refused} of 3000 mutations were refused"
        );
    }

    #[test]
    fn thousands_of_text_mutations_never_panic() {
        let specials = b"()[]{}\"=:,.-9e#@<>!";
        let refused = refused_mutations(
            "blender.usda",
            2000,
            0x853c49e6748fea9bu64,
            |round, b, r| match round % 3 {
                0 => {
                    for _ in 0..1 + r.next() % 4 {
                        let i = (r.next() % b.len() as u64) as usize;
                        b[i] = specials[(r.next() % specials.len() as u64) as usize];
                    }
                }
                1 => b.truncate((r.next() % b.len() as u64) as usize),
                _ => {
                    let i = (r.next() % b.len() as u64) as usize;
                    b.remove(i);
                }
            },
        );
        assert!(
            refused > 300,
            "only {refused} of 2000 mutations were refused"
        );
    }
}

/// Bytes in memory read as the same file on disk (the fuzz targets read this way), and a
/// glTF that needs a file beside it says why it cannot be read from memory.
#[test]
fn bytes_in_memory_read_as_the_file_does() {
    use flatskin::formats::{ReadOptions, read_cache, read_cache_bytes};
    let dir = Path::new(common::ROOT).join("tests/data/blender");
    let options = ReadOptions::default();
    for name in [
        "asset.abc",
        "asset.glb",
        "asset.usda",
        "asset.usdc",
        "blender.abc",
    ] {
        let path = dir.join(name);
        let disk = read_cache(&path, &options).unwrap();
        let memory = read_cache_bytes(&path, std::fs::read(&path).unwrap(), &options).unwrap();
        assert_eq!(memory.cache.positions, disk.cache.positions, "{name}");
        assert_eq!(memory.asset, disk.asset, "{name}");
        // Turned to Z up, the rest mesh turns with the frames, as on disk.
        let turned = ReadOptions {
            up: Some(UpAxis::Z),
            ..ReadOptions::default()
        };
        let disk = read_cache(&path, &turned).unwrap();
        let memory = read_cache_bytes(&path, std::fs::read(&path).unwrap(), &turned).unwrap();
        assert_eq!(memory.cache.positions, disk.cache.positions, "{name}");
        let rest = |l: &formats::LoadedCache| l.first_mesh.as_ref().map(|m| m.positions.clone());
        assert_eq!(rest(&memory), rest(&disk), "{name}: the rest mesh");
    }
    let tmp = tempfile::tempdir().unwrap();
    let pc2 = tmp.path().join("c.pc2");
    std::fs::write(&pc2, pc2_bytes(1, 2, &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0])).unwrap();
    let memory = read_cache_bytes(&pc2, std::fs::read(&pc2).unwrap(), &options).unwrap();
    assert_eq!(
        memory.cache.positions,
        vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]
    );
    let gltf = br#"{"asset":{"version":"2.0"},"buffers":[{"uri":"data.bin","byteLength":4}]}"#;
    let e = read_cache_bytes(Path::new("scene.gltf"), gltf.to_vec(), &options)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("scene.gltf") && e.contains("external file (data.bin)"),
        "{e}"
    );
    let e = read_cache_bytes(Path::new("frames.txt"), vec![1, 2, 3], &options)
        .unwrap_err()
        .to_string();
    assert!(e.contains("frames.txt"), "{e}");
}
