//! `helperbones study [pipeline.toml] [--out DIR]`: the error-versus-examples study of the
//! manifest's `[study]` table (the dataset from `[generator]`, cached like `run`'s).
use helperbones::pipeline::{run_pipeline, Manifest, RunOptions};
use std::path::PathBuf;

/// Arguments of `helperbones study`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The manifest (`[generator]`, `[fitter]`, `[controller]` and `[study]` are used).
    #[arg(default_value = "pipeline.toml")]
    pub manifest: PathBuf,
    /// The run folder (the dataset, `study/` and `study-run.json`); it may be a `run` folder,
    /// whose cached dataset is then reused.
    #[arg(long, default_value = "out/study")]
    pub out: PathBuf,
    /// Worker threads: absent or 0 = all cores; more than the machine has is clamped.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Rerun even when cached.
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let manifest = Manifest::load(&args.manifest)?;
    let base = args
        .manifest
        .parent()
        .map(|p| if p.as_os_str().is_empty() { PathBuf::from(".") } else { p.to_path_buf() })
        .unwrap_or_else(|| PathBuf::from("."));
    let opts = RunOptions {
        out: args.out.clone(),
        threads: args.threads,
        force: args.force,
        stages: vec!["study".into()],
        verbose: true,
        record: "study-run.json".into(),
    };
    let record = run_pipeline(&manifest, Some(&args.manifest), &base, &opts)?;
    let dir = args.out.join("study");
    for f in ["study.csv", "study.png", "study.svg"] {
        println!("{}", dir.join(f).display());
    }
    println!("{}", args.out.join("study-run.json").display());
    let _ = record;
    Ok(())
}
