//! Fuzz the .fsk decoder: any byte sequence must decode or fail with an error, never panic
//! or allocate beyond the limits. Run with `cargo fuzz run decode` (nightly toolchain).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(mut d) = flatskin::Decoder::new(std::io::Cursor::new(data)) {
        let mut matrices = vec![[0f32; 12]; d.header().handles()];
        let mut positions = vec![[0f32; 3]; d.header().vertices()];
        let mut k = 0usize;
        loop {
            let r = if k % 2 == 0 { d.next_frame(&mut positions) } else { d.next_handles(&mut matrices) };
            match r {
                Ok(Some(_)) => k += 1,
                _ => break,
            }
        }
        let _ = d.seek(k / 2);
    }
});
