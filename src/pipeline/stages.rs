//! One small adapter per stage over the stage crates' library APIs. Each adapter reads its inputs
//! from the upstream stages' folders, writes its files into the empty folder it is given, and
//! returns its headline figures; it writes nothing that depends on time or thread count (timings
//! go into the figures, which `run.json` records).
//!
//! The config types are the stage crates' own where they exist, so that the manifest and the
//! subcommands share one definition.
use super::cache::StageOutput;
use anyhow::Context;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// File name of the rig inside the fit and controller folders.
pub const RIG_FILE: &str = "rig.json";

// ---------------------------------------------------------------------------------------------
// Configs: the stage crates' own where they exist.

/// `[controller]`: the controller stage's own config.
pub use fitter::controller::ControllerConfig;
/// `[fitter]`: the fitter's own config.
pub use fitter::FitConfig as FitterConfig;
/// `[generator]`: the generator's own config (asset, sampling, meshing, solver).
pub use generator::config::GeneratorConfig;

/// `[eval]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalConfig {
    /// Also score plain LBS on the primaries alone (H = 0, weights fitted with `[fitter.weights]`)
    /// for the side-by-side figure. Default: true.
    pub lbs_baseline: bool,
    /// Write the per-vertex error maps (EXR in the VAT layout, PNG heatmap). Default: true.
    pub maps: bool,
}
impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig { lbs_baseline: true, maps: true }
    }
}

/// `[export]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExportConfig {
    /// Write `export/rig.glb` (glTF 2.0 binary). Default: true.
    pub gltf: bool,
    /// Write `export/rig.mel` (Maya expressions). Default: true.
    pub maya: bool,
    /// Write `export/rig.controllers.json` (the controllers' JSON sidecar). Default: true.
    pub sidecar: bool,
    /// glTF settings (`clip_frames`, `fps`). Default: see the type.
    pub glb: rig::io::gltf::export::GltfExportConfig,
    /// Maya settings (`centimetres_per_unit`, `digits`). Default: see the type.
    pub mel: rig::io::maya::MayaConfig,
}
impl Default for ExportConfig {
    fn default() -> Self {
        ExportConfig {
            gltf: true,
            maya: true,
            sidecar: true,
            glb: Default::default(),
            mel: Default::default(),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Stage adapters.

/// Files outside the run folder that the generator reads (relative paths resolved against
/// `base`, the manifest's folder).
pub fn generator_inputs(_cfg: &GeneratorConfig, _base: &Path) -> Vec<PathBuf> {
    Vec::new()
}

/// `generate`: solves every pose of `[generator]` and writes the dataset folder; an interrupted
/// stage resumes from its finished chunks (see `cmd::generate`).
pub fn generate(cfg: &GeneratorConfig, _base: &Path, out: &Path) -> anyhow::Result<StageOutput> {
    let done = std::sync::atomic::AtomicU64::new(0);
    let start = std::time::Instant::now();
    let last = std::sync::Mutex::new(0u64);
    let progress = |n: u64| {
        let d = done.fetch_add(n, std::sync::atomic::Ordering::Relaxed) + n;
        let mut l = last.lock().unwrap_or_else(|e| e.into_inner());
        let t = start.elapsed().as_secs();
        if t >= *l + 10 {
            *l = t;
            eprintln!("      generate: {d} poses solved, {t} s");
        }
    };
    // Resumable: finished chunks wait in `OUT.partial/` beside the stage folder until it is done.
    let prep = generator::generate::prepare(cfg)?;
    let (ds, _) = crate::cmd::generate::generate_dataset(
        &prep,
        cfg,
        None,
        out,
        "built-in DragonLeg ([generator])",
        &progress,
    )?;
    let (train, validation, test) = ds.role_counts();
    let not_converged = ds.status.iter().filter(|s| !s.converged).count();
    let inverted: u64 = ds.status.iter().map(|s| s.inverted as u64).sum();
    let max_residual = ds.status.iter().map(|s| s.residual).fold(0.0, f64::max);
    let iterations: u64 = ds.status.iter().map(|s| s.iterations as u64).sum();
    Ok(StageOutput {
        figures: serde_json::json!({
            "examples": ds.example_count(), "train": train, "validation": validation, "test": test,
            "vertices": ds.vertex_count(), "triangles": ds.bind.triangle_count(), "dofs": ds.dof_count(),
            "height": ds.bind.height(), "not_converged": not_converged, "inverted_elements": inverted,
            "max_residual": max_residual, "mean_iterations": iterations as f64 / ds.example_count().max(1) as f64,
            "generate_seconds": start.elapsed().as_secs_f64(),
        }),
        volatile: vec![],
    })
}

/// What the fit stage hands to the controller stage besides the rig (`fit/fit.json`): the fit
/// examples and their helper transforms, and the report with its timings zeroed (the real one,
/// with timings, is `fit/report.json`).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitState {
    /// Fit examples (dataset indices), shape `(K,)`.
    pub examples: Vec<usize>,
    /// Helper rest-to-pose transforms `S'_hk`, shape `(K, H)`.
    pub helper_transforms: Vec<nalgebra::Isometry3<f64>>,
    /// The fit's report, timings zeroed.
    pub report: fitter::FitReport,
}

/// Fits the train examples of `ds` (or those of `examples`) that `cfg.examples` lets through
/// (by default not the ones the generator marked not converged or with inverted elements);
/// prints one line per helper inserted.
pub fn fit_dataset(
    ds: &rig::Dataset,
    examples: Option<Vec<usize>>,
    cfg: &FitterConfig,
    verbose: bool,
) -> anyhow::Result<(fitter::HelperFit, fitter::Selection)> {
    let selection =
        fitter::select_examples(ds, rig::Role::Train, examples.as_deref(), &cfg.examples);
    if verbose {
        eprintln!("      fit: {}", selection.summary());
    }
    let data = fitter::FitData::with_examples(ds, selection.examples.clone())?;
    let mut progress = |it: &fitter::IterationReport| {
        if verbose && it.stage != "update" {
            eprintln!(
                "      fit: iteration {:>3}, {} helpers ({}): training RMSE {:.4e} m, {:.1} s",
                it.iteration, it.helpers, it.stage, it.rmse, it.seconds
            );
        }
    };
    Ok((fitter::fit_helpers(&data, cfg, &mut progress)?, selection))
}

/// `fit`: reads the dataset, writes `rig.json` (no controllers), `fit.json` and `report.json`.
pub fn fit(cfg: &FitterConfig, dataset: &Path, out: &Path) -> anyhow::Result<StageOutput> {
    let ds = read_dataset(dataset)?;
    let (fit, selection) = fit_dataset(&ds, None, cfg, true)?;
    rig::io::rig_file::write_rig(&out.join(RIG_FILE), &fit.rig)?;
    write_json(&out.join("report.json"), &fit.report)?;
    let mut report = fit.report.clone();
    report.seconds = 0.0;
    for h in &mut report.history {
        h.seconds = 0.0;
    }
    let state = FitState {
        examples: fit.examples.clone(),
        helper_transforms: fit.helper_transforms.clone(),
        report,
    };
    write_json(&out.join("fit.json"), &state)?;
    let r = &fit.report;
    Ok(StageOutput {
        figures: serde_json::json!({
            "helpers": r.helpers, "bones": r.bones, "influences": r.influences, "examples": r.examples,
            "vertices": r.vertices, "iterations": r.iterations, "rmse_train": r.rmse, "max_error_train": r.max_error,
            "height": r.height, "fit_seconds": r.seconds,
            "examples_considered": selection.considered,
            "skipped_not_converged": selection.skipped_not_converged,
            "skipped_inverted": selection.skipped_inverted,
            "kept_not_converged": selection.kept_not_converged,
            "kept_inverted": selection.kept_inverted,
        }),
        volatile: vec!["report.json".into()],
    })
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> anyhow::Result<()> {
    let mut text = serde_json::to_string_pretty(value)?;
    text.push('\n');
    rig::io::atomic::write_atomic(path, text.as_bytes())?;
    Ok(())
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
    serde_json::from_slice(&bytes)
        .with_context(|| format!("{}: not what the fit stage writes", path.display()))
}

/// Reads what the fit stage wrote in `dir` back into a [`fitter::HelperFit`].
pub fn read_fit(dir: &Path) -> anyhow::Result<fitter::HelperFit> {
    let rig = rig::io::rig_file::read_rig(&dir.join(RIG_FILE))?;
    let state: FitState = read_json(&dir.join("fit.json"))?;
    Ok(fitter::HelperFit {
        rig,
        helper_transforms: state.helper_transforms,
        examples: state.examples,
        report: state.report,
    })
}

/// `controller`: reads the dataset and the fit, writes `rig.json` with controllers and
/// `controller.json` (its report, timing zeroed).
pub fn controller(
    cfg: &ControllerConfig,
    dataset: &Path,
    fit_dir: &Path,
    out: &Path,
) -> anyhow::Result<StageOutput> {
    let ds = read_dataset(dataset)?;
    let fit = read_fit(fit_dir)?;
    let (rig, mut report) = fitter::controller::build_controllers(&ds, &fit, cfg)?;
    rig::io::rig_file::write_rig(&out.join(RIG_FILE), &rig)?;
    let seconds = report.seconds;
    report.seconds = 0.0;
    write_json(&out.join("controller.json"), &report)?;
    let nonzero: usize = report.helpers.iter().map(|h| h.nonzeros.iter().sum::<usize>()).sum();
    Ok(StageOutput {
        figures: serde_json::json!({
            "nonzero_terms": nonzero, "features": report.features,
            "nonzero_per_helper": report.helpers.iter().map(|h| h.nonzeros).collect::<Vec<_>>(),
            "selection_role": report.selection_role, "selection_rmse": report.selection_rmse,
            "train_rmse": report.train_rmse, "train_rmse_free_helpers": report.train_rmse_free_helpers,
            "controller_seconds": seconds,
        }),
        volatile: vec![],
    })
}

/// `eval`: reads the dataset and the final rig, writes `eval.json`, `errors.exr`, `errors.png`
/// (through `helperbones eval`'s own writer). The LBS baseline's weights use `weights`
/// (`[fitter.weights]`).
pub fn eval(
    cfg: &EvalConfig,
    weights: &fitter::WeightConfig,
    dataset: &Path,
    rig_dir: &Path,
    out: &Path,
) -> anyhow::Result<StageOutput> {
    let ds = read_dataset(dataset)?;
    let rig = rig::io::rig_file::read_rig(&rig_dir.join(RIG_FILE))?;
    let opts = crate::cmd::eval::EvalOptions {
        lbs_baseline: cfg.lbs_baseline,
        maps: cfg.maps,
        weights: weights.clone(),
    };
    let (_, summary) = crate::cmd::eval::eval_to_dir(&rig, &ds, out, &opts)?;
    Ok(StageOutput { figures: serde_json::to_value(&summary)?, volatile: vec![] })
}

/// `export`: reads the final rig, writes `rig.glb`, `rig.mel` and `rig.controllers.json`.
pub fn export(cfg: &ExportConfig, rig_dir: &Path, out: &Path) -> anyhow::Result<StageOutput> {
    let rig = rig::io::rig_file::read_rig(&rig_dir.join(RIG_FILE))?;
    let mut files = Vec::new();
    if cfg.gltf {
        rig::io::gltf::export::write_glb(&out.join("rig.glb"), &rig, &cfg.glb)?;
        files.push("rig.glb");
    }
    if cfg.maya {
        rig::io::maya::write_mel(&out.join("rig.mel"), &rig, &cfg.mel)?;
        files.push("rig.mel");
    }
    if cfg.sidecar {
        rig::io::controller_json::write_sidecar(&out.join("rig.controllers.json"), &rig)?;
        files.push("rig.controllers.json");
    }
    Ok(StageOutput { figures: serde_json::json!({ "files": files }), volatile: vec![] })
}

/// Reads a dataset folder.
pub fn read_dataset(dir: &Path) -> anyhow::Result<rig::Dataset> {
    Ok(rig::io::dataset_dir::read_dataset(dir)?)
}

/// Held-out scores of one rig (for the study).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Score {
    pub rmse: f64,
    pub max_error: f64,
    pub fit_seconds: f64,
    pub nonzero_terms: usize,
}

/// The study's cell: fit `helpers` helpers on the train examples `train` of `ds`, build the
/// controllers (lambda chosen on the validation examples) and score the rig on every test
/// example.
pub fn fit_and_score(
    ds: &rig::Dataset,
    train: &[usize],
    helpers: usize,
    fitter_cfg: &FitterConfig,
    controller_cfg: &ControllerConfig,
) -> anyhow::Result<Score> {
    let start = std::time::Instant::now();
    let cfg = FitterConfig { helpers, ..fitter_cfg.clone() };
    let (fit, _) = fit_dataset(ds, Some(train.to_vec()), &cfg, false)?;
    let (rig, nonzero) = if helpers == 0 {
        (fit.rig, 0)
    } else {
        let (rig, report) = fitter::controller::build_controllers(ds, &fit, controller_cfg)?;
        (rig, report.helpers.iter().map(|h| h.nonzeros.iter().sum::<usize>()).sum())
    };
    let fit_seconds = start.elapsed().as_secs_f64();
    let ev = fitter::eval::evaluate(&rig, ds, None)?;
    Ok(Score {
        rmse: ev.rig.rmse,
        max_error: ev.rig.max_error,
        fit_seconds,
        nonzero_terms: nonzero,
    })
}
