//! `helperbones generate`.

/// Arguments of `helperbones generate`.
#[derive(clap::Args, Debug)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`helperbones generate` is not built yet")
}
