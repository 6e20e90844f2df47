//! The calibration model the measurement pipeline reads (docs/calibration-format.md): the
//! virtual stereo pair's intrinsics and distortion, their relative pose, the four prism face
//! mirror planes, and where the calibration came from.
//!
//! Conventions: pixel coordinates are full-sensor coordinates (u right, v down, pixel centres
//! at integers). The *stereo frame* is the left virtual camera's frame (x right, y down, z
//! forward). The relative pose follows OpenCV: a point `x_l` in the left camera's frame is
//! `R x_l + T` in the right camera's frame. "Left" and "right" are the paper's virtual
//! cameras O_l and O_r; O_r looks through the sensor half u < W/2.

use super::geom::{Plane, RigidTransform};
use super::lens::Intrinsics;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Largest sensor side a calibration may describe, pixels (as a rig's camera).
pub const MAX_SENSOR_SIDE_PX: u32 = 20_000;

/// Checks that `r` is a finite proper rotation (orthonormal, determinant +1).
fn check_rotation(r: &nalgebra::Matrix3<f64>) -> Result<(), &'static str> {
    if !r.iter().all(|x| x.is_finite()) {
        return Err("a finite rotation matrix");
    }
    let off = (r.transpose() * r - nalgebra::Matrix3::identity())
        .abs()
        .max();
    if off > 1e-4 || (r.determinant() - 1.0).abs() > 1e-4 {
        return Err("a rotation matrix (orthonormal rows, determinant +1)");
    }
    Ok(())
}

/// Current version of the calibration file format.
pub const CALIBRATION_FORMAT_VERSION: u32 = 1;

/// Errors from reading or writing a calibration file.
#[derive(Debug, thiserror::Error)]
pub enum CalibFileError {
    /// The file could not be read or written.
    #[error("calibration file {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file is not a valid calibration.
    #[error("calibration file {path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong, naming the field.
        message: String,
    },
    /// A value is outside its allowed range (or not finite).
    #[error("calibration file {path}: `{field}` = {value} is out of range: expected {expected}")]
    Range {
        /// The file.
        path: PathBuf,
        /// The field, e.g. `left.intrinsics.fx` or `prism_faces[2].normal`.
        field: String,
        /// The value found, as text.
        value: String,
        /// The expected range, in words.
        expected: String,
    },
    /// Refused to overwrite an existing calibration.
    #[error(
        "calibration file {path} exists: refusing to overwrite it (pass --force to replace it)"
    )]
    Exists {
        /// The file.
        path: PathBuf,
    },
}

/// One virtual camera: the sensor columns it occupies and its intrinsics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VirtualCameraCalib {
    /// Sensor columns [start, end) of this camera's half.
    pub columns: [u32; 2],
    /// Intrinsics in full-sensor pixels.
    pub intrinsics: Intrinsics,
}

/// Where a calibration came from.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Provenance {
    /// "truth" (rendered by the twin), "solved" (from images) or "design" (rig file values).
    pub source: String,
    /// Calibration target used, if any.
    #[serde(default)]
    pub target: Option<String>,
    /// Images used in the solve.
    #[serde(default)]
    pub images: Vec<String>,
    /// Overall RMS reprojection error, pixels.
    #[serde(default)]
    pub rms_px: Option<f64>,
    /// Per-image RMS reprojection errors, pixels.
    #[serde(default)]
    pub per_image_rms_px: Vec<f64>,
    /// ISO 8601 date-time of the calibration.
    #[serde(default)]
    pub date: String,
    /// The command that made it.
    #[serde(default)]
    pub command: String,
    /// Free notes (for example "prism faces from design values: no ring capture").
    #[serde(default)]
    pub notes: Vec<String>,
}

/// The full calibration of one probe.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// File format version.
    pub format_version: u32,
    /// Sensor size [width, height] in pixels.
    pub image_size: [u32; 2],
    /// The paper's left virtual camera O_l.
    pub left: VirtualCameraCalib,
    /// The paper's right virtual camera O_r.
    pub right: VirtualCameraCalib,
    /// Right camera from left camera: x_r = R x_l + T (OpenCV convention).
    pub right_from_left: RigidTransform,
    /// Mirror planes of the four prism faces in the stereo (left camera) frame, face 0..3.
    pub prism_faces: [Plane; 4],
    /// Probe frame (paper's frame: Z along the probe axis) from the stereo frame.
    pub probe_from_left: RigidTransform,
    /// Where this calibration came from.
    pub provenance: Provenance,
}

impl Calibration {
    /// Stereo baseline |T|, mm.
    pub fn baseline_mm(&self) -> f64 {
        self.right_from_left.t().norm()
    }

    /// Reads a calibration file.
    pub fn load(path: &Path) -> Result<Calibration, CalibFileError> {
        let text = std::fs::read_to_string(path).map_err(|source| CalibFileError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let cal: Calibration = serde_json::from_str(&text).map_err(|e| {
            // A single-camera result (`calib solve --images DIR`) is a different file.
            let kind = serde_json::from_str::<serde_json::Value>(&text)
                .ok()
                .and_then(|v| v.get("kind").and_then(|k| k.as_str()).map(str::to_owned));
            let message = match kind.as_deref() {
                Some("camera") => "a single-camera calibration; this needs the probe's stereo \
                    calibration (calib solve --images CAPTURE --split-halves, or --left DIR \
                    --right DIR)"
                    .to_string(),
                _ => e.to_string(),
            };
            CalibFileError::Invalid {
                path: path.to_path_buf(),
                message,
            }
        })?;
        if cal.format_version != CALIBRATION_FORMAT_VERSION {
            return Err(CalibFileError::Invalid {
                path: path.to_path_buf(),
                message: format!(
                    "format_version {} is not supported (expected {})",
                    cal.format_version, CALIBRATION_FORMAT_VERSION
                ),
            });
        }
        cal.validate(path)?;
        Ok(cal)
    }

    /// Checks every value's range: the sensor size, each camera's columns inside it, finite
    /// intrinsics with positive focal lengths, proper rotations, a non-zero baseline and unit
    /// prism-face normals. `path` names the file in the error.
    pub fn validate(&self, path: &Path) -> Result<(), CalibFileError> {
        let err = |field: &str, value: String, expected: &str| CalibFileError::Range {
            path: path.to_path_buf(),
            field: field.to_string(),
            value,
            expected: expected.to_string(),
        };
        let range = |field: &str, x: f64, lo: f64, hi: f64| -> Result<(), CalibFileError> {
            if x.is_finite() && (lo..=hi).contains(&x) {
                Ok(())
            } else {
                Err(err(field, x.to_string(), &format!("{lo} to {hi}")))
            }
        };
        let [w, h] = self.image_size;
        for (k, n) in [w, h].into_iter().enumerate() {
            if !(16..=MAX_SENSOR_SIDE_PX).contains(&n) {
                return Err(err(
                    &format!("image_size[{k}]"),
                    n.to_string(),
                    &format!("16 to {MAX_SENSOR_SIDE_PX} pixels"),
                ));
            }
        }
        for (name, cam) in [("left", &self.left), ("right", &self.right)] {
            let [c0, c1] = cam.columns;
            if !(c0 < c1 && c1 <= w) {
                return Err(err(
                    &format!("{name}.columns"),
                    format!("[{c0}, {c1}]"),
                    &format!("[start, end) with start < end <= image_size[0] = {w}"),
                ));
            }
            let k = &cam.intrinsics;
            let f = |p: &str| format!("{name}.intrinsics.{p}");
            let (wf, hf) = (f64::from(w), f64::from(h));
            range(&f("fx"), k.fx, 1.0, 1e6)?;
            range(&f("fy"), k.fy, 1.0, 1e6)?;
            range(&f("cx"), k.cx, -wf, 2.0 * wf)?;
            range(&f("cy"), k.cy, -hf, 2.0 * hf)?;
            range(&f("skew"), k.skew, -1e4, 1e4)?;
            for (i, d) in k.dist.iter().enumerate() {
                range(&f(&format!("dist[{i}]")), *d, -1e3, 1e3)?;
            }
        }
        for (name, t) in [
            ("right_from_left", &self.right_from_left),
            ("probe_from_left", &self.probe_from_left),
        ] {
            check_rotation(&t.r()).map_err(|why| {
                err(
                    &format!("{name}.rotation"),
                    format!("{:?}", t.rotation),
                    why,
                )
            })?;
            for (i, x) in t.translation.iter().enumerate() {
                range(&format!("{name}.translation[{i}]"), *x, -1e4, 1e4)?;
            }
        }
        let baseline = self.baseline_mm();
        if baseline <= 1e-6 {
            return Err(err(
                "right_from_left.translation",
                format!("{:?}", self.right_from_left.translation),
                "a non-zero baseline (the two views from different centres)",
            ));
        }
        for (k, p) in self.prism_faces.iter().enumerate() {
            let n = p.normal;
            if !(n.iter().all(|x| x.is_finite()) && (n.norm() - 1.0).abs() <= 1e-3) {
                return Err(err(
                    &format!("prism_faces[{k}].normal"),
                    format!("[{}, {}, {}]", n.x, n.y, n.z),
                    "a unit vector (length 1)",
                ));
            }
            range(&format!("prism_faces[{k}].d"), p.d, -1e4, 1e4)?;
        }
        Ok(())
    }

    /// Writes the calibration; refuses to replace an existing file unless `overwrite`.
    pub fn save(&self, path: &Path, overwrite: bool) -> Result<(), CalibFileError> {
        if path.exists() && !overwrite {
            return Err(CalibFileError::Exists {
                path: path.to_path_buf(),
            });
        }
        let text = serde_json::to_string_pretty(self).map_err(|e| CalibFileError::Invalid {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        super::fs::write_atomic(path, text.as_bytes()).map_err(|source| CalibFileError::Io {
            path: path.to_path_buf(),
            source,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A change to a valid calibration.
    type Change = fn(&mut Calibration);

    const REFERENCE: &str = include_str!("../../calib/reference/reference-calib.json");

    fn reference() -> Calibration {
        serde_json::from_str(REFERENCE).expect("the reference calibration parses")
    }

    /// The field the validation names for a changed calibration, or None if it passes.
    fn refused_field(change: impl FnOnce(&mut Calibration)) -> Option<String> {
        let mut c = reference();
        change(&mut c);
        match c.validate(Path::new("calib.json")) {
            Ok(()) => None,
            Err(CalibFileError::Range { field, .. }) => Some(field),
            Err(e) => Some(e.to_string()),
        }
    }

    #[test]
    fn out_of_range_values_are_refused_by_field() {
        let cases: [(&str, Change); 9] = [
            ("left.columns", |c| c.left.columns = [1000, 10]),
            ("right.columns", |c| c.right.columns = [0, 1_000_000]),
            ("left.intrinsics.fx", |c| c.left.intrinsics.fx = 0.0),
            ("right.intrinsics.fy", |c| c.right.intrinsics.fy = f64::NAN),
            ("prism_faces[2].normal", |c| {
                c.prism_faces[2].normal = nalgebra::Vector3::zeros()
            }),
            ("image_size[0]", |c| c.image_size[0] = 4_000_000_000),
            ("right_from_left.rotation", |c| {
                c.right_from_left.rotation[0][0] = 2.0
            }),
            ("right_from_left.translation", |c| {
                c.right_from_left.translation = [0.0; 3]
            }),
            ("probe_from_left.translation[1]", |c| {
                c.probe_from_left.translation[1] = f64::INFINITY
            }),
        ];
        for (field, change) in cases {
            assert_eq!(refused_field(change).as_deref(), Some(field));
        }
        assert_eq!(refused_field(|_| {}), None);
    }

    #[test]
    fn load_validates_and_names_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("calib.json");
        let mut c = reference();
        c.left.intrinsics.fx = 0.0;
        std::fs::write(&path, serde_json::to_string(&c).expect("json")).expect("written");
        let e = Calibration::load(&path).expect_err("refused");
        let text = e.to_string();
        assert!(text.contains("calib.json"), "{text}");
        assert!(text.contains("left.intrinsics.fx"), "{text}");
        assert!(text.contains("1 to 1000000"), "{text}");
    }
}
