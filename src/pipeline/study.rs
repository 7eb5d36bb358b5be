//! The study: how the held-out error falls as the number of training examples grows, per helper
//! count, for random and for selected subsets.
//!
//! The candidates are the training examples that `[fitter.examples]`'s status filter lets
//! through. Two ways to take a subset of size `n` (`[study] methods`), both nested (the first
//! `n` of one order):
//! - `random`: one seeded random order per seed of `[study] seeds` (ChaCha8,
//!   [`fitter::select::random_order`]); the plot's band spans the seeds.
//! - `selected`: the farthest-point order on the primaries-only LBS residual
//!   ([`fitter::select::farthest_point_order`], what `[fitter.examples] select` uses). It does
//!   not depend on a seed, so it is fitted once (its rows have an empty `seed`).
//!
//! Every cell (method, seed, `n`, `h`) is fitted with the `[fitter]` and `[controller]` settings
//! (helpers overridden by `h`, `[fitter.examples] select` ignored: the study chooses) and
//! scored on all of the dataset's test examples, the same fixed set for every cell. A cell
//! whose subset is one already fitted (the full set, reached by every seed and method) is not
//! fitted again: it is the same fit.
//!
//! With `[study] helper_transforms = ["rigid", "similarity"]` every cell is fitted once per
//! helper transform family (rigid against scaling helpers, `[fitter] helper_transform`); empty
//! (the default), the family is `[fitter] helper_transform` alone. With `[eval] psd` on (the
//! default), every distinct subset also fits the pose-space-deformation baseline
//! ([`stages::psd_score`]: primaries-only LBS weights and Gaussian RBF offsets fitted on the
//! subset, chosen on the validation examples, scored on the same test examples).
//!
//! Writes `study.csv` ([`CSV_HEADER`]: `method,seed,examples,helpers,rmse,max_error,fit_seconds,`
//! `nonzero_terms,capped,helper_transform,psd_rmse,psd_max_error,psd_us_per_pose,psd_runtime_bytes`,
//! metres, seconds, microseconds and bytes; the `psd_*` columns are the PSD baseline of the row's
//! subset, empty when it is off), `study.md` (held-out RMSE in mm per method, sizes x helper counts, the
//! median over seeds; then the examples needed to come within 5 % of the full-data held-out
//! RMSE per helper count and method: [`examples_needed`]) and `study.png` / `study.svg`:
//! held-out RMSE against examples on a log axis, the median per (method, helper count) with a
//! min-max band over the seeds, random solid, selected dashed, one colour per helper count,
//! drawn with the bundled DejaVu Sans (`data/fonts/`), so the plots do not depend on the
//! machine's fonts. PSD is drawn as a grey line (median over seeds), similarity lines thin.
use super::cache::StageOutput;
use super::manifest::Manifest;
use super::stages::{self, PsdScore, Score};
use anyhow::Context;
use fitter::config::HelperTransform;
use plotters::prelude::*;
use rig::io::atomic::write_atomic;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// How a study subset is taken (`[study] methods`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StudyMethod {
    /// The first `n` of a seeded random order, one per seed.
    Random,
    /// The first `n` of the farthest-point order on the primaries-only LBS residual.
    Selected,
}

impl StudyMethod {
    /// The name in `pipeline.toml` and in `study.csv`.
    pub fn name(self) -> &'static str {
        match self {
            StudyMethod::Random => "random",
            StudyMethod::Selected => "selected",
        }
    }
}

/// `[study]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StudyConfig {
    /// Also run the study in `helperbones run` (`helperbones study` always runs it). Default: false.
    pub enabled: bool,
    /// Training-set sizes; sizes above the number of training examples are capped to it.
    /// Default: [25, 50, 100, 200, 400, 800, 1600, 3200, 6750].
    pub examples: Vec<usize>,
    /// Helper counts, one line each in the plot. Default: [0, 1, 2, 3, 4, 5, 6, 7, 8].
    pub helpers: Vec<usize>,
    /// Seeds of the random orders, one curve each (the plot's band spans them). Default: [1, 2, 3].
    pub seeds: Vec<u64>,
    /// The older single seed: `seed = s` is `seeds = [s]` (kept so that old manifests read);
    /// giving both is an error. Default: none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// How subsets are taken: `"random"` (seeded, per seed) and/or `"selected"` (farthest-point
    /// on the LBS residual, seed-independent). Default: ["random", "selected"].
    pub methods: Vec<StudyMethod>,
    /// Helper transform families to fit every cell with (`"rigid"`, `"similarity"`), a line
    /// each per helper count; empty: `[fitter] helper_transform` alone. Not written to a
    /// manifest when empty. Default: [].
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub helper_transforms: Vec<HelperTransform>,
}

impl Default for StudyConfig {
    fn default() -> Self {
        StudyConfig {
            enabled: false,
            examples: vec![25, 50, 100, 200, 400, 800, 1600, 3200, 6750],
            helpers: (0..=8).collect(),
            seeds: vec![1, 2, 3],
            seed: None,
            methods: vec![StudyMethod::Random, StudyMethod::Selected],
            helper_transforms: Vec::new(),
        }
    }
}

impl StudyConfig {
    /// Checks the table: `Err((dotted key, message))`.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        if self.examples.is_empty() || self.examples.contains(&0) {
            return Err(("study.examples", "expected a non-empty list of integers >= 1".into()));
        }
        if self.helpers.is_empty() {
            return Err(("study.helpers", "expected a non-empty list of integers >= 0".into()));
        }
        if self.methods.is_empty() {
            return Err((
                "study.methods",
                "expected a non-empty list of \"random\" and/or \"selected\"".into(),
            ));
        }
        if self.seed.is_some() && self.seeds != StudyConfig::default().seeds {
            return Err((
                "study.seed",
                "give either `seed` (the older single seed) or `seeds`, not both".into(),
            ));
        }
        if self.seeds.is_empty() && self.methods.contains(&StudyMethod::Random) {
            return Err(("study.seeds", "the random method needs at least one seed".into()));
        }
        Ok(())
    }

    /// The seeds of the random method: `[seed]` if the older key is given, else `seeds`.
    pub fn random_seeds(&self) -> Vec<u64> {
        match self.seed {
            Some(s) => vec![s],
            None => self.seeds.clone(),
        }
    }
}

/// One row of `study.csv`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StudyRow {
    pub method: StudyMethod,
    /// The random order's seed; `None` for a seed-independent method.
    pub seed: Option<u64>,
    pub examples: usize,
    pub helpers: usize,
    pub score: Score,
    /// The helpers' transform family of the cell.
    #[serde(default)]
    pub helper_transform: HelperTransform,
    /// The PSD baseline fitted on the cell's subset (`None` with `[eval] psd` off).
    #[serde(default)]
    pub psd: Option<PsdScore>,
}

/// `"rigid"` or `"similarity"`.
pub fn family_name(f: HelperTransform) -> &'static str {
    match f {
        HelperTransform::Rigid => "rigid",
        HelperTransform::Similarity => "similarity",
    }
}

/// The `(helper count, family)` lines of the rows, sorted (rigid first).
pub fn lines(rows: &[StudyRow]) -> Vec<(usize, HelperTransform)> {
    let mut l: Vec<(usize, HelperTransform)> =
        rows.iter().map(|r| (r.helpers, r.helper_transform)).collect();
    l.sort_unstable_by_key(|&(h, f)| (h, !f.is_rigid()));
    l.dedup();
    l
}

/// A line's label: `H = 2` or `H = 2 (similarity)`.
fn line_label(h: usize, f: HelperTransform) -> String {
    if f.is_rigid() {
        format!("H = {h}")
    } else {
        format!("H = {h} ({})", family_name(f))
    }
}

/// The requested sizes capped at `count`, zeros and duplicates dropped, ascending.
fn sizes_capped(sizes: &[usize], count: usize) -> Vec<usize> {
    let mut sizes: Vec<usize> = sizes.iter().map(|&n| n.min(count)).filter(|&n| n > 0).collect();
    sizes.sort_unstable();
    sizes.dedup();
    sizes
}

/// The nested subsets of one order of `count` candidates: for each requested size (capped at
/// `count`, duplicates dropped, ascending), the first `n` of `order`, sorted. `order` must hold
/// at least the largest capped size below `count`; the size `count` is all of `all`.
fn subsets_of_order(order: &[usize], all: &[usize], sizes: &[usize]) -> Vec<Vec<usize>> {
    sizes_capped(sizes, all.len())
        .into_iter()
        .map(|n| {
            let mut s = if n == all.len() { all.to_vec() } else { order[..n].to_vec() };
            s.sort_unstable();
            s
        })
        .collect()
}

/// The nested subsets: for each requested size (capped at `train.len()`, duplicates dropped,
/// ascending), the first `n` training examples of one seeded order, returned sorted.
pub fn nested_subsets(train: &[usize], sizes: &[usize], seed: u64) -> Vec<Vec<usize>> {
    subsets_of_order(&fitter::select::random_order(train, seed), train, sizes)
}

/// The nested subsets of the `selected` method: the first `n` of the farthest-point order on
/// the primaries-only LBS residual of `train` (with the weight solve `weights`), sorted. The
/// order is computed only as far as the largest size below `train.len()`.
pub fn selected_subsets(
    ds: &rig::Dataset,
    train: &[usize],
    sizes: &[usize],
    weights: &fitter::WeightConfig,
) -> anyhow::Result<Vec<Vec<usize>>> {
    let sizes = sizes_capped(sizes, train.len());
    let longest = sizes.iter().copied().filter(|&n| n < train.len()).max().unwrap_or(0);
    let order = if longest > 0 {
        let data = fitter::FitData::with_examples(ds, train.to_vec())?;
        fitter::select::farthest_point_order(&data, longest, weights)?
    } else {
        Vec::new()
    };
    Ok(subsets_of_order(&order, train, &sizes))
}

/// The `study` stage: reads the dataset, fits every cell, writes the CSV and the plots.
pub fn study_stage(
    manifest: &Manifest,
    dataset_dir: &Path,
    out: &Path,
) -> anyhow::Result<StageOutput> {
    let ds = stages::read_dataset(dataset_dir)?;
    let cfg = &manifest.study;
    cfg.validate().map_err(|(key, message)| anyhow::anyhow!("study: `{key}`: {message}"))?;
    // The study chooses the subsets: `[fitter.examples] select` does not apply to its cells.
    let mut fitter_cfg = manifest.fitter.clone();
    fitter_cfg.examples.select = 0;
    let train = fitter::select_examples(&ds, rig::Role::Train, None, &fitter_cfg.examples).examples;
    let test = ds.with_role(rig::Role::Test);
    if test.is_empty() {
        anyhow::bail!("study: the dataset has no test examples to score on");
    }
    if train.is_empty() {
        anyhow::bail!("study: the dataset has no training examples the status filter keeps");
    }
    // Every (method, seed) curve: its nested subsets.
    let mut curves: Vec<(StudyMethod, Option<u64>, Vec<Vec<usize>>)> = Vec::new();
    for &method in &cfg.methods {
        match method {
            StudyMethod::Random => {
                for seed in cfg.random_seeds() {
                    curves.push((method, Some(seed), nested_subsets(&train, &cfg.examples, seed)));
                }
            }
            StudyMethod::Selected => {
                let s = selected_subsets(&ds, &train, &cfg.examples, &fitter_cfg.weights)
                    .context("study: the farthest-point order of the selected subsets")?;
                curves.push((method, None, s));
            }
        }
    }
    let families = if cfg.helper_transforms.is_empty() {
        vec![fitter_cfg.helper_transform]
    } else {
        cfg.helper_transforms.clone()
    };
    let mut rows = Vec::new();
    let total: usize =
        curves.iter().map(|c| c.2.len()).sum::<usize>() * cfg.helpers.len() * families.len();
    let bar = super::progress::bar(total as u64, "study", "cells");
    // A subset fitted once is not fitted again (the full set is reached by every curve).
    let mut done: std::collections::BTreeMap<(Vec<usize>, usize, bool), Score> = Default::default();
    let mut psd_done: std::collections::BTreeMap<Vec<usize>, PsdScore> = Default::default();
    for (method, seed, subsets) in &curves {
        for subset in subsets {
            let psd = if manifest.eval.psd {
                if !psd_done.contains_key(subset) {
                    let p = stages::psd_score(
                        &ds,
                        subset,
                        &manifest.eval.psd_fit,
                        &manifest.fitter.weights,
                    )
                    .with_context(|| format!("study PSD baseline: {} examples", subset.len()))?;
                    psd_done.insert(subset.clone(), p);
                }
                psd_done.get(subset).cloned()
            } else {
                None
            };
            for (&h, &family) in
                cfg.helpers.iter().flat_map(|h| families.iter().map(move |f| (h, f)))
            {
                let key = (subset.clone(), h, family.is_rigid());
                let score = match done.get(&key) {
                    Some(s) => s.clone(),
                    None => {
                        let cell_cfg =
                            stages::FitterConfig { helper_transform: family, ..fitter_cfg.clone() };
                        let s =
                            stages::fit_and_score(&ds, subset, h, &cell_cfg, &manifest.controller)
                                .with_context(|| {
                                    format!(
                                        "study cell: {} subset{}, {} examples, {h} helpers ({})",
                                        method.name(),
                                        seed.map(|s| format!(" (seed {s})")).unwrap_or_default(),
                                        subset.len(),
                                        family_name(family)
                                    )
                                })?;
                        done.insert(key, s.clone());
                        s
                    }
                };
                bar.inc(1);
                bar.set_message(format!(
                    "(last: {} {} examples, {h} helpers: held-out RMSE {})",
                    method.name(),
                    subset.len(),
                    crate::output::mm(score.rmse)
                ));
                rows.push(StudyRow {
                    method: *method,
                    seed: *seed,
                    examples: subset.len(),
                    helpers: h,
                    score,
                    helper_transform: family,
                    psd: psd.clone(),
                });
            }
        }
    }
    bar.finish_and_clear();
    write_atomic(&out.join("study.csv"), csv(&rows).as_bytes())?;
    write_atomic(&out.join("study.md"), markdown(&rows, train.len()).as_bytes())?;
    plot(&rows, &out.join("study.png"), &out.join("study.svg"), ds.bind.height())?;
    let figures = serde_json::json!({
        "cells": rows.len(),
        "fits": done.len(),
        "train_examples": train.len(),
        "test_examples": test.len(),
        "rows": rows.iter().map(|r| serde_json::json!({
            "method": r.method.name(), "seed": r.seed,
            "examples": r.examples, "helpers": r.helpers, "rmse": r.score.rmse, "max_error": r.score.max_error,
            "nonzero_terms": r.score.nonzero_terms, "capped": r.score.capped,
            "helper_transform": family_name(r.helper_transform),
            "psd_rmse": r.psd.as_ref().map(|p| p.rmse),
        })).collect::<Vec<_>>(),
        "psd_fits": psd_done.len(),
        "examples_needed": examples_needed(&rows, 0.05).iter().map(|e| serde_json::json!({
            "helpers": e.helpers, "helper_transform": family_name(e.helper_transform),
            "method": e.method.name(), "full_rmse": e.full_rmse,
            "examples": e.examples,
        })).collect::<Vec<_>>(),
    });
    Ok(StageOutput { figures, volatile: vec!["study.csv".into()] })
}

/// The CSV header of `study.csv`.
pub const CSV_HEADER: &str = "method,seed,examples,helpers,rmse,max_error,fit_seconds,\
                              nonzero_terms,capped,helper_transform,psd_rmse,psd_max_error,\
                              psd_us_per_pose,psd_runtime_bytes";

/// The CSV text (header + one row per cell; floats in Rust's shortest round-trip form; `seed`
/// empty for a seed-independent method).
pub fn csv(rows: &[StudyRow]) -> String {
    let mut s = format!("{CSV_HEADER}\n");
    for r in rows {
        s.push_str(&format!(
            "{},{},{},{},{},{},{:.3},{},{},{},",
            r.method.name(),
            r.seed.map(|x| x.to_string()).unwrap_or_default(),
            r.examples,
            r.helpers,
            r.score.rmse,
            r.score.max_error,
            r.score.fit_seconds,
            r.score.nonzero_terms,
            r.score.capped,
            family_name(r.helper_transform),
        ));
        match &r.psd {
            Some(p) => s.push_str(&format!(
                "{},{},{:.1},{}\n",
                p.rmse, p.max_error, p.us_per_pose, p.runtime_bytes
            )),
            None => s.push_str(",,,\n"),
        }
    }
    s
}

/// The median of `v` (the mean of the middle two for an even count); `v` not empty.
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// One point of a curve: the held-out RMSE (metres) over the seeds at one size.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Band {
    pub examples: usize,
    pub median: f64,
    pub min: f64,
    pub max: f64,
}

/// The curve of (`method`, `helpers`, `family`): per size (ascending), the median, min and max
/// of the held-out RMSE over its rows (one per seed).
pub fn bands(
    rows: &[StudyRow],
    method: StudyMethod,
    helpers: usize,
    family: HelperTransform,
) -> Vec<Band> {
    let mut by: std::collections::BTreeMap<usize, Vec<f64>> = Default::default();
    for r in rows
        .iter()
        .filter(|r| r.method == method && r.helpers == helpers && r.helper_transform == family)
    {
        by.entry(r.examples).or_default().push(r.score.rmse);
    }
    band_points(by)
}

/// The PSD curve of `method`: per size, the median, min and max of the PSD baseline's held-out
/// RMSE over the method's subsets (one per seed); empty without PSD.
pub fn psd_bands(rows: &[StudyRow], method: StudyMethod) -> Vec<Band> {
    let mut by: std::collections::BTreeMap<usize, Vec<f64>> = Default::default();
    let mut seen = std::collections::BTreeSet::new();
    for r in rows.iter().filter(|r| r.method == method) {
        if let Some(p) = &r.psd {
            if seen.insert((r.seed, r.examples)) {
                by.entry(r.examples).or_default().push(p.rmse);
            }
        }
    }
    band_points(by)
}

fn band_points(by: std::collections::BTreeMap<usize, Vec<f64>>) -> Vec<Band> {
    by.into_iter()
        .map(|(examples, mut v)| {
            let (min, max) = v
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
            Band { examples, median: median(&mut v), min, max }
        })
        .collect()
}

/// A row of the "examples needed" table.
#[derive(Clone, Debug, PartialEq)]
pub struct Needed {
    pub helpers: usize,
    pub helper_transform: HelperTransform,
    pub method: StudyMethod,
    /// The full-data held-out RMSE (metres): the median over every row (any method, any seed)
    /// at the largest size of this helper count.
    pub full_rmse: f64,
    /// The smallest size from which the method's median held-out RMSE stays within
    /// `(1 + within)` of `full_rmse` at that size and every larger one; `None` if even the
    /// largest is above.
    pub examples: Option<usize>,
}

/// The examples needed to come within `within` (0.05: 5 %) of the full-data held-out RMSE, per
/// line (helper count ascending, then family: [`lines`]) and method (in `study.csv`'s order): see [`Needed`]. "Stays within
/// at every larger size" makes a curve that dips below the bar once and rises again not count
/// as having reached it.
pub fn examples_needed(rows: &[StudyRow], within: f64) -> Vec<Needed> {
    let mut methods: Vec<StudyMethod> = Vec::new();
    for r in rows {
        if !methods.contains(&r.method) {
            methods.push(r.method);
        }
    }
    let mut out = Vec::new();
    for (h, f) in lines(rows) {
        let of_line = |r: &&StudyRow| r.helpers == h && r.helper_transform == f;
        let largest = rows.iter().filter(of_line).map(|r| r.examples).max();
        let Some(largest) = largest else { continue };
        let mut at: Vec<f64> = rows
            .iter()
            .filter(of_line)
            .filter(|r| r.examples == largest)
            .map(|r| r.score.rmse)
            .collect();
        let full = median(&mut at);
        let bar = full * (1.0 + within);
        for &m in &methods {
            let curve = bands(rows, m, h, f);
            if curve.is_empty() {
                continue;
            }
            let mut needed = None;
            for b in curve.iter().rev() {
                if b.median <= bar {
                    needed = Some(b.examples);
                } else {
                    break;
                }
            }
            out.push(Needed {
                helpers: h,
                helper_transform: f,
                method: m,
                full_rmse: full,
                examples: needed,
            });
        }
    }
    out
}

/// `study.md`: per method, the held-out RMSE (mm, median over the seeds) as a Markdown table,
/// one row per training-set size, one column per helper count; then the table of
/// [`examples_needed`] (within 5 %). `train_count`: the training examples the study drew from.
pub fn markdown(rows: &[StudyRow], train_count: usize) -> String {
    let helpers = lines(rows);
    let with_psd = rows.iter().any(|r| r.psd.is_some());
    let mut sizes: Vec<usize> = rows.iter().map(|r| r.examples).collect();
    sizes.sort_unstable();
    sizes.dedup();
    let mut methods: Vec<StudyMethod> = Vec::new();
    for r in rows {
        if !methods.contains(&r.method) {
            methods.push(r.method);
        }
    }
    let mut s = String::new();
    for &m in &methods {
        let mut seeds: Vec<u64> =
            rows.iter().filter(|r| r.method == m).filter_map(|r| r.seed).collect();
        seeds.sort_unstable();
        seeds.dedup();
        let how = match m {
            StudyMethod::Random => format!(
                "random subsets, median over seed{} {}",
                if seeds.len() == 1 { "" } else { "s" },
                seeds.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(", ")
            ),
            StudyMethod::Selected => {
                "selected subsets (farthest-point order on the primaries-only LBS residual)".into()
            }
        };
        s.push_str(&format!("### Held-out RMSE (mm): {how}\n\n"));
        s.push_str("| training examples |");
        for &(h, f) in &helpers {
            s.push_str(&format!(" {} |", line_label(h, f)));
        }
        if with_psd {
            s.push_str(" PSD |");
        }
        s.push_str("\n|---|");
        s.push_str(&"---|".repeat(helpers.len() + usize::from(with_psd)));
        s.push('\n');
        let mut curves: Vec<Vec<Band>> =
            helpers.iter().map(|&(h, f)| bands(rows, m, h, f)).collect();
        if with_psd {
            curves.push(psd_bands(rows, m));
        }
        for n in &sizes {
            s.push_str(&format!("| {n} |"));
            for c in &curves {
                match c.iter().find(|b| b.examples == *n) {
                    Some(b) => s.push_str(&format!(" {:.2} |", b.median * 1e3)),
                    None => s.push_str(" - |"),
                }
            }
            s.push('\n');
        }
        s.push('\n');
    }
    let largest = sizes.last().copied().unwrap_or(0);
    let full = if largest == train_count {
        format!("all {train_count} training examples")
    } else {
        format!("the largest subset, {largest} of the {train_count} training examples")
    };
    s.push_str(&format!(
        "### Examples needed to come within 5 % of the full-data held-out RMSE\n\n\
         Full data: {full}. The entry is the smallest size from which the median held-out RMSE \
         stays within 5 % of the full-data figure at every larger size (- : not reached).\n\n\
         | helpers | full-data RMSE (mm) |"
    ));
    for m in &methods {
        s.push_str(&format!(" {} |", m.name()));
    }
    s.push_str("\n|---|---|");
    s.push_str(&"---|".repeat(methods.len()));
    s.push('\n');
    let needed = examples_needed(rows, 0.05);
    for &(h, f) in &helpers {
        let of_h: Vec<&Needed> =
            needed.iter().filter(|e| e.helpers == h && e.helper_transform == f).collect();
        let Some(first) = of_h.first() else { continue };
        let label = if f.is_rigid() { h.to_string() } else { format!("{h} ({})", family_name(f)) };
        s.push_str(&format!("| {label} | {:.2} |", first.full_rmse * 1e3));
        for m in &methods {
            match of_h.iter().find(|e| e.method == *m).and_then(|e| e.examples) {
                Some(n) => s.push_str(&format!(" {n} |")),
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
    let mm = rows
        .iter()
        .map(|r| r.score.rmse * 1e3)
        .chain(rows.iter().filter_map(|r| r.psd.as_ref()).map(|p| p.rmse * 1e3));
    let (ymin, ymax) =
        mm.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| (a.min(y), b.max(y)));
    let margin = (0.08 * (ymax - ymin)).max(0.05);
    ((ticks), (xmin / 1.15, xmax * 1.15), ((ymin - margin).max(0.0), ymax + margin))
}

/// Draws held-out RMSE (mm) against examples (log axis, ticks at the data's sizes: [`axes`]):
/// per (method, helper count) the median over seeds as a line (random solid, selected dashed)
/// over a min-max band ([`bands`]), one colour per helper count, with the legend beside the
/// chart, into a PNG and an SVG. `height` (m) goes into the caption.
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

/// Dash length and gap (pixels) of the `selected` lines.
const DASH: (i32, i32) = (9, 6);

/// A plain line chart as SVG, in the study plot's style (bundled font, its colours, dashed lines
/// as [`DASH`]): `series` as `(label, points, dashed)`, one colour each in order, the legend
/// beside the chart; axes span the data with a margin of 5 % of the y span. With `mark`, a grey
/// vertical line at that x. Used by the eval of clip datasets (`crate::evaluate::dynamic`).
#[allow(clippy::type_complexity)]
pub fn line_chart_svg(
    svg: &Path,
    caption: &str,
    x_desc: &str,
    y_desc: &str,
    series: &[(String, Vec<(f64, f64)>, bool)],
    mark: Option<f64>,
) -> anyhow::Result<()> {
    register_bundled_font()?;
    let pts = || series.iter().flat_map(|s| s.1.iter().copied());
    if pts().next().is_none() {
        anyhow::bail!("{}: nothing to plot", svg.display());
    }
    let (mut xlo, mut xhi, mut ylo, mut yhi) =
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for (x, y) in pts() {
        (xlo, xhi, ylo, yhi) = (xlo.min(x), xhi.max(x), ylo.min(y), yhi.max(y));
    }
    if xhi <= xlo {
        xhi = xlo + 1.0;
    }
    let margin = (0.05 * (yhi - ylo)).max(1e-6);
    let (ylo, yhi) = (ylo - margin, yhi + margin);
    let (w, h) = (960u32, 560u32);
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, (w, h)).into_drawing_area();
        let err = |e: DrawingAreaErrorKind<std::io::Error>| anyhow::anyhow!("{e:?}");
        root.fill(&WHITE).map_err(err)?;
        let (area, legend) = root.split_horizontally(w - 190);
        let mut chart = ChartBuilder::on(&area)
            .caption(caption, ("sans-serif", 22))
            .margin(16)
            .x_label_area_size(48)
            .y_label_area_size(72)
            .build_cartesian_2d(xlo..xhi, ylo..yhi)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc(y_desc)
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 17))
            .draw()
            .map_err(err)?;
        if let Some(x) = mark {
            chart
                .draw_series(LineSeries::new(
                    vec![(x, ylo), (x, yhi)],
                    RGBColor(170, 170, 170).stroke_width(1),
                ))
                .map_err(err)?;
        }
        let font = ("sans-serif", 15).into_font().color(&BLACK);
        for (n, (label, p, dashed)) in series.iter().enumerate() {
            let colour = COLOURS[n % COLOURS.len()];
            let y = 80 + 24 * n as i32;
            if *dashed {
                chart
                    .draw_series(DashedLineSeries::new(
                        p.clone(),
                        DASH.0,
                        DASH.1,
                        colour.stroke_width(2),
                    ))
                    .map_err(err)?;
                legend
                    .draw(&plotters::element::DashedPathElement::new(
                        vec![(8, y), (32, y)],
                        DASH.0,
                        DASH.1,
                        colour.stroke_width(2),
                    ))
                    .map_err(err)?;
            } else {
                chart
                    .draw_series(LineSeries::new(p.clone(), colour.stroke_width(2)))
                    .map_err(err)?;
                legend
                    .draw(&PathElement::new(vec![(8, y), (32, y)], colour.stroke_width(2)))
                    .map_err(err)?;
            }
            legend.draw(&Text::new(label.clone(), (40, y - 8), font.clone())).map_err(err)?;
        }
        root.present().map_err(err)?;
    }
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
    let (ticks, (xlo, xhi), (ylo, yhi)) = axes(rows);
    let caption = if height > 0.0 {
        format!("Held-out RMSE vs training examples (mesh height {:.2} m)", height)
    } else {
        "Held-out RMSE vs training examples".to_string()
    };
    let (width, _) = root.dim_in_pixel();
    let (area, legend) = root.split_horizontally(width.saturating_sub(170));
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
    let lines_ = lines(rows);
    let mut helpers: Vec<usize> = lines_.iter().map(|l| l.0).collect();
    helpers.dedup();
    let mut methods: Vec<StudyMethod> = rows.iter().map(|r| r.method).collect();
    methods.sort_unstable();
    methods.dedup();
    // One colour per helper count (a similarity line: the same colour, thin); PSD grey.
    let grey_psd = RGBColor(128, 128, 128);
    let colour_of =
        |h: usize| COLOURS[helpers.iter().position(|&c| c == h).unwrap_or(0) % COLOURS.len()];
    let mut curves: Vec<(RGBColor, u32, StudyMethod, Vec<Band>)> = lines_
        .iter()
        .flat_map(|&(h, f)| methods.iter().map(move |&m| (h, f, m)))
        .map(|(h, f, m)| (colour_of(h), if f.is_rigid() { 2 } else { 1 }, m, bands(rows, m, h, f)))
        .filter(|c| !c.3.is_empty())
        .collect();
    for &m in &methods {
        let b = psd_bands(rows, m);
        if !b.is_empty() {
            curves.push((grey_psd, 2, m, b));
        }
    }
    // Bands first, so that no band covers a line.
    for (colour, _, _, b) in &curves {
        if b.iter().all(|p| p.max <= p.min) {
            continue;
        }
        let mut poly: Vec<(f64, f64)> =
            b.iter().map(|p| (p.examples as f64, p.max * 1e3)).collect();
        poly.extend(b.iter().rev().map(|p| (p.examples as f64, p.min * 1e3)));
        chart
            .draw_series(std::iter::once(Polygon::new(poly, colour.mix(0.15).filled())))
            .map_err(err)?;
    }
    for &(colour, width, m, ref b) in &curves {
        let pts: Vec<(f64, f64)> = b.iter().map(|p| (p.examples as f64, p.median * 1e3)).collect();
        match m {
            StudyMethod::Random => {
                chart
                    .draw_series(LineSeries::new(pts.clone(), colour.stroke_width(width)))
                    .map_err(err)?;
                chart
                    .draw_series(pts.iter().map(|&p| Circle::new(p, 3, colour.filled())))
                    .map_err(err)?;
            }
            StudyMethod::Selected => {
                chart
                    .draw_series(DashedLineSeries::new(
                        pts.clone(),
                        DASH.0,
                        DASH.1,
                        colour.stroke_width(width),
                    ))
                    .map_err(err)?;
                chart
                    .draw_series(pts.iter().map(|&p| Circle::new(p, 4, colour.stroke_width(1))))
                    .map_err(err)?;
            }
        }
    }
    // The legend beside the chart (inside it, it would cover the flat H = 0 line at the top):
    // one colour per helper count, then the line style of each method.
    let font = ("sans-serif", 15).into_font().color(&BLACK);
    let mut entries: Vec<(RGBColor, String)> = helpers
        .iter()
        .map(|&h| {
            (colour_of(h), if h == 1 { "1 helper".to_string() } else { format!("{h} helpers") })
        })
        .collect();
    if curves.iter().any(|c| c.0 == grey_psd) {
        entries.push((grey_psd, "PSD".to_string()));
    }
    for (n, (colour, label)) in entries.iter().enumerate() {
        let y = 80 + 24 * n as i32;
        legend
            .draw(&PathElement::new(vec![(8, y), (32, y)], colour.stroke_width(2)))
            .map_err(err)?;
        legend.draw(&Text::new(label.clone(), (40, y - 8), font.clone())).map_err(err)?;
    }
    let mut y = 80 + 24 * entries.len() as i32 + 16;
    for &m in &methods {
        let grey = RGBColor(80, 80, 80);
        match m {
            StudyMethod::Random => {
                legend
                    .draw(&PathElement::new(vec![(8, y), (32, y)], grey.stroke_width(2)))
                    .map_err(err)?;
            }
            StudyMethod::Selected => {
                legend
                    .draw(&plotters::element::DashedPathElement::new(
                        vec![(8, y), (32, y)],
                        DASH.0,
                        DASH.1,
                        grey.stroke_width(2),
                    ))
                    .map_err(err)?;
            }
        }
        legend.draw(&Text::new(m.name(), (40, y - 8), font.clone())).map_err(err)?;
        y += 24;
    }
    if lines_.iter().any(|l| !l.1.is_rigid()) {
        let small = ("sans-serif", 13).into_font().color(&BLACK);
        legend.draw(&Text::new("thin: similarity", (8, y), small)).map_err(err)?;
        y += 18;
    }
    if curves.iter().any(|c| c.3.iter().any(|p| p.max > p.min)) {
        let small = ("sans-serif", 13).into_font().color(&BLACK);
        legend.draw(&Text::new("line: median over seeds", (8, y), small.clone())).map_err(err)?;
        legend.draw(&Text::new("band: min to max", (8, y + 18), small)).map_err(err)?;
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
        cell(StudyMethod::Random, Some(1), examples, helpers, rmse)
    }

    fn cell(
        method: StudyMethod,
        seed: Option<u64>,
        examples: usize,
        helpers: usize,
        rmse: f64,
    ) -> StudyRow {
        StudyRow {
            method,
            seed,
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
            psd: None,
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
                    method: StudyMethod::Random,
                    seed: Some(1),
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
                    psd: None,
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
        assert!(csv.starts_with(
            "method,seed,examples,helpers,rmse,max_error,fit_seconds,nonzero_terms,capped,\
             helper_transform,psd_rmse,psd_max_error,psd_us_per_pose,psd_runtime_bytes\n"
        ));
        assert!(csv.lines().nth(1).unwrap().starts_with("random,1,50,0,0.01,"), "{csv}");
        let md = markdown(&rows, 400);
        assert!(md.contains("| training examples | H = 0 | H = 1 | H = 2 |\n"), "{md}");
        assert!(md.contains("| 50 | 10.00 | 5.00 | 3.33 |"), "{md}");
        assert!(md.contains("Full data: all 400 training examples"), "{md}");
    }

    /// The 5 % table on a hand-made set of rows: medians over seeds, the full-data figure at
    /// the largest size, "stays within" at every larger size, "not reached".
    #[test]
    fn examples_needed_on_hand_made_rows() {
        use StudyMethod::*;
        let mut rows = Vec::new();
        // H = 0, random: medians 20, 11, 10.4, 10 (mm) at 25, 50, 100, 200; seeds spread.
        for (n, v) in [(25, 20.0), (50, 11.0), (100, 10.4), (200, 10.0)] {
            rows.push(cell(Random, Some(1), n, 0, (v - 1.0) * 1e-3));
            rows.push(cell(Random, Some(2), n, 0, v * 1e-3));
            rows.push(cell(Random, Some(3), n, 0, (v + 5.0) * 1e-3));
        }
        // H = 0, selected: within 5 % of 10 mm at 50 already, but 10.6 at 100: counts from 200.
        for (n, v) in [(25, 12.0), (50, 10.2), (100, 10.6), (200, 10.0)] {
            rows.push(cell(Selected, None, n, 0, v * 1e-3));
        }
        // H = 1: the full-data median is of 3 random rows and one selected at 200 (6, 6, 6, 8 ->
        // 6 mm): random comes within 5 % only at 200; selected dips to 6.2 at 100 but ends at
        // 8, above the bar: not reached.
        for (n, v) in [(25, 9.0), (50, 8.0), (100, 7.0), (200, 6.0)] {
            for seed in 1..=3 {
                rows.push(cell(Random, Some(seed), n, 1, if n == 200 { 6.0e-3 } else { v * 1e-3 }));
            }
        }
        for (n, v) in [(25, 9.0), (50, 7.0), (100, 6.2), (200, 8.0)] {
            rows.push(cell(Selected, None, n, 1, v * 1e-3));
        }
        let got = examples_needed(&rows, 0.05);
        let brief: Vec<(usize, StudyMethod, Option<usize>)> =
            got.iter().map(|e| (e.helpers, e.method, e.examples)).collect();
        assert_eq!(
            brief,
            vec![
                (0, Random, Some(100)),
                (0, Selected, Some(200)),
                (1, Random, Some(200)),
                (1, Selected, None),
            ]
        );
        assert!((got[0].full_rmse - 10.0e-3).abs() < 1e-12, "median of 9, 10, 15, 10");
        assert!((got[2].full_rmse - 6.0e-3).abs() < 1e-12);
        let b = bands(&rows, Random, 0, HelperTransform::Rigid);
        assert_eq!(b.len(), 4);
        assert!((b[0].median - 20e-3).abs() < 1e-12 && (b[0].min - 19e-3).abs() < 1e-12);
        assert!((b[0].max - 25e-3).abs() < 1e-12);
        let md = markdown(&rows, 6750);
        assert!(md.contains("the largest subset, 200 of the 6750 training examples"), "{md}");
        assert!(md.contains("| helpers | full-data RMSE (mm) | random | selected |"), "{md}");
        assert!(md.contains("| 0 | 10.00 | 100 | 200 |"), "{md}");
        assert!(md.contains("| 1 | 6.00 | 200 | - |"), "{md}");
        assert!(md.contains("median over seeds 1, 2, 3"), "{md}");
        // The plot draws a band (a filled polygon) and a dashed line.
        let t = tempfile::tempdir().unwrap();
        plot(&rows, &t.path().join("p.png"), &t.path().join("p.svg"), 2.0).unwrap();
        let svg = std::fs::read_to_string(t.path().join("p.svg")).unwrap();
        assert!(svg.contains("<polygon"), "a band");
        let texts: Vec<&str> = svg
            .split("</text>")
            .filter_map(|piece| piece.rsplit_once('>').map(|(_, t)| t.trim()))
            .collect();
        assert!(texts.contains(&"selected") && texts.contains(&"random"), "the methods' legend");
    }

    #[test]
    fn psd_and_similarity_lines_in_every_output() {
        use StudyMethod::*;
        let psd = |rmse: f64| PsdScore {
            rmse,
            max_error: 0.02,
            us_per_pose: 50.0,
            runtime_bytes: 9000,
            ..Default::default()
        };
        let mut rows = Vec::new();
        for (seed, k) in [(1u64, 1.0), (2, 1.2)] {
            for n in [50usize, 100] {
                for h in 0..2 {
                    for (f, scale) in
                        [(HelperTransform::Rigid, 1.0), (HelperTransform::Similarity, 0.8)]
                    {
                        rows.push(StudyRow {
                            helper_transform: f,
                            psd: Some(psd(k * 0.002 * 50.0 / n as f64)),
                            ..cell(Random, Some(seed), n, h, scale * 0.01 / (1.0 + h as f64))
                        });
                    }
                }
            }
        }
        let text = csv(&rows);
        assert!(text.starts_with(&format!("{CSV_HEADER}\n")));
        assert_eq!(text.lines().filter(|l| l.contains(",similarity,")).count(), 8);
        assert_eq!(text.lines().filter(|l| l.contains(",rigid,")).count(), 8);
        assert!(text.lines().nth(1).unwrap().ends_with(",rigid,0.002,0.02,50.0,9000"), "{text}");
        let no_psd: Vec<StudyRow> =
            rows.iter().map(|r| StudyRow { psd: None, ..r.clone() }).collect();
        assert!(csv(&no_psd).lines().nth(1).unwrap().ends_with(",rigid,,,,"));
        // PSD: one value per (seed, size), the median over seeds 2.0 and 2.4 mm at 50.
        let b = psd_bands(&rows, Random);
        assert_eq!(b.len(), 2);
        assert!((b[0].median - 2.2e-3).abs() < 1e-12 && (b[0].max - 2.4e-3).abs() < 1e-12);
        let md = markdown(&rows, 100);
        assert!(
            md.contains("| training examples | H = 0 | H = 0 (similarity) | H = 1 | H = 1 (similarity) | PSD |"),
            "{md}"
        );
        assert!(md.contains("| 50 | 10.00 | 8.00 | 5.00 | 4.00 | 2.20 |"), "{md}");
        assert!(md.contains("| 1 (similarity) | 4.00 |"), "{md}");
        let need = examples_needed(&rows, 0.05);
        assert_eq!(need.len(), 4, "2 helper counts x 2 families x 1 method");
        let t = tempfile::tempdir().unwrap();
        plot(&rows, &t.path().join("p.png"), &t.path().join("p.svg"), 2.0).unwrap();
        let svg = std::fs::read_to_string(t.path().join("p.svg")).unwrap();
        let texts: Vec<&str> = svg
            .split("</text>")
            .filter_map(|piece| piece.rsplit_once('>').map(|(_, t)| t.trim()))
            .collect();
        assert!(texts.contains(&"PSD") && texts.contains(&"thin: similarity"), "{texts:?}");
    }

    #[test]
    fn the_older_single_seed_still_reads() {
        let c: StudyConfig = toml::from_str("seed = 4").unwrap();
        assert_eq!(c.random_seeds(), vec![4]);
        c.validate().unwrap();
        let c: StudyConfig = toml::from_str("seed = 4\nseeds = [5, 6]").unwrap();
        assert_eq!(c.validate().unwrap_err().0, "study.seed");
        let c: StudyConfig = toml::from_str("methods = []").unwrap();
        assert_eq!(c.validate().unwrap_err().0, "study.methods");
        assert!(toml::from_str::<StudyConfig>("methods = [\"psd\"]").is_err());
        let d = StudyConfig::default();
        assert_eq!(d.random_seeds(), vec![1, 2, 3]);
        let json = serde_json::to_value(&d).unwrap();
        assert!(json.get("seed").is_none(), "the older key is not written at its default");
    }
}
