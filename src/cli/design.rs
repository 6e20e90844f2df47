//! `threadgauge design`: imaging parameters of a rig, optimisation and sensitivity sweeps.

use clap::Args;

/// Arguments of `design`.
#[derive(Debug, Args)]
pub struct DesignArgs {}

/// Runs `design`.
pub fn run(_args: DesignArgs) -> anyhow::Result<()> {
    anyhow::bail!("design is not built yet (issue 2)")
}
