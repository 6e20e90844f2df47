//! Calibration target definitions (`calib/targets/*.toml`): checkerboards and dot grids, and
//! the nominal 3D positions of their features in the target frame (mm, Z = 0 on the target).

use nalgebra::Point3;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Errors reading or checking a target definition.
#[derive(Debug, thiserror::Error)]
pub enum TargetError {
    /// The file could not be read.
    #[error("target file {path}: cannot read: {source}")]
    Io {
        /// The target file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The TOML is malformed or a key is missing / mistyped.
    #[error("target file {path}: {message}")]
    Parse {
        /// The target file (or `<inline>`).
        path: PathBuf,
        /// What is wrong, naming the key.
        message: String,
    },
    /// A `--checkerboard` pattern spec like `9x6` could not be read.
    #[error("pattern size `{text}`: expected COLSxROWS of inner corners, e.g. 9x6 (both >= 2)")]
    PatternSpec {
        /// The text given.
        text: String,
    },
}

/// A checkerboard: inner-corner grid of `cols` x `rows`, squares of `square_mm`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Checkerboard {
    /// Inner corners along a row (the target's X axis).
    pub cols: u32,
    /// Inner corners along a column (the target's Y axis).
    pub rows: u32,
    /// Square side, mm.
    pub square_mm: f64,
    /// Printed accuracy of the corner positions, micrometres (informational).
    #[serde(default)]
    pub accuracy_um: Option<f64>,
}

/// A dot (circle) grid: `cols` x `rows` dots at `pitch_mm`, each `dot_diameter_mm` across.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DotGrid {
    /// Dots along a row (the target's X axis).
    pub cols: u32,
    /// Dots along a column (the target's Y axis).
    pub rows: u32,
    /// Centre-to-centre spacing, mm.
    pub pitch_mm: f64,
    /// Dot diameter, mm.
    pub dot_diameter_mm: f64,
    /// Accuracy of the dot-to-dot distances, micrometres (the paper's target: 1.5 um).
    #[serde(default)]
    pub accuracy_um: Option<f64>,
}

/// A calibration target, as written in a target TOML file (`kind = "checkerboard" | "dots"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Target {
    /// A checkerboard.
    Checkerboard(Checkerboard),
    /// A dot grid.
    Dots(DotGrid),
}

impl Target {
    /// Reads a target TOML file.
    pub fn load(path: &Path) -> Result<Target, TargetError> {
        let text = std::fs::read_to_string(path).map_err(|source| TargetError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses target TOML text; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Target, TargetError> {
        let t: Target = toml::from_str(text).map_err(|e| TargetError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        t.validate(path)?;
        Ok(t)
    }

    /// The target as TOML text (as recorded in a capture manifest).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    fn validate(&self, path: &Path) -> Result<(), TargetError> {
        let bad = |m: String| TargetError::Parse {
            path: path.to_path_buf(),
            message: m,
        };
        let (cols, rows, pitch, key) = match self {
            Target::Checkerboard(c) => (c.cols, c.rows, c.square_mm, "square_mm"),
            Target::Dots(d) => (d.cols, d.rows, d.pitch_mm, "pitch_mm"),
        };
        if cols < 2 || rows < 2 {
            return Err(bad(format!(
                "cols = {cols}, rows = {rows}: expected at least 2 each"
            )));
        }
        if !(pitch.is_finite() && pitch > 0.0) {
            return Err(bad(format!(
                "{key} = {pitch}: expected a positive length in mm"
            )));
        }
        if let Target::Dots(d) = self {
            if !(d.dot_diameter_mm > 0.0 && d.dot_diameter_mm < d.pitch_mm) {
                return Err(bad(format!(
                    "dot_diameter_mm = {}: expected 0 < diameter < pitch_mm ({})",
                    d.dot_diameter_mm, d.pitch_mm
                )));
            }
        }
        Ok(())
    }

    /// Grid size (cols, rows) of the features.
    pub fn grid(&self) -> (u32, u32) {
        match self {
            Target::Checkerboard(c) => (c.cols, c.rows),
            Target::Dots(d) => (d.cols, d.rows),
        }
    }

    /// Feature spacing, mm.
    pub fn pitch_mm(&self) -> f64 {
        match self {
            Target::Checkerboard(c) => c.square_mm,
            Target::Dots(d) => d.pitch_mm,
        }
    }

    /// Nominal feature positions in the target frame, row-major (index = row * cols + col).
    pub fn object_points(&self) -> Vec<Point3<f64>> {
        let (cols, rows) = self.grid();
        let p = self.pitch_mm();
        (0..rows)
            .flat_map(|r| (0..cols).map(move |c| Point3::new(c as f64 * p, r as f64 * p, 0.0)))
            .collect()
    }

    /// A short description ("checkerboard 9x6, 25 mm").
    pub fn describe(&self) -> String {
        match self {
            Target::Checkerboard(c) => {
                format!(
                    "checkerboard {}x{} inner corners, {} mm squares",
                    c.cols, c.rows, c.square_mm
                )
            }
            Target::Dots(d) => format!(
                "dot grid {}x{}, pitch {} mm, dots {} mm",
                d.cols, d.rows, d.pitch_mm, d.dot_diameter_mm
            ),
        }
    }
}

/// Parses a `--checkerboard` pattern size such as `9x6` into (cols, rows).
pub fn parse_pattern_size(text: &str) -> Result<(u32, u32), TargetError> {
    let err = || TargetError::PatternSpec {
        text: text.to_string(),
    };
    let (a, b) = text.split_once(['x', 'X']).ok_or_else(err)?;
    let cols: u32 = a.trim().parse().map_err(|_| err())?;
    let rows: u32 = b.trim().parse().map_err(|_| err())?;
    if cols < 2 || rows < 2 {
        return Err(err());
    }
    Ok((cols, rows))
}
