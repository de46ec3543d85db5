//! STUB: replaced by its owner.

#[derive(Debug, clap::Args)]
pub struct RunArgs {}

pub fn run(_args: RunArgs) -> anyhow::Result<()> {
    anyhow::bail!("not implemented yet")
}

#[derive(Debug, clap::Args)]
pub struct CheckConfigArgs {}

pub fn check_config(_args: CheckConfigArgs) -> anyhow::Result<()> {
    anyhow::bail!("not implemented yet")
}
