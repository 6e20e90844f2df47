//! `sync status|run`: the rig's outbox and its delivery to the plant's PostgreSQL server
//! (docs/store.md, "Plant server"), as typed results.

use crate::store::sync::{self as plant, Plant, RunOptions, SyncError, SyncEvent};
use crate::store::{Store, StoreError};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

pub use crate::store::sync::{
    redact, Delivered, OutboxStatus, RunTotals, PLANT_SCHEMA_VERSION, PLANT_URL_ENV,
};

/// How long a writer or the delivery waits for the store's lock.
pub const DEFAULT_BUSY: Duration = Duration::from_secs(5);

/// The plant server's URL: `--url`, else `$THREADGAUGE_PLANT_URL`, else the config file's
/// `plant.url`; `None` when none is set.
pub fn plant_url(flag: Option<&str>, cfg: &crate::app::config::Config) -> Option<String> {
    cfg.plant_url(flag)
}

/// Errors of `sync`.
#[derive(Debug, thiserror::Error)]
pub enum SyncAppError {
    /// The store or the plant server.
    #[error(transparent)]
    Sync(#[from] SyncError),
    /// The rig's store.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// No plant server named.
    #[error(
        "no plant server: pass --url postgres://USER@HOST[:PORT]/DATABASE or set {PLANT_URL_ENV} or plant.url in the config file"
    )]
    NoUrl,
    /// Bad options.
    #[error("{0}")]
    Invalid(String),
}

/// `sync status`: what waits in the outbox, without contacting the server.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SyncStatusReport {
    /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
    pub format_version: u32,
    /// The rig's database.
    pub db: String,
    /// The plant server configured (password left out), if any.
    pub plant_url: Option<String>,
    /// The outbox.
    pub outbox: OutboxStatus,
}

/// `sync status`.
pub fn status(db: &Path, url: Option<&str>) -> Result<SyncStatusReport, SyncAppError> {
    let store = Store::open(db, DEFAULT_BUSY)?;
    Ok(SyncStatusReport {
        format_version: crate::app::output::format_version(),
        db: db.display().to_string(),
        plant_url: url.map(redact),
        outbox: store.outbox_status()?,
    })
}

/// What `sync run` is to do.
#[derive(Debug, Clone, PartialEq)]
pub struct SyncRunOptions {
    /// The rig's database.
    pub db: PathBuf,
    /// The plant server's URL (see [`plant_url`]).
    pub url: Option<String>,
    /// Deliver until the outbox is empty and return (else keep running).
    pub once: bool,
    /// Enqueue every stored inspection again first (after the plant database was restored).
    pub resend_all: bool,
    /// Outbox rows per batch.
    pub batch: usize,
    /// How often an empty outbox is looked at again.
    pub poll: Duration,
    /// First back-off while the server is unreachable.
    pub backoff_initial: Duration,
    /// The back-off's cap.
    pub backoff_max: Duration,
    /// How long a connection attempt may take.
    pub connect_timeout: Duration,
    /// The store's lock wait.
    pub busy: Duration,
}

impl SyncRunOptions {
    /// Defaults for a database and URL: keep running, batches of 100, poll every 5 s, back-off
    /// 0.5 s doubling to 60 s, connect timeout 10 s.
    pub fn new(db: PathBuf, url: Option<String>) -> SyncRunOptions {
        let d = RunOptions::default();
        SyncRunOptions {
            db,
            url,
            once: false,
            resend_all: false,
            batch: d.batch,
            poll: d.poll,
            backoff_initial: d.backoff_initial,
            backoff_max: d.backoff_max,
            connect_timeout: Duration::from_secs(10),
            busy: DEFAULT_BUSY,
        }
    }
}

/// One event of a running `sync run` (printed as it happens).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum SyncRunEvent {
    /// Inspections delivered.
    Delivered {
        /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
        format_version: u32,
        /// What was delivered.
        delivered: Delivered,
    },
    /// The server is unreachable or failed; the next try is after `retry_in_s`.
    Retrying {
        /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
        format_version: u32,
        /// Why.
        error: String,
        /// Failures in a row.
        failures: u32,
        /// Seconds to the next try.
        retry_in_s: f64,
        /// Outbox rows still pending.
        pending: u64,
    },
}

/// `sync run`: what was delivered.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SyncRunReport {
    /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
    pub format_version: u32,
    /// The rig's database.
    pub db: String,
    /// The plant server (password left out).
    pub plant_url: String,
    /// Rows enqueued again by `--resend-all`.
    pub requeued: usize,
    /// What was delivered, and the failed passes retried.
    pub totals: RunTotals,
    /// The outbox afterwards.
    pub outbox: OutboxStatus,
    /// Seconds it ran.
    pub elapsed_s: f64,
}

/// `sync run`: delivers the outbox to the plant server (until empty with `once`, else until
/// `stop` is set), reporting each pass through `on_event`.
pub fn run(
    opts: &SyncRunOptions,
    stop: &AtomicBool,
    on_event: &mut dyn FnMut(&SyncRunEvent),
) -> Result<SyncRunReport, SyncAppError> {
    let url = opts.url.as_deref().ok_or(SyncAppError::NoUrl)?;
    if opts.batch == 0 {
        return Err(SyncAppError::Invalid(
            "--batch: expected at least 1 outbox row per batch".into(),
        ));
    }
    let mut plant = Plant::new(url, opts.connect_timeout)?;
    let mut store = Store::open(&opts.db, opts.busy)?;
    let requeued = if opts.resend_all {
        store.outbox_requeue_all()?
    } else {
        0
    };
    let t0 = Instant::now();
    let run_opts = RunOptions {
        batch: opts.batch,
        once: opts.once,
        poll: opts.poll,
        backoff_initial: opts.backoff_initial,
        backoff_max: opts.backoff_max,
    };
    let fv = crate::app::output::format_version();
    let totals = plant::run(&mut store, &mut plant, &run_opts, stop, &mut |ev| {
        let e = match ev {
            SyncEvent::Delivered(d) => SyncRunEvent::Delivered {
                format_version: fv,
                delivered: **d,
            },
            SyncEvent::Retrying {
                error,
                failures,
                wait,
                pending,
            } => SyncRunEvent::Retrying {
                format_version: fv,
                error: error.to_string(),
                failures: *failures,
                retry_in_s: wait.as_secs_f64(),
                pending: *pending,
            },
        };
        on_event(&e);
    })?;
    Ok(SyncRunReport {
        format_version: fv,
        db: opts.db.display().to_string(),
        plant_url: plant.url().to_string(),
        requeued,
        totals,
        outbox: store.outbox_status()?,
        elapsed_s: t0.elapsed().as_secs_f64(),
    })
}
