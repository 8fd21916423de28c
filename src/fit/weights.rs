//! Non-negative skinning weights for given handles: a vertex's normal equations over a set of
//! handles, and the constrained least squares on them. The fit uses them for the vertices the
//! minimum-volume simplex leaves out, the quantiser for its sparse closed loop.

use nalgebra::DMatrix;
use rayon::prelude::*;

use crate::animation::Animation;

/// `M_jl = sum_p T_jp^T T_lp` (4x4 row-major) for `j <= l`, indexed `j * h + l`: with it, a
/// vertex's Gram matrix over handles is `G_jl = [r; 1]^T M_jl [r; 1]`.
pub(crate) fn pair_moments(transforms: &[[f64; 12]], h: usize, p: usize) -> Vec<[f64; 16]> {
    let mut m = vec![[0f64; 16]; h * h];
    m.par_iter_mut().enumerate().for_each(|(jl, out)| {
        let (j, l) = (jl / h, jl % h);
        if j > l {
            return;
        }
        for f in 0..p {
            let (a, b) = (&transforms[f * h + j], &transforms[f * h + l]);
            for r in 0..4 {
                for c in 0..4 {
                    out[4 * r + c] += (0..3).map(|x| a[4 * x + r] * b[4 * x + c]).sum::<f64>();
                }
            }
        }
    });
    m
}

/// `M_jl` for any pair from the moments [`pair_moments`] stores for `j <= l`
/// (`M_lj = M_jl^T`).
pub(crate) fn pair_moment(m: &[[f64; 16]], h: usize, j: usize, l: usize) -> [f64; 16] {
    if j <= l {
        m[j * h + l]
    } else {
        let x = &m[l * h + j];
        std::array::from_fn(|e| x[4 * (e % 4) + e / 4])
    }
}

/// `[r; 1]^T M [r; 1]` for a 4x4 row-major moment `M` (a pair moment's value at a vertex).
pub(crate) fn moment_form(mm: &[f64; 16], rest: &[f64; 3]) -> f64 {
    let r = [rest[0], rest[1], rest[2], 1.0];
    let mut g = 0.0;
    for a in 0..4 {
        for e in 0..4 {
            g += r[a] * mm[4 * a + e] * r[e];
        }
    }
    g
}

/// A vertex's Gram matrix over the handles `support` (c x c, row-major) from the pair
/// moments: `G_xy = [r; 1]^T M_jl [r; 1]`.
pub(crate) fn gram_on(m: &[[f64; 16]], h: usize, rest: &[f64; 3], support: &[usize]) -> Vec<f64> {
    let c = support.len();
    let mut gram = vec![0f64; c * c];
    for x in 0..c {
        for y in x..c {
            let (j, l) = (support[x], support[y]);
            let g = moment_form(&m[j.min(l) * h + j.max(l)], rest);
            gram[x * c + y] = g;
            gram[y * c + x] = g;
        }
    }
    gram
}

/// A vertex's normal equations over the handles `support`: `G_xy = [r; 1]^T M_jl [r; 1]`
/// (from [`pair_moments`]) and `b_x = sum_p (T_jp [r; 1]) . v_ip`, so that its error with
/// weights `w` on `support` is `w^T G w - 2 b^T w + const`.
pub(crate) fn normal_equations(
    m: &[[f64; 16]],
    h: usize,
    rest: &[f64; 3],
    support: &[usize],
    animation: &Animation,
    i: usize,
    transforms: &[[f64; 12]],
) -> (Vec<f64>, Vec<f64>) {
    let r = [rest[0], rest[1], rest[2], 1.0];
    let c = support.len();
    let gram = gram_on(m, h, rest, support);
    let mut b = vec![0f64; c];
    for f in 0..animation.frames() {
        let v = animation.frame(f)[i];
        for (x, &j) in support.iter().enumerate() {
            let t = &transforms[f * h + j];
            for d in 0..3 {
                let u = t[4 * d] * r[0] + t[4 * d + 1] * r[1] + t[4 * d + 2] * r[2] + t[4 * d + 3];
                b[x] += u * v[d] as f64;
            }
        }
    }
    (gram, b)
}

/// Equality-constrained least squares on a support by a Cholesky factorisation of
/// `G_S + ridge I`: the `w` minimising `w^T G w - 2 b^T w` with `sum w = 1` over `active` is
/// `y - mu z` with `y = G^-1 b`, `z = G^-1 1` and `mu` making the sum one (the KKT system's
/// solution, for a third of an inversion's work); `None` when not positive definite or not
/// finite.
fn weights_on(gram: &[f64], b: &[f64], h: usize, active: &[usize], ridge: f64) -> Option<Vec<f64>> {
    let a = active.len();
    let g = DMatrix::<f64>::from_fn(a, a, |x, y| {
        gram[active[x] * h + active[y]] + if x == y { ridge } else { 0.0 }
    });
    let chol = g.cholesky()?;
    let mut rhs = DMatrix::<f64>::from_fn(a, 2, |x, c| if c == 0 { b[active[x]] } else { 1.0 });
    chol.solve_mut(&mut rhs);
    let mu = (rhs.column(0).sum() - 1.0) / rhs.column(1).sum();
    let w: Vec<f64> = (0..a).map(|x| rhs[(x, 0)] - mu * rhs[(x, 1)]).collect();
    w.iter().all(|x| x.is_finite()).then_some(w)
}

/// The rise of [`weights_on`]'s minimum when each weight of `w` is forced to zero (one more
/// equality constraint on the KKT system): `w_x^2 / (K^-1)_xx`, with `K` the KKT matrix
/// `[[G_S + ridge I, 1], [1^T, 0]]`; `None` when singular.
fn drop_costs(gram: &[f64], h: usize, active: &[usize], ridge: f64, w: &[f64]) -> Option<Vec<f64>> {
    let a = active.len();
    let mut kkt = DMatrix::<f64>::zeros(a + 1, a + 1);
    for (x, &s) in active.iter().enumerate() {
        for (y, &l) in active.iter().enumerate() {
            kkt[(x, y)] = gram[s * h + l];
        }
        kkt[(x, x)] += ridge;
        kkt[(x, a)] = 1.0;
        kkt[(a, x)] = 1.0;
    }
    let inverse = kkt.try_inverse()?;
    Some(
        (0..a)
            .map(|x| w[x] * w[x] / inverse[(x, x)].max(f64::MIN_POSITIVE))
            .collect(),
    )
}

/// A vertex's best non-negative weights over the handles `cand` (at most `k` of them), for
/// the matrices `transforms` (frame-major, h per frame) with pair moments `m`
/// ([`pair_moments`]) and its rest position `rest`:
///
/// `min_w sum_p |sum_j w_j T_jp [r; 1] - v_ip|^2`, `sum w = 1`, `w >= 0`, `|supp w| <= k`,
///
/// by backward elimination: solve on the support, drop the most negative weight (or, once none
/// is negative, the cheapest to drop while more than `k` remain), repeat. Returns (handle,
/// weight) pairs in handle order.
#[allow(clippy::too_many_arguments)]
pub(crate) fn nonnegative_weights(
    m: &[[f64; 16]],
    h: usize,
    rest: &[f64; 3],
    cand: &[usize],
    animation: &Animation,
    i: usize,
    transforms: &[[f64; 12]],
    k: usize,
) -> Vec<(u32, f64)> {
    let (gram, b) = normal_equations(m, h, rest, cand, animation, i, transforms);
    nonnegative_solve(&gram, &b, cand, k)
}

/// The constrained least squares of [`nonnegative_weights`] on given normal equations over
/// the candidates `cand`: `min w^T G w - 2 b^T w`, `sum w = 1`, `w >= 0`, `|supp w| <= k`.
pub(crate) fn nonnegative_solve(
    gram: &[f64],
    b: &[f64],
    cand: &[usize],
    k: usize,
) -> Vec<(u32, f64)> {
    let c = cand.len();
    let trace: f64 = (0..c).map(|x| gram[x * c + x]).sum();
    let ridge = 1e-10 * (trace / c as f64).max(f64::MIN_POSITIVE);
    let mut active: Vec<usize> = (0..c).collect();
    let single_best = || {
        // Singular even with the ridge: the single best handle.
        let x = (0..c)
            .max_by(|&x, &y| {
                (2.0 * b[x] - gram[x * c + x]).total_cmp(&(2.0 * b[y] - gram[y * c + y]))
            })
            .unwrap_or(0);
        vec![(cand[x] as u32, 1.0)]
    };
    loop {
        let Some(w) = weights_on(gram, b, c, &active, ridge) else {
            return single_best();
        };
        let (worst, value) = w
            .iter()
            .copied()
            .enumerate()
            .min_by(|x, y| x.1.total_cmp(&y.1))
            .expect("a non-empty support");
        if active.len() == 1 || (value >= 0.0 && active.len() <= k) {
            // Sum exactly one against round-off in an ill-conditioned solve.
            let sum: f64 = w.iter().filter(|&&w| w > 0.0).sum();
            return active
                .iter()
                .zip(&w)
                .filter(|&(_, &w)| w > 0.0)
                .map(|(&x, &w)| (cand[x] as u32, w / sum))
                .collect();
        }
        if value < 0.0 {
            active.remove(worst);
            continue;
        }
        // Far above k: drop half of the excess, cheapest first, in one solve.
        let Some(cost) = drop_costs(gram, c, &active, ridge, &w) else {
            return single_best();
        };
        let drop = ((active.len() - k) / 2).max(1);
        let mut order: Vec<usize> = (0..active.len()).collect();
        order.sort_by(|&x, &y| cost[x].total_cmp(&cost[y]));
        let mut gone: Vec<usize> = order[..drop].to_vec();
        gone.sort_unstable_by(|a, b| b.cmp(a));
        for x in gone {
            active.remove(x);
        }
    }
}
