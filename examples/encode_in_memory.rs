//! Encodes a clip from memory with the library's defaults: the same bytes as
//! `flatskin encode CLIP_DIR -o OUT.fsk` (tests/cli.rs checks it).
//!
//! ```sh
//! cargo run --release --example encode_in_memory -- corpus/cloth-drape cloth.fsk
//! ```

use std::path::Path;

use flatskin::formats::{Input, ReadOptions, load_animation};
use flatskin::pipeline::{self, EncodeSettings};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [clip, out] = args.as_slice() else {
        return Err("usage: encode_in_memory CLIP_DIR OUT.fsk".into());
    };
    let loaded = load_animation(
        &Input::from_path(Path::new(clip), None),
        &ReadOptions::default(),
    )?;
    let encoded = pipeline::encode(&loaded, &EncodeSettings::default(), &mut |_| {})?;
    std::fs::write(out, &encoded.measured.bytes)?;
    let m = &encoded.measured;
    println!(
        "{} bytes, {:.3} bpfv, E_RMS {:.4} ({}, {} handles)",
        m.bytes.len(),
        m.bpfv,
        m.errors.erms,
        encoded.coding_name(),
        encoded.handles
    );
    Ok(())
}
