//! Rig description (`hw/rigs/*.toml`): one probe in the paper's symbols and units (mm, degrees).

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The reference rig's file (`hw/rigs/reference.toml`), built in so it is available anywhere.
pub const REFERENCE_RIG_TOML: &str = include_str!("../../hw/rigs/reference.toml");

/// Errors from reading or checking a rig file.
#[derive(Debug, thiserror::Error)]
pub enum RigError {
    /// The file could not be read.
    #[error("rig file {path}: cannot read: {source}")]
    Io {
        /// The rig file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file is not valid TOML or misses / mistypes a key.
    #[error("rig file {path}: {message}")]
    Parse {
        /// The rig file.
        path: PathBuf,
        /// What the parser said, with the key.
        message: String,
    },
    /// A value is outside its allowed range.
    #[error("rig file {path}: key `{key}` = {value} is out of range: expected {expected}")]
    Range {
        /// The rig file.
        path: PathBuf,
        /// Dotted key, e.g. `stereo.alpha_deg`.
        key: String,
        /// The value found.
        value: f64,
        /// The expected range, in words.
        expected: String,
    },
    /// The rig is geometrically impossible.
    #[error("rig file {path}: impossible geometry: {reason}")]
    Geometry {
        /// The rig file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

/// Camera: sensor, lens and Brown-Conrady distortion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    /// Sensor width in pixels.
    pub width_px: u32,
    /// Sensor height in pixels.
    pub height_px: u32,
    /// Pixel pitch in micrometres (square pixels).
    pub pixel_pitch_um: f64,
    /// Lens focal length f in mm.
    pub focal_length_mm: f64,
    /// Principal point (u0, v0) in pixels.
    pub principal_point_px: [f64; 2],
    /// Brown-Conrady distortion [k1, k2, p1, p2, k3] on normalised coordinates.
    pub distortion: [f64; 5],
    /// Bit depth of the delivered frames: 8 or 12.
    pub bit_depth: u8,
    /// Working f-number N of the lens (sets diffraction blur, speckle grain and depth of
    /// field); rig files without it get [`DEFAULT_F_NUMBER`].
    #[serde(default = "default_f_number")]
    pub f_number: f64,
    /// Object distance the lens is focused at, measured along the folded optical path from the
    /// pinhole, mm; `None` = focused on the middle of the lit wall.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub focus_distance_mm: Option<f64>,
}

/// f-number of a rig file that does not give one: the deep-focus setting of the reference probe.
pub const DEFAULT_F_NUMBER: f64 = 8.0;

fn default_f_number() -> f64 {
    DEFAULT_F_NUMBER
}

/// The four-mirror stereo adapter (paper Sec. 3, Fig. 3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StereoSpec {
    /// Inner mirror angle alpha, degrees.
    pub alpha_deg: f64,
    /// Outer mirror angle beta, degrees.
    pub beta_deg: f64,
    /// Distance d from the camera pinhole to the inner mirrors' apex, mm.
    pub d_mm: f64,
    /// Distance L from the axis to the outer mirror, mm.
    pub l_mm: f64,
}

/// The four-faced reflecting prism (paper Sec. 4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PrismSpec {
    /// Base side length l (= 2w), mm.
    pub base_mm: f64,
    /// Base height h along the optical axis, mm.
    pub height_mm: f64,
    /// Angle gamma between a reflecting face and the base, degrees.
    pub gamma_deg: f64,
    /// Rotation theta of the prism about the optical axis, degrees.
    pub theta_deg: f64,
    /// Manufacturing errors of the four faces as built (digital twin; a real rig file leaves
    /// this out and the faces are the design values).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub face_errors: Option<[FaceErrorSpec; 4]>,
}

/// Manufacturing error of one prism face: a tilt about the face centre and an offset along
/// its normal (all zero by default).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaceErrorSpec {
    /// Error of the face-to-base angle gamma (tilt in the face's meridional plane), degrees.
    #[serde(default)]
    pub gamma_error_deg: f64,
    /// Error of the face normal's azimuth about the optical axis, degrees.
    #[serde(default)]
    pub azimuth_error_deg: f64,
    /// Offset of the face along its normal (towards +Z positive), mm.
    #[serde(default)]
    pub offset_mm: f64,
}

/// The cross-line laser.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LaserSpec {
    /// Wavelength, nm.
    pub wavelength_nm: f64,
    /// Azimuths of the fan lines about the optical axis, degrees (four, perpendicular).
    pub fan_azimuths_deg: [f64; 4],
    /// Sheet thickness (1/e^2 full width) at the wall, mm.
    pub line_width_mm: f64,
    /// Optical power, mW.
    pub power_mw: f64,
}

/// Placement of the probe in the pipe.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlacementSpec {
    /// Axial position of the prism base plane from the pipe's box face, mm (positive inwards).
    pub axial_position_mm: f64,
    /// Radial offset of the probe axis from the pipe axis, mm.
    pub radial_offset_mm: f64,
    /// Tilt of the probe axis against the pipe axis, degrees.
    pub tilt_deg: f64,
}

/// One probe, as read from a rig file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rig {
    /// Short name of the rig.
    pub name: String,
    /// Camera and lens.
    pub camera: CameraSpec,
    /// Mirror stereo adapter.
    pub stereo: StereoSpec,
    /// Reflecting prism.
    pub prism: PrismSpec,
    /// Cross-line laser.
    pub laser: LaserSpec,
    /// Placement in the pipe.
    pub placement: PlacementSpec,
}

impl Rig {
    /// Reads and parses a rig file with its range and closed-form checks ([`Rig::validate`]).
    pub fn load(path: &Path) -> Result<Rig, RigError> {
        let text = std::fs::read_to_string(path).map_err(|source| RigError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// The built-in reference rig.
    pub fn reference() -> Result<Rig, RigError> {
        Self::parse(REFERENCE_RIG_TOML, Path::new("hw/rigs/reference.toml"))
    }

    /// Parses rig TOML text; `path` is only used in error messages.
    pub fn parse(text: &str, path: &Path) -> Result<Rig, RigError> {
        let rig: Rig = toml::from_str(text).map_err(|e| RigError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        rig.validate(path)?;
        Ok(rig)
    }

    /// Checks every value's range and the design's closed-form conditions.
    pub fn validate(&self, path: &Path) -> Result<(), RigError> {
        let range = |key: &str, value: f64, lo: f64, hi: f64| -> Result<(), RigError> {
            if value.is_finite() && value >= lo && value <= hi {
                Ok(())
            } else {
                Err(RigError::Range {
                    path: path.to_path_buf(),
                    key: key.to_string(),
                    value,
                    expected: format!("{lo} to {hi}"),
                })
            }
        };
        let c = &self.camera;
        range("camera.width_px", c.width_px as f64, 16.0, 20000.0)?;
        range("camera.height_px", c.height_px as f64, 16.0, 20000.0)?;
        range("camera.pixel_pitch_um", c.pixel_pitch_um, 0.5, 50.0)?;
        range("camera.focal_length_mm", c.focal_length_mm, 1.0, 500.0)?;
        let (w, h) = (c.width_px as f64, c.height_px as f64);
        range(
            "camera.principal_point_px[0]",
            c.principal_point_px[0],
            0.0,
            w,
        )?;
        range(
            "camera.principal_point_px[1]",
            c.principal_point_px[1],
            0.0,
            h,
        )?;
        for (k, d) in c.distortion.iter().enumerate() {
            range(&format!("camera.distortion[{k}]"), *d, -100.0, 100.0)?;
        }
        range("camera.f_number", c.f_number, 0.7, 64.0)?;
        if let Some(s) = c.focus_distance_mm {
            range(
                "camera.focus_distance_mm",
                s,
                2.0 * c.focal_length_mm,
                1.0e6,
            )?;
        }
        if c.bit_depth != 8 && c.bit_depth != 12 {
            return Err(RigError::Range {
                path: path.to_path_buf(),
                key: "camera.bit_depth".into(),
                value: c.bit_depth as f64,
                expected: "8 or 12".into(),
            });
        }
        range("stereo.alpha_deg", self.stereo.alpha_deg, 1.0, 89.0)?;
        range("stereo.beta_deg", self.stereo.beta_deg, 1.0, 89.0)?;
        range("stereo.d_mm", self.stereo.d_mm, 0.0, 1000.0)?;
        range("stereo.l_mm", self.stereo.l_mm, 0.0, 1000.0)?;
        range("prism.base_mm", self.prism.base_mm, 0.1, 1000.0)?;
        range("prism.height_mm", self.prism.height_mm, 0.0, 5000.0)?;
        range("prism.gamma_deg", self.prism.gamma_deg, 1.0, 89.0)?;
        range("prism.theta_deg", self.prism.theta_deg, -180.0, 180.0)?;
        for (k, e) in self.prism.face_errors.iter().flatten().enumerate() {
            let key = |f: &str| format!("prism.face_errors[{k}].{f}");
            range(&key("gamma_error_deg"), e.gamma_error_deg, -2.0, 2.0)?;
            range(&key("azimuth_error_deg"), e.azimuth_error_deg, -2.0, 2.0)?;
            range(&key("offset_mm"), e.offset_mm, -1.0, 1.0)?;
        }
        range(
            "laser.wavelength_nm",
            self.laser.wavelength_nm,
            200.0,
            2000.0,
        )?;
        range("laser.line_width_mm", self.laser.line_width_mm, 0.001, 10.0)?;
        range("laser.power_mw", self.laser.power_mw, 0.0, 10000.0)?;
        range("placement.tilt_deg", self.placement.tilt_deg, -10.0, 10.0)?;
        range(
            "placement.axial_position_mm",
            self.placement.axial_position_mm,
            -1000.0,
            1000.0,
        )?;
        range(
            "placement.radial_offset_mm",
            self.placement.radial_offset_mm,
            -50.0,
            50.0,
        )?;
        if self.laser.fan_azimuths_deg.iter().any(|a| !a.is_finite()) {
            return Err(RigError::Range {
                path: path.to_path_buf(),
                key: "laser.fan_azimuths_deg".into(),
                value: f64::NAN,
                expected: "four finite azimuths, degrees".into(),
            });
        }
        self.check_geometry().map_err(|reason| RigError::Geometry {
            path: path.to_path_buf(),
            reason,
        })
    }

    /// Checks the closed-form conditions of the design: the half-field edge ray reaches each
    /// inner mirror and the virtual cameras converge (what needs ray tracing, every virtual
    /// camera seeing a prism face and each laser fan hitting its own, is `optics::check_imaging`).
    pub fn check_geometry(&self) -> Result<(), String> {
        let a = self.stereo.alpha_deg.to_radians();
        let f = self.camera.focal_length_mm;
        let pitch = self.camera.pixel_pitch_um * 1e-3;
        // Widest horizontal half-field measured from the principal point (mm on the sensor).
        let cx = self.camera.principal_point_px[0];
        let half_mm = (cx + 0.5).max(self.camera.width_px as f64 - 0.5 - cx) * pitch;
        // Sec. 3.2 prints the condition tan(alpha) > 2f/Sx; with the paper's own constants
        // (alpha 45, f 24, Sx 12) that fails, and the edge ray of the half field at
        // atan(Sx / 2f) only reaches an inner mirror inclined at alpha to X if
        // tan(alpha) < 2f/Sx (docs/optics.md).
        if a.tan() * half_mm >= f {
            return Err(format!(
                "tan(alpha) = {:.4} must be < 2f/Sx = {:.4} (alpha {} deg, f {} mm, half sensor \
                 {:.3} mm): the edge rays of the half field run parallel to or away from the \
                 inner mirror",
                a.tan(),
                f / half_mm,
                self.stereo.alpha_deg,
                f,
                half_mm
            ));
        }
        if self.stereo.beta_deg <= self.stereo.alpha_deg {
            return Err(format!(
                "beta ({} deg) must exceed alpha ({} deg): the virtual cameras must converge \
                 towards the axis",
                self.stereo.beta_deg, self.stereo.alpha_deg
            ));
        }
        Ok(())
    }

    /// The rig as designed: the same rig without the prism's manufacturing errors.
    pub fn nominal(&self) -> Rig {
        let mut r = self.clone();
        r.prism.face_errors = None;
        r
    }

    /// Sensor width Sx in mm.
    pub fn sensor_width_mm(&self) -> f64 {
        self.camera.width_px as f64 * self.camera.pixel_pitch_um * 1e-3
    }

    /// Sensor height Sy in mm.
    pub fn sensor_height_mm(&self) -> f64 {
        self.camera.height_px as f64 * self.camera.pixel_pitch_um * 1e-3
    }

    /// Focal length in pixels.
    pub fn focal_px(&self) -> f64 {
        self.camera.focal_length_mm / (self.camera.pixel_pitch_um * 1e-3)
    }

    /// Laser speckle grain on the sensor (about 2.44 lambda N, the Airy disc diameter), pixels.
    pub fn speckle_grain_px(&self) -> f64 {
        2.44 * self.laser.wavelength_nm * 1e-3 * self.camera.f_number / self.camera.pixel_pitch_um
    }

    /// Diffraction blur of the lens at the laser wavelength: the Gaussian 1-sigma that best fits
    /// the Airy pattern (0.42 lambda N), pixels.
    pub fn diffraction_sigma_px(&self) -> f64 {
        0.42 * self.laser.wavelength_nm * 1e-3 * self.camera.f_number / self.camera.pixel_pitch_um
    }

    /// Defocus blur of a point at optical path `path_mm` with the lens focused at `focus_mm`:
    /// the Gaussian 1-sigma (a quarter of the thin-lens blur circle's diameter), pixels.
    pub fn defocus_sigma_px(&self, path_mm: f64, focus_mm: f64) -> f64 {
        let f = self.camera.focal_length_mm;
        if !(path_mm > f && focus_mm > f) {
            return 0.0;
        }
        let aperture = f / self.camera.f_number;
        let circle_mm = aperture * f / (focus_mm - f) * (path_mm - focus_mm).abs() / path_mm;
        0.25 * circle_mm / (self.camera.pixel_pitch_um * 1e-3)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A change to a valid rig.
    type Change = fn(&mut Rig);

    fn reference() -> Rig {
        Rig::reference().expect("the reference rig is valid")
    }

    /// The key the validation names for a changed rig, or None if it passes.
    fn refused_key(change: impl FnOnce(&mut Rig)) -> Option<String> {
        let mut r = reference();
        change(&mut r);
        match r.validate(Path::new("manifest.json")) {
            Ok(()) => None,
            Err(RigError::Range { key, .. }) => Some(key),
            Err(e) => Some(e.to_string()),
        }
    }

    #[test]
    fn out_of_range_values_are_refused_by_key() {
        let cases: [(&str, Change); 10] = [
            ("stereo.alpha_deg", |r| r.stereo.alpha_deg = 95.0),
            ("camera.f_number", |r| r.camera.f_number = 0.0),
            ("camera.focus_distance_mm", |r| {
                r.camera.focus_distance_mm = Some(1.0)
            }),
            ("camera.bit_depth", |r| r.camera.bit_depth = 7),
            ("laser.line_width_mm", |r| r.laser.line_width_mm = 1e308),
            ("laser.line_width_mm", |r| r.laser.line_width_mm = f64::NAN),
            ("camera.principal_point_px[0]", |r| {
                r.camera.principal_point_px[0] = f64::INFINITY
            }),
            ("camera.distortion[1]", |r| {
                r.camera.distortion[1] = f64::NAN
            }),
            ("placement.axial_position_mm", |r| {
                r.placement.axial_position_mm = 1e9
            }),
            ("camera.width_px", |r| r.camera.width_px = 4_000_000_000),
        ];
        for (key, change) in cases {
            assert_eq!(refused_key(change).as_deref(), Some(key));
        }
        assert_eq!(refused_key(|_| {}), None);
    }

    #[test]
    fn the_error_names_file_key_and_range() {
        let mut r = reference();
        r.stereo.alpha_deg = 95.0;
        let e = r
            .validate(Path::new("cap/manifest.json"))
            .expect_err("refused");
        let text = e.to_string();
        assert!(text.contains("cap/manifest.json"), "{text}");
        assert!(text.contains("stereo.alpha_deg"), "{text}");
        assert!(text.contains("1 to 89"), "{text}");
    }

    #[test]
    fn lens_fields_default_and_give_the_airy_grain() {
        // A rig file from before the lens fields loads with f/8 and auto focus.
        let old: String = REFERENCE_RIG_TOML
            .lines()
            .filter(|l| !l.starts_with("f_number") && !l.starts_with("focus_distance_mm"))
            .collect::<Vec<_>>()
            .join("\n");
        let r = Rig::parse(&old, Path::new("old.toml")).expect("old rig file loads");
        assert_eq!(r.camera.f_number, DEFAULT_F_NUMBER);
        assert_eq!(r.camera.focus_distance_mm, None);
        // 2.44 * 0.45 um * 8 / 3.45 um = 2.55 px; Airy sigma 0.42 * 0.45 * 8 / 3.45 = 0.44 px.
        assert!(
            (r.speckle_grain_px() - 2.546).abs() < 0.01,
            "{}",
            r.speckle_grain_px()
        );
        assert!((r.diffraction_sigma_px() - 0.438).abs() < 0.01);
        // In focus: no defocus blur; 10 mm off at 100 mm, f/8: circle 1.5 * 12/88 * 10/110 mm.
        assert_eq!(r.defocus_sigma_px(100.0, 100.0), 0.0);
        let expect = 0.25 * 1.5 * 12.0 / 88.0 * 10.0 / 110.0 / 0.00345;
        assert!((r.defocus_sigma_px(110.0, 100.0) - expect).abs() < 1e-9);
    }
}
