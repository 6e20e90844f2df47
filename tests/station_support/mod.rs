//! Shared by tests/station_*.rs: starts `threadgauge serve` on the twin (sim camera, laser
//! emulator, sim stage) on 127.0.0.1 and a free port, and a plain HTTP/1.1 client over a
//! TcpStream (no client library: what the tests send is exactly what is on the wire).
#![allow(dead_code)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The reference rig.
pub const RIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");
/// The operator token the tests give the server.
pub const TOKEN: &str = "operator-token-0123";
/// The engineer token the tests give the server.
pub const ENGINEER: &str = "engineer-token-4567";

/// A running `serve`.
pub struct Station {
    /// The process.
    pub child: Child,
    /// host:port.
    pub addr: String,
    /// Its data directory (and the store).
    pub dir: tempfile::TempDir,
    /// The results store.
    pub db: PathBuf,
    /// What it printed on stderr so far is in this file.
    pub stderr: PathBuf,
}

impl Drop for Station {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Station {
    /// Starts serve with `extra` arguments and `env` variables; waits for its address.
    pub fn start(extra: &[&str], env: &[(&str, &str)]) -> Station {
        let dir = tempfile::tempdir().expect("tempdir");
        let db = dir.path().join("tg.db");
        let stderr = dir.path().join("serve.stderr");
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_threadgauge"));
        cmd.arg("serve");
        // The defaults, each left out where `extra` gives its flag.
        let defaults = [
            ("--bind", "127.0.0.1:0"),
            ("--camera", "sim"),
            ("--laser", "emulator"),
            ("--stage", "sim"),
            ("--rig", RIG),
            ("--thread", "api-10rd"),
            ("--fps", "8"),
            ("--scan-from", "30"),
            ("--scan-to", "45.9"),
            ("--scan-step", "5.3"),
            ("--frames-per-position", "2"),
        ];
        for (k, v) in defaults {
            if !extra.contains(&k) {
                cmd.args([k, v]);
            }
        }
        cmd.arg("--db")
            .arg(&db)
            .arg("--data-dir")
            .arg(dir.path().join("data"))
            .args(extra)
            .env("THREADGAUGE_STATION_TOKEN", TOKEN)
            .env("THREADGAUGE_STATION_ENGINEER_TOKEN", ENGINEER)
            .stdout(Stdio::piped())
            .stderr(Stdio::from(
                std::fs::File::create(&stderr).expect("stderr file"),
            ));
        for (k, v) in env {
            cmd.env(k, v);
        }
        let mut child = cmd.spawn().expect("serve starts");
        let out = child.stdout.take().expect("stdout");
        let mut line = String::new();
        BufReader::new(out)
            .read_line(&mut line)
            .expect("serve prints its address");
        let addr = line
            .trim()
            .strip_prefix("listening on http://")
            .unwrap_or_else(|| {
                panic!(
                    "first line {line:?}; stderr: {}",
                    std::fs::read_to_string(&stderr).unwrap_or_default()
                )
            })
            .to_string();
        Station {
            child,
            addr,
            dir,
            db,
            stderr,
        }
    }

    /// The page's URL.
    pub fn url(&self, path: &str) -> String {
        format!("http://{}{}", self.addr, path)
    }

    /// What serve wrote on stderr.
    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    /// One request; `(status, body)`.
    pub fn http(
        &self,
        method: &str,
        path: &str,
        body: Option<&str>,
        headers: &[(&str, &str)],
    ) -> (u16, String) {
        http(&self.addr, method, path, body, headers)
    }

    /// GET `path` as JSON (status must be 200).
    pub fn get_json(&self, path: &str) -> serde_json::Value {
        let (s, b) = self.http("GET", path, None, &[]);
        assert_eq!(s, 200, "GET {path}: {b}");
        serde_json::from_str(&b).unwrap_or_else(|e| panic!("GET {path}: {e}: {b}"))
    }

    /// Registers the calibration in use and a passed verification (the engineer's).
    pub fn admit(&self) {
        let auth = format!("Bearer {ENGINEER}");
        let (s, b) = self.http(
            "POST",
            "/api/calibrations",
            Some(r#"{"valid_days": 30, "approved_by": "Eng Kim"}"#),
            &[("Authorization", &auth)],
        );
        assert_eq!(s, 201, "{b}");
        let (s, b) = self.http(
            "POST",
            "/api/verifications",
            Some(r#"{"standard": "RING-88", "certificate": "C-1", "result": "pass", "by": "Eng Kim"}"#),
            &[("Authorization", &auth)],
        );
        assert_eq!(s, 201, "{b}");
    }

    /// Starts an inspection of the box end of `pipe` by operator Ana and waits (up to 240 s)
    /// until its scan and recording are over; the state then.
    pub fn inspect(&self, pipe: &str) -> serde_json::Value {
        let body = format!(r#"{{"pipe_number": "{pipe}", "end": "box", "operator": "Ana"}}"#);
        let (s, b) = self.http("POST", "/api/inspections", Some(&body), &[]);
        assert_eq!(s, 202, "{b}");
        self.wait_state(240, "the inspection's result", |s| {
            s["job"]["phase"] != "scanning" && s["job"]["phase"] != "recording"
        })
    }

    /// Waits until `f(state)` holds (polling /api/state), up to `secs`.
    pub fn wait_state(
        &self,
        secs: u64,
        what: &str,
        f: impl Fn(&serde_json::Value) -> bool,
    ) -> serde_json::Value {
        let t0 = Instant::now();
        loop {
            let s = self.get_json("/api/state");
            if f(&s) {
                return s;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(secs),
                "waited {secs} s for {what}; state {s}\nstderr {}",
                self.stderr()
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }
}

/// One HTTP/1.1 request to `addr` with `Connection: close`; `(status, body)`.
pub fn http(
    addr: &str,
    method: &str,
    path: &str,
    body: Option<&str>,
    headers: &[(&str, &str)],
) -> (u16, String) {
    let mut s = TcpStream::connect(addr).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(60)))
        .expect("timeout");
    let mut req = format!("{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n");
    for (k, v) in headers {
        req.push_str(&format!("{k}: {v}\r\n"));
    }
    if let Some(b) = body {
        req.push_str(&format!(
            "Content-Type: application/json\r\nContent-Length: {}\r\n",
            b.len()
        ));
    }
    req.push_str("\r\n");
    if let Some(b) = body {
        req.push_str(b);
    }
    s.write_all(req.as_bytes()).expect("send");
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).expect("read");
    let text = String::from_utf8_lossy(&raw).into_owned();
    let (head, rest) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = if head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        dechunk(rest)
    } else {
        rest.to_string()
    };
    (status, body)
}

fn dechunk(mut s: &str) -> String {
    let mut out = String::new();
    while let Some((size, rest)) = s.split_once("\r\n") {
        let n = usize::from_str_radix(size.trim(), 16).unwrap_or(0);
        if n == 0 || rest.len() < n {
            break;
        }
        out.push_str(&rest[..n]);
        s = rest[n..].trim_start_matches("\r\n");
    }
    out
}
