//! Append-only JSON-lines logs (`frames.jsonl`, `truth.jsonl`): one JSON value per line,
//! written with one `write` per line and synced in batches; read up to the last complete line.

use super::CaptureError;
use serde::de::DeserializeOwned;
use serde::Serialize;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

/// An append-only JSON-lines file being written.
#[derive(Debug)]
pub struct JsonLog {
    path: PathBuf,
    file: File,
    /// Bytes of complete lines written so far (the file is cut back here after a failed write).
    len: u64,
    /// Lines appended since the last sync.
    unsynced: usize,
    line: Vec<u8>,
}

impl JsonLog {
    /// Creates the log; fails if the file exists.
    pub fn create(path: &Path) -> Result<JsonLog, CaptureError> {
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(|e| CaptureError::io(path, e))?;
        Ok(JsonLog {
            path: path.to_path_buf(),
            file,
            len: 0,
            unsynced: 0,
            line: Vec::with_capacity(512),
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Lines appended since the last sync.
    pub fn unsynced(&self) -> usize {
        self.unsynced
    }

    /// Appends one value as a line (one `write` call); on failure the file is cut back to its
    /// last complete line, so a failed append never leaves a torn line before later ones.
    pub fn append<T: Serialize>(&mut self, value: &T) -> Result<(), CaptureError> {
        self.line.clear();
        serde_json::to_writer(&mut self.line, value).map_err(|e| CaptureError::Invalid {
            path: self.path.clone(),
            message: format!("cannot encode a line: {e}"),
        })?;
        self.line.push(b'\n');
        match self.file.write_all(&self.line) {
            Ok(()) => {
                self.len += self.line.len() as u64;
                self.unsynced += 1;
                Ok(())
            }
            Err(e) => {
                // Best effort: a cut that fails too leaves a torn line the reader reports.
                let _ = self.file.set_len(self.len);
                Err(CaptureError::io(&self.path, e))
            }
        }
    }

    /// Makes every appended line durable (`fdatasync`).
    pub fn sync(&mut self) -> Result<(), CaptureError> {
        if self.unsynced > 0 {
            self.file
                .sync_data()
                .map_err(|e| CaptureError::io(&self.path, e))?;
            self.unsynced = 0;
        }
        Ok(())
    }
}

/// A last line of a log that is not a complete JSON value (the writer was killed mid-line).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TornLine {
    /// The log file.
    pub path: PathBuf,
    /// Its line number, from 1.
    pub line: usize,
    /// Its length in bytes.
    pub bytes: usize,
}

impl std::fmt::Display for TornLine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: line {} is torn ({} bytes, the writer was stopped mid-line): ignored",
            self.path.display(),
            self.line,
            self.bytes
        )
    }
}

/// What [`read_log`] read.
#[derive(Debug, Clone)]
pub struct LogRead<T> {
    /// The complete lines' values, in file order.
    pub items: Vec<T>,
    /// The torn last line, if there was one.
    pub torn: Option<TornLine>,
}

impl<T> Default for LogRead<T> {
    fn default() -> Self {
        LogRead {
            items: Vec::new(),
            torn: None,
        }
    }
}

/// Reads a JSON-lines log. A last line that does not parse is reported as torn and ignored,
/// unless `complete` (a finished log has no torn line); any other bad line is an error naming
/// the file and line.
pub fn read_log<T: DeserializeOwned>(
    path: &Path,
    complete: bool,
) -> Result<LogRead<T>, CaptureError> {
    let bytes = std::fs::read(path).map_err(|e| CaptureError::io(path, e))?;
    parse_lines(path, &bytes, complete)
}

pub(super) fn parse_lines<T: DeserializeOwned>(
    path: &Path,
    bytes: &[u8],
    complete: bool,
) -> Result<LogRead<T>, CaptureError> {
    let mut out = LogRead::default();
    let mut lines: Vec<&[u8]> = bytes.split(|b| *b == b'\n').collect();
    // Text after the last newline (empty for a log whose lines all ended).
    let tail = lines.pop().unwrap_or(&[]);
    let n = lines.len();
    for (i, line) in lines.iter().enumerate() {
        match serde_json::from_slice::<T>(line) {
            Ok(v) => out.items.push(v),
            Err(e) => {
                // A crash can also leave a last line of zeros or garbage that ends in a newline.
                if i + 1 == n && tail.is_empty() && !complete {
                    out.torn = Some(TornLine {
                        path: path.to_path_buf(),
                        line: i + 1,
                        bytes: line.len(),
                    });
                } else {
                    return Err(CaptureError::Invalid {
                        path: path.to_path_buf(),
                        message: format!("line {}: {e}", i + 1),
                    });
                }
            }
        }
    }
    if !tail.is_empty() {
        if complete {
            return Err(CaptureError::Invalid {
                path: path.to_path_buf(),
                message: format!(
                    "line {}: no newline at the end of a complete capture's log",
                    n + 1
                ),
            });
        }
        out.torn = Some(TornLine {
            path: path.to_path_buf(),
            line: n + 1,
            bytes: tail.len(),
        });
    }
    Ok(out)
}
