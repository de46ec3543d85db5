//! STUB: replaced by its owner.

#[derive(Debug, clap::Args)]
pub struct BenchVisionArgs {}

pub fn run(_args: BenchVisionArgs) -> anyhow::Result<()> {
    anyhow::bail!("not implemented yet")
}
