//! The on-disk capture format (docs/capture-format.md): a directory with `manifest.json`,
//! the append-only frame log `frames.jsonl`, `frames/NNNNNN.png`, and for simulated captures
//! `truth.jsonl` and `calib.json`.
//!
//! Writers never overwrite a recorded frame or an existing capture; a capture directory is
//! created exclusively and locked while it is written. The manifest is written at the start
//! (`complete: false`) and atomically at the finish; each frame is one line appended to the
//! log after its PNG is synced, so a capture killed mid-session reads up to its last line.

use crate::base::rig::Rig;
use crate::base::stage::StagePosition;
use crate::base::{write_atomic, FrameImage, LaserState};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

mod background;
mod frame;
mod log;
mod truth;
mod writer;
pub use background::{BackgroundWriter, FrameFeeder, WriterCounts};
pub use frame::{encode_png, encode_png_stored, read_frame, write_frame};
pub use log::{read_log, JsonLog, LogRead, TornLine};
pub use truth::{CentrelineTruth, FrameTruth, SectionTruth, Truth, TruthHeader};
pub use writer::{check_empty_dir, check_new_dir, CaptureWriter, SyncPolicy, KEPT_ERRORS};

/// Current version of the capture format (2: frames in `frames.jsonl`).
pub const CAPTURE_FORMAT_VERSION: u32 = 2;

/// The oldest version still read (1: frames listed in the manifest's `frames` array).
pub const OLDEST_READABLE_VERSION: u32 = 1;

/// Name of the per-frame log of a version-2 capture.
pub const FRAME_LOG: &str = "frames.jsonl";

/// Name of the streamed truth of a simulated capture (header line, then one line per frame).
pub const TRUTH_LOG: &str = "truth.jsonl";

/// Name of the lock file a writer holds (`flock`) for the capture's life.
pub const LOCK_FILE: &str = ".lock";

/// Errors of the capture format.
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A JSON file is malformed.
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong, naming the field.
        message: String,
    },
    /// A frame image could not be decoded or has the wrong form.
    #[error("frame {path}: {message}")]
    Frame {
        /// The frame file.
        path: PathBuf,
        /// What is wrong (not an image, wrong size, wrong bit depth).
        message: String,
    },
    /// The output already holds a capture or a frame.
    #[error("{path} already exists and is not empty: refusing to overwrite recorded data")]
    Exists {
        /// The path.
        path: PathBuf,
    },
    /// Another writer holds the capture directory's lock.
    #[error("{path} is being written by another recording (its {LOCK_FILE} is locked): refusing to share the directory")]
    Locked {
        /// The capture directory.
        path: PathBuf,
    },
}

impl CaptureError {
    /// An I/O error on `path`.
    pub fn io(path: &Path, source: std::io::Error) -> CaptureError {
        CaptureError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// Camera settings of a capture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    /// Camera id (`genicam:...`, `v4l2:...`, `sim`, ...).
    pub id: String,
    /// Frame width, pixels.
    pub width_px: u32,
    /// Frame height, pixels.
    pub height_px: u32,
    /// Significant bits per pixel (8, 12 or 16); 12-bit frames are stored in 16-bit PNGs.
    pub bit_depth: u8,
    /// Exposure time, microseconds.
    pub exposure_us: f64,
    /// Gain, dB.
    pub gain_db: f64,
}

/// One recorded frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameRecord {
    /// Sequence number from the camera (gaps mean lost frames).
    pub seq: u64,
    /// File name relative to the capture directory (`frames/000000.png`).
    pub file: String,
    /// Host monotonic timestamp since the capture's start, microseconds.
    pub timestamp_us: u64,
    /// Device timestamp, nanoseconds, where the camera gives one.
    #[serde(default)]
    pub device_timestamp_ns: Option<u64>,
    /// Exposure time, microseconds.
    pub exposure_us: f64,
    /// Laser state during the exposure.
    pub laser: LaserState,
    /// Probe rotation about its axis at this frame, degrees (simulated or from an encoder).
    #[serde(default)]
    pub probe_rotation_deg: Option<f64>,
    /// Axial stage position of a scan frame (commanded and reported); None outside scans.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stage: Option<StagePosition>,
}

/// What an axial scan capture scanned.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScanInfo {
    /// The stage id (`sim`, `tgc:/dev/ttyACM0`, `grbl:/dev/ttyUSB0`).
    pub stage: String,
    /// Commanded stage positions in scan order, mm of travel.
    pub positions_mm: Vec<f64>,
    /// Frames taken at each position.
    pub frames_per_position: u32,
    /// Pipe z (mm from the box face) of the probe frame's origin with the stage at travel 0,
    /// where known (the twin knows it; a rig learns it from its setting of the box face).
    #[serde(default)]
    pub probe_origin_at_home_mm: Option<f64>,
    /// Why the scan ended before its last position, where it did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stopped: Option<String>,
}

/// `manifest.json` of a capture directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Format version.
    pub format_version: u32,
    /// What made the capture: "simulate", "record", "calib-capture".
    pub source: String,
    /// ISO 8601 date-time of creation.
    pub created: String,
    /// The rig, where known.
    #[serde(default)]
    pub rig: Option<Rig>,
    /// Camera settings.
    pub camera: CameraInfo,
    /// Thread form imaged (`api-10rd`, ...), where known.
    #[serde(default)]
    pub thread: Option<String>,
    /// Calibration target imaged (target TOML text), for calibration captures.
    #[serde(default)]
    pub target: Option<String>,
    /// What a scan capture scanned (stage, positions, where the probe sits at home).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scan: Option<ScanInfo>,
    /// Frames, in acquisition order: on disk only in version 1 (version 2 keeps them in
    /// `frames.jsonl`); [`Capture::open`] fills it from either.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub frames: Vec<FrameRecord>,
    /// Frames written to the capture (version 2; final once `complete`).
    #[serde(default)]
    pub frames_written: u64,
    /// Frames that could not be written (counted, never silently lost).
    #[serde(default)]
    pub frames_failed: u64,
    /// Frames dropped because the writer's queue was full (version 2).
    #[serde(default)]
    pub dropped_writer: u64,
    /// The first write error, where there was one (version 2).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub first_error: Option<String>,
    /// True once the writer finished cleanly.
    #[serde(default)]
    pub complete: bool,
}

impl Manifest {
    /// A new manifest with no frames yet: the writer fills in the counts.
    pub fn new(source: &str, camera: CameraInfo) -> Manifest {
        Manifest {
            format_version: CAPTURE_FORMAT_VERSION,
            source: source.into(),
            created: crate::base::now_iso8601(),
            rig: None,
            camera,
            thread: None,
            target: None,
            scan: None,
            frames: Vec::new(),
            frames_written: 0,
            frames_failed: 0,
            dropped_writer: 0,
            first_error: None,
            complete: false,
        }
    }
}

/// A capture directory opened for reading.
#[derive(Debug, Clone)]
pub struct Capture {
    /// The directory.
    pub dir: PathBuf,
    /// Its manifest, with `frames` filled from the frame log (version 2) or the manifest (1).
    pub manifest: Manifest,
    /// A torn last line of the frame log (a capture whose finish never came), ignored.
    pub torn: Option<TornLine>,
}

impl Capture {
    /// Opens a capture directory: reads its manifest and, for version 2, its frame log up to
    /// the last complete line.
    pub fn open(dir: &Path) -> Result<Capture, CaptureError> {
        let path = dir.join("manifest.json");
        let mut manifest: Manifest = read_json(&path)?;
        let v = manifest.format_version;
        if !(OLDEST_READABLE_VERSION..=CAPTURE_FORMAT_VERSION).contains(&v) {
            return Err(CaptureError::Invalid {
                path,
                message: format!(
                    "format_version {v} is not supported (expected {OLDEST_READABLE_VERSION} to {CAPTURE_FORMAT_VERSION})"
                ),
            });
        }
        let mut torn = None;
        if v >= 2 {
            let log_path = dir.join(FRAME_LOG);
            let read: LogRead<FrameRecord> = if !log_path.exists() && !manifest.complete {
                LogRead::default()
            } else {
                read_log(&log_path, manifest.complete)?
            };
            if manifest.complete && read.items.len() as u64 != manifest.frames_written {
                return Err(CaptureError::Invalid {
                    path: log_path,
                    message: format!(
                        "{} frame lines, but the complete manifest's frames_written is {}",
                        read.items.len(),
                        manifest.frames_written
                    ),
                });
            }
            manifest.frames = read.items;
            // Frames encoded in parallel may be logged a little out of order.
            manifest.frames.sort_by_key(|r| r.seq);
            torn = read.torn;
        }
        for rec in &manifest.frames {
            let p = Path::new(&rec.file);
            let inside = p.is_relative()
                && p.components()
                    .all(|c| matches!(c, std::path::Component::Normal(_)));
            if !inside {
                return Err(CaptureError::Invalid {
                    path: dir.join(if v >= 2 { FRAME_LOG } else { "manifest.json" }),
                    message: format!(
                        "frame {}: file {:?} is not a relative path inside the capture",
                        rec.seq, rec.file
                    ),
                });
            }
        }
        Ok(Capture {
            dir: dir.to_path_buf(),
            manifest,
            torn,
        })
    }

    /// Path of a frame's image file.
    pub fn frame_path(&self, rec: &FrameRecord) -> PathBuf {
        self.dir.join(&rec.file)
    }

    /// Reads and checks one frame's image against the manifest's size and bit depth.
    pub fn read_frame(&self, rec: &FrameRecord) -> Result<FrameImage, CaptureError> {
        let path = self.frame_path(rec);
        let img = read_frame(&path)?;
        let cam = &self.manifest.camera;
        if img.width() != cam.width_px || img.height() != cam.height_px {
            return Err(CaptureError::Frame {
                path,
                message: format!(
                    "size {}x{} does not match the manifest's {}x{}",
                    img.width(),
                    img.height(),
                    cam.width_px,
                    cam.height_px
                ),
            });
        }
        let expect16 = cam.bit_depth > 8;
        if img.is_16bit() != expect16 {
            return Err(CaptureError::Frame {
                path,
                message: format!(
                    "{}-bit PNG, but the manifest says {} significant bits",
                    if img.is_16bit() { 16 } else { 8 },
                    cam.bit_depth
                ),
            });
        }
        Ok(img)
    }

    /// Path of the truth (`truth.jsonl`, or `truth.json` of older captures), if there is one.
    pub fn truth_path(&self) -> Option<PathBuf> {
        [TRUTH_LOG, "truth.json"]
            .iter()
            .map(|n| self.dir.join(n))
            .find(|p| p.exists())
    }

    /// The capture-level truth (thread, pitch, height, taper) without reading the frames'.
    pub fn read_truth_header(&self) -> Result<Option<TruthHeader>, CaptureError> {
        match self.truth_path() {
            None => Ok(None),
            Some(p) => truth::read_header(&p).map(Some),
        }
    }

    /// The whole truth, every frame's included (from `truth.jsonl` or an older `truth.json`).
    pub fn read_truth(&self) -> Result<Option<Truth>, CaptureError> {
        match self.truth_path() {
            None => Ok(None),
            Some(p) => truth::read_truth(&p).map(Some),
        }
    }

    /// Path of `calib.json`, if the capture has one.
    pub fn calib_path(&self) -> Option<PathBuf> {
        let p = self.dir.join("calib.json");
        p.exists().then_some(p)
    }
}

/// Reads a JSON file into `T`, naming the file and field on error.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, CaptureError> {
    let text = std::fs::read_to_string(path).map_err(|source| CaptureError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| CaptureError::Invalid {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// Writes `value` as pretty JSON, atomically.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), CaptureError> {
    let text = serde_json::to_vec_pretty(value).map_err(|e| CaptureError::Invalid {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    write_atomic(path, &text).map_err(|source| CaptureError::Io {
        path: path.to_path_buf(),
        source,
    })
}

#[cfg(test)]
mod tests;
