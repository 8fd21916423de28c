//! The skinning routine reproduces a real rig: the fox-skinned ground truth.

use crate::common;

use flatskin::skinning::Affine;
use flatskin::{Input, ReadOptions, Rig, load_animation};

#[test]
fn fox_ground_truth_rig_reproduces_its_frames() {
    let (a, rig) = common::fox_ground_truth();
    let (n, p) = (a.vertices(), a.frames());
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
        .into_animation();
    let h = 3;
    let n = a.vertices();
    let weights: Vec<f32> = (0..n * h)
        .map(|k| ((k * 7919) % 101) as f32 / 101.0)
        .collect();
    let transforms: Vec<Affine> = (0..h)
        .map(|j| std::array::from_fn(|k| ((j * 12 + k) as f32 * 0.37).sin()))
        .collect();
    let rig = Rig::new(a.rest().to_vec(), h, weights, transforms).unwrap();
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
