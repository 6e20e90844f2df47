//! A real PostgreSQL server for the plant-server tests: `initdb` into a temporary directory,
//! `postgres` on 127.0.0.1 and a free port with its unix socket in that directory, stopped
//! (and the directory removed) when dropped. As root it runs as the `postgres` system user,
//! since PostgreSQL refuses to run as root. Without the server binaries the test fails and
//! says to run scripts/test-all (which installs Debian's postgresql package).
#![allow(dead_code)]

use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

/// Where the binaries may be named explicitly.
pub const BINDIR_ENV: &str = "THREADGAUGE_PG_BINDIR";

/// A running (or stopped) test server.
pub struct PgServer {
    dir: tempfile::TempDir,
    bindir: PathBuf,
    port: u16,
    as_postgres_user: bool,
    running: bool,
}

/// The directory holding initdb, pg_ctl and postgres.
fn bindir() -> PathBuf {
    let has = |d: &Path| {
        ["initdb", "pg_ctl", "postgres"]
            .iter()
            .all(|b| d.join(b).is_file())
    };
    if let Some(d) = std::env::var_os(BINDIR_ENV) {
        let d = PathBuf::from(d);
        assert!(
            has(&d),
            "${BINDIR_ENV}={}: no initdb, pg_ctl and postgres there (unset it, and run scripts/test-all to install Debian's postgresql package)",
            d.display()
        );
        return d;
    }
    let mut found: Vec<(u32, PathBuf)> = std::fs::read_dir("/usr/lib/postgresql")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let v: u32 = e.file_name().to_str()?.parse().ok()?;
            let d = e.path().join("bin");
            has(&d).then_some((v, d))
        })
        .collect();
    found.sort();
    match found.pop() {
        Some((_, d)) => d,
        None => panic!(
            "PostgreSQL server binaries (initdb, pg_ctl, postgres) not found in /usr/lib/postgresql/*/bin \
             or ${BINDIR_ENV}: run scripts/test-all, which installs Debian's postgresql package"
        ),
    }
}

fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind a free port");
    l.local_addr().expect("local address").port()
}

fn check(what: &str, out: std::io::Result<Output>) -> Output {
    let out = out.unwrap_or_else(|e| panic!("{what}: cannot run: {e}"));
    assert!(
        out.status.success(),
        "{what}: {}\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

impl PgServer {
    /// initdb and start a server.
    pub fn start() -> PgServer {
        let bindir = bindir();
        let dir = tempfile::tempdir().expect("tempdir");
        let root = std::fs::metadata("/proc/self")
            .map(|m| m.uid() == 0)
            .unwrap_or(false);
        if root {
            check(
                "chown the test server's directory to postgres",
                Command::new("chown")
                    .arg("postgres:postgres")
                    .arg(dir.path())
                    .output(),
            );
        }
        let s = PgServer {
            dir,
            bindir,
            port: free_port(),
            as_postgres_user: root,
            running: false,
        };
        let data = s.data();
        let mut c = s.command("initdb");
        c.arg("-D").arg(&data).args([
            "-U",
            "tg",
            "--auth=trust",
            "-E",
            "UTF8",
            "--no-sync",
            "--locale=C",
        ]);
        check("initdb", c.output());
        let mut s = s;
        s.resume();
        s
    }

    fn data(&self) -> PathBuf {
        self.dir.path().join("data")
    }

    fn command(&self, bin: &str) -> Command {
        let exe = self.bindir.join(bin);
        let mut c = if self.as_postgres_user {
            let mut c = Command::new("runuser");
            c.args(["-u", "postgres", "--"]).arg(exe);
            c
        } else {
            Command::new(exe)
        };
        c.current_dir(self.dir.path());
        c
    }

    /// The port it listens on.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// The URL of a database on it (user `tg`, no password: trust).
    pub fn url(&self, db: &str) -> String {
        format!("postgres://tg@127.0.0.1:{}/{db}", self.port)
    }

    /// A client of a database on it.
    pub fn client(&self, db: &str) -> postgres::Client {
        postgres::Client::connect(&self.url(db), postgres::NoTls)
            .unwrap_or_else(|e| panic!("connect to {}: {e}", self.url(db)))
    }

    /// Creates a database; returns its URL.
    pub fn create_db(&self, name: &str) -> String {
        self.client("postgres")
            .batch_execute(&format!("CREATE DATABASE {name}"))
            .unwrap_or_else(|e| panic!("create database {name}: {e}"));
        self.url(name)
    }

    /// Stops the server at once (as a crash or a pulled cable would: no goodbye to clients).
    pub fn stop(&mut self) {
        let mut c = self.command("pg_ctl");
        c.arg("-D")
            .arg(self.data())
            .args(["-m", "immediate", "-w", "stop"]);
        check("pg_ctl stop", c.output());
        self.running = false;
    }

    /// Starts it again on the same port and data. `fsync=off` is safe for a test server stopped
    /// with `-m immediate` (the operating system keeps the files); `synchronous_commit=off` is
    /// not: a commit acknowledged and then lost in such a stop is never sent again.
    pub fn resume(&mut self) {
        let mut c = self.command("pg_ctl");
        c.arg("-D")
            .arg(self.data())
            .arg("-l")
            .arg(self.dir.path().join("server.log"))
            .args(["-w", "-t", "60", "-o"])
            .arg(format!(
                "-c listen_addresses=127.0.0.1 -p {} -k {} -c fsync=off -c full_page_writes=off",
                self.port,
                self.dir.path().display()
            ))
            .arg("start");
        let out = c.output();
        if !matches!(&out, Ok(o) if o.status.success()) {
            let log =
                std::fs::read_to_string(self.dir.path().join("server.log")).unwrap_or_default();
            panic!("pg_ctl start: {out:?}\nserver.log:\n{log}");
        }
        self.running = true;
    }
}

impl Drop for PgServer {
    fn drop(&mut self) {
        if self.running {
            let mut c = self.command("pg_ctl");
            c.arg("-D")
                .arg(self.data())
                .args(["-m", "immediate", "-w", "stop"]);
            let _ = c.output();
        }
    }
}

/// Waits until `cond` holds, at most `timeout`; panics with `what` otherwise.
pub fn wait_until(what: &str, timeout: Duration, mut cond: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !cond() {
        assert!(
            t0.elapsed() < timeout,
            "timed out after {timeout:?} waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}
