//! STUB: replaced by its owner.

#[derive(Debug, clap::Args)]
pub struct TrainArgs {}

pub fn train(_args: TrainArgs) -> anyhow::Result<()> {
    anyhow::bail!("not implemented yet")
}

#[derive(Debug, clap::Args)]
pub struct EvalArgs {}

pub fn eval(_args: EvalArgs) -> anyhow::Result<()> {
    anyhow::bail!("not implemented yet")
}

#[derive(Debug, clap::Args)]
pub struct SegmentArgs {}

pub fn segment(_args: SegmentArgs) -> anyhow::Result<()> {
    anyhow::bail!("not implemented yet")
}

#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {}

pub fn calibrate(_args: CalibrateArgs) -> anyhow::Result<()> {
    anyhow::bail!("not implemented yet")
}
