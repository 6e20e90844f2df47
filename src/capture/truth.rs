//! The ground truth of a simulated capture, for checking the measurement: streamed to
//! `truth.jsonl` (a [`TruthHeader`] line, then one [`FrameTruth`] line per frame); captures
//! before format version 2 hold one `truth.json` ([`Truth`]).

use super::log::parse_lines;
use super::CaptureError;
use crate::base::connection::ConnectionFigures;
use crate::base::stage::CarriagePose;
use crate::base::View;
use serde::{Deserialize, Serialize};
use std::io::BufRead;
use std::path::Path;

/// The capture-level truth: the first line of `truth.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthHeader {
    /// Thread form rendered (`api-10rd`, `api-8rd`, `buttress`, `setting-ring`).
    pub thread: String,
    /// True pitch (lead) as rendered, deliberate lead error included, mm.
    pub pitch_mm: f64,
    /// True thread height as rendered, mm.
    pub thread_height_mm: f64,
    /// True taper on diameter as rendered, mm/m.
    pub taper_mm_per_m: f64,
    /// The whole connection's figures, for a scan of its threaded length.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub connection: Option<ConnectionFigures>,
}

impl Truth {
    /// The capture-level part.
    pub fn header(&self) -> TruthHeader {
        TruthHeader {
            thread: self.thread.clone(),
            pitch_mm: self.pitch_mm,
            thread_height_mm: self.thread_height_mm,
            taper_mm_per_m: self.taper_mm_per_m,
            connection: self.connection.clone(),
        }
    }
}

fn is_log(path: &Path) -> bool {
    path.extension().is_some_and(|e| e == "jsonl")
}

/// Reads the header of `truth.jsonl` (its first line only) or of an older `truth.json`.
pub(super) fn read_header(path: &Path) -> Result<TruthHeader, CaptureError> {
    if !is_log(path) {
        return super::read_json::<Truth>(path).map(|t| t.header());
    }
    let f = std::fs::File::open(path).map_err(|e| CaptureError::io(path, e))?;
    let mut line = String::new();
    std::io::BufReader::new(f)
        .read_line(&mut line)
        .map_err(|e| CaptureError::io(path, e))?;
    serde_json::from_str(&line).map_err(|e| CaptureError::Invalid {
        path: path.to_path_buf(),
        message: format!("line 1 (the truth header): {e}"),
    })
}

/// Reads a whole truth: `truth.jsonl` up to its last complete frame line, or `truth.json`.
pub(super) fn read_truth(path: &Path) -> Result<Truth, CaptureError> {
    if !is_log(path) {
        return super::read_json(path);
    }
    let bytes = std::fs::read(path).map_err(|e| CaptureError::io(path, e))?;
    let split = bytes
        .iter()
        .position(|b| *b == b'\n')
        .map_or(bytes.len(), |i| i + 1);
    let (first, rest) = bytes.split_at(split);
    let h: TruthHeader = serde_json::from_slice(first).map_err(|e| CaptureError::Invalid {
        path: path.to_path_buf(),
        message: format!("line 1 (the truth header): {e}"),
    })?;
    let frames = parse_lines::<FrameTruth>(path, rest, false)?.items;
    Ok(Truth {
        thread: h.thread,
        pitch_mm: h.pitch_mm,
        thread_height_mm: h.thread_height_mm,
        taper_mm_per_m: h.taper_mm_per_m,
        connection: h.connection,
        frames,
    })
}

/// Ground truth of a simulated capture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    /// Thread form rendered (`api-10rd`, `api-8rd`, `buttress`).
    pub thread: String,
    /// True pitch (lead) as rendered, deliberate lead error included, mm.
    pub pitch_mm: f64,
    /// True thread height as rendered, mm.
    pub thread_height_mm: f64,
    /// True taper on diameter as rendered, mm/m.
    pub taper_mm_per_m: f64,
    /// The whole connection's figures, for a scan of its threaded length.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub connection: Option<ConnectionFigures>,
    /// Per-frame truth, in manifest order.
    pub frames: Vec<FrameTruth>,
}

/// Truth of one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameTruth {
    /// Sequence number of the frame.
    pub seq: u64,
    /// True 3D profiles, one per prism face, in the probe frame (mm).
    pub sections: Vec<SectionTruth>,
    /// True image-plane centrelines of every laser profile.
    pub centrelines: Vec<CentrelineTruth>,
    /// True pose of the stage carriage, for a scan frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub carriage: Option<CarriagePose>,
}

/// True 3D profile lit on the wall through one prism face.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SectionTruth {
    /// Prism face index 0..3.
    pub face: u8,
    /// Azimuth of the laser plane about the probe axis, degrees.
    pub azimuth_deg: f64,
    /// Polyline of wall points [x, y, z] in the probe frame, mm, ordered along the axis.
    pub points_mm: Vec<[f64; 3]>,
}

/// True centreline of one laser profile in the image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CentrelineTruth {
    /// Prism face index 0..3.
    pub face: u8,
    /// Virtual camera.
    pub view: View,
    /// Polyline [u, v] in full-sensor pixels, only where the wall point is lit and visible.
    pub points_px: Vec<[f64; 2]>,
}
