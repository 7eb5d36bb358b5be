//! `helperbones controller DATASET --fit FIT_DIR --out DIR`: the helper bone controllers of a
//! `helperbones fit` result, as the pipeline's `controller` stage builds them.
//!
//! Reads the dataset and what `fit` wrote in `FIT_DIR` (`rig.json`, `helper_transforms.json`,
//! `report.json`), regresses each helper's transform from the DOFs with the sparse quadratic
//! (LASSO, lambda chosen on the dataset's validation examples), refits the weights against the
//! predicted helpers, and writes `rig.json` (with controllers: what `eval` and `export` take) and
//! `controller.json` (the report) into `DIR` through a staged folder, so a failure leaves no
//! output behind.
use anyhow::{bail, Context};
use fitter::controller::{build_controllers, ControllerConfig};
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// Arguments of `helperbones controller`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The dataset the fit was made from.
    pub dataset: PathBuf,
    /// The output folder of `helperbones fit` (helper mode).
    #[arg(long)]
    pub fit: PathBuf,
    /// Output folder: `rig.json` (with controllers) and `controller.json`.
    #[arg(long)]
    pub out: PathBuf,
    /// Controller settings as TOML (the keys of pipeline.toml's `[controller]` table, without
    /// the header); the defaults without it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Add the products theta_a * theta_b to the terms 1, theta_d, theta_d^2.
    #[arg(long)]
    pub cross_terms: bool,
    /// Worker threads (default: all cores). The result does not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
}

/// The parts of `helper_transforms.json` the controllers need.
#[derive(Deserialize)]
struct HelperTransforms {
    examples: Vec<usize>,
    helpers: Vec<String>,
    transforms: Vec<nalgebra::Isometry3<f64>>,
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    let bytes = std::fs::read(path).with_context(|| format!("{}", path.display()))?;
    serde_json::from_slice(&bytes)
        .with_context(|| format!("{}: not what `helperbones fit` writes", path.display()))
}

/// Reads the output folder of `helperbones fit` (helper mode) back into a [`fitter::HelperFit`].
pub fn read_cli_fit(dir: &Path) -> anyhow::Result<fitter::HelperFit> {
    if !dir.join("rig.json").is_file() {
        bail!(
            "{}: no rig.json (expected the output folder of `helperbones fit` in helper mode)",
            dir.display()
        );
    }
    let rig = rig::io::rig_file::read_rig(&dir.join("rig.json"))?;
    let path = dir.join("helper_transforms.json");
    let t: HelperTransforms = read_json(&path)?;
    let names: Vec<&str> = rig.helpers.iter().map(|h| h.name.as_str()).collect();
    if t.helpers != names {
        bail!("{}: helpers {:?} do not match rig.json's {:?}", path.display(), t.helpers, names);
    }
    if t.transforms.len() != t.examples.len() * names.len() {
        bail!(
            "{}: {} transforms, expected {} examples x {} helpers",
            path.display(),
            t.transforms.len(),
            t.examples.len(),
            names.len()
        );
    }
    let report: fitter::FitReport = read_json(&dir.join("report.json"))?;
    Ok(fitter::HelperFit { rig, helper_transforms: t.transforms, examples: t.examples, report })
}

pub fn run(args: Args) -> anyhow::Result<()> {
    crate::cmd::in_pool(args.threads, || run_in_pool(&args))
}

fn run_in_pool(args: &Args) -> anyhow::Result<()> {
    crate::cmd::fit::check_out_dir(&args.out)?;
    let mut cfg: ControllerConfig = match &args.config {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("{}", p.display()))?;
            toml::from_str(&text)
                .with_context(|| format!("{}: invalid controller settings", p.display()))?
        }
        None => ControllerConfig::default(),
    };
    if args.cross_terms {
        cfg.cross_terms = true;
    }
    cfg.validate().with_context(|| "controller settings".to_string())?;
    let ds = rig::io::dataset_dir::read_dataset(&args.dataset)?;
    let fit = read_cli_fit(&args.fit)?;
    if fit.rig.helpers.is_empty() {
        bail!("{}: the rig has no helper bones: nothing to control", args.fit.display());
    }
    if fit.rig.bind.vertex_count() != ds.vertex_count() {
        bail!(
            "{}: the rig has {} vertices but the dataset {} has {}",
            args.fit.display(),
            fit.rig.bind.vertex_count(),
            args.dataset.display(),
            ds.vertex_count()
        );
    }
    eprintln!(
        "controller: {} helpers from {} training examples of {}",
        fit.rig.helpers.len(),
        fit.examples.len(),
        args.dataset.display()
    );
    let (rig, report) = build_controllers(&ds, &fit, &cfg)
        .with_context(|| format!("{} with {}", args.dataset.display(), args.fit.display()))?;
    let staged = crate::cmd::fit::Staged::new(&args.out)?;
    rig::io::rig_file::write_rig(&staged.path().join("rig.json"), &rig)?;
    let mut text = serde_json::to_string_pretty(&report).context("serialising the report")?;
    text.push('\n');
    rig::io::atomic::write_atomic(&staged.path().join("controller.json"), text.as_bytes())?;
    staged.commit()?;
    let nonzero: usize = report.helpers.iter().map(|h| h.nonzeros.iter().sum::<usize>()).sum();
    eprintln!(
        "controller: {nonzero} non-zero terms in all; {} RMSE {:.4e} m (free helpers {:.4e} m on the training set), {:.2} s -> {}",
        report.selection_role,
        report.selection_rmse,
        report.train_rmse_free_helpers,
        report.seconds,
        args.out.display()
    );
    Ok(())
}
