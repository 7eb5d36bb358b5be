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
    /// Also score the pose-space-deformation baseline (`fitter::psd`: Gaussian RBF offsets over
    /// the DOFs on top of plain LBS, chosen on the validation examples), in `eval.json` and as
    /// the study's `psd_*` columns. Default: true.
    #[serde(skip_serializing_if = "is_true")]
    pub psd: bool,
    /// `[eval.psd_fit]`: the PSD baseline's centres cap and candidate grids (`centres`,
    /// `sigmas`, `lambdas`). Default: see `fitter::psd::PsdConfig`.
    #[serde(skip_serializing_if = "is_default_psd")]
    pub psd_fit: fitter::psd::PsdConfig,
}
impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig { lbs_baseline: true, maps: true, psd: true, psd_fit: Default::default() }
    }
}
fn is_true(b: &bool) -> bool {
    *b
}
fn is_default_psd(c: &fitter::psd::PsdConfig) -> bool {
    *c == fitter::psd::PsdConfig::default()
}
impl EvalConfig {
    /// Checks the values, naming a bad one by its dotted key (`eval.psd_fit.lambdas`).
    pub fn validate(&self) -> Result<(), fitter::FitError> {
        self.psd_fit.validate_at("eval.psd_fit")
    }
}

/// `[export]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExportConfig {
    /// Write `export/rig.glb` (glTF 2.0 binary). Default: true.
    pub gltf: bool,
    /// Write `export/rig.mel` (the whole Maya rig: mesh, joints, skinCluster, exact helper
    /// expressions). Default: true.
    pub maya: bool,
    /// Write `export/rig.py` (the Blender rig: armature, skinned mesh, a driver on every helper
    /// channel). Default: true.
    pub blender: bool,
    /// Write `export/rig.controllers.json` (the controllers' JSON sidecar). Default: true.
    pub sidecar: bool,
    /// glTF settings (`clip_frames`, `fps`). Default: see the type.
    pub glb: rig::io::gltf::export::GltfExportConfig,
    /// Maya settings (`centimetres_per_unit`, `digits`). Default: see the type.
    pub mel: rig::io::maya::MayaConfig,
    /// Blender settings (`name`, `digits`). Default: see the type.
    pub py: rig::io::blender::BlenderConfig,
}
impl Default for ExportConfig {
    fn default() -> Self {
        ExportConfig {
            gltf: true,
            maya: true,
            blender: true,
            sidecar: true,
            glb: Default::default(),
            mel: Default::default(),
            py: Default::default(),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Stage adapters.

/// `cfg` with `keep_skin`, if relative, resolved against `base` (the manifest's folder).
pub fn resolve_fitter(cfg: &FitterConfig, base: &Path) -> FitterConfig {
    let mut cfg = cfg.clone();
    if let Some(p) = &cfg.keep_skin {
        cfg.keep_skin = Some(base.join(p).to_string_lossy().into_owned());
    }
    cfg
}

/// Files outside the run folder that the generator reads (relative paths resolved against
/// `base`, the manifest's folder).
pub fn generator_inputs(_cfg: &GeneratorConfig, _base: &Path) -> Vec<PathBuf> {
    Vec::new()
}

/// `generate`: solves every pose of `[generator]` and writes the dataset folder; an interrupted
/// stage resumes from its finished chunks (see [`crate::engine`]).
pub fn generate(cfg: &GeneratorConfig, _base: &Path, out: &Path) -> anyhow::Result<StageOutput> {
    let start = std::time::Instant::now();
    let total = generator::generate::estimated_pose_count(cfg, None) as u64;
    let bar = super::progress::bar(total, "generate", "poses");
    let req = crate::engine::GenerateRequest {
        config: cfg,
        lhs_poses: None,
        out,
        mesh_source: "built-in DragonLeg ([generator])".into(),
        shard: None,
        force: false,
    };
    let progress = |n: u64| bar.inc(n);
    let (_, generated) =
        crate::engine::generate(&req, || Ok(generator::generate::prepare(cfg)?), &progress)?;
    bar.finish_and_clear();
    let crate::engine::Generated::Dataset(ds, _) = generated else {
        anyhow::bail!("the generate stage made no dataset");
    };
    let mut figures = crate::engine::summary_figures(&ds);
    figures["generate_seconds"] = serde_json::json!(start.elapsed().as_secs_f64());
    Ok(StageOutput { figures, volatile: vec![] })
}

/// Fits the train examples of `ds` (or those of `examples`) that `cfg.examples` lets through
/// (by default not the ones the generator marked not converged or with inverted elements),
/// then, with `[fitter.examples] select = N`, the `N` of them its `method` chooses
/// ([`fitter::select::choose_examples`]). With `verbose`: a line with the selection, and on a terminal a bar over the insertion stages
/// (the initial weight solve, then one stage per helper) with the training RMSE in mm.
pub fn fit_dataset(
    ds: &rig::Dataset,
    examples: Option<Vec<usize>>,
    cfg: &FitterConfig,
    verbose: bool,
) -> anyhow::Result<(fitter::HelperFit, fitter::Selection)> {
    fit_dataset_keep(ds, examples, cfg, verbose).map(|(fit, selection, _)| (fit, selection))
}

/// Reads the artist's skin of `path` (a skinned glTF) and maps it onto `ds`'s bind mesh and
/// skeleton ([`fitter::map_artist_skin`]); errors name the file.
pub fn read_artist_skin(path: &Path, ds: &rig::Dataset) -> anyhow::Result<fitter::ArtistSkin> {
    let source = rig::io::gltf::read_skinned(path)
        .with_context(|| format!("--keep-skin / fitter.keep_skin {}", path.display()))?;
    fitter::map_artist_skin(&source, &ds.bind, &ds.skeleton)
        .with_context(|| format!("{}: cannot keep its skin", path.display()))
}

/// `report.json`'s `keep_skin`: `file` (as given), `vertex_mapping` (`order` or `position`),
/// `joints` (the artist's weighted joints), the fitter's [`fitter::KeepSkinReport`]
/// (`vertices`, `vertices_touched`, `vertices_without_room`, `influences`, `max_helper_share`,
/// `artist_rmse`, `artist_max_error`: the artist's skin alone on the training examples) and
/// `artist_rmse_test` (the artist's skin alone on the dataset's test examples; absent
/// without any).
pub fn keep_skin_json(
    file: &str,
    artist: &fitter::ArtistSkin,
    report: &fitter::KeepSkinReport,
    ds: &rig::Dataset,
) -> anyhow::Result<serde_json::Value> {
    let mut v = serde_json::json!({
        "file": file,
        "vertex_mapping": artist.mapping,
        "joints": artist.joints,
    });
    if let (Some(m), serde_json::Value::Object(r)) =
        (v.as_object_mut(), serde_json::to_value(report)?)
    {
        m.extend(r);
    }
    if !ds.with_role(rig::Role::Test).is_empty() {
        let alone = rig::Rig {
            skeleton: ds.skeleton.clone(),
            bind: ds.bind.clone(),
            helpers: Vec::new(),
            weights: artist.weights.clone(),
            controllers: Vec::new(),
            dynamics: Vec::new(),
        };
        let ev = fitter::eval::evaluate(&alone, ds, None)?;
        v["artist_rmse_test"] = serde_json::json!(ev.rig.rmse);
    }
    Ok(v)
}

/// [`fit_dataset`], and with `cfg.keep_skin` the artist's skin kept
/// ([`fitter::fit_helpers_keep_skin`]; the file is read and checked before the fit):
/// also returns `report.json`'s `keep_skin` ([`keep_skin_json`]).
pub fn fit_dataset_keep(
    ds: &rig::Dataset,
    examples: Option<Vec<usize>>,
    cfg: &FitterConfig,
    verbose: bool,
) -> anyhow::Result<(fitter::HelperFit, fitter::Selection, Option<serde_json::Value>)> {
    let artist = match &cfg.keep_skin {
        Some(p) => Some((p.as_str(), read_artist_skin(Path::new(p), ds)?)),
        None => None,
    };
    let selection = fitter::select::choose_examples(
        ds,
        rig::Role::Train,
        examples.as_deref(),
        &cfg.examples,
        &cfg.weights,
    )?;
    if verbose {
        crate::output::note(format!("      fit: {}", selection.summary()));
    }
    let data = fitter::FitData::with_examples(ds, selection.examples.clone())?;
    let bar = if verbose {
        crate::output::bar(cfg.helpers as u64 + 1, "fit", "stages")
    } else {
        indicatif::ProgressBar::hidden()
    };
    let mut progress = |it: &fitter::IterationReport| {
        bar.set_position((it.helpers as u64 + 1).min(cfg.helpers as u64 + 1));
        bar.set_message(format!(
            "({} helpers, iteration {}, training RMSE {})",
            it.helpers,
            it.iteration,
            crate::output::mm(it.rmse)
        ));
    };
    // `insertion_choice = "validation"` judges the candidates on the dataset's validation
    // examples, the ones the controller stage chooses its lambda on.
    let judged = cfg.insertion_candidates > 1 && !cfg.insertion_choice.is_train();
    let val_examples = if judged { ds.with_role(rig::Role::Validation) } else { Vec::new() };
    let val = fitter::FitData::with_examples(ds, val_examples)?;
    let validation = judged.then_some(fitter::ValidationSet { data: &val, poses: &ds.poses });
    let fit = fitter::fit_helpers_validated(
        &data,
        validation,
        cfg,
        artist.as_ref().map(|(_, a)| &a.weights),
        &mut progress,
    );
    bar.finish_and_clear();
    let (fit, keep) = fit?;
    let keep = match (&artist, keep) {
        (Some((file, a)), Some(r)) => {
            if verbose {
                crate::output::note(format!(
                    "      fit: kept the artist's skin of {file} (vertices by {}): helpers weight \
                     {} of {} vertices ({} have no room under K = {}); the artist's skin alone: \
                     training RMSE {}",
                    if a.mapping == fitter::VertexMapping::Order { "order" } else { "position" },
                    r.vertices_touched,
                    r.vertices,
                    r.vertices_without_room,
                    r.influences,
                    crate::output::mm(r.artist_rmse)
                ));
            }
            Some(keep_skin_json(file, a, &r, ds)?)
        }
        _ => None,
    };
    // A progress-level warning: --quiet leaves standard error empty (report.json `stages` and
    // run.json `capped` record it either way); the study's many fits pass verbose = false.
    if verbose {
        if let Some(w) = fit.report.capped_warning("[fitter] iterations, fit --iterations") {
            crate::output::note(w);
        }
    }
    Ok((fit, selection, keep))
}

/// The fit report as `report.json` holds it: the fitter's report plus `selection`.
pub fn report_json(
    report: &fitter::FitReport,
    selection: &fitter::Selection,
) -> anyhow::Result<serde_json::Value> {
    let mut v = serde_json::to_value(report)?;
    v["selection"] = serde_json::json!({
        "considered": selection.considered,
        "skipped_not_converged": selection.skipped_not_converged,
        "skipped_inverted": selection.skipped_inverted,
        "kept_not_converged": selection.kept_not_converged,
        "kept_inverted": selection.kept_inverted,
    });
    if let Some(m) = selection.selected_by {
        v["selection"]["selected"] = serde_json::json!(selection.examples.len());
        v["selection"]["selected_from"] = serde_json::json!(selection.selected_from);
        v["selection"]["selected_by"] = serde_json::json!(m.name());
    }
    Ok(v)
}

/// Fits `ds` with `cfg` (see [`fit_dataset`]) and writes the fit folder into `dir`
/// ([`rig::io::fit_dir`]): what `helperbones fit` and the `fit` stage both do.
pub fn fit_to_dir(
    cfg: &FitterConfig,
    ds: &rig::Dataset,
    dir: &Path,
    verbose: bool,
) -> anyhow::Result<(fitter::HelperFit, fitter::Selection)> {
    let (fit, selection, keep) = fit_dataset_keep(ds, None, cfg, verbose)?;
    let record = rig::io::fit_dir::FitRecord::new(
        &fit.rig,
        fit.examples.clone(),
        fit.helper_transforms.clone(),
    )
    .with_scales(fit.helper_scales.clone());
    let mut report = report_json(&fit.report, &selection)?;
    if let Some(k) = keep {
        report["keep_skin"] = k;
    }
    rig::io::fit_dir::write_fit_dir(dir, &fit.rig, &record, &report)?;
    Ok((fit, selection))
}

/// `fit`: reads the dataset, writes the fit folder (`rig.json` without controllers, `fit.json`,
/// `report.json`).
pub fn fit(cfg: &FitterConfig, dataset: &Path, out: &Path) -> anyhow::Result<StageOutput> {
    let ds = read_dataset(dataset)?;
    let (fit, selection) = fit_to_dir(cfg, &ds, out, true)?;
    let r = &fit.report;
    Ok(StageOutput {
        figures: serde_json::json!({
            "helpers": r.helpers, "bones": r.bones, "influences": r.influences, "examples": r.examples,
            "vertices": r.vertices, "iterations": r.iterations, "rmse_train": r.rmse, "max_error_train": r.max_error,
            "height": r.height, "fit_seconds": r.seconds,
            "capped": r.capped_final_stage().is_some(),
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

/// Reads a fit folder ([`rig::io::fit_dir`]) back into a [`fitter::HelperFit`].
pub fn read_fit(dir: &Path) -> anyhow::Result<fitter::HelperFit> {
    let (rig, record, mut report) = rig::io::fit_dir::read_fit_dir(dir)?;
    if let Some(m) = report.as_object_mut() {
        m.remove("selection");
        m.remove("keep_skin");
    }
    let report: fitter::FitReport = serde_json::from_value(report).with_context(|| {
        let p = dir.join(rig::io::fit_dir::REPORT_FILE);
        format!("{}: not the report of a helper fit", p.display())
    })?;
    Ok(fitter::HelperFit {
        rig,
        helper_transforms: record.helper_transforms,
        helper_scales: record.helper_scales,
        examples: record.examples,
        report,
    })
}

/// The controller stage's result: the static report and, with `[controller.dynamic] enabled`,
/// the dynamic controller's ([`super::dynamic::DynamicReport`]).
#[derive(Clone, Debug)]
pub struct ControllerOutcome {
    pub report: fitter::controller::ControllerReport,
    pub dynamic: Option<super::dynamic::DynamicReport>,
}

/// Builds the controllers of `fit` on `ds` (read from `dataset`, which errors name) and, with
/// `cfg.dynamic.enabled`, the dynamic controller ([`super::dynamic::add_dynamics`]); writes
/// `rig.json` (with controllers) and `controller.json` (the report, timing zeroed, with
/// `dynamic` when enabled; then also `dynamic_ranks.json`, the model at every rank) into `dir`: what `helperbones controller` and the `controller` stage
/// both do. Returns the reports with their timing.
pub fn controller_to_dir(
    cfg: &ControllerConfig,
    ds: &rig::Dataset,
    dataset: &Path,
    fit: &fitter::HelperFit,
    dir: &Path,
) -> anyhow::Result<ControllerOutcome> {
    if cfg.dynamic.enabled {
        // Before the static controllers: a refusal should not cost their fit.
        super::dynamic::require_clips(ds, dataset)?;
    }
    let spinner = crate::output::spinner(
        "controller",
        &format!("sparse quadratic controllers of {} helpers (LASSO)", fit.rig.helpers.len()),
    );
    let built = fitter::controller::build_controllers(ds, fit, cfg);
    spinner.finish_and_clear();
    let (mut rig, report) = built?;
    let dynamic = if cfg.dynamic.enabled {
        let spinner = crate::output::spinner(
            "controller",
            "dynamic controller (Markov parameters, ERA, rank on validation clips)",
        );
        let d = super::dynamic::add_dynamics(&cfg.dynamic, ds, fit, &mut rig, dataset);
        spinner.finish_and_clear();
        let (report, ranks) = d?;
        write_json(&dir.join(super::dynamic::RANKS_FILE), &ranks)?;
        Some(report)
    } else {
        None
    };
    rig::io::rig_file::write_rig(&dir.join(RIG_FILE), &rig)?;
    let mut zeroed = report.clone();
    zeroed.seconds = 0.0;
    // The static report's own field order (a static run's controller.json keeps its bytes).
    #[derive(Serialize)]
    struct WithDynamic<'a> {
        #[serde(flatten)]
        report: &'a fitter::controller::ControllerReport,
        #[serde(skip_serializing_if = "Option::is_none")]
        dynamic: Option<&'a super::dynamic::DynamicReport>,
    }
    write_json(
        &dir.join("controller.json"),
        &WithDynamic { report: &zeroed, dynamic: dynamic.as_ref() },
    )?;
    Ok(ControllerOutcome { report, dynamic })
}

/// The controller settings for the fit folder `fit_dir`: `cfg`, except that a fit that kept
/// the artist's skin (`report.json` has `keep_skin`) turns the weight refit off (with a note),
/// so that the primaries' weights stay the artist's.
pub fn controller_config_for_fit(
    cfg: &ControllerConfig,
    fit_dir: &Path,
) -> anyhow::Result<ControllerConfig> {
    let p = fit_dir.join(rig::io::fit_dir::REPORT_FILE);
    let bytes = rig::io::input::read_input(&p)?;
    let report: serde_json::Value =
        serde_json::from_slice(&bytes).with_context(|| format!("{}: not JSON", p.display()))?;
    let mut cfg = cfg.clone();
    if let Some(k) = report.get("keep_skin") {
        if cfg.refit_weights {
            cfg.refit_weights = false;
            crate::output::note(format!(
                "controller: the fit kept the artist's skin of {}: no weight refit",
                k.get("file").and_then(|f| f.as_str()).unwrap_or("?")
            ));
        }
    }
    Ok(cfg)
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
    let cfg = &controller_config_for_fit(cfg, fit_dir)?;
    let outcome = controller_to_dir(cfg, &ds, dataset, &fit, out)?;
    let report = &outcome.report;
    let nonzero: usize = report.helpers.iter().map(|h| h.nonzeros.iter().sum::<usize>()).sum();
    let mut figures = serde_json::json!({
            "nonzero_terms": nonzero, "features": report.features,
            "nonzero_per_helper": report.helpers.iter().map(|h| h.nonzeros).collect::<Vec<_>>(),
            "selection_role": report.selection_role, "selection_rmse": report.selection_rmse,
            "train_rmse": report.train_rmse, "train_rmse_free_helpers": report.train_rmse_free_helpers,
            "controller_seconds": report.seconds,
    });
    if let Some(d) = &outcome.dynamic {
        figures["dynamic_rank"] = serde_json::json!(d.rank);
        figures["dynamic_spectral_radius"] = serde_json::json!(d.spectral_radius);
        figures["dynamic_validation_error"] =
            serde_json::json!(d.scores.get(d.rank).map(|s| s.validation_error));
    }
    Ok(StageOutput { figures, volatile: vec![] })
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
    cfg.validate()?;
    // The controller stage's models at every rank (a clip dataset's level-of-detail curve).
    let ranks_file = rig_dir.join(super::dynamic::RANKS_FILE);
    let dynamic_ranks =
        if ranks_file.is_file() { Some(read_dynamic_ranks(&ranks_file)?) } else { None };
    let opts = crate::evaluate::EvalOptions {
        lbs_baseline: cfg.lbs_baseline,
        psd: cfg.psd,
        psd_fit: cfg.psd_fit.clone(),
        // eval.json stays the same bytes on every run; run.json's figures get the timings.
        timing_in_json: false,
        maps: cfg.maps,
        weights: weights.clone(),
        dynamic_ranks,
    };
    let spinner = crate::output::spinner("eval", "scoring the held-out test examples");
    let scored = crate::evaluate::eval_to_dir(&rig, &ds, out, &opts);
    spinner.finish_and_clear();
    let (_, record) =
        scored.with_context(|| format!("{} on {}", rig_dir.display(), dataset.display()))?;
    Ok(StageOutput { figures: serde_json::to_value(&record)?, volatile: vec![] })
}

/// Reads a controller stage's `dynamic_ranks.json` ([`super::dynamic::RANKS_FILE`]); errors
/// name the file.
pub fn read_dynamic_ranks(path: &Path) -> anyhow::Result<Vec<rig::DynamicController>> {
    let bytes = rig::io::input::read_input(path)?;
    serde_json::from_slice(&bytes)
        .with_context(|| format!("{}: not a list of dynamic controllers", path.display()))
}

/// `export`: reads the final rig, writes `rig.glb`, `rig.mel`, `rig.py` and
/// `rig.controllers.json`; for a rig with dynamic controllers on a dataset of clips also
/// `rig.test_clip.glb` ([`rig::io::clip_poses::write_baked_test_clip`]).
pub fn export(cfg: &ExportConfig, rig_dir: &Path, out: &Path) -> anyhow::Result<StageOutput> {
    let rig = rig::io::rig_file::read_rig(&rig_dir.join(RIG_FILE))?;
    let mut files = Vec::new();
    let bar = crate::output::bar(
        [cfg.gltf, cfg.maya, cfg.blender, cfg.sidecar].iter().filter(|&&b| b).count() as u64,
        "export",
        "files",
    );
    if cfg.gltf {
        bar.set_message("rig.glb");
        rig::io::gltf::export::write_glb(&out.join("rig.glb"), &rig, &cfg.glb)?;
        files.push("rig.glb");
        bar.inc(1);
    }
    if cfg.maya {
        bar.set_message("rig.mel");
        rig::io::maya::write_mel(&out.join("rig.mel"), &rig, &cfg.mel)?;
        files.push("rig.mel");
        bar.inc(1);
    }
    if cfg.blender {
        bar.set_message("rig.py");
        rig::io::blender::write_blender(&out.join("rig.py"), &rig, &cfg.py)?;
        files.push("rig.py");
        bar.inc(1);
    }
    if cfg.sidecar {
        bar.set_message("rig.controllers.json");
        rig::io::controller_json::write_sidecar(&out.join("rig.controllers.json"), &rig)?;
        files.push("rig.controllers.json");
        bar.inc(1);
    }
    // A rig with dynamic controllers: its first test clip baked by Rig::step (the dataset is
    // the controller stage's input, the run's `dataset/` beside `rig/`).
    let dataset = rig_dir.parent().unwrap_or(rig_dir).join(super::run::Stage::Generate.folder());
    files.extend(rig::io::clip_poses::write_baked_test_clip(&rig, &dataset, &cfg.glb, out)?);
    bar.finish_and_clear();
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
    /// The fit's last stage stopped at its iteration cap (see `fitter::FitReport::stages`).
    #[serde(default)]
    pub capped: bool,
}

/// Held-out scores of the PSD baseline on one training subset (for the study).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PsdScore {
    pub rmse: f64,
    pub max_error: f64,
    /// Median microseconds per test pose (single-threaded; depends on the machine's load).
    pub us_per_pose: f64,
    /// Bytes of runtime data (`fitter::psd::PsdModel::runtime_bytes`).
    pub runtime_bytes: usize,
    pub sigma: f64,
    pub lambda: f64,
    pub centres: usize,
}

/// The study's PSD cell: primaries-only LBS weights fitted (`weights`, exactly as the eval's
/// LBS baseline) on the training subset `train` of `ds`, the PSD baseline fitted on the same
/// subset with `cfg` (sigma and lambda chosen on the validation examples), scored on every test
/// example.
pub fn psd_score(
    ds: &rig::Dataset,
    train: &[usize],
    cfg: &fitter::psd::PsdConfig,
    weights: &fitter::WeightConfig,
) -> anyhow::Result<PsdScore> {
    let data = fitter::FitData::with_examples(ds, train.to_vec())?;
    if data.example_count() == 0 {
        anyhow::bail!("PSD baseline: no training examples");
    }
    let jn = ds.skeleton.joint_count();
    let sol = fitter::weights::solve_weights(&data, &data.primary, jn, weights, None)?;
    let validation = ds.with_role(rig::Role::Validation);
    let test = ds.with_role(rig::Role::Test);
    let model = fitter::psd::fit_psd(ds, &sol.weights, train, &validation, cfg)?;
    let errs = fitter::psd::vertex_errors(&model, ds, &test)?;
    let stats = fitter::eval::ErrorStats::from_errors(&errs);
    Ok(PsdScore {
        rmse: stats.rmse,
        max_error: stats.max_error,
        us_per_pose: crate::evaluate::psd_us_per_pose(&model, ds, &test)?,
        runtime_bytes: model.runtime_bytes(),
        sigma: model.sigma,
        lambda: model.lambda,
        centres: model.centre_count(),
    })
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
    let capped = fit.report.capped_final_stage().is_some();
    let (rig, nonzero) = if helpers == 0 {
        (fit.rig, 0)
    } else {
        let (rig, report) = fitter::controller::build_controllers(ds, &fit, controller_cfg)?;
        let log_scale = |h: &fitter::controller::HelperControllerReport| {
            h.log_scale.as_ref().map_or(0, |l| l.nonzeros)
        };
        (rig, report.helpers.iter().map(|h| h.nonzeros.iter().sum::<usize>() + log_scale(h)).sum())
    };
    let fit_seconds = start.elapsed().as_secs_f64();
    let ev = fitter::eval::evaluate(&rig, ds, None)?;
    Ok(Score {
        rmse: ev.rig.rmse,
        max_error: ev.rig.max_error,
        fit_seconds,
        nonzero_terms: nonzero,
        capped,
    })
}
