//! `report ID --out FILE.pdf|FILE.html`: the report of one stored inspection.

use super::args;
use super::inspections::DbArg;
use crate::app::report::{self, ReportOptions};
use clap::Args;
use std::path::PathBuf;

/// `report`.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// The database.
    #[command(flatten)]
    pub db: DbArg,
    /// Inspection UUID (or a unique prefix of 4 or more characters).
    pub id: String,
    /// The report: FILE.pdf or FILE.html (the format follows the extension).
    #[arg(long, value_parser = args::non_empty_path)]
    pub out: PathBuf,
    /// Replace an existing --out file.
    #[arg(long)]
    pub force: bool,
    /// Print what was written as one JSON line.
    #[arg(long)]
    pub json: bool,
}

/// Runs `report`.
pub fn run(a: ReportArgs) -> anyhow::Result<()> {
    let out = report::report(&ReportOptions {
        db: a.db.path()?,
        id: a.id.clone(),
        out: a.out.clone(),
        force: a.force,
    })?;
    if a.json {
        outln!("{}", serde_json::to_string(&out)?);
        return Ok(());
    }
    outln!(
        "report of inspection {} ({}) written to {} ({} bytes)",
        out.inspection,
        out.verdict.as_str(),
        out.out,
        out.bytes
    );
    for n in &out.notes {
        outln!("  note: {n}");
    }
    Ok(())
}
