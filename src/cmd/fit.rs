//! `helperbones fit`.

/// Arguments of `helperbones fit`.
#[derive(clap::Args, Debug)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`helperbones fit` is not built yet")
}
