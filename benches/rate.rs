//! Rate control's own cost: for each research clip (../shared/corpus, or `FLATSKIN_CORPUS`;
//! a clip not there is skipped with a message), the search at 2, 4, 8 and 15 bpfv and at
//! E_RMS 0.03 and 0.01 (`pipeline::encode` with [`Strategy::TargetBpfv`] /
//! [`Strategy::TargetErms`], the command line's defaults), timed, next to a plain encode at
//! the settings it chose, timed in the same run: for a rig, `encode -H h --influences K` at
//! its precisions ([`Strategy::Fixed`]); for a position layer, the layer on its grid
//! ([`rate::encode_positions`]); for both, the two added. The ratio is the search's time over
//! the plain encode's.
//!
//! `cargo bench --bench rate`. `FLATSKIN_BENCH_CLIPS=a,b` picks clips, `FLATSKIN_BENCH_TARGETS`
//! targets (`2,4,8,15` as bpfv, `e0.03` as E_RMS).

mod common;

use std::time::Instant;

use flatskin::pipeline::{self, Coded};
use flatskin::rate::{self, Layout};
use flatskin::{EncodeSettings, Influences, Input, ReadOptions, Strategy, load_animation};

/// The targets of the table: bpfv, then E_RMS.
fn targets() -> Vec<Strategy> {
    let given = std::env::var("FLATSKIN_BENCH_TARGETS").ok();
    let list = given.as_deref().unwrap_or("2,4,8,15,e0.03,e0.01");
    list.split(',')
        .map(|t| match t.strip_prefix('e') {
            Some(e) => Strategy::TargetErms(e.parse().expect("an E_RMS")),
            None => Strategy::TargetBpfv(t.parse().expect("a bpfv")),
        })
        .collect()
}

fn main() {
    let corpus = common::research_corpus();
    let wanted = std::env::var("FLATSKIN_BENCH_CLIPS").ok();
    let mut clips: Vec<String> = match &wanted {
        Some(w) => w.split(',').map(str::to_string).collect(),
        None => std::fs::read_dir(&corpus)
            .map(|d| {
                d.filter_map(|e| e.ok())
                    .filter(|e| e.path().join("frames.pc2").is_file())
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .collect()
            })
            .unwrap_or_default(),
    };
    clips.sort();
    if clips.is_empty() {
        println!(
            "no research clips under {} (docs/corpus.md)",
            corpus.display()
        );
        return;
    }
    println!(
        "| clip | target | chosen | bpfv | E_RMS | search s | plain s | search / plain |\n|---|---|---|---|---|---|---|---|"
    );
    for clip in clips {
        let path = corpus.join(&clip);
        if !path.join("frames.pc2").is_file() {
            println!("{} not found: skipped", path.display());
            continue;
        }
        let loaded = load_animation(&Input::Clip(path), &ReadOptions::default()).unwrap();
        for strategy in targets() {
            let settings = EncodeSettings {
                strategy,
                ..EncodeSettings::default()
            };
            let clock = Instant::now();
            let encoded = pipeline::encode(&loaded, &settings, &mut |_| {});
            let search = clock.elapsed().as_secs_f64();
            let target = match strategy {
                Strategy::TargetBpfv(b) => format!("{b} bpfv"),
                Strategy::TargetErms(e) => format!("E_RMS {e}"),
                _ => unreachable!(),
            };
            let encoded = match encoded {
                Ok(e) => e,
                Err(e) => {
                    println!("| {clip} | {target} | {e} | | | {search:.1} | | |");
                    continue;
                }
            };
            let Coded::Chosen(layout) = encoded.coded else {
                unreachable!("rate control chooses a layout")
            };
            let plain = plain_seconds(&loaded, layout);
            let m = &encoded.measured;
            println!(
                "| {clip} | {target} | {} | {:.3} | {:.4} | {search:.1} | {plain:.1} | {:.1} |",
                describe(layout),
                m.bpfv,
                m.errors.erms,
                search / plain
            );
        }
    }
}

/// The layout in words: handles, K and weight bits for a rig; the grid for a layer.
fn describe(layout: Layout) -> String {
    let rig = |h: usize, q: &flatskin::Quantisation| {
        let k = match q.influences {
            Influences::AtMost(k) => k.to_string(),
            Influences::All => "all".into(),
        };
        format!("rig h {h} K {k} w{}", q.weight_bits)
    };
    match layout {
        Layout::Rig { handles, settings } => rig(handles, &settings),
        Layout::Positions { step } => format!("positions {step:.2e}"),
        Layout::RigAndPositions {
            handles,
            settings,
            step,
        } => format!("{} + positions {step:.2e}", rig(handles, &settings)),
    }
}

/// Seconds of a plain encode at `layout`'s settings.
fn plain_seconds(loaded: &flatskin::formats::LoadedAnimation, layout: Layout) -> f64 {
    let a = loaded.animation();
    let options = flatskin::EncodeOptions::default();
    let rig = |handles: usize, q: flatskin::Quantisation| {
        let settings = EncodeSettings {
            handles: Some(handles),
            influences: Some(q.influences),
            strategy: Strategy::Fixed {
                weight_bits: q.weight_bits,
                rest_bits: q.rest_bits,
                matrix_bits: q.matrix_bits,
                open_loop: false,
            },
            ..EncodeSettings::default()
        };
        let clock = Instant::now();
        pipeline::encode(loaded, &settings, &mut |_| {}).unwrap();
        clock.elapsed().as_secs_f64()
    };
    let positions = |step: f64| {
        let clock = Instant::now();
        rate::encode_positions(a, step, None, &options).unwrap();
        clock.elapsed().as_secs_f64()
    };
    match layout {
        Layout::Rig { handles, settings } => rig(handles, settings),
        Layout::Positions { step } => positions(step),
        Layout::RigAndPositions {
            handles,
            settings,
            step,
        } => rig(handles, settings) + positions(step),
    }
}
