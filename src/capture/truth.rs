//! `truth.json`: what the digital twin rendered, for checking the measurement.

use crate::base::View;
use serde::{Deserialize, Serialize};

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
