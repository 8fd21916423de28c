//! The position layer's encoder (`format-spec.md` section 4.2): every frame's positions on a
//! uniform grid, each frame's anchor chosen by estimating its cost, coded by the player's
//! [`crate::player::coding::positions`] (one definition of the prediction for both sides).
//!
//! The grid step sets the error: a uniform grid of step `s` leaves at most `s / 2` per axis
//! (so at most `s sqrt(3) / 2` per vertex, [`step_for_max_error`]) and, on smooth data, an RMS
//! of `s / sqrt(12)` per coordinate ([`step_for_erms`]).

use crate::animation::Animation;
use crate::player::coding::CodingError;
use crate::player::coding::positions::{
    Anchor, FLOAT_CODING, Grid, MAX_DISTANCE, Traversal, anchor_field, estimate_frame, rig_on_grid,
};
use crate::player::header::MAX_QUANTISED;

/// Why a position layer could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PositionError {
    /// A step that is not positive and finite, or a grid beyond the format's range.
    #[error("position grid: {0}")]
    Grid(String),
    /// Parts that do not fit together (a bug in the caller).
    #[error(transparent)]
    Coding(#[from] CodingError),
}

/// The grid step whose uniform quantisation error is `erms` (E_RMS units: 1000 RMS over
/// half the rest diagonal): `s = sqrt(12) E_RMS d / 2000`.
pub fn step_for_erms(animation: &Animation, erms: f64) -> f64 {
    12f64.sqrt() * erms * animation.rest_bounds().diagonal() / 2000.0
}

/// The largest grid step whose worst vertex error, `s sqrt(3) / 2` plus the f32 rounding of
/// `o + s q`, stays within `percent` of the rest diagonal.
pub fn step_for_max_error(animation: &Animation, percent: f64) -> f64 {
    let bound = percent / 100.0 * animation.rest_bounds().diagonal();
    // The reconstruction o + s q rounds twice in f32: allow four ulps of the largest
    // coordinate, then keep a margin of 1e-4 for the f64 -> f32 step.
    let bounds = animation.frame_bounds();
    let largest = (0..3)
        .map(|a| bounds.min[a].abs().max(bounds.max[a].abs()) as f64)
        .fold(0.0, f64::max);
    let rounding = 4.0 * largest * f32::EPSILON as f64;
    ((bound - rounding * 3f64.sqrt()) * 2.0 / 3f64.sqrt() * (1.0 - 1e-4)).max(0.0)
}

/// The grid of step `step` over an animation: the origin at every frame's per-axis minimum.
/// Refuses a step so small that a coordinate would lie beyond 2^24 steps.
pub fn grid_for(animation: &Animation, step: f64) -> Result<Grid, PositionError> {
    let b = animation.frame_bounds();
    let s = step as f32;
    let extent = (0..3)
        .map(|a| b.max[a] as f64 - b.min[a] as f64)
        .fold(0.0, f64::max);
    if !(s.is_finite() && s > 0.0) {
        return Err(PositionError::Grid(format!(
            "step {step} is not positive and finite"
        )));
    }
    if extent / s as f64 > (MAX_QUANTISED - 2) as f64 {
        return Err(PositionError::Grid(format!(
            "step {step} is finer than the format allows for an extent of {extent} (2^24 steps)"
        )));
    }
    Ok(Grid::new(b.min, s)?)
}

/// The finest step [`grid_for`] accepts for an animation (2^24 - 2 steps across its largest
/// extent); finer needs the lossless float32 coding ([`Grid::float32`]).
pub fn finest_step(animation: &Animation) -> f64 {
    let b = animation.frame_bounds();
    let extent = (0..3)
        .map(|a| b.max[a] as f64 - b.min[a] as f64)
        .fold(0.0, f64::max);
    extent / (MAX_QUANTISED - 2) as f64
}

/// Every frame on the grid: `q = round((x - o) / s)` per axis (frame-major, N per frame); on
/// the float32 grid, each coordinate's key (`float_key`: lossless).
pub fn quantise_frames(animation: &Animation, grid: &Grid) -> Vec<[i32; 3]> {
    if grid.coding() == FLOAT_CODING {
        return animation
            .positions()
            .iter()
            .map(|&x| grid.nearest(x))
            .collect();
    }
    let (o, s) = (grid.origin(), grid.step() as f64);
    animation
        .positions()
        .iter()
        .map(|x| std::array::from_fn(|a| ((x[a] as f64 - o[a] as f64) / s).round() as i32))
        .collect()
}

/// A position layer ready to write: the grid, every frame's grid points and anchor.
#[derive(Clone, Debug, PartialEq)]
pub struct PositionLayer {
    grid: Grid,
    vertices: usize,
    frames: Vec<[i32; 3]>,
    anchors: Vec<Anchor>,
    spans: Vec<(usize, usize)>,
}

impl PositionLayer {
    /// Checks that the parts agree: whole frames of N points within 2^24 steps, one anchor a
    /// frame, each valid at its place in groups of `frames_per_group`.
    pub fn new(
        grid: Grid,
        vertices: usize,
        frames: Vec<[i32; 3]>,
        anchors: Vec<Anchor>,
        frames_per_group: usize,
    ) -> Result<PositionLayer, PositionError> {
        if frames_per_group == 0 {
            return Err(PositionError::Grid("groups of 0 frames".into()));
        }
        let spans = crate::container::group_spans(anchors.len(), frames_per_group, &[]);
        PositionLayer::in_groups(grid, vertices, frames, anchors, spans)
    }

    /// [`PositionLayer::new`] for the frame groups `spans` (`(first, count)`, covering the
    /// frames in order; see [`crate::container::group_spans`]).
    pub fn in_groups(
        grid: Grid,
        vertices: usize,
        frames: Vec<[i32; 3]>,
        anchors: Vec<Anchor>,
        spans: Vec<(usize, usize)>,
    ) -> Result<PositionLayer, PositionError> {
        let bad = |m: String| PositionError::Grid(m);
        let covered = spans.iter().try_fold(0, |next, &(first, count)| {
            (first == next && count > 0).then_some(first + count)
        });
        if covered != Some(anchors.len()) {
            return Err(bad(
                "frame groups that do not cover the frames in order".into()
            ));
        }
        if vertices == 0 || frames.len() != vertices * anchors.len() {
            return Err(bad(format!(
                "{} grid points for {} frames of {vertices} vertices",
                frames.len(),
                anchors.len()
            )));
        }
        if frames
            .iter()
            .any(|q| q.iter().any(|&x| !grid.holds(x as i64)))
        {
            return Err(bad("a grid point beyond 2^24 steps".into()));
        }
        for &(first, count) in &spans {
            for k in 0..count {
                anchors[first + k].check(k).map_err(bad)?;
            }
        }
        Ok(PositionLayer {
            grid,
            vertices,
            frames,
            anchors,
            spans,
        })
    }

    /// The grid.
    pub fn grid(&self) -> &Grid {
        &self.grid
    }
    /// N.
    pub fn vertices(&self) -> usize {
        self.vertices
    }
    /// P.
    pub fn frames(&self) -> usize {
        self.anchors.len()
    }
    /// Grid points, frame-major.
    pub fn points(&self) -> &[[i32; 3]] {
        &self.frames
    }
    /// Each frame's anchor.
    pub fn anchors(&self) -> &[Anchor] {
        &self.anchors
    }
    /// The most frames of the groups the anchors were chosen for.
    pub fn frames_per_group(&self) -> usize {
        self.spans.iter().map(|s| s.1).max().unwrap_or(1)
    }
    /// The frame groups `(first, count)` the anchors were chosen for.
    pub fn spans(&self) -> &[(usize, usize)] {
        &self.spans
    }
    /// How many frames use each anchor mode (none, frame, linear, rig, rig motion).
    pub fn anchor_counts(&self) -> [usize; 5] {
        let mut c = [0; 5];
        for a in &self.anchors {
            c[a.to_bytes()[0] as usize] += 1;
        }
        c
    }
}

/// Vertices the anchor estimate samples at most per frame (every k-th of the traversal).
const ESTIMATE_SAMPLES: usize = 4096;

/// Chooses each frame's anchor, group by group (groups of `frames_per_group`), by the
/// estimated cost of its residuals ([`estimate_frame`]) among: nothing, each earlier frame
/// of the group (up to 255 back), linear extrapolation and, with `rig` (the rig's frames on
/// the grid, frame-major), the rig and the rig's motion.
pub fn choose_anchors(
    frames: &[[i32; 3]],
    vertices: usize,
    frames_per_group: usize,
    traversal: &Traversal,
    rig: Option<&[[i32; 3]]>,
) -> Vec<Anchor> {
    let p = frames.len() / vertices.max(1);
    let spans = crate::container::group_spans(p, frames_per_group, &[]);
    choose_anchors_in(frames, vertices, &spans, traversal, rig)
}

/// [`choose_anchors`] for the frame groups `spans` (`(first, count)`).
pub fn choose_anchors_in(
    frames: &[[i32; 3]],
    vertices: usize,
    spans: &[(usize, usize)],
    traversal: &Traversal,
    rig: Option<&[[i32; 3]]>,
) -> Vec<Anchor> {
    let n = vertices;
    let p = frames.len() / n.max(1);
    let stride = n.div_ceil(ESTIMATE_SAMPLES).max(1);
    let mut field = vec![[0i32; 3]; n];
    let mut anchors = Vec::with_capacity(p);
    for &(first, count) in spans {
        let group = &frames[first * n..(first + count) * n];
        for k in 0..count {
            let mut candidates = vec![Anchor::None];
            candidates.extend((1..=k.min(MAX_DISTANCE)).map(|d| Anchor::Frame(d as u8)));
            if k >= 2 {
                candidates.push(Anchor::Linear);
            }
            if rig.is_some() {
                candidates.push(Anchor::Rig);
                if k >= 1 {
                    candidates.push(Anchor::RigMotion);
                }
            }
            let q = &group[k * n..(k + 1) * n];
            let rig_frame =
                |back: usize| rig.map(|r| &r[(first + k - back) * n..(first + k - back + 1) * n]);
            let mut best = (f64::INFINITY, Anchor::None);
            for a in candidates {
                anchor_field(
                    a,
                    k,
                    group,
                    (rig_frame(0), if k >= 1 { rig_frame(1) } else { None }),
                    &mut field,
                );
                let bits = estimate_frame(traversal, &field, q, stride);
                if bits < best.0 {
                    best = (bits, a);
                }
            }
            anchors.push(best.1);
        }
    }
    anchors
}

/// The rig's frames on the grid (frame-major), from `skin(p, out)` giving frame p as a
/// decoder skins it.
pub fn rig_points(
    grid: &Grid,
    vertices: usize,
    frames: usize,
    skin: &mut dyn FnMut(usize, &mut [[f32; 3]]),
) -> Vec<[i32; 3]> {
    let mut out = Vec::with_capacity(vertices * frames);
    let mut x = vec![[0f32; 3]; vertices];
    let mut q = Vec::with_capacity(vertices);
    for p in 0..frames {
        skin(p, &mut x);
        rig_on_grid(grid, &x, &mut q);
        out.extend_from_slice(&q);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::animation::{Cache, Mesh, Timing};

    fn clip() -> Animation {
        let rest = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 2.0, 0.0],
            [0.0, 0.0, 2.0],
        ];
        let positions: Vec<[f32; 3]> = (0..5)
            .flat_map(|k| {
                rest.iter()
                    .map(move |v| [v[0] + 0.1 * k as f32, v[1], v[2] - 0.05 * k as f32])
            })
            .collect();
        Animation::new(
            Mesh {
                positions: rest,
                triangles: vec![[0, 1, 2], [0, 2, 3]],
            },
            Cache {
                vertices: 4,
                positions,
                timing: Timing::default(),
            },
        )
        .unwrap()
    }

    #[test]
    fn steps_follow_the_error_formulas() {
        let a = clip();
        // Rest diagonal sqrt(1 + 4 + 4) = 3.
        let s = step_for_erms(&a, 1.0);
        assert!((s - 12f64.sqrt() * 3.0 / 2000.0).abs() < 1e-12);
        let m = step_for_max_error(&a, 1.0);
        // 1% of 3 is 0.03: a step of 0.03 * 2 / sqrt(3) less the margins.
        let ideal = 0.03 * 2.0 / 3f64.sqrt();
        assert!(m < ideal && m > 0.999 * ideal, "{m} vs {ideal}");
    }

    #[test]
    fn quantised_frames_are_within_half_a_step() {
        let a = clip();
        let g = grid_for(&a, 0.01).unwrap();
        let q = quantise_frames(&a, &g);
        assert_eq!(q.len(), 4 * 5);
        for p in 0..5 {
            for v in 0..4 {
                let x = g.position(q[p * 4 + v]);
                for ax in 0..3 {
                    assert!((x[ax] - a.frame(p)[v][ax]).abs() <= 0.005 + 1e-6);
                }
            }
        }
        assert!(grid_for(&a, 1e-9).is_err());
        assert!(grid_for(&a, 0.0).is_err());
    }

    #[test]
    fn steady_motion_picks_linear_and_repeats_pick_their_frame() {
        let a = clip();
        let g = grid_for(&a, 0.001).unwrap();
        let mut q = quantise_frames(&a, &g);
        // Frames 0..5 move steadily; append frames 0 and 1 again.
        let again: Vec<[i32; 3]> = q[..8].to_vec();
        q.extend(again);
        let t = Traversal::new(4, a.triangles());
        let anchors = choose_anchors(&q, 4, 16, &t, None);
        assert_eq!(anchors[2], Anchor::Linear);
        assert_eq!(anchors[4], Anchor::Linear);
        assert_eq!(anchors[5], Anchor::Frame(5));
        assert_eq!(anchors[6], Anchor::Frame(5));
        let layer = PositionLayer::new(g, 4, q, anchors, 16).unwrap();
        assert_eq!(layer.anchor_counts().iter().sum::<usize>(), 7);
    }
}
