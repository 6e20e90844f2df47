//! The whole probe as an optical system: real camera (pinhole + Brown-Conrady lens), the two
//! mirror channels, the prism and the laser. Pixel ray casting and point projection.
//!
//! Plane extents: the adapter mirrors are unbounded planes, clipped by the sensor-half split:
//! a pixel of columns [0, W/2) belongs to O_r and must meet the O_r inner mirror on its side
//! (x < 0) and then the O_r outer mirror in front of it; columns [W/2, W) likewise for O_l with
//! x > 0. The prism faces are bounded by their triangles. Nothing else (mounts, the laser
//! module) occludes rays here.

use super::prism::{wrap_rad, Prism};
use super::stereo::VirtualCamera;
use crate::base::rig::Rig;
use crate::base::Intrinsics;
use crate::base::View;
use crate::base::{Plane, Ray};
use nalgebra::{Point2, Point3, Vector3};

/// Where the laser's fan lines start: on the probe axis, at the inner mirrors' apex, mm.
pub const LASER_ORIGIN_Z_MM: f64 = 0.0;

/// A traced pixel: which view and face it looks through and the ray leaving the last mirror.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelRay {
    /// The virtual camera of the sensor half the pixel lies in.
    pub view: View,
    /// Prism face 0..3 the ray reflects off, `None` when traced without the prism.
    pub face: Option<u8>,
    /// The final ray in the probe (paper) frame: from the last mirror hit, unit direction.
    pub ray: Ray,
}

/// One lit plane: the laser fan reflected by the prism face it hits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaserPlane {
    /// Index of the fan in `laser.fan_azimuths_deg`.
    pub fan: usize,
    /// Azimuth of the fan about the probe axis, radians.
    pub fan_azimuth_rad: f64,
    /// Prism face the fan hits.
    pub face: u8,
    /// The lit plane in the probe frame (the wall is lit where it crosses this plane, on the
    /// face's side of the axis).
    pub plane: Plane,
}

/// The probe's optics, built from a rig.
#[derive(Debug, Clone, PartialEq)]
pub struct Probe {
    /// Sensor width, pixels.
    pub width_px: u32,
    /// Sensor height, pixels.
    pub height_px: u32,
    /// The real lens: focal length and principal point in pixels, distortion.
    pub intrinsics: Intrinsics,
    /// The paper's right virtual camera O_r (sensor columns [0, W/2)).
    pub right: VirtualCamera,
    /// The paper's left virtual camera O_l (sensor columns [W/2, W)).
    pub left: VirtualCamera,
    /// The reflecting prism.
    pub prism: Prism,
    /// The four lit planes, one per face, in face order.
    pub laser_planes: Vec<LaserPlane>,
}

impl Probe {
    /// Builds the optics of `rig` (values as in the rig file; call `Rig::validate` for checks).
    pub fn new(rig: &Rig) -> Probe {
        let s = &rig.stereo;
        let (a, b) = (s.alpha_deg.to_radians(), s.beta_deg.to_radians());
        let c = &rig.camera;
        let fpx = rig.focal_px();
        let intrinsics = Intrinsics {
            fx: fpx,
            fy: fpx,
            cx: c.principal_point_px[0],
            cy: c.principal_point_px[1],
            skew: 0.0,
            dist: c.distortion,
        };
        let p = &rig.prism;
        let mut prism = Prism::new(
            p.base_mm,
            p.height_mm,
            p.gamma_deg.to_radians(),
            p.theta_deg.to_radians(),
        );
        if let Some(errors) = &p.face_errors {
            prism = prism.with_face_errors(errors);
        }
        let mut laser_planes: Vec<LaserPlane> = rig
            .laser
            .fan_azimuths_deg
            .iter()
            .enumerate()
            .filter_map(|(fan, az)| {
                let az = wrap_rad(az.to_radians());
                let face = prism.face_at_azimuth(az)?;
                Some(LaserPlane {
                    fan,
                    fan_azimuth_rad: az,
                    face,
                    plane: lit_plane(&prism.faces[face as usize].mirror, az),
                })
            })
            .collect();
        laser_planes.sort_by_key(|l| l.face);
        Probe {
            width_px: c.width_px,
            height_px: c.height_px,
            intrinsics,
            right: VirtualCamera::new(View::Right, a, b, s.d_mm, s.l_mm),
            left: VirtualCamera::new(View::Left, a, b, s.d_mm, s.l_mm),
            prism,
            laser_planes,
        }
    }

    /// The virtual camera of `view`.
    pub fn camera(&self, view: View) -> &VirtualCamera {
        match view {
            View::Right => &self.right,
            View::Left => &self.left,
        }
    }

    /// Sensor columns [start, end) of `view`: O_r [0, W/2), O_l [W/2, W).
    pub fn columns(&self, view: View) -> [u32; 2] {
        let half = self.width_px / 2;
        match view {
            View::Right => [0, half],
            View::Left => [half, self.width_px],
        }
    }

    /// The view a (sub-)pixel belongs to, `None` off the sensor (pixel centres at integers).
    pub fn view_of_pixel(&self, u: f64, v: f64) -> Option<View> {
        let (w, h) = (self.width_px as f64, self.height_px as f64);
        if !(u >= -0.5 && u < w - 0.5 && v >= -0.5 && v < h - 0.5) {
            return None;
        }
        Some(if u < (self.width_px / 2) as f64 - 0.5 {
            View::Right
        } else {
            View::Left
        })
    }

    /// Traces pixel (u, v) through lens, inner and outer mirror and (if `with_prism`) the prism
    /// face it meets; `None` where it misses.
    pub fn cast(&self, u: f64, v: f64, with_prism: bool) -> Option<PixelRay> {
        let view = self.view_of_pixel(u, v)?;
        let dir = self.intrinsics.pixel_ray(u, v);
        self.trace_camera_dir(view, &dir, with_prism)
    }

    /// Traces a ray leaving the real pinhole with direction `dir` (paper frame) through the
    /// channel `view`.
    pub fn trace_camera_dir(
        &self,
        view: View,
        dir: &Vector3<f64>,
        with_prism: bool,
    ) -> Option<PixelRay> {
        let cam = self.camera(view);
        let ray = Ray {
            origin: cam.pinhole,
            dir: dir.normalize(),
        };
        let t1 = cam.inner.intersect(&ray)?;
        let hit1 = ray.at(t1);
        if hit1.x * cam.side() < 0.0 {
            return None;
        }
        let ray = cam.inner.reflect_ray(&ray, t1);
        let t2 = cam.outer.intersect(&ray)?;
        if ray.at(t2).x * cam.side() < 0.0 {
            return None;
        }
        let ray = cam.outer.reflect_ray(&ray, t2);
        if !with_prism {
            return Some(PixelRay {
                view,
                face: None,
                ray,
            });
        }
        let (face, t3) = self.prism.intersect(&ray)?;
        let ray = self.prism.faces[face as usize].mirror.reflect_ray(&ray, t3);
        Some(PixelRay {
            view,
            face: Some(face),
            ray,
        })
    }

    /// Pixel where `view` sees the probe-frame point `p` through prism face `face` (or directly
    /// through the adapter when `None`): un-reflect through the face, project with the virtual
    /// camera. `None` if behind the camera, off the view's sensor half, or if the light path does
    /// not actually pass the mirrors and that face.
    pub fn project(&self, p: &Point3<f64>, view: View, face: Option<u8>) -> Option<Point2<f64>> {
        let (px, q) = self.project_unchecked(p, view, face)?;
        if self.view_of_pixel(px.x, px.y) != Some(view) {
            return None;
        }
        // Check the real light path: trace the straight camera ray towards the unfolded point.
        let cam = self.camera(view);
        let traced = self.trace_camera_dir(view, &(q - cam.pinhole), face.is_some())?;
        if traced.face != face {
            return None;
        }
        // The point must lie in front of the last mirror along the final ray.
        let last = traced.ray;
        (last.dir.dot(&(p - last.origin)) > 0.0).then_some(px)
    }

    /// Projection without the light-path check: the pixel and the fully unfolded point
    /// (as the real camera sees it directly); `None` only behind the camera.
    pub fn project_unchecked(
        &self,
        p: &Point3<f64>,
        view: View,
        face: Option<u8>,
    ) -> Option<(Point2<f64>, Point3<f64>)> {
        let p1 = match face {
            Some(f) => self.prism.faces.get(f as usize)?.mirror.reflect_point(p),
            None => *p,
        };
        let cam = self.camera(view);
        let q = cam.unfold(&p1);
        let px = self.intrinsics.project(&Point3::from(q - cam.pinhole))?;
        Some((px, q))
    }

    /// Counts, on an `nu` x `nv` grid per sensor half, the pixels that see each prism face:
    /// `[right counts per face, left counts per face]`.
    pub fn faces_seen(&self, nu: u32, nv: u32) -> [[usize; 4]; 2] {
        let mut out = [[0usize; 4]; 2];
        let half = (self.width_px / 2) as f64;
        for (vi, u0) in [(0usize, 0.0), (1usize, half)] {
            for i in 0..nu {
                for j in 0..nv {
                    let u = u0 + (i as f64 + 0.5) * half / nu as f64 - 0.5;
                    let v = (j as f64 + 0.5) * self.height_px as f64 / nv as f64 - 0.5;
                    if let Some(PixelRay { face: Some(f), .. }) = self.cast(u, v, true) {
                        out[vi][f as usize] += 1;
                    }
                }
            }
        }
        out
    }

    /// Axial range [z0, z1] (mm, probe frame) of the lit line on a coaxial bore of radius
    /// `radius_mm` through face `face` that both virtual cameras see (smooth bore, no tooth
    /// shadowing), sampled every `step_mm`; the longest contiguous run.
    pub fn visible_axial_range(&self, face: u8, radius_mm: f64, step_mm: f64) -> Option<[f64; 2]> {
        let lp = self.laser_plane(face)?;
        let az = lp.fan_azimuth_rad;
        let z_lo = self.prism.apex().z - 4.0 * radius_mm;
        let z_hi = self.prism.h_mm + 4.0 * radius_mm;
        let n = ((z_hi - z_lo) / step_mm).ceil() as usize;
        let (mut best, mut run): (Option<[f64; 2]>, Option<f64>) = (None, None);
        for i in 0..=n {
            let z = z_lo + i as f64 * step_mm;
            let p = Point3::new(radius_mm * az.cos(), radius_mm * az.sin(), z);
            let seen = [View::Right, View::Left]
                .iter()
                .all(|&v| self.project(&p, v, Some(face)).is_some());
            match (seen, run) {
                (true, None) => run = Some(z),
                (false, Some(z0)) => {
                    let cand = [z0, z - step_mm];
                    if best.is_none_or(|b| cand[1] - cand[0] > b[1] - b[0]) {
                        best = Some(cand);
                    }
                    run = None;
                }
                _ => {}
            }
        }
        if let Some(z0) = run {
            let cand = [z0, z_hi];
            if best.is_none_or(|b| cand[1] - cand[0] > b[1] - b[0]) {
                best = Some(cand);
            }
        }
        best
    }

    /// The lit plane of prism face `face`, if a fan hits it.
    pub fn laser_plane(&self, face: u8) -> Option<&LaserPlane> {
        self.laser_planes.iter().find(|l| l.face == face)
    }

    /// Traces one ray of laser fan `fan` leaving the laser origin at `elevation_rad` from the
    /// probe axis; returns the face it reflects off and the reflected ray.
    pub fn trace_laser_ray(&self, fan_azimuth_rad: f64, elevation_rad: f64) -> Option<(u8, Ray)> {
        let ray = Ray {
            origin: Point3::new(0.0, 0.0, LASER_ORIGIN_Z_MM),
            dir: Vector3::new(
                elevation_rad.sin() * fan_azimuth_rad.cos(),
                elevation_rad.sin() * fan_azimuth_rad.sin(),
                elevation_rad.cos(),
            ),
        };
        let (face, t) = self.prism.intersect(&ray)?;
        Some((
            face,
            self.prism.faces[face as usize].mirror.reflect_ray(&ray, t),
        ))
    }
}

/// The fan half-plane at `azimuth` (containing the probe axis) reflected through `face`.
fn lit_plane(face: &Plane, azimuth: f64) -> Plane {
    let m = Vector3::new(-azimuth.sin(), azimuth.cos(), 0.0);
    let m2 = face.reflect_dir(&m);
    let o2 = face.reflect_point(&Point3::origin());
    Plane {
        normal: m2,
        d: m2.dot(&o2.coords),
    }
}
