//! The on-disk capture format (docs/capture-format.md): a directory with `manifest.json`,
//! `frames/NNNNNN.png`, and for simulated captures `truth.json` and `calib.json`.
//!
//! Writers never overwrite a recorded frame or an existing capture, and rewrite the manifest
//! atomically after every frame, so a capture killed mid-session still lists what it holds.

use crate::base::rig::Rig;
use crate::base::{write_atomic, FrameImage, LaserState};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

mod frame;
mod truth;
pub use frame::{read_frame, write_frame};
pub use truth::{CentrelineTruth, FrameTruth, SectionTruth, Truth};

/// Current version of the capture format.
pub const CAPTURE_FORMAT_VERSION: u32 = 1;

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
    #[error("{path} already exists: refusing to overwrite recorded data")]
    Exists {
        /// The path.
        path: PathBuf,
    },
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
    /// Frames, in acquisition order.
    pub frames: Vec<FrameRecord>,
    /// Frames that could not be written (counted, never silently lost).
    #[serde(default)]
    pub frames_failed: u64,
    /// True once the writer finished cleanly.
    #[serde(default)]
    pub complete: bool,
}

/// A capture directory opened for reading.
#[derive(Debug, Clone)]
pub struct Capture {
    /// The directory.
    pub dir: PathBuf,
    /// Its manifest.
    pub manifest: Manifest,
}

impl Capture {
    /// Opens a capture directory and reads its manifest.
    pub fn open(dir: &Path) -> Result<Capture, CaptureError> {
        let path = dir.join("manifest.json");
        let manifest: Manifest = read_json(&path)?;
        if manifest.format_version != CAPTURE_FORMAT_VERSION {
            return Err(CaptureError::Invalid {
                path,
                message: format!(
                    "format_version {} is not supported (expected {})",
                    manifest.format_version, CAPTURE_FORMAT_VERSION
                ),
            });
        }
        Ok(Capture {
            dir: dir.to_path_buf(),
            manifest,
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

    /// Path of `truth.json`, if the capture has one.
    pub fn truth_path(&self) -> Option<PathBuf> {
        let p = self.dir.join("truth.json");
        p.exists().then_some(p)
    }

    /// Path of `calib.json`, if the capture has one.
    pub fn calib_path(&self) -> Option<PathBuf> {
        let p = self.dir.join("calib.json");
        p.exists().then_some(p)
    }
}

/// Writes a capture directory frame by frame.
#[derive(Debug)]
pub struct CaptureWriter {
    dir: PathBuf,
    manifest: Manifest,
}

impl CaptureWriter {
    /// Creates a new capture directory; fails if it already holds a manifest or frames.
    pub fn create(dir: &Path, manifest: Manifest) -> Result<CaptureWriter, CaptureError> {
        if dir.join("manifest.json").exists() || dir.join("frames").exists() {
            return Err(CaptureError::Exists {
                path: dir.to_path_buf(),
            });
        }
        let frames = dir.join("frames");
        std::fs::create_dir_all(&frames).map_err(|source| CaptureError::Io {
            path: frames.clone(),
            source,
        })?;
        let w = CaptureWriter {
            dir: dir.to_path_buf(),
            manifest: Manifest {
                format_version: CAPTURE_FORMAT_VERSION,
                frames: Vec::new(),
                complete: false,
                ..manifest
            },
        };
        w.flush_manifest()?;
        Ok(w)
    }

    /// The capture directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The manifest as written so far.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// File name a frame with this sequence number is stored under.
    pub fn frame_file(seq: u64) -> String {
        format!("frames/{seq:06}.png")
    }

    /// Writes one frame's image and records it; never replaces an existing frame file.
    pub fn add_frame(
        &mut self,
        image: &FrameImage,
        mut record: FrameRecord,
    ) -> Result<(), CaptureError> {
        record.file = Self::frame_file(record.seq);
        let path = self.dir.join(&record.file);
        if path.exists() {
            self.manifest.frames_failed += 1;
            let _ = self.flush_manifest();
            return Err(CaptureError::Exists { path });
        }
        if let Err(e) = write_frame(&path, image) {
            self.manifest.frames_failed += 1;
            let _ = self.flush_manifest();
            return Err(e);
        }
        self.manifest.frames.push(record);
        self.flush_manifest()
    }

    /// Counts a frame that could not be written at all (e.g. the writer fell behind).
    pub fn count_failed(&mut self) -> Result<(), CaptureError> {
        self.manifest.frames_failed += 1;
        self.flush_manifest()
    }

    /// Writes a JSON side file (`truth.json`, `calib.json`, ...) atomically; refuses to replace one.
    pub fn write_json<T: Serialize>(&self, name: &str, value: &T) -> Result<(), CaptureError> {
        let path = self.dir.join(name);
        if path.exists() {
            return Err(CaptureError::Exists { path });
        }
        write_json(&path, value)
    }

    /// Marks the capture complete and writes the final manifest.
    pub fn finish(mut self) -> Result<Manifest, CaptureError> {
        self.manifest.complete = true;
        self.flush_manifest()?;
        Ok(self.manifest)
    }

    fn flush_manifest(&self) -> Result<(), CaptureError> {
        write_json(&self.dir.join("manifest.json"), &self.manifest)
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
