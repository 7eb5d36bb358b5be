//! `helperbones controller DATASET --fit FIT_DIR --out DIR`: the helper bone controllers of a
//! `helperbones fit` result, as the pipeline's `controller` stage builds them.
//!
//! Reads the dataset and the fit folder `FIT_DIR` ([`rig::io::fit_dir`]: what `fit` writes, and
//! a run's `fit/`), regresses each helper's transform from the DOFs with the sparse quadratic
//! (LASSO, lambda chosen on the dataset's validation examples), refits the weights against the
//! predicted helpers, and writes `rig.json` (with controllers: what `eval` and `export` take) and
//! `controller.json` (the report) into `DIR` through a staged folder, so a failure leaves no
//! output behind.
use anyhow::{bail, Context};
use fitter::controller::ControllerConfig;
use helperbones::pipeline::stages::controller_to_dir;
use rig::io::staged::StagedDir;
use std::path::PathBuf;

/// Arguments of `helperbones controller`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The dataset the fit was made from.
    pub dataset: PathBuf,
    /// The output folder of `helperbones fit` (helper mode), or a run's `fit/` folder.
    #[arg(long)]
    pub fit: PathBuf,
    /// Output folder: `rig.json` (with controllers) and `controller.json`. An earlier output of
    /// `controller` there is replaced; a folder holding files this program did not write is
    /// refused.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace earlier outputs even if they were edited since they were written.
    #[arg(long)]
    pub force: bool,
    /// Controller settings as TOML (the keys of pipeline.toml's `[controller]` table, without
    /// the header); the defaults without it. Unless it has a `[weights]` table, the weight
    /// refit keeps the fit's influences per vertex.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Add the products theta_a * theta_b to the terms 1, theta_d, theta_d^2.
    #[arg(long)]
    pub cross_terms: bool,
    /// Worker threads: absent or 0 = all cores; more than the machine has is clamped. The
    /// result does not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    helperbones::threads::in_pool(args.threads, || run_in_pool(&args))
}

fn run_in_pool(args: &Args) -> anyhow::Result<()> {
    let staged = StagedDir::new(&args.out, Some("controller"), args.force)?;
    // Whether the settings say how to refit the weights (`[weights]`); if not, the refit keeps
    // the fit's influence count (a `fit --influences 8` rig stays an 8-influence rig).
    let mut weights_given = false;
    let mut cfg: ControllerConfig = match &args.config {
        Some(p) => {
            let text = rig::io::input::read_input_text(p)?;
            let table: toml::Table = toml::from_str(&text).map_err(|e| {
                anyhow::anyhow!(crate::cmd::generate::toml_error_line(p, &text, &e))
            })?;
            weights_given = table.contains_key("weights");
            toml::from_str(&text)
                .map_err(|e| anyhow::anyhow!(crate::cmd::generate::toml_error_line(p, &text, &e)))?
        }
        None => ControllerConfig::default(),
    };
    if args.cross_terms {
        cfg.cross_terms = true;
    }
    cfg.validate().with_context(|| "controller settings".to_string())?;
    let ds = rig::io::dataset_dir::read_dataset(&args.dataset)?;
    let fit = helperbones::pipeline::stages::read_fit(&args.fit)?;
    let mut cfg = helperbones::pipeline::stages::controller_config_for_fit(&cfg, &args.fit)?;
    if !weights_given {
        cfg.weights.influences = fit.rig.weights.influences;
    }
    // A rig without helpers (`fit --helpers 0`: plain LBS, e.g. a user's cache of a skinned
    // mesh) has nothing to control; it goes through as is, so that eval and export take it.
    if fit.rig.bind.vertex_count() != ds.vertex_count() {
        bail!(
            "{}: the rig has {} vertices but the dataset {} has {}",
            args.fit.display(),
            fit.rig.bind.vertex_count(),
            args.dataset.display(),
            ds.vertex_count()
        );
    }
    helperbones::output::note(format!(
        "controller: {} helpers from {} training examples of {}",
        fit.rig.helpers.len(),
        fit.examples.len(),
        args.dataset.display()
    ));
    let outcome = controller_to_dir(&cfg, &ds, &args.dataset, &fit, staged.path())
        .with_context(|| format!("{} with {}", args.dataset.display(), args.fit.display()))?;
    staged.commit()?;
    let report = &outcome.report;
    if let Some(d) = &outcome.dynamic {
        eprintln!(
            "controller: dynamic model of rank {} (spectral radius {:.4}, normalised validation error {:.4}) on {} training clips",
            d.rank,
            d.spectral_radius,
            d.scores.get(d.rank).map_or(f64::NAN, |s| s.validation_error),
            d.train_clips
        );
    }
    let nonzero: usize = report.helpers.iter().map(|h| h.nonzeros.iter().sum::<usize>()).sum();
    eprintln!(
        "controller: {nonzero} non-zero terms in all; {} RMSE {} (free helpers {} on the training set), {:.2} s -> {}",
        report.selection_role,
        helperbones::output::mm(report.selection_rmse),
        helperbones::output::mm(report.train_rmse_free_helpers),
        report.seconds,
        args.out.display()
    );
    Ok(())
}
