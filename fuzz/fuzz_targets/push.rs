//! Fuzz the push decoder with the input split at random points (the first bytes choose the
//! split sizes), and compare it with the pull decoder on the same bytes: the same frames, bit
//! for bit, and an error from both or neither.
#![no_main]

use flatskin_player::{Decoder, Limits, Next, StreamDecoder};
use libfuzzer_sys::fuzz_target;

fn limits() -> Limits {
    Limits {
        max_bytes: 64 << 20,
        ..Limits::default()
    }
}

fuzz_target!(|input: &[u8]| {
    if input.len() < 4 {
        return;
    }
    let (seed, data) = input.split_at(4);
    let mut state = u32::from_le_bytes(seed.try_into().unwrap()) | 1;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 17;
        state ^= state << 5;
        1 + (state % 64) as usize
    };
    // Pull.
    let mut pulled = Vec::new();
    let pull_error = match Decoder::with_options(std::io::Cursor::new(data), limits().into()) {
        Err(_) => true,
        Ok(mut d) => {
            let mut f = vec![[0f32; 3]; d.header().vertices()];
            loop {
                match d.next_frame(&mut f) {
                    Ok(Some(_)) => pulled.extend(f.iter().flatten().map(|x| x.to_bits())),
                    Ok(None) => break false,
                    Err(_) => break true,
                }
            }
        }
    };
    // Push, in random pieces.
    let mut d = StreamDecoder::new(limits().into());
    let mut pushed = Vec::new();
    let mut f = Vec::new();
    let mut at = 0;
    let mut push_error = false;
    let mut drain = |d: &mut StreamDecoder, pushed: &mut Vec<u32>| -> bool {
        let Some(n) = d.header().map(|h| h.vertices()) else {
            return false;
        };
        f.resize(n, [0f32; 3]);
        loop {
            match d.next_frame(&mut f) {
                Ok(Next::Frame(_)) => pushed.extend(f.iter().flatten().map(|x| x.to_bits())),
                Ok(_) => return false,
                Err(_) => return true,
            }
        }
    };
    while at < data.len() && !push_error {
        let piece = &data[at..(at + next()).min(data.len())];
        at += piece.len();
        let r = d.push(piece);
        push_error = drain(&mut d, &mut pushed) || r.is_err();
    }
    if !push_error {
        push_error = d.finish().is_err();
        push_error |= drain(&mut d, &mut pushed);
    }
    assert_eq!(
        pulled, pushed,
        "the push and pull decoders hand out different frames"
    );
    assert_eq!(
        pull_error, push_error,
        "one decoder failed, the other did not"
    );
});
