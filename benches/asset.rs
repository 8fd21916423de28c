//! The whole asset against its tracks one by one: `corpus/fox-skinned/Fox.glb` (Survey, Walk,
//! Run) encoded once with its three tracks on one rig (weights, rest pose, UVs, material and
//! image once) against three encodes of one track each (`--animation NAME`), each with the
//! CLI's defaults for a skinned asset (a handle per joint, the skin's 4 influences, automatic
//! precision). Prints bytes, fit seconds (median of `FLATSKIN_BENCH_REPS`, default 3) and the
//! decoded E_RMS of every track, and writes `benches/results/asset.md`.
//!
//! `cargo bench --bench asset`.

use std::fmt::Write as _;
use std::time::Instant;

use flatskin::fit::{FitParams, fit_with_progress};
use flatskin::rate::{self, RIG_ERROR_BOUND};
use flatskin::{EncodeOptions, Input, ReadOptions, load_animation};

/// One encode of the file (or of one track): bytes, median fit seconds, decoded E_RMS.
fn encode(animation: Option<&str>, reps: usize) -> (usize, f64, f64, usize) {
    let glb = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .join("corpus/fox-skinned/Fox.glb");
    let options = ReadOptions {
        animation: animation.map(str::to_string),
        ..ReadOptions::default()
    };
    let loaded = load_animation(
        &Input::Files {
            rest: None,
            frames: glb,
        },
        &options,
    )
    .unwrap();
    let skin = loaded.skin().expect("the fox is skinned");
    let a = loaded.animation();
    let params = FitParams {
        handles: skin.joints,
        influences: flatskin::Influences::AtMost(skin.influences),
        ..FitParams::default()
    };
    let mut seconds = Vec::new();
    let mut fitted = None;
    for _ in 0..reps {
        let clock = Instant::now();
        fitted = Some(fit_with_progress(a, &params, &mut |_| {}).unwrap());
        seconds.push(clock.elapsed().as_secs_f64());
    }
    seconds.sort_by(f64::total_cmp);
    let fitted = fitted.unwrap();
    let measured = rate::encode_near_rig(
        fitted.rig,
        a,
        fitted.report.erms,
        skin.influences,
        RIG_ERROR_BOUND,
        &EncodeOptions::default(),
        &mut |_| {},
    )
    .unwrap()
    .measured;
    (
        measured.bytes.len(),
        seconds[seconds.len() / 2],
        measured.errors.erms,
        a.frames(),
    )
}

fn main() {
    let reps: usize = std::env::var("FLATSKIN_BENCH_REPS")
        .ok()
        .and_then(|r| r.parse().ok())
        .unwrap_or(3);
    let mut table = String::from(
        "| encode | frames | bytes | fit s (median) | decoded E_RMS |\n|---|---:|---:|---:|---:|\n",
    );
    let (bytes, fit, erms, frames) = encode(None, reps);
    writeln!(
        table,
        "| Fox.glb, three tracks in one file | {frames} | {bytes} | {fit:.2} | {erms:.4} |"
    )
    .unwrap();
    let (mut total, mut total_fit) = (0, 0.0);
    for track in ["Survey", "Walk", "Run"] {
        let (b, f, e, p) = encode(Some(track), reps);
        writeln!(
            table,
            "| `--animation {track}` alone | {p} | {b} | {f:.2} | {e:.4} |"
        )
        .unwrap();
        total += b;
        total_fit += f;
    }
    writeln!(
        table,
        "| the three alone, together | {frames} | {total} | {total_fit:.2} | |"
    )
    .unwrap();
    writeln!(
        table,
        "\nOne file is {:.2}x the bytes of the three ({bytes} against {total}), fit in {:.2}x the seconds.",
        bytes as f64 / total as f64,
        fit / total_fit
    )
    .unwrap();
    print!("{table}");
    let out = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .join("benches/results/asset.md");
    let text = format!(
        "# The whole asset against its tracks one by one\n\n`cargo bench --bench asset` ({reps} fits each, median; this machine, 2 cores). Every file \
         carries the mesh, its UVs, material and PNG (26,764 bytes of it); weights and rest pose are \
         written once in the one-file encode, three times in the separate ones.\n\n{table}"
    );
    std::fs::write(&out, text).unwrap();
}
