//! `helperbones fit INPUT --out DIR`: helper-bone fit of a dataset directory, or (with
//! `--bones B`) plain skinning decomposition of a mesh sequence (OBJ + NPY).
//!
//! Writes into `DIR` (atomically, each file through a temporary name):
//! - helper mode: `rig.json` (skeleton, bind mesh, helpers, weights; controllers empty),
//!   `helper_transforms.json` (the fitted `S'_hk` per training example) and `report.json`;
//! - plain mode: `decomposition.json` (weights, per-frame bone transforms, rest bones) and
//!   `report.json`.
//!
//! `report.json`: `rmse`, `max_error`, `iterations`, `seconds`, `bones`, `helpers`,
//! `influences`, `examples`, `vertices`, `height`, `history` (one entry per iteration).
use anyhow::{bail, Context};
use fitter::{DecomposeConfig, FitConfig, FitData, IterationReport};
use rig::io::atomic::write_atomic;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Arguments of `helperbones fit`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// A dataset directory (helper mode, primaries from its skeleton, fit on its train
    /// examples), or with --bones a mesh sequence (a directory with one .obj and one .npy, or
    /// the .obj).
    pub input: PathBuf,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Helper bones to insert (helper mode). Default 4.
    #[arg(long)]
    pub helpers: Option<usize>,
    /// Bones of a plain decomposition (switches to plain mode; INPUT is a mesh sequence).
    #[arg(long)]
    pub bones: Option<usize>,
    /// Influences per vertex K.
    #[arg(long, default_value_t = 4)]
    pub influences: usize,
    /// Iteration cap (helper mode: per insertion stage, default 20; plain: default 30).
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Relative RMSE improvement below which a stage stops (default 1e-3 helper, 1e-5 plain).
    #[arg(long)]
    pub tolerance: Option<f64>,
    /// Laplacian weight smoothness (default 0).
    #[arg(long)]
    pub smoothness: Option<f64>,
    /// Worker threads (default: all cores). The result does not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
}

fn progress_line(r: &IterationReport) {
    eprintln!(
        "fit: iteration {:>3}  {:<7} helpers {:>2}  rmse {:.6e}  {:>8.2} s",
        r.iteration, r.stage, r.helpers, r.rmse, r.seconds
    );
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> anyhow::Result<()> {
    let bytes = serde_json::to_vec_pretty(value).context("serialising JSON")?;
    write_atomic(path, &bytes)?;
    Ok(())
}

#[derive(Serialize)]
struct HelperTransformsDoc<'a> {
    schema: &'static str,
    /// Dataset example index per row, shape `(K,)`.
    examples: &'a [usize],
    /// Helper names, shape `(H,)`.
    helpers: Vec<&'a str>,
    /// `S'_hk` as `{rotation: [i, j, k, w], translation: [x, y, z]}`, shape `(K, H)` row-major.
    transforms: &'a [nalgebra::Isometry3<f64>],
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(n) = args.threads {
        if n == 0 {
            bail!("--threads must be at least 1");
        }
        builder = builder.num_threads(n);
    }
    let pool = builder.build().context("building the thread pool")?;
    pool.install(|| run_in_pool(&args))
}

fn run_in_pool(args: &Args) -> anyhow::Result<()> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    if let Some(bones) = args.bones {
        if args.helpers.is_some() {
            bail!("--helpers and --bones exclude each other: --bones is plain decomposition (no skeleton)");
        }
        let seq = rig::io::sequence::read_sequence(&args.input)?;
        let data =
            FitData::from_sequence(&seq).with_context(|| format!("{}", args.input.display()))?;
        let mut cfg = DecomposeConfig { bones, ..DecomposeConfig::default() };
        cfg.weights.influences = args.influences;
        if let Some(n) = args.iterations {
            cfg.iterations = n;
        }
        if let Some(t) = args.tolerance {
            cfg.tolerance = t;
        }
        if let Some(s) = args.smoothness {
            cfg.weights.smoothness = s;
        }
        eprintln!(
            "fit: plain decomposition of {} ({} vertices, {} frames) into {bones} bones",
            args.input.display(),
            data.vertex_count(),
            data.example_count()
        );
        let dec = fitter::decompose(&data, &cfg, &mut progress_line)
            .with_context(|| format!("{}", args.input.display()))?;
        write_json(&args.out.join("decomposition.json"), &dec)?;
        write_json(&args.out.join("report.json"), &dec.report)?;
        eprintln!(
            "fit: rmse {:.6e}, max error {:.6e}, {} iterations, {:.2} s -> {}",
            dec.report.rmse,
            dec.report.max_error,
            dec.report.iterations,
            dec.report.seconds,
            args.out.display()
        );
        return Ok(());
    }
    let ds = rig::io::dataset_dir::read_dataset(&args.input)?;
    let data = FitData::from_dataset(&ds).with_context(|| format!("{}", args.input.display()))?;
    let mut cfg = FitConfig::default();
    if let Some(h) = args.helpers {
        cfg.helpers = h;
    }
    cfg.weights.influences = args.influences;
    if let Some(n) = args.iterations {
        cfg.iterations = n;
    }
    if let Some(t) = args.tolerance {
        cfg.tolerance = t;
    }
    if let Some(s) = args.smoothness {
        cfg.weights.smoothness = s;
    }
    eprintln!(
        "fit: {} ({} vertices, {} training examples, {} joints) with {} helpers",
        args.input.display(),
        data.vertex_count(),
        data.example_count(),
        data.joint_count(),
        cfg.helpers
    );
    let fit = fitter::fit_helpers(&data, &cfg, &mut progress_line)
        .with_context(|| format!("{}", args.input.display()))?;
    rig::io::rig_file::write_rig(&args.out.join("rig.json"), &fit.rig)?;
    let doc = HelperTransformsDoc {
        schema: "helperbones.helper_transforms",
        examples: &fit.examples,
        helpers: fit.rig.helpers.iter().map(|h| h.name.as_str()).collect(),
        transforms: &fit.helper_transforms,
    };
    write_json(&args.out.join("helper_transforms.json"), &doc)?;
    write_json(&args.out.join("report.json"), &fit.report)?;
    eprintln!(
        "fit: rmse {:.6e} (height {:.4}), max error {:.6e}, {} iterations, {:.2} s -> {}",
        fit.report.rmse,
        fit.report.height,
        fit.report.max_error,
        fit.report.iterations,
        fit.report.seconds,
        args.out.display()
    );
    Ok(())
}
