//! `inspections`, `calibrations` and `verifications`: the results store (docs/store.md), and
//! the recording options of `replay` (`--db --joint --end --operator`).

use super::args;
use crate::app::inspect::{
    self, AdmissionPolicy, Admitted, Disposition, Filter, InspectOptions, JointRecord,
    StoredInspection, Verdict, VerificationRecord, DB_ENV,
};
use crate::app::replay::{ReplayOptions, ReplayReport};
use anyhow::Context;
use clap::{Args, Subcommand, ValueEnum};
use std::path::PathBuf;

/// The database: `--db FILE`, else `$THREADGAUGE_DB`, else the config file's store.db.
#[derive(Debug, Clone, Args)]
pub struct DbArg {
    /// The results database (SQLite; default: $THREADGAUGE_DB, else store.db of the config file).
    #[arg(long, value_parser = args::non_empty_path)]
    pub db: Option<PathBuf>,
}

impl DbArg {
    /// The database file, or an error saying how to name one.
    pub fn path(&self) -> anyhow::Result<PathBuf> {
        super::config()?.db(self.db.as_deref()).ok_or_else(|| {
            anyhow::anyhow!(
                "no results database: pass --db FILE, set {DB_ENV} or store.db in the config file"
            )
        })
    }
}

/// End of a joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum EndArg {
    /// The box end of the pipe.
    Box,
    /// A coupling.
    Coupling,
}

/// Mill or field side.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SideArg {
    /// Mill side (made up at the mill).
    Mill,
    /// Field side.
    Field,
}

/// Recording an inspection in the store (with `replay`).
#[derive(Debug, Clone, Args)]
pub struct RecordArgs {
    /// Record the inspection in this database (default when --joint is given: $THREADGAUGE_DB,
    /// else store.db of the config file).
    #[arg(long, value_parser = args::non_empty_path)]
    pub db: Option<PathBuf>,
    /// Pipe (joint) number of the connection inspected.
    #[arg(long, value_parser = args::non_empty_string)]
    pub joint: Option<String>,
    /// The end inspected.
    #[arg(long, value_enum)]
    pub end: Option<EndArg>,
    /// Mill or field side.
    #[arg(long, value_enum)]
    pub side: Option<SideArg>,
    /// Operator name.
    #[arg(long, value_parser = args::non_empty_string)]
    pub operator: Option<String>,
    /// Heat or lot of the joint.
    #[arg(long, value_parser = args::non_empty_string)]
    pub heat: Option<String>,
    /// Order number.
    #[arg(long, value_parser = args::non_empty_string)]
    pub order: Option<String>,
    /// Pipe size, e.g. 3-1/2.
    #[arg(long, value_parser = args::non_empty_string)]
    pub size: Option<String>,
    /// Weight, e.g. "9.3 lb/ft".
    #[arg(long, value_parser = args::non_empty_string)]
    pub weight: Option<String>,
    /// Grade, e.g. L80.
    #[arg(long, value_parser = args::non_empty_string)]
    pub grade: Option<String>,
    /// Connection type, e.g. "EUE 8rd".
    #[arg(long, value_parser = args::non_empty_string)]
    pub connection_type: Option<String>,
    /// Record even though the calibration has expired or the verification is overdue (an
    /// engineer's reason, recorded).
    #[arg(long, value_parser = args::non_empty_string)]
    pub override_reason: Option<String>,
    /// Hours a passed setting-ring or master verification stays in force (default: the config
    /// file's store.verification_interval_h, else 12).
    #[arg(long)]
    pub verification_interval_h: Option<f64>,
    /// Seconds to wait for another writer before queueing the result.
    #[arg(long, default_value_t = 5.0)]
    pub busy_timeout_s: f64,
}

impl RecordArgs {
    /// The recording options, or `None` when nothing is to be recorded.
    pub fn options(&self) -> anyhow::Result<Option<InspectOptions>> {
        let db = match (&self.db, &self.joint) {
            (Some(db), _) => db.clone(),
            (None, Some(_)) => match super::config()?.db(None) {
                Some(db) => db,
                None => {
                    anyhow::bail!("--joint: no results database: pass --db FILE, set {DB_ENV} or store.db in the config file")
                }
            },
            (None, None) => return Ok(None),
        };
        let (Some(joint), Some(end), Some(operator)) = (&self.joint, self.end, &self.operator)
        else {
            anyhow::bail!("--db {}: recording an inspection needs --joint P, --end box|coupling and --operator NAME", db.display());
        };
        let verification_interval_h = self
            .verification_interval_h
            .or(super::config()?.file.store.verification_interval_h)
            .unwrap_or(AdmissionPolicy::default().verification_interval_h);
        if verification_interval_h.is_nan()
            || verification_interval_h <= 0.0
            || self.busy_timeout_s.is_nan()
            || self.busy_timeout_s < 0.0
        {
            anyhow::bail!(
                "--verification-interval-h and --busy-timeout-s: expected positive numbers"
            );
        }
        Ok(Some(InspectOptions {
            db,
            joint: JointRecord {
                pipe_number: joint.clone(),
                heat_lot: self.heat.clone(),
                order: self.order.clone(),
                size: self.size.clone(),
                weight: self.weight.clone(),
                grade: self.grade.clone(),
                connection_type: self.connection_type.clone(),
            },
            end: match end {
                EndArg::Box => "box",
                EndArg::Coupling => "coupling",
            }
            .into(),
            side: self.side.map(|s| {
                match s {
                    SideArg::Mill => "mill",
                    SideArg::Field => "field",
                }
                .into()
            }),
            operator: operator.clone(),
            override_reason: self.override_reason.clone(),
            policy: AdmissionPolicy {
                verification_interval_h,
            },
            busy: std::time::Duration::from_secs_f64(self.busy_timeout_s),
        }))
    }
}

/// Before a replay: the admission check (refused inspections stop here).
pub fn before_replay(
    opts: &Option<InspectOptions>,
    replay: &ReplayOptions,
) -> anyhow::Result<Option<Admitted>> {
    let Some(o) = opts else { return Ok(None) };
    let (rig, calib, manifest) = inspect::capture_inputs(replay)?;
    Ok(Some(inspect::admit(o, &rig, &calib, &manifest)?))
}

/// After a replay: the inspection written (or queued).
pub fn after_replay(
    opts: &Option<InspectOptions>,
    admitted: Option<Admitted>,
    report: &ReplayReport,
) -> anyhow::Result<()> {
    let (Some(o), Some(a)) = (opts, admitted) else {
        return Ok(());
    };
    let rec = inspect::record_of(o, &a, report)?;
    let out = inspect::write(&o.db, o.busy, &rec, &o.policy)?;
    say_recorded(o, &rec, &out);
    Ok(())
}

/// Says on stderr where an inspection written now was recorded (a queued one says so itself).
pub fn say_recorded(
    o: &InspectOptions,
    rec: &inspect::InspectionRecord,
    out: &inspect::WriteOutcome,
) {
    if out.written {
        eprintln!(
            "store: inspection {} recorded in {} ({})",
            out.uuid,
            o.db.display(),
            rec.verdict.as_str()
        );
    }
}

/// `inspections ...`.
#[derive(Debug, Subcommand)]
pub enum InspectionsCommand {
    /// List the inspections (current ones: a superseded inspection is left out unless --all).
    List(ListArgs),
    /// Show one inspection with its element results.
    Show(ShowArgs),
    /// Export inspections and their element results.
    Export(ExportArgs),
    /// Record a disposition (accepted, rejected, re-thread, recheck).
    Dispose(DisposeArgs),
    /// Correct an inspection: a new record supersedes it (the old one is kept).
    Supersede(SupersedeArgs),
    /// Deliver the results queued while the database was busy or unavailable.
    Deliver(DeliverArgs),
}

/// Filters of `list` and `export`.
#[derive(Debug, Clone, Args)]
pub struct FilterArgs {
    /// Started at or after this UTC time (YYYY-MM-DD or YYYY-MM-DDTHH:MM[:SS]).
    #[arg(long)]
    pub since: Option<String>,
    /// Pipe number.
    #[arg(long)]
    pub joint: Option<String>,
    /// Verdict.
    #[arg(long, value_parser = ["pass", "fail", "incomplete"])]
    pub verdict: Option<String>,
    /// Rig name.
    #[arg(long)]
    pub rig: Option<String>,
    /// Include superseded inspections.
    #[arg(long)]
    pub all: bool,
}

impl FilterArgs {
    fn filter(&self) -> anyhow::Result<Filter> {
        Ok(Filter {
            since: self
                .since
                .as_deref()
                .map(inspect::parse_since)
                .transpose()?,
            joint: self.joint.clone(),
            verdict: self.verdict.as_deref().and_then(Verdict::parse),
            rig: self.rig.clone(),
            include_superseded: self.all,
            last: None,
        })
    }
}

/// `inspections list`.
#[derive(Debug, Args)]
pub struct ListArgs {
    /// The database.
    #[command(flatten)]
    pub db: DbArg,
    /// Filters.
    #[command(flatten)]
    pub filter: FilterArgs,
    /// One JSON line per inspection.
    #[arg(long)]
    pub json: bool,
}

/// `inspections show`.
#[derive(Debug, Args)]
pub struct ShowArgs {
    /// The database.
    #[command(flatten)]
    pub db: DbArg,
    /// Inspection UUID (or a unique prefix of 4 or more characters).
    pub id: String,
    /// One JSON document.
    #[arg(long)]
    pub json: bool,
}

/// `inspections export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The database.
    #[command(flatten)]
    pub db: DbArg,
    /// Filters.
    #[command(flatten)]
    pub filter: FilterArgs,
    /// CSV: one row per element result.
    #[arg(long, conflicts_with_all = ["json", "dfq"], required_unless_present_any = ["json", "dfq"])]
    pub csv: bool,
    /// JSON: an array of inspections.
    #[arg(long, conflicts_with = "dfq")]
    pub json: bool,
    /// Q-DAS AQDEF (.dfq) to this file: the summary elements of the current inspections
    /// (docs/store.md); an existing file is not replaced without --force.
    #[arg(long, value_parser = args::non_empty_path, conflicts_with = "out")]
    pub dfq: Option<PathBuf>,
    /// Write to this file (default: stdout); an existing file is not replaced without --force.
    #[arg(long, value_parser = args::non_empty_path)]
    pub out: Option<PathBuf>,
    /// Replace an existing --out or --dfq file.
    #[arg(long)]
    pub force: bool,
}

/// `inspections dispose`.
#[derive(Debug, Args)]
pub struct DisposeArgs {
    /// The database.
    #[command(flatten)]
    pub db: DbArg,
    /// Inspection UUID (or a unique prefix).
    pub id: String,
    /// The disposition.
    #[arg(long = "as", value_parser = ["accepted", "rejected", "re-thread", "recheck"])]
    pub disposition: String,
    /// Who decides.
    #[arg(long, value_parser = args::non_empty_string)]
    pub by: String,
    /// Why.
    #[arg(long)]
    pub reason: Option<String>,
}

/// `inspections supersede`.
#[derive(Debug, Args)]
pub struct SupersedeArgs {
    /// The database.
    #[command(flatten)]
    pub db: DbArg,
    /// Inspection UUID (or a unique prefix).
    pub id: String,
    /// Why the correction (recorded).
    #[arg(long, value_parser = args::non_empty_string)]
    pub reason: String,
    /// Corrected pipe number.
    #[arg(long)]
    pub joint: Option<String>,
    /// Corrected end.
    #[arg(long, value_enum)]
    pub end: Option<EndArg>,
    /// Corrected operator.
    #[arg(long)]
    pub operator: Option<String>,
}

/// `inspections deliver`.
#[derive(Debug, Args)]
pub struct DeliverArgs {
    /// The database.
    #[command(flatten)]
    pub db: DbArg,
    /// Hours a verification stays in force (for results checked at delivery).
    #[arg(long, default_value_t = 12.0)]
    pub verification_interval_h: f64,
}

/// Runs `inspections ...`.
pub fn run(cmd: InspectionsCommand) -> anyhow::Result<()> {
    match cmd {
        InspectionsCommand::List(a) => {
            let list = inspect::list(&a.db.path()?, &a.filter.filter()?)?;
            for s in &list {
                if a.json {
                    outln!("{}", serde_json::to_string(&inspect::doc(s))?);
                } else {
                    outln!("{}", line(s));
                }
            }
            if !a.json {
                outln!("{} inspection(s)", list.len());
            }
        }
        InspectionsCommand::Show(a) => {
            let s = inspect::show(&a.db.path()?, &a.id)?;
            if a.json {
                outln!("{}", serde_json::to_string_pretty(&inspect::doc(&s))?);
            } else {
                print_show(&s)?;
            }
        }
        InspectionsCommand::Export(a) => {
            if a.force && a.out.is_none() && a.dfq.is_none() {
                anyhow::bail!("--force: replaces an --out or --dfq file; neither was given");
            }
            let list = inspect::list(&a.db.path()?, &a.filter.filter()?)?;
            if let Some(d) = &a.dfq {
                if a.filter.all {
                    anyhow::bail!("--dfq with --all: a Q-DAS file holds current inspections only (superseded ones are left out)");
                }
                let n = inspect::export_dfq(&list, None, d, a.force)?;
                eprintln!(
                    "exported {n} inspection(s) to {} (Q-DAS AQDEF)",
                    d.display()
                );
                return Ok(());
            }
            let text = if a.csv {
                inspect::export_csv(&list)
            } else {
                serde_json::to_string_pretty(&inspect::export_doc(&list))? + "\n"
            };
            match &a.out {
                None => {
                    let mut out = std::io::stdout().lock();
                    std::io::Write::write_all(&mut out, text.as_bytes())?;
                }
                Some(p) => {
                    if p.exists() && !a.force {
                        anyhow::bail!(
                            "--out {}: the file exists (pass --force to replace it)",
                            p.display()
                        );
                    }
                    crate::base::fs::write_atomic(p, text.as_bytes())
                        .with_context(|| format!("--out {}", p.display()))?;
                    eprintln!("exported {} inspection(s) to {}", list.len(), p.display());
                }
            }
        }
        InspectionsCommand::Dispose(a) => {
            let d = Disposition::parse(&a.disposition)
                .ok_or_else(|| anyhow::anyhow!("--as {}: unknown disposition", a.disposition))?;
            let r = inspect::dispose(&a.db.path()?, &a.id, d, &a.by, a.reason)?;
            outln!(
                "inspection {}: {} by {} at {}",
                r.inspection,
                r.disposition.as_str(),
                r.by,
                r.at
            );
        }
        InspectionsCommand::Supersede(a) => {
            let r = inspect::supersede(&a.db.path()?, &a.id, &a.reason, |r| {
                if let Some(j) = &a.joint {
                    r.joint = JointRecord {
                        pipe_number: j.clone(),
                        ..Default::default()
                    };
                }
                if let Some(e) = a.end {
                    r.end = if e == EndArg::Box { "box" } else { "coupling" }.into();
                }
                if let Some(o) = &a.operator {
                    r.operator = o.clone();
                }
            })?;
            outln!(
                "inspection {} supersedes {}",
                r.uuid,
                r.supersedes.as_deref().unwrap_or("")
            );
        }
        InspectionsCommand::Deliver(a) => {
            let (done, left) = inspect::deliver(
                &a.db.path()?,
                inspect::DEFAULT_BUSY,
                &AdmissionPolicy {
                    verification_interval_h: a.verification_interval_h,
                },
            )?;
            outln!("delivered {done} queued inspection(s); {left} still queued");
        }
    }
    Ok(())
}

fn line(s: &StoredInspection) -> String {
    let r = &s.record;
    format!(
        "{}  {}  joint {} {}  {}  rig {}  operator {}{}{}{}",
        r.uuid,
        r.started_at,
        r.joint.pipe_number,
        r.end,
        r.verdict.as_str().to_uppercase(),
        r.rig,
        r.operator,
        s.dispositions
            .last()
            .map(|d| format!("  disposition {}", d.disposition.as_str()))
            .unwrap_or_default(),
        s.superseded_by
            .as_ref()
            .map(|u| format!("  superseded by {u}"))
            .unwrap_or_default(),
        r.override_reason
            .as_ref()
            .map(|o| format!("  override: {o}"))
            .unwrap_or_default(),
    )
}

fn opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.5}")).unwrap_or_else(|| "-".into())
}

fn print_show(s: &StoredInspection) -> std::io::Result<()> {
    let r = &s.record;
    outln!("inspection {}", r.uuid);
    outln!("  verdict        {}", r.verdict.as_str().to_uppercase());
    outln!(
        "  joint          {} ({} end{})",
        r.joint.pipe_number,
        r.end,
        r.side
            .as_ref()
            .map(|x| format!(", {x} side"))
            .unwrap_or_default()
    );
    outln!(
        "  thread         {} ({}; tolerances {})",
        r.thread_form,
        r.spec_edition,
        inspect::short(&r.tolerance_hash)
    );
    outln!("  rig            {}", r.rig);
    outln!("  calibration    {}", r.calibration_id);
    outln!(
        "  verification   {}",
        r.verification_id
            .map(|v| v.to_string())
            .unwrap_or_else(|| "none".into())
    );
    outln!("  operator       {}", r.operator);
    outln!("  software       {}", r.software_version);
    outln!(
        "  time           {} .. {} (recorded {})",
        r.started_at,
        r.finished_at,
        s.recorded_at
    );
    outln!(
        "  capture        {} (manifest sha256 {})",
        r.capture_dir,
        r.manifest_sha256
    );
    if let Some(o) = &r.override_reason {
        outln!("  override       {o}");
    }
    if let Some(n) = &r.admission_note {
        outln!("  admission      {n}");
    }
    if let Some(old) = &r.supersedes {
        outln!(
            "  supersedes     {old} ({})",
            r.correction_reason.as_deref().unwrap_or("")
        );
    }
    if let Some(new) = &s.superseded_by {
        outln!("  SUPERSEDED BY  {new}");
    }
    for d in &s.dispositions {
        outln!(
            "  disposition    {} by {} at {}{}",
            d.disposition.as_str(),
            d.by,
            d.at,
            d.reason
                .as_ref()
                .map(|r| format!(": {r}"))
                .unwrap_or_default()
        );
    }
    outln!("  element          z mm            value      nominal    lower      upper      u          result");
    for e in &r.elements {
        let z = match (e.z_from_mm, e.z_to_mm) {
            (Some(a), Some(b)) if a == b => format!("{a:.2}"),
            (Some(a), Some(b)) => format!("{a:.2}-{b:.2}"),
            _ => "summary".into(),
        };
        outln!(
            "  {:<16} {:<15} {:<10.5} {:<10} {:<10} {:<10} {:<10} {}",
            e.element,
            z,
            e.value,
            opt(e.nominal),
            opt(e.lower),
            opt(e.upper),
            opt(e.uncertainty),
            match e.pass {
                Some(true) => "PASS",
                Some(false) => "FAIL",
                None => "-",
            }
        );
    }
    Ok(())
}

/// `calibrations ...`.
#[derive(Debug, Subcommand)]
pub enum CalibrationsCommand {
    /// Register a calibration file (its id is the sha256 of the file).
    Add(CalibAddArgs),
}

/// `calibrations add`.
#[derive(Debug, Args)]
pub struct CalibAddArgs {
    /// The database.
    #[command(flatten)]
    pub db: DbArg,
    /// calib.json.
    #[arg(value_parser = args::non_empty_path)]
    pub file: PathBuf,
    /// The rig it calibrates (its name).
    #[arg(long, value_parser = args::non_empty_string)]
    pub rig: String,
    /// Days it stays valid from now.
    #[arg(long)]
    pub valid_days: f64,
    /// Who approved it.
    #[arg(long, value_parser = args::non_empty_string)]
    pub approved_by: String,
}

/// Runs `calibrations ...`.
pub fn run_calibrations(cmd: CalibrationsCommand) -> anyhow::Result<()> {
    match cmd {
        CalibrationsCommand::Add(a) => {
            let r = inspect::add_calibration(
                &a.db.path()?,
                &a.file,
                &a.rig,
                a.valid_days,
                &a.approved_by,
            )?;
            outln!(
                "calibration {} (rig {}) registered, valid until {}, approved by {}",
                r.id,
                r.rig,
                r.valid_until,
                r.approved_by
            );
        }
    }
    Ok(())
}

/// `verifications ...`.
#[derive(Debug, Subcommand)]
pub enum VerificationsCommand {
    /// Record a setting-ring or master check.
    Add(VerifAddArgs),
}

/// `verifications add`.
#[derive(Debug, Args)]
pub struct VerifAddArgs {
    /// The database.
    #[command(flatten)]
    pub db: DbArg,
    /// The rig checked.
    #[arg(long, value_parser = args::non_empty_string)]
    pub rig: String,
    /// The standard's serial number.
    #[arg(long, value_parser = args::non_empty_string)]
    pub standard: String,
    /// The standard's certificate.
    #[arg(long, value_parser = args::non_empty_string)]
    pub certificate: String,
    /// The result.
    #[arg(long, value_parser = ["pass", "fail"])]
    pub result: String,
    /// Who checked.
    #[arg(long)]
    pub by: Option<String>,
    /// When (UTC; default now).
    #[arg(long)]
    pub at: Option<String>,
}

/// Runs `verifications ...`.
pub fn run_verifications(cmd: VerificationsCommand) -> anyhow::Result<()> {
    match cmd {
        VerificationsCommand::Add(a) => {
            let at = match &a.at {
                Some(t) => inspect::parse_since(t).map_err(|_| {
                    anyhow::anyhow!("--at {t:?}: expected a UTC time YYYY-MM-DDTHH:MM[:SS]")
                })?,
                None => String::new(),
            };
            let r = inspect::add_verification(
                &a.db.path()?,
                VerificationRecord {
                    id: 0,
                    rig: a.rig,
                    standard_serial: a.standard,
                    certificate: a.certificate,
                    pass: a.result == "pass",
                    at,
                    by: a.by,
                },
            )?;
            outln!(
                "verification {} of rig {} ({}) at {}",
                r.id,
                r.rig,
                if r.pass { "pass" } else { "fail" },
                r.at
            );
        }
    }
    Ok(())
}
