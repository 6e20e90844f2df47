//! `sync status|run`: the outbox and its delivery to the plant's PostgreSQL server
//! (docs/store.md, "Plant server").

use super::args;
use super::inspections::DbArg;
use crate::app::sync::{self as app_sync, SyncRunEvent, SyncRunOptions, SyncStatusReport};
use clap::{Args, Subcommand};
use std::time::Duration;

/// `sync ...`.
#[derive(Debug, Subcommand)]
pub enum SyncCommand {
    /// What waits in the outbox, the last error and the last delivery (no server contact).
    Status(StatusArgs),
    /// Deliver the outbox to the plant server (until empty with --once, else keep running).
    Run(RunArgs),
}

/// The plant server's URL.
#[derive(Debug, Clone, Args)]
pub struct UrlArg {
    /// The plant server: postgres://USER[:PASSWORD]@HOST[:PORT]/DATABASE (default: $THREADGAUGE_PLANT_URL).
    #[arg(long, value_parser = args::non_empty_string)]
    pub url: Option<String>,
}

/// `sync status`.
#[derive(Debug, Args)]
pub struct StatusArgs {
    /// The database.
    #[command(flatten)]
    pub db: DbArg,
    /// The plant server (shown only).
    #[command(flatten)]
    pub url: UrlArg,
    /// One JSON document.
    #[arg(long)]
    pub json: bool,
}

/// `sync run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// The database.
    #[command(flatten)]
    pub db: DbArg,
    /// The plant server.
    #[command(flatten)]
    pub url: UrlArg,
    /// Deliver until the outbox is empty, then exit (an unreachable server is an error).
    #[arg(long)]
    pub once: bool,
    /// Enqueue every stored inspection again first (after the plant database was restored).
    #[arg(long)]
    pub resend_all: bool,
    /// Outbox rows read at a time.
    #[arg(long, default_value_t = 100)]
    pub batch: usize,
    /// Seconds between looks at an empty outbox.
    #[arg(long, default_value_t = 5.0)]
    pub poll_s: f64,
    /// First wait in seconds after the server could not be reached (doubles after each failure).
    #[arg(long, default_value_t = 0.5)]
    pub backoff_s: f64,
    /// The longest wait in seconds between tries.
    #[arg(long, default_value_t = 60.0)]
    pub backoff_max_s: f64,
    /// Seconds a connection attempt may take.
    #[arg(long, default_value_t = 10.0)]
    pub connect_timeout_s: f64,
    /// JSON lines: one per event, then the summary.
    #[arg(long)]
    pub json: bool,
}

fn seconds(flag: &str, v: f64) -> anyhow::Result<Duration> {
    if !v.is_finite() || v <= 0.0 || v > 86_400.0 {
        anyhow::bail!("{flag} {v}: expected seconds, more than 0 and at most 86400");
    }
    Ok(Duration::from_secs_f64(v))
}

/// Runs a `sync` command.
pub fn run(cmd: SyncCommand) -> anyhow::Result<()> {
    match cmd {
        SyncCommand::Status(a) => status(a),
        SyncCommand::Run(a) => run_sync(a),
    }
}

fn print_status(s: &SyncStatusReport) -> anyhow::Result<()> {
    let o = &s.outbox;
    outln!(
        "outbox of {}: {} row(s) pending ({} inspection(s)), {} delivered",
        s.db,
        o.pending,
        o.pending_inspections,
        o.delivered
    );
    if let Some(t) = &o.oldest_pending_at {
        outln!(
            "oldest pending: enqueued {t}, {} failed attempt(s)",
            o.oldest_pending_attempts
        );
    }
    match (&o.last_attempt_at, &o.last_error) {
        (Some(t), Some(e)) => outln!("last error ({t}): {e}"),
        (None, Some(e)) => outln!("last error: {e}"),
        _ => {}
    }
    outln!(
        "last delivered: {}",
        o.last_delivered_at.as_deref().unwrap_or("never")
    );
    match &s.plant_url {
        Some(u) => outln!("plant server: {u}"),
        None => outln!(
            "plant server: none configured (--url or {})",
            app_sync::PLANT_URL_ENV
        ),
    }
    Ok(())
}

fn status(a: StatusArgs) -> anyhow::Result<()> {
    let db = a.db.path()?;
    let url = app_sync::plant_url(a.url.url.as_deref(), super::config()?);
    let s = app_sync::status(&db, url.as_deref())?;
    if a.json {
        outln!("{}", serde_json::to_string(&s)?);
        return Ok(());
    }
    print_status(&s)
}

fn run_sync(a: RunArgs) -> anyhow::Result<()> {
    let db = a.db.path()?;
    let url = app_sync::plant_url(a.url.url.as_deref(), super::config()?);
    let mut opts = SyncRunOptions::new(db.clone(), url.clone());
    opts.once = a.once;
    opts.resend_all = a.resend_all;
    opts.batch = a.batch;
    opts.poll = seconds("--poll-s", a.poll_s)?;
    opts.backoff_initial = seconds("--backoff-s", a.backoff_s)?;
    opts.backoff_max = seconds("--backoff-max-s", a.backoff_max_s)?;
    opts.connect_timeout = seconds("--connect-timeout-s", a.connect_timeout_s)?;
    let stop = crate::app::shutdown::stop_flag();
    let json = a.json;
    let mut print_error: Option<anyhow::Error> = None;
    let result = app_sync::run(&opts, &stop, &mut |ev| {
        let line = if json {
            serde_json::to_string(ev).map_err(anyhow::Error::from)
        } else {
            Ok(match ev {
                SyncRunEvent::Delivered { delivered: d, .. } => format!(
                    "delivered {} inspection(s) ({} already on the server), {} outbox row(s)",
                    d.inspections, d.already_there, d.rows
                ),
                SyncRunEvent::Retrying {
                    error,
                    failures,
                    retry_in_s,
                    pending,
                    ..
                } => format!(
                    "{error}; {pending} row(s) pending, kept in the outbox; retry {failures} in {retry_in_s:.1} s"
                ),
            })
        };
        let printed =
            line.and_then(|l| super::write_line(format_args!("{l}")).map_err(anyhow::Error::from));
        if let Err(e) = printed {
            // stdout is gone (or unprintable): stop delivering, say why at the end.
            print_error.get_or_insert(e);
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
        }
    });
    if let Some(e) = print_error {
        return Err(e);
    }
    let report = match result {
        Ok(r) => r,
        Err(e) => {
            if let Ok(s) = app_sync::status(&db, url.as_deref()) {
                eprintln!(
                    "sync: nothing was lost: {} outbox row(s) still pending in {}",
                    s.outbox.pending, s.db
                );
            }
            return Err(e.into());
        }
    };
    if json {
        outln!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    let t = &report.totals;
    if report.requeued > 0 {
        outln!("enqueued again: {} inspection(s)", report.requeued);
    }
    outln!(
        "delivered {} inspection(s) ({} already on the server), {} outbox row(s) to {} in {:.2} s; {} failed pass(es) retried",
        t.delivered.inspections,
        t.delivered.already_there,
        t.delivered.rows,
        report.plant_url,
        report.elapsed_s,
        t.failed_passes
    );
    outln!(
        "outbox: {} row(s) pending, {} delivered",
        report.outbox.pending,
        report.outbox.delivered
    );
    Ok(())
}
