//! `helperbones inspect`.

/// Arguments of `helperbones inspect`.
#[derive(clap::Args, Debug)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`helperbones inspect` is not built yet")
}
