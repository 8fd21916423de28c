//! Alembic and USD out stream: peak memory of `flatskin decode` to `.abc`, `.usda`, `.usdc`
//! and (the baseline) `.pc2`, for samba (9,971 vertices) at 175 frames and played forward and back to
//! 5,600 frames, against the raw float32 size. Memory that stays flat in P is the writers
//! writing frames as they decode.
//!
//! `cargo bench --bench scene_out` (FLATSKIN_CORPUS: where the corpus is). Each clip is
//! encoded once (`-H 30`), then decoded once per format, one process each, so its peak
//! (`VmHWM`, in the `--json` summary) is its own. Printed: a Markdown table. The machine
//! should be otherwise idle: seconds are wall-clock seconds of single runs.

use std::process::Command;

use flatskin::formats::{write_obj, write_pc2};
use flatskin::{Input, ReadOptions, load_animation};

mod common;

fn flatskin(args: &[&str]) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_flatskin"))
        .args(args)
        .output()
        .expect("run flatskin");
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON summary")
}

fn main() {
    let samba = common::research_corpus().join("samba");
    if !samba.join("frames.pc2").exists() {
        eprintln!(
            "scene_out: {} is absent; nothing to measure",
            samba.display()
        );
        return;
    }
    let a = load_animation(&Input::Clip(samba.clone()), &ReadOptions::default())
        .expect("samba")
        .into_animation();
    let dir = tempfile::tempdir().expect("temporary folder");
    println!("| clip | N | P | raw MB | format | output MB | peak MiB | seconds |");
    println!("| --- | ---: | ---: | ---: | --- | ---: | ---: | ---: |");
    for k in [1usize, 32] {
        let (n, p) = (a.vertices(), a.frames());
        let cache = common::back_and_forth(&a, k);
        let clip = dir.path().join(format!("samba-x{k}"));
        std::fs::create_dir_all(&clip).unwrap();
        write_obj(&clip.join("mesh.obj"), a.rest(), a.triangles()).unwrap();
        write_pc2(&clip.join("frames.pc2"), &cache).unwrap();
        drop(cache);
        let fsk = dir.path().join(format!("samba-x{k}.fsk"));
        eprintln!("samba x{k}: encoding {} frames ...", p * k);
        flatskin(&[
            "encode",
            clip.to_str().unwrap(),
            "-H",
            "30",
            "-q",
            "--json",
            "-o",
            fsk.to_str().unwrap(),
        ]);
        std::fs::remove_dir_all(&clip).ok();
        for ext in ["pc2", "abc", "usda", "usdc"] {
            let out = dir.path().join(format!("out.{ext}"));
            let clock = std::time::Instant::now();
            let v = flatskin(&[
                "decode",
                fsk.to_str().unwrap(),
                "-o",
                out.to_str().unwrap(),
                "--json",
            ]);
            let seconds = clock.elapsed().as_secs_f64();
            let bytes = std::fs::metadata(&out).map_or(0, |m| m.len());
            println!(
                "| samba x{k} | {n} | {} | {:.0} | {ext} | {:.0} | {} | {seconds:.2} |",
                p * k,
                (12 * n * p * k) as f64 / 1e6,
                bytes as f64 / 1e6,
                v["peak_memory_mib"]
            );
            std::fs::remove_file(&out).ok();
        }
    }
}
