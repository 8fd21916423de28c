//! Decode throughput at horse-gallop's size (N = 8431, P = 48, h = 30; the clip from
//! ../shared/corpus when present): lossless dense f32 weights, quantised dense weights, and
//! quantised sparse weights (K = 8 and K = 4), through the native player on 1 and 2 threads
//! and through its wasm32 build in Node (one thread), against a copy of the output bytes
//! measured in the same process. Prints a table of medians, and the .wasm's size; criterion
//! then times the native frames.
//!
//! Then the position layer: horse-gallop, samba and elephant-gallop (from ../shared/corpus;
//! a clip not there is skipped with a message) on grids for E_RMS 0.1, 0.03 and 0.01 and
//! lossless (`rate::encode_positions`, the layer rate control writes), each in position
//! coding 1/2 (format 1.2, one range-coded stream), 3/4 (format 1.6, segments of rANS
//! tokens) and 5/6 (format 1.7, the same with a fixed work a vertex), with bytes, E_RMS, the same three speeds and the time to the first frame (open
//! plus one frame of a file in memory), all measured in this one run.
//!
//! `cargo bench --bench decode` (the wasm column needs node and the wasm32-unknown-unknown
//! target; without them it says so and is left out). `FLATSKIN_BENCH_LAYER_ONLY=1` prints the
//! layer table alone.

mod common;

use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::process::Command;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use flatskin::container::PositionCoding;
use flatskin::{
    Animation, Decoder, EncodeOptions, Input, Quantisation, ReadOptions, encode, load_animation,
    quantise,
};

/// Builds the player for wasm32 into its own target folder; `None` without the target.
fn wasm_player() -> Option<PathBuf> {
    let root = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    let target = root.join("target/wasm-bench");
    let ok = Command::new(env!("CARGO"))
        .current_dir(root)
        .args([
            "build",
            "--release",
            "--target",
            "wasm32-unknown-unknown",
            "--no-default-features",
            "-p",
            "flatskin-capi",
            "--target-dir",
        ])
        .arg(&target)
        .output()
        .is_ok_and(|o| o.status.success());
    ok.then(|| target.join("wasm32-unknown-unknown/release/flatskin_capi.wasm"))
}

/// Frames of an open file in Node, M vertex-frames/s per file (in order), or why not.
fn wasm_throughput(files: &[(String, Vec<u8>)]) -> Result<(u64, Vec<(f64, f64)>), String> {
    let wasm = wasm_player().ok_or("the wasm32-unknown-unknown target is not installed")?;
    let size = std::fs::metadata(&wasm).map_err(|e| e.to_string())?.len();
    let dir = std::env::temp_dir().join(format!("flatskin-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    let mut paths = Vec::new();
    for (k, (_, bytes)) in files.iter().enumerate() {
        let p = dir.join(format!("{k}.fsk"));
        std::fs::write(&p, bytes).map_err(|e| e.to_string())?;
        paths.push(p);
    }
    let script =
        Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/..")).join("player/tests/wasm/bench.mjs");
    let out = Command::new("node")
        .arg(script)
        .arg(&wasm)
        .arg("15")
        .args(&paths)
        .output()
        .map_err(|e| format!("node: {e}"))?;
    if !out.status.success() {
        return Err(String::from_utf8_lossy(&out.stderr).into_owned());
    }
    let rows = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            (
                v["frames_of_open_file_mvfs"].as_f64().unwrap(),
                v["open_and_all_frames_mvfs"].as_f64().unwrap(),
            )
        })
        .collect();
    Ok((size, rows))
}

/// Frames of an open file on `threads` threads: median seconds.
fn frames_on(threads: usize, file: &[u8], frame: &mut [[f32; 3]]) -> f64 {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let mut opened = Decoder::new(Cursor::new(file)).unwrap();
        common::median(&mut || {
            opened.seek(0).unwrap();
            while opened.next_frame(frame).unwrap().is_some() {}
        })
    })
}

/// One position-layer file of the table.
struct LayerFile {
    clip: &'static str,
    target: f64,
    coding: PositionCoding,
    bytes: Vec<u8>,
    erms: f64,
    vf: f64,
}

/// The layer files: three clips, four rates, both position codings.
fn layer_files() -> Vec<LayerFile> {
    let mut files = Vec::new();
    for clip in ["horse-gallop", "samba", "elephant-gallop"] {
        let dir = common::research_corpus().join(clip);
        if !dir.join("frames.pc2").is_file() {
            println!(
                "{} not found (FLATSKIN_CORPUS, docs/corpus.md): left out",
                dir.display()
            );
            continue;
        }
        let a: Animation = load_animation(&Input::Clip(dir), &ReadOptions::default())
            .unwrap()
            .into_animation();
        for target in [0.1, 0.03, 0.01, 0.0] {
            let step = if target == 0.0 {
                0.0
            } else {
                flatskin::positions::step_for_erms(&a, target)
            };
            for coding in [
                PositionCoding::Range,
                PositionCoding::Segmented16,
                PositionCoding::Segmented,
            ] {
                let options = EncodeOptions {
                    position_coding: coding,
                    ..EncodeOptions::default()
                };
                let m = flatskin::rate::encode_positions(&a, step, None, &options).unwrap();
                files.push(LayerFile {
                    clip,
                    target,
                    coding,
                    bytes: m.bytes,
                    erms: m.errors.erms,
                    vf: (a.vertices() * a.frames()) as f64,
                });
            }
        }
    }
    files
}

/// The position layer's table (module documentation).
fn layer_table() {
    let files = layer_files();
    if files.is_empty() {
        return;
    }
    let named: Vec<(String, Vec<u8>)> = files
        .iter()
        .map(|f| (f.clip.to_string(), f.bytes.clone()))
        .collect();
    let wasm = wasm_throughput(&named);
    println!(
        "decode, position layer, M vertex-frames/s, medians (first frame: milliseconds to open a file in memory and decode its first frame):"
    );
    println!(
        "| clip | E_RMS | coding | bytes | bytes / 1.2's | E_RMS decoded | native 1 thread | native 2 threads | 2 / 1 thread | wasm (Node) | wasm / native 1 thread | first frame, ms |"
    );
    println!("|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for (k, f) in files.iter().enumerate() {
        let decoder = Decoder::new(Cursor::new(&f.bytes)).unwrap();
        let mut frame = vec![[0f32; 3]; decoder.header().vertices()];
        let one = f.vf / frames_on(1, &f.bytes, &mut frame) / 1e6;
        let two = f.vf / frames_on(2, &f.bytes, &mut frame) / 1e6;
        let first = common::median(&mut || {
            let mut d = Decoder::new(Cursor::new(&f.bytes)).unwrap();
            d.next_frame(&mut frame).unwrap();
        }) * 1e3;
        let (w, ratio) = match &wasm {
            Ok((_, rows)) => (
                format!("{:.1}", rows[k].0),
                format!("{:.2}", rows[k].0 / one),
            ),
            Err(_) => ("-".into(), "-".into()),
        };
        let coding = match f.coding {
            PositionCoding::Range => "1.2 range",
            PositionCoding::Segmented16 => "1.6 segmented",
            PositionCoding::Segmented => "1.7 segmented",
        };
        let base = files
            .iter()
            .find(|b| b.clip == f.clip && b.target == f.target)
            .expect("the range-coded file first")
            .bytes
            .len();
        let target = if f.target == 0.0 {
            "lossless".to_string()
        } else {
            f.target.to_string()
        };
        println!(
            "| {} | {target} | {coding} | {} | {:.3} | {:.4} | {one:.1} | {two:.1} | {:.2} | {w} | {ratio} | {first:.1} |",
            f.clip,
            f.bytes.len(),
            f.bytes.len() as f64 / base as f64,
            f.erms,
            two / one
        );
    }
    if let Err(e) = &wasm {
        println!("wasm column left out: {e}");
    }
}

fn bench(c: &mut Criterion) {
    if std::env::var_os("FLATSKIN_BENCH_LAYER_ONLY").is_some() {
        layer_table();
        return;
    }
    let (a, rig) = common::horse();
    let (n, p) = (rig.vertices(), rig.frames());
    let mut files: Vec<(String, Vec<u8>)> = Vec::new();
    let mut file = Vec::new();
    encode(
        &mut file,
        &rig,
        a.timing(),
        a.triangles(),
        &EncodeOptions::default(),
    )
    .unwrap();
    files.push(("lossless, dense f32".into(), file));
    for k in [255, 8, 4] {
        let q = Quantisation {
            influences: if k >= 255 {
                flatskin::Influences::All
            } else {
                flatskin::Influences::AtMost(k)
            },
            ..Quantisation::default()
        };
        let quantised = quantise(&rig, &a, &q).unwrap();
        let mut file = Vec::new();
        encode(
            &mut file,
            &quantised,
            a.timing(),
            a.triangles(),
            &EncodeOptions::default(),
        )
        .unwrap();
        let name = if k >= rig.handles() {
            "quantised, dense".to_string()
        } else {
            format!("quantised, sparse K = {k}")
        };
        files.push((name, file));
    }
    let mut frame = vec![[0f32; 3]; n];
    let source = vec![[1f32; 3]; n * p];
    let mut sink = vec![[0f32; 3]; n * p];
    let copy_s = common::median(&mut || sink.copy_from_slice(std::hint::black_box(&source)));
    let vf = (n * p) as f64;
    let wasm = wasm_throughput(&files);
    println!(
        "decode, horse-gallop size (N = {n}, P = {p}, h = {}), M vertex-frames/s, medians:",
        rig.handles()
    );
    println!(
        "| file | bytes | native 1 thread | native 2 threads | wasm (Node) | wasm / native 1 thread | native 2 threads, open + all frames | wasm, open + all frames |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|");
    for (k, (name, file)) in files.iter().enumerate() {
        let one = vf / frames_on(1, file, &mut frame) / 1e6;
        let two = vf / frames_on(2, file, &mut frame) / 1e6;
        let whole =
            vf / common::median(&mut || {
                let mut d = Decoder::new(Cursor::new(file)).unwrap();
                while d.next_frame(&mut frame).unwrap().is_some() {}
            }) / 1e6;
        let (w, w_whole) = match &wasm {
            Ok((_, rows)) => (format!("{:.1}", rows[k].0), format!("{:.1}", rows[k].1)),
            Err(_) => ("-".into(), "-".into()),
        };
        let ratio = match &wasm {
            Ok((_, rows)) => format!("{:.2}", rows[k].0 / one),
            Err(_) => "-".into(),
        };
        println!(
            "| {name} | {} | {one:.1} | {two:.1} | {w} | {ratio} | {whole:.1} | {w_whole} |",
            file.len()
        );
    }
    println!(
        "copy of the output bytes: {:.1} M vertex-frames/s (native)",
        vf / copy_s / 1e6
    );
    match &wasm {
        Ok((size, _)) => println!("flatskin_capi.wasm (the player's C ABI): {size} bytes"),
        Err(e) => println!("wasm column left out: {e}"),
    }
    layer_table();
    let mut group = c.benchmark_group("decode horse-gallop size, h=30");
    group.throughput(Throughput::Elements((n * p) as u64));
    group.sample_size(20);
    for (name, file) in &files {
        let mut opened = Decoder::new(Cursor::new(file)).unwrap();
        group.bench_function(format!("{name}: frames of an open file"), |b| {
            b.iter(|| {
                opened.seek(0).unwrap();
                while opened.next_frame(&mut frame).unwrap().is_some() {}
            })
        });
    }
    group.bench_function("copy of the output bytes (bound)", |b| {
        b.iter(|| sink.copy_from_slice(std::hint::black_box(&source)))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
