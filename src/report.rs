//! An encode's report as JSON: what `flatskin encode --json` prints and the Python package's
//! `encode` returns (as a dict), built once from the [`Encoded`] of the pipeline.

use serde_json::{Map, Value, json};

use crate::animation::Animation;
use crate::metrics;
use crate::pipeline::{Coded, Encoded, Strategy};
use crate::quantise::Quantisation;
use crate::rate;

impl Encoded {
    /// The report of this encode of `animation` with `strategy`: `vertices`, `frames`,
    /// `handles`, `bytes`, `bpfv` (and `bpfv_his`), the decoded errors (`erms`,
    /// `erms_centered`, `kg`, `max_err_pct_diag`), `decode_fps`, `frames_mapped`, the `coding`
    /// and what was chosen (`chosen`, `settings`, the loops' errors, `precision` and its
    /// reason), the fit's `rig_erms` and `fit_seconds`, and every trial (`trials`) of a
    /// search.
    pub fn report(&self, animation: &Animation, strategy: &Strategy) -> Map<String, Value> {
        let mut report = summary(strategy, self);
        let (n, p, h, m) = (
            animation.vertices(),
            animation.frames(),
            self.handles,
            &self.measured,
        );
        let r = m.errors;
        for (k, v) in [
            ("vertices", json!(n)),
            ("frames", json!(p)),
            ("handles", json!(h)),
            ("bytes", json!(m.bytes.len())),
            ("bpfv", json!(m.bpfv)),
            ("bpfv_his", json!(metrics::bpfv_his(h, n, p))),
            ("erms", json!(r.erms)),
            ("erms_centered", json!(r.erms_centered)),
            ("kg", json!(r.kg)),
            ("max_err_pct_diag", json!(r.max_err_pct_diag)),
            ("decode_fps", json!(p as f64 / m.decode_seconds)),
            ("frames_mapped", json!(animation.is_mapped())),
        ] {
            report.insert(k.into(), v);
        }
        report
    }
}

/// The settings as used with `handles` handles: the effective K (`dense` when it is every
/// handle).
fn quantisation_json(q: &Quantisation, handles: usize) -> Value {
    let k = q.influences.count(handles);
    json!({"influences": k, "dense": k == handles, "weight_bits": q.weight_bits,
        "rest_bits": q.rest_bits, "matrix_bits": q.matrix_bits, "closed_loop": q.closed_loop})
}

/// The JSON of a layout rate control chose or tried.
fn layout_json(l: &rate::Layout) -> Value {
    let mut v = json!({"layout": l.name(), "handles": l.handles()});
    if let Some(q) = l.settings() {
        v["settings"] = quantisation_json(&q, l.handles());
    }
    if let Some(s) = l.step() {
        v["step"] = json!(s);
    }
    v
}

/// What the report says of the strategy and of what was chosen and tried.
fn summary(strategy: &Strategy, e: &Encoded) -> Map<String, Value> {
    let mut summary = Map::new();
    let mut put = |k: &str, v: Value| summary.insert(k.into(), v);
    if let Strategy::MaxError { percent, .. } = strategy {
        put("max_error", json!(percent));
    }
    if let Some(t) = strategy.target() {
        put("target", json!(t.to_string()));
    }
    put("coding", json!(e.coding_name()));
    if let Coded::Chosen(layout) = &e.coded {
        put("chosen", layout_json(layout));
    }
    if let Some(q) = e.settings() {
        put("settings", quantisation_json(&q, e.handles));
    }
    if let Some(f) = &e.fit {
        put("fit_seconds", json!(f.seconds.iter().sum::<f64>()));
        put("rig_erms", json!(f.erms));
    }
    if let Some(l) = e.loops {
        put("open_loop_erms", json!(l.open_loop_erms));
        put("closed_loop_erms", json!(l.closed_loop_erms));
    }
    if let Some(reason) = e.precision {
        put("precision", json!("automatic"));
        put("precision_reason", json!(reason.to_string()));
        let trials: Vec<_> = e
            .trials
            .iter()
            .map(|t| {
                json!({"settings": quantisation_json(&t.layout.settings().unwrap_or_default(), t.layout.handles()), "bytes": t.bytes,
                    "bpfv": t.bpfv, "erms": t.erms})
            })
            .collect();
        put("trials", json!(trials));
    } else if strategy.target().is_some() {
        let trials: Vec<_> = e
            .trials
            .iter()
            .map(|t| {
                let mut v = layout_json(&t.layout);
                v["bytes"] = json!(t.bytes);
                v["bpfv"] = json!(t.bpfv);
                v["erms"] = json!(t.erms);
                v["max_err_pct_diag"] = json!(t.max_error);
                v
            })
            .collect();
        put("trials", json!(trials));
    }
    summary
}
