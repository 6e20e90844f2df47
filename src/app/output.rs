//! Conventions of the typed results the commands print (`--json`), shared by every workflow of
//! the app layer and read back by the results store and the browser station.
//!
//! - Every top-level result (one JSON document or one JSON line) is a `Serialize` +
//!   `Deserialize` struct of the app layer with a `format_version` field first, set to
//!   [`OUTPUT_FORMAT_VERSION`]; nested types carry none.
//! - Field names end in their unit (`_mm`, `_mm_per_m`, `_deg`, `_us`, `_s`); paths are
//!   strings.
//! - A value that could not be measured is `null` (an `Option`), never a sentinel number.
//! - A change that renames, removes or re-types a field raises [`OUTPUT_FORMAT_VERSION`];
//!   adding a field does not. docs/output.md documents every type.

use serde::{Deserialize, Serialize};

/// Version of the JSON output format described in docs/output.md.
pub const OUTPUT_FORMAT_VERSION: u32 = 1;

/// The current [`OUTPUT_FORMAT_VERSION`] (for `#[serde(default = ...)]` and constructors).
pub fn format_version() -> u32 {
    OUTPUT_FORMAT_VERSION
}

/// The three thread elements of one measurement or comparison (values, uncertainties, spreads
/// or errors against the truth, as the field holding it says).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Elements {
    /// Pitch, mm.
    pub pitch_mm: f64,
    /// Thread height, mm.
    pub thread_height_mm: f64,
    /// Taper on diameter, mm/m.
    pub taper_mm_per_m: f64,
}

impl Elements {
    /// `self - other`, element by element.
    pub fn minus(&self, other: &Elements) -> Elements {
        Elements {
            pitch_mm: self.pitch_mm - other.pitch_mm,
            thread_height_mm: self.thread_height_mm - other.thread_height_mm,
            taper_mm_per_m: self.taper_mm_per_m - other.taper_mm_per_m,
        }
    }
}
