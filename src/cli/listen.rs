//! STUB: replaced by its owner.

#[derive(Debug, clap::Args)]
pub struct ListenArgs {}

pub fn run(_args: ListenArgs) -> anyhow::Result<()> {
    anyhow::bail!("not implemented yet")
}
