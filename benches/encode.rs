//! Encode stages at horse-gallop's size (N = 8431, P = 48, h = 30), after the fit (see
//! `benches/fit.rs` for the fit itself): the closed-loop preparation (sparse or dense refit of
//! weights, rest pose and matrices), rounding at one precision (error-aware weight rounding and
//! the final matrix refit), writing the container, and decoding it to measure the error.
//! Medians are printed with their share of the whole; criterion follows.

mod common;

use criterion::{Criterion, criterion_group, criterion_main};
use flatskin::quantise::{prepare, quantise_prepared};
use flatskin::{EncodeOptions, Quantisation, encode, rate};

fn bench(c: &mut Criterion) {
    let (a, rig) = common::horse();
    let options = EncodeOptions::default();
    println!("| K | prepare s | round s | container s | decode + measure s | bytes |");
    println!("|---|---:|---:|---:|---:|---:|");
    for k in [255usize, 8] {
        let q = Quantisation {
            influences: if k >= 255 {
                flatskin::Influences::All
            } else {
                flatskin::Influences::AtMost(k)
            },
            ..Quantisation::default()
        };
        let mut prepared = None;
        let prepare_s =
            common::median(&mut || prepared = Some(prepare(&rig, &a, k, true).unwrap()));
        let prepared = prepared.unwrap();
        let mut quantised = None;
        let round_s =
            common::median(&mut || quantised = Some(quantise_prepared(&prepared, &a, &q).unwrap()));
        let quantised = quantised.unwrap();
        let mut file = Vec::new();
        let write_s = common::median(&mut || {
            file.clear();
            encode(&mut file, &quantised, a.timing(), a.triangles(), &options).unwrap();
        });
        let measure_s = common::median(&mut || {
            rate::measure(file.clone(), &a).unwrap();
        });
        println!(
            "| {} | {prepare_s:.3} | {round_s:.3} | {write_s:.3} | {measure_s:.3} | {} |",
            k.min(rig.handles()),
            file.len()
        );
    }
    let mut group = c.benchmark_group("encode stages, horse-gallop size, h=30");
    group.sample_size(10);
    let q = Quantisation::default();
    let prepared = prepare(&rig, &a, q.influences.count(rig.handles()), true).unwrap();
    group.bench_function("prepare (dense closed loop)", |b| {
        b.iter(|| prepare(&rig, &a, q.influences.count(rig.handles()), true).unwrap())
    });
    group.bench_function("round at the default precision", |b| {
        b.iter(|| quantise_prepared(&prepared, &a, &q).unwrap())
    });
    let quantised = quantise_prepared(&prepared, &a, &q).unwrap();
    group.bench_function("write the container", |b| {
        b.iter(|| {
            let mut file = Vec::new();
            encode(&mut file, &quantised, a.timing(), a.triangles(), &options).unwrap();
            file
        })
    });
    let mut file = Vec::new();
    encode(&mut file, &quantised, a.timing(), a.triangles(), &options).unwrap();
    group.bench_function("decode and measure", |b| {
        b.iter(|| rate::measure(file.clone(), &a).unwrap())
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
