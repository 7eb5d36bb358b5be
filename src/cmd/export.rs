//! `helperbones export`.

/// Arguments of `helperbones export`.
#[derive(clap::Args, Debug)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`helperbones export` is not built yet")
}
