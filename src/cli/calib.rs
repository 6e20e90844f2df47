//! `threadgauge calib`: capture, solve and verify calibrations.

use clap::Subcommand;

/// Calibration subcommands.
#[derive(Debug, Subcommand)]
pub enum CalibCommand {
    /// Solve a calibration from images.
    Solve,
}

/// Runs a `calib` subcommand.
pub fn run(_cmd: CalibCommand) -> anyhow::Result<()> {
    anyhow::bail!("calib is not built yet (issue 5)")
}
