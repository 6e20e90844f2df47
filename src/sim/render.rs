//! The renderer: what the probe's camera sees of the lit thread wall, with ground truth.
//!
//! Every pixel ray goes through `optics::Probe` (lens, adapter mirrors, prism face) and meets
//! the thread wall exactly ([`WallMarcher`]). Pixels near where the lit wall projects (found by
//! projecting the true lit curves) are supersampled and traced exactly, with the laser sheet's
//! Gaussian cross-profile and shadowing of the laser by the teeth; the rest of the frame (wall
//! under ambient light only) is traced on a coarse grid and interpolated.

use super::sensor::{gaussian_blur, hash_words, variable_gaussian_blur, SensorModel, Speckle};
use super::surface::{ProbePose, SettingRing, WallMarcher};
use crate::base::rig::Rig;
use crate::base::Ray;
use crate::base::{FrameImage, View};
use crate::capture::{CentrelineTruth, FrameTruth, SectionTruth, Truth};
use crate::optics::probe::LASER_ORIGIN_Z_MM;
use crate::optics::Probe;
use crate::thread::spec::InternalThread;
use nalgebra::{Isometry3, Point2, Point3, Vector3};

/// Errors of the renderer.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The rig cannot image the thread (no face lit, nothing visible).
    #[error("rig `{rig}`: {reason}")]
    Geometry {
        /// Rig name.
        rig: String,
        /// What is wrong.
        reason: String,
    },
    /// An option is out of range.
    #[error("simulation option {name} = {value} is out of range: expected {expected}")]
    Option {
        /// Option name.
        name: String,
        /// Value given.
        value: f64,
        /// Allowed range.
        expected: String,
    },
}

/// Rendering options (levels as fractions of the output's full scale, noise in DN).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimOptions {
    /// Seed of every random quantity (noise, speckle).
    pub seed: u64,
    /// Read noise, 1-sigma, DN of the output depth.
    pub noise_dn: f64,
    /// Photon shot noise on or off.
    pub shot_noise: bool,
    /// Speckle contrast (std / mean); 0 turns speckle off.
    pub speckle_contrast: f64,
    /// Speckle grain size (FWHM of the intensity autocorrelation), pixels; `None` = from the
    /// rig's lens, 2.44 lambda N on the sensor ([`Rig::speckle_grain_px`]).
    pub speckle_grain_px: Option<f64>,
    /// Lens blur, Gaussian 1-sigma, pixels, the same over the frame; `None` = from the rig's
    /// lens: diffraction (Airy, [`Rig::diffraction_sigma_px`]) and defocus of each pixel's
    /// optical path against the focus distance ([`Rig::defocus_sigma_px`]).
    pub blur_sigma_px: Option<f64>,
    /// Errors the measurement model does not know (each switchable; see [`Unmodelled`]).
    pub unmodelled: Unmodelled,
    /// Ambient light on a wall facing the camera, fraction of full scale.
    pub ambient_level: f64,
    /// Laser peak on a wall facing the laser (before speckle), fraction of full scale.
    pub laser_peak_level: f64,
    /// Supersampling per axis near the laser lines.
    pub supersample: u32,
    /// Probe rotation about its axis between frames, degrees.
    pub rotate_deg_per_frame: f64,
    /// Full-well capacity at full scale, electrons (sets the shot noise).
    pub full_well_e: f64,
    /// Exposure time written to the manifest, microseconds.
    pub exposure_us: f64,
    /// Spacing of the coarse ambient grid, pixels.
    pub ambient_grid_px: u32,
    /// Worker threads: 1 renders on the calling thread, any other value on the crate's shared
    /// pool (one persistent worker per core).
    pub threads: usize,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            seed: 0,
            noise_dn: 2.0,
            shot_noise: true,
            speckle_contrast: 0.25,
            speckle_grain_px: None,
            blur_sigma_px: None,
            unmodelled: Unmodelled::default(),
            ambient_level: 0.035,
            laser_peak_level: 0.75,
            supersample: 2,
            rotate_deg_per_frame: 0.0,
            full_well_e: 10000.0,
            exposure_us: 2000.0,
            ambient_grid_px: 4,
            threads: 0,
        }
    }
}

impl SimOptions {
    /// Options for an ideal render: no noise, no speckle, no wall roughness (for tests of
    /// geometry); the lens blur and the systematic unmodelled errors stay.
    pub fn noise_free(seed: u64) -> SimOptions {
        SimOptions {
            seed,
            noise_dn: 0.0,
            shot_noise: false,
            speckle_contrast: 0.0,
            unmodelled: Unmodelled {
                roughness: 0.0,
                ..Unmodelled::default()
            },
            ..SimOptions::default()
        }
    }

    /// The twin as it was before the lens model (issue 11): speckle grain 1.5 px, uniform blur
    /// 0.5 px, nothing unmodelled. For comparisons only.
    pub fn legacy(seed: u64) -> SimOptions {
        SimOptions {
            seed,
            speckle_grain_px: Some(1.5),
            blur_sigma_px: Some(0.5),
            unmodelled: Unmodelled::none(),
            ..SimOptions::default()
        }
    }

    fn check(&self) -> Result<(), SimError> {
        let bad = |name: &str, value: f64, expected: &str| SimError::Option {
            name: name.into(),
            value,
            expected: expected.into(),
        };
        if !(self.noise_dn >= 0.0 && self.noise_dn <= 1000.0) {
            return Err(bad("noise_dn", self.noise_dn, "0 to 1000 DN"));
        }
        if !(0.0..=1.0).contains(&self.speckle_contrast) {
            return Err(bad("speckle_contrast", self.speckle_contrast, "0 to 1"));
        }
        if !(self.supersample >= 1 && self.supersample <= 8) {
            return Err(bad("supersample", self.supersample as f64, "1 to 8"));
        }
        if !(self.ambient_grid_px >= 1 && self.ambient_grid_px <= 64) {
            return Err(bad(
                "ambient_grid_px",
                self.ambient_grid_px as f64,
                "1 to 64",
            ));
        }
        if !(self.rotate_deg_per_frame.is_finite() && self.rotate_deg_per_frame.abs() <= 360.0) {
            return Err(bad(
                "rotate_deg_per_frame",
                self.rotate_deg_per_frame,
                "-360 to 360 degrees",
            ));
        }
        if let Some(b) = self.blur_sigma_px {
            if !(0.0..=10.0).contains(&b) {
                return Err(bad("blur_sigma_px", b, "0 to 10 px"));
            }
        }
        if let Some(g) = self.speckle_grain_px {
            if !(0.3..=20.0).contains(&g) {
                return Err(bad("speckle_grain_px", g, "0.3 to 20 px"));
            }
        }
        self.unmodelled.check()
    }
}

/// What the measurement model does not know, rendered by the twin (each 0 turns it off).
///
/// Defaults, documented in docs/measurement.md ("The twin's lens and what it adds"): a quarter
/// wave of low-order form on each prism face, 0.1 px of radial distortion beyond the 5-term
/// Brown model at the sensor corner, the sheet's thickness varying by +-10 % and its power by
/// +-20 % along the line, and a wall reflectance texture of 10 % (0.05 mm grains).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Unmodelled {
    /// Peak-to-valley form error of each prism face (power and astigmatism), waves at the
    /// laser wavelength; it tilts the camera rays' reflection normal smoothly over the face.
    pub face_flatness_waves: f64,
    /// Radial distortion beyond the Brown model (an r^9 displacement), pixels at the sensor
    /// corner.
    pub extra_distortion_px: f64,
    /// Relative variation of the sheet's thickness along the line (amplitude).
    pub line_width_variation: f64,
    /// Relative variation of the sheet's power along the line (amplitude).
    pub line_intensity_variation: f64,
    /// Relative std of the wall's reflectance texture (roughness beyond speckle).
    pub roughness: f64,
}

impl Default for Unmodelled {
    fn default() -> Self {
        Unmodelled {
            face_flatness_waves: 0.25,
            extra_distortion_px: 0.1,
            line_width_variation: 0.1,
            line_intensity_variation: 0.2,
            roughness: 0.1,
        }
    }
}

/// Correlation length of the wall's reflectance texture, mm.
const ROUGHNESS_GRAIN_MM: f64 = 0.05;

impl Unmodelled {
    /// Nothing beyond the measurement model.
    pub fn none() -> Unmodelled {
        Unmodelled {
            face_flatness_waves: 0.0,
            extra_distortion_px: 0.0,
            line_width_variation: 0.0,
            line_intensity_variation: 0.0,
            roughness: 0.0,
        }
    }

    fn check(&self) -> Result<(), SimError> {
        let items = [
            (
                "unmodelled.face_flatness_waves",
                self.face_flatness_waves,
                10.0,
            ),
            (
                "unmodelled.extra_distortion_px",
                self.extra_distortion_px,
                10.0,
            ),
            (
                "unmodelled.line_width_variation",
                self.line_width_variation,
                0.5,
            ),
            (
                "unmodelled.line_intensity_variation",
                self.line_intensity_variation,
                0.9,
            ),
            ("unmodelled.roughness", self.roughness, 0.5),
        ];
        for (name, value, hi) in items {
            if !(value.is_finite() && value.abs() <= hi) {
                return Err(SimError::Option {
                    name: name.into(),
                    value,
                    expected: format!("-{hi} to {hi}"),
                });
            }
        }
        Ok(())
    }
}

/// The lens as the twin images with it: blur, speckle grain and focus, from the rig.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LensModel {
    /// Speckle grain (FWHM of the intensity autocorrelation), pixels.
    pub speckle_grain_px: f64,
    /// Diffraction blur, Gaussian 1-sigma, pixels.
    pub diffraction_sigma_px: f64,
    /// Object distance in focus along the folded optical path, mm.
    pub focus_distance_mm: f64,
    /// A uniform blur replacing diffraction and defocus, pixels (an explicit override).
    pub uniform_blur_px: Option<f64>,
}

/// One lit curve on the wall: the laser sheet of one face meeting the thread.
#[derive(Debug, Clone, PartialEq)]
pub struct LitSection {
    /// Prism face 0..3.
    pub face: u8,
    /// Fan azimuth about the probe axis, radians.
    pub azimuth_rad: f64,
    /// Lit wall points in the probe frame, mm, in sweep order (gaps where teeth shadow).
    pub points_probe: Vec<Point3<f64>>,
}

/// The digital twin of one rig in one threaded pipe.
#[derive(Debug, Clone)]
pub struct Simulator {
    rig: Rig,
    probe: Probe,
    thread: InternalThread,
    options: SimOptions,
    sensor: SensorModel,
    ring: Option<SettingRing>,
    lens: LensModel,
    /// The real pinhole unfolded through both adapter mirrors, [right, left] view.
    virtual_pinholes: [Point3<f64>; 2],
    /// Per prism face: centre, in-face unit axes and radius of the face (for its form error).
    face_frames: [FaceFrame; 4],
}

/// A prism face's own frame for its form error.
#[derive(Debug, Clone, Copy, PartialEq)]
struct FaceFrame {
    centre: Point3<f64>,
    e1: Vector3<f64>,
    e2: Vector3<f64>,
    radius_mm: f64,
    /// Power and the two astigmatism coefficients (sum of squares 1).
    coef: [f64; 3],
}

/// Target spacing of the truth profiles along the wall, mm.
const TRUTH_SPACING_MM: f64 = 0.01;

impl Simulator {
    /// A simulator of `rig` (its placement places the probe) looking at `thread`.
    pub fn new(
        rig: &Rig,
        thread: InternalThread,
        options: SimOptions,
    ) -> Result<Simulator, SimError> {
        options.check()?;
        let probe = Probe::new(rig);
        if probe.laser_planes.is_empty() {
            return Err(SimError::Geometry {
                rig: rig.name.clone(),
                reason: "no laser fan hits a prism face".into(),
            });
        }
        let sensor = SensorModel {
            bit_depth: rig.camera.bit_depth,
            read_noise_dn: options.noise_dn,
            shot_noise: options.shot_noise,
            full_well_e: options.full_well_e,
        };
        let virtual_pinholes = [View::Right, View::Left].map(|v| {
            let cam = probe.camera(v);
            cam.outer
                .reflect_point(&cam.inner.reflect_point(&cam.pinhole))
        });
        let face_frames = std::array::from_fn(|k| {
            let f = &probe.prism.faces[k];
            let c = Point3::from(
                (f.vertices[0].coords + f.vertices[1].coords + f.vertices[2].coords) / 3.0,
            );
            let n = f.mirror.normal;
            let e1 = n
                .cross(&Vector3::z())
                .try_normalize(1e-9)
                .unwrap_or(Vector3::x());
            let e2 = n.cross(&e1);
            let radius_mm = f
                .vertices
                .iter()
                .map(|v| (v - c).norm())
                .fold(1e-3, f64::max);
            // A fixed, face-specific mix of power and astigmatism (a property of the part).
            let h = |i: u64| unit_hash(hash_words(&[0xF1A7, k as u64, i])) * 2.0 - 1.0;
            let raw = [0.6 + 0.4 * h(0), h(1), h(2)];
            let norm = raw.iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-9);
            FaceFrame {
                centre: c,
                e1,
                e2,
                radius_mm,
                coef: raw.map(|x| x / norm),
            }
        });
        let mut sim = Simulator {
            rig: rig.clone(),
            probe,
            thread,
            options,
            sensor,
            ring: None,
            lens: LensModel {
                speckle_grain_px: options
                    .speckle_grain_px
                    .unwrap_or_else(|| rig.speckle_grain_px()),
                diffraction_sigma_px: rig.diffraction_sigma_px(),
                focus_distance_mm: rig.camera.focus_distance_mm.unwrap_or(0.0),
                uniform_blur_px: options.blur_sigma_px,
            },
            virtual_pinholes,
            face_frames,
        };
        if rig.camera.focus_distance_mm.is_none() {
            sim.lens.focus_distance_mm = sim.auto_focus_mm();
        }
        Ok(sim)
    }

    /// The same simulator looking at a plain setting ring instead of the thread (the ring's
    /// axis takes the pipe axis's place: the rig's placement offsets and tilts the probe in it).
    pub fn with_ring(mut self, ring: SettingRing) -> Result<Simulator, SimError> {
        if !(ring.diameter_mm.is_finite() && ring.diameter_mm > 5.0 && ring.diameter_mm < 1000.0) {
            return Err(SimError::Option {
                name: "ring diameter_mm".into(),
                value: ring.diameter_mm,
                expected: "5 to 1000 mm".into(),
            });
        }
        if !(ring.length_mm.is_finite() && ring.length_mm > 0.0) {
            return Err(SimError::Option {
                name: "ring length_mm".into(),
                value: ring.length_mm,
                expected: "a positive length, mm".into(),
            });
        }
        self.ring = Some(ring);
        Ok(self)
    }

    /// The setting ring imaged instead of the thread, if any.
    pub fn ring(&self) -> Option<&SettingRing> {
        self.ring.as_ref()
    }

    /// The rig.
    pub fn rig(&self) -> &Rig {
        &self.rig
    }

    /// The probe optics.
    pub fn probe(&self) -> &Probe {
        &self.probe
    }

    /// The thread surface.
    pub fn thread(&self) -> &InternalThread {
        &self.thread
    }

    /// The options.
    pub fn options(&self) -> &SimOptions {
        &self.options
    }

    /// The lens the twin images with (grain, blur and focus as derived from the rig).
    pub fn lens(&self) -> &LensModel {
        &self.lens
    }

    /// Blur 1-sigma of a point at optical path `path_mm`, pixels: diffraction and defocus in
    /// quadrature, or the uniform override.
    pub fn blur_sigma_px(&self, path_mm: f64) -> f64 {
        if let Some(b) = self.lens.uniform_blur_px {
            return b;
        }
        let d = self
            .rig
            .defocus_sigma_px(path_mm, self.lens.focus_distance_mm);
        self.lens.diffraction_sigma_px.hypot(d)
    }

    /// Optical path from the pinhole to the wall point seen through pixel (u, v), mm.
    pub fn optical_path_mm(&self, u: f64, v: f64) -> Option<f64> {
        let pipe = self.pose(0).pipe_from_probe();
        self.trace_pixel(&pipe, u, v).map(|s| s.path_mm)
    }

    /// Focus on the middle of the lit wall: the mean optical path to the middle point of each
    /// lit curve at the first pose (100 mm if none is visible).
    fn auto_focus_mm(&self) -> f64 {
        let pose = self.pose(0);
        let pipe = pose.pipe_from_probe();
        let mut paths = Vec::new();
        for s in self.lit_sections(&pose) {
            let Some(p) = s.points_probe.get(s.points_probe.len() / 2) else {
                continue;
            };
            for view in [View::Right, View::Left] {
                if let Some(px) = self.probe.project(p, view, Some(s.face)) {
                    if let Some(smp) = self.trace_pixel(&pipe, px.x, px.y) {
                        paths.push(smp.path_mm);
                    }
                }
            }
        }
        if paths.is_empty() {
            100.0
        } else {
            paths.iter().sum::<f64>() / paths.len() as f64
        }
    }

    /// Radial displacement beyond the Brown model at pixel (u, v): the r^9 term scaled to
    /// `extra_distortion_px` at the sensor corner, pixels.
    fn extra_distortion(&self, u: f64, v: f64) -> (f64, f64) {
        let e = self.options.unmodelled.extra_distortion_px;
        if e == 0.0 {
            return (0.0, 0.0);
        }
        let i = &self.probe.intrinsics;
        let (dx, dy) = (u - i.cx, v - i.cy);
        let rc = (i.cx.max(self.probe.width_px as f64 - i.cx))
            .hypot(i.cy.max(self.probe.height_px as f64 - i.cy));
        let r = dx.hypot(dy) / rc;
        let k = e * r.powi(8) / rc;
        (k * dx, k * dy)
    }

    /// The camera ray of a pixel after the face reflection, with the face's form error.
    fn flatness(&self, pr: &mut crate::optics::probe::PixelRay) {
        let waves = self.options.unmodelled.face_flatness_waves;
        let Some(face) = pr.face else {
            return;
        };
        if waves == 0.0 {
            return;
        }
        let ff = &self.face_frames[face as usize];
        let n = self.probe.prism.faces[face as usize].mirror.normal;
        let q = pr.ray.origin - ff.centre;
        let (x, y) = (q.dot(&ff.e1) / ff.radius_mm, q.dot(&ff.e2) / ff.radius_mm);
        // h = A (c0 (x^2 + y^2) + c1 (x^2 - y^2) + c2 2xy), peak-to-valley about A over the face.
        let a = waves * self.rig.laser.wavelength_nm * 1e-6;
        let [c0, c1, c2] = ff.coef;
        let gx = a * (2.0 * c0 * x + 2.0 * c1 * x + 2.0 * c2 * y) / ff.radius_mm;
        let gy = a * (2.0 * c0 * y - 2.0 * c1 * y + 2.0 * c2 * x) / ff.radius_mm;
        let m = (n - ff.e1 * gx - ff.e2 * gy).normalize();
        // Undo the nominal reflection, redo it about the perturbed normal.
        let d_out = pr.ray.dir;
        let d_in = d_out - n * (2.0 * d_out.dot(&n));
        pr.ray.dir = (d_in - m * (2.0 * d_in.dot(&m))).normalize();
    }

    /// Pose of the probe at frame `seq` (rotated `rotate_deg_per_frame` per frame).
    pub fn pose(&self, seq: u64) -> ProbePose {
        let p = &self.rig.placement;
        ProbePose {
            axial_position_mm: p.axial_position_mm,
            prism_base_z_mm: self.rig.prism.height_mm,
            radial_offset_mm: p.radial_offset_mm,
            tilt_deg: p.tilt_deg,
            rotation_deg: self.options.rotate_deg_per_frame * seq as f64,
            offset_y_mm: 0.0,
            tilt_x_deg: 0.0,
        }
    }

    /// The capture-level truth for the given frames (a setting ring has no thread: name
    /// `setting-ring`, pitch, height and taper zero).
    pub fn truth(&self, frames: Vec<FrameTruth>) -> Truth {
        if self.ring.is_some() {
            return Truth {
                thread: "setting-ring".into(),
                pitch_mm: 0.0,
                thread_height_mm: 0.0,
                taper_mm_per_m: 0.0,
                connection: None,
                frames,
            };
        }
        Truth {
            thread: self.thread.spec.form.name().to_string(),
            pitch_mm: self.thread.pitch_mm(),
            thread_height_mm: self.thread.thread_height_mm(),
            taper_mm_per_m: self.thread.taper_mm_per_m(),
            connection: None,
            frames,
        }
    }

    fn marcher(&self) -> WallMarcher<'_> {
        match self.ring {
            Some(r) => WallMarcher::ring(r),
            None => WallMarcher::new(&self.thread),
        }
    }

    /// First wall hit of a probe-frame ray: distance along it, mm.
    fn hit_t(&self, pipe: &Isometry3<f64>, ray: &Ray) -> Option<f64> {
        let o = pipe * ray.origin;
        let d = pipe * ray.dir;
        self.marcher().first_hit(&o, &d, 400.0).map(|h| h.t_mm)
    }

    /// The lit curves of every laser sheet at a pose (exact, shadowing included).
    pub fn lit_sections(&self, pose: &ProbePose) -> Vec<LitSection> {
        let pipe = pose.pipe_from_probe();
        let w = self.probe.prism.w_mm;
        let h = self.probe.prism.h_mm;
        let e_max = (1.6 * w / h.max(1.0)).atan();
        self.probe
            .laser_planes
            .iter()
            .map(|lp| {
                let cast = |e: f64| -> Option<Point3<f64>> {
                    let (face, ray) = self.probe.trace_laser_ray(lp.fan_azimuth_rad, e)?;
                    if face != lp.face {
                        return None;
                    }
                    let t = self.hit_t(&pipe, &ray)?;
                    Some(ray.at(t))
                };
                let n0 = 600;
                let samples: Vec<(f64, Option<Point3<f64>>)> = (0..=n0)
                    .map(|i| {
                        let e = e_max * i as f64 / n0 as f64;
                        (e, cast(e))
                    })
                    .collect();
                let mut pts = Vec::new();
                for win in samples.windows(2) {
                    let (ea, pa) = win[0];
                    let (eb, pb) = win[1];
                    if let Some(a) = pa {
                        if pts.is_empty() {
                            pts.push(a);
                        }
                    }
                    refine(&cast, ea, pa, eb, pb, 0, &mut pts);
                    if let Some(b) = pb {
                        pts.push(b);
                    }
                }
                // Order along the probe axis.
                if pts.len() > 1 && pts[0].z > pts[pts.len() - 1].z {
                    pts.reverse();
                }
                LitSection {
                    face: lp.face,
                    azimuth_rad: lp.fan_azimuth_rad,
                    points_probe: pts,
                }
            })
            .collect()
    }

    /// True image-plane centrelines: the visible part of each lit curve in each view, one
    /// entry per continuous visible run.
    pub fn centrelines(&self, pose: &ProbePose, sections: &[LitSection]) -> Vec<CentrelineTruth> {
        let pipe = pose.pipe_from_probe();
        let mut out = Vec::new();
        for s in sections {
            for view in [View::Right, View::Left] {
                let mut run: Vec<[f64; 2]> = Vec::new();
                let mut prev: Option<Point3<f64>> = None;
                for p in &s.points_probe {
                    let vis = self.visible_pixel(&pipe, p, view, s.face);
                    let jump = prev.is_some_and(|q| (q - p).norm() > 5.0 * TRUTH_SPACING_MM);
                    prev = Some(*p);
                    match vis {
                        Some(px) if !jump => run.push([px.x, px.y]),
                        Some(px) => {
                            flush(&mut out, &mut run, s.face, view);
                            run.push([px.x, px.y]);
                        }
                        None => flush(&mut out, &mut run, s.face, view),
                    }
                }
                flush(&mut out, &mut run, s.face, view);
            }
        }
        out
    }

    /// Pixel where `view` sees probe-frame wall point `p` through `face`, if not occluded.
    fn visible_pixel(
        &self,
        pipe: &Isometry3<f64>,
        p: &Point3<f64>,
        view: View,
        face: u8,
    ) -> Option<Point2<f64>> {
        let px = self.probe.project(p, view, Some(face))?;
        let pr = self.probe.cast(px.x, px.y, true)?;
        if pr.face != Some(face) || pr.view != view {
            return None;
        }
        let t = self.hit_t(pipe, &pr.ray)?;
        let (du, dv) = self.extra_distortion(px.x, px.y);
        ((pr.ray.at(t) - p).norm() < 2e-3).then_some(Point2::new(px.x + du, px.y + dv))
    }

    /// Renders frame `seq`; with `laser_on` false the frame holds ambient light only.
    pub fn render_frame(&self, seq: u64, laser_on: bool) -> (FrameImage, FrameTruth) {
        self.render_frame_at(seq, &self.pose(seq), laser_on)
    }

    /// Renders frame `seq` with the probe at `pose` (a scan frame: the stage places it).
    pub fn render_frame_at(
        &self,
        seq: u64,
        pose: &ProbePose,
        laser_on: bool,
    ) -> (FrameImage, FrameTruth) {
        let (signal, truth) = self.render_signal_at(seq, pose, laser_on);
        let frame = self.sensor.expose(
            &signal,
            self.probe.width_px,
            self.probe.height_px,
            hash_words(&[self.options.seed, seq, 0xF7A3E]),
        );
        (frame, truth)
    }

    /// The irradiance image of frame `seq` in DN of the output depth, before noise,
    /// quantisation and saturation (row-major), with its truth.
    pub fn render_signal(&self, seq: u64, laser_on: bool) -> (Vec<f32>, FrameTruth) {
        self.render_signal_at(seq, &self.pose(seq), laser_on)
    }

    /// [`Simulator::render_signal`] with the probe at `pose`.
    pub fn render_signal_at(
        &self,
        seq: u64,
        pose: &ProbePose,
        laser_on: bool,
    ) -> (Vec<f32>, FrameTruth) {
        let pose = *pose;
        let pipe = pose.pipe_from_probe();
        let sections = self.lit_sections(&pose);
        let centrelines = if laser_on {
            self.centrelines(&pose, &sections)
        } else {
            Vec::new()
        };
        let (w, h) = (self.probe.width_px as usize, self.probe.height_px as usize);
        let full = self.sensor.max_dn() as f32;
        let threads = if self.options.threads == 0 {
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1)
        } else {
            self.options.threads
        };

        // 1. Ambient everywhere from a coarse grid of exact traces.
        let g = self.options.ambient_grid_px as usize;
        let (gw, gh) = ((w - 1) / g + 2, (h - 1) / g + 2);
        let nodes: Vec<(f32, f32)> = par_map(gh, threads, |j| {
            (0..gw)
                .map(|i| {
                    let (a, path) = self.ambient_at(&pipe, (i * g) as f64, (j * g) as f64);
                    let sigma = self.blur_sigma_px(path.unwrap_or(self.lens.focus_distance_mm));
                    (a as f32, sigma as f32)
                })
                .collect::<Vec<_>>()
        })
        .into_iter()
        .flatten()
        .collect();
        let grid: Vec<f32> = nodes.iter().map(|n| n.0).collect();
        let sigma_grid: Vec<f32> = nodes.iter().map(|n| n.1).collect();
        let max_sigma = sigma_grid.iter().fold(0f32, |a, &b| a.max(b)) as f64;
        let mut img = vec![0f32; w * h];
        for y in 0..h {
            let (j, fy) = (y / g, (y % g) as f32 / g as f32);
            for x in 0..w {
                let (i, fx) = (x / g, (x % g) as f32 / g as f32);
                let a = grid[j * gw + i] * (1.0 - fx) + grid[j * gw + i + 1] * fx;
                let b = grid[(j + 1) * gw + i] * (1.0 - fx) + grid[(j + 1) * gw + i + 1] * fx;
                img[y * w + x] = (a * (1.0 - fy) + b * fy) * full;
            }
        }

        // 2. Exact supersampled laser + ambient near where the lit curves project.
        if laser_on {
            let (mask, footprint_mm) = self.laser_mask(&pipe, &sections, max_sigma);
            let speckle = Speckle::new(
                hash_words(&[
                    self.options.seed,
                    pose.rotation_deg.to_bits(),
                    pose.radial_offset_mm.to_bits(),
                    pose.tilt_deg.to_bits(),
                    pose.axial_position_mm.to_bits(),
                ]),
                self.options.speckle_contrast,
                self.lens.speckle_grain_px,
            );
            let chunk = mask.len().div_ceil(threads.max(1) * 8).max(1);
            let pieces: Vec<Vec<(usize, f32)>> =
                par_map(mask.len().div_ceil(chunk), threads, |c| {
                    mask[c * chunk..((c + 1) * chunk).min(mask.len())]
                        .iter()
                        .map(|&idx| {
                            let (x, y) = (idx % w, idx / w);
                            let (amb, laser) =
                                self.pixel_exact(&pipe, x as f64, y as f64, footprint_mm);
                            let sp = speckle.at(x as i64, y as i64);
                            (idx, ((amb + laser * sp) as f32) * full)
                        })
                        .collect()
                });
            for (idx, val) in pieces.into_iter().flatten() {
                img[idx] = val;
            }
        }

        // 3. Lens blur (uniform override, or diffraction and each pixel's defocus), then the
        // sensor.
        match self.lens.uniform_blur_px {
            Some(b) => gaussian_blur(&mut img, w, h, b),
            None => {
                let mut sigma = vec![0f32; w * h];
                for y in 0..h {
                    let (j, fy) = (y / g, (y % g) as f32 / g as f32);
                    for x in 0..w {
                        let (i, fx) = (x / g, (x % g) as f32 / g as f32);
                        let a =
                            sigma_grid[j * gw + i] * (1.0 - fx) + sigma_grid[j * gw + i + 1] * fx;
                        let b = sigma_grid[(j + 1) * gw + i] * (1.0 - fx)
                            + sigma_grid[(j + 1) * gw + i + 1] * fx;
                        sigma[y * w + x] = a * (1.0 - fy) + b * fy;
                    }
                }
                variable_gaussian_blur(&mut img, w, h, &sigma);
            }
        }
        let truth = FrameTruth {
            seq,
            sections: sections
                .iter()
                .map(|s| SectionTruth {
                    face: s.face,
                    azimuth_deg: s.azimuth_rad.to_degrees(),
                    points_mm: s.points_probe.iter().map(|p| [p.x, p.y, p.z]).collect(),
                })
                .collect(),
            centrelines,
            carriage: None,
        };
        (img, truth)
    }

    /// Ambient radiance (fraction of full scale) seen by one ray through pixel (u, v), and the
    /// optical path to the wall there, mm.
    fn ambient_at(&self, pipe: &Isometry3<f64>, u: f64, v: f64) -> (f64, Option<f64>) {
        match self.trace_pixel(pipe, u, v) {
            Some(s) => (s.ambient, Some(s.path_mm)),
            None => (0.0, None),
        }
    }

    /// The wall sample pixel (u, v) sees: the lens's distortion beyond the model and the
    /// face's form error included.
    fn trace_pixel(&self, pipe: &Isometry3<f64>, u: f64, v: f64) -> Option<Sample> {
        let (du, dv) = self.extra_distortion(u, v);
        let mut pr = self.probe.cast(u - du, v - dv, true)?;
        pr.face?;
        self.flatness(&mut pr);
        let o = pipe * pr.ray.origin;
        let d = pipe * pr.ray.dir;
        let m = self.marcher();
        let hit = m.first_hit(&o, &d, 400.0)?;
        let n = m.normal(&hit.point);
        let slot = match pr.view {
            View::Right => 0,
            View::Left => 1,
        };
        let path_mm = (pr.ray.origin - self.virtual_pinholes[slot]).norm() + hit.t_mm;
        // Lambertian wall lit from the probe side: brighter where it faces the camera.
        let ambient = self.options.ambient_level * (-d.dot(&n)).max(0.0);
        Some(Sample {
            ambient,
            point_probe: pr.ray.at(hit.t_mm),
            point_pipe: hit.point,
            normal_pipe: n,
            path_mm,
        })
    }

    /// Reflectance of the wall at a pipe-frame point relative to its mean: a smooth texture
    /// of [`ROUGHNESS_GRAIN_MM`] grains with std about `roughness` (1 when off).
    fn reflectance(&self, p: &Point3<f64>) -> f64 {
        let a = self.options.unmodelled.roughness;
        if a == 0.0 {
            return 1.0;
        }
        let r = p.x.hypot(p.y);
        let (gz, gs) = (
            p.z / ROUGHNESS_GRAIN_MM,
            r * p.y.atan2(p.x) / ROUGHNESS_GRAIN_MM,
        );
        let (iz, is) = (gz.floor(), gs.floor());
        let (fz, fs) = (gz - iz, gs - is);
        let smooth = |t: f64| t * t * (3.0 - 2.0 * t);
        let (wz, ws) = (smooth(fz), smooth(fs));
        let node = |dz: i64, ds: i64| {
            let h = hash_words(&[
                self.options.seed,
                0x0206,
                (iz as i64 + dz) as u64,
                (is as i64 + ds) as u64,
            ]);
            // Uniform on [-1, 1]: std 0.577; bilinear smoothing keeps about 0.65 of it.
            2.0 * unit_hash(h) - 1.0
        };
        let v = (node(0, 0) * (1.0 - ws) + node(0, 1) * ws) * (1.0 - wz)
            + (node(1, 0) * (1.0 - ws) + node(1, 1) * ws) * wz;
        (1.0 + a * v / (0.577 * 0.65)).max(0.0)
    }

    /// Mean ambient and laser radiance over the supersamples of pixel (u, v).
    ///
    /// A pixel whose centre sees the wall farther from every sheet than the sheet's reach plus
    /// two pixel footprints (`footprint_mm`) gets no laser light and is not supersampled.
    fn pixel_exact(&self, pipe: &Isometry3<f64>, u: f64, v: f64, footprint_mm: f64) -> (f64, f64) {
        let ss = self.options.supersample;
        let reach = 1.25
            * self.rig.laser.line_width_mm
            * (1.0 + self.options.unmodelled.line_width_variation.abs())
            + 2.0 * footprint_mm;
        match self.trace_pixel(pipe, u, v) {
            None => return (0.0, 0.0),
            Some(c) => {
                let near = self.probe.laser_planes.iter().any(|lp| {
                    let n = Vector3::from(lp.plane.normal);
                    (n.dot(&c.point_probe.coords) - lp.plane.d).abs() < reach
                });
                if !near {
                    return (c.ambient, 0.0);
                }
            }
        }
        let (mut amb, mut las) = (0.0, 0.0);
        for j in 0..ss {
            for i in 0..ss {
                let du = (i as f64 + 0.5) / ss as f64 - 0.5;
                let dv = (j as f64 + 0.5) / ss as f64 - 0.5;
                if let Some(s) = self.trace_pixel(pipe, u + du, v + dv) {
                    amb += s.ambient;
                    las += self.laser_irradiance(pipe, &s);
                }
            }
        }
        let n = (ss * ss) as f64;
        (amb / n, las / n)
    }

    /// Laser radiance (fraction of full scale) at a wall sample: Gaussian cross-profile of the
    /// sheet, Lambertian, zero where the teeth shadow the point from the laser.
    fn laser_irradiance(&self, pipe: &Isometry3<f64>, s: &Sample) -> f64 {
        let wl0 = self.rig.laser.line_width_mm;
        let un = &self.options.unmodelled;
        let mut total = 0.0;
        for lp in &self.probe.laser_planes {
            let n = Vector3::from(lp.plane.normal);
            let dist = n.dot(&s.point_probe.coords) - lp.plane.d;
            if dist.abs() > 1.25 * wl0 * (1.0 + un.line_width_variation.abs()) {
                continue;
            }
            // Thickness and power of the sheet along the line (a property of the laser: fixed
            // periods longer than a pitch, a phase per face).
            let z = s.point_probe.z;
            let ph = lp.face as f64 * 1.7;
            let wl = wl0
                * (1.0 + un.line_width_variation * (std::f64::consts::TAU * z / 9.0 + ph).sin());
            let power = 1.0
                + un.line_intensity_variation * (std::f64::consts::TAU * z / 6.1 + 2.0 * ph).sin();
            // The sheet leaves the face as if from the laser origin's mirror image.
            let face = &self.probe.prism.faces[lp.face as usize];
            let src = face
                .mirror
                .reflect_point(&Point3::new(0.0, 0.0, LASER_ORIGIN_Z_MM));
            let to_p = s.point_probe - src;
            let len = to_p.norm();
            let dir = to_p / len;
            let Some(tf) = face.intersect(&Ray { origin: src, dir }) else {
                continue;
            };
            if tf >= len {
                continue;
            }
            let q = src + dir * tf;
            let ray = Ray { origin: q, dir };
            let Some(t) = self.hit_t(pipe, &ray) else {
                continue;
            };
            if (t - (len - tf)).abs() > 2e-3 {
                continue; // shadowed by a tooth
            }
            let cos_inc = (-(pipe * dir).dot(&s.normal_pipe)).max(0.0);
            total += self.options.laser_peak_level
                * power
                * self.reflectance(&s.point_pipe)
                * (-8.0 * dist * dist / (wl * wl)).exp()
                * cos_inc;
        }
        total
    }

    /// Pixels (row-major indices) near where the lit curves project in either view, and the
    /// largest wall footprint of a pixel along them, mm.
    fn laser_mask(
        &self,
        pipe: &Isometry3<f64>,
        sections: &[LitSection],
        blur_px: f64,
    ) -> (Vec<usize>, f64) {
        let _ = pipe;
        let (w, h) = (self.probe.width_px as i64, self.probe.height_px as i64);
        let mut bits = vec![false; (w * h) as usize];
        let wl = self.rig.laser.line_width_mm;
        let mut footprint: f64 = 0.0;
        for s in sections {
            let Some(lp) = self.probe.laser_plane(s.face) else {
                continue;
            };
            let n = Vector3::from(lp.plane.normal);
            for view in [View::Right, View::Left] {
                let proj: Vec<Point2<f64>> = s
                    .points_probe
                    .iter()
                    .filter_map(|p| {
                        self.probe
                            .project_unchecked(p, view, Some(s.face))
                            .map(|x| x.0)
                    })
                    .collect();
                // Image half-width of the sheet (out to 1 line width from its centre plane).
                let mut half_px: f64 = 1.0;
                for p in s.points_probe.iter().step_by(25) {
                    let a = self.probe.project_unchecked(p, view, Some(s.face));
                    let b = self
                        .probe
                        .project_unchecked(&(p + n * wl), view, Some(s.face));
                    if let (Some(a), Some(b)) = (a, b) {
                        let d = (a.0 - b.0).norm();
                        half_px = half_px.max(d);
                        // Along the sheet normal a pixel spans at least this much wall.
                        footprint = footprint.max(wl / d.max(1e-3));
                    }
                }
                let r = (half_px * (1.0 + self.options.unmodelled.line_width_variation.abs())
                    + 3.0 * blur_px
                    + 2.0)
                    .ceil() as i64;
                let cols = self.probe.columns(view);
                for p in proj {
                    let (cu, cv) = (p.x.round() as i64, p.y.round() as i64);
                    if cu < cols[0] as i64 - r || cu > cols[1] as i64 + r || cv < -r || cv > h + r {
                        continue;
                    }
                    for y in (cv - r).max(0)..=(cv + r).min(h - 1) {
                        for x in (cu - r).max(cols[0] as i64)..=(cu + r).min(cols[1] as i64 - 1) {
                            bits[(y * w + x) as usize] = true;
                        }
                    }
                }
            }
        }
        let idx = bits
            .iter()
            .enumerate()
            .filter_map(|(i, &b)| b.then_some(i))
            .collect();
        (idx, footprint.max(1e-3))
    }
}

/// One traced sample of the wall.
#[derive(Debug, Clone, Copy)]
struct Sample {
    ambient: f64,
    point_probe: Point3<f64>,
    point_pipe: Point3<f64>,
    normal_pipe: Vector3<f64>,
    /// Optical path from the pinhole, mm.
    path_mm: f64,
}

/// A hash as a uniform number in (0, 1).
fn unit_hash(h: u64) -> f64 {
    ((h >> 11) as f64 + 0.5) * (1.0 / (1u64 << 53) as f64)
}

fn flush(out: &mut Vec<CentrelineTruth>, run: &mut Vec<[f64; 2]>, face: u8, view: View) {
    if run.len() >= 2 {
        out.push(CentrelineTruth {
            face,
            view,
            points_px: std::mem::take(run),
        });
    }
    run.clear();
}

/// Inserts points between two laser elevations until the wall spacing is fine enough.
fn refine<F: Fn(f64) -> Option<Point3<f64>>>(
    cast: &F,
    ea: f64,
    pa: Option<Point3<f64>>,
    eb: f64,
    pb: Option<Point3<f64>>,
    depth: u32,
    out: &mut Vec<Point3<f64>>,
) {
    if depth >= 14 {
        return;
    }
    let need = match (pa, pb) {
        (Some(a), Some(b)) => (a - b).norm() > TRUTH_SPACING_MM,
        (None, None) => false,
        _ => depth < 10, // find the edge of the face / of a shadow
    };
    if !need {
        return;
    }
    let em = 0.5 * (ea + eb);
    let pm = cast(em);
    refine(cast, ea, pa, em, pm, depth + 1, out);
    if let Some(m) = pm {
        out.push(m);
    }
    refine(cast, em, pm, eb, pb, depth + 1, out);
}

/// Maps `f` over 0..n in order: on the crate's shared worker pool (`base::par`), or on the
/// calling thread when `threads` is 1.
fn par_map<T: Send, F: Fn(usize) -> T + Sync + Send>(n: usize, threads: usize, f: F) -> Vec<T> {
    crate::base::par::map(n, threads == 1, f)
}
