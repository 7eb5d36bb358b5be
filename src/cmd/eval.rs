//! `helperbones eval`.

/// Arguments of `helperbones eval`.
#[derive(clap::Args, Debug)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`helperbones eval` is not built yet")
}
