//! STUB: replaced by its owner.

#[derive(Debug, clap::Args)]
pub struct CamerasArgs {}

pub fn run(_args: CamerasArgs) -> anyhow::Result<()> {
    anyhow::bail!("not implemented yet")
}
