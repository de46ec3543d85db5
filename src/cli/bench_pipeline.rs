//! STUB: replaced by its owner.

#[derive(Debug, clap::Args)]
pub struct BenchPipelineArgs {}

pub fn run(_args: BenchPipelineArgs) -> anyhow::Result<()> {
    anyhow::bail!("not implemented yet")
}
