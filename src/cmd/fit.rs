//! `helperbones fit INPUT --out DIR`: helper-bone fit of a dataset directory, or (with
//! `--bones B`) plain skinning decomposition of a mesh sequence (OBJ + NPY).
//!
//! Reads and checks the input and fits before it creates anything; the outputs are written into a
//! temporary sibling of `DIR` and moved into `DIR` at the end (see [`Staged`]), so a failure leaves
//! no output behind:
//! - helper mode: `rig.json` (skeleton, bind mesh, helpers, weights; controllers empty),
//!   `helper_transforms.json` (the fitted `S'_hk` per training example) and `report.json`;
//! - plain mode: `decomposition.json` (weights, per-frame bone transforms, rest bones) and
//!   `report.json`.
//!
//! `report.json`: `rmse`, `max_error`, `iterations`, `seconds`, `bones`, `helpers`,
//! `influences`, `examples`, `vertices`, `height`, `history` (one entry per iteration) and,
//! in helper mode, `selection`: how many training examples were considered and how many were
//! skipped or kept although the generator marked them not converged or with inverted elements
//! (skipped by default; `--keep-not-converged`, `--keep-inverted`).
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
    /// Also fit training examples whose FEM solve did not converge (skipped by default).
    #[arg(long)]
    pub keep_not_converged: bool,
    /// Also fit training examples with inverted elements (skipped by default).
    #[arg(long)]
    pub keep_inverted: bool,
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
    crate::cmd::in_pool(args.threads, || run_in_pool(&args))
}

/// The outputs of a command, staged in a temporary sibling of the output folder and moved into
/// place by [`Staged::commit`]; dropped uncommitted (an error), the temporary folder is removed.
/// So a failed command leaves no output behind, and a half-written file is never seen. Create
/// it after the inputs are read and the work is done, just before writing.
pub struct Staged {
    out: PathBuf,
    tmp: tempfile::TempDir,
}

impl Staged {
    /// Stages outputs for the folder `out` (its parent is created if missing).
    pub fn new(out: &Path) -> anyhow::Result<Staged> {
        check_out_dir(out)?;
        let parent = match out.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        std::fs::create_dir_all(parent)
            .with_context(|| format!("{}: cannot create", parent.display()))?;
        let name = out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let tmp = tempfile::Builder::new()
            .prefix(&format!(".{name}.tmp"))
            .tempdir_in(parent)
            .with_context(|| format!("{}: cannot create a temporary folder", parent.display()))?;
        Ok(Staged { out: out.to_path_buf(), tmp })
    }

    /// Where the outputs are written until [`Staged::commit`].
    pub fn path(&self) -> &Path {
        self.tmp.path()
    }

    /// Moves the outputs into place: renames the temporary folder to `out` if that does not
    /// exist, else renames each file into it (replacing files of the same name).
    pub fn commit(self) -> anyhow::Result<()> {
        if !self.out.exists() {
            std::fs::rename(self.tmp.path(), &self.out)
                .with_context(|| format!("{}: cannot create", self.out.display()))?;
            let _ = self.tmp.keep();
            return Ok(());
        }
        for entry in std::fs::read_dir(self.tmp.path())? {
            let from = entry?.path();
            let to = self.out.join(from.file_name().expect("a directory entry has a name"));
            std::fs::rename(&from, &to)
                .with_context(|| format!("{}: cannot write", to.display()))?;
        }
        Ok(())
    }
}

/// An output folder that exists but is not a folder is an error (checked before any work).
pub fn check_out_dir(out: &Path) -> anyhow::Result<()> {
    if out.exists() && !out.is_dir() {
        bail!("{}: the output exists and is not a directory", out.display());
    }
    Ok(())
}

fn run_in_pool(args: &Args) -> anyhow::Result<()> {
    check_out_dir(&args.out)?;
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
        let staged = Staged::new(&args.out)?;
        write_json(&staged.path().join("decomposition.json"), &dec)?;
        write_json(&staged.path().join("report.json"), &dec.report)?;
        staged.commit()?;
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
    let mut cfg = FitConfig::default();
    cfg.examples.keep_not_converged = args.keep_not_converged;
    cfg.examples.keep_inverted = args.keep_inverted;
    let selection = fitter::select_examples(&ds, rig::Role::Train, None, &cfg.examples);
    eprintln!("fit: {}", selection.summary());
    if selection.skipped() > 0 {
        eprintln!(
            "fit: pass --keep-not-converged / --keep-inverted to fit the skipped examples too"
        );
    }
    let data = FitData::with_examples(&ds, selection.examples.clone())
        .with_context(|| format!("{}", args.input.display()))?;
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
    let staged = Staged::new(&args.out)?;
    rig::io::rig_file::write_rig(&staged.path().join("rig.json"), &fit.rig)?;
    let doc = HelperTransformsDoc {
        schema: "helperbones.helper_transforms",
        examples: &fit.examples,
        helpers: fit.rig.helpers.iter().map(|h| h.name.as_str()).collect(),
        transforms: &fit.helper_transforms,
    };
    write_json(&staged.path().join("helper_transforms.json"), &doc)?;
    let mut report = serde_json::to_value(&fit.report).context("serialising the report")?;
    report["selection"] = serde_json::json!({
        "considered": selection.considered,
        "skipped_not_converged": selection.skipped_not_converged,
        "skipped_inverted": selection.skipped_inverted,
        "kept_not_converged": selection.kept_not_converged,
        "kept_inverted": selection.kept_inverted,
    });
    write_json(&staged.path().join("report.json"), &report)?;
    staged.commit()?;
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
