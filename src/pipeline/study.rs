//! The study: how the held-out error falls as the number of training examples grows, per helper
//! count.
//!
//! The training examples are put in one seeded random order (ChaCha8, `[study] seed`) and the
//! subset of size `n` is the first `n` of that order, so the subsets are nested. Every cell
//! (`n`, `h`) is fitted with the `[fitter]` and `[controller]` settings (helpers overridden by
//! `h`) and scored on all of the dataset's test examples, the same fixed set for every cell.
//!
//! With `[study] helper_transforms = ["rigid", "similarity"]` every cell is fitted once per
//! helper transform family (rigid against scaling helpers, `[fitter] helper_transform`), and
//! the outputs gain the family.
//!
//! Writes `study.csv` (`examples,helpers,rmse,max_error,fit_seconds,nonzero_terms,capped`, metres and
//! seconds, and a last column `helper_transform` when a cell is not rigid), `study.md` (held-out RMSE in mm, sizes x helper counts) and `study.png` / `study.svg`: held-out RMSE against examples on a log axis, one line
//! per helper count, drawn with the bundled DejaVu Sans (`data/fonts/`), so the plots do not
//! depend on the machine's fonts.
use super::cache::StageOutput;
use super::manifest::Manifest;
use super::stages::{self, Score};
use anyhow::Context;
use fitter::config::HelperTransform;
use plotters::prelude::*;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rig::io::atomic::write_atomic;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// `[study]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StudyConfig {
    /// Also run the study in `helperbones run` (`helperbones study` always runs it). Default: false.
    pub enabled: bool,
    /// Training-set sizes; sizes above the number of training examples are capped to it.
    /// Default: [50, 100, 200, 400, 800, 1600, 3200, 6750].
    pub examples: Vec<usize>,
    /// Helper counts, one line each in the plot. Default: [0, 1, 2, 3, 4, 5, 6, 7, 8].
    pub helpers: Vec<usize>,
    /// Seed of the order in which training examples enter the subsets. Default: 1.
    pub seed: u64,
    /// Helper transform families to fit every cell with (`"rigid"`, `"similarity"`), each a
    /// line per helper count; empty: `[fitter] helper_transform` alone. Not written to a
    /// manifest when empty. Default: [].
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub helper_transforms: Vec<HelperTransform>,
}

impl Default for StudyConfig {
    fn default() -> Self {
        StudyConfig {
            enabled: false,
            examples: vec![50, 100, 200, 400, 800, 1600, 3200, 6750],
            helpers: (0..=8).collect(),
            seed: 1,
            helper_transforms: Vec::new(),
        }
    }
}

/// One row of `study.csv`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StudyRow {
    pub examples: usize,
    pub helpers: usize,
    pub score: Score,
    /// The helpers' transform family of the cell.
    #[serde(default)]
    pub helper_transform: HelperTransform,
}

/// `"rigid"` or `"similarity"`.
fn family_name(f: HelperTransform) -> &'static str {
    match f {
        HelperTransform::Rigid => "rigid",
        HelperTransform::Similarity => "similarity",
    }
}

/// The nested subsets: for each requested size (capped at `train.len()`, duplicates dropped,
/// ascending), the first `n` training examples of one seeded order, returned sorted.
pub fn nested_subsets(train: &[usize], sizes: &[usize], seed: u64) -> Vec<Vec<usize>> {
    let mut order = train.to_vec();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    order.shuffle(&mut rng);
    let mut sizes: Vec<usize> =
        sizes.iter().map(|&n| n.min(train.len())).filter(|&n| n > 0).collect();
    sizes.sort_unstable();
    sizes.dedup();
    sizes
        .into_iter()
        .map(|n| {
            let mut s = order[..n].to_vec();
            s.sort_unstable();
            s
        })
        .collect()
}

/// The `study` stage: reads the dataset, fits every cell, writes the CSV and the plots.
pub fn study_stage(
    manifest: &Manifest,
    dataset_dir: &Path,
    out: &Path,
) -> anyhow::Result<StageOutput> {
    let ds = stages::read_dataset(dataset_dir)?;
    let cfg = &manifest.study;
    if cfg.helpers.is_empty() || cfg.examples.is_empty() {
        anyhow::bail!(
            "study: `study.examples` and `study.helpers` must each list at least one value"
        );
    }
    let train = ds.with_role(rig::Role::Train);
    let test = ds.with_role(rig::Role::Test);
    if test.is_empty() {
        anyhow::bail!("study: the dataset has no test examples to score on");
    }
    let subsets = nested_subsets(&train, &cfg.examples, cfg.seed);
    let families = if cfg.helper_transforms.is_empty() {
        vec![manifest.fitter.helper_transform]
    } else {
        cfg.helper_transforms.clone()
    };
    let mut rows = Vec::new();
    let total = subsets.len() * cfg.helpers.len() * families.len();
    let bar = super::progress::bar(total as u64, "study", "cells");
    for subset in &subsets {
        for &h in &cfg.helpers {
            for &family in &families {
                let fitter_cfg =
                    stages::FitterConfig { helper_transform: family, ..manifest.fitter.clone() };
                let score =
                    stages::fit_and_score(&ds, subset, h, &fitter_cfg, &manifest.controller)
                        .with_context(|| {
                            format!(
                                "study cell: {} examples, {h} helpers, {}",
                                subset.len(),
                                family_name(family)
                            )
                        })?;
                bar.inc(1);
                bar.set_message(format!(
                    "(last: {} examples, {h} helpers ({}): held-out RMSE {})",
                    subset.len(),
                    family_name(family),
                    crate::output::mm(score.rmse)
                ));
                rows.push(StudyRow {
                    examples: subset.len(),
                    helpers: h,
                    score,
                    helper_transform: family,
                });
            }
        }
    }
    bar.finish_and_clear();
    write_atomic(&out.join("study.csv"), csv(&rows).as_bytes())?;
    write_atomic(&out.join("study.md"), markdown(&rows).as_bytes())?;
    plot(&rows, &out.join("study.png"), &out.join("study.svg"), ds.bind.height())?;
    let figures = serde_json::json!({
        "cells": rows.len(),
        "train_examples": train.len(),
        "test_examples": test.len(),
        "rows": rows.iter().map(|r| serde_json::json!({
            "examples": r.examples, "helpers": r.helpers, "rmse": r.score.rmse, "max_error": r.score.max_error,
            "nonzero_terms": r.score.nonzero_terms, "capped": r.score.capped,
            "helper_transform": family_name(r.helper_transform),
        })).collect::<Vec<_>>(),
    });
    Ok(StageOutput { figures, volatile: vec!["study.csv".into()] })
}

/// The CSV text (header + one row per cell; floats in Rust's shortest round-trip form).
pub fn csv(rows: &[StudyRow]) -> String {
    let with_family = rows.iter().any(|r| !r.helper_transform.is_rigid());
    let mut s = String::from("examples,helpers,rmse,max_error,fit_seconds,nonzero_terms,capped");
    s.push_str(if with_family { ",helper_transform\n" } else { "\n" });
    for r in rows {
        s.push_str(&format!(
            "{},{},{},{},{:.3},{},{}",
            r.examples,
            r.helpers,
            r.score.rmse,
            r.score.max_error,
            r.score.fit_seconds,
            r.score.nonzero_terms,
            r.score.capped
        ));
        if with_family {
            s.push(',');
            s.push_str(family_name(r.helper_transform));
        }
        s.push('\n');
    }
    s
}

/// The `(helper count, family)` lines of the rows, sorted (rigid first).
fn lines(rows: &[StudyRow]) -> Vec<(usize, HelperTransform)> {
    let mut l: Vec<(usize, HelperTransform)> =
        rows.iter().map(|r| (r.helpers, r.helper_transform)).collect();
    l.sort_unstable_by_key(|&(h, f)| (h, !f.is_rigid()));
    l.dedup();
    l
}

/// Held-out RMSE (mm) as a Markdown table: one row per training-set size, one column per
/// helper count.
pub fn markdown(rows: &[StudyRow]) -> String {
    let helpers = lines(rows);
    let mut sizes: Vec<usize> = rows.iter().map(|r| r.examples).collect();
    sizes.sort_unstable();
    sizes.dedup();
    let mut s = String::from("| training examples |");
    for (h, f) in &helpers {
        if f.is_rigid() {
            s.push_str(&format!(" H = {h} |"));
        } else {
            s.push_str(&format!(" H = {h} ({}) |", family_name(*f)));
        }
    }
    s.push_str("\n|---|");
    s.push_str(&"---|".repeat(helpers.len()));
    s.push('\n');
    for n in &sizes {
        s.push_str(&format!("| {n} |"));
        for (h, f) in &helpers {
            match rows
                .iter()
                .find(|r| r.examples == *n && r.helpers == *h && r.helper_transform == *f)
            {
                Some(r) => s.push_str(&format!(" {:.2} |", r.score.rmse * 1e3)),
                None => s.push_str(" - |"),
            }
        }
        s.push('\n');
    }
    s
}

static FONT: &[u8] = include_bytes!("../../data/fonts/DejaVuSans.ttf");

/// Registers the bundled DejaVu Sans as plotters' `sans-serif` (once).
pub fn register_bundled_font() -> anyhow::Result<()> {
    static ONCE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *ONCE.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_ok()
    });
    if ok {
        Ok(())
    } else {
        anyhow::bail!("data/fonts/DejaVuSans.ttf: the bundled font does not load")
    }
}

const COLOURS: [RGBColor; 9] = [
    RGBColor(0, 0, 0),
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

/// The plot's axes: the x ticks are the data's training-set sizes (ascending, each once), the
/// x range spans them with 15 % room on a log axis, and the y range (held-out RMSE, mm) is the
/// data's range with a margin of 8 % of its span (at least 0.05 mm) on each side, never below 0.
pub fn axes(rows: &[StudyRow]) -> (Vec<f64>, (f64, f64), (f64, f64)) {
    let mut sizes: Vec<usize> = rows.iter().map(|r| r.examples).collect();
    sizes.sort_unstable();
    sizes.dedup();
    let ticks: Vec<f64> = sizes.iter().map(|&n| n as f64).collect();
    let (xmin, xmax) =
        (ticks.first().copied().unwrap_or(1.0), ticks.last().copied().unwrap_or(1.0));
    let mm = rows.iter().map(|r| r.score.rmse * 1e3);
    let (ymin, ymax) =
        mm.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| (a.min(y), b.max(y)));
    let margin = (0.08 * (ymax - ymin)).max(0.05);
    ((ticks), (xmin / 1.15, xmax * 1.15), ((ymin - margin).max(0.0), ymax + margin))
}

/// Draws held-out RMSE (mm) against examples (log axis, ticks at the data's sizes: [`axes`]),
/// one line per helper count, with the legend beside the chart, into a PNG and an SVG.
/// `height` (m) goes into the caption.
pub fn plot(rows: &[StudyRow], png: &Path, svg: &Path, height: f64) -> anyhow::Result<()> {
    register_bundled_font()?;
    if rows.is_empty() {
        anyhow::bail!("study: nothing to plot");
    }
    let (w, h) = (960u32, 640u32);
    let mut rgb = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        draw(root, rows, height)?;
    }
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, (w, h)).into_drawing_area();
        draw(root, rows, height)?;
    }
    rig::io::png::write_rgb8(png, w, h, &rgb)?;
    write_atomic(svg, text.as_bytes())?;
    Ok(())
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    rows: &[StudyRow],
    height: f64,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("{e:?}");
    root.fill(&WHITE).map_err(err)?;
    let mm = |r: &StudyRow| r.score.rmse * 1e3;
    let (ticks, (xlo, xhi), (ylo, yhi)) = axes(rows);
    let caption = if height > 0.0 {
        format!("Held-out RMSE vs training examples (mesh height {:.2} m)", height)
    } else {
        "Held-out RMSE vs training examples".to_string()
    };
    let (width, _) = root.dim_in_pixel();
    let (area, legend) = root.split_horizontally(width.saturating_sub(150));
    let mut chart = ChartBuilder::on(&area)
        .caption(caption, ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(72)
        .build_cartesian_2d((xlo..xhi).log_scale().with_key_points(ticks), ylo..yhi)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("training examples (log scale)")
        .y_desc("held-out RMSE (mm)")
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 17))
        .x_label_formatter(&|x| format!("{}", x.round() as i64))
        .y_label_formatter(&|y| format!("{y:.1}"))
        .draw()
        .map_err(err)?;
    let helpers = lines(rows);
    // One colour per helper count; a scaling (similarity) line is thin with hollow markers.
    let mut counts: Vec<usize> = helpers.iter().map(|l| l.0).collect();
    counts.dedup();
    let colour_of = |h: usize| COLOURS[counts.iter().position(|&c| c == h).unwrap_or(0) % 9];
    for &(h, f) in &helpers {
        let colour = colour_of(h);
        let pts: Vec<(f64, f64)> = rows
            .iter()
            .filter(|r| r.helpers == h && r.helper_transform == f)
            .map(|r| (r.examples as f64, mm(r)))
            .collect();
        let (width, fill) = if f.is_rigid() { (2, true) } else { (1, false) };
        chart.draw_series(LineSeries::new(pts.clone(), colour.stroke_width(width))).map_err(err)?;
        let style = if fill { colour.filled() } else { colour.stroke_width(1) };
        chart.draw_series(pts.iter().map(|&p| Circle::new(p, 3, style))).map_err(err)?;
    }
    // The legend beside the chart (inside it, it would cover the flat H = 0 line at the top).
    for (n, &(h, f)) in helpers.iter().enumerate() {
        let colour = colour_of(h);
        let y = 80 + 24 * n as i32;
        let (width, style) =
            if f.is_rigid() { (2, colour.filled()) } else { (1, colour.stroke_width(1)) };
        legend
            .draw(&PathElement::new(vec![(8, y), (32, y)], colour.stroke_width(width)))
            .map_err(err)?;
        legend.draw(&Circle::new((20, y), 3, style)).map_err(err)?;
        let mut label = if h == 1 { "1 helper".to_string() } else { format!("{h} helpers") };
        if !f.is_rigid() {
            label.push_str(" (sim.)");
        }
        legend
            .draw(&Text::new(label, (40, y - 8), ("sans-serif", 15).into_font().color(&BLACK)))
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subsets_are_nested_deterministic_and_capped() {
        let train: Vec<usize> = (0..500).map(|k| k * 2 + 1).collect();
        let s = nested_subsets(&train, &[50, 100, 200, 1000, 100], 7);
        assert_eq!(s.iter().map(|x| x.len()).collect::<Vec<_>>(), vec![50, 100, 200, 500]);
        for w in s.windows(2) {
            assert!(w[0].iter().all(|k| w[1].binary_search(k).is_ok()), "subsets must be nested");
        }
        assert!(s[0].iter().all(|k| train.contains(k)));
        assert_eq!(s, nested_subsets(&train, &[50, 100, 200, 1000], 7));
        assert_ne!(s[0], nested_subsets(&train, &[50], 8)[0], "the seed matters");
    }

    fn row(examples: usize, helpers: usize, rmse: f64) -> StudyRow {
        StudyRow {
            examples,
            helpers,
            score: Score {
                rmse,
                max_error: 0.05,
                fit_seconds: 0.1,
                nonzero_terms: 3,
                capped: false,
            },
            helper_transform: HelperTransform::Rigid,
        }
    }

    #[test]
    fn ticks_are_the_data_sizes_and_the_y_range_fits_the_data() {
        // The README's study: sizes 50 ... 800, RMSE 3.47 ... 13.49 mm.
        let mut rows = Vec::new();
        for n in [50usize, 100, 200, 400, 800] {
            rows.push(row(n, 0, 0.01349));
            rows.push(row(n, 8, 0.00347 + n as f64 * 1e-7));
        }
        let (ticks, (xlo, xhi), (ylo, yhi)) = axes(&rows);
        assert_eq!(ticks, vec![50.0, 100.0, 200.0, 400.0, 800.0]);
        assert!(xlo < 50.0 && xlo > 40.0 && xhi > 800.0 && xhi < 1000.0, "{xlo} {xhi}");
        let (lo, hi) = (3.47, 13.49);
        assert!(ylo < lo && ylo > lo - 0.1 * (hi - lo), "{ylo}");
        assert!(yhi > hi && yhi < hi + 0.1 * (hi - lo), "{yhi}");
        // The x labels the SVG draws are exactly the sizes, once each.
        let t = tempfile::tempdir().unwrap();
        plot(&rows, &t.path().join("p.png"), &t.path().join("p.svg"), 2.0).unwrap();
        let svg = std::fs::read_to_string(t.path().join("p.svg")).unwrap();
        let texts: Vec<&str> = svg
            .split("</text>")
            .filter_map(|piece| piece.rsplit_once('>').map(|(_, t)| t.trim()))
            .collect();
        for label in ["50", "100", "200", "400", "800", "1000", "500"] {
            let n = texts.iter().filter(|t| **t == label).count();
            let want = usize::from(["50", "100", "200", "400", "800"].contains(&label));
            assert_eq!(n, want, "x label {label} drawn {n} times");
        }
    }

    #[test]
    fn plot_writes_png_and_svg_deterministically() {
        let rows: Vec<StudyRow> = [50usize, 100, 200, 400]
            .iter()
            .flat_map(|&n| {
                (0..3).map(move |h| StudyRow {
                    examples: n,
                    helpers: h,
                    score: Score {
                        rmse: 0.01 / (1.0 + h as f64) * (50.0 / n as f64).sqrt(),
                        max_error: 0.05,
                        fit_seconds: 0.1,
                        nonzero_terms: 3,
                        capped: false,
                    },
                    helper_transform: HelperTransform::Rigid,
                })
            })
            .collect();
        let t = tempfile::tempdir().unwrap();
        let (p1, s1) = (t.path().join("a.png"), t.path().join("a.svg"));
        let (p2, s2) = (t.path().join("b.png"), t.path().join("b.svg"));
        plot(&rows, &p1, &s1, 2.0).unwrap();
        plot(&rows, &p2, &s2, 2.0).unwrap();
        if let Ok(keep) = std::env::var("HELPERBONES_KEEP_PLOT") {
            std::fs::copy(&p1, keep).unwrap();
        }
        let png = std::fs::read(&p1).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        assert_eq!(png, std::fs::read(&p2).unwrap());
        let svg = std::fs::read_to_string(&s1).unwrap();
        assert!(svg.contains("<svg") && svg.contains("2 helpers"), "legend text in the SVG");
        assert_eq!(svg, std::fs::read_to_string(&s2).unwrap());
        let csv = csv(&rows);
        assert_eq!(csv.lines().count(), rows.len() + 1);
        assert!(
            csv.starts_with("examples,helpers,rmse,max_error,fit_seconds,nonzero_terms,capped\n")
        );
        let md = markdown(&rows);
        assert_eq!(md.lines().count(), 2 + 4, "header, rule, one row per size");
        assert!(md.starts_with("| training examples | H = 0 | H = 1 | H = 2 |"), "{md}");
        assert!(md.contains("| 50 | 10.00 | 5.00 | 3.33 |"), "{md}");
    }

    #[test]
    fn a_similarity_study_names_its_family_in_every_output() {
        let mut rows = Vec::new();
        for n in [50usize, 100] {
            for h in 0..2 {
                for (f, scale) in
                    [(HelperTransform::Rigid, 1.0), (HelperTransform::Similarity, 0.8)]
                {
                    rows.push(StudyRow {
                        helper_transform: f,
                        ..row(n, h, scale * 0.01 / (1.0 + h as f64))
                    });
                }
            }
        }
        let csv = csv(&rows);
        assert!(csv.starts_with(
            "examples,helpers,rmse,max_error,fit_seconds,nonzero_terms,capped,helper_transform\n"
        ));
        assert_eq!(csv.lines().filter(|l| l.ends_with(",similarity")).count(), 4);
        assert_eq!(csv.lines().filter(|l| l.ends_with(",rigid")).count(), 4);
        let md = markdown(&rows);
        assert!(
            md.starts_with(
                "| training examples | H = 0 | H = 0 (similarity) | H = 1 | H = 1 (similarity) |"
            ),
            "{md}"
        );
        assert!(md.contains("| 50 | 10.00 | 8.00 | 5.00 | 4.00 |"), "{md}");
        let t = tempfile::tempdir().unwrap();
        plot(&rows, &t.path().join("p.png"), &t.path().join("p.svg"), 2.0).unwrap();
        let svg = std::fs::read_to_string(t.path().join("p.svg")).unwrap();
        assert!(svg.contains("1 helper (sim.)"), "legend of the similarity line");
    }
}
