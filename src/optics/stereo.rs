//! The four-mirror stereo adapter and its two virtual cameras (paper Sec. 3.1, Eq. 2 and Eq. 4).
//!
//! Paper frame: origin where the optical axis meets the inner mirrors, Z along the optical axis
//! away from the camera, X horizontal (the baseline), pinhole Oc = (0, 0, -d). Right channel
//! (x < 0): inner mirror n1 = (sin a, 0, cos a), dd1 = 0; outer mirror n2 = (sin b, 0, cos b)
//! through (-L, 0, 0), dd2 = -L sin b. The left channel is its mirror image x -> -x.

use crate::base::View;
use crate::base::{apply_h, Plane};
use nalgebra::{Matrix3, Matrix4, Point3, Vector3};

/// One virtual camera: the real camera seen through the inner and outer mirror of one channel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VirtualCamera {
    /// Which of the paper's virtual cameras (O_r sees through the x < 0 mirrors).
    pub view: View,
    /// Inner mirror (M_1 / M_2 in Fig. 1), met first by a camera ray.
    pub inner: Plane,
    /// Outer mirror (P_1 / P_2 in Fig. 1), met second.
    pub outer: Plane,
    /// The real pinhole Oc = (0, 0, -d), mm.
    pub pinhole: Point3<f64>,
}

impl VirtualCamera {
    /// Builds the channel `view` of the adapter (alpha, beta in radians; d, L in mm).
    pub fn new(view: View, alpha_rad: f64, beta_rad: f64, d_mm: f64, l_mm: f64) -> VirtualCamera {
        let s = match view {
            View::Right => 1.0,
            View::Left => -1.0,
        };
        let inner = Plane::new(Vector3::new(s * alpha_rad.sin(), 0.0, alpha_rad.cos()), 0.0);
        let outer = Plane::new(
            Vector3::new(s * beta_rad.sin(), 0.0, beta_rad.cos()),
            -l_mm * beta_rad.sin(),
        );
        VirtualCamera {
            view,
            inner,
            outer,
            pinhole: Point3::new(0.0, 0.0, -d_mm),
        }
    }

    /// Sign of x on this channel's side of the adapter: -1 for O_r, +1 for O_l.
    pub fn side(&self) -> f64 {
        match self.view {
            View::Right => -1.0,
            View::Left => 1.0,
        }
    }

    /// The composed mapping matrix M = M_outer * M_inner (Sec. 3.1): maps the real camera to
    /// the virtual one (O_r = M Oc and directions likewise).
    pub fn matrix(&self) -> Matrix4<f64> {
        self.outer.matrix() * self.inner.matrix()
    }

    /// Centre of the virtual camera (O_r or O_l), mm.
    pub fn centre(&self) -> Point3<f64> {
        apply_h(&self.matrix(), &self.pinhole)
    }

    /// Unit optical axis of the virtual camera.
    pub fn axis(&self) -> Vector3<f64> {
        self.rotation() * Vector3::z()
    }

    /// Rotation part of M (a proper rotation: two reflections).
    pub fn rotation(&self) -> Matrix3<f64> {
        self.matrix().fixed_view::<3, 3>(0, 0).into_owned()
    }

    /// Unfolds a point in front of the mirrors into the real camera's direct view
    /// (M^-1 p = R_inner(R_outer(p))), as the real camera sees it through this channel.
    pub fn unfold(&self, p: &Point3<f64>) -> Point3<f64> {
        self.inner.reflect_point(&self.outer.reflect_point(p))
    }

    /// Camera-frame coordinates (x right, y down, z forward) of a paper-frame point as seen by
    /// this virtual camera: the real camera frame is the paper frame shifted to Oc.
    pub fn to_camera(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.unfold(p) - self.pinhole)
    }
}

/// The paper's printed composed matrix M (Sec. 3.1, Eq. 4) of the right channel.
pub fn paper_m(alpha_rad: f64, beta_rad: f64, l_mm: f64) -> Matrix4<f64> {
    let (a, b) = (alpha_rad, beta_rad);
    let c = (2.0 * a - 2.0 * b).cos();
    Matrix4::new(
        c,
        0.0,
        (2.0 * b - 2.0 * a).sin(),
        -2.0 * l_mm * b.sin().powi(2),
        0.0,
        1.0,
        0.0,
        0.0,
        (2.0 * a - 2.0 * b).sin(),
        0.0,
        c,
        -l_mm * (2.0 * b).sin(),
        0.0,
        0.0,
        0.0,
        1.0,
    )
}

/// The paper's printed right virtual centre O_r (Sec. 3.1), mm.
pub fn paper_o_r(alpha_rad: f64, beta_rad: f64, d_mm: f64, l_mm: f64) -> Point3<f64> {
    let (a, b) = (alpha_rad, beta_rad);
    Point3::new(
        -d_mm * (2.0 * b - 2.0 * a).sin() - 2.0 * l_mm * b.sin().powi(2),
        0.0,
        -d_mm * (2.0 * a - 2.0 * b).cos() - l_mm * (2.0 * b).sin(),
    )
}
