//! Held-out evaluation written to a folder: `eval.json`, `errors.exr`, `errors.png` (what
//! `helperbones eval` and the pipeline's `eval` stage write).
//!
//! - `eval.json` ([`EvalRecord`]): `rmse`, `max_error`, `p95_error`, `rmse_lbs`,
//!   `max_error_lbs`, `p95_error_lbs`, `height`, `examples`, `helpers` (metres); the runtime
//!   cost side by side: `us_per_pose`, `runtime_bytes` of the rig and `us_per_pose_lbs`,
//!   `runtime_bytes_lbs` of plain LBS; the pose-space-deformation baseline
//!   ([`fitter::psd`]): `rmse_psd`, `max_error_psd`, `p95_error_psd`, `us_per_pose_psd`,
//!   `runtime_bytes_psd`, `kernel_psd`, `sigma_psd`, `lambda_psd`, `centres_psd`,
//!   `validation_rmse_psd` (null when a baseline is off). The `us_per_pose*` fields are the
//!   median over the test poses of one single-threaded evaluation (microseconds); the pipeline's
//!   stage writes them as null (eval.json stays the same bytes on every run) and records them in
//!   `run.json`'s figures; `helper_transform: "similarity"` when the rig's helpers scale
//!   (absent for a rigid rig);
//! - `errors.exr`: the per-vertex error (metres) of every test example, one `R` channel in the
//!   VAT layout of the shapes (`rig::io::vat`; frame `k` is the `k`-th test example);
//! - for a dataset of motion clips: `eval.json`'s `dynamic` (LBS, static and dynamic rig on the
//!   test clips played from rest, overall and on the after-stop frames, the rank curve),
//!   `trajectory.csv`, `trajectory.svg`, `rank.svg` ([`dynamic`]);
//! - `errors.png`: the bind mesh from the front and from the side, coloured by each vertex's
//!   largest test error, with a title (what, how many test examples, how many helpers) and a
//!   colour bar from 0 mm on the left to the maximum on the right, labelled in mm.
pub mod dynamic;

use anyhow::Context;
use fitter::eval::{evaluate, lbs_baseline, ErrorStats, EvalSummary, Evaluation};
use fitter::psd::{fit_psd, PsdConfig, PsdModel, PsdWorkspace};
use fitter::WeightConfig;
use nalgebra::Vector3;
use rig::io::vat::{write_vat_channels, VatAttr, VatChannels};
use rig::render::{heat_colours, render, Camera, Image, RenderConfig};
use rig::runtime::RigWorkspace;
use rig::{Dataset, Rig, Role};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// What [`eval_to_dir`] does besides scoring the rig.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalOptions {
    /// Score plain LBS on the primaries alone too. Default true.
    pub lbs_baseline: bool,
    /// Score the pose-space-deformation baseline too ([`fitter::psd`]). Default true.
    pub psd: bool,
    /// The PSD baseline's centres and candidate grids. Default: [`PsdConfig::default`].
    pub psd_fit: PsdConfig,
    /// Write the measured `us_per_pose*` into `eval.json` (false: null there, as the pipeline
    /// stage writes it, so that the file does not depend on the machine's load). Default true.
    pub timing_in_json: bool,
    /// Write `errors.exr` and `errors.png`. Default true.
    pub maps: bool,
    /// The baseline's weight solve. Default: [`WeightConfig::default`] (4 influences).
    pub weights: WeightConfig,
    /// The rig's dynamic model identified at every rank (the controller stage's
    /// `dynamic_ranks.json`), for the level-of-detail curve of a clip dataset; `None`: no
    /// curve. Default: `None`.
    pub dynamic_ranks: Option<Vec<rig::DynamicController>>,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions {
            lbs_baseline: true,
            psd: true,
            psd_fit: PsdConfig::default(),
            timing_in_json: true,
            maps: true,
            weights: WeightConfig::default(),
            dynamic_ranks: None,
        }
    }
}

/// The keys of `eval.json`: [`EvalSummary`]'s, then the runtime costs and the PSD baseline (see
/// the module doc; metres, microseconds, bytes).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalRecord {
    #[serde(flatten)]
    pub summary: EvalSummary,
    /// Median microseconds per test pose of the rig (controllers, then LBS).
    pub us_per_pose: Option<f64>,
    /// Bytes of the rig's runtime data ([`rig_runtime_bytes`]).
    pub runtime_bytes: usize,
    pub us_per_pose_lbs: Option<f64>,
    pub runtime_bytes_lbs: Option<usize>,
    pub rmse_psd: Option<f64>,
    pub max_error_psd: Option<f64>,
    pub p95_error_psd: Option<f64>,
    pub us_per_pose_psd: Option<f64>,
    /// [`PsdModel::runtime_bytes`].
    pub runtime_bytes_psd: Option<usize>,
    /// `"gaussian"`.
    pub kernel_psd: Option<String>,
    pub sigma_psd: Option<f64>,
    pub lambda_psd: Option<f64>,
    pub centres_psd: Option<usize>,
    pub validation_rmse_psd: Option<f64>,
    /// The test clips of a clip dataset ([`dynamic::DynamicEval`]: LBS, static and dynamic rig,
    /// overall and after the stops, the rank curve); absent for a static dataset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dynamic: Option<dynamic::DynamicEval>,
}

impl EvalRecord {
    /// The same record with every `us_per_pose*` null.
    pub fn without_timing(&self) -> EvalRecord {
        EvalRecord {
            us_per_pose: None,
            us_per_pose_lbs: None,
            us_per_pose_psd: None,
            ..self.clone()
        }
    }
    /// The PSD baseline's error statistics, if it was scored.
    pub fn psd_stats(&self) -> Option<ErrorStats> {
        Some(ErrorStats {
            rmse: self.rmse_psd?,
            max_error: self.max_error_psd?,
            p95_error: self.p95_error_psd?,
            mean_error: f64::NAN,
        })
    }
}

/// Bytes of a rig's runtime data at 8 bytes per float and 4 per index: the weights (`I K` bone
/// indices and weights), per helper its rest transform (7 floats) and parent index, per
/// controller term its index and six coefficients. The bind mesh and skeleton, which PSD needs
/// too, are not counted.
pub fn rig_runtime_bytes(rig: &Rig) -> usize {
    let terms: usize = rig.controllers.iter().map(|c| c.terms.len()).sum();
    fitter::psd::weights_bytes(&rig.weights) + rig.helpers.len() * (7 * 8 + 4) + terms * (4 + 6 * 8)
}

/// The median over `f`'s calls, one per example of `examples`, in microseconds, after one
/// untimed pass (single-threaded, in order).
fn median_us(
    examples: &[usize],
    mut f: impl FnMut(usize) -> anyhow::Result<()>,
) -> anyhow::Result<f64> {
    for &k in examples {
        f(k)?;
    }
    let mut t = Vec::with_capacity(examples.len());
    for &k in examples {
        let start = std::time::Instant::now();
        f(k)?;
        t.push(start.elapsed().as_secs_f64() * 1e6);
    }
    t.sort_by(f64::total_cmp);
    Ok(match t.len() {
        0 => 0.0,
        n if n % 2 == 1 => t[n / 2],
        n => 0.5 * (t[n / 2 - 1] + t[n / 2]),
    })
}

/// Median microseconds per pose of `rig.deform` over `examples` of `dataset`.
pub fn rig_us_per_pose(rig: &Rig, dataset: &Dataset, examples: &[usize]) -> anyhow::Result<f64> {
    let mut ws = RigWorkspace::new(rig);
    let mut pos = vec![Vector3::zeros(); dataset.vertex_count()];
    median_us(examples, |k| Ok(rig.deform(dataset.pose(k), &mut ws, &mut pos)?))
}

/// Median microseconds per pose of `model.deform` over `examples` of `dataset`.
pub fn psd_us_per_pose(
    model: &PsdModel,
    dataset: &Dataset,
    examples: &[usize],
) -> anyhow::Result<f64> {
    let mut ws = PsdWorkspace::new(model);
    let mut pos = vec![Vector3::zeros(); dataset.vertex_count()];
    median_us(examples, |k| Ok(model.deform(dataset.pose(k), &mut ws, &mut pos)?))
}

/// The PSD baseline scored on the test examples: its model and errors.
#[derive(Clone, Debug)]
pub struct PsdEval {
    pub model: PsdModel,
    pub stats: ErrorStats,
    pub us_per_pose: f64,
}

/// Fits the PSD baseline on `train` of `dataset` with the primaries-only weights of `lbs` (its
/// `weights`), choosing sigma and lambda on the dataset's validation examples, and scores it on
/// `test`. `None` (with a note) when the dataset has no validation example.
pub fn psd_eval(
    lbs: &Rig,
    dataset: &Dataset,
    train: &[usize],
    test: &[usize],
    cfg: &PsdConfig,
) -> anyhow::Result<Option<PsdEval>> {
    let validation = dataset.with_role(Role::Validation);
    if validation.is_empty() {
        crate::output::note(
            "eval: PSD baseline skipped: the dataset has no validation examples to choose its \
             kernel width and regularisation on",
        );
        return Ok(None);
    }
    let model = fit_psd(dataset, &lbs.weights, train, &validation, cfg)?;
    let errs = fitter::psd::vertex_errors(&model, dataset, test)?;
    let us_per_pose = psd_us_per_pose(&model, dataset, test)?;
    Ok(Some(PsdEval { stats: ErrorStats::from_errors(&errs), model, us_per_pose }))
}

/// Scores `rig` on the test examples of `dataset` and writes `eval.json` (and the maps) into
/// the existing folder `dir` (the caller stages it: a `StagedDir`, the pipeline's stage folder).
/// Returns the record with its timings (whatever `opts.timing_in_json`).
pub fn eval_to_dir(
    rig: &Rig,
    dataset: &Dataset,
    dir: &Path,
    opts: &EvalOptions,
) -> anyhow::Result<(Evaluation, EvalRecord)> {
    let lbs = if opts.lbs_baseline || opts.psd {
        Some(lbs_baseline(rig, dataset, &opts.weights).context("fitting the LBS baseline")?)
    } else {
        None
    };
    let scored_lbs = if opts.lbs_baseline { lbs.as_ref() } else { None };
    let ev = evaluate(rig, dataset, scored_lbs).context("evaluating the rig")?;
    let psd = match (&lbs, opts.psd) {
        (Some(l), true) => psd_eval(
            l,
            dataset,
            &dataset.with_role(Role::Train),
            &ev.examples,
            &opts.psd_fit,
        )
        .context(
            "fitting the PSD baseline (turn it off with `eval --no-psd` or `[eval] psd = false`)",
        )?,
        _ => None,
    };
    let record = EvalRecord {
        summary: ev.summary(),
        us_per_pose: Some(rig_us_per_pose(rig, dataset, &ev.examples)?),
        runtime_bytes: rig_runtime_bytes(rig),
        us_per_pose_lbs: match scored_lbs {
            Some(l) => Some(rig_us_per_pose(l, dataset, &ev.examples)?),
            None => None,
        },
        runtime_bytes_lbs: scored_lbs.map(rig_runtime_bytes),
        rmse_psd: psd.as_ref().map(|p| p.stats.rmse),
        max_error_psd: psd.as_ref().map(|p| p.stats.max_error),
        p95_error_psd: psd.as_ref().map(|p| p.stats.p95_error),
        us_per_pose_psd: psd.as_ref().map(|p| p.us_per_pose),
        runtime_bytes_psd: psd.as_ref().map(|p| p.model.runtime_bytes()),
        kernel_psd: psd.as_ref().map(|_| "gaussian".to_string()),
        sigma_psd: psd.as_ref().map(|p| p.model.sigma),
        lambda_psd: psd.as_ref().map(|p| p.model.lambda),
        centres_psd: psd.as_ref().map(|p| p.model.centre_count()),
        validation_rmse_psd: psd.as_ref().map(|p| p.model.validation_rmse),
        dynamic: dynamic::dynamic_eval(
            rig,
            scored_lbs,
            dataset,
            opts.dynamic_ranks.as_deref(),
            dir,
        )
        .context("scoring the test clips")?,
    };
    let written = if opts.timing_in_json { record.clone() } else { record.without_timing() };
    let json = serde_json::to_vec_pretty(&written)?;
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
        let title = format!(
            "Largest held-out vertex error, {} test examples (rig with {} helper{})",
            ev.examples.len(),
            ev.helpers,
            if ev.helpers == 1 { "" } else { "s" }
        );
        let image = heatmap_image(
            &rig.bind.positions,
            &rig.bind.triangles,
            &ev.worst_per_vertex(),
            &title,
        )?;
        rig::io::png::write_rgb8(&dir.join("errors.png"), image.width, image.height, &image.rgb)?;
    }
    Ok((ev, record))
}

/// The bind mesh from the front (+Z) and the side (+X), coloured by `errors` (metres, shape
/// `(I,)`) over their maximum ([`heat_colours`]), under `title` and a line naming the views,
/// above a colour bar from 0 to the maximum labelled in mm ([`colour_bar_ticks`]). Text is drawn
/// with the bundled DejaVu Sans (`crate::pipeline::study::register_bundled_font`).
pub fn heatmap_image(
    positions: &[Vector3<f64>],
    triangles: &[[u32; 3]],
    errors: &[f64],
    title: &str,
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
    let background = RenderConfig::default().background;
    let strip = Image::hconcat(&views, background);
    annotate_heatmap(&strip, views[0].width, title, max * 1e3)
}

/// Tick marks of a colour bar running from 0 to `max_mm`: multiples of a 1-2-5 step chosen for
/// four to five intervals, each with its label (`(value in mm, label)`); just `0` when `max_mm`
/// is not positive.
pub fn colour_bar_ticks(max_mm: f64) -> Vec<(f64, String)> {
    if !(max_mm > 0.0 && max_mm.is_finite()) {
        return vec![(0.0, "0".into())];
    }
    let raw = max_mm / 5.0;
    let decade = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0].iter().map(|m| m * decade).find(|&s| s >= raw).unwrap();
    let decimals = (-(step.log10().floor())).max(0.0) as usize;
    (0..)
        .map(|k| k as f64 * step)
        .take_while(|&v| v <= max_mm * (1.0 + 1e-9))
        .map(|v| (v, format!("{v:.decimals$}")))
        .collect()
}

/// The strip of views with the title above and the labelled colour bar below.
fn annotate_heatmap(
    strip: &Image,
    front_width: u32,
    title: &str,
    max_mm: f64,
) -> anyhow::Result<Image> {
    use plotters::prelude::*;
    crate::pipeline::study::register_bundled_font()?;
    let white = [255u8, 255, 255];
    let (top, bottom, side) = (48u32, 64u32, 24u32);
    let width = strip.width.max(600);
    let mut out = Image::filled(width, strip.height + top + bottom, white);
    let x_off = (width - strip.width) / 2;
    for y in 0..strip.height {
        for x in 0..strip.width {
            out.set(x + x_off, y + top, strip.pixel(x, y));
        }
    }
    let (bx0, bx1) = (side, width - side);
    let (by0, by1) = (strip.height + top + 8, strip.height + top + 22);
    for x in bx0..bx1 {
        let c = rig::render::heatmap((x - bx0) as f64 / (bx1 - bx0 - 1) as f64);
        for y in by0..by1 {
            out.set(x, y, c);
        }
    }
    let ticks = colour_bar_ticks(max_mm);
    let (w, h) = (out.width, out.height);
    {
        let root = BitMapBackend::with_buffer(&mut out.rgb, (w, h)).into_drawing_area();
        let e = |e: DrawingAreaErrorKind<_>| anyhow::anyhow!("drawing errors.png: {e}");
        let big = ("sans-serif", 16).into_font().color(&BLACK);
        let small = ("sans-serif", 13).into_font().color(&BLACK);
        let centre = |s: &str, cx: i32, y: i32, st: &TextStyle| -> anyhow::Result<()> {
            let (tw, _) = root.estimate_text_size(s, st).map_err(e)?;
            let x = (cx - tw as i32 / 2).clamp(0, (w as i32 - tw as i32).max(0));
            root.draw_text(s, st, (x, y)).map_err(e)?;
            Ok(())
        };
        centre(title, w as i32 / 2, 6, &big)?;
        let front_centre = (x_off + front_width / 2) as i32;
        let side_centre = (x_off + front_width + (strip.width - front_width) / 2) as i32;
        centre("front (+Z)", front_centre, 28, &small)?;
        centre("side (+X)", side_centre, 28, &small)?;
        let span = if max_mm > 0.0 { max_mm } else { 1.0 };
        for (v, label) in &ticks {
            let x = bx0 as i32 + ((bx1 - bx0 - 1) as f64 * v / span).round() as i32;
            root.draw(&PathElement::new(
                vec![(x, by1 as i32), (x, by1 as i32 + 4)],
                BLACK.stroke_width(1),
            ))
            .map_err(e)?;
            centre(label, x, by1 as i32 + 6, &small)?;
        }
        centre(
            &format!("vertex error (mm); largest {}", crate::output::mm(max_mm / 1e3)),
            w as i32 / 2,
            by1 as i32 + 24,
            &small,
        )?;
        root.present().map_err(e)?;
    }
    Ok(out)
}

/// The side-by-side table: RMSE, 95th percentile and largest Euclidean vertex error over the
/// test examples, in mm and in % of the mesh height (Y extent); `eval.json` keeps metres.
pub fn table(ev: &Evaluation, record: &EvalRecord) -> String {
    let h = ev.height;
    let pct = |x: f64| if h > 0.0 { format!("{:.3} %", 100.0 * x / h) } else { "-".into() };
    let mut s = format!(
        "held-out: {} test examples, height {:.3} m\n{:<16} {:>12} {:>9} {:>12} {:>9} {:>12} {:>9}\n",
        ev.examples.len(),
        h,
        "",
        "RMSE",
        "of h",
        "p95",
        "of h",
        "max",
        "of h"
    );
    let mut row = |name: String, st: &fitter::eval::ErrorStats| {
        s += &format!(
            "{:<16} {:>12} {:>9} {:>12} {:>9} {:>12} {:>9}\n",
            name,
            crate::output::mm(st.rmse),
            pct(st.rmse),
            crate::output::mm(st.p95_error),
            pct(st.p95_error),
            crate::output::mm(st.max_error),
            pct(st.max_error)
        );
    };
    row(format!("rig (H = {})", ev.helpers), &ev.rig);
    if let Some(l) = &ev.lbs {
        row("LBS (H = 0)".into(), l);
    }
    if let Some(p) = record.psd_stats() {
        row("PSD".into(), &p);
    }
    if let Some(l) = &ev.lbs {
        if l.rmse > 0.0 {
            s += &format!("RMSE ratio rig / LBS: {:.3}\n", ev.rig.rmse / l.rmse);
        }
    }
    // Runtime cost: median single-threaded microseconds per pose, bytes of runtime data.
    let us = |x: Option<f64>| x.map_or("-".to_string(), |u| format!("{u:.1} us"));
    s += &format!(
        "runtime per pose / data: rig {} / {} B",
        us(record.us_per_pose),
        record.runtime_bytes
    );
    if let Some(b) = record.runtime_bytes_lbs {
        s += &format!(", LBS {} / {b} B", us(record.us_per_pose_lbs));
    }
    if let Some(b) = record.runtime_bytes_psd {
        s += &format!(", PSD {} / {b} B", us(record.us_per_pose_psd));
    }
    s.push('\n');
    if let (Some(c), Some(sg), Some(l)) = (record.centres_psd, record.sigma_psd, record.lambda_psd)
    {
        s += &format!(
            "PSD: Gaussian RBF, {c} centres, sigma {sg}, lambda {l} (chosen on validation)\n"
        );
    }
    if let Some(d) = &record.dynamic {
        let o = |x: Option<f64>| x.map_or("-".to_string(), crate::output::mm);
        s += &format!(
            "test clips: {} ({} frames, {} after stops), {} dynamic states\n\
             {:<16} {:>12} {:>16}\n",
            d.clips, d.frames, d.after_stop_frames, d.states, "", "RMSE", "after stops"
        );
        for (name, all, stop) in [
            ("LBS (H = 0)", d.rmse_lbs, d.rmse_lbs_after_stop),
            ("static rig", Some(d.rmse_static), d.rmse_static_after_stop),
            ("dynamic rig", Some(d.rmse_dynamic), d.rmse_dynamic_after_stop),
        ] {
            s += &format!("{name:<16} {:>12} {:>16}\n", o(all), o(stop));
        }
        s += &format!(
            "RMSE ratio dynamic / static: {:.3} overall, {} after stops\n",
            d.ratio,
            d.ratio_after_stop.map_or("-".to_string(), |r| format!("{r:.3}"))
        );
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
            *r = match k % 4 {
                3 => Role::Test,
                2 => Role::Validation,
                _ => Role::Train,
            };
        }
        // The true primary weights, no helpers: errors come from the bulge alone.
        let rig = Rig {
            skeleton: ds.skeleton.clone(),
            bind: ds.bind.clone(),
            helpers: vec![],
            weights,
            controllers: vec![],
            dynamics: Vec::new(),
        };
        let dir = tempfile::tempdir().unwrap();
        let (ev, record) = eval_to_dir(&rig, &ds, dir.path(), &EvalOptions::default()).unwrap();
        let summary = &record.summary;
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
        // The runtime costs and the PSD baseline, side by side.
        for key in [
            "us_per_pose",
            "runtime_bytes",
            "us_per_pose_lbs",
            "runtime_bytes_lbs",
            "rmse_psd",
            "max_error_psd",
            "p95_error_psd",
            "us_per_pose_psd",
            "runtime_bytes_psd",
            "sigma_psd",
            "lambda_psd",
            "centres_psd",
        ] {
            let x = json.get(key).and_then(|v| v.as_f64());
            assert!(x.is_some_and(|x| x.is_finite() && x >= 0.0), "eval.json {key}: {x:?}");
        }
        assert_eq!(json["kernel_psd"], "gaussian");
        assert_eq!(json["centres_psd"], ds.with_role(Role::Train).len());
        assert!(record.rmse_psd.unwrap() > 0.0);
        assert!(record.runtime_bytes_psd.unwrap() > record.runtime_bytes);
        // Without timing in the file, the `us_per_pose*` keys are null and nothing else changes.
        let quiet = EvalOptions { timing_in_json: false, maps: false, ..EvalOptions::default() };
        let dir2 = tempfile::tempdir().unwrap();
        let (_, r2) = eval_to_dir(&rig, &ds, dir2.path(), &quiet).unwrap();
        let j2: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir2.path().join("eval.json")).unwrap()).unwrap();
        assert!(j2["us_per_pose_psd"].is_null() && j2["us_per_pose"].is_null());
        assert_eq!(j2["rmse_psd"], json["rmse_psd"]);
        assert!(r2.us_per_pose_psd.is_some(), "the returned record keeps the timing");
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
        let t = table(&ev, &record);
        assert!(t.contains("LBS (H = 0)") && t.contains("PSD "), "{t}");
        // Lengths in mm with the unit, never in metres' scientific notation.
        assert!(t.contains(&crate::output::mm(ev.rig.rmse)) && t.contains(" mm "), "{t}");
        assert!(!t.contains("e-"), "{t}");
        // The PNG has a title and numbered colour bar: dark (text) pixels above the views and
        // under the bar.
        let im =
            heatmap_image(&rig.bind.positions, &rig.bind.triangles, &ev.worst_per_vertex(), "t")
                .unwrap();
        let (w, h, rgb) = (im.width, im.height, &im.rgb);
        let dark_rows = |y0: u32, y1: u32| {
            (y0..y1)
                .flat_map(|y| (0..w).map(move |x| (x, y)))
                .filter(|&(x, y)| {
                    let o = ((y * w + x) * 3) as usize;
                    rgb[o] < 80 && rgb[o + 1] < 80 && rgb[o + 2] < 80
                })
                .count()
        };
        assert!(dark_rows(0, 44) > 50, "no title and view names");
        assert!(dark_rows(h - 40, h) > 100, "no colour-bar labels");
    }

    #[test]
    fn colour_bar_ticks_are_round_and_span_the_range() {
        let t = colour_bar_ticks(40.96);
        let labels: Vec<&str> = t.iter().map(|x| x.1.as_str()).collect();
        assert_eq!(labels, ["0", "10", "20", "30", "40"]);
        let t = colour_bar_ticks(0.7);
        assert_eq!(t.last().unwrap().1, "0.6");
        assert_eq!(t.len(), 4, "{t:?}");
        assert_eq!(colour_bar_ticks(0.0), vec![(0.0, "0".to_string())]);
    }
}
