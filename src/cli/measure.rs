//! `threadgauge measure` and `threadgauge replay`: the measurement pipeline on frames.

use clap::Args;

/// Arguments of `measure`.
#[derive(Debug, Args)]
pub struct MeasureArgs {}

/// Arguments of `replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {}

/// Runs `measure`.
pub fn run_measure(_args: MeasureArgs) -> anyhow::Result<()> {
    anyhow::bail!("measure is not built yet (issue 3)")
}

/// Runs `replay`.
pub fn run_replay(_args: ReplayArgs) -> anyhow::Result<()> {
    anyhow::bail!("replay is not built yet (issue 3)")
}
