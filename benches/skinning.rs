//! Skinning throughput (vertex-frames per second) at horse-gallop's size, h = 30 dense
//! weights, next to a plain copy of the same number of output bytes (the physical bound).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use flatskin::skinning::{Affine, IDENTITY, skin};

fn bench(c: &mut Criterion) {
    let (n, h) = (8431usize, 30usize);
    let rest: Vec<[f32; 3]> = (0..n)
        .map(|i| [i as f32 * 1e-3, (i % 97) as f32 * 1e-2, 0.5])
        .collect();
    let weights: Vec<f32> = (0..n * h)
        .map(|k| ((k * 7919) % 101) as f32 / (101.0 * h as f32))
        .collect();
    let matrices: Vec<Affine> = (0..h)
        .map(|j| {
            let mut m = IDENTITY;
            m[3] = j as f32 * 0.01;
            m
        })
        .collect();
    let mut out = vec![[0f32; 3]; n];
    let source = vec![[1f32; 3]; n];
    let mut group = c.benchmark_group("skin_frame");
    group.throughput(Throughput::Elements(n as u64));
    group.bench_function("dense h=30, N=8431", |b| {
        b.iter(|| skin(&rest, &weights, &matrices, &mut out))
    });
    group.bench_function("copy of the output bytes (bound)", |b| {
        b.iter(|| out.copy_from_slice(std::hint::black_box(&source)))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
