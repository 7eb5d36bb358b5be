//! `helperbones inspect PATH`: the summary of a dataset directory, a mesh sequence (OBJ + NPY),
//! a rig (`rig.json`), a glTF file or a point cache (`.pc2`, `.mdd`). Reading is the full, checked read, so `inspect` also
//! verifies the input (hashes, counts, finite values); an error prints one line and exits 2.
use helperbones::inspect::summarize;
use std::path::PathBuf;

/// Arguments of `helperbones inspect`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// What to inspect: a dataset directory (holding dataset.json) or its dataset.json; a mesh
    /// sequence (a directory with one .obj and one .npy, or the .obj); a rig (rig.json, or a
    /// directory holding rig.json); a .glb/.gltf file; or a .pc2/.mdd point cache.
    pub path: PathBuf,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let summary = summarize(&args.path)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary.to_json()?)?);
    } else {
        print!("{}", summary.render()?);
    }
    Ok(())
}
