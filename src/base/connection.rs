//! The figures of a whole connection (a box thread over its length), with the same keys in a
//! simulated capture's truth (`truth.jsonl`'s `connection`) and in a scan's measured result.

use serde::{Deserialize, Serialize};

/// A value over an axial window of the thread (API 5B: lead and taper over each 1 in).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ZWindow {
    /// Start of the window, mm from the box face.
    pub z_from_mm: f64,
    /// End of the window, mm from the box face.
    pub z_to_mm: f64,
    /// The value over the window (lead error in mm, or taper in mm/m).
    pub value: f64,
}

/// A value at an axial position (pitch diameter, thread height of one tooth, ovality).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ZValue {
    /// Axial position, mm from the box face.
    pub z_mm: f64,
    /// The value (mm).
    pub value: f64,
}

/// A local defect of the wall (a dent, a torn crest).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Defect {
    /// Axial position of its centre, mm from the box face.
    pub z_mm: f64,
    /// Azimuth of its centre in the pipe frame, degrees (0-360 from pipe +X).
    pub azimuth_deg: f64,
    /// Radial depth (towards the axis positive: material added; a torn crest negative), mm.
    pub depth_mm: f64,
}

/// The figures API 5B and inspectors judge a connection by, over its full-crest threads.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ConnectionFigures {
    /// Lead error over each 1 in window of the full-crest threads, mm (window `value`).
    pub lead_1in: Vec<ZWindow>,
    /// Cumulative lead error over the full-crest length, mm.
    pub cumulative_lead_error_mm: f64,
    /// Taper on diameter over the full-crest length, mm/m.
    pub taper_mm_per_m: f64,
    /// Taper on diameter over each 1 in interval, mm/m (window `value`).
    pub taper_1in: Vec<ZWindow>,
    /// Pitch diameter along the length, mm.
    pub pitch_diameter_mm: Vec<ZValue>,
    /// Thread height per tooth (at each tooth's crest position), mm.
    pub thread_height_mm: Vec<ZValue>,
    /// Largest ovality (difference of two pitch diameters 90 deg apart) along the length, mm.
    pub ovality_mm: f64,
    /// Axial extent of the full-crest threads, mm.
    pub full_crest_length_mm: f64,
    /// Start of the full-crest threads, mm from the box face.
    pub full_crest_from_mm: f64,
    /// Local defects.
    pub defects: Vec<Defect>,
}
