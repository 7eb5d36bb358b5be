//! `helperbones fit INPUT --out DIR`: helper-bone fit of a dataset directory, or (with
//! `--bones B`) plain skinning decomposition of a mesh sequence (OBJ + NPY).
//!
//! Checks the output folder first (a folder holding files this program did not write is
//! refused), then reads the input and fits; the outputs are written into an exclusive temporary
//! folder beside `DIR` and moved into place at the end ([`StagedDir`]), so a failure leaves no
//! output behind:
//! - helper mode: the fit folder of [`rig::io::fit_dir`] (`rig.json` without controllers,
//!   `fit.json` with the fitted `S'_hk` per training example, `report.json`), the same files as
//!   the pipeline's `fit/`;
//! - plain mode: `decomposition.json` (weights, per-frame bone transforms, rest bones) and
//!   `report.json`.
//!
//! `report.json`: `rmse`, `max_error`, `iterations`, `seconds`, `bones`, `helpers`,
//! `influences`, `examples`, `vertices`, `height`, `history` (one entry per iteration),
//! `stages` (how each alternation stage stopped: `iterations`, `cap`, `stopped_by` of
//! `tolerance` / `no_improvement` / `cap`, `capped`, `last_improvement`; a warning is printed,
//! unless `--quiet`, when the last stage stopped at its cap) and,
//! in helper mode, `selection`: how many training examples were considered and how many were
//! skipped or kept although the generator marked them not converged or with inverted elements
//! (skipped by default; `--keep-not-converged`, `--keep-inverted`), and with `--select N` how
//! many were selected of how many by which method (`selected`, `selected_from`, `selected_by`);
//! with `--keep-skin FILE`, `keep_skin` (see [`helperbones::pipeline::stages::keep_skin_json`]).
use anyhow::{bail, Context};
use fitter::{DecomposeConfig, FitConfig, FitData, IterationReport};
use helperbones::output::{mm, mm_of_height, note};
use rig::io::atomic::write_atomic;
use rig::io::staged::StagedDir;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Arguments of `helperbones fit`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// A dataset directory (helper mode, primaries from its skeleton, fit on its train
    /// examples), or with --bones a mesh sequence (a directory with one .obj and one .npy, or
    /// the .obj).
    pub input: PathBuf,
    /// Output directory (created if missing). An earlier output of `fit` there is replaced; a
    /// folder holding files this program did not write is refused.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace earlier outputs even if they were edited since they were written.
    #[arg(long)]
    pub force: bool,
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
    /// Worker threads: absent or 0 = all cores; more than the machine has is clamped. The
    /// result does not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Also fit training examples whose FEM solve did not converge (skipped by default).
    #[arg(long)]
    pub keep_not_converged: bool,
    /// Also fit training examples with inverted elements (skipped by default).
    #[arg(long)]
    pub keep_inverted: bool,
    /// Keep the artist's skin (helper mode): the skinned glTF the dataset was made from (a
    /// dataset's own bind.glb carries no weights). Its primaries' weights stay fixed; each
    /// helper's weight is taken out of the primaries' share in proportion, only where the
    /// artist's weights leave room under --influences. Joints matched by name, vertices by
    /// order or by bit-identical position. report.json gains `keep_skin`.
    #[arg(long, value_name = "FILE.glb")]
    pub keep_skin: Option<PathBuf>,
    /// Fit only N of the training examples (after the status filter), chosen by
    /// --select-method; 0 = all. More than there are is an error.
    /// `[fitter.examples] select` in pipeline.toml.
    #[arg(long, default_value_t = 0)]
    pub select: usize,
    /// How --select chooses: `farthest` (farthest-point sampling on the primaries-only LBS
    /// residual) or `random` (seeded by --select-seed).
    #[arg(long, default_value = "farthest", value_parser = ["farthest", "random"])]
    pub select_method: String,
    /// Seed of --select-method random.
    #[arg(long, default_value_t = 1)]
    pub select_seed: u64,
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> anyhow::Result<()> {
    let bytes = serde_json::to_vec_pretty(value).context("serialising JSON")?;
    write_atomic(path, &bytes)?;
    Ok(())
}

pub fn run(args: Args) -> anyhow::Result<()> {
    helperbones::threads::in_pool(args.threads, || run_in_pool(&args))
}

fn run_in_pool(args: &Args) -> anyhow::Result<()> {
    // Checked before any work: a folder holding files this program did not write is refused.
    let staged = StagedDir::new(&args.out, Some("fit"), args.force)?;
    if let Some(bones) = args.bones {
        if args.helpers.is_some() {
            bail!("--helpers and --bones exclude each other: --bones is plain decomposition (no skeleton)");
        }
        if args.keep_skin.is_some() {
            bail!("--keep-skin and --bones exclude each other: --keep-skin keeps a skeleton's skin (helper mode)");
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
        note(format!(
            "fit: plain decomposition of {} ({} vertices, {} frames) into {bones} bones",
            args.input.display(),
            data.vertex_count(),
            data.example_count()
        ));
        let bar = helperbones::output::bar(cfg.iterations as u64, "fit", "iterations");
        let mut progress = |r: &IterationReport| {
            bar.set_position(r.iteration as u64);
            bar.set_message(format!("(RMSE {})", mm(r.rmse)));
        };
        let dec = fitter::decompose(&data, &cfg, &mut progress);
        bar.finish_and_clear();
        let dec = dec.with_context(|| format!("{}", args.input.display()))?;
        if let Some(w) = dec.report.capped_warning("--iterations") {
            note(w);
        }
        write_json(&staged.path().join("decomposition.json"), &dec)?;
        write_json(&staged.path().join("report.json"), &dec.report)?;
        staged.commit()?;
        eprintln!(
            "fit: RMSE {}, max error {}, {} iterations, {:.2} s -> {}",
            mm_of_height(dec.report.rmse, dec.report.height),
            mm_of_height(dec.report.max_error, dec.report.height),
            dec.report.iterations,
            dec.report.seconds,
            args.out.display()
        );
        return Ok(());
    }
    let ds = rig::io::dataset_dir::read_dataset(&args.input)?;
    let mut cfg = FitConfig {
        keep_skin: args.keep_skin.as_ref().map(|p| p.to_string_lossy().into_owned()),
        ..FitConfig::default()
    };
    cfg.examples.keep_not_converged = args.keep_not_converged;
    cfg.examples.keep_inverted = args.keep_inverted;
    cfg.examples.select = args.select;
    cfg.examples.method = match args.select_method.as_str() {
        "random" => fitter::select::SelectMethod::Random,
        _ => fitter::select::SelectMethod::Farthest,
    };
    cfg.examples.seed = args.select_seed;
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
    cfg.validate().map_err(|e| anyhow::anyhow!("fit settings: {e}"))?;
    note(format!(
        "fit: {} ({} vertices, {} joints) with {} helpers",
        args.input.display(),
        ds.vertex_count(),
        ds.skeleton.joint_count(),
        cfg.helpers
    ));
    let (fit, selection) =
        helperbones::pipeline::stages::fit_to_dir(&cfg, &ds, staged.path(), true)
            .with_context(|| format!("{}", args.input.display()))?;
    if selection.skipped() > 0 {
        note("fit: pass --keep-not-converged / --keep-inverted to fit the skipped examples too");
    }
    staged.commit()?;
    eprintln!(
        "fit: training RMSE {}, max error {} (height {:.3} m), {} iterations, {:.2} s -> {}",
        mm_of_height(fit.report.rmse, fit.report.height),
        mm(fit.report.max_error),
        fit.report.height,
        fit.report.iterations,
        fit.report.seconds,
        args.out.display()
    );
    Ok(())
}
