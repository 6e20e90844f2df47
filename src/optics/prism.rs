//! The four-faced reflecting prism (paper Sec. 4): a regular quadrangular pyramid with its apex
//! S = (0, 0, g), g = h - w tan(gamma), towards the camera and its square base (half side w) in
//! the plane Z = h, rotated by theta about the optical axis.

use crate::base::rig::FaceErrorSpec;
use crate::base::{Plane, Ray};
use nalgebra::{Matrix4, Point3, Vector3};

/// One reflecting face S-P-Q of the prism.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PrismFace {
    /// Face index 0..3: S-A-B, S-B-C, S-C-D, S-D-A (the paper's faces 1..4, clockwise).
    pub index: u8,
    /// The face's mirror plane; its normal (sin g cos t_k, sin g sin t_k, cos g) points to +Z.
    pub mirror: Plane,
    /// Triangle vertices [S, first base corner, second base corner], mm.
    pub vertices: [Point3<f64>; 3],
    /// Azimuth of the face's centre about the optical axis, radians (theta + pi - k pi/2).
    pub azimuth_rad: f64,
}

impl PrismFace {
    /// Ray parameter where the ray meets this face inside its triangle, if it does.
    pub fn intersect(&self, ray: &Ray) -> Option<f64> {
        let t = self.mirror.intersect(ray)?;
        let p = ray.at(t);
        let [a, b, c] = self.vertices;
        let n = self.mirror.normal;
        // Inside test: the point is on the inner side of each edge (same sense as the normal).
        let e = |p0: &Point3<f64>, p1: &Point3<f64>| (p1 - p0).cross(&(p - p0)).dot(&n);
        let (s0, s1, s2) = (e(&a, &b), e(&b, &c), e(&c, &a));
        let inside = (s0 >= 0.0 && s1 >= 0.0 && s2 >= 0.0) || (s0 <= 0.0 && s1 <= 0.0 && s2 <= 0.0);
        inside.then_some(t)
    }
}

/// The prism: its geometry in the paper frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prism {
    /// Half base side w = l / 2, mm.
    pub w_mm: f64,
    /// Base height h (Z of the base plane), mm.
    pub h_mm: f64,
    /// Face-to-base angle gamma, radians.
    pub gamma_rad: f64,
    /// Rotation theta about the optical axis, radians.
    pub theta_rad: f64,
    /// The four faces, index 0..3.
    pub faces: [PrismFace; 4],
}

impl Prism {
    /// Builds the prism from base side l, height h, gamma and theta (radians).
    pub fn new(base_mm: f64, h_mm: f64, gamma_rad: f64, theta_rad: f64) -> Prism {
        let w = base_mm / 2.0;
        let g = apex_z(w, h_mm, gamma_rad);
        let s = Point3::new(0.0, 0.0, g);
        let corners = base_corners(w, h_mm, theta_rad);
        let faces = std::array::from_fn(|k| {
            // Normal of face k: the printed M_f1 normal rotated by -k * 90 deg about Z.
            let az = theta_rad - k as f64 * std::f64::consts::FRAC_PI_2;
            let n = Vector3::new(
                gamma_rad.sin() * az.cos(),
                gamma_rad.sin() * az.sin(),
                gamma_rad.cos(),
            );
            PrismFace {
                index: k as u8,
                mirror: Plane::new(n, g * gamma_rad.cos()),
                vertices: [s, corners[k], corners[(k + 1) % 4]],
                azimuth_rad: wrap_rad(az + std::f64::consts::PI),
            }
        });
        Prism {
            w_mm: w,
            h_mm,
            gamma_rad,
            theta_rad,
            faces,
        }
    }

    /// The prism as built: each face tilted about its centre (gamma and azimuth errors) and
    /// offset along its normal; the triangle vertices are projected onto the moved planes.
    /// Face azimuths (used to assign the laser fans) stay nominal.
    pub fn with_face_errors(mut self, errors: &[FaceErrorSpec; 4]) -> Prism {
        for (f, e) in self.faces.iter_mut().zip(errors) {
            let az = self.theta_rad - f.index as f64 * std::f64::consts::FRAC_PI_2
                + e.azimuth_error_deg.to_radians();
            let g = self.gamma_rad + e.gamma_error_deg.to_radians();
            let n = Vector3::new(g.sin() * az.cos(), g.sin() * az.sin(), g.cos());
            let [s, a, b] = f.vertices;
            let centre = Point3::from((s.coords + a.coords + b.coords) / 3.0);
            let dd = n.dot(&centre.coords) + e.offset_mm;
            f.mirror = Plane::new(n, dd);
            f.vertices = [s, a, b].map(|v| v - n * (n.dot(&v.coords) - dd));
        }
        self
    }

    /// The apex S = (0, 0, g), g = h - w tan(gamma) (Sec. 4).
    pub fn apex(&self) -> Point3<f64> {
        self.faces[0].vertices[0]
    }

    /// Base corners [A_theta, B_theta, C_theta, D_theta] (Sec. 4.2).
    pub fn corners(&self) -> [Point3<f64>; 4] {
        std::array::from_fn(|k| self.faces[k].vertices[1])
    }

    /// The nearest face a ray meets, with its ray parameter.
    pub fn intersect(&self, ray: &Ray) -> Option<(u8, f64)> {
        self.faces
            .iter()
            .filter_map(|f| f.intersect(ray).map(|t| (f.index, t)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
    }

    /// The face whose azimuth sector (centre +- 45 deg) contains `azimuth_rad`.
    pub fn face_at_azimuth(&self, azimuth_rad: f64) -> Option<u8> {
        self.faces
            .iter()
            .find(|f| {
                wrap_rad(azimuth_rad - f.azimuth_rad).abs() < std::f64::consts::FRAC_PI_4 - 1e-9
            })
            .map(|f| f.index)
    }
}

/// Apex height g = h - w tan(gamma) (Sec. 4).
pub fn apex_z(w_mm: f64, h_mm: f64, gamma_rad: f64) -> f64 {
    h_mm - w_mm * gamma_rad.tan()
}

/// Base corners A_theta, B_theta, C_theta, D_theta as printed in Sec. 4.2.
pub fn base_corners(w: f64, h: f64, theta: f64) -> [Point3<f64>; 4] {
    let (c, s) = (theta.cos(), theta.sin());
    [
        Point3::new(-w * (c - s), -w * (s + c), h),
        Point3::new(-w * (c + s), w * (c - s), h),
        Point3::new(w * (c - s), w * (s + c), h),
        Point3::new(w * (c + s), -w * (-s + c), h),
    ]
}

/// The paper's printed mirror matrix M_f1 of face S-A_theta-B_theta (Sec. 4.2).
pub fn paper_m_f1(w_mm: f64, h_mm: f64, gamma_rad: f64, theta_rad: f64) -> Matrix4<f64> {
    let g = apex_z(w_mm, h_mm, gamma_rad);
    let (sg2, s2g, c2g) = (
        gamma_rad.sin().powi(2),
        (2.0 * gamma_rad).sin(),
        (2.0 * gamma_rad).cos(),
    );
    let (ct, st, s2t) = (theta_rad.cos(), theta_rad.sin(), (2.0 * theta_rad).sin());
    Matrix4::new(
        1.0 - 2.0 * sg2 * ct * ct,
        -sg2 * s2t,
        -s2g * ct,
        g * s2g * ct,
        -sg2 * s2t,
        1.0 - 2.0 * sg2 * st * st,
        -s2g * st,
        g * s2g * st,
        -s2g * ct,
        -s2g * st,
        -c2g,
        2.0 * g * gamma_rad.cos().powi(2),
        0.0,
        0.0,
        0.0,
        1.0,
    )
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_rad(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut x = a.rem_euclid(two_pi);
    if x > std::f64::consts::PI {
        x -= two_pi;
    }
    x
}
