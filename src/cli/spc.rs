//! `spc`: the individuals and moving-range chart of an element over the stored inspections.

use super::args;
use super::inspections::DbArg;
use crate::app::inspect::{self, SpcQuery};
use clap::Args;
use std::path::PathBuf;

/// `spc`.
#[derive(Debug, Args)]
pub struct SpcArgs {
    /// The database.
    #[command(flatten)]
    pub db: DbArg,
    /// The element charted.
    #[arg(long, value_parser = ["lead_1in", "cumulative_lead", "taper", "thread_height", "pitch_diameter"])]
    pub element: String,
    /// Only this rig.
    #[arg(long)]
    pub rig: Option<String>,
    /// Started at or after this UTC time.
    #[arg(long)]
    pub since: Option<String>,
    /// Only the last N inspections.
    #[arg(long)]
    pub last: Option<usize>,
    /// The chart (SVG).
    #[arg(long, value_parser = args::non_empty_path)]
    pub out: PathBuf,
    /// Also write the series as CSV.
    #[arg(long, value_parser = args::non_empty_path)]
    pub csv: Option<PathBuf>,
    /// Also write the series as a Q-DAS AQDEF file (.dfq; docs/store.md).
    #[arg(long, value_parser = args::non_empty_path)]
    pub dfq: Option<PathBuf>,
    /// Replace an existing --dfq file.
    #[arg(long, requires = "dfq")]
    pub force: bool,
    /// Print the statistics as one JSON line.
    #[arg(long)]
    pub json: bool,
}

/// Runs `spc`.
pub fn run(a: SpcArgs) -> anyhow::Result<()> {
    let q = SpcQuery {
        element: a.element.clone(),
        rig: a.rig.clone(),
        since: a.since.as_deref().map(inspect::parse_since).transpose()?,
        last: a.last,
    };
    let db = a.db.path()?;
    if let Some(d) = &a.dfq {
        inspect::check_new(d, a.force, "--dfq")?;
    }
    let r = inspect::spc(&db, &q, &a.out, a.csv.as_deref())?;
    let dfq = match &a.dfq {
        Some(d) => Some((d, inspect::spc_dfq(&db, &q, d, a.force)?)),
        None => None,
    };
    if a.json {
        outln!("{}", serde_json::to_string(&r)?);
        return Ok(());
    }
    let s = &r.stats;
    let f = |v: Option<f64>| v.map(|x| format!("{x:.3}")).unwrap_or_else(|| "n/a".into());
    outln!("spc {} ({}) over {} inspections", r.element, r.unit, s.n);
    outln!(
        "  centre {:.5}  UCL {:.5}  LCL {:.5}  (X-bar +/- 2.66 MR-bar)",
        s.mean,
        s.ucl_x,
        s.lcl_x
    );
    outln!(
        "  MR-bar {:.5}  UCL_MR {:.5}  sigma {:.5}",
        s.mr_bar,
        s.ucl_mr,
        s.sigma
    );
    outln!("  spec   LSL {}  USL {}", f(s.lsl), f(s.usl));
    outln!("  Cp {}  Cpk {}", f(s.cp), f(s.cpk));
    for fl in &s.flags {
        let p = &r.points[fl.index];
        outln!(
            "  rule {} at point {} (joint {}, {}): {}",
            fl.rule,
            fl.index + 1,
            p.joint,
            p.time,
            fl.text
        );
    }
    if s.flags.is_empty() {
        outln!("  no Western Electric rule broken");
    }
    outln!(
        "  chart {}{}",
        r.svg,
        r.csv
            .as_ref()
            .map(|c| format!(", series {c}"))
            .unwrap_or_default()
    );
    if let Some((d, n)) = dfq {
        outln!("  Q-DAS {} ({n} inspections)", d.display());
    }
    Ok(())
}
