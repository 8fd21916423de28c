//! Scale: how an encode's time and memory grow with the frames and with the vertices.
//!
//! Builds clips from the research corpus, as issue 15's table does: samba played forward and
//! back (x1, x2, x4, x8; P up to 1,400) and elephant-gallop subdivided at edge midpoints (s0,
//! s1; N up to 169k), every frame alike. `FLATSKIN_SCALE=full` adds samba x32 (P = 5,600,
//! 670 MB) and elephant s2 (677k vertices) and s3 (2.7M vertices, 1.6 GB): about an hour and
//! 6 GB of disk in all. Each clip is written as mesh.obj + frames.pc2 to a temporary folder
//! and encoded by the release binary, `flatskin encode CLIP -H 30 --json`, one process per
//! clip so that its peak memory (`VmHWM`) is its own. Printed: a Markdown table (N, P, raw MB,
//! fit s, encode s, peak MiB and its ratio to the raw float32 size, E_RMS of the float rig and
//! of the decoded file), then the exponents `b` of `seconds ~ P^b` (samba rows) and
//! `seconds ~ N^b` (elephant rows) by least squares on the logs.
//!
//! `cargo bench --bench scale` (FLATSKIN_CORPUS: where the corpus is, FLATSKIN_SCALE=full);
//! names after `--` encode only the clips so named
//! (`cargo bench --bench scale -- "samba x8" "elephant s1"`). `--mapped` also encodes each
//! clip with its frames read through a map of the file (`--memory-limit 0`), checks that the
//! file is the same byte for byte and adds a "(mapped)" row; the "anon MiB" column is the
//! peak of the process's own (anonymous) memory, without the mapped file's pages.
//! `FLATSKIN_SCALE_DIR=DIR` writes the clips (and the `.fsk` files) to DIR and keeps them there,
//! so that one clip can be encoded again by hand (`flatskin encode "DIR/elephant s2" -H 30`).
//! The machine should be otherwise idle: these are wall-clock seconds of single runs.

use std::collections::HashMap;
use std::path::Path;
use std::process::Command;

use flatskin::formats::{write_obj, write_pc2};
use flatskin::{Cache, Input, ReadOptions, load_animation};

mod common;

/// One midpoint subdivision: every edge gets a vertex at its midpoint (in the rest pose and
/// every frame), every triangle becomes four.
fn subdivide(
    rest: &[[f32; 3]],
    triangles: &[[u32; 3]],
    frames: &Cache,
) -> (Vec<[f32; 3]>, Vec<[u32; 3]>, Cache) {
    let n = rest.len();
    let mut edges: HashMap<(u32, u32), u32> = HashMap::new();
    let mut ends: Vec<(u32, u32)> = Vec::new();
    let mut mid = |a: u32, b: u32| {
        let key = (a.min(b), a.max(b));
        *edges.entry(key).or_insert_with(|| {
            ends.push(key);
            (n + ends.len() - 1) as u32
        })
    };
    let mut out = Vec::with_capacity(4 * triangles.len());
    for &[a, b, c] in triangles {
        let (ab, bc, ca) = (mid(a, b), mid(b, c), mid(c, a));
        out.extend([[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]);
    }
    let extend = |v: &[[f32; 3]]| -> Vec<[f32; 3]> {
        let mut x = v.to_vec();
        x.extend(ends.iter().map(|&(a, b)| {
            let (p, q) = (v[a as usize], v[b as usize]);
            std::array::from_fn(|k| 0.5 * (p[k] + q[k]))
        }));
        x
    };
    let rest2 = extend(rest);
    let mut positions = Vec::with_capacity(rest2.len() * frames.frames());
    for f in 0..frames.frames() {
        positions.extend(extend(frames.frame(f)));
    }
    let cache = Cache {
        vertices: rest2.len(),
        positions,
        timing: frames.timing.clone(),
    };
    (rest2, out, cache)
}

/// One row of the table.
struct Row {
    label: String,
    series: char,
    n: usize,
    p: usize,
    raw_mb: f64,
    fit_s: f64,
    encode_s: f64,
    peak_mib: f64,
    anonymous_mib: f64,
    mapped: bool,
    rig_erms: f64,
    erms: f64,
}

/// Writes the clip, encodes it with the release binary (frames in memory, then, with
/// `mapped`, read through a map: the same file is asserted) and reads the JSON summaries.
fn run(
    label: &str,
    series: char,
    dir: &Path,
    (rest, triangles): (&[[f32; 3]], &[[u32; 3]]),
    cache: &Cache,
    mapped: bool,
    keep: bool,
) -> Vec<Row> {
    let clip = dir.join(label);
    std::fs::create_dir_all(&clip).unwrap();
    write_obj(&clip.join("mesh.obj"), rest, triangles).unwrap();
    write_pc2(&clip.join("frames.pc2"), cache).unwrap();
    let (n, p) = (cache.vertices, cache.frames());
    let raw_mb = (12 * n * p) as f64 / 1e6;
    let mut rows = Vec::new();
    for map in [false, true].into_iter().take(1 + mapped as usize) {
        let how = if map { " (mapped)" } else { "" };
        eprintln!("{label}{how}: {n} vertices x {p} frames ({raw_mb:.0} MB), encoding ...");
        let fsk = dir.join(format!("{label}{}.fsk", if map { "-mapped" } else { "" }));
        let out = Command::new(env!("CARGO_BIN_EXE_flatskin"))
            .arg("encode")
            .arg(&clip)
            .args(["-H", "30", "--json", "--memory-limit"])
            .arg(if map { "0" } else { "none" })
            .arg("-o")
            .arg(&fsk)
            .output()
            .expect("run flatskin");
        assert!(
            out.status.success(),
            "{label}{how}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON summary");
        assert_eq!(v["frames_mapped"], map, "{label}{how}");
        if map {
            let memory = dir.join(format!("{label}.fsk"));
            assert!(
                std::fs::read(&memory).unwrap() == std::fs::read(&fsk).unwrap(),
                "{label}: the mapped encode wrote a different file"
            );
        }
        let num = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
        rows.push(Row {
            label: format!("{label}{how}"),
            series,
            n,
            p,
            raw_mb,
            fit_s: num("fit_seconds"),
            encode_s: num("seconds"),
            peak_mib: num("peak_memory_mib"),
            anonymous_mib: num("peak_anonymous_mib"),
            mapped: map,
            rig_erms: num("rig_erms"),
            erms: num("erms"),
        });
    }
    if !keep {
        std::fs::remove_dir_all(&clip).ok();
    }
    rows
}

/// The slope of `ln y` against `ln x` by least squares.
fn exponent(points: &[(f64, f64)]) -> f64 {
    let m = points.len() as f64;
    let (lx, ly): (Vec<f64>, Vec<f64>) = points.iter().map(|&(x, y)| (x.ln(), y.ln())).unzip();
    let (mx, my) = (lx.iter().sum::<f64>() / m, ly.iter().sum::<f64>() / m);
    let sxy: f64 = lx.iter().zip(&ly).map(|(x, y)| (x - mx) * (y - my)).sum();
    let sxx: f64 = lx.iter().map(|x| (x - mx).powi(2)).sum();
    sxy / sxx
}

fn main() {
    let full = std::env::var("FLATSKIN_SCALE").is_ok_and(|v| v == "full");
    let mapped = std::env::args().any(|a| a == "--mapped");
    let only: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let wanted = |label: &str| only.is_empty() || only.iter().any(|o| o == label);
    let corpus = common::research_corpus();
    let temporary = tempfile::tempdir().unwrap();
    let kept = std::env::var_os("FLATSKIN_SCALE_DIR").map(std::path::PathBuf::from);
    let dir = kept.as_deref().unwrap_or(temporary.path());
    std::fs::create_dir_all(dir).unwrap();
    let load = |clip: &str| {
        let path = corpus.join(clip);
        if !path.join("frames.pc2").is_file() {
            eprintln!(
                "skipping {clip}: not found in {} (FLATSKIN_CORPUS)",
                corpus.display()
            );
            return None;
        }
        Some(
            load_animation(&Input::Clip(path), &ReadOptions::default())
                .unwrap()
                .into_animation(),
        )
    };
    let mut rows = Vec::new();
    if let Some(samba) = load("samba") {
        let ks: &[usize] = if full {
            &[1, 2, 4, 8, 32]
        } else {
            &[1, 2, 4, 8]
        };
        for &k in ks {
            let label = if k == 1 {
                "samba".to_string()
            } else {
                format!("samba x{k}")
            };
            if !wanted(&label) {
                continue;
            }
            let cache = common::back_and_forth(&samba, k);
            rows.extend(run(
                &label,
                'P',
                dir,
                (samba.rest(), samba.triangles()),
                &cache,
                mapped,
                kept.is_some(),
            ));
        }
    }
    if let Some(elephant) = load("elephant-gallop") {
        let levels = if full { 3 } else { 1 };
        let (mut rest, mut triangles) = (elephant.rest().to_vec(), elephant.triangles().to_vec());
        let mut cache = Cache {
            vertices: elephant.vertices(),
            positions: elephant.positions().to_vec(),
            timing: elephant.timing().clone(),
        };
        drop(elephant);
        let label = |level: usize| {
            if level == 0 {
                "elephant".to_string()
            } else {
                format!("elephant s{level}")
            }
        };
        let last = (0..=levels).filter(|&l| wanted(&label(l))).max();
        for level in 0..=last.unwrap_or(0) {
            if level > 0 {
                (rest, triangles, cache) = subdivide(&rest, &triangles, &cache);
            }
            if wanted(&label(level)) {
                rows.extend(run(
                    &label(level),
                    'N',
                    dir,
                    (&rest, &triangles),
                    &cache,
                    mapped,
                    kept.is_some(),
                ));
            }
        }
    }
    println!(
        "| clip | N | P | raw MB | fit s | encode s | peak MiB (x raw) | anon MiB (x raw) | E_RMS float rig / decoded |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---|");
    for r in &rows {
        println!(
            "| {} | {} | {} | {:.0} | {:.1} | {:.1} | {:.0} ({:.1}) | {:.0} ({:.1}) | {:.3} / {:.3} |",
            r.label,
            r.n,
            r.p,
            r.raw_mb,
            r.fit_s,
            r.encode_s,
            r.peak_mib,
            r.peak_mib * 1.048_576 / r.raw_mb,
            r.anonymous_mib,
            r.anonymous_mib * 1.048_576 / r.raw_mb,
            r.rig_erms,
            r.erms
        );
    }
    for (series, what) in [('P', "P (samba)"), ('N', "N (elephant)")] {
        let pts = |f: fn(&Row) -> f64| -> Vec<(f64, f64)> {
            rows.iter()
                .filter(|r| r.series == series && !r.mapped)
                .map(|r| (if series == 'P' { r.p } else { r.n } as f64, f(r)))
                .collect()
        };
        if pts(|r| r.encode_s).len() >= 2 {
            println!(
                "\nexponent of time in {what}: fit {:.2}, encode {:.2}",
                exponent(&pts(|r| r.fit_s)),
                exponent(&pts(|r| r.encode_s))
            );
        }
    }
}
