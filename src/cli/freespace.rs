//! STUB: replaced by its owner.

#[derive(Debug, clap::Args)]
pub struct FreespaceArgs {}

pub fn run(_args: FreespaceArgs) -> anyhow::Result<()> {
    anyhow::bail!("not implemented yet")
}
