//! Fuzz the USD text layer reader: any bytes read as `fuzz.usda` must give a cache or an error naming
//! the file, never a panic, a hang or an allocation beyond what the bytes can mean.
//! Run: `RUSTC_BOOTSTRAP=1 cargo fuzz run read_usda fuzz/corpus/read_usda` (see fuzz/README.md).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    flatskin_fuzz::read(data, "fuzz.usda");
});
