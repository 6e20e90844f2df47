//! The plant server: a rig's store stays authoritative and pushes its finished inspections to
//! the plant's PostgreSQL server from the outbox (docs/store.md, "Plant server").
//!
//! Delivery is at least once: an outbox row is marked delivered in SQLite only after the
//! PostgreSQL transaction that stored its inspection committed, so a crash between the two sends
//! the inspection again, and the server's upserts by inspection UUID make that harmless. While
//! the server is unreachable the rig goes on recording (the outbox is in the same SQLite
//! transaction as the record) and the delivery loop backs off exponentially up to a cap.

use super::{classify, time, DispositionRecord, Store, StoreError, StoredInspection};
use postgres::config::SslMode;
use postgres::{Client, Config, NoTls};
use rusqlite::{params, OptionalExtension};
use serde::Serialize;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// The plant schema version this build writes (`threadgauge_schema.version`).
pub const PLANT_SCHEMA_VERSION: i64 = 2;
/// The environment variable naming the plant server when `--url` is not given.
pub const PLANT_URL_ENV: &str = "THREADGAUGE_PLANT_URL";

/// The plant schema's migrations: entry `n` takes a plant database from version `n` to `n + 1`
/// (version 0 is an empty database). Public so that a test can build an old plant database.
pub const PLANT_MIGRATIONS: [&str; 2] = [PLANT_V1, PLANT_V2];

/// Version 1: inspections (with their joint's details), elements and dispositions, each
/// keyed by the inspection's UUID, with the rig's name on every inspection.
const PLANT_V1: &str = r#"
CREATE TABLE inspections (
    uuid TEXT PRIMARY KEY,
    rig TEXT NOT NULL,
    supersedes TEXT,
    correction_reason TEXT,
    pipe_number TEXT NOT NULL,
    heat_lot TEXT, order_no TEXT, size TEXT, weight TEXT, grade TEXT, connection_type TEXT,
    end_kind TEXT NOT NULL,
    side TEXT,
    thread_form TEXT NOT NULL,
    spec_edition TEXT NOT NULL,
    tolerance_hash TEXT NOT NULL,
    calibration_id TEXT NOT NULL,
    verification_id BIGINT,
    operator TEXT NOT NULL,
    software_version TEXT NOT NULL,
    started_at TIMESTAMPTZ NOT NULL,
    finished_at TIMESTAMPTZ NOT NULL,
    verdict TEXT NOT NULL CHECK (verdict IN ('pass', 'fail', 'incomplete')),
    capture_dir TEXT NOT NULL,
    manifest_sha256 TEXT NOT NULL,
    override_reason TEXT,
    admission_note TEXT,
    recorded_at TIMESTAMPTZ NOT NULL,
    received_at TIMESTAMPTZ NOT NULL DEFAULT now()
);
CREATE INDEX inspections_rig_started ON inspections (rig, started_at);
CREATE TABLE elements (
    inspection TEXT NOT NULL REFERENCES inspections (uuid),
    seq BIGINT NOT NULL,
    element TEXT NOT NULL,
    position BIGINT, section BIGINT, z_from_mm DOUBLE PRECISION, z_to_mm DOUBLE PRECISION,
    value DOUBLE PRECISION NOT NULL, nominal DOUBLE PRECISION, lower DOUBLE PRECISION,
    upper DOUBLE PRECISION, uncertainty DOUBLE PRECISION,
    margin_low DOUBLE PRECISION, margin_high DOUBLE PRECISION, pass BOOLEAN,
    PRIMARY KEY (inspection, seq)
);
CREATE INDEX elements_element ON elements (element);
CREATE TABLE dispositions (
    inspection TEXT NOT NULL REFERENCES inspections (uuid),
    rig_seq BIGINT NOT NULL,
    disposition TEXT NOT NULL CHECK (disposition IN ('accepted', 'rejected', 're-thread', 'recheck')),
    by_name TEXT NOT NULL,
    at TIMESTAMPTZ NOT NULL,
    reason TEXT,
    received_at TIMESTAMPTZ NOT NULL DEFAULT now(),
    PRIMARY KEY (inspection, rig_seq)
);
"#;

/// Version 2: the replay summary as `jsonb`, and how often an inspection was delivered (a
/// second delivery only counts, it changes nothing recorded).
const PLANT_V2: &str = r#"
ALTER TABLE inspections
    ADD COLUMN summary_json JSONB,
    ADD COLUMN deliveries BIGINT NOT NULL DEFAULT 1,
    ADD COLUMN last_received_at TIMESTAMPTZ;
UPDATE inspections SET last_received_at = received_at;
ALTER TABLE inspections
    ALTER COLUMN last_received_at SET NOT NULL,
    ALTER COLUMN last_received_at SET DEFAULT now();
"#;

/// Key of the advisory lock that serialises plant migrations of rigs connecting at once.
const MIGRATION_LOCK: i64 = 0x5447_5359_4e43;

/// Errors of the plant server and its delivery.
#[derive(Debug, thiserror::Error)]
pub enum SyncError {
    /// The plant URL cannot be used.
    #[error("plant URL {url}: {reason}")]
    BadUrl {
        /// The URL, password left out.
        url: String,
        /// What is wrong, and what was expected.
        reason: String,
    },
    /// The server could not be reached, or refused or failed a step.
    #[error("plant server {url}: {what}: {reason}")]
    Server {
        /// The URL, password left out.
        url: String,
        /// The step that failed (connecting, migrating, storing inspection X).
        what: String,
        /// The server's or the network's reason.
        reason: String,
    },
    /// The server refused one inspection's data (a constraint or a value it cannot store); it
    /// stays pending and the others are delivered.
    #[error("plant server {url}: refused inspection {uuid}: {reason} (it stays in the outbox; the others are delivered)")]
    Refused {
        /// The URL, password left out.
        url: String,
        /// The inspection.
        uuid: String,
        /// The server's reason.
        reason: String,
    },
    /// The plant database was made by a newer threadgauge.
    #[error("plant server {url}: plant schema version {found} is newer than this program's {PLANT_SCHEMA_VERSION}: use a newer threadgauge on this rig (nothing was changed on the server)")]
    NewerSchema {
        /// The URL, password left out.
        url: String,
        /// The server's schema version.
        found: i64,
    },
    /// The rig's own store.
    #[error(transparent)]
    Store(#[from] StoreError),
}

impl SyncError {
    /// True when trying again later may succeed (server down, network, a busy store); false
    /// for a bad URL, a newer plant schema or a damaged store, which need a person.
    pub fn is_transient(&self) -> bool {
        match self {
            SyncError::Server { .. } | SyncError::Refused { .. } => true,
            SyncError::Store(e) => e.is_transient(),
            SyncError::BadUrl { .. } | SyncError::NewerSchema { .. } => false,
        }
    }
}

/// The URL with its password replaced by `***` (URL and `key=value` forms), for messages.
pub fn redact(url: &str) -> String {
    if let Some(scheme_end) = url.find("://") {
        let rest = &url[scheme_end + 3..];
        let auth_end = rest.find(['/', '?']).unwrap_or(rest.len());
        let (authority, tail) = rest.split_at(auth_end);
        let authority = match authority.rfind('@') {
            Some(at) => {
                let (user_info, host) = authority.split_at(at);
                match user_info.split_once(':') {
                    Some((user, _)) => format!("{user}:***{host}"),
                    None => authority.to_string(),
                }
            }
            None => authority.to_string(),
        };
        let tail = redact_query(tail);
        return format!("{}{authority}{tail}", &url[..scheme_end + 3]);
    }
    // key=value form: password=secret or password='se cret'.
    let mut out = String::new();
    let mut rest = url;
    while let Some(i) = rest.find("password") {
        let (before, after) = rest.split_at(i);
        out.push_str(before);
        let after_key = &after["password".len()..];
        let trimmed = after_key.trim_start();
        let at_word_start = before.is_empty() || before.ends_with(char::is_whitespace);
        match trimmed.strip_prefix('=') {
            Some(v) if at_word_start => {
                let v = v.trim_start();
                let end = if let Some(q) = v.strip_prefix('\'') {
                    q.find('\'').map_or(v.len(), |e| e + 2)
                } else {
                    v.find(char::is_whitespace).unwrap_or(v.len())
                };
                out.push_str("password=***");
                rest = &v[end..];
            }
            _ => {
                out.push_str("password");
                rest = after_key;
            }
        }
    }
    out.push_str(rest);
    out
}

fn redact_query(tail: &str) -> String {
    let Some((path, query)) = tail.split_once('?') else {
        return tail.to_string();
    };
    let parts: Vec<String> = query
        .split('&')
        .map(|kv| match kv.split_once('=') {
            Some(("password", _)) => "password=***".to_string(),
            _ => kv.to_string(),
        })
        .collect();
    format!("{path}?{}", parts.join("&"))
}

/// The reason of a PostgreSQL error with its causes (the client's own text says little).
fn reason(e: &postgres::Error) -> String {
    if let Some(db) = e.as_db_error() {
        let mut s = format!("{} {}: {}", db.severity(), db.code().code(), db.message());
        if let Some(d) = db.detail() {
            s.push_str(&format!(" ({d})"));
        }
        return s;
    }
    let mut s = e.to_string();
    let mut src = std::error::Error::source(e);
    while let Some(c) = src {
        let t = c.to_string();
        if !s.ends_with(&t) {
            s.push_str(": ");
            s.push_str(&t);
        }
        src = c.source();
    }
    s
}

/// A row of the outbox.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OutboxRow {
    /// Row id (delivery order).
    pub id: i64,
    /// `inspection` or `disposition`.
    pub kind: String,
    /// The inspection's UUID.
    pub inspection: String,
    /// The disposition's row id, for a disposition.
    pub disposition_id: Option<i64>,
    /// When it was enqueued.
    pub enqueued_at: String,
    /// Delivery attempts that failed or succeeded.
    pub attempts: i64,
    /// When delivered (none: pending).
    pub delivered_at: Option<String>,
}

/// What the outbox holds.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct OutboxStatus {
    /// Rows waiting to be delivered.
    pub pending: u64,
    /// Inspections those rows belong to.
    pub pending_inspections: u64,
    /// Rows delivered.
    pub delivered: u64,
    /// When the oldest pending row was enqueued.
    pub oldest_pending_at: Option<String>,
    /// Failed attempts of the oldest pending row (how long the back-off has been going on).
    pub oldest_pending_attempts: u64,
    /// The last failed attempt of a pending row: when.
    pub last_attempt_at: Option<String>,
    /// The last failed attempt of a pending row: why.
    pub last_error: Option<String>,
    /// When the last row was delivered.
    pub last_delivered_at: Option<String>,
}

impl Store {
    fn has_outbox(&self) -> Result<bool, StoreError> {
        self.conn
            .query_row(
                "SELECT EXISTS (SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'outbox')",
                [],
                |r| r.get(0),
            )
            .map_err(|e| self.sql(e))
    }

    fn need_outbox(&self) -> Result<(), StoreError> {
        if self.has_outbox()? {
            Ok(())
        } else {
            Err(StoreError::Invalid(format!(
                "database {}: opened at schema version 1, which has no outbox",
                self.path.display()
            )))
        }
    }

    /// The outbox's counts, oldest pending row, last error and last delivery.
    pub fn outbox_status(&self) -> Result<OutboxStatus, StoreError> {
        self.need_outbox()?;
        let e = |e| self.sql(e);
        let (pending, pending_inspections, delivered, last_delivered_at): (
            i64,
            i64,
            i64,
            Option<String>,
        ) = self
            .conn
            .query_row(
                "SELECT COUNT(*) FILTER (WHERE delivered_at IS NULL),
                        COUNT(DISTINCT inspection) FILTER (WHERE delivered_at IS NULL),
                        COUNT(delivered_at), MAX(delivered_at) FROM outbox",
                [],
                |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)),
            )
            .map_err(e)?;
        let oldest: Option<(String, i64)> = self
            .conn
            .query_row(
                "SELECT enqueued_at, attempts FROM outbox WHERE delivered_at IS NULL ORDER BY id LIMIT 1",
                [],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .optional()
            .map_err(e)?;
        let last: Option<(Option<String>, Option<String>)> = self
            .conn
            .query_row(
                "SELECT last_attempt_at, last_error FROM outbox WHERE delivered_at IS NULL AND last_error IS NOT NULL ORDER BY last_attempt_at DESC, id LIMIT 1",
                [],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .optional()
            .map_err(e)?;
        let (last_attempt_at, last_error) = last.unwrap_or_default();
        Ok(OutboxStatus {
            pending: pending.max(0) as u64,
            pending_inspections: pending_inspections.max(0) as u64,
            delivered: delivered.max(0) as u64,
            oldest_pending_at: oldest.as_ref().map(|o| o.0.clone()),
            oldest_pending_attempts: oldest.map_or(0, |o| o.1.max(0) as u64),
            last_attempt_at,
            last_error,
            last_delivered_at,
        })
    }

    /// The oldest `limit` pending rows of the outbox, in delivery order.
    pub fn outbox_pending(&self, limit: usize) -> Result<Vec<OutboxRow>, StoreError> {
        self.outbox_pending_after(0, limit)
    }

    /// The oldest `limit` pending rows of the outbox after row `after`, in delivery order.
    pub fn outbox_pending_after(
        &self,
        after: i64,
        limit: usize,
    ) -> Result<Vec<OutboxRow>, StoreError> {
        self.need_outbox()?;
        let mut st = self
            .conn
            .prepare_cached(
                "SELECT id, kind, inspection, disposition_id, enqueued_at, attempts, delivered_at
                 FROM outbox WHERE delivered_at IS NULL AND id > ?1 ORDER BY id LIMIT ?2",
            )
            .map_err(|e| self.sql(e))?;
        let rows = st
            .query_map(params![after, limit.min(i64::MAX as usize) as i64], |r| {
                Ok(OutboxRow {
                    id: r.get(0)?,
                    kind: r.get(1)?,
                    inspection: r.get(2)?,
                    disposition_id: r.get(3)?,
                    enqueued_at: r.get(4)?,
                    attempts: r.get(5)?,
                    delivered_at: r.get(6)?,
                })
            })
            .map_err(|e| self.sql(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.sql(e))
    }

    /// Marks outbox rows delivered (call only after the server committed them).
    pub fn outbox_mark_delivered(&mut self, ids: &[i64]) -> Result<(), StoreError> {
        let path = self.path.clone();
        let c = |e| classify(&path, e);
        let now = time::now();
        let tx = self.conn.transaction().map_err(c)?;
        {
            let mut st = tx
                .prepare_cached(
                    "UPDATE outbox SET delivered_at = ?1, attempts = attempts + 1 WHERE id = ?2 AND delivered_at IS NULL",
                )
                .map_err(c)?;
            for id in ids {
                st.execute(params![now, id]).map_err(c)?;
            }
        }
        tx.commit().map_err(c)
    }

    /// Records a failed delivery attempt of outbox rows (they stay pending).
    pub fn outbox_record_failure(&mut self, ids: &[i64], error: &str) -> Result<(), StoreError> {
        let path = self.path.clone();
        let c = |e| classify(&path, e);
        let now = time::now();
        let tx = self.conn.transaction().map_err(c)?;
        {
            let mut st = tx
                .prepare_cached(
                    "UPDATE outbox SET attempts = attempts + 1, last_attempt_at = ?1, last_error = ?2 WHERE id = ?3 AND delivered_at IS NULL",
                )
                .map_err(c)?;
            for id in ids {
                st.execute(params![now, error, id]).map_err(c)?;
            }
        }
        tx.commit().map_err(c)
    }

    /// Enqueues every stored inspection again (e.g. after the plant database was restored from
    /// a backup); the server's upserts keep one copy of each. Returns the rows enqueued.
    pub fn outbox_requeue_all(&mut self) -> Result<usize, StoreError> {
        self.need_outbox()?;
        self.conn
            .execute(
                "INSERT INTO outbox (kind, inspection, enqueued_at)
                 SELECT 'inspection', uuid, ?1 FROM inspections ORDER BY started_at, recorded_at",
                [time::now()],
            )
            .map_err(|e| self.sql(e))
    }

    /// The dispositions of an inspection with their row ids, in the order recorded.
    fn dispositions_with_ids(
        &self,
        uuid: &str,
    ) -> Result<Vec<(i64, DispositionRecord)>, StoreError> {
        let mut st = self
            .conn
            .prepare_cached("SELECT id FROM dispositions WHERE inspection = ?1 ORDER BY at, id")
            .map_err(|e| self.sql(e))?;
        let ids: Vec<i64> = st
            .query_map([uuid], |r| r.get(0))
            .and_then(|rows| rows.collect())
            .map_err(|e| self.sql(e))?;
        let recs = self.dispositions(uuid)?;
        Ok(ids.into_iter().zip(recs).collect())
    }
}

/// An inspection as it is pushed: the record, its dispositions with the rig's row ids.
#[derive(Debug, Clone, PartialEq)]
pub struct Outgoing {
    /// The inspection read back from the store.
    pub inspection: StoredInspection,
    /// Its dispositions with their row ids in the rig's store (the key on the server).
    pub dispositions: Vec<(i64, DispositionRecord)>,
    /// The inspection's own outbox row is among those pushed (a push for a new disposition
    /// only does not count as a delivery of the inspection).
    pub counts_as_delivery: bool,
}

/// Reads what is pushed for one inspection (`counts_as_delivery`: its own outbox row is pushed).
pub fn outgoing(
    store: &Store,
    uuid: &str,
    counts_as_delivery: bool,
) -> Result<Outgoing, StoreError> {
    let inspection = store.inspection(uuid)?.ok_or_else(|| {
        StoreError::NotFound(format!(
            "outbox of {}: inspection {uuid} is not in the store",
            store.path.display()
        ))
    })?;
    let dispositions = store.dispositions_with_ids(uuid)?;
    Ok(Outgoing {
        inspection,
        dispositions,
        counts_as_delivery,
    })
}

/// A connection to the plant server (connected, and its schema migrated, when first used and
/// again after a failure).
pub struct Plant {
    shown: String,
    config: Config,
    client: Option<Client>,
}

impl Plant {
    /// Checks the URL (`postgres://user:password@host:port/db` or `host=... dbname=...`);
    /// connects later. `sslmode=require` is refused: this build has no TLS.
    pub fn new(url: &str, connect_timeout: Duration) -> Result<Plant, SyncError> {
        let shown = redact(url);
        if url.trim().is_empty() {
            return Err(SyncError::BadUrl {
                url: shown,
                reason: "empty: expected postgres://USER[:PASSWORD]@HOST[:PORT]/DATABASE".into(),
            });
        }
        let mut config: Config = url.parse().map_err(|e: postgres::Error| SyncError::BadUrl {
            url: shown.clone(),
            reason: format!(
                "{}: expected postgres://USER[:PASSWORD]@HOST[:PORT]/DATABASE or key=value pairs (host=H port=P user=U dbname=D)",
                reason(&e)
            ),
        })?;
        if config.get_ssl_mode() == SslMode::Require {
            return Err(SyncError::BadUrl {
                url: shown,
                reason: "sslmode=require: this build has no TLS; use sslmode=disable or prefer (a plant network or an SSH/stunnel tunnel)".into(),
            });
        }
        if config.get_hosts().is_empty() {
            return Err(SyncError::BadUrl {
                url: shown,
                reason: "no host: expected postgres://USER@HOST[:PORT]/DATABASE".into(),
            });
        }
        if config.get_connect_timeout().is_none() {
            config.connect_timeout(connect_timeout);
        }
        // A cable pulled mid-transaction fails the push within half a minute rather than
        // after TCP's retransmissions (a quarter of an hour).
        if config.get_tcp_user_timeout().is_none() {
            config.tcp_user_timeout(Duration::from_secs(30));
        }
        config.application_name("threadgauge");
        Ok(Plant {
            shown,
            config,
            client: None,
        })
    }

    /// The URL, password left out.
    pub fn url(&self) -> &str {
        &self.shown
    }

    fn err(&self, what: impl Into<String>, e: &postgres::Error) -> SyncError {
        SyncError::Server {
            url: self.shown.clone(),
            what: what.into(),
            reason: reason(e),
        }
    }

    /// Connects (if not connected) and migrates the plant schema; returns its version.
    pub fn connect(&mut self) -> Result<i64, SyncError> {
        if let Some(c) = &self.client {
            if !c.is_closed() {
                return Ok(PLANT_SCHEMA_VERSION);
            }
        }
        self.client = None;
        let mut client = self
            .config
            .connect(NoTls)
            .map_err(|e| self.err("cannot connect", &e))?;
        migrate_plant(&mut client, &self.shown)?;
        self.client = Some(client);
        Ok(PLANT_SCHEMA_VERSION)
    }

    /// Forgets the connection (after a failure: the next use connects again).
    pub fn disconnect(&mut self) {
        self.client = None;
    }

    /// Stores one inspection with its elements and dispositions in one transaction; an
    /// inspection already there is counted (`deliveries`) and its missing dispositions added,
    /// nothing else changes. Returns true when it was new on the server.
    pub fn push(&mut self, out: &Outgoing) -> Result<bool, SyncError> {
        self.connect()?;
        let shown = self.shown.clone();
        let uuid = out.inspection.record.uuid.clone();
        let Some(client) = self.client.as_mut() else {
            return Err(SyncError::Server {
                url: shown,
                what: "cannot connect".into(),
                reason: "no connection".into(),
            });
        };
        let result = push_in(client, out);
        match result {
            Ok(new) => Ok(new),
            Err(e) => {
                // SQLSTATE classes 22 (data exception) and 23 (integrity constraint): this
                // inspection's data, not the server's state; the connection is still good.
                let class = e
                    .code()
                    .map(|c| c.code().get(..2).unwrap_or("").to_string());
                if matches!(class.as_deref(), Some("22") | Some("23")) && !e.is_closed() {
                    return Err(SyncError::Refused {
                        url: shown,
                        uuid,
                        reason: reason(&e),
                    });
                }
                self.client = None;
                Err(SyncError::Server {
                    url: shown,
                    what: format!("storing inspection {uuid}"),
                    reason: reason(&e),
                })
            }
        }
    }
}

/// Creates or migrates the plant schema (under an advisory lock, in one transaction).
fn migrate_plant(client: &mut Client, shown: &str) -> Result<(), SyncError> {
    let err = |what: &str, e: postgres::Error| SyncError::Server {
        url: shown.to_string(),
        what: what.to_string(),
        reason: reason(&e),
    };
    let mut tx = client
        .transaction()
        .map_err(|e| err("migrating the plant schema", e))?;
    tx.execute("SELECT pg_advisory_xact_lock($1)", &[&MIGRATION_LOCK])
        .map_err(|e| err("migrating the plant schema (lock)", e))?;
    tx.batch_execute("CREATE TABLE IF NOT EXISTS threadgauge_schema (version BIGINT NOT NULL)")
        .map_err(|e| err("creating threadgauge_schema", e))?;
    let found: Option<i64> = tx
        .query_opt("SELECT max(version) FROM threadgauge_schema", &[])
        .map_err(|e| err("reading threadgauge_schema", e))?
        .and_then(|r| r.get(0));
    let found = found.unwrap_or(0);
    if found > PLANT_SCHEMA_VERSION {
        return Err(SyncError::NewerSchema {
            url: shown.to_string(),
            found,
        });
    }
    if found == PLANT_SCHEMA_VERSION {
        return tx
            .commit()
            .map_err(|e| err("migrating the plant schema", e));
    }
    for (from, ddl) in PLANT_MIGRATIONS.iter().enumerate().skip(found as usize) {
        tx.batch_execute(ddl).map_err(|e| {
            err(
                &format!(
                    "migrating the plant schema from version {from} to {}",
                    from + 1
                ),
                e,
            )
        })?;
    }
    tx.execute("DELETE FROM threadgauge_schema", &[])
        .and_then(|_| {
            tx.execute(
                "INSERT INTO threadgauge_schema (version) VALUES ($1)",
                &[&PLANT_SCHEMA_VERSION],
            )
        })
        .map_err(|e| err("writing threadgauge_schema", e))?;
    tx.commit()
        .map_err(|e| err("migrating the plant schema", e))?;
    tracing::info!(
        "plant server {shown}: schema migrated from version {found} to {PLANT_SCHEMA_VERSION}"
    );
    Ok(())
}

fn push_in(client: &mut Client, out: &Outgoing) -> Result<bool, postgres::Error> {
    let s = &out.inspection;
    let r = &s.record;
    let j = &r.joint;
    let mut tx = client.transaction()?;
    let row = tx.query_one(
        "INSERT INTO inspections (uuid, rig, supersedes, correction_reason, pipe_number, heat_lot, order_no, size, weight, grade, connection_type,
             end_kind, side, thread_form, spec_edition, tolerance_hash, calibration_id, verification_id, operator, software_version,
             started_at, finished_at, verdict, capture_dir, manifest_sha256, override_reason, admission_note, recorded_at, summary_json)
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15, $16, $17, $18, $19, $20,
             $21::text::timestamptz, $22::text::timestamptz, $23, $24, $25, $26, $27, $28::text::timestamptz, $29::text::jsonb)
         ON CONFLICT (uuid) DO UPDATE SET deliveries = inspections.deliveries + $30, last_received_at = now(),
             summary_json = COALESCE(inspections.summary_json, EXCLUDED.summary_json)
         RETURNING (xmax = 0)",
        &[
            &r.uuid,
            &r.rig,
            &r.supersedes,
            &r.correction_reason,
            &j.pipe_number,
            &j.heat_lot,
            &j.order,
            &j.size,
            &j.weight,
            &j.grade,
            &j.connection_type,
            &r.end,
            &r.side,
            &r.thread_form,
            &r.spec_edition,
            &r.tolerance_hash,
            &r.calibration_id,
            &r.verification_id,
            &r.operator,
            &r.software_version,
            &r.started_at,
            &r.finished_at,
            &r.verdict.as_str(),
            &r.capture_dir,
            &r.manifest_sha256,
            &r.override_reason,
            &r.admission_note,
            &s.recorded_at,
            &r.summary_json,
            &i64::from(out.counts_as_delivery),
        ],
    )?;
    // xmax is 0 on a row this statement inserted, not on one it updated.
    let new: bool = row.get(0);
    if new {
        let st = tx.prepare(
            "INSERT INTO elements (inspection, seq, element, position, section, z_from_mm, z_to_mm, value, nominal, lower, upper, uncertainty, margin_low, margin_high, pass)
             VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15)
             ON CONFLICT (inspection, seq) DO NOTHING",
        )?;
        for (i, e) in r.elements.iter().enumerate() {
            let position = e.position.map(i64::from);
            let section = e.section.map(i64::from);
            tx.execute(
                &st,
                &[
                    &r.uuid,
                    &(i as i64),
                    &e.element,
                    &position,
                    &section,
                    &e.z_from_mm,
                    &e.z_to_mm,
                    &e.value,
                    &e.nominal,
                    &e.lower,
                    &e.upper,
                    &e.uncertainty,
                    &e.margin_low,
                    &e.margin_high,
                    &e.pass,
                ],
            )?;
        }
    }
    if !out.dispositions.is_empty() {
        let st = tx.prepare(
            "INSERT INTO dispositions (inspection, rig_seq, disposition, by_name, at, reason)
             VALUES ($1, $2, $3, $4, $5::text::timestamptz, $6)
             ON CONFLICT (inspection, rig_seq) DO NOTHING",
        )?;
        for (id, d) in &out.dispositions {
            tx.execute(
                &st,
                &[
                    &d.inspection,
                    id,
                    &d.disposition.as_str(),
                    &d.by,
                    &d.at,
                    &d.reason,
                ],
            )?;
        }
    }
    tx.commit()?;
    Ok(new)
}

/// What a delivery did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct Delivered {
    /// Inspections stored on the server (each with its elements and dispositions).
    pub inspections: u64,
    /// Of those, already on the server (delivered before: a repeat is harmless).
    pub already_there: u64,
    /// Outbox rows marked delivered.
    pub rows: u64,
}

impl Delivered {
    fn add(&mut self, o: Delivered) {
        self.inspections += o.inspections;
        self.already_there += o.already_there;
        self.rows += o.rows;
    }
}

/// Delivers the outbox until it is empty, `batch` rows at a time, one server transaction per
/// inspection, each marked delivered after its commit. Adds what it delivered to `done`. An
/// unreachable or failing server stops the delivery; an inspection the server refuses is left
/// pending and the others go on (the pass then ends with its error). Every failure is recorded
/// on the rows not delivered.
pub fn deliver(
    store: &mut Store,
    plant: &mut Plant,
    batch: usize,
    done: &mut Delivered,
) -> Result<(), SyncError> {
    let batch = batch.max(1);
    let mut cursor = 0i64;
    let mut refused: Vec<String> = Vec::new();
    let mut first_refusal: Option<SyncError> = None;
    loop {
        let rows = store.outbox_pending_after(cursor, batch)?;
        let Some(last) = rows.last() else {
            return match first_refusal {
                Some(e) => Err(e),
                None => Ok(()),
            };
        };
        cursor = last.id;
        // Group by inspection, in the order of each inspection's first row.
        let mut groups: Vec<(String, Vec<i64>, bool)> = Vec::new();
        for r in &rows {
            let own = r.kind == "inspection";
            match groups.iter_mut().find(|g| g.0 == r.inspection) {
                Some(g) => {
                    g.1.push(r.id);
                    g.2 |= own;
                }
                None => groups.push((r.inspection.clone(), vec![r.id], own)),
            }
        }
        for (i, (uuid, ids, own)) in groups.iter().enumerate() {
            if refused.contains(uuid) {
                continue;
            }
            let attempt = outgoing(store, uuid, *own)
                .map_err(SyncError::from)
                .and_then(|out| plant.push(&out));
            match attempt {
                Ok(new) => {
                    store.outbox_mark_delivered(ids)?;
                    done.add(Delivered {
                        inspections: 1,
                        already_there: u64::from(!new),
                        rows: ids.len() as u64,
                    });
                }
                Err(e @ SyncError::Refused { .. }) => {
                    tracing::warn!("{e}");
                    store.outbox_record_failure(ids, &e.to_string())?;
                    refused.push(uuid.clone());
                    first_refusal.get_or_insert(e);
                }
                Err(e) => {
                    let rest: Vec<i64> = groups[i..].iter().flat_map(|g| g.1.clone()).collect();
                    if let Err(se) = store.outbox_record_failure(&rest, &e.to_string()) {
                        tracing::warn!("could not record the failed delivery: {se}");
                    }
                    return Err(e);
                }
            }
        }
    }
}

/// Exponential back-off: `initial`, doubled after every failure, at most `max`.
#[derive(Debug, Clone, PartialEq)]
pub struct Backoff {
    /// The first wait.
    pub initial: Duration,
    /// The cap.
    pub max: Duration,
    failures: u32,
}

impl Backoff {
    /// A back-off starting at `initial` and capped at `max`.
    pub fn new(initial: Duration, max: Duration) -> Backoff {
        Backoff {
            initial,
            max: max.max(initial),
            failures: 0,
        }
    }
    /// The wait after one more failure.
    pub fn next_wait(&mut self) -> Duration {
        let factor = 2u32.saturating_pow(self.failures.min(30));
        self.failures = self.failures.saturating_add(1);
        self.initial.saturating_mul(factor).min(self.max)
    }
    /// Failures in a row so far.
    pub fn failures(&self) -> u32 {
        self.failures
    }
    /// After a success.
    pub fn reset(&mut self) {
        self.failures = 0;
    }
}

/// How `run` delivers.
#[derive(Debug, Clone, PartialEq)]
pub struct RunOptions {
    /// Outbox rows read at a time.
    pub batch: usize,
    /// Deliver until the outbox is empty and return (an unreachable server is an error);
    /// otherwise keep delivering, backing off while the server is unreachable.
    pub once: bool,
    /// How often an empty outbox is looked at again.
    pub poll: Duration,
    /// The back-off while the server is unreachable.
    pub backoff_initial: Duration,
    /// Its cap.
    pub backoff_max: Duration,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            batch: 100,
            once: false,
            poll: Duration::from_secs(5),
            backoff_initial: Duration::from_millis(500),
            backoff_max: Duration::from_secs(60),
        }
    }
}

/// What `run` reports as it goes.
#[derive(Debug)]
pub enum SyncEvent<'a> {
    /// Inspections were delivered in one pass.
    Delivered(&'a Delivered),
    /// A pass failed; the next try is after `wait`.
    Retrying {
        /// Why.
        error: &'a SyncError,
        /// Failures in a row.
        failures: u32,
        /// The back-off before the next try.
        wait: Duration,
        /// Rows still pending.
        pending: u64,
    },
}

/// What `run` did in all.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct RunTotals {
    /// Everything delivered.
    pub delivered: Delivered,
    /// Passes that failed (server unreachable) and were retried.
    pub failed_passes: u64,
}

fn sleep_unless(stop: &AtomicBool, d: Duration) {
    let end = Instant::now() + d;
    while !stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        if now >= end {
            return;
        }
        std::thread::sleep((end - now).min(Duration::from_millis(50)));
    }
}

/// The delivery loop: delivers the outbox; with `once` returns when it is empty (or with the
/// first error), otherwise keeps going until `stop` is set, backing off while the server is
/// unreachable and retrying. Errors a person must fix (a bad URL, a newer plant schema, a
/// damaged store) end it in either mode.
pub fn run(
    store: &mut Store,
    plant: &mut Plant,
    opts: &RunOptions,
    stop: &AtomicBool,
    on_event: &mut dyn FnMut(&SyncEvent<'_>),
) -> Result<RunTotals, SyncError> {
    let mut totals = RunTotals::default();
    let mut backoff = Backoff::new(opts.backoff_initial, opts.backoff_max);
    while !stop.load(Ordering::Relaxed) {
        let mut pass = Delivered::default();
        let result = deliver(store, plant, opts.batch, &mut pass);
        totals.delivered.add(pass);
        if pass.rows > 0 {
            on_event(&SyncEvent::Delivered(&pass));
        }
        match result {
            Ok(()) => {
                backoff.reset();
                if opts.once {
                    break;
                }
                sleep_unless(stop, opts.poll);
            }
            Err(e) if opts.once || !e.is_transient() => return Err(e),
            Err(e) => {
                plant.disconnect();
                totals.failed_passes += 1;
                let wait = backoff.next_wait();
                let pending = store.outbox_status().map(|s| s.pending).unwrap_or(0);
                on_event(&SyncEvent::Retrying {
                    error: &e,
                    failures: backoff.failures(),
                    wait,
                    pending,
                });
                sleep_unless(stop, wait);
            }
        }
    }
    Ok(totals)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passwords_are_left_out_of_urls() {
        assert_eq!(
            redact("postgres://tg:s3cret@plant.local:5432/qa?sslmode=disable"),
            "postgres://tg:***@plant.local:5432/qa?sslmode=disable"
        );
        assert_eq!(
            redact("postgresql://tg@plant/qa?password=x&user=tg"),
            "postgresql://tg@plant/qa?password=***&user=tg"
        );
        assert_eq!(
            redact("host=plant password='a b' dbname=qa"),
            "host=plant password=*** dbname=qa"
        );
        assert_eq!(
            redact("host=plant password=abc dbname=qa"),
            "host=plant password=*** dbname=qa"
        );
        assert_eq!(redact("host=plant dbname=qa"), "host=plant dbname=qa");
    }

    #[test]
    fn backoff_doubles_up_to_its_cap_and_resets() {
        let mut b = Backoff::new(Duration::from_millis(500), Duration::from_secs(3));
        let waits: Vec<u128> = (0..6).map(|_| b.next_wait().as_millis()).collect();
        assert_eq!(waits, vec![500, 1000, 2000, 3000, 3000, 3000]);
        assert_eq!(b.failures(), 6);
        b.reset();
        assert_eq!(b.next_wait().as_millis(), 500);
    }

    #[test]
    fn bad_urls_are_refused_with_what_was_expected() {
        let t = Duration::from_secs(1);
        for (url, says) in [
            ("", "empty"),
            ("postgres://tg:pw@host:notaport/db", "expected postgres://"),
            ("postgres://tg:pw@host/db?sslmode=require", "no TLS"),
            ("mysql://x", "expected postgres://"),
        ] {
            match Plant::new(url, t) {
                Err(e @ SyncError::BadUrl { .. }) => {
                    let m = e.to_string();
                    assert!(m.contains(says), "{url}: {m}");
                    assert!(!m.contains(":pw@"), "{m}");
                }
                Err(e) => panic!("{url}: {e}"),
                Ok(_) => panic!("{url}: accepted"),
            }
        }
        assert!(Plant::new("postgres://tg@127.0.0.1:5/db", t).is_ok());
    }
}
