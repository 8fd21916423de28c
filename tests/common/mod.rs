//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The repository's root (the suite is the CLI crate's test, so its manifest is `cli/`).
pub const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

/// The repository's own corpus folder.
pub fn corpus(clip: &str) -> PathBuf {
    Path::new(ROOT).join("corpus").join(clip)
}

/// A research clip (docs/corpus.md) from `FLATSKIN_CORPUS`, else `../shared/corpus`, or None
/// with a plain message when it is not there.
pub fn shared_clip(clip: &str) -> Option<PathBuf> {
    let root = std::env::var_os("FLATSKIN_CORPUS")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(ROOT).join("../shared/corpus"));
    let p = root.join(clip);
    if p.join("frames.pc2").is_file() {
        Some(p)
    } else {
        eprintln!(
            "skipping: research clip {} not found (set FLATSKIN_CORPUS, see docs/corpus.md)",
            p.display()
        );
        None
    }
}

/// Skips a check that needs a tool beyond Rust, with a message; a failure instead when
/// `FLATSKIN_REQUIRE_INDEPENDENT=1` (CI), where every such check must run.
pub fn skip(what: &str) {
    if std::env::var("FLATSKIN_REQUIRE_INDEPENDENT").is_ok_and(|v| v == "1") {
        panic!("{what}, and FLATSKIN_REQUIRE_INDEPENDENT=1");
    }
    // Past the test harness's capture (which shows a passing test as `ok`): a person reading
    // the output sees that this check did not run.
    let _ = std::io::Write::write_all(
        &mut std::io::stderr(),
        format!("SKIPPED (the test reports ok, but did not run this check): {what}\n").as_bytes(),
    );
}

/// Runs the flatskin binary.
pub fn flatskin(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_flatskin"))
        .args(args)
        .output()
        .expect("run flatskin")
}

/// Runs flatskin, expecting failure; returns stderr.
pub fn flatskin_fails(args: &[&str]) -> String {
    let out = flatskin(args);
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(
        !out.status.success(),
        "expected failure for {args:?}, stderr: {stderr}"
    );
    assert!(!stderr.contains("panicked"), "panic for {args:?}: {stderr}");
    stderr
}

/// Runs flatskin, expecting success; returns stdout.
pub fn flatskin_ok(args: &[&str]) -> String {
    let out = flatskin(args);
    assert!(
        out.status.success(),
        "flatskin {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).to_string()
}

/// PC2 bytes written by hand from the layout in FORMATS.md (independent of the library).
pub fn pc2_bytes(points: i32, samples: i32, coords: &[f32]) -> Vec<u8> {
    let mut b = b"POINTCACHE2\0".to_vec();
    b.extend(1i32.to_le_bytes());
    b.extend(points.to_le_bytes());
    b.extend(0f32.to_le_bytes());
    b.extend(1f32.to_le_bytes());
    b.extend(samples.to_le_bytes());
    for c in coords {
        b.extend(c.to_le_bytes());
    }
    b
}

/// MDD bytes written by hand (big-endian); `blocks` position blocks for `frames` declared.
pub fn mdd_bytes(frames: i32, points: i32, coords: &[f32]) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend(frames.to_be_bytes());
    b.extend(points.to_be_bytes());
    for f in 0..frames.max(0) {
        b.extend((f as f32 / 24.0).to_be_bytes());
    }
    for c in coords {
        b.extend(c.to_be_bytes());
    }
    b
}

/// A unit triangle mesh with 3 vertices, as OBJ text.
pub const TRIANGLE_OBJ: &str = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n";

/// Path as &str.
pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A bumpy grid mesh (non-planar, so every one-ring spans 3D): `nx * ny` vertices.
pub fn bumpy_grid(nx: usize, ny: usize) -> flatskin::Mesh {
    let mut positions = Vec::new();
    for y in 0..ny {
        for x in 0..nx {
            let (u, v) = (x as f32 / (nx - 1) as f32, y as f32 / (ny - 1) as f32);
            positions.push([u, v, 0.2 * (6.0 * u).sin() * (5.0 * v).cos()]);
        }
    }
    let mut triangles = Vec::new();
    for y in 0..ny - 1 {
        for x in 0..nx - 1 {
            let a = (y * nx + x) as u32;
            let (b, c, d) = (a + 1, a + nx as u32, a + nx as u32 + 1);
            triangles.push([a, b, c]);
            triangles.push([b, d, c]);
        }
    }
    flatskin::Mesh {
        positions,
        triangles,
    }
}

/// Deterministic pseudo-random numbers in [0, 1).
pub struct Lcg(pub u64);

impl Lcg {
    pub fn next(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 40) as f32) / (1u64 << 24) as f32
    }
}

/// A big clip for the quantiser: a known random LBS rig of `handles` handles over a bumpy
/// `nx` x `nx` grid, blended with width `tau` (larger: more influences per vertex), plus
/// uniform noise of amplitude `noise` (the model error of real captures, which gives some
/// vertices poorly determined affine weights). Written as `mesh.obj` + `frames.pc2` in `dir`.
pub fn write_noisy_clip(
    dir: &Path,
    nx: usize,
    handles: usize,
    frames: usize,
    tau: f64,
    noise: f32,
) {
    let mesh = bumpy_grid(nx, nx);
    let n = mesh.positions.len();
    let mut rng = Lcg(7);
    let rig = random_rig(&mesh, handles, frames, tau, &mut rng);
    let mut positions = rig.skin_all();
    for v in positions.iter_mut() {
        for x in v.iter_mut() {
            *x += noise * (rng.next() - 0.5);
        }
    }
    std::fs::create_dir_all(dir).unwrap();
    let cache = flatskin::Cache {
        vertices: n,
        positions,
        timing: flatskin::Timing::default(),
    };
    flatskin::formats::write_pc2(&dir.join("frames.pc2"), &cache).unwrap();
    flatskin::formats::write_obj(&dir.join("mesh.obj"), &mesh.positions, &mesh.triangles).unwrap();
}

/// A random LBS rig over `mesh`: `handles` centres picked among its vertices, each vertex's
/// weights a softmax of `-d^2 / tau` over its distances to them (in f64, shifted so it never
/// underflows: each vertex follows its nearest centre, blending smoothly with the next ones
/// near the borders), and random affine matrices near the identity.
pub fn random_rig(
    mesh: &flatskin::Mesh,
    handles: usize,
    frames: usize,
    tau: f64,
    rng: &mut Lcg,
) -> flatskin::Rig {
    let n = mesh.positions.len();
    let centres: Vec<[f32; 3]> = (0..handles)
        .map(|_| mesh.positions[(rng.next() * n as f32) as usize % n])
        .collect();
    let weights = softmax_weights(&mesh.positions, &centres, tau);
    let mut transforms = Vec::with_capacity(frames * handles);
    for _ in 0..frames * handles {
        let mut m = flatskin::skinning::IDENTITY;
        for (k, x) in m.iter_mut().enumerate() {
            let amp = if k % 4 == 3 { 0.3 } else { 0.25 };
            *x += amp * (rng.next() - 0.5);
        }
        transforms.push(m);
    }
    flatskin::Rig::new(mesh.positions.clone(), handles, weights, transforms).unwrap()
}

/// Per vertex, a softmax of `-d^2 / tau` over its squared distances `d^2` to `centres` (in
/// f64, shifted so it never underflows: each vertex follows its nearest centre, blending
/// smoothly with the next ones near the borders); N x centres, row-major.
pub fn softmax_weights(positions: &[[f32; 3]], centres: &[[f32; 3]], tau: f64) -> Vec<f32> {
    let mut weights = Vec::with_capacity(positions.len() * centres.len());
    for v in positions {
        let d2: Vec<f64> = centres
            .iter()
            .map(|c| (0..3).map(|a| (v[a] as f64 - c[a] as f64).powi(2)).sum())
            .collect();
        let best = d2.iter().cloned().fold(f64::INFINITY, f64::min);
        let raw: Vec<f64> = d2.iter().map(|d| (-(d - best) / tau).exp()).collect();
        let s: f64 = raw.iter().sum();
        weights.extend(raw.iter().map(|w| (w / s) as f32));
    }
    weights
}

/// The animation `rig` makes of `mesh` (its rest mesh): every frame skinned, default timing.
pub fn animation_of(mesh: flatskin::Mesh, rig: &flatskin::Rig) -> flatskin::Animation {
    let cache = flatskin::Cache {
        vertices: mesh.positions.len(),
        positions: rig.skin_all(),
        timing: flatskin::Timing::default(),
    };
    flatskin::Animation::new(mesh, cache).unwrap()
}

/// Every frame of the `.fsk` file at `path`, decoded by the player (P x N positions).
pub fn decode_frames(path: &Path) -> Vec<[f32; 3]> {
    let mut d = flatskin::Decoder::new(std::fs::File::open(path).unwrap()).unwrap();
    let mut frame = vec![[0f32; 3]; d.header().vertices()];
    let mut decoded = Vec::new();
    while d.next_frame(&mut frame).unwrap().is_some() {
        decoded.extend_from_slice(&frame);
    }
    decoded
}

/// An animation made by a known random LBS rig: `handles` handles with smooth, localised
/// non-negative weights (each vertex mostly follows the nearest handle centre) and random
/// affine matrices near the identity. Returns the animation and the rig.
pub fn synthetic_clip(
    mesh: flatskin::Mesh,
    handles: usize,
    frames: usize,
    seed: u64,
) -> (flatskin::Animation, flatskin::Rig) {
    let mut rng = Lcg(seed);
    let rig = random_rig(&mesh, handles, frames, 0.0002, &mut rng);
    (animation_of(mesh, &rig), rig)
}

/// The fox clip and its ground-truth rig (24 bones, at most 4 influences per vertex):
/// `gt_weights.txt` holds `j0 w0 j1 w1 ...` per vertex, `gt_transforms.f32` P x 24 row-major
/// 3x4 matrices.
pub fn fox_ground_truth() -> (flatskin::Animation, flatskin::Rig) {
    let clip = corpus("fox-skinned");
    let a = flatskin::load_animation(
        &flatskin::Input::Clip(clip.clone()),
        &flatskin::ReadOptions::default(),
    )
    .unwrap()
    .into_animation();
    let h = 24;
    let mut w = Vec::new();
    for line in std::fs::read_to_string(clip.join("gt_weights.txt"))
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
    {
        let mut row = vec![0f32; h];
        let t: Vec<&str> = line.split_whitespace().collect();
        for pair in t.chunks_exact(2) {
            row[pair[0].parse::<usize>().unwrap()] += pair[1].parse::<f32>().unwrap();
        }
        w.extend(row);
    }
    let raw = std::fs::read(clip.join("gt_transforms.f32")).unwrap();
    assert_eq!(raw.len(), a.frames() * h * 12 * 4);
    let transforms: Vec<flatskin::skinning::Affine> = raw
        .chunks_exact(48)
        .map(|m| {
            std::array::from_fn(|k| f32::from_le_bytes(m[4 * k..4 * k + 4].try_into().unwrap()))
        })
        .collect();
    let rig = flatskin::Rig::new(a.rest().to_vec(), h, w, transforms).unwrap();
    (a, rig)
}

/// The chunks of a `.fsk` file, walked from its layout (not the library): (type, offset,
/// payload range).
pub fn fsk_chunks(file: &[u8]) -> Vec<([u8; 4], usize, std::ops::Range<usize>)> {
    let mut out = Vec::new();
    let mut at = 12;
    while at + 8 <= file.len() {
        let kind: [u8; 4] = file[at..at + 4].try_into().unwrap();
        let len = u32::from_le_bytes(file[at + 4..at + 8].try_into().unwrap()) as usize;
        if at + 12 + len > file.len() {
            break;
        }
        out.push((kind, at, at + 8..at + 8 + len));
        at += 12 + len;
    }
    out
}

/// One chunk's bytes with its CRC computed (crc32fast: CRC-32/ISO-HDLC).
pub fn fsk_chunk(kind: &[u8; 4], payload: &[u8]) -> Vec<u8> {
    let mut out = kind.to_vec();
    out.extend((payload.len() as u32).to_le_bytes());
    out.extend(payload);
    let mut crc = crc32fast::Hasher::new();
    crc.update(kind);
    crc.update(payload);
    out.extend(crc.finalize().to_le_bytes());
    out
}

/// What [`fsk_rebuild`] does to a chunk: keep (maybe changed) or drop it.
pub type ChunkEdit<'a> = &'a mut dyn FnMut(&[u8; 4], &[u8]) -> Option<([u8; 4], Vec<u8>)>;

/// Rebuilds a file chunk by chunk: `edit` keeps (Some, maybe changed) or drops (None) each
/// chunk; CRCs are recomputed, offsets in indx and FEND are left as `edit` makes them.
pub fn fsk_rebuild(file: &[u8], edit: ChunkEdit) -> Vec<u8> {
    let mut out = file[..12].to_vec();
    for (kind, _, range) in fsk_chunks(file) {
        if let Some((kind, payload)) = edit(&kind, &file[range]) {
            out.extend(fsk_chunk(&kind, &payload));
        }
    }
    out
}

/// A rotation about a unit axis by `angle`, as a 3x3 row-major matrix.
pub fn rotation(axis: [f64; 3], angle: f64) -> [[f64; 3]; 3] {
    let (s, c) = angle.sin_cos();
    let [x, y, z] = axis;
    [
        [
            c + x * x * (1.0 - c),
            x * y * (1.0 - c) - z * s,
            x * z * (1.0 - c) + y * s,
        ],
        [
            y * x * (1.0 - c) + z * s,
            c + y * y * (1.0 - c),
            y * z * (1.0 - c) - x * s,
        ],
        [
            z * x * (1.0 - c) - y * s,
            z * y * (1.0 - c) + x * s,
            c + z * z * (1.0 - c),
        ],
    ]
}

/// Every frame of a file pushed whole into the player's stream decoder, one after another,
/// and how the stream ended (`Err`: the player's message).
pub fn decode_all(bytes: &[u8]) -> (Vec<[f32; 3]>, Result<(), String>) {
    let mut d = flatskin::StreamDecoder::default();
    let pushed = d.push(bytes).and_then(|()| d.finish());
    let n = d.header().map_or(0, |h| h.vertices());
    let mut out = Vec::new();
    let mut frame = vec![[0f32; 3]; n];
    let end = loop {
        match d.next_frame(&mut frame) {
            Ok(flatskin::player::Next::Frame(_)) => out.extend_from_slice(&frame),
            Ok(_) => break pushed.map_err(|e| e.to_string()),
            Err(e) => break Err(e.to_string()),
        }
    };
    (out, end)
}
