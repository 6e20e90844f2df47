//! `threadgauge laser` and `threadgauge laser-emulator`.

use clap::Args;

/// Arguments of `laser`.
#[derive(Debug, Args)]
pub struct LaserArgs {}

/// Arguments of `laser-emulator`.
#[derive(Debug, Args)]
pub struct EmulatorArgs {}

/// Runs `laser`.
pub fn run_laser(_args: LaserArgs) -> anyhow::Result<()> {
    anyhow::bail!("laser is not built yet (issue 4)")
}

/// Runs `laser-emulator`.
pub fn run_emulator(_args: EmulatorArgs) -> anyhow::Result<()> {
    anyhow::bail!("laser-emulator is not built yet (issue 4)")
}
