//! Fuzz the pull decoder: any byte sequence must decode or fail with an error, never panic or
//! allocate beyond the limits; seeks (through the index or a scan) included. Built with
//! `--cfg fuzzing`, the player skips CRC checks so mutations reach the parsers.
//! Run: `RUSTC_BOOTSTRAP=1 cargo fuzz run decode` (see README).
#![no_main]

use flatskin_player::{Decoder, Limits};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let limits = Limits {
        max_bytes: 64 << 20,
        ..Limits::default()
    };
    if let Ok(mut d) = Decoder::with_options(std::io::Cursor::new(data), limits.into()) {
        let mut matrices = vec![[0f32; 12]; d.header().handles()];
        let mut positions = vec![[0f32; 3]; d.header().vertices()];
        let mut k = 0usize;
        loop {
            let r = if k % 2 == 0 {
                d.next_frame(&mut positions)
            } else {
                d.next_matrices(&mut matrices)
            };
            match r {
                Ok(Some(_)) => k += 1,
                _ => break,
            }
        }
        let frames = d.header().frames();
        for f in [k / 2, frames.saturating_sub(1), frames] {
            if d.seek(f).is_ok() {
                let _ = d.next_frame(&mut positions);
            }
        }
    }
});
