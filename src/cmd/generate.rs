//! `helperbones generate`: sample the primary DOFs, solve the FEM muscle model per pose and
//! write the dataset directory.
use anyhow::{bail, Context};
use generator::config::GeneratorConfig;
use generator::generate::{generate_prepared, pose_count, prepare, prepare_asset};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

/// Arguments of `helperbones generate`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Generator configuration (TOML, like data/dragonleg.toml); the built-in DragonLeg if absent.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// A user's skinned glTF (.glb/.gltf) to deform instead of the procedural limb; its surface
    /// must be closed and manifold. DOFs and muscles come from the config (matched by name).
    #[arg(long)]
    pub mesh: Option<PathBuf>,
    /// Output dataset directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Worker threads (default: all cores). The output does not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// A Latin-hypercube run of N training poses instead of the config's sampling.
    #[arg(long)]
    pub poses: Option<usize>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg: GeneratorConfig = match &args.config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            toml::from_str(&text)
                .with_context(|| format!("{}: invalid generator config", p.display()))?
        }
        None => GeneratorConfig::default(),
    };
    if args.threads == Some(0) {
        bail!("--threads must be >= 1");
    }
    if args.poses == Some(0) {
        bail!("--poses must be >= 1");
    }
    let mut pool = rayon::ThreadPoolBuilder::new();
    if let Some(n) = args.threads {
        pool = pool.num_threads(n);
    }
    let pool = pool.build().context("starting the worker threads")?;
    let prep = match &args.mesh {
        None => prepare(&cfg)?,
        Some(path) => {
            let sm = rig::io::gltf::read_skinned(path)
                .with_context(|| format!("reading {}", path.display()))?;
            let asset = generator::asset::from_skinned(
                &sm.mesh,
                &sm.skeleton,
                &cfg,
                &path.display().to_string(),
            )?;
            prepare_asset(asset, &cfg)?
        }
    };
    let total = pose_count(&cfg, &prep.asset.skeleton, args.poses)?;
    let bar = if args.quiet { ProgressBar::hidden() } else { ProgressBar::new(total as u64) };
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} poses, ETA {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let start = std::time::Instant::now();
    let ds = pool.install(|| generate_prepared(&prep, &cfg, args.poses, &|n| bar.inc(n)))?;
    bar.finish_and_clear();
    let wall = start.elapsed().as_secs_f64();
    rig::io::dataset_dir::write_dataset(&args.out, &ds)
        .with_context(|| format!("writing {}", args.out.display()))?;
    let not_converged = ds.status.iter().filter(|s| !s.converged).count();
    let iterations: u64 = ds.status.iter().map(|s| s.iterations as u64).sum();
    let inverted: u64 = ds.status.iter().map(|s| s.inverted as u64).sum();
    let worst = ds.status.iter().map(|s| s.residual).fold(0.0, f64::max);
    let (tr, va, te) = ds.role_counts();
    println!(
        "generated {} poses ({tr} train, {va} validation, {te} test) on {} vertices, {} tets, in {wall:.1} s ({:.1} ms/pose, {:.2} iterations/pose); not converged: {not_converged}; worst residual {worst:.2e}; inverted elements (sum over poses): {inverted} -> {}",
        ds.example_count(),
        ds.vertex_count(),
        prep.model.tets.len(),
        1e3 * wall / ds.example_count().max(1) as f64,
        iterations as f64 / ds.example_count().max(1) as f64,
        args.out.display()
    );
    Ok(())
}
