//! Decode throughput of a .fsk file at horse-gallop's size (N = 8431, P = 48, h = 30, dense
//! weights): the real clip fitted when ../shared/corpus is present, else a rig of the same
//! size (decoding cost depends on the sizes only). Criterion reports vertex-frames per second;
//! the baseline in the same group copies the same number of output bytes (the physical bound).

use std::io::Cursor;
use std::path::Path;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use flatskin::fit::{FitParams, fit};
use flatskin::skinning::{Affine, IDENTITY};
use flatskin::{Decoder, EncodeOptions, Input, ReadOptions, Rig, Timing, encode, load_animation};

fn horse_rig() -> Rig {
    let clip = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/corpus/horse-gallop");
    if clip.join("frames.pc2").is_file() {
        let a = load_animation(&Input::Clip(clip), &ReadOptions::default())
            .unwrap()
            .animation;
        let params = FitParams {
            handles: 30,
            max_iterations: Some(3),
            ..FitParams::default()
        };
        return fit(&a, &params).unwrap();
    }
    eprintln!("../shared/corpus/horse-gallop not found: a synthetic rig of the same size");
    let (n, p, h) = (8431, 48, 30);
    let rest = (0..n)
        .map(|i| [i as f32 * 1e-4, (i % 89) as f32 * 1e-2, 0.3])
        .collect();
    let weights = (0..n * h)
        .map(|k| ((k * 7919) % 101) as f32 / (101.0 * h as f32))
        .collect();
    let transforms: Vec<Affine> = (0..p * h)
        .map(|k| {
            let mut m = IDENTITY;
            m[3] = (k % 17) as f32 * 0.01;
            m
        })
        .collect();
    Rig::new(rest, h, weights, transforms).unwrap()
}

fn bench(c: &mut Criterion) {
    let rig = horse_rig();
    let (n, p) = (rig.vertices(), rig.frames());
    let mut file = Vec::new();
    encode(
        &mut file,
        &rig,
        &Timing::default(),
        &[],
        &EncodeOptions::default(),
    )
    .unwrap();
    let mut frame = vec![[0f32; 3]; n];
    let source = vec![[1f32; 3]; n * p];
    let mut sink = vec![[0f32; 3]; n * p];
    // Medians in this process: decode against the copy bound, as a ratio.
    let median = |f: &mut dyn FnMut()| {
        let mut t: Vec<f64> = (0..15)
            .map(|_| {
                let clock = std::time::Instant::now();
                f();
                clock.elapsed().as_secs_f64()
            })
            .collect();
        t.sort_by(f64::total_cmp);
        t[t.len() / 2]
    };
    let decode_s = median(&mut || {
        let mut d = Decoder::new(Cursor::new(&file)).unwrap();
        while d.next_frame(&mut frame).unwrap().is_some() {}
    });
    let mut opened = Decoder::new(Cursor::new(&file)).unwrap();
    let frames_s = median(&mut || {
        opened.seek(0).unwrap();
        while opened.next_frame(&mut frame).unwrap().is_some() {}
    });
    let copy_s = median(&mut || sink.copy_from_slice(std::hint::black_box(&source)));
    let vf = (n * p) as f64;
    println!(
        "frames of an open file: {:.1} M vertex-frames/s ({:.0} frames/s); with opening the file: {:.1} M/s; \
         copy of the output bytes: {:.1} M/s; frame decoding takes {:.1}x the copy time",
        vf / frames_s / 1e6,
        p as f64 / frames_s,
        vf / decode_s / 1e6,
        vf / copy_s / 1e6,
        frames_s / copy_s
    );
    let mut group = c.benchmark_group("decode horse-gallop size, h=30 dense");
    group.throughput(Throughput::Elements((n * p) as u64));
    group.sample_size(20);
    group.bench_function("open and decode all frames", |b| {
        b.iter(|| {
            let mut d = Decoder::new(Cursor::new(&file)).unwrap();
            while d.next_frame(&mut frame).unwrap().is_some() {}
        })
    });
    group.bench_function("decode all frames of an open file", |b| {
        b.iter(|| {
            opened.seek(0).unwrap();
            while opened.next_frame(&mut frame).unwrap().is_some() {}
        })
    });
    group.bench_function("copy of the output bytes (bound)", |b| {
        b.iter(|| sink.copy_from_slice(std::hint::black_box(&source)))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
