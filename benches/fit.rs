//! The fit on the research clips (`FLATSKIN_CORPUS`, else ../shared/corpus; see
//! docs/corpus.md) at the published handle counts: prints a table of
//! E_RMS (against the targets), seconds per stage, wall time including reading the
//! input, and peak memory (each clip runs in its own child process so its peak is its own).
//! Plain alternation at the same iteration cap runs beside it as the in-process baseline.
//!
//! `cargo bench --bench fit` (all clips) or `cargo bench --bench fit -- horse-gallop crane`.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use flatskin::fit::{FitParams, fit_with_progress};
use flatskin::{Input, ReadOptions, load_animation};

/// (clip, handles, target E_RMS, target seconds)
const CLIPS: &[(&str, usize, f64, f64)] = &[
    ("horse-gallop", 30, 0.28, 4.0),
    ("elastic-cow", 18, 2.0, 5.0),
    ("samba", 30, 0.69, 15.0),
    ("crane", 40, 0.58, 20.0),
    ("elephant-gallop", 25, 0.37, 20.0),
    ("fox-skinned", 24, 0.1, f64::INFINITY),
];

fn peak_rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// Child: fit one clip and print one tab-separated result line.
/// The folder of research clip folders: `FLATSKIN_CORPUS`, else `../shared/corpus`.
fn corpus_dir() -> std::path::PathBuf {
    std::env::var_os("FLATSKIN_CORPUS")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| {
            Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/..")).join("../shared/corpus")
        })
}

fn child(spec: &str) {
    let mut parts = spec.split(':');
    let (clip, h, plain) = (
        parts.next().unwrap(),
        parts.next().unwrap().parse::<usize>().unwrap(),
        parts.next() == Some("plain"),
    );
    let dir = corpus_dir().join(clip);
    let clock = Instant::now();
    let a = load_animation(&Input::Clip(dir), &ReadOptions::default())
        .unwrap()
        .into_animation();
    let read = clock.elapsed().as_secs_f64();
    let params = FitParams {
        handles: h,
        acceleration: !plain,
        ..FitParams::default()
    };
    let f = fit_with_progress(&a, &params, &mut |_| {}).unwrap();
    let total = clock.elapsed().as_secs_f64();
    let s = f.report.seconds;
    let raw_mb = 12.0 * a.vertices() as f64 * a.frames() as f64 / 1048576.0;
    println!(
        "RESULT\t{}\t{}\t{}\t{:.4}\t{:.4}\t{}\t{:.2}\t{:.2}\t{:.2}\t{:.2}\t{:.2}\t{:.2}\t{:.1}\t{:.1}\t{:.2e}",
        a.vertices(),
        a.frames(),
        f.rig.handles(),
        f.report.erms,
        f.report.erms_flat,
        f.report.iterations,
        read,
        s[0],
        s[1],
        s[2],
        s[3],
        total,
        peak_rss_mb(),
        raw_mb,
        f.report.simplex_volume_ratio,
    );
}

fn run(exe: &str, spec: &str) -> Option<Vec<String>> {
    let out = Command::new(exe)
        .env("FLATSKIN_BENCH_CHILD", spec)
        .output()
        .ok()?;
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text.lines().find(|l| l.starts_with("RESULT\t"))?;
    Some(line.split('\t').skip(1).map(str::to_string).collect())
}

fn main() {
    if let Ok(spec) = std::env::var("FLATSKIN_BENCH_CHILD") {
        child(&spec);
        return;
    }
    let filter: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    let exe = std::env::current_exe().unwrap();
    let exe = exe.to_str().unwrap();
    let corpus = corpus_dir();
    if !corpus.is_dir() {
        println!("skipping: {} not found", corpus.display());
        return;
    }
    println!(
        "| clip | N | P | h | E_RMS | target | plain E_RMS | iters | read s | one-ring s | PCA s | local/global s | simplex s | total s | target s | peak MiB | raw MiB | simplex vol |"
    );
    println!(
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    );
    for &(clip, h, target, seconds) in CLIPS {
        if !filter.is_empty() && !filter.iter().any(|f| f == clip) {
            continue;
        }
        if !corpus.join(clip).join("frames.pc2").is_file() {
            println!("| {clip} | missing |");
            continue;
        }
        let Some(r) = run(exe, &format!("{clip}:{h}")) else {
            println!("| {clip} | failed |");
            continue;
        };
        let plain = run(exe, &format!("{clip}:{h}:plain")).map_or("-".into(), |p| p[3].clone());
        let ok = |v: &str, t: f64| {
            if v.parse::<f64>().unwrap_or(f64::INFINITY) <= t {
                "ok"
            } else {
                "MISS"
            }
        };
        println!(
            "| {clip} | {} | {} | {} | {} ({}) | {target} | {plain} | {} | {} | {} | {} | {} | {} | {} ({}) | {seconds} | {} | {} | {} |",
            r[0],
            r[1],
            r[2],
            r[3],
            ok(&r[3], target),
            r[5],
            r[6],
            r[7],
            r[8],
            r[9],
            r[10],
            r[11],
            ok(&r[11], seconds),
            r[12],
            r[13],
            r[14],
        );
    }
}
