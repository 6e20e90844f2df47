//! Writing a capture directory frame by frame, on the caller's thread: the directory created
//! exclusively and locked, each PNG synced before its line is appended to `frames.jsonl`, the
//! log synced in batches, the manifest written at the start and atomically at the finish.

use super::log::JsonLog;
use super::{
    encode_png, write_json, CaptureError, FrameRecord, Manifest, CAPTURE_FORMAT_VERSION, FRAME_LOG,
    LOCK_FILE,
};
use serde::Serialize;
use std::fs::File;
use std::io::Write;
use std::os::unix::io::AsRawFd;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// When the frame log is synced: after this many frames or this long, whichever comes first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SyncPolicy {
    /// Frames between syncs.
    pub every_frames: usize,
    /// Longest time between syncs.
    pub every: Duration,
}

impl Default for SyncPolicy {
    fn default() -> Self {
        SyncPolicy {
            every_frames: 32,
            every: Duration::from_millis(250),
        }
    }
}

/// Name of the space kept free for the final manifest (removed just before it is written).
const RESERVE_FILE: &str = ".manifest-reserve";

/// Fails unless `dir` is missing, or empty apart from a capture lock file.
pub fn check_empty_dir(dir: &Path) -> Result<(), CaptureError> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(CaptureError::io(dir, e)),
    };
    for entry in entries {
        let entry = entry.map_err(|e| CaptureError::io(dir, e))?;
        if entry.file_name() != LOCK_FILE {
            return Err(CaptureError::Exists {
                path: dir.to_path_buf(),
            });
        }
    }
    Ok(())
}

/// Fails unless `dir` can become a new capture: [`CaptureError::Locked`] while another
/// writer holds it, [`CaptureError::Exists`] if it holds anything but a lock file.
pub fn check_new_dir(dir: &Path) -> Result<(), CaptureError> {
    check_empty_dir(dir).map_err(|e| {
        if is_locked(dir) {
            CaptureError::Locked {
                path: dir.to_path_buf(),
            }
        } else {
            e
        }
    })
}

/// Writes a capture directory frame by frame.
#[derive(Debug)]
pub struct CaptureWriter {
    dir: PathBuf,
    manifest: Manifest,
    log: JsonLog,
    frames_dir: File,
    policy: SyncPolicy,
    /// Frames written but not yet synced and logged, in arrival order.
    pending: Vec<Pending>,
    /// When the oldest pending frame arrived.
    oldest: Option<Instant>,
    /// The first write errors, as text (at most [`KEPT_ERRORS`]).
    errors: Vec<String>,
    png: Vec<u8>,
    /// Batches are made durable with one `syncfs` (one journal commit) rather than a
    /// `fdatasync` per file: only where the kernel reports writeback errors through it.
    batch_syncfs: bool,
    /// Held (with its `flock`) for the writer's life.
    _lock: File,
}

/// A frame file written, waiting for its batch's sync before its line is logged.
#[derive(Debug)]
struct Pending {
    file: File,
    path: PathBuf,
    record: FrameRecord,
}

/// At most this many write errors are kept as text (the first one is also in the manifest).
pub const KEPT_ERRORS: usize = 5;

impl CaptureWriter {
    /// Creates a new capture directory and locks it; fails if it is locked by another writer
    /// or holds anything but a lock file. Syncs the frame log with the default policy.
    pub fn create(dir: &Path, manifest: Manifest) -> Result<CaptureWriter, CaptureError> {
        Self::create_with(dir, manifest, SyncPolicy::default())
    }

    /// [`CaptureWriter::create`] with the given sync policy.
    pub fn create_with(
        dir: &Path,
        manifest: Manifest,
        policy: SyncPolicy,
    ) -> Result<CaptureWriter, CaptureError> {
        // Refused before anything is written into it; checked again under the lock.
        check_new_dir(dir)?;
        std::fs::create_dir_all(dir).map_err(|e| CaptureError::io(dir, e))?;
        let lock_path = dir.join(LOCK_FILE);
        let lock = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&lock_path)
            .map_err(|e| CaptureError::io(&lock_path, e))?;
        match nix::fcntl::flock(
            lock.as_raw_fd(),
            nix::fcntl::FlockArg::LockExclusiveNonblock,
        ) {
            Ok(()) => {}
            Err(nix::errno::Errno::EWOULDBLOCK) => {
                return Err(CaptureError::Locked {
                    path: dir.to_path_buf(),
                })
            }
            Err(e) => return Err(CaptureError::io(&lock_path, e.into())),
        }
        check_empty_dir(dir)?;
        let frames = dir.join("frames");
        std::fs::create_dir(&frames).map_err(|e| CaptureError::io(&frames, e))?;
        let frames_dir = File::open(&frames).map_err(|e| CaptureError::io(&frames, e))?;
        let manifest = Manifest {
            format_version: CAPTURE_FORMAT_VERSION,
            frames: Vec::new(),
            frames_written: 0,
            frames_failed: 0,
            dropped_writer: 0,
            first_error: None,
            complete: false,
            ..manifest
        };
        // Keep room for the final manifest, so that a full disk still gets its counts.
        let size = serde_json::to_vec_pretty(&manifest).map_or(0, |v| v.len());
        let reserve = dir.join(RESERVE_FILE);
        write_zeros(&reserve, (4 * size).max(64 * 1024))
            .map_err(|e| CaptureError::io(&reserve, e))?;
        write_json(&dir.join("manifest.json"), &manifest)?;
        let log = JsonLog::create(&dir.join(FRAME_LOG))?;
        sync_dir(dir)?;
        Ok(CaptureWriter {
            dir: dir.to_path_buf(),
            manifest,
            log,
            frames_dir,
            batch_syncfs: syncfs_reports_errors(),
            policy,
            pending: Vec::new(),
            oldest: None,
            errors: Vec::new(),
            png: Vec::new(),
            _lock: lock,
        })
    }

    /// The capture directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The manifest as it stands (counts so far; frames are in the log, not here).
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// File name a frame with this sequence number is stored under.
    pub fn frame_file(seq: u64) -> String {
        format!("frames/{seq:06}.png")
    }

    /// Encodes and writes one frame, then logs it; never replaces an existing frame file.
    /// A failure is counted in `frames_failed` (the first one kept) and returned.
    pub fn add_frame(
        &mut self,
        image: &crate::base::FrameImage,
        record: FrameRecord,
    ) -> Result<(), CaptureError> {
        let mut png = std::mem::take(&mut self.png);
        let res = match encode_png(image, &mut png) {
            Ok(()) => self.add_png(&png, record),
            Err(e) => {
                let path = self.dir.join(Self::frame_file(record.seq));
                self.fail(CaptureError::Frame {
                    path,
                    message: format!("cannot encode PNG: {e}"),
                })
            }
        };
        self.png = png;
        res
    }

    /// Writes an encoded PNG as the frame's file (its write-back started at once). The frame
    /// is logged when its batch is synced (see [`SyncPolicy`]): every file of the batch
    /// `fdatasync`ed, the frames directory synced, then their lines appended and the log
    /// synced, so the log never lists a frame that is not wholly on disk. A failure is counted
    /// in `frames_failed` (the first one kept), the frame's file removed, and returned.
    pub fn add_png(&mut self, png: &[u8], mut record: FrameRecord) -> Result<(), CaptureError> {
        record.file = Self::frame_file(record.seq);
        let path = self.dir.join(&record.file);
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path);
        let mut file = match file {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                return self.fail(CaptureError::Exists { path })
            }
            Err(e) => return self.fail(CaptureError::io(&path, e)),
        };
        if let Err(e) = file.write_all(png) {
            drop(file);
            let _ = std::fs::remove_file(&path);
            return self.fail(CaptureError::io(&path, e));
        }
        start_writeback(&file);
        self.oldest.get_or_insert_with(Instant::now);
        self.pending.push(Pending { file, path, record });
        self.sync_if_due()
    }

    /// Counts frames that were acquired but never reached the writer (`frames_failed`).
    pub fn count_failed(&mut self, n: u64) {
        self.manifest.frames_failed += n;
    }

    /// Counts frames dropped because the writer's queue was full (`dropped_writer`).
    pub fn count_dropped(&mut self, n: u64) {
        self.manifest.dropped_writer += n;
    }

    /// The first write errors, as text (at most [`KEPT_ERRORS`]).
    pub fn errors(&self) -> &[String] {
        &self.errors
    }

    /// Frames written but not yet logged.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    /// Syncs and logs the pending batch if the policy says it is due.
    pub fn sync_if_due(&mut self) -> Result<(), CaptureError> {
        let due = self.pending.len() >= self.policy.every_frames.max(1)
            || self
                .oldest
                .is_some_and(|t| t.elapsed() >= self.policy.every);
        if due {
            self.sync()
        } else {
            Ok(())
        }
    }

    /// Makes every pending frame durable and logs it: the files and the frames directory's
    /// entries synced (one `syncfs` for the whole batch where it reports errors, else each file
    /// and the directory in turn), the lines appended, the log synced. The first error of the
    /// batch is returned; failed frames are counted and their files removed.
    pub fn sync(&mut self) -> Result<(), CaptureError> {
        self.oldest = None;
        if self.batch_syncfs && self.pending.len() > 1 && self.syncfs().is_ok() {
            // Every file of the batch and its directory entry are on disk: log them.
            let batch: Vec<(PathBuf, FrameRecord)> = std::mem::take(&mut self.pending)
                .into_iter()
                .map(|p| (p.path, p.record))
                .collect();
            return self.log_synced(batch, None);
        }
        // One file, no trustworthy syncfs, or a syncfs that failed: file by file, so that a
        // failure is pinned on the frames it hit.
        let mut first: Option<CaptureError> = None;
        let mut synced = Vec::with_capacity(self.pending.len());
        for p in std::mem::take(&mut self.pending) {
            match p.file.sync_data() {
                Ok(()) => synced.push((p.path, p.record)),
                Err(e) => {
                    let _ = std::fs::remove_file(&p.path);
                    let _ = self.fail(CaptureError::io(&p.path, e));
                    first.get_or_insert(CaptureError::Io {
                        path: p.path,
                        source: std::io::Error::other("fdatasync failed"),
                    });
                }
            }
        }
        if !synced.is_empty() {
            let frames = self.dir.join("frames");
            if let Err(e) = self.frames_dir.sync_all() {
                let msg = e.to_string();
                for (path, _) in synced.drain(..) {
                    let _ = std::fs::remove_file(&path);
                    let _ = self.fail(CaptureError::io(
                        &frames,
                        std::io::Error::other(msg.clone()),
                    ));
                }
                first.get_or_insert(CaptureError::io(&frames, e));
            }
        }
        self.log_synced(synced, first)
    }

    /// Appends the lines of frames whose files are durable and syncs the log; `first` is the
    /// batch's first error so far.
    fn log_synced(
        &mut self,
        synced: Vec<(PathBuf, FrameRecord)>,
        mut first: Option<CaptureError>,
    ) -> Result<(), CaptureError> {
        for (path, record) in synced {
            match self.log.append(&record) {
                Ok(()) => self.manifest.frames_written += 1,
                Err(e) => {
                    let _ = std::fs::remove_file(&path);
                    let text = e.to_string();
                    let _ = self.fail(e);
                    first.get_or_insert(CaptureError::io(
                        self.log.path(),
                        std::io::Error::other(text),
                    ));
                }
            }
        }
        if let Err(e) = self.log.sync() {
            self.note(&e);
            first.get_or_insert(e);
        }
        match first {
            None => Ok(()),
            Some(e) => Err(e),
        }
    }

    /// Writes a JSON side file (`calib.json`, ...) atomically; refuses to replace one.
    pub fn write_json<T: Serialize>(&self, name: &str, value: &T) -> Result<(), CaptureError> {
        let path = self.dir.join(name);
        if path.exists() {
            return Err(CaptureError::Exists { path });
        }
        write_json(&path, value)
    }

    /// Creates a JSON-lines side file (`truth.jsonl`, ...); refuses to replace one.
    pub fn create_log(&self, name: &str) -> Result<JsonLog, CaptureError> {
        JsonLog::create(&self.dir.join(name))
    }

    /// Records why a scan ended early, for the final manifest (no-op for a capture that is
    /// not a scan).
    pub fn set_scan_stopped(&mut self, why: &str) {
        if let Some(s) = self.manifest.scan.as_mut() {
            s.stopped = Some(why.to_string());
        }
    }

    /// Syncs and logs the pending frames and writes the final manifest atomically (`complete: true`, final counts,
    /// the first error), into the space kept for it.
    pub fn finish(mut self) -> Result<Manifest, CaptureError> {
        // Frames that fail in the last batch are counted like any other; the capture is
        // complete when its log is durable.
        let _ = self.sync();
        let log = self.log.sync();
        if let Err(e) = &log {
            self.note(e);
        }
        self.manifest.complete = log.is_ok();
        let _ = std::fs::remove_file(self.dir.join(RESERVE_FILE));
        write_json(&self.dir.join("manifest.json"), &self.manifest)?;
        sync_dir(&self.dir)?;
        log?;
        Ok(self.manifest)
    }

    pub(super) fn fail(&mut self, e: CaptureError) -> Result<(), CaptureError> {
        self.manifest.frames_failed += 1;
        self.note(&e);
        Err(e)
    }

    fn note(&mut self, e: &CaptureError) {
        let text = e.to_string();
        if self.errors.len() < KEPT_ERRORS {
            self.errors.push(text.clone());
        }
        self.manifest.first_error.get_or_insert(text);
    }
}

/// Whether another writer holds `dir`'s lock file.
fn is_locked(dir: &Path) -> bool {
    let Ok(f) = File::open(dir.join(LOCK_FILE)) else {
        return false;
    };
    matches!(
        nix::fcntl::flock(f.as_raw_fd(), nix::fcntl::FlockArg::LockSharedNonblock),
        Err(nix::errno::Errno::EWOULDBLOCK)
    )
}

/// Starts writing a file's dirty pages back without waiting (its `fdatasync` comes later).
impl CaptureWriter {
    /// `syncfs` on the capture's file system (through the frames directory).
    fn syncfs(&self) -> std::io::Result<()> {
        // SAFETY: syncfs only reads the descriptor, which `self.frames_dir` keeps open.
        let r = unsafe { libc::syncfs(self.frames_dir.as_raw_fd()) };
        if r == 0 {
            Ok(())
        } else {
            Err(std::io::Error::last_os_error())
        }
    }

    /// Makes batches sync file by file (`fdatasync` each, then the directory), as on kernels
    /// whose `syncfs` does not report writeback errors.
    pub fn sync_file_by_file(&mut self) {
        self.batch_syncfs = false;
    }
}

/// Whether `syncfs` reports writeback errors here: Linux 5.8 and later.
fn syncfs_reports_errors() -> bool {
    let release = std::fs::read_to_string("/proc/sys/kernel/osrelease").unwrap_or_default();
    kernel_at_least(&release, (5, 8))
}

/// Whether a kernel release string (`5.10.0-23-amd64`) is at least `min`.
pub(crate) fn kernel_at_least(release: &str, min: (u32, u32)) -> bool {
    let mut it = release
        .trim()
        .split(|c: char| !c.is_ascii_digit())
        .map(|n| n.parse::<u32>().ok());
    match (it.next().flatten(), it.next().flatten()) {
        (Some(major), Some(minor)) => (major, minor) >= min,
        _ => false,
    }
}

fn start_writeback(file: &File) {
    // SAFETY: sync_file_range only reads the descriptor, which `file` keeps open; offset 0 and
    // length 0 mean the whole file. A failure only loses the head start: fdatasync follows.
    unsafe {
        libc::sync_file_range(file.as_raw_fd(), 0, 0, libc::SYNC_FILE_RANGE_WRITE);
    }
}

fn write_zeros(path: &Path, n: usize) -> std::io::Result<()> {
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(path)?;
    f.write_all(&vec![0u8; n])?;
    f.sync_all()
}

fn sync_dir(dir: &Path) -> Result<(), CaptureError> {
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| CaptureError::io(dir, e))
}
