//! The rate-distortion sweep behind `flatskin rd`: flatskin at several handle counts,
//! sparsities and precisions next to three baselines implemented here, every point measured on
//! what its decoder reconstructs.
//!
//! Methods (the `method` column of `rd.csv`):
//!
//! - `raw-f32-zstd`: the frames as f32, zstd-compressed (lossless);
//! - `quantised-positions`: every coordinate on a grid of `2^b` steps across the animation's
//!   largest extent, differences to the previous frame as zigzag varints, zstd;
//! - `pca`: PCA of the trajectory matrix (Alexa and Mueller 2000): mean shape plus `r` principal
//!   shapes and their per-frame coefficients, each quantised to 14-bit levels of its largest
//!   magnitude, zstd;
//! - `flatskin-lossless`: the fitted rig in f32 (the paper's convention, plus rest pose and
//!   triangles in the file);
//! - `flatskin-open`: the fitted dense rig rounded open-loop at the three finest rungs of the
//!   precision ladder;
//! - `flatskin`: closed-loop rigs with K influences (the sweep's K values below h, and K = h,
//!   dense) at the precision ladder;
//! - `flatskin-positions`: the position layer alone (format 1.2), its grid step chosen for
//!   each of the sweep's `position_errors` (`positions::step_for_erms`), then measured; 0:
//!   the float32 positions bit for bit (position coding 2);
//! - `flatskin-rig+positions`: the layer on the largest h's dense closed-loop rig (a middle
//!   rung), at the position errors below that rig's own.
//!
//! `flatskin` in the plots is the lower envelope of all four flatskin methods.
//!
//! The sweep, its plotting and the published numbers it plots against live in this crate, out
//! of the codec library (`flatskin`), whose public API it uses like any other program.
#![warn(missing_docs)]
// Index loops read like the equations in numeric code.
#![allow(clippy::needless_range_loop)]

use std::time::Instant;

use nalgebra::DMatrix;

use flatskin::animation::Animation;
use flatskin::container::EncodeOptions;
use flatskin::fit::{self, FitParams};
use flatskin::metrics::{self, ErrorAccumulator, ErrorReport};
use flatskin::player::varint::{VarintReader, put_varint, unzigzag, zigzag};
use flatskin::positions::step_for_erms;
use flatskin::quantise;
use flatskin::rate::{self, Coding, LADDER, Measured, RateError};
use flatskin::rig::Rig;

/// One point of the sweep (a row of `rd.csv`).
#[derive(Clone, Debug, PartialEq)]
pub struct Point {
    /// Clip name.
    pub clip: String,
    /// Method (see the module documentation).
    pub method: String,
    /// Its settings, as `key=value` separated by spaces.
    pub settings: String,
    /// Whole-file bytes.
    pub bytes: u64,
    /// Whole-file bits per vertex per frame.
    pub bpfv: f64,
    /// HIS's convention (rigs only).
    pub bpfv_his: Option<f64>,
    /// Decoded errors.
    pub errors: ErrorReport,
    /// Encoding seconds (a rig's share of its fit included).
    pub encode_s: f64,
    /// Decoded frames per second.
    pub decode_fps: f64,
}

/// The CSV header of `rd.csv`.
pub const CSV_HEADER: &str = "clip,method,settings,bytes,bpfv,bpfv_his,erms,erms_centered,kg,max_err_pct_diag,encode_s,decode_fps";

impl Point {
    /// The point as a CSV row (no newline).
    pub fn csv(&self) -> String {
        format!(
            "{},{},{},{},{:.5},{},{:.6},{:.6},{:.6},{:.6},{:.3},{:.1}",
            self.clip,
            self.method,
            self.settings,
            self.bytes,
            self.bpfv,
            self.bpfv_his.map_or(String::new(), |b| format!("{b:.5}")),
            self.errors.erms,
            self.errors.erms_centered,
            self.errors.kg,
            self.errors.max_err_pct_diag,
            self.encode_s,
            self.decode_fps
        )
    }
}

/// What the sweep covers.
#[derive(Clone, Debug, PartialEq)]
pub struct Sweep {
    /// Handle counts fitted (those beyond a clip's limits are skipped).
    pub handles: Vec<usize>,
    /// Influences per vertex of the closed-loop rigs.
    pub influences: Vec<usize>,
    /// Bits of the quantised-positions baseline.
    pub position_bits: Vec<u8>,
    /// Ranks of the PCA baseline.
    pub pca_ranks: Vec<usize>,
    /// E_RMS aimed at by the position layer's points (the grid step follows from each; 0:
    /// lossless).
    pub position_errors: Vec<f64>,
    /// Container options.
    pub options: EncodeOptions,
}

impl Default for Sweep {
    fn default() -> Self {
        Sweep {
            handles: vec![12, 24, 40],
            influences: rate::INFLUENCES.to_vec(),
            position_bits: vec![8, 10, 12, 14, 16, 18, 20],
            pca_ranks: vec![2, 4, 8, 16, 32, 64],
            position_errors: vec![
                100.0, 30.0, 10.0, 3.0, 1.0, 0.3, 0.1, 0.03, 0.01, 0.003, 0.001, 0.0003, 0.0,
            ],
            options: EncodeOptions::default(),
        }
    }
}

/// Measures decoded positions (all frames, frame-major) against the animation.
fn errors_of(animation: &Animation, decoded: &[[f32; 3]]) -> ErrorReport {
    let n = animation.vertices();
    let mut acc = ErrorAccumulator::for_animation(animation);
    for (p, frame) in decoded.chunks_exact(n).enumerate() {
        acc.add_frame(animation.frame(p), frame)
            .expect("same vertex count");
    }
    acc.report()
}

fn zstd_bytes(raw: &[u8]) -> Vec<u8> {
    zstd::bulk::compress(raw, 19).expect("in-memory compression")
}

fn unzstd(bytes: &[u8], size: usize) -> Vec<u8> {
    zstd::bulk::decompress(bytes, size).expect("our own stream")
}

/// The lossless baseline: f32 frames, zstd. Returns the bytes, the decoded positions and the
/// encode and decode seconds.
pub fn raw_f32(animation: &Animation) -> (Vec<u8>, Vec<[f32; 3]>, f64, f64) {
    let clock = Instant::now();
    let raw: Vec<u8> = animation
        .positions()
        .iter()
        .flatten()
        .flat_map(|x| x.to_le_bytes())
        .collect();
    let packed = zstd_bytes(&raw);
    let encode_s = clock.elapsed().as_secs_f64();
    let clock = Instant::now();
    let back = unzstd(&packed, raw.len());
    let decoded: Vec<[f32; 3]> = back
        .chunks_exact(12)
        .map(|b| {
            std::array::from_fn(|a| f32::from_le_bytes(b[4 * a..4 * a + 4].try_into().unwrap()))
        })
        .collect();
    (packed, decoded, encode_s, clock.elapsed().as_secs_f64())
}

/// The quantised-positions baseline at `bits`: returns the bytes, the decoded positions and
/// the encode and decode seconds.
pub fn quantised_positions(animation: &Animation, bits: u8) -> (Vec<u8>, Vec<[f32; 3]>, f64, f64) {
    let clock = Instant::now();
    let b = animation.frame_bounds();
    let extent = (0..3)
        .map(|a| b.max[a] as f64 - b.min[a] as f64)
        .fold(0.0, f64::max)
        .max(f64::MIN_POSITIVE);
    let step = extent / ((1u64 << bits) - 1) as f64;
    let n = animation.vertices();
    let q: Vec<[i32; 3]> = animation
        .positions()
        .iter()
        .map(|v| std::array::from_fn(|a| ((v[a] as f64 - b.min[a] as f64) / step).round() as i32))
        .collect();
    let mut raw = Vec::with_capacity(q.len() * 3);
    for (k, v) in q.iter().enumerate() {
        let prev = if k >= n { q[k - n] } else { [0; 3] };
        for a in 0..3 {
            put_varint(&mut raw, zigzag(v[a] - prev[a]));
        }
    }
    let mut bytes = (raw.len() as u32).to_le_bytes().to_vec();
    bytes.extend(zstd_bytes(&raw));
    let encode_s = clock.elapsed().as_secs_f64();
    // Decode.
    let clock = Instant::now();
    let len = u32::from_le_bytes(bytes[..4].try_into().unwrap()) as usize;
    let raw = unzstd(&bytes[4..], len);
    let mut reader = VarintReader::new(&raw);
    let mut grid: Vec<[i32; 3]> = Vec::with_capacity(q.len());
    for k in 0..q.len() {
        let prev = if k >= n { grid[k - n] } else { [0; 3] };
        let v = std::array::from_fn(|a| {
            prev[a] + unzigzag(reader.next_unsigned().expect("our own stream"))
        });
        grid.push(v);
    }
    let decoded = grid
        .iter()
        .map(|v| std::array::from_fn(|a| (b.min[a] as f64 + step * v[a] as f64) as f32))
        .collect();
    (bytes, decoded, encode_s, clock.elapsed().as_secs_f64())
}

/// Uniform quantisation of `values` to `bits`-bit levels of their largest magnitude: the step
/// and the integers.
fn quantise_block(values: &[f64], bits: u8) -> (f64, Vec<i32>) {
    let max = values.iter().fold(0f64, |m, v| m.max(v.abs()));
    let step = if max > 0.0 {
        max / ((1i64 << (bits - 1)) - 1) as f64
    } else {
        1.0
    };
    (
        step,
        values.iter().map(|v| (v / step).round() as i32).collect(),
    )
}

/// The PCA baseline (Alexa and Mueller 2000) at rank `rank`: bytes, decoded positions, encode
/// and decode seconds.
pub fn pca(animation: &Animation, rank: usize) -> (Vec<u8>, Vec<[f32; 3]>, f64, f64) {
    const BITS: u8 = 14;
    let clock = Instant::now();
    let (n, p) = (animation.vertices(), animation.frames());
    let m = 3 * n;
    let mut mean = vec![0f64; m];
    for f in 0..p {
        for (k, v) in animation.frame(f).iter().flatten().enumerate() {
            mean[k] += *v as f64 / p as f64;
        }
    }
    // Centred trajectory matrix X (p x 3N) and its Gram matrix X X^T.
    let x = DMatrix::<f64>::from_fn(p, m, |f, k| {
        animation.frame(f)[k / 3][k % 3] as f64 - mean[k]
    });
    let gram = &x * x.transpose();
    let eig = gram.symmetric_eigen();
    let mut order: Vec<usize> = (0..p).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let r = rank.min(p);
    // Coefficients C = U_r S_r (p x r), basis B = X^T U_r S_r^-1 (3N x r).
    let mut coeffs = Vec::with_capacity(p * r);
    let mut basis = Vec::with_capacity(m * r);
    for &c in order.iter().take(r) {
        let s = eig.eigenvalues[c].max(0.0).sqrt();
        let u = eig.eigenvectors.column(c);
        for f in 0..p {
            coeffs.push(u[f] * s);
        }
        let b = x.transpose() * u;
        for k in 0..m {
            basis.push(if s > 0.0 { b[k] / s } else { 0.0 });
        }
    }
    let (mean_step, mean_q) = quantise_block(&mean, 20);
    let (coef_step, coef_q) = quantise_block(&coeffs, BITS);
    let (basis_step, basis_q) = quantise_block(&basis, BITS);
    let mut raw = Vec::new();
    let mut prev = 0i32;
    for &q in &mean_q {
        put_varint(&mut raw, zigzag(q.wrapping_sub(prev)));
        prev = q;
    }
    for &q in coef_q.iter().chain(&basis_q) {
        put_varint(&mut raw, zigzag(q));
    }
    let mut bytes = Vec::new();
    for s in [mean_step, coef_step, basis_step] {
        bytes.extend(s.to_le_bytes());
    }
    bytes.extend((raw.len() as u32).to_le_bytes());
    bytes.extend(zstd_bytes(&raw));
    let encode_s = clock.elapsed().as_secs_f64();
    // Decode: A = mean + C B^T.
    let clock = Instant::now();
    let mut decoded = vec![[0f32; 3]; n * p];
    for f in 0..p {
        for k in 0..m {
            let mut v = mean_q[k] as f64 * mean_step;
            for c in 0..r {
                v += coef_q[c * p + f] as f64 * coef_step * basis_q[c * m + k] as f64 * basis_step;
            }
            decoded[f * n + k / 3][k % 3] = v as f32;
        }
    }
    (bytes, decoded, encode_s, clock.elapsed().as_secs_f64())
}

/// Runs the sweep on one clip, calling `progress` with a message per step and `point` with
/// every point as it is measured.
pub fn sweep_clip(
    clip: &str,
    animation: &Animation,
    sweep: &Sweep,
    progress: &mut dyn FnMut(&str),
    point: &mut dyn FnMut(Point),
) -> Result<(), RateError> {
    let mut out = Points {
        clip,
        vertices: animation.vertices(),
        frames: animation.frames(),
        point,
    };
    baselines(animation, sweep, progress, &mut out);
    for &e in &sweep.position_errors {
        progress(&format!("position layer, E_RMS {e}"));
        let step = step_for_erms(animation, e);
        let clock = Instant::now();
        let m = rate::encode_positions(animation, step, None, &sweep.options)?;
        out.emit(
            "flatskin-positions",
            format!("step={step:.4e}"),
            m.bytes.len() as u64,
            None,
            m.errors,
            clock.elapsed().as_secs_f64(),
            m.decode_seconds,
        );
    }
    let (n, p) = (out.vertices, out.frames);
    let fitted: Vec<usize> = sweep
        .handles
        .iter()
        .copied()
        .filter(|&h| h <= n && h <= 3 * p)
        .collect();
    for &h in &fitted {
        progress(&format!("fitting {h} handles"));
        let clock = Instant::now();
        let rig = fit::fit(
            animation,
            &FitParams {
                handles: h,
                ..FitParams::default()
            },
        )?;
        let fit_s = clock.elapsed().as_secs_f64();
        rigs(animation, sweep, &rig, h, fit_s, progress, &mut out)?;
        if Some(&h) == fitted.last() {
            rig_and_layers(animation, sweep, &rig, h, fit_s, progress, &mut out)?;
        }
    }
    Ok(())
}

/// Where the sweep's points go, with what a [`Point`] needs of its clip.
struct Points<'a> {
    clip: &'a str,
    vertices: usize,
    frames: usize,
    point: &'a mut dyn FnMut(Point),
}

impl Points<'_> {
    /// One point.
    #[allow(clippy::too_many_arguments)]
    fn emit(
        &mut self,
        method: &str,
        settings: String,
        bytes: u64,
        bpfv_his: Option<f64>,
        errors: ErrorReport,
        encode_s: f64,
        decode_s: f64,
    ) {
        let (n, p) = (self.vertices, self.frames);
        (self.point)(Point {
            clip: self.clip.to_string(),
            method: method.to_string(),
            settings,
            bytes,
            bpfv: metrics::bpfv(bytes, n, p),
            bpfv_his,
            errors,
            encode_s,
            decode_fps: p as f64 / decode_s.max(1e-9),
        });
    }

    /// One point of an `h`-handle rig's encoding (with HIS's bpfv).
    fn emit_rig(&mut self, method: &str, settings: String, h: usize, m: &Measured, encode_s: f64) {
        let his = Some(metrics::bpfv_his(h, self.vertices, self.frames));
        let bytes = m.bytes.len() as u64;
        self.emit(
            method,
            settings,
            bytes,
            his,
            m.errors,
            encode_s,
            m.decode_seconds,
        );
    }
}

/// The baselines: raw f32 with zstd, quantised positions, PCA.
fn baselines(
    animation: &Animation,
    sweep: &Sweep,
    progress: &mut dyn FnMut(&str),
    out: &mut Points,
) {
    progress("raw f32 + zstd");
    let (bytes, decoded, enc, dec) = raw_f32(animation);
    let errors = errors_of(animation, &decoded);
    out.emit(
        "raw-f32-zstd",
        "zstd=19".into(),
        bytes.len() as u64,
        None,
        errors,
        enc,
        dec,
    );
    for &b in &sweep.position_bits {
        progress(&format!("quantised positions, {b} bits"));
        let (bytes, decoded, enc, dec) = quantised_positions(animation, b);
        let errors = errors_of(animation, &decoded);
        let settings = format!("bits={b}");
        out.emit(
            "quantised-positions",
            settings,
            bytes.len() as u64,
            None,
            errors,
            enc,
            dec,
        );
    }
    let p = out.frames;
    for &r in sweep.pca_ranks.iter().filter(|&&r| r < p) {
        progress(&format!("PCA, rank {r}"));
        let (bytes, decoded, enc, dec) = pca(animation, r);
        let errors = errors_of(animation, &decoded);
        out.emit(
            "pca",
            format!("rank={r}"),
            bytes.len() as u64,
            None,
            errors,
            enc,
            dec,
        );
    }
}

/// The ladder's rungs the sweep walks: all but the [`rate::FINE_RUNGS`] finest.
const SWEEP_END: usize = LADDER.len() - rate::FINE_RUNGS;

/// One fitted rig's points (`h` handles asked): lossless, open-loop rounding at the finest
/// rungs, and the closed-loop ladder at each of the sweep's influence counts.
fn rigs(
    animation: &Animation,
    sweep: &Sweep,
    rig: &Rig,
    h: usize,
    fit_s: f64,
    progress: &mut dyn FnMut(&str),
    out: &mut Points,
) -> Result<(), RateError> {
    let clock = Instant::now();
    let m = rate::encode_and_measure(rig, animation, &Coding::Lossless, &sweep.options)?;
    out.emit_rig(
        "flatskin-lossless",
        format!("h={h}"),
        h,
        &m,
        fit_s + clock.elapsed().as_secs_f64(),
    );
    // Dense open-loop rounding is only worth plotting at the finest precisions; the
    // closed-loop rigs walk the whole ladder.
    let mut runs = vec![("flatskin-open", h.min(255), false, SWEEP_END - 3)];
    runs.extend(
        rate::influence_counts(&sweep.influences, h)
            .into_iter()
            .map(|kk| ("flatskin", kk, true, 0)),
    );
    for (method, kk, closed_loop, first_rung) in runs {
        progress(&if closed_loop {
            format!("h {h}: closed-loop sparse refit, K = {kk}")
        } else {
            format!("h {h}: open-loop rounding")
        });
        let clock = Instant::now();
        let prepared = quantise::prepare(rig, animation, kk, closed_loop)?;
        let prep_s = clock.elapsed().as_secs_f64();
        for k in first_rung..SWEEP_END {
            let clock = Instant::now();
            let q = rate::rung(k, kk, closed_loop);
            let m = rate::encode_prepared(&prepared, animation, &q, &sweep.options)?;
            out.emit_rig(
                method,
                settings_text(h, &q),
                h,
                &m,
                fit_s + prep_s + clock.elapsed().as_secs_f64(),
            );
        }
    }
    Ok(())
}

/// The largest rig (dense, closed loop, a middle rung) with a position layer on top, at the
/// sweep's position errors below the rig's own.
fn rig_and_layers(
    animation: &Animation,
    sweep: &Sweep,
    rig: &Rig,
    h: usize,
    fit_s: f64,
    progress: &mut dyn FnMut(&str),
    out: &mut Points,
) -> Result<(), RateError> {
    let clock = Instant::now();
    let prepared = quantise::prepare(rig, animation, h.min(255), true)?;
    let q = rate::rung(SWEEP_END / 2, h.min(255), true);
    let quantised = quantise::quantise_prepared(&prepared, animation, &q)?;
    let rig_only = rate::encode_prepared(&prepared, animation, &q, &sweep.options)?;
    let base_s = fit_s + clock.elapsed().as_secs_f64();
    for &e in sweep
        .position_errors
        .iter()
        .filter(|&&e| e < rig_only.errors.erms)
    {
        progress(&format!("h {h} with a position layer, E_RMS {e}"));
        let clock = Instant::now();
        let step = step_for_erms(animation, e);
        let m = rate::encode_positions(animation, step, Some((&quantised).into()), &sweep.options)?;
        out.emit_rig(
            "flatskin-rig+positions",
            format!("{} step={step:.4e}", settings_text(h, &q)),
            h,
            &m,
            base_s + clock.elapsed().as_secs_f64(),
        );
    }
    Ok(())
}

fn settings_text(h: usize, q: &quantise::Quantisation) -> String {
    format!(
        "h={h} K={} wbits={} rbits={} mbits={}",
        q.influences, q.weight_bits, q.rest_bits, q.matrix_bits
    )
}

/// Published rate-distortion points (E_RMS at bpfv) for a clip: Luo et al. 2019 and HIS 2020
/// (ALGORITHM.md), plotted for reference.
pub fn published(clip: &str) -> Vec<(&'static str, f64, f64)> {
    let luo = "Luo et al. 2019 (published)";
    let his = "HIS 2020 (published, HIS bpfv)";
    match clip {
        "horse-gallop" => vec![
            (luo, 7.1, 33.3),
            (luo, 14.2, 5.6),
            (luo, 23.5, 1.7),
            (his, 7.1, 4.5),
            (his, 14.2, 1.16),
            (his, 21.37, 0.35),
        ],
        "elephant-gallop" => vec![(luo, 6.8, 29.5), (his, 16.89, 0.46)],
        "chicken-crossing" => vec![(luo, 4.1, 12.3), (luo, 5.8, 6.9)],
        "elastic-cow" => vec![(luo, 2.9, 61.6), (luo, 6.9, 11.3), (his, 5.20, 3.23)],
        "crane" => vec![(his, 8.85, 0.73)],
        "samba" => vec![(his, 6.64, 0.86)],
        _ => vec![],
    }
}

/// The lower envelope of points (bpfv, E_RMS): the points no other beats on both.
pub fn pareto(mut pts: Vec<(f64, f64)>) -> Vec<(f64, f64)> {
    pts.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let mut out: Vec<(f64, f64)> = Vec::new();
    for p in pts {
        if out.last().is_none_or(|l| p.1 < l.1) {
            out.push(p);
        }
    }
    out
}

/// An SVG plot of E_RMS against bpfv (both logarithmic) for one clip: each method's points and
/// the line through its lower envelope, published points as crosses, a legend. Points with
/// E_RMS 0 (lossless) cannot be on a log scale and are listed in the legend instead.
pub fn svg(clip: &str, points: &[Point]) -> String {
    let mut methods: Vec<&str> = Vec::new();
    for p in points {
        if !methods.contains(&p.method.as_str()) {
            methods.push(&p.method);
        }
    }
    let refs = published(clip);
    let plotted: Vec<(f64, f64)> = points
        .iter()
        .filter(|p| p.errors.erms > 0.0)
        .map(|p| (p.bpfv, p.errors.erms))
        .chain(refs.iter().map(|r| (r.1, r.2)))
        .collect();
    let plot = Plot::around(&plotted);
    let mut s = plot.frame(clip);
    let mut legend_y = T + 10.0;
    for (c, method) in methods.iter().enumerate() {
        let colour = COLOURS[c % COLOURS.len()];
        let mine: Vec<&Point> = points.iter().filter(|p| p.method == *method).collect();
        s += &plot.series(method, &mine, colour, legend_y);
        legend_y += 20.0;
    }
    // flatskin's envelope over all its codings: the curve a user gets from rate control.
    let dashed = "stroke=\"black\" stroke-width=\"1.5\" stroke-dasharray=\"6 3\"";
    if let Some(path) =
        plot.envelope(&mut points.iter().filter(|p| p.method.starts_with("flatskin")))
    {
        s += &format!("<polyline points=\"{path}\" fill=\"none\" {dashed}/>\n");
        s += &legend(legend_y, dashed, "flatskin envelope (all codings)");
        legend_y += 20.0;
    }
    s += &plot.published(&refs, legend_y);
    s += "</svg>\n";
    s
}

/// The plot's size and margins (left, right: the legend, top, bottom).
const W: f64 = 820.0;
const H: f64 = 520.0;
const L: f64 = 70.0;
const R: f64 = 290.0;
const T: f64 = 40.0;
const B: f64 = 50.0;

/// The methods' colours, in order.
const COLOURS: [&str; 9] = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf",
    "#bcbd22",
];

/// Log-log axes from decade `lx0` to `lx1` (bpfv) and `ly0` to `ly1` (E_RMS).
struct Plot {
    lx0: f64,
    lx1: f64,
    ly0: f64,
    ly1: f64,
}

impl Plot {
    /// Whole decades around the points (0.1 to 10 on both axes without any).
    fn around(plotted: &[(f64, f64)]) -> Plot {
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &(x, y) in plotted {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        if plotted.is_empty() {
            (x0, x1, y0, y1) = (0.1, 10.0, 0.1, 10.0);
        }
        Plot {
            lx0: x0.log10().floor(),
            lx1: x1.log10().ceil().max(x0.log10().floor() + 1.0),
            ly0: y0.log10().floor(),
            ly1: y1.log10().ceil().max(y0.log10().floor() + 1.0),
        }
    }

    fn px(&self, x: f64) -> f64 {
        L + (x.log10() - self.lx0) / (self.lx1 - self.lx0) * (W - L - R)
    }

    fn py(&self, y: f64) -> f64 {
        H - B - (y.log10() - self.ly0) / (self.ly1 - self.ly0) * (H - T - B)
    }

    /// The SVG's start: title, grid and axes (one line per decade), axis labels.
    fn frame(&self, clip: &str) -> String {
        let mut s = format!(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{W}\" height=\"{H}\" viewBox=\"0 0 {W} {H}\" font-family=\"sans-serif\" font-size=\"12\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n<text x=\"{}\" y=\"24\" font-size=\"16\" text-anchor=\"middle\">{clip}: E_RMS against whole-file bpfv</text>\n",
            (L + W - R) / 2.0
        );
        for d in self.lx0 as i32..=self.lx1 as i32 {
            let x = self.px(10f64.powi(d));
            s += &format!(
                "<line x1=\"{x:.1}\" y1=\"{T}\" x2=\"{x:.1}\" y2=\"{}\" stroke=\"#ddd\"/>\n<text x=\"{x:.1}\" y=\"{}\" text-anchor=\"middle\">{}</text>\n",
                H - B,
                H - B + 16.0,
                10f64.powi(d)
            );
        }
        for d in self.ly0 as i32..=self.ly1 as i32 {
            let y = self.py(10f64.powi(d));
            s += &format!(
                "<line x1=\"{L}\" y1=\"{y:.1}\" x2=\"{}\" y2=\"{y:.1}\" stroke=\"#ddd\"/>\n<text x=\"{}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>\n",
                W - R,
                L - 6.0,
                y + 4.0,
                10f64.powi(d)
            );
        }
        s += &format!(
            "<rect x=\"{L}\" y=\"{T}\" width=\"{}\" height=\"{}\" fill=\"none\" stroke=\"black\"/>\n<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">bits per vertex per frame (whole file, log)</text>\n<text x=\"18\" y=\"{}\" text-anchor=\"middle\" transform=\"rotate(-90 18 {})\">E_RMS (log)</text>\n",
            W - L - R,
            H - T - B,
            (L + W - R) / 2.0,
            H - 12.0,
            (T + H - B) / 2.0,
            (T + H - B) / 2.0
        );
        s
    }

    /// The polyline points of the lower envelope of points with E_RMS > 0, when it has two.
    fn envelope(&self, pts: &mut dyn Iterator<Item = &Point>) -> Option<String> {
        let env = pareto(
            pts.filter(|p| p.errors.erms > 0.0)
                .map(|p| (p.bpfv, p.errors.erms))
                .collect(),
        );
        (env.len() > 1).then(|| {
            env.iter()
                .map(|&(x, y)| format!("{:.1},{:.1}", self.px(x), self.py(y)))
                .collect::<Vec<_>>()
                .join(" ")
        })
    }

    /// One method's envelope, its points and its legend entry at height `legend_y`.
    fn series(&self, method: &str, mine: &[&Point], colour: &str, legend_y: f64) -> String {
        let mut s = String::new();
        if let Some(path) = self.envelope(&mut mine.iter().copied()) {
            s += &format!(
                "<polyline points=\"{path}\" fill=\"none\" stroke=\"{colour}\" stroke-width=\"2\"/>\n"
            );
        }
        for p in mine.iter().filter(|p| p.errors.erms > 0.0) {
            s += &format!(
                "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"2.5\" fill=\"{colour}\" fill-opacity=\"0.6\"><title>{} {}: {:.3} bpfv, E_RMS {:.4}</title></circle>\n",
                self.px(p.bpfv),
                self.py(p.errors.erms),
                p.method,
                p.settings,
                p.bpfv,
                p.errors.erms
            );
        }
        let lossless = mine.iter().find(|p| p.errors.erms == 0.0);
        let label = match lossless {
            Some(p) => format!("{method} (E_RMS 0 at {:.2} bpfv)", p.bpfv),
            None => method.to_string(),
        };
        s += &legend(
            legend_y,
            &format!("stroke=\"{colour}\" stroke-width=\"3\""),
            &label,
        );
        s
    }

    /// The literature's points as crosses, with a legend entry per publication from
    /// `legend_y` down.
    fn published(&self, refs: &[(&'static str, f64, f64)], mut legend_y: f64) -> String {
        let mut s = String::new();
        let mut seen: Vec<&str> = Vec::new();
        for &(name, x, y) in refs {
            let colour = if name.starts_with("Luo") {
                "#000"
            } else {
                "#777"
            };
            let (cx, cy) = (self.px(x), self.py(y));
            s += &format!(
                "<path d=\"M{:.1},{:.1} l8,8 m0,-8 l-8,8\" stroke=\"{colour}\" stroke-width=\"2\"><title>{name}: {x} bpfv, E_RMS {y}</title></path>\n",
                cx - 4.0,
                cy - 4.0
            );
            if !seen.contains(&name) {
                seen.push(name);
                s += &format!(
                    "<path d=\"M{:.1},{:.1} l8,8 m0,-8 l-8,8\" stroke=\"{colour}\" stroke-width=\"2\"/>\n<text x=\"{}\" y=\"{:.1}\">{name}</text>\n",
                    W - R + 20.0,
                    legend_y - 4.0,
                    W - R + 42.0,
                    legend_y + 4.0
                );
                legend_y += 20.0;
            }
        }
        s
    }
}

/// A legend entry at height y: a line drawn with `stroke` (SVG attributes), then the label.
fn legend(y: f64, stroke: &str, label: &str) -> String {
    format!(
        "<line x1=\"{}\" y1=\"{y:.1}\" x2=\"{}\" y2=\"{y:.1}\" {stroke}/>\n<text x=\"{}\" y=\"{:.1}\">{label}</text>\n",
        W - R + 12.0,
        W - R + 36.0,
        W - R + 42.0,
        y + 4.0
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pareto_keeps_the_lower_envelope() {
        let env = pareto(vec![
            (1.0, 5.0),
            (2.0, 6.0),
            (3.0, 1.0),
            (0.5, 9.0),
            (4.0, 1.0),
        ]);
        assert_eq!(env, vec![(0.5, 9.0), (1.0, 5.0), (3.0, 1.0)]);
    }
}
