//! Sparse and rigid rigs against the dense fit, in one process, on the research clips
//! (`FLATSKIN_CORPUS`, else ../shared/corpus): per clip the dense flat-intersection fit (the
//! baseline), then `--influences K` fits of each handle kind; E_RMS of the float rig and of
//! the file decoded at the default coding, the fit's median seconds over the repetitions
//! (`FLATSKIN_BENCH_REPS`, default 1; at least 3 for the dense baseline, whose time varies
//! most between runs on a shared machine) and its ratio to the dense fit's, next to Dem
//! Bones' numbers (rigid, K = 8, as measured for issue 11).
//!
//! `cargo bench --bench sparse` (all clips) or `cargo bench --bench sparse -- horse-gallop`.
//!
//! `cargo bench --bench sparse -- --frames`: the fit's time against the clip's length (issue
//! 32: the sparse fit's iteration cap grew as sqrt(P), so its time as P^1.5): elastic-cow's
//! first 175 frames, then played 4 and 8 times over (P = 700, 1,400) with uniform noise of a
//! thousandth of the rest diagonal on every coordinate, so no two passes repeat; per length
//! the dense fit and the rigid K = 4 fit at h = 18, their seconds, E_RMS and iterations, and
//! each time's ratio to the 175-frame one.

use std::time::Instant;

use flatskin::EncodeOptions;
use flatskin::fit::{FitParams, fit_with_progress};
use flatskin::rate::{self, RIG_ERROR_BOUND};
use flatskin::{Influences, Input, ReadOptions, Transform, load_animation};

mod common;

/// (clip, handles, Dem Bones rigid K = 8 E_RMS)
const CLIPS: &[(&str, usize, Option<f64>)] = &[
    ("horse-gallop", 30, Some(1.50)),
    ("crane", 40, Some(1.91)),
    ("samba", 30, Some(2.54)),
    ("elastic-cow", 18, Some(4.77)),
    ("elephant-gallop", 25, Some(1.00)),
    ("fox-skinned", 24, None),
];

/// (influences, kind); `None`: the dense fit.
const MODES: &[Option<(usize, Transform)>] = &[
    None,
    Some((4, Transform::Affine)),
    Some((8, Transform::Affine)),
    Some((4, Transform::Similarity)),
    Some((4, Transform::Rigid)),
    Some((8, Transform::Rigid)),
];

/// Runs of the dense fit at least: the baseline of every ratio.
const DENSE_REPS: usize = 3;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// elastic-cow's first `base` frames played `passes` times, with noise (see the module
/// documentation).
fn long_clip(a: &flatskin::Animation, base: usize, passes: usize) -> flatskin::Animation {
    let n = a.vertices();
    let amplitude = 1e-3 * a.rest_bounds().diagonal() as f32;
    let mut state = 0x5EED_u64;
    let mut noise = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        amplitude * (((state >> 40) as f32) / (1u64 << 24) as f32 - 0.5)
    };
    let mut positions = Vec::with_capacity(n * base * passes);
    for _ in 0..passes {
        for p in 0..base {
            positions.extend(a.frame(p).iter().map(|v| v.map(|x| x + noise())));
        }
    }
    let cache = flatskin::Cache {
        vertices: n,
        positions,
        timing: flatskin::Timing::default(),
    };
    flatskin::Animation::new(a.mesh(), cache).unwrap()
}

/// The `--frames` table (see the module documentation).
fn frames_table() {
    let dir = common::research_corpus().join("elastic-cow");
    if !dir.join("frames.pc2").is_file() {
        eprintln!("skipping: {} not found", dir.display());
        return;
    }
    let a = load_animation(&Input::Clip(dir), &ReadOptions::default())
        .unwrap()
        .into_animation();
    println!("| P | fit | seconds | x P = 175 | E_RMS | iterations |");
    println!("|---:|---|---:|---:|---:|---:|");
    let mut first = [f64::NAN; 2];
    for passes in [1, 4, 8] {
        let clip = long_clip(&a, 175, passes);
        for (m, (name, influences, kind)) in [
            ("dense", None, Transform::Affine),
            ("rigid K = 4", Some(4), Transform::Rigid),
        ]
        .into_iter()
        .enumerate()
        {
            let params = FitParams {
                handles: 18,
                influences: influences.map_or(Influences::All, Influences::AtMost),
                transform: kind,
                ..FitParams::default()
            };
            let clock = Instant::now();
            let f = fit_with_progress(&clip, &params, &mut |_| {}).unwrap();
            let seconds = clock.elapsed().as_secs_f64();
            if passes == 1 {
                first[m] = seconds;
            }
            println!(
                "| {} | {name} | {seconds:.1} | {:.2} | {:.3} | {} |",
                clip.frames(),
                seconds / first[m],
                f.report.erms,
                f.report.iterations
            );
        }
    }
}

fn main() {
    if std::env::args().any(|a| a == "--frames") {
        frames_table();
        return;
    }
    let wanted: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    let reps: usize = std::env::var("FLATSKIN_BENCH_REPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1)
        .max(1);
    println!(
        "| clip | h | K | kind | E_RMS rig | E_RMS decoded | bpfv | fit s (median of {reps}, dense {}) | x dense | Dem Bones rigid K=8 |",
        reps.max(DENSE_REPS)
    );
    println!("|---|---:|---:|---|---:|---:|---:|---:|---:|---:|");
    for &(clip, h, dem_bones) in CLIPS {
        if !wanted.is_empty() && !wanted.iter().any(|w| w == clip) {
            continue;
        }
        let dir = common::research_corpus().join(clip);
        if !dir.join("frames.pc2").is_file() {
            eprintln!("skipping {clip}: {} not found", dir.display());
            continue;
        }
        let a = load_animation(&Input::Clip(dir), &ReadOptions::default())
            .unwrap()
            .into_animation();
        let mut dense_seconds = f64::NAN;
        for mode in MODES {
            let params = FitParams {
                handles: h,
                influences: mode.map_or(Influences::All, |m| Influences::AtMost(m.0)),
                transform: mode.map_or(Transform::Affine, |m| m.1),
                ..FitParams::default()
            };
            let mut times = Vec::new();
            let mut fitted = None;
            let runs = if mode.is_none() {
                reps.max(DENSE_REPS)
            } else {
                reps
            };
            for _ in 0..runs {
                let clock = Instant::now();
                let f = fit_with_progress(&a, &params, &mut |_| {}).unwrap();
                times.push(clock.elapsed().as_secs_f64());
                fitted = Some(f);
            }
            let f = fitted.unwrap();
            let seconds = median(times);
            if mode.is_none() {
                dense_seconds = seconds;
            }
            let k = mode.map_or(f.rig.handles(), |m| m.0);
            let m = rate::encode_near_rig(
                f.rig,
                &a,
                f.report.erms,
                k,
                RIG_ERROR_BOUND,
                &EncodeOptions::default(),
                &mut |_| {},
            )
            .unwrap()
            .measured;
            let (kname, kind) = match mode {
                None => ("all".to_string(), "affine (dense fit)".to_string()),
                Some((k, t)) => (k.to_string(), t.to_string()),
            };
            let dem = match (mode, dem_bones) {
                (Some((8, Transform::Rigid)), Some(d)) => format!("{d:.2}"),
                _ => String::new(),
            };
            println!(
                "| {clip} | {h} | {kname} | {kind} | {:.3} | {:.3} | {:.3} | {seconds:.2} | {:.2} | {dem} |",
                f.report.erms,
                m.errors.erms,
                m.bpfv,
                seconds / dense_seconds
            );
        }
    }
}
