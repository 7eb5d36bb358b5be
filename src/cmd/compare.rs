//! `helperbones compare A B [--out FILE.json]`: the distance between the shapes of two datasets
//! of the same poses on the same mesh (RMSE, 95th percentile and largest vertex distance, per
//! role and over all examples; [`helperbones::compare`]). Prints the table; `--out` also writes
//! it as JSON (metres).
use anyhow::Context;
use helperbones::compare::{compare, table};
use std::path::PathBuf;

/// Arguments of `helperbones compare`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The first dataset folder.
    pub a: PathBuf,
    /// The second dataset folder (the same poses, roles and bind mesh).
    pub b: PathBuf,
    /// Also write the figures here as JSON (`height`, `vertices`, `all`, `train`, `validation`,
    /// `test`: `examples`, `rmse`, `p95`, `max`, `argmax` in metres; `not_converged`).
    /// Default: none.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if let Some(out) = &args.out {
        // Refused before any work: the JSON goes to a file, never over a folder.
        if out.is_dir() || out.as_os_str().to_string_lossy().ends_with('/') {
            anyhow::bail!("--out {}: is a folder; give the JSON file's path", out.display());
        }
    }
    let a = rig::io::dataset_dir::read_dataset(&args.a)?;
    let b = rig::io::dataset_dir::read_dataset(&args.b)?;
    let c = compare(&a, &b)
        .with_context(|| format!("{} against {}", args.a.display(), args.b.display()))?;
    println!(
        "{} against {}: {} vertices, height {}",
        args.a.display(),
        args.b.display(),
        c.vertices,
        helperbones::output::mm(c.height)
    );
    for line in table(&c) {
        println!("{line}");
    }
    if let Some(out) = &args.out {
        let text = serde_json::to_string_pretty(&c)? + "\n";
        rig::io::atomic::write_atomic(out, text.as_bytes())?;
        println!("wrote {}", out.display());
    }
    Ok(())
}
