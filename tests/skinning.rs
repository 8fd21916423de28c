//! The skinning routine reproduces a real rig: the fox-skinned ground truth.

mod common;

use std::fs;

use flatskin::skinning::Affine;
use flatskin::{Input, ReadOptions, Rig, load_animation};

/// Reads `gt_weights.txt` (`j0 w0 j1 w1 ...` per vertex) into dense N x h weights.
fn gt_weights(text: &str, handles: usize) -> Vec<f32> {
    let mut w = Vec::new();
    for line in text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
    {
        let mut row = vec![0f32; handles];
        let t: Vec<&str> = line.split_whitespace().collect();
        for pair in t.chunks_exact(2) {
            let j: usize = pair[0].parse().unwrap();
            row[j] += pair[1].parse::<f32>().unwrap();
        }
        w.extend(row);
    }
    w
}

#[test]
fn fox_ground_truth_rig_reproduces_its_frames() {
    let clip = common::corpus("fox-skinned");
    let a = load_animation(&Input::Clip(clip.clone()), &ReadOptions::default())
        .unwrap()
        .animation;
    let (n, p, h) = (a.vertices(), a.frames(), 24);
    let weights = gt_weights(&fs::read_to_string(clip.join("gt_weights.txt")).unwrap(), h);
    let raw = fs::read(clip.join("gt_transforms.f32")).unwrap();
    assert_eq!(raw.len(), p * h * 12 * 4);
    let transforms: Vec<Affine> = raw
        .chunks_exact(48)
        .map(|m| {
            std::array::from_fn(|k| f32::from_le_bytes(m[4 * k..4 * k + 4].try_into().unwrap()))
        })
        .collect();
    let rig = Rig::new(a.rest.clone(), h, weights, transforms).unwrap();
    assert_eq!(rig.frames(), p);
    let d = a.rest_bounds().diagonal();
    let mut frame = vec![[0f32; 3]; n];
    let mut worst = 0f64;
    for q in 0..p {
        rig.skin_frame(q, &mut frame);
        for (x, y) in frame.iter().zip(a.frame(q)) {
            let e = (0..3)
                .map(|k| (x[k] as f64 - y[k] as f64).powi(2))
                .sum::<f64>()
                .sqrt();
            worst = worst.max(e);
        }
    }
    assert!(
        worst < 1e-5 * d,
        "max error {worst} exceeds 1e-5 of the diagonal {d}"
    );
    // And through the metrics: the same routine, near-zero E_RMS.
    let r = flatskin::compare(&a, &rig.skin_all()).unwrap();
    assert!(r.erms < 1e-3, "{r:?}");
}

#[test]
fn skinning_is_the_same_on_any_thread_count() {
    let clip = common::corpus("cloth-drape");
    let a = load_animation(&Input::Clip(clip), &ReadOptions::default())
        .unwrap()
        .animation;
    let h = 3;
    let n = a.vertices();
    let weights: Vec<f32> = (0..n * h)
        .map(|k| ((k * 7919) % 101) as f32 / 101.0)
        .collect();
    let transforms: Vec<Affine> = (0..h)
        .map(|j| std::array::from_fn(|k| ((j * 12 + k) as f32 * 0.37).sin()))
        .collect();
    let rig = Rig::new(a.rest.clone(), h, weights, transforms).unwrap();
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| rig.skin_all())
    };
    let one = run(1);
    assert_eq!(one, run(2));
    assert_eq!(one, run(3));
}
