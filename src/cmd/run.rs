//! `helperbones run [pipeline.toml] [--out DIR]`: run the pipeline's stages in order, reusing
//! every stage whose configuration and inputs are unchanged, and write `DIR/run.json`.
use helperbones::pipeline::{run_pipeline, Manifest, RunOptions};
use std::path::PathBuf;

/// Arguments of `helperbones run`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The manifest.
    #[arg(default_value = "pipeline.toml")]
    pub manifest: PathBuf,
    /// The run folder (stage outputs, `run.json`).
    #[arg(long, default_value = "out/run")]
    pub out: PathBuf,
    /// Worker threads: absent or 0 = all cores; more than the machine has is clamped. Outputs
    /// are identical for any count.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Rerun every stage, even those whose outputs are cached.
    #[arg(long)]
    pub force: bool,
    /// Run only these stages (comma-separated; the stages they read are added): generate, fit,
    /// controller, eval, export, study.
    #[arg(long, value_delimiter = ',')]
    pub stages: Vec<String>,
    /// Also run the study (as `[study] enabled = true`).
    #[arg(long)]
    pub study: bool,
    /// Print the whole configuration (the manifest laid over every default) as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Also write the results as a Markdown table to this file (for the README).
    #[arg(long)]
    pub report_md: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let manifest = Manifest::load(&args.manifest)?;
    if args.print_config {
        print!("{}", toml::to_string(&manifest)?);
        return Ok(());
    }
    let mut stages = if args.stages.is_empty() {
        RunOptions::default_stages(&manifest)
    } else {
        args.stages.clone()
    };
    if args.study && !stages.iter().any(|s| s == "study") {
        stages.push("study".into());
    }
    let base = args
        .manifest
        .parent()
        .map(|p| if p.as_os_str().is_empty() { PathBuf::from(".") } else { p.to_path_buf() })
        .unwrap_or_else(|| PathBuf::from("."));
    let opts = RunOptions {
        out: args.out.clone(),
        threads: args.threads,
        force: args.force,
        stages,
        verbose: true,
        record: "run.json".into(),
    };
    let record = run_pipeline(&manifest, Some(&args.manifest), &base, &opts)?;
    println!("{}", helperbones::pipeline::run::summary(&record, &args.out));
    if let Some(md) = &args.report_md {
        if let Some(parent) = md.parent() {
            std::fs::create_dir_all(parent).ok();
        }
        rig::io::atomic::write_atomic(
            md,
            helperbones::pipeline::run::markdown(&record).as_bytes(),
        )?;
        println!("  wrote {}", md.display());
    }
    Ok(())
}
