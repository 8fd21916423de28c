//! Reading speed of the scene readers against PC2 of the same positions, in one process:
//! Maya's Alembic file (`maya-bone-anim`, shared corpus) against its `frames.pc2`, Blender's
//! fixtures (tests/data/blender: Alembic, USD text and binary, glTF), and a text USD point
//! cache of elephant-gallop (42k points x 48 samples) written here from its `frames.pc2`.
//! Median seconds over `FLATSKIN_BENCH_REPS` reads (default 5), MB/s of the file, and the
//! ratio to reading the same positions from PC2.
//!
//! `cargo bench --bench readers`.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use flatskin::formats::{self, ReadOptions};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

mod common;

/// A research clip's folder, if it is there.
fn corpus(clip: &str) -> Option<PathBuf> {
    let p = common::research_corpus().join(clip);
    p.is_dir().then_some(p)
}

/// Median seconds to read `path` (and the frames x vertices read).
fn time_read(path: &Path, reps: usize) -> (f64, usize, usize) {
    let mut seconds = Vec::new();
    let mut shape = (0, 0);
    for _ in 0..reps {
        let clock = Instant::now();
        let c =
            formats::read_cache(path, &ReadOptions::default()).unwrap_or_else(|e| panic!("{e}"));
        seconds.push(clock.elapsed().as_secs_f64());
        shape = (c.cache.frames(), c.cache.vertices);
    }
    (median(seconds), shape.0, shape.1)
}

/// A text USD layer of a PC2's positions, faces from the OBJ.
fn write_usda(pc2: &Path, obj: &Path, out: &Path) {
    let cache = formats::read_pc2(pc2).unwrap();
    let mesh = formats::read_obj(obj).unwrap();
    let mut f = std::io::BufWriter::new(std::fs::File::create(out).unwrap());
    writeln!(
        f,
        "#usda 1.0\n(\n    upAxis = \"Y\"\n    timeCodesPerSecond = 24\n)\n"
    )
    .unwrap();
    writeln!(f, "def Mesh \"Mesh\"\n{{").unwrap();
    let counts = vec!["3"; mesh.triangles.len()].join(", ");
    writeln!(f, "    int[] faceVertexCounts = [{counts}]").unwrap();
    let indices: Vec<String> = mesh
        .triangles
        .iter()
        .flatten()
        .map(|i| i.to_string())
        .collect();
    writeln!(f, "    int[] faceVertexIndices = [{}]", indices.join(", ")).unwrap();
    writeln!(f, "    point3f[] points.timeSamples = {{").unwrap();
    for p in 0..cache.frames() {
        let points: Vec<String> = cache
            .frame(p)
            .iter()
            .map(|v| format!("({}, {}, {})", v[0], v[1], v[2]))
            .collect();
        writeln!(f, "        {p}: [{}],", points.join(", ")).unwrap();
    }
    writeln!(f, "    }}\n}}").unwrap();
}

fn main() {
    let reps: usize = std::env::var("FLATSKIN_BENCH_REPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5)
        .max(1);
    let fixtures = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/..")).join("tests/data/blender");
    let dir = tempfile::tempdir().unwrap();
    // (label, file, the PC2 of the same positions if any)
    let mut rows: Vec<(String, PathBuf, Option<PathBuf>)> = Vec::new();
    if let Some(maya) = corpus("maya-bone-anim") {
        rows.push((
            "Maya Alembic".into(),
            maya.join("anim.abc"),
            Some(maya.join("frames.pc2")),
        ));
    } else {
        eprintln!("skipping maya-bone-anim: not found (set FLATSKIN_CORPUS)");
    }
    for (label, name) in [
        ("Blender Alembic", "blender.abc"),
        ("Blender USD text", "blender.usda"),
        ("Blender USD binary", "blender.usdc"),
        ("Blender glTF skin", "blender_skin.glb"),
    ] {
        rows.push((label.into(), fixtures.join(name), None));
    }
    if let Some(elephant) = corpus("elephant-gallop") {
        let usda = dir.path().join("elephant.usda");
        write_usda(
            &elephant.join("frames.pc2"),
            &elephant.join("mesh.obj"),
            &usda,
        );
        rows.push((
            "elephant USD text".into(),
            usda,
            Some(elephant.join("frames.pc2")),
        ));
    }
    println!(
        "| input | frames x vertices | MB | read s (median of {reps}) | MB/s | x PC2 of the same positions |"
    );
    println!("|---|---:|---:|---:|---:|---:|");
    for (label, file, pc2) in rows {
        let mb = std::fs::metadata(&file).unwrap().len() as f64 / 1e6;
        let (s, p, n) = time_read(&file, reps);
        let ratio = pc2
            .map(|pc2| format!("{:.1}", s / time_read(&pc2, reps).0))
            .unwrap_or_else(|| "-".into());
        println!(
            "| {label} | {p} x {n} | {mb:.2} | {s:.4} | {:.0} | {ratio} |",
            mb / s
        );
    }
}
