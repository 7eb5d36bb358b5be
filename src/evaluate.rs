//! Held-out evaluation written to a folder: `eval.json`, `errors.exr`, `errors.png` (what
//! `helperbones eval` and the pipeline's `eval` stage write).
//!
//! - `eval.json`: `rmse`, `max_error`, `p95_error`, `rmse_lbs`, `max_error_lbs`,
//!   `p95_error_lbs`, `height`, `examples`, `helpers` (metres);
//! - `errors.exr`: the per-vertex error (metres) of every test example, one `R` channel in the
//!   VAT layout of the shapes (`rig::io::vat`; frame `k` is the `k`-th test example);
//! - `errors.png`: the bind mesh from the front and from the side, coloured by each vertex's
//!   largest test error (colour bar: 0 on the left to the maximum on the right).
use anyhow::Context;
use fitter::eval::{evaluate, lbs_baseline, EvalSummary, Evaluation};
use fitter::WeightConfig;
use nalgebra::Vector3;
use rig::io::vat::{write_vat_channels, VatAttr, VatChannels};
use rig::render::{heat_colours, render, Camera, Image, RenderConfig};
use rig::{Dataset, Rig};
use std::path::Path;

/// What [`eval_to_dir`] does besides scoring the rig.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalOptions {
    /// Score plain LBS on the primaries alone too. Default true.
    pub lbs_baseline: bool,
    /// Write `errors.exr` and `errors.png`. Default true.
    pub maps: bool,
    /// The baseline's weight solve. Default: [`WeightConfig::default`] (4 influences).
    pub weights: WeightConfig,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions { lbs_baseline: true, maps: true, weights: WeightConfig::default() }
    }
}

/// Scores `rig` on the test examples of `dataset` and writes `eval.json` (and the maps) into
/// the existing folder `dir` (the caller stages it: a `StagedDir`, the pipeline's stage folder).
pub fn eval_to_dir(
    rig: &Rig,
    dataset: &Dataset,
    dir: &Path,
    opts: &EvalOptions,
) -> anyhow::Result<(Evaluation, EvalSummary)> {
    let lbs = if opts.lbs_baseline {
        Some(lbs_baseline(rig, dataset, &opts.weights).context("fitting the LBS baseline")?)
    } else {
        None
    };
    let ev = evaluate(rig, dataset, lbs.as_ref()).context("evaluating the rig")?;
    let summary = ev.summary();
    let json = serde_json::to_vec_pretty(&summary)?;
    rig::io::atomic::write_atomic(&dir.join("eval.json"), &json)?;
    if opts.maps {
        let iv = dataset.vertex_count();
        let values: Vec<f32> = ev.vertex_errors.iter().map(|&e| e as f32).collect();
        write_vat_channels(
            &dir.join("errors.exr"),
            iv,
            ev.examples.len(),
            &values,
            VatChannels::R,
            &[("eval.quantity", VatAttr::Text("euclidean vertex error (metres)".into()))],
        )?;
        let image =
            heatmap_image(&rig.bind.positions, &rig.bind.triangles, &ev.worst_per_vertex())?;
        rig::io::png::write_rgb8(&dir.join("errors.png"), image.width, image.height, &image.rgb)?;
    }
    Ok((ev, summary))
}

/// The bind mesh from the front (+Z) and the side (+X), coloured by `errors` (shape `(I,)`)
/// over their maximum, with a colour bar.
pub fn heatmap_image(
    positions: &[Vector3<f64>],
    triangles: &[[u32; 3]],
    errors: &[f64],
) -> anyhow::Result<Image> {
    let max = errors.iter().copied().fold(0.0, f64::max);
    let colours = heat_colours(errors, max);
    let (lo, hi) = rig::mesh::bounds_of(positions.iter().copied());
    let diag = (hi - lo).norm().max(1e-12);
    let height = 400u32;
    // Each view as wide as the mesh appears in it (ortho framing spans 1.05 x the diagonal).
    let views = [(Vector3::z(), hi.x - lo.x), (Vector3::x(), hi.z - lo.z)]
        .iter()
        .map(|&(d, extent)| {
            let width =
                ((height as f64 * (extent / diag + 0.15) / 1.05).ceil() as u32).clamp(120, height);
            let cfg = RenderConfig { width, height, ..Default::default() };
            render(positions, triangles, &colours, &Camera::framing(positions, d, false), &cfg)
        })
        .collect::<Result<Vec<_>, _>>()?;
    let cfg = RenderConfig::default();
    Ok(Image::hconcat(&views, cfg.background).with_colour_bar(12))
}

/// The side-by-side table (metres and % of height).
pub fn table(ev: &Evaluation) -> String {
    let h = ev.height;
    let pct = |x: f64| if h > 0.0 { format!("{:.3}", 100.0 * x / h) } else { "-".into() };
    let mut s = format!(
        "held-out: {} test examples, height {:.4} m\n{:<16} {:>12} {:>8} {:>12} {:>8} {:>12} {:>8}\n",
        ev.examples.len(),
        h,
        "",
        "RMSE (m)",
        "% h",
        "p95 (m)",
        "% h",
        "max (m)",
        "% h"
    );
    let mut row = |name: String, st: &fitter::eval::ErrorStats| {
        s += &format!(
            "{:<16} {:>12.4e} {:>8} {:>12.4e} {:>8} {:>12.4e} {:>8}\n",
            name,
            st.rmse,
            pct(st.rmse),
            st.p95_error,
            pct(st.p95_error),
            st.max_error,
            pct(st.max_error)
        );
    };
    row(format!("rig (H = {})", ev.helpers), &ev.rig);
    if let Some(l) = &ev.lbs {
        row("LBS (H = 0)".into(), l);
    }
    if let Some(l) = &ev.lbs {
        if l.rmse > 0.0 {
            s += &format!("RMSE ratio rig / LBS: {:.3}\n", ev.rig.rmse / l.rmse);
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use fitter::synthetic::{make, SyntheticSpec};
    use rig::Role;

    #[test]
    fn writes_json_exr_and_png_for_the_test_examples() {
        let syn = make::<f32>(&SyntheticSpec { bulge: 0.2, ..SyntheticSpec::small() });
        let weights = syn.weights.clone();
        let mut ds = syn.into_dataset();
        for (k, r) in ds.roles.iter_mut().enumerate() {
            *r = if k % 4 == 3 { Role::Test } else { Role::Train };
        }
        // The true primary weights, no helpers: errors come from the bulge alone.
        let rig = Rig {
            skeleton: ds.skeleton.clone(),
            bind: ds.bind.clone(),
            helpers: vec![],
            weights,
            controllers: vec![],
        };
        let dir = tempfile::tempdir().unwrap();
        let (ev, summary) = eval_to_dir(&rig, &ds, dir.path(), &EvalOptions::default()).unwrap();
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.path().join("eval.json")).unwrap()).unwrap();
        for key in [
            "rmse",
            "max_error",
            "p95_error",
            "rmse_lbs",
            "max_error_lbs",
            "height",
            "examples",
            "helpers",
        ] {
            assert!(json.get(key).is_some(), "eval.json lacks {key}");
        }
        assert_eq!(summary.examples, ds.with_role(Role::Test).len());
        assert!(summary.rmse > 0.0 && summary.max_error >= summary.p95_error);
        // The baseline's weights are fitted on train examples, so they cannot be much worse
        // than the true weights on the test examples.
        assert!(summary.rmse_lbs.unwrap() <= summary.rmse * 1.5);
        let vat = rig::io::vat::read_vat_full(&dir.path().join("errors.exr")).unwrap();
        assert_eq!((vat.vertex_count, vat.frames, vat.components), (ds.vertex_count(), 10, 1));
        let worst = vat.values.iter().copied().fold(0.0f32, f32::max) as f64;
        assert!((worst - ev.rig.max_error).abs() <= 1e-6 * ev.rig.max_error.max(1e-9));
        let png = std::fs::read(dir.path().join("errors.png")).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        assert!(table(&ev).contains("LBS (H = 0)"));
    }
}
