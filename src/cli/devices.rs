//! `threadgauge cameras`, `record` and `run`: the rig's devices and the live loop.

use clap::Args;

/// Arguments of `cameras`.
#[derive(Debug, Args)]
pub struct CamerasArgs {}

/// Arguments of `record`.
#[derive(Debug, Args)]
pub struct RecordArgs {}

/// Arguments of `run`.
#[derive(Debug, Args)]
pub struct RunArgs {}

/// Runs `cameras`.
pub fn run_cameras(_args: CamerasArgs) -> anyhow::Result<()> {
    anyhow::bail!("cameras is not built yet (issue 4)")
}

/// Runs `record`.
pub fn run_record(_args: RecordArgs) -> anyhow::Result<()> {
    anyhow::bail!("record is not built yet (issue 4)")
}

/// Runs `run`.
pub fn run_rig(_args: RunArgs) -> anyhow::Result<()> {
    anyhow::bail!("run is not built yet (issue 4)")
}
