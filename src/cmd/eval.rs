//! `helperbones eval RIG DATASET [--out DIR]`: held-out error of a rig on the dataset's test
//! examples, side by side with plain LBS on the primaries alone (H = 0, weights fitted on the
//! training examples) and with pose space deformation (`fitter::psd`: Gaussian RBF offsets over
//! the DOFs on top of that LBS, width and regularisation chosen on the validation examples).
//! Prints the table and writes into `DIR` (default: the rig's folder):
//! - `eval.json`: `rmse`, `max_error`, `p95_error`, `rmse_lbs`, `max_error_lbs`,
//!   `p95_error_lbs`, `height`, `examples`, `helpers` (metres), the runtime cost of each
//!   (`us_per_pose`, `runtime_bytes`, `..._lbs`, `..._psd`: median microseconds per test pose,
//!   bytes of runtime data) and the PSD baseline's `rmse_psd`, `max_error_psd`, `p95_error_psd`,
//!   `kernel_psd`, `sigma_psd`, `lambda_psd`, `centres_psd`, `validation_rmse_psd`
//!   (`helperbones::evaluate` lists them);
//! - `errors.exr`: the per-vertex error (metres) of every test example, one `R` channel in the
//!   VAT layout of the shapes (`rig::io::vat`; frame `k` is the `k`-th test example);
//! - `errors.png`: the bind mesh from the front and from the side, coloured by each vertex's
//!   largest test error (colour bar: 0 on the left to the maximum on the right).
use anyhow::Context;
use fitter::WeightConfig;
use helperbones::evaluate::{eval_to_dir, table, EvalOptions};
use rig::io::staged::StagedDir;
use std::path::{Path, PathBuf};

/// Arguments of `helperbones eval`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The rig (`rig.json`).
    pub rig: PathBuf,
    /// The dataset folder; its `test` examples are scored.
    pub dataset: PathBuf,
    /// Output folder (created if missing). Default: the rig's folder.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The dynamic model at every rank (`dynamic_ranks.json`, which `controller` writes beside
    /// `rig.json` on a dataset of clips), for the level-of-detail curve of `eval.json`'s
    /// `dynamic`. Without it there is no curve (nothing beside the rig is read unasked).
    #[arg(long, value_name = "FILE")]
    pub dynamic_ranks: Option<PathBuf>,
    /// Influences per vertex of the LBS baseline's weights.
    #[arg(long, default_value_t = 4)]
    pub influences: usize,
    /// Skip the LBS baseline.
    #[arg(long)]
    pub no_lbs: bool,
    /// Skip the pose-space-deformation (PSD) baseline.
    #[arg(long)]
    pub no_psd: bool,
    /// Cap on the PSD baseline's RBF centres (farthest-point samples of the training poses).
    #[arg(long, default_value_t = fitter::psd::PsdConfig::default().centres)]
    pub psd_centres: usize,
    /// Skip the error maps (EXR and PNG).
    #[arg(long)]
    pub no_maps: bool,
    /// Replace earlier eval files in the output folder even if they were edited since.
    #[arg(long)]
    pub force: bool,
    /// Worker threads: absent or 0 = all cores; more than the machine has is clamped.
    #[arg(long)]
    pub threads: Option<usize>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let out = match &args.out {
        Some(o) => o.clone(),
        None => args.rig.parent().map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from(".")),
    };
    // Checked before any work: eval adds its files to the folder (its own earlier ones are
    // replaced, another command's files beside them are kept).
    if args.psd_centres == 0 {
        anyhow::bail!("eval --psd-centres: must be at least 1, found 0");
    }
    let staged = StagedDir::new_into(&out, "eval", args.force)?;
    let rig = rig::io::rig_file::read_rig(&args.rig)?;
    let dataset = rig::io::dataset_dir::read_dataset(&args.dataset)?;
    let opts = EvalOptions {
        lbs_baseline: !args.no_lbs,
        psd: !args.no_psd,
        psd_fit: fitter::psd::PsdConfig { centres: args.psd_centres, ..Default::default() },
        timing_in_json: true,
        maps: !args.no_maps,
        weights: WeightConfig { influences: args.influences, ..Default::default() },
        dynamic_ranks: args
            .dynamic_ranks
            .as_deref()
            .map(helperbones::pipeline::stages::read_dynamic_ranks)
            .transpose()?,
    };
    let (ev, record) = helperbones::threads::in_pool(args.threads, || {
        eval_to_dir(&rig, &dataset, staged.path(), &opts)
            .with_context(|| format!("{} on {}", args.rig.display(), args.dataset.display()))
    })?;
    staged.commit()?;
    print!("{}", table(&ev, &record));
    println!("wrote {}", out.join("eval.json").display());
    Ok(())
}
