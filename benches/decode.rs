//! Decode throughput at horse-gallop's size (N = 8431, P = 48, h = 30): lossless dense f32
//! weights, quantised dense weights, and quantised sparse weights (K = 8 and K = 4). Criterion
//! reports vertex-frames per second; the baseline in the same process copies the same number of
//! output bytes (the physical bound), and the printed table gives medians and ratios to it.

mod common;

use std::io::Cursor;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use flatskin::{Decoder, EncodeOptions, Quantisation, encode, quantise};

fn bench(c: &mut Criterion) {
    let (a, rig) = common::horse();
    let (n, p) = (rig.vertices(), rig.frames());
    let mut files: Vec<(String, Vec<u8>)> = Vec::new();
    let mut file = Vec::new();
    encode(
        &mut file,
        &rig,
        &a.timing,
        &a.triangles,
        &EncodeOptions::default(),
    )
    .unwrap();
    files.push(("lossless, dense f32".into(), file));
    for k in [255, 8, 4] {
        let q = Quantisation {
            influences: k,
            ..Quantisation::default()
        };
        let quantised = quantise(&rig, &a, &q).unwrap();
        let mut file = Vec::new();
        encode(
            &mut file,
            &quantised,
            &a.timing,
            &a.triangles,
            &EncodeOptions::default(),
        )
        .unwrap();
        let name = if k >= rig.handles() {
            "quantised, dense".to_string()
        } else {
            format!("quantised, sparse K={k}")
        };
        files.push((name, file));
    }
    let mut frame = vec![[0f32; 3]; n];
    let source = vec![[1f32; 3]; n * p];
    let mut sink = vec![[0f32; 3]; n * p];
    let copy_s = common::median(&mut || sink.copy_from_slice(std::hint::black_box(&source)));
    let vf = (n * p) as f64;
    println!(
        "| file | bytes | open + all frames, M vertex-frames/s | frames of an open file, M/s | x copy time |"
    );
    println!("|---|---:|---:|---:|---:|");
    for (name, file) in &files {
        let decode_s = common::median(&mut || {
            let mut d = Decoder::new(Cursor::new(file)).unwrap();
            while d.next_frame(&mut frame).unwrap().is_some() {}
        });
        let mut opened = Decoder::new(Cursor::new(file)).unwrap();
        let frames_s = common::median(&mut || {
            opened.seek(0).unwrap();
            while opened.next_frame(&mut frame).unwrap().is_some() {}
        });
        println!(
            "| {name} | {} | {:.1} | {:.1} | {:.1} |",
            file.len(),
            vf / decode_s / 1e6,
            vf / frames_s / 1e6,
            frames_s / copy_s
        );
    }
    println!(
        "copy of the output bytes: {:.1} M vertex-frames/s",
        vf / copy_s / 1e6
    );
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
