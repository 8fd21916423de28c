//! Fuzz the encoder on small animations made from the input bytes: fitted, written as a float
//! rig, a quantised rig and a lossless position layer, each must decode (through the player,
//! which knows nothing of the encoder) to P frames of N finite vertices; the lossless layer
//! must give back the input bit for bit.
//! Run: `RUSTC_BOOTSTRAP=1 cargo fuzz run roundtrip fuzz/corpus/roundtrip` (see fuzz/README.md).
#![no_main]

use std::io::Cursor;

use flatskin::player::{Decoder, Limits};
use flatskin::rate::{Coding, encode_and_measure, encode_positions, rung};
use flatskin::{Animation, Cache, EncodeOptions, FitParams, Mesh, Timing, fit};
use libfuzzer_sys::fuzz_target;

/// Every frame of a container, as the player decodes it.
fn decoded(bytes: &[u8]) -> Vec<[f32; 3]> {
    let mut d =
        Decoder::with_options(Cursor::new(bytes), Limits::none().into()).expect("our own file");
    let mut frame = vec![[0f32; 3]; d.header().vertices()];
    let mut out = Vec::new();
    while d.next_frame(&mut frame).expect("our own file").is_some() {
        out.extend_from_slice(&frame);
    }
    out
}

fuzz_target!(|data: &[u8]| {
    let [a, b, c, d, body @ ..] = data else {
        return;
    };
    let (n, p, h) = (
        3 + *a as usize % 30,
        1 + *b as usize % 8,
        1 + *c as usize % 3,
    );
    // Coordinates from the bytes, two at a time, as multiples of 1/256: any pattern, repeated.
    let value = |k: usize| match body.len() {
        0 | 1 => 0.0,
        len => i16::from_le_bytes([body[(2 * k) % len], body[(2 * k + 1) % len]]) as f32 / 256.0,
    };
    let positions: Vec<[f32; 3]> = (0..n * p)
        .map(|i| [value(3 * i), value(3 * i + 1), value(3 * i + 2)])
        .collect();
    let triangles: Vec<[u32; 3]> = (1..n as u32 - 1)
        .map(|i| [0, i, i + 1])
        .filter(|_| d & 1 == 0)
        .collect();
    let mesh = Mesh {
        positions: positions[..n].to_vec(),
        triangles,
    };
    let cache = Cache {
        vertices: n,
        positions: positions.clone(),
        timing: Timing::default(),
    };
    let Ok(animation) = Animation::new(mesh, cache) else {
        return;
    };
    let params = FitParams {
        handles: h.min(n),
        max_iterations: Some(3),
        ..FitParams::default()
    };
    let options = EncodeOptions::default();
    if let Ok(rig) = fit(&animation, &params) {
        for coding in [
            Coding::Lossless,
            Coding::Quantised(rung(1, h.min(4), *d & 2 == 0)),
        ] {
            let m = encode_and_measure(&rig, &animation, &coding, &options)
                .expect("a fitted rig encodes and decodes");
            let frames = decoded(&m.bytes);
            assert_eq!(frames.len(), n * p);
            assert!(frames.iter().flatten().all(|x| x.is_finite()));
        }
    }
    let m = encode_positions(&animation, 0.0, None, &options).expect("a lossless layer");
    let frames = decoded(&m.bytes);
    let bits = |v: &[[f32; 3]]| v.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(
        bits(&frames),
        bits(&positions),
        "the lossless layer is not lossless"
    );
});
