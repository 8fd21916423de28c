//! Native decode throughput of .fsk files, for benches that compare other builds (the web
//! player's) on the same files: for each file, frames of an open file on 1 and 2 threads,
//! medians of 15 runs, as one JSON line.
//!
//! `cargo run --release --example decode_speed -- FILE.fsk...`

use std::io::Cursor;
use std::time::Instant;

use flatskin::Decoder;

fn median(f: &mut dyn FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..15)
        .map(|_| {
            let clock = Instant::now();
            f();
            clock.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

fn main() {
    for path in std::env::args().skip(1) {
        let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
        let mut speeds = Vec::new();
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let s = pool.install(|| {
                let mut d = Decoder::new(Cursor::new(&bytes)).unwrap();
                let (n, p) = (d.header().vertices(), d.header().frames());
                let mut frame = vec![[0f32; 3]; n];
                let seconds = median(&mut || {
                    d.seek(0).unwrap();
                    while d.next_frame(&mut frame).unwrap().is_some() {}
                });
                (n * p) as f64 / seconds / 1e6
            });
            speeds.push(s);
        }
        println!(
            "{{\"file\":{path:?},\"native_1_thread_mvfs\":{:.2},\"native_2_threads_mvfs\":{:.2}}}",
            speeds[0], speeds[1]
        );
    }
}
