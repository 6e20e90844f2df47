//! The calibration model the measurement pipeline reads (docs/calibration-format.md): the
//! virtual stereo pair's intrinsics and distortion, their relative pose, the four prism face
//! mirror planes, and where the calibration came from.
//!
//! Conventions: pixel coordinates are full-sensor coordinates (u right, v down, pixel centres
//! at integers). The *stereo frame* is the left virtual camera's frame (x right, y down, z
//! forward). The relative pose follows OpenCV: a point `x_l` in the left camera's frame is
//! `R x_l + T` in the right camera's frame. "Left" and "right" are the paper's virtual
//! cameras O_l and O_r; O_r looks through the sensor half u < W/2.

use nalgebra::{Matrix3, Point2, Point3, Vector3};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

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
    /// Refused to overwrite an existing calibration.
    #[error(
        "calibration file {path} exists: refusing to overwrite it (pass --force to replace it)"
    )]
    Exists {
        /// The file.
        path: PathBuf,
    },
}

/// Pinhole intrinsics with Brown-Conrady distortion, in full-sensor pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length along u, pixels.
    pub fx: f64,
    /// Focal length along v, pixels.
    pub fy: f64,
    /// Principal point u, pixels.
    pub cx: f64,
    /// Principal point v, pixels.
    pub cy: f64,
    /// Skew (u per unit normalised y), pixels; 0 for square modern sensors.
    #[serde(default)]
    pub skew: f64,
    /// Distortion [k1, k2, p1, p2, k3] (OpenCV order) on normalised coordinates.
    pub dist: [f64; 5],
}

impl Intrinsics {
    /// Applies distortion to a normalised image point (x/z, y/z).
    pub fn distort_normalized(&self, x: f64, y: f64) -> (f64, f64) {
        let [k1, k2, p1, p2, k3] = self.dist;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        (xd, yd)
    }

    /// Maps a distorted normalised point to pixels.
    pub fn normalized_to_pixel(&self, xd: f64, yd: f64) -> Point2<f64> {
        Point2::new(
            self.fx * xd + self.skew * yd + self.cx,
            self.fy * yd + self.cy,
        )
    }

    /// Projects a point in this camera's frame to pixels; `None` behind the camera.
    pub fn project(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        if p.z <= 0.0 {
            return None;
        }
        let (xd, yd) = self.distort_normalized(p.x / p.z, p.y / p.z);
        Some(self.normalized_to_pixel(xd, yd))
    }

    /// Undistorts a pixel to the normalised ideal image point (x/z, y/z).
    pub fn undistort_pixel(&self, u: f64, v: f64) -> (f64, f64) {
        let yd = (v - self.cy) / self.fy;
        let xd = (u - self.cx - self.skew * yd) / self.fx;
        let (mut x, mut y) = (xd, yd);
        // Fixed-point iteration, then Newton polish with a numerical Jacobian.
        for _ in 0..20 {
            let (ex, ey) = self.distort_normalized(x, y);
            x -= ex - xd;
            y -= ey - yd;
        }
        for _ in 0..3 {
            let h = 1e-7;
            let (fx0, fy0) = self.distort_normalized(x, y);
            let (fxx, fyx) = self.distort_normalized(x + h, y);
            let (fxy, fyy) = self.distort_normalized(x, y + h);
            let (a, b, c, d) = (
                (fxx - fx0) / h,
                (fxy - fx0) / h,
                (fyx - fy0) / h,
                (fyy - fy0) / h,
            );
            let det = a * d - b * c;
            if det.abs() < 1e-12 {
                break;
            }
            let (rx, ry) = (fx0 - xd, fy0 - yd);
            x -= (d * rx - b * ry) / det;
            y -= (-c * rx + a * ry) / det;
        }
        (x, y)
    }

    /// Unit ray direction in this camera's frame for a pixel.
    pub fn pixel_ray(&self, u: f64, v: f64) -> Vector3<f64> {
        let (x, y) = self.undistort_pixel(u, v);
        Vector3::new(x, y, 1.0).normalize()
    }
}

/// One virtual camera: the sensor columns it occupies and its intrinsics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VirtualCameraCalib {
    /// Sensor columns [start, end) of this camera's half.
    pub columns: [u32; 2],
    /// Intrinsics in full-sensor pixels.
    pub intrinsics: Intrinsics,
}

/// A plane {x : n . x = d} with unit normal n.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Plane {
    /// Unit normal.
    pub normal: [f64; 3],
    /// Signed distance from the origin along the normal, mm.
    pub d: f64,
}

impl Plane {
    /// Mirror image of a point through this plane (Eq. 1).
    pub fn reflect_point(&self, p: &Point3<f64>) -> Point3<f64> {
        let n = Vector3::from(self.normal);
        p - n * (2.0 * (n.dot(&p.coords) - self.d))
    }

    /// Mirror image of a direction through this plane.
    pub fn reflect_dir(&self, v: &Vector3<f64>) -> Vector3<f64> {
        let n = Vector3::from(self.normal);
        v - n * (2.0 * n.dot(v))
    }
}

/// A rigid transform x' = R x + t.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RigidTransform {
    /// Rotation matrix, row-major.
    pub rotation: [[f64; 3]; 3],
    /// Translation, mm.
    pub translation: [f64; 3],
}

impl RigidTransform {
    /// The identity transform.
    pub fn identity() -> Self {
        Self::from_parts(&Matrix3::identity(), &Vector3::zeros())
    }

    /// Builds the transform from a rotation matrix and translation.
    pub fn from_parts(r: &Matrix3<f64>, t: &Vector3<f64>) -> Self {
        let mut rotation = [[0.0; 3]; 3];
        for (i, row) in rotation.iter_mut().enumerate() {
            for (j, x) in row.iter_mut().enumerate() {
                *x = r[(i, j)];
            }
        }
        Self {
            rotation,
            translation: [t.x, t.y, t.z],
        }
    }

    /// Rotation as a matrix.
    pub fn r(&self) -> Matrix3<f64> {
        Matrix3::from_fn(|i, j| self.rotation[i][j])
    }

    /// Translation as a vector.
    pub fn t(&self) -> Vector3<f64> {
        Vector3::from(self.translation)
    }

    /// Applies the transform to a point.
    pub fn apply(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.r() * p.coords + self.t())
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Self {
        let rt = self.r().transpose();
        Self::from_parts(&rt, &(-(rt * self.t())))
    }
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
        Ok(cal)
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
        crate::capture::write_atomic(path, text.as_bytes()).map_err(|source| CalibFileError::Io {
            path: path.to_path_buf(),
            source,
        })
    }
}
