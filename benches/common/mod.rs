//! Shared by the benches: where the research clips are (`FLATSKIN_CORPUS`, else
//! ../shared/corpus; see docs/corpus.md), and horse-gallop fitted with h = 30 (3 iterations:
//! the coding cost depends on the sizes, not on the fit's quality) when it is there, else a
//! synthetic animation of the same size.

use std::path::{Path, PathBuf};

use flatskin::fit::{FitParams, fit};
use flatskin::skinning::{Affine, IDENTITY};
use flatskin::{Animation, Cache, Input, Mesh, ReadOptions, Rig, Timing, load_animation};

/// The folder of research clip folders: `FLATSKIN_CORPUS`, else `../shared/corpus`.
#[allow(dead_code)]
pub fn research_corpus() -> PathBuf {
    std::env::var_os("FLATSKIN_CORPUS")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/..")).join("../shared/corpus")
        })
}

/// `a` played forward then back, `k` times its length (k = 1: the clip itself): a long clip
/// with every frame a real one.
#[allow(dead_code)]
pub fn back_and_forth(a: &Animation, k: usize) -> Cache {
    let (n, p) = (a.vertices(), a.frames());
    let mut positions = Vec::with_capacity(n * p * k);
    for copy in 0..k {
        for f in 0..p {
            let f = if copy % 2 == 0 { f } else { p - 1 - f };
            positions.extend_from_slice(a.frame(f));
        }
    }
    Cache {
        vertices: n,
        positions,
        timing: a.timing().clone(),
    }
}

#[allow(dead_code)]
pub fn horse() -> (Animation, Rig) {
    let clip = research_corpus().join("horse-gallop");
    if clip.join("frames.pc2").is_file() {
        let a = load_animation(&Input::Clip(clip), &ReadOptions::default())
            .unwrap()
            .into_animation();
        let params = FitParams {
            handles: 30,
            max_iterations: Some(3),
            ..FitParams::default()
        };
        let rig = fit(&a, &params).unwrap();
        return (a, rig);
    }
    eprintln!(
        "{} not found (FLATSKIN_CORPUS, docs/corpus.md): a synthetic rig of the same size",
        clip.display()
    );
    let (n, p, h) = (8431, 48, 30);
    let rest: Vec<[f32; 3]> = (0..n)
        .map(|i| [i as f32 * 1e-4, (i % 89) as f32 * 1e-2, 0.3])
        .collect();
    let weights = (0..n * h)
        .map(|k| ((k * 7919) % 101) as f32 + 1.0)
        .collect::<Vec<f32>>()
        .chunks_exact(h)
        .flat_map(|row| {
            let s: f32 = row.iter().sum();
            row.iter().map(move |w| w / s).collect::<Vec<_>>()
        })
        .collect();
    let transforms: Vec<Affine> = (0..p * h)
        .map(|k| {
            let mut m = IDENTITY;
            m[3] = (k % 17) as f32 * 0.01;
            m
        })
        .collect();
    let rig = Rig::new(rest.clone(), h, weights, transforms).unwrap();
    let cache = Cache {
        vertices: n,
        positions: rig.skin_all(),
        timing: Timing::default(),
    };
    let mesh = Mesh {
        positions: rest,
        triangles: Vec::new(),
    };
    (Animation::new(mesh, cache).unwrap(), rig)
}

/// Median seconds of 15 runs.
#[allow(dead_code)]
pub fn median(f: &mut dyn FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..15)
        .map(|_| {
            let clock = std::time::Instant::now();
            f();
            clock.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}
