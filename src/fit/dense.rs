//! The dense fit (flat intersection, HIS section 4): the one-ring fits and the PCA start,
//! the alternation of local and global steps towards the flat ([`alternate`]), then the
//! minimum-volume simplex that makes its points weights ([`enclose`]).

use super::*;

/// What the alternation leaves: the flat's weights and its last local step.
struct Alternation {
    w: DMatrix<f64>,
    local: flat::Local,
    iterations: usize,
    accelerated: usize,
}

/// The fit's progress at `stage`.
fn at(stage: Stage, iteration: usize, cap: usize, erms: Option<f64>) -> Progress {
    Progress {
        stage,
        iteration,
        max_iterations: cap,
        erms,
    }
}

/// The dense fit: flat intersection, then the minimum-volume simplex.
pub(super) fn fit_dense(
    animation: &Animation,
    rest: Vec<[f32; 3]>,
    params: &FitParams,
    progress: &mut dyn FnMut(&Progress),
) -> Result<Fitted, FitError> {
    let cap = params.iteration_cap(animation.vertices());
    let mut seconds = [0f64; 4];
    let clock = Instant::now();
    progress(&at(Stage::LocalFits, 0, cap, None));
    let mut pb = Problem::new(animation, &rest);
    let rings = OneRings::new(pb.vertices, animation.triangles());
    let fits = init::local_fits(&pb, &rings, params.handles);
    seconds[0] = clock.elapsed().as_secs_f64();

    let clock = Instant::now();
    progress(&at(Stage::Pca, 0, cap, None));
    let start = init::pca_start(&pb, &rings, &fits.kept, params.handles);
    // The one-rings and the PCA's vertex list are not needed past here (tens of MB at 1M
    // vertices, held through the fit's largest stages otherwise).
    let pca_vertices = (fits.kept.len(), fits.passed);
    drop((rings, fits));
    let mut w = pb.compress(&start.flat);
    flat::normalise_gauge(&mut w);
    seconds[1] = clock.elapsed().as_secs_f64();

    let clock = Instant::now();
    let run = alternate(&mut pb, w, start.handles, params, cap, progress);
    let erms_flat = pb.erms(run.local.energy);
    seconds[2] = clock.elapsed().as_secs_f64();

    let clock = Instant::now();
    progress(&at(Stage::Simplex, run.iterations, cap, Some(erms_flat)));
    let (rig, simplex, outside) = enclose(animation, pb, &run, start.handles, erms_flat)?;
    seconds[3] = clock.elapsed().as_secs_f64();
    let erms = rig_erms(&rig, animation)?;
    Ok(Fitted {
        rig,
        report: FitReport {
            handles_requested: params.handles,
            handles: simplex.s.ncols(),
            pca_vertices,
            iterations: run.iterations,
            accelerated_steps: run.accelerated,
            erms_flat,
            erms,
            simplex_volume_ratio: simplex.volume_ratio,
            simplex_outside: outside,
            simplex_iterations: simplex.iterations,
            seconds,
        },
    })
}

/// Step 3: alternates local and global steps from the PCA start `w` (h handles), with
/// Anderson acceleration and a damped global step, until the energy stops falling by
/// `params.tolerance`, round-off stops it, or `cap` iterations; the temporal basis is made
/// finer whenever it, not the rig, bounds the error.
fn alternate(
    pb: &mut Problem,
    mut w: DMatrix<f64>,
    h: usize,
    params: &FitParams,
    cap: usize,
    progress: &mut dyn FnMut(&Progress),
) -> Alternation {
    let update = params.rest_update;
    let mut local = flat::local_step(pb, &pb.rest, &w, params.vertex_weighting, update, None);
    progress(&at(Stage::Flat, 0, cap, Some(pb.erms(local.energy))));
    let mut iterations = 0;
    let mut accelerated = 0;
    let mut anderson = anderson::Anderson::new(ANDERSON_DEPTH);
    // The global step's damping (see `flat::Normal::step`): none until round-off in an
    // ill-conditioned system makes a plain step raise the energy, then raised until the
    // step lowers it, and relaxed tenfold after every step that does.
    let mut damping = 0.0;
    while iterations < cap && h > 1 {
        if let Some(refined) = pb.refine(&w, local.energy) {
            // The rig fits better than the temporal basis keeps: a finer one, or the
            // iterations would stall at its truncation.
            w = refined;
            local = flat::local_step(pb, &local.rest, &w, params.vertex_weighting, update, None);
            anderson.reset();
            damping = 0.0;
        }
        iterations += 1;
        let before = local.energy;
        let system = flat::global_system(pb, &local.rest, &local.z, &local.s, h);
        // The step, and its change of gauge: the plain step's local step gets the last
        // weights carried into it and keeps them where its own solve costs more, so the
        // energy cannot rise with an accurate step.
        let damped = |w: &DMatrix<f64>, damping: f64| {
            let mut g = system.step(w, damping).0;
            let gauge = flat::normalise_gauge(&mut g);
            (g, gauge)
        };
        let (mut g, mut gauge) = damped(&w, damping);
        let proposal = if params.acceleration {
            anderson.propose(&w, &g)
        } else {
            None
        };
        let mut taken = false;
        if let Some(mut wx) = proposal {
            flat::normalise_gauge(&mut wx);
            let lx = flat::local_step(pb, &local.rest, &wx, params.vertex_weighting, update, None);
            if lx.energy < before {
                w = wx;
                local = lx;
                taken = true;
                accelerated += 1;
            } else {
                anderson.reset();
            }
        }
        if !taken {
            let plain = |local: &flat::Local, g: &DMatrix<f64>, gauge: &flat::Gauge| {
                let previous = Some((local.z.as_slice(), gauge));
                flat::local_step(
                    pb,
                    &local.rest,
                    g,
                    params.vertex_weighting,
                    update,
                    previous,
                )
            };
            let mut l1 = plain(&local, &g, &gauge);
            while l1.energy > before && damping < MAX_DAMPING {
                damping = if damping == 0.0 {
                    FIRST_DAMPING
                } else {
                    damping * 100.0
                };
                anderson.reset();
                (g, gauge) = damped(&w, damping);
                l1 = plain(&local, &g, &gauge);
            }
            if l1.energy > before {
                // Round-off at convergence: keep the best iterate, unless the basis, not the
                // rig, bounds the error (made finer at the top of the loop).
                if pb.truncation_bounds(local.energy) {
                    continue;
                }
                break;
            }
            w = g;
            local = l1;
        }
        damping = if damping > FIRST_DAMPING {
            damping / 10.0
        } else {
            0.0
        };
        progress(&at(
            Stage::Flat,
            iterations,
            cap,
            Some(pb.erms(local.energy)),
        ));
        if before - local.energy <= params.tolerance * before && !pb.truncation_bounds(local.energy)
        {
            break;
        }
    }
    Alternation {
        w,
        local,
        iterations,
        accelerated,
    }
}

/// Step 4: the minimum-volume simplex around the flat's points, whose barycentric
/// coordinates are the weights, with wild points left out where their own least-squares
/// weights cost little. Returns the rig, the simplex and how many weights were solved
/// outside it.
fn enclose(
    animation: &Animation,
    mut pb: Problem,
    run: &Alternation,
    h: usize,
    erms_flat: f64,
) -> Result<(Rig, simplex::Simplex, usize), FitError> {
    let (local, w) = (&run.local, &run.w);
    // The simplex works on the weights alone: the compressed data (as large as the clip)
    // goes before it.
    pb.release_data();
    let rest: Vec<[f32; 3]> = local
        .rest
        .iter()
        .map(|r| std::array::from_fn(|a| (r[a] * pb.scale + pb.center[a]) as f32))
        .collect();
    let expanded = pb.expand(w);
    let build = |simplex: &simplex::Simplex| {
        let w = reparameterise(&expanded, &simplex.s);
        to_rig(&pb, &rest, &w, &simplex.weights)
    };
    // Wild points are left out of the simplex when their own least-squares weights cost
    // little: at most OUTSIDE_BUDGET of the flat's energy in all. The others are enclosed.
    let mut simplex = simplex::min_volume_simplex(&local.z, pb.vertices, h, &[]);
    let mut rig = build(&simplex)?;
    let mut outside_weights = Vec::new();
    if !simplex.outside.is_empty() {
        let d = animation.rest_bounds().diagonal();
        let energy =
            (erms_flat / 1000.0 * d / 2.0).powi(2) * 3.0 * (pb.vertices * pb.frames) as f64;
        let (forced, solved) =
            settle_outside(&rig, animation, &simplex.outside, OUTSIDE_BUDGET * energy);
        outside_weights = solved;
        if !forced.is_empty() {
            // The first solve's weights and rig (N x h each) go before the second solve makes
            // its own: at 2.7M vertices they were 930 MiB of the fit's peak.
            drop((rig, simplex));
            simplex = simplex::min_volume_simplex(&local.z, pb.vertices, h, &forced);
            rig = build(&simplex)?;
            let (_, solved) = settle_outside(&rig, animation, &simplex.outside, f64::INFINITY);
            outside_weights = solved;
        }
    }
    drop(pb);
    let rig = if outside_weights.is_empty() {
        rig
    } else {
        with_weights(rig, &outside_weights)?
    };
    Ok((rig, simplex, outside_weights.len()))
}
