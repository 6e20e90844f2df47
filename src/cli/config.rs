//! `threadgauge config check`: the configuration file, validated against this machine.

use crate::app::config;
use clap::{Args, Subcommand};

/// `config ...`.
#[derive(Debug, Subcommand)]
pub enum ConfigCommand {
    /// Validate the configuration file: syntax, values, files, devices, database, address.
    Check(CheckArgs),
}

/// Arguments of `config check`.
#[derive(Debug, Args)]
pub struct CheckArgs {
    /// Print the findings as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Runs `config ...`.
pub fn run(c: ConfigCommand) -> anyhow::Result<()> {
    match c {
        ConfigCommand::Check(a) => {
            let cfg = super::config()?;
            let report = config::check(cfg);
            if a.json {
                outln!("{}", serde_json::to_string(&report)?);
            } else {
                outln!("{}", report.text());
            }
            if !report.ok {
                anyhow::bail!(
                    "config check: {} finding(s) failed",
                    report.items.iter().filter(|i| !i.ok).count()
                );
            }
            Ok(())
        }
    }
}
