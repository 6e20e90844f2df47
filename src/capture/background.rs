//! A capture writer on its own threads: the real-time side only hands frames over (never
//! blocking: a full queue drops the frame and counts it), encoder threads make the PNGs and a
//! writer thread writes, syncs and logs them in acquisition order. When the encoders fall
//! behind (the queue over half full) while the writer keeps up, frames are stored
//! uncompressed until it drains: a bigger file rather than a lost frame.

use super::{encode_png, encode_png_stored, CaptureError, CaptureWriter, FrameRecord, Manifest};
use crate::base::FrameImage;
use crossbeam_channel::{bounded, Receiver, RecvTimeoutError, Sender, TrySendError};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

/// Encoded PNGs waiting for the writer thread (about 25 MB of 1440x1080 twin frames): the
/// encoders go on while a batch's sync holds the writer.
const ENCODED_QUEUE: usize = 32;

enum Job {
    Frame(Box<FrameImage>, FrameRecord),
    Finish,
}

enum Encoded {
    Png(Vec<u8>, FrameRecord),
    Failed(CaptureError),
}

#[derive(Debug, Default)]
struct Shared {
    written: AtomicU64,
    failed: AtomicU64,
    dropped: AtomicU64,
    stored: AtomicU64,
    errors: Mutex<Vec<String>>,
}

impl Shared {
    /// Copies the writer's counts, for [`BackgroundWriter::counts`] while it runs.
    fn update(&self, w: &CaptureWriter) {
        let m = w.manifest();
        self.written.store(m.frames_written, Ordering::Relaxed);
        if self.failed.swap(m.frames_failed, Ordering::Relaxed) != m.frames_failed {
            if let Ok(mut v) = self.errors.lock() {
                *v = w.errors().to_vec();
            }
        }
    }
}

/// Counts of a background writer so far.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct WriterCounts {
    /// Frames written and logged.
    pub written: u64,
    /// Frames that could not be encoded or written.
    pub failed: u64,
    /// Frames dropped because the queue was full.
    pub dropped: u64,
    /// Frames stored as uncompressed PNG because the encoders had fallen behind.
    pub stored: u64,
    /// The first write errors, as text (at most 5).
    pub errors: Vec<String>,
}

/// The handing-over side of a [`BackgroundWriter`]: cheap to clone, never blocks.
#[derive(Debug, Clone)]
pub struct FrameFeeder {
    tx: Sender<Job>,
    shared: Arc<Shared>,
}

impl FrameFeeder {
    /// Queues a frame for writing; if the queue is full the frame is dropped, counted as
    /// `dropped_writer`, and false is returned.
    pub fn push(&self, image: FrameImage, record: FrameRecord) -> bool {
        match self.tx.try_send(Job::Frame(Box::new(image), record)) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                self.shared.dropped.fetch_add(1, Ordering::Relaxed);
                false
            }
        }
    }
}

/// A [`CaptureWriter`] run on an encoder and a writer thread behind a bounded queue.
#[derive(Debug)]
pub struct BackgroundWriter {
    feeder: FrameFeeder,
    dir: PathBuf,
    encoders: Vec<JoinHandle<()>>,
    writer: Option<JoinHandle<CaptureWriter>>,
}

impl BackgroundWriter {
    /// Starts `encoders` PNG encoder threads (at least 1) and the writer thread;
    /// `queue_frames` frames can wait (at least 1).
    pub fn start(
        writer: CaptureWriter,
        queue_frames: usize,
        encoders: usize,
    ) -> Result<BackgroundWriter, CaptureError> {
        let dir = writer.dir().to_path_buf();
        let shared = Arc::new(Shared::default());
        let (tx, rx) = bounded::<Job>(queue_frames.max(1));
        let (enc_tx, enc_rx) = bounded::<Option<Encoded>>(ENCODED_QUEUE);
        let spawn_err = |e: std::io::Error| CaptureError::io(&dir, e);
        let n = encoders.max(1);
        let behind = queue_frames.max(1).div_ceil(2);
        let mut handles = Vec::with_capacity(n);
        for k in 0..n {
            let (dir, rx, enc_tx) = (dir.clone(), rx.clone(), enc_tx.clone());
            let shared = shared.clone();
            handles.push(
                std::thread::Builder::new()
                    .name(format!("tg-cap-encode{k}"))
                    .spawn(move || encode_loop(&dir, rx, enc_tx, behind, &shared))
                    .map_err(spawn_err)?,
            );
        }
        let writer = std::thread::Builder::new()
            .name("tg-cap-write".into())
            .spawn({
                let shared = shared.clone();
                move || write_loop(writer, enc_rx, n, &shared)
            })
            .map_err(spawn_err)?;
        Ok(BackgroundWriter {
            feeder: FrameFeeder { tx, shared },
            dir,
            encoders: handles,
            writer: Some(writer),
        })
    }

    /// A handle to queue frames with, for the real-time thread.
    pub fn feeder(&self) -> FrameFeeder {
        self.feeder.clone()
    }

    /// Counts so far.
    pub fn counts(&self) -> WriterCounts {
        let s = &self.feeder.shared;
        WriterCounts {
            written: s.written.load(Ordering::Relaxed),
            failed: s.failed.load(Ordering::Relaxed),
            dropped: s.dropped.load(Ordering::Relaxed),
            stored: s.stored.load(Ordering::Relaxed),
            errors: s.errors.lock().map(|v| v.clone()).unwrap_or_default(),
        }
    }

    /// Writes every queued frame, counts `failed` frames that never reached the writer, and
    /// finishes the capture (final manifest); the counts and the finished manifest.
    pub fn finish(mut self, failed: u64) -> Result<(WriterCounts, Manifest), CaptureError> {
        // Blocking sends, one per encoder: the queue drains ahead of them.
        for _ in 0..self.encoders.len() {
            let _ = self.feeder.tx.send(Job::Finish);
        }
        let lost = |what: &str| CaptureError::Io {
            path: self.dir.clone(),
            source: std::io::Error::other(format!("the capture {what} thread panicked")),
        };
        for h in std::mem::take(&mut self.encoders) {
            h.join().map_err(|_| lost("encoder"))?;
        }
        let mut writer = self
            .writer
            .take()
            .ok_or_else(|| lost("writer"))?
            .join()
            .map_err(|_| lost("writer"))?;
        // The last batch, counted before the frames that never reached the writer.
        let _ = writer.sync();
        let m = writer.manifest();
        let counts = WriterCounts {
            written: m.frames_written,
            failed: m.frames_failed,
            dropped: self.feeder.shared.dropped.load(Ordering::Relaxed),
            stored: self.feeder.shared.stored.load(Ordering::Relaxed),
            errors: writer.errors().to_vec(),
        };
        writer.count_dropped(counts.dropped);
        writer.count_failed(failed);
        let manifest = writer.finish()?;
        Ok((counts, manifest))
    }
}

/// Niceness of the encoder threads: below the frame path's, so that on a busy machine frames
/// are dropped (and counted) at the writer's queue rather than starve the acquisition.
const ENCODER_NICE: i32 = 5;

/// Encodes frames until [`Job::Finish`]; with more than `behind` frames waiting while the
/// writer keeps up, stored.
fn encode_loop(
    dir: &std::path::Path,
    rx: Receiver<Job>,
    tx: Sender<Option<Encoded>>,
    behind: usize,
    shared: &Shared,
) {
    // SAFETY: gettid and setpriority take plain integers and only change this thread's
    // scheduling niceness; a failure leaves the default priority, which is harmless.
    unsafe {
        let tid = libc::gettid();
        libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, ENCODER_NICE);
    }
    while let Ok(job) = rx.recv() {
        let (image, record) = match job {
            Job::Frame(i, r) => (i, r),
            Job::Finish => break,
        };
        let mut png = Vec::new();
        // Behind, and the writer is not: storing trades bytes for encoder time. When the
        // writer (the disk) is the bottleneck, compressing stays the better trade.
        let writer_keeps_up = tx.len() < ENCODED_QUEUE / 2;
        let encoded = if rx.len() > behind && writer_keeps_up {
            shared.stored.fetch_add(1, Ordering::Relaxed);
            encode_png_stored(&image, &mut png)
        } else {
            encode_png(&image, &mut png)
        };
        let msg = match encoded {
            Ok(()) => Encoded::Png(png, record),
            Err(e) => Encoded::Failed(CaptureError::Frame {
                path: dir.join(CaptureWriter::frame_file(record.seq)),
                message: format!("cannot encode PNG: {e}"),
            }),
        };
        drop(image);
        if tx.send(Some(msg)).is_err() {
            return;
        }
    }
    let _ = tx.send(None);
}

fn write_loop(
    mut writer: CaptureWriter,
    rx: Receiver<Option<Encoded>>,
    encoders: usize,
    shared: &Shared,
) -> CaptureWriter {
    let mut ended = 0;
    while ended < encoders {
        match rx.recv_timeout(Duration::from_millis(20)) {
            // Errors are counted and kept by the writer.
            Ok(Some(Encoded::Png(png, record))) => {
                let _ = writer.add_png(&png, record);
            }
            Ok(Some(Encoded::Failed(e))) => {
                let _ = writer.fail(e);
            }
            Ok(None) => ended += 1,
            Err(RecvTimeoutError::Disconnected) => break,
            Err(RecvTimeoutError::Timeout) => {
                // A quiet spell: log what is due.
                let _ = writer.sync_if_due();
            }
        }
        shared.update(&writer);
    }
    writer
}
