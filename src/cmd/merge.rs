//! `helperbones merge SHARD_DIR... --out DATASET`: [`helperbones::engine::merge()`] (the checks
//! are documented there).
use std::path::PathBuf;

/// Arguments of `helperbones merge`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The shard folders (`generate --shard i/n --out SHARD_DIR`), in any order.
    #[arg(required = true)]
    pub shards: Vec<PathBuf>,
    /// Output dataset directory. An existing dataset is replaced only with --force; a folder
    /// holding anything else is refused.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an existing dataset at --out (only the files its dataset.json lists).
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let start = std::time::Instant::now();
    let m = helperbones::engine::merge(&args.shards, &args.out, args.force)?;
    println!(
        "merged {} shards, {} chunks, {} poses in {:.1} s -> {}",
        m.shards,
        m.chunks,
        m.poses,
        start.elapsed().as_secs_f64(),
        args.out.display()
    );
    Ok(())
}
